"""Cost of the closed loop on MuJoCo against bare physics, measured in one run.

Run: .venv/bin/python bench/speed_mujoco.py [--duration 10] [--repeats 5] [--physics-dt 1e-4]
Measures wall time per simulated second of (a) the full rc-cbf loop on the MuJoCo backend (with the extremes
between samples it reports) and (b) bare `mujoco.mj_step` on the shipped MJCF as it is (no sensors added), the
same number of physics steps grouped the same way (nstep per control period), a constant voltage. Target: ratio
(a)/(b) <= 1.2. Best of the repeats, interleaved, so both see the same machine load.
"""

from __future__ import annotations

import argparse
import time

import mujoco

from rcbf.backends.mujoco.srv02 import MODEL_PATH
from rcbf.builder import RunSpec, build
from rcbf.core.config import PAPER_TS, Scenario


def bare_physics(duration_s: float, physics_dt_s: float) -> float:
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    m.opt.timestep = physics_dt_s
    d = mujoco.MjData(m)
    n_sub = round(PAPER_TS / physics_dt_s)
    n = round(duration_s / PAPER_TS)
    t0 = time.perf_counter()
    for _ in range(n):
        d.ctrl[0] = 1.0
        mujoco.mj_step(m, d, nstep=n_sub)
    return time.perf_counter() - t0


def closed_loop(duration_s: float, physics_dt_s: float) -> float:
    run = build(RunSpec(controller="rc-cbf", backend="mujoco", backend_options={"physics_dt_s": physics_dt_s},
                        scenario=Scenario(reference="cosine", disturbance="paper", duration_s=duration_s)))
    t0 = time.perf_counter()
    run.simulate()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--physics-dt", type=float, default=1e-4)
    args = ap.parse_args()
    loop, bare = [], []
    for _ in range(args.repeats):
        bare.append(bare_physics(args.duration, args.physics_dt))
        loop.append(closed_loop(args.duration, args.physics_dt))
    b, lp = min(bare), min(loop)
    print(f"physics dt {args.physics_dt:g} s, {args.duration:g} s simulated, best of {args.repeats}")
    for label, wall in (("bare mj_step      ", b), ("rc-cbf closed loop", lp)):
        per_s = wall / args.duration * 1e3
        print(f"{label}: {per_s:8.2f} ms wall per simulated s ({args.duration / wall:6.1f}x real time)")
    print(f"ratio closed loop / bare physics: {lp / b:.3f} (target <= 1.2); "
          f"per repeat: {', '.join(f'{x / y:.3f}' for x, y in zip(loop, bare, strict=True))}")


if __name__ == "__main__":
    main()
