"""How converged the headline robustness numbers are: each case at the physics step, half and a quarter of it.

The robustness sweep runs MuJoCo at 0.1 ms. Effects with impacts (backlash: a tooth contact modelled as a stiff
joint limit whose time constant scales with the physics step) or a lightly damped mode can change with the
step. This runs the cases behind the README's headline table at 0.1, 0.05 and 0.025 ms and prints, per case,
the continuous-time violation (between samples included) at each step as a range, flagging a finding whose
spread exceeds CONVERGED (relative to its largest value). About four minutes.

Run: .venv/bin/python bench/robustness_spread.py [--duration 20]
"""

from __future__ import annotations

import argparse
import math
import sys

from rcbf.builder import RunSpec, simulate
from rcbf.core.config import Scenario
from rcbf.core.metrics import compute_metrics
from rcbf.parts.remedies import paper_disturbance_peak_V

DTS = (1e-4, 5e-5, 2.5e-5)  # s: the sweep's physics step, half and a quarter of it
CONVERGED = 0.10  # a range within 10 % of its largest value counts as converged
DEG = math.pi / 180
# (label, controller, filter, effects, remedy): the headline cases of README "Robustness". "sampled-cbf D" is
# sampled-cbf told the disturbance's peak (D = 0.44 V, the paper's d(t)).
CASES = (
    ("delay 2 samples", "rc", "cbf", {"delay_samples": 2}, "none"),
    ("delay 3 samples", "pd", "cbf", {"delay_samples": 3}, "none"),
    ("backlash 0.25 deg", "rc", "cbf", {"backlash_rad": 0.25 * DEG}, "none"),
    ("backlash 0.5 deg", "rc", "cbf", {"backlash_rad": 0.5 * DEG}, "none"),
    ("backlash 1 deg", "rc", "cbf", {"backlash_rad": 1.0 * DEG}, "none"),
    ("backlash 0.5 deg, PD-CBF", "pd", "cbf", {"backlash_rad": 0.5 * DEG}, "none"),
    ("backlash 1 deg, margin", "rc", "cbf", {"backlash_rad": 1.0 * DEG}, "margin"),
    ("backlash 0.25 deg, sampled-cbf", "rc", "sampled-cbf", {"backlash_rad": 0.25 * DEG}, "none"),
    ("backlash 0.25 deg, sampled-cbf D", "rc", "sampled-cbf D", {"backlash_rad": 0.25 * DEG}, "none"),
    ("backlash 0.5 deg, sampled-cbf D", "rc", "sampled-cbf D", {"backlash_rad": 0.5 * DEG}, "none"),
    ("backlash 1 deg, sampled-cbf D, margin", "rc", "sampled-cbf D", {"backlash_rad": 1.0 * DEG}, "margin"),
    ("compliance 5 N m/rad", "rc", "cbf", {"gear_stiffness_Nm_per_rad": 5.0}, "none"),
    ("observer velocity", "rc", "cbf", {"velocity": "observer"}, "none"),
    ("realistic loop", "rc", "cbf", {"encoder_cpr": 4096, "velocity": "diff", "delay_samples": 1,
                                     "voltage_limit_V": 10.0}, "none"),
    ("tau x 2", "rc", "cbf", {"tau_scale": 2.0}, "none"),
    ("encoder 256 counts", "rc", "cbf", {"encoder_cpr": 256}, "none"),
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--only", default="", help="run only the cases whose label contains this")
    args = ap.parse_args()
    scen = Scenario(disturbance="paper", duration_s=args.duration)
    print("| case | max violation (rad) at 0.1 / 0.05 / 0.025 ms | range | converged |")
    print("|---|---|---|---|")
    for label, ctrl, flt, fx, remedy in CASES:
        if args.only not in label:
            continue
        values = []
        bound = paper_disturbance_peak_V() if flt.endswith(" D") else 0.0
        for dt in DTS:
            print(f"rcbf: {label} at {dt * 1e3:g} ms", file=sys.stderr, flush=True)
            traj = simulate(RunSpec(controller=ctrl, filter=flt.removesuffix(" D"), backend="mujoco", scenario=scen,
                                    effects=fx, remedy=remedy).replace(physics_dt_s=dt, disturbance_bound_V=bound))
            m = compute_metrics(traj)
            values.append(m["max_violation_rad"] if not traj.diverged else math.inf)
        finite = [v for v in values if math.isfinite(v)]
        lo, hi = (min(finite), max(finite)) if finite else (math.inf, math.inf)
        spread = (hi - lo) / hi if hi > 0 and math.isfinite(hi) else 0.0
        if not finite:
            ok = "yes (diverges at every step)"
        elif len(finite) < len(values):
            ok = "**no** (diverges at some steps only)"
        else:
            ok = "yes" if spread <= CONVERGED else f"**no** ({spread:.0%})"
        cells = " / ".join("diverged" if not math.isfinite(v) else f"{v:.3g}" for v in values)
        print(f"| {label} | {cells} | {lo:.3g} to {hi:.3g} | {ok} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
