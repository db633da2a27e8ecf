"""`rcbf compare`: every controller on the MuJoCo and the linear backend; how far apart the two shafts go."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from rcbf.core.config import CBFParams, ControllerParams, PlantParams, Scenario
from rcbf.core.trajectory import Trajectory
from rcbf.paper.tables import ORDER
from rcbf.runner import simulate

TARGET_RAD = 1e-6  # issue 3: nominal MuJoCo model within 1e-6 rad of the linear one over 20 s
DT_SWEEP_S = (5e-4, 1e-4, 2e-5)


def compare_backends(
    scenario_for, plant: PlantParams, ctrl: ControllerParams, cbf: CBFParams, physics_dt_s: float = 1e-4,
    progress: bool = False, model_path: str | None = None,
) -> tuple[dict, dict[tuple[str, str, str], Trajectory]]:
    """Run each controller with and without disturbance on both backends.

    Returns (differences, trajectories): differences[case][controller] = max |theta_mujoco - theta_linear| in
    rad; trajectories keyed (backend, case, controller).
    """
    diffs: dict = {}
    trajs: dict = {}
    for case, dist in (("no_disturbance", "none"), ("disturbance", "paper")):
        for c in ORDER:
            scen: Scenario = scenario_for(c, dist)
            lin = simulate(scen, plant, ctrl, cbf, backend="linear")
            kw = {"physics_dt_s": physics_dt_s, **({"model_path": model_path} if model_path else {})}
            mj = simulate(scen, plant, ctrl, cbf, backend="mujoco", mujoco_kwargs=kw)
            trajs[("linear", case, c)] = lin
            trajs[("mujoco", case, c)] = mj
            diffs.setdefault(case, {})[c] = float(np.max(np.abs(mj.theta - lin.theta)))
            if progress and sys.stderr.isatty():
                print(f"\r{case} {c} done      ", end="", file=sys.stderr, flush=True)
    if progress and sys.stderr.isatty():
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
    return diffs, trajs


def cmd_compare(args: argparse.Namespace) -> int:
    from rcbf.cli.main import _params, _scenario, check_rerun_path

    plant, ctrl, cbf = _params(args)
    _scenario(args, "rc")
    check_rerun_path(args.rerun)
    def scenario_for(c, dist):
        return _scenario(args, c, dist)
    diffs, trajs = compare_backends(scenario_for, plant, ctrl, cbf, args.physics_dt, progress=not args.json,
                                    model_path=args.model)
    sweep: dict = {}
    if args.dt_sweep:
        for dt in DT_SWEEP_S:
            d, _ = compare_backends(scenario_for, plant, ctrl, cbf, dt, model_path=args.model)
            sweep[f"{dt:g}"] = d
    if args.rerun:
        from rcbf.views import recording

        runs = [(f"/{be}/{case}/{c}", tr) for (be, case, c), tr in trajs.items()]
        recording.save_recording(args.rerun, runs)
    worst = max(v for case in diffs.values() for v in case.values())
    out = {"physics_dt_s": args.physics_dt, "duration_s": args.duration, "max_abs_theta_diff_rad": diffs,
           "worst_rad": worst, "target_rad": TARGET_RAD, "within_target": worst <= TARGET_RAD,
           "dt_sweep": sweep or None}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"max |theta_mujoco - theta_linear| over {args.duration:g} s, physics dt {args.physics_dt:g} s (rad)")
    print(f"{'controller':<10}{'no disturbance':>16}{'disturbance':>14}")
    for c in ORDER:
        print(f"{c:<10}{diffs['no_disturbance'][c]:>16.3e}{diffs['disturbance'][c]:>14.3e}")
    verdict = "within" if worst <= TARGET_RAD else "OUTSIDE"
    print(f"worst {worst:.3e} rad: {verdict} the {TARGET_RAD:g} rad target")
    if sweep:
        print("\nscaling with the physics timestep (worst over controllers and cases):")
        for dt, d in sweep.items():
            print(f"  dt = {float(dt) * 1e3:g} ms: {max(v for case in d.values() for v in case.values()):.3e} rad")
    return 0
