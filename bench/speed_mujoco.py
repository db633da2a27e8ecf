"""Cost of the closed loop on MuJoCo against bare physics, measured in one run.

Run: .venv/bin/python bench/speed_mujoco.py [--duration 10] [--repeats 3] [--physics-dt 1e-4]
Measures wall time per simulated second of (a) the full rc-cbf loop on the MuJoCo backend and (b) bare
`mujoco.mj_step` over the same model, the same number of physics steps, grouped the same way (nstep per control
period), with the same constant voltage. Target (issue 3): ratio (a)/(b) <= 1.3. Best of the repeats, interleaved,
so both see the same machine load.
"""

from __future__ import annotations

import argparse
import time

import mujoco

from rcbf.backends.mujoco.backend import MujocoBackend, MujocoConfig
from rcbf.core.config import Scenario
from rcbf.runner import simulate


def bare_physics(duration_s: float, physics_dt_s: float) -> float:
    be = MujocoBackend(MujocoConfig(physics_dt_s=physics_dt_s))
    be.reset()
    m, d = be.model, be.data
    n_sub = round(be.ts / physics_dt_s)
    n = round(duration_s / be.ts)
    t0 = time.perf_counter()
    for _ in range(n):
        d.ctrl[0] = 1.0
        mujoco.mj_step(m, d, nstep=n_sub)
    return time.perf_counter() - t0


def closed_loop(duration_s: float, physics_dt_s: float) -> float:
    scen = Scenario(controller="rc-cbf", reference="cosine", disturbance="paper", duration_s=duration_s)
    t0 = time.perf_counter()
    simulate(scen, backend="mujoco", mujoco_kwargs={"physics_dt_s": physics_dt_s})
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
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
    print(f"ratio closed loop / bare physics: {lp / b:.3f} (target <= 1.3)")


if __name__ == "__main__":
    main()
