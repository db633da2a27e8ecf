"""The README's backlash claims re-measured as ensembles (rcbf.robustness.ensemble), one table.

Run: .venv/bin/python bench/backlash_ensembles.py [--workers 2] [--out bench/results/backlash_ensembles.md]
Each case is the paper's (-A cos reference, its disturbance, 20 s) on MuJoCo at the auto step, run as a sweep
case is: member 0 at the auto step (0.2 ms, half the tooth contact's time constant), then the ensemble of 2 steps
x 4 seeded sub-count perturbations. Cells: how many members leave the safe set, the range and median of the
violation over continuous time (mrad), the range of RMS-ESS (deg).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from rcbf.robustness.ensemble import describe
from rcbf.robustness.sweep import run_local

ROOT = Path(__file__).resolve().parents[1]
DEG = math.radians
CASES = [
    ("rc-cbf", None, 0.25, "none"), ("rc-cbf", None, 0.5, "none"), ("rc-cbf", None, 1.0, "none"),
    ("pd-cbf", None, 0.5, "none"), ("pd-cbf", None, 1.0, "none"), ("rc-cbf", None, 1.0, "margin"),
    ("rc", "sampled-cbf", 0.25, "none"), ("rc", "sampled-cbf", 0.5, "none"),
]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "bench/results/backlash_ensembles.md"))
    a = p.parse_args()
    cases = []
    for i, (ctrl, flt, deg, remedy) in enumerate(CASES):
        case = {"case_id": f"b{i}", "controller": ctrl, "effects": {"backlash_rad": DEG(deg)}, "remedy": remedy,
                "disturbance": "paper", "reference": "paper", "duration_s": 20.0}
        if flt:
            case["filter"] = flt
        cases.append(case)
    rows = {r["case_id"]: r for r in run_local(cases, a.workers)}
    lines = ["# Backlash as ensembles (8 members: 2 physics steps x 4 seeded perturbations of 1e-9 rad)", "",
             "| controller | backlash | remedy | ensemble | median violation (mrad) | RMS-ESS (deg) | member 0 "
             "(mrad) | physics dt (ms) |", "|---|---|---|---|---|---|---|---|"]
    for i, (ctrl, flt, deg, remedy) in enumerate(CASES):
        r = rows[f"b{i}"]
        if r.get("error"):
            lines.append(f"| {ctrl} {flt or ''} | {deg} deg | {remedy} | error: {r['error']} | | | | |")
            continue
        rms = (f"{r['rms_ess_deg_min']:.3g}-{r['rms_ess_deg_max']:.3g}" if r.get("rms_ess_deg_min") is not None
               else "not settled")
        lines.append(f"| {ctrl}{'+' + flt if flt else ''} | {deg} deg | {remedy} | {describe(r)} | "
                     f"{r['max_violation_rad_median'] * 1e3:.3g} | {rms} | {r['max_violation_rad'] * 1e3:.3g} | "
                     f"{float(r['physics_dt_s']) * 1e3:.3g} |")
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
