"""Where the sampled-data CBF leaves the safe set without a disturbance: a grid over the property test's space.

The exponential-CBF condition is enforced at the sample instants with the input held for Ts. This prints, for
every reference shape, amplitude, period, lambda and CBF controller of the grid, the largest excursion
max(|theta| - theta_max) on the linear plant over 6 s (the property test's length), next to the one-hold bound
max|omega| Ts that tests/test_sampled_data_property.py checks. About 15 s.
"""

from __future__ import annotations

import itertools
import sys
from collections import Counter

import numpy as np

from rcbf.core.config import CBFParams, ControllerParams, Scenario
from rcbf.runner import simulate

THETA_MAX = 1.14  # the default CBFParams().theta_max_rad, as in the property test
TS = 0.005
CONTROLLERS = ("rc-cbf", "pd-cbf")
REFERENCES = ("sine", "cosine", "triangle", "trapezoid", "smooth-square")
AMPLITUDES = (0.8, 1.1, 1.2, 1.3)  # rad; theta_max = 1.14
LAMBDAS = (5.0, 6.0, 10.0, 20.0, 50.0, 65.0, 100.0)  # 1/s; lambda Ts <= 0.5
PERIODS = (1.0, 2.0, 4.0)  # s


def main() -> int:
    grid = list(itertools.product(CONTROLLERS, REFERENCES, AMPLITUDES, LAMBDAS, PERIODS))
    out = []
    for i, (ctrl, ref, amp, lam, period) in enumerate(grid):
        if i % 84 == 0:
            print(f"{i}/{len(grid)} runs", file=sys.stderr, flush=True)
        scen = Scenario(controller=ctrl, reference=ref, amplitude_rad=amp, duration_s=6.0)
        traj = simulate(scen, controller=ControllerParams(period_s=period), cbf=CBFParams(lambda_=lam))
        excursion = float(np.max(np.abs(traj.theta))) - THETA_MAX
        out.append((excursion, ctrl, ref, amp, lam, period, float(np.max(np.abs(traj.omega))) * TS))
    outside = sorted((row for row in out if row[0] > 1e-9), reverse=True)
    print(f"{len(outside)} of {len(grid)} runs leave |theta| <= theta_max by more than 1e-9 rad")
    print("by lambda:", dict(sorted(Counter(r[4] for r in outside).items())))
    print("by amplitude:", dict(sorted(Counter(r[3] for r in outside).items())))
    print("by reference:", dict(Counter(r[2] for r in outside)))
    print("\n| excursion (rad) | controller | reference | A (rad) | λ (1/s) | period (s) | max|ω|·Ts (rad) |")
    print("|---|---|---|---|---|---|---|")
    for exc, ctrl, ref, amp, lam, period, hold in outside[:10]:
        print(f"| {exc:.2e} | {ctrl} | {ref} | {amp:g} | {lam:g} | {period:g} | {hold:.1e} |")
    worst_ratio = max((r[0] / r[6] for r in outside), default=0.0)
    print(f"\nlargest excursion / (max|omega| Ts): {worst_ratio:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
