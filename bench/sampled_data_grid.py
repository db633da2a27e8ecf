"""Where the CBF filters leave the safe set without a disturbance, at the samples and between them.

The paper's exponential-CBF condition (``cbf``) is enforced at the sample instants with the input held for Ts;
``sampled-cbf`` also constrains the exact state over each hold. This runs both over a grid of reference shapes,
amplitudes (beyond theta_max included), periods, lambdas and controllers on the linear plant (6 s each) and
prints, per filter, how many runs leave |theta| <= theta_max at the samples and over continuous time, by how
much, and where the continuous excursion exceeds the sampled one. About two minutes.

Run: .venv/bin/python bench/sampled_data_grid.py
"""

from __future__ import annotations

import itertools
import sys
from collections import defaultdict

from rcbf.builder import simulate
from rcbf.core.metrics import compute_metrics

CONTROLLERS = ("rc", "pd")
REFERENCES = ("sine", "cosine", "triangle", "trapezoid", "smooth-square")
AMPLITUDES = (0.8, 1.1, 1.2, 1.3)  # rad; theta_max = 1.14
LAMBDAS = (5.0, 6.0, 10.0, 20.0, 50.0, 65.0, 100.0, 264.0, 400.0)  # 1/s; lambda Ts from 0.025 to 2
PERIODS = (1.0, 2.0, 4.0)  # s
FILTERS = ("cbf", "sampled-cbf")
OUTSIDE_RAD = 1e-9  # what counts as leaving: above the QP's numerical floor


def main() -> int:
    grid = list(itertools.product(FILTERS, CONTROLLERS, REFERENCES, AMPLITUDES, LAMBDAS, PERIODS))
    rows = []
    for i, (flt, ctrl, ref, amp, lam, period) in enumerate(grid):
        if i % 180 == 0:
            print(f"{i}/{len(grid)} runs", file=sys.stderr, flush=True)
        traj = simulate(controller=ctrl, filter=flt, reference=ref, amplitude_rad=amp, period_s=period,
                        duration_s=6.0, lambda_=lam)
        m = compute_metrics(traj)
        rows.append((flt, ctrl, ref, amp, lam, period, m["max_violation_sampled_rad"], m["max_violation_rad"],
                     m["qp_infeasible"], m["rms_ess_deg"]))
    for flt in FILTERS:
        mine = [r for r in rows if r[0] == flt]
        sampled = [r for r in mine if r[6] > OUTSIDE_RAD]
        cont = [r for r in mine if r[7] > OUTSIDE_RAD]
        print(f"\n## {flt}: {len(mine)} runs; {len(sampled)} leave the safe set at the samples, {len(cont)} over "
              f"continuous time; worst {max(r[7] for r in mine):.3g} rad; {sum(r[8] for r in mine)} infeasible steps")
        by_lam: dict = defaultdict(lambda: [0, 0, 0.0, 0.0])
        for r in mine:
            b = by_lam[r[4]]
            b[0] += r[6] > OUTSIDE_RAD
            b[1] += r[7] > OUTSIDE_RAD
            b[2] = max(b[2], r[6])
            b[3] = max(b[3], r[7])
        print("| λ (1/s) | λ Ts | runs outside at samples | over continuous time | worst at samples (rad) | "
              "worst over continuous time (rad) |")
        print("|---|---|---|---|---|---|")
        for lam, (ns, nc, ws, wc) in sorted(by_lam.items()):
            print(f"| {lam:g} | {lam * 0.005:.3g} | {ns} | {nc} | {ws:.2e} | {wc:.2e} |")
        worse = sorted((r for r in mine if r[7] > OUTSIDE_RAD), key=lambda r: -r[7])[:8]
        if worse:
            print("\n| continuous (rad) | at samples (rad) | ratio | controller | reference | A (rad) | λ "
                  "| period (s) |")
            print("|---|---|---|---|---|---|---|---|")
            for r in worse:
                ratio = r[7] / r[6] if r[6] > 0 else float("inf")
                print(f"| {r[7]:.2e} | {r[6]:.2e} | {ratio:.3g} | {r[1]} | {r[2]} | {r[3]:g} | {r[4]:g} | {r[5]:g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
