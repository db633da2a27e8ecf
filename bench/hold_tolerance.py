"""Why an explicit ``--physics-dt 1e-4`` run warns "not converged": which part of the half-step spread is over.

Each case runs at 0.1 ms and 0.05 ms, with the hold extremes taken at the physics steps only (what an explicit
step does) and refined between them by a cubic Hermite per physics step (what ``auto`` does), and prints each
part of the spread (rcbf.robustness.spread.compare) against the tolerance and against one encoder count. About a
minute.

Run: .venv/bin/python bench/hold_tolerance.py [--out bench/results/hold_tolerance.md]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from rcbf.backends.mujoco.timestep import NUMERICAL_TOLERANCE_RAD
from rcbf.builder import RunSpec, build
from rcbf.robustness.spread import compare

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-4
COUNT_RAD = 2 * math.pi / 4096
CASES = (("rc-cbf", {}), ("pd-cbf", {}), ("rc", {}), ("rc-cbf", {"delay_samples": 1}))


def _run(spec: RunSpec, refine: bool):
    run = build(spec)
    run.backend._refine = refine
    return run.simulate()


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", default=str(ROOT / "bench/results/hold_tolerance.md"))
    a = p.parse_args()
    lines = [f"# Half-step spread at an explicit {DT * 1e3:g} ms step: the angle and the hold extremes", "",
             f"Tolerance {NUMERICAL_TOLERANCE_RAD:g} rad (x the run's largest angle above 1 rad); one encoder count "
             f"{COUNT_RAD:.3g} rad. 20 s, the paper's scenario with its disturbance.", "",
             "| controller | effects | theta at the samples (rad) | hold extremes, at the physics steps (rad) | "
             "hold extremes, refined (rad) | bound \\|theta''\\| h^2/8 (rad) | converged unrefined / refined |",
             "|---|---|---|---|---|---|---|"]
    for controller, effects in CASES:
        spec = RunSpec(controller=controller, backend="mujoco", effects=effects).replace(physics_dt_s=DT)
        half = spec.replace(physics_dt_s=DT / 2)
        raw = compare(_run(spec, False), _run(half, False), DT)
        a0 = _run(spec, True)
        ref = compare(a0, _run(half, True), DT)
        acc = float(np.max(np.abs(np.diff(a0.omega)))) / a0.ts  # |theta''| averaged over a control step
        lines.append(f"| {controller} | {effects or 'nominal'} | {raw['theta_rad']:.2g} | "
                     f"{raw['theta_hold_rad']:.2g} | {ref['theta_hold_rad']:.2g} | {acc * DT**2 / 8:.2g} | "
                     f"{'yes' if raw['within_tolerance'] else 'no'} / {'yes' if ref['within_tolerance'] else 'no'} |")
        print(lines[-1], flush=True)
    Path(a.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
