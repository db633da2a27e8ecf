"""``rcbf compare``: every controller on MuJoCo (with any effects) against the ideal linear model."""

from __future__ import annotations

import argparse
import json

from rcbf.cli import args as cli_args
from rcbf.cli.common import check_rerun_path, jsonable, progress_lines


def add_parser(sub) -> None:
    compare = sub.add_parser("compare", help="every controller on both backends: max |theta_mujoco - theta_linear|",
                             description="The paper's four controllers on MuJoCo and on the ideal linear model, "
                             "with and without the disturbance. With --effect, the effects act on MuJoCo only, "
                             "so the table shows what they change against the ideal model.")
    compare.add_argument("--json", action="store_true", help="print the differences as JSON")
    compare.add_argument("--rerun", help="save both backends' runs to FILE.rrd")
    compare.add_argument("--dt-sweep", action="store_true", help="also show the scaling with the physics timestep")
    compare.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                         help="an unmodelled effect on the MuJoCo runs (repeatable); see `rcbf effects`")
    cli_args.add_scenario(compare)
    cli_args.add_plant_and_gains(compare)
    cli_args.add_safety(compare)
    cli_args.add_physics(compare)
    # Against the exact model the reference step (0.1 ms: RK4 within 1e-11 rad) unless told otherwise.
    from rcbf.backends.mujoco.srv02 import PHYSICS_DT_S

    compare.set_defaults(physics_dt=PHYSICS_DT_S)


def cmd_compare(args: argparse.Namespace) -> int:
    from rcbf.paper.compare import DT_SWEEP_S, TARGET_RAD, compare_backends
    from rcbf.paper.tables import ORDER
    from rcbf.parts.effects import build_effects, parse_effects

    base = cli_args.spec_from_args(args, controller="rc", backend="mujoco")
    effects = parse_effects(args.effect)
    build_effects(effects, "mujoco", 0, base.plant, base.scenario.ts)  # check them before any run
    check_rerun_path(args.rerun)
    diffs, trajs = compare_backends(base, effects=effects, progress=None if args.json else progress_lines("compare"))
    sweep: dict = {}
    if args.dt_sweep:
        for dt in DT_SWEEP_S:
            d, _ = compare_backends(base, dt, effects=effects)
            sweep[f"{dt:g}"] = d
    if args.rerun:
        from rcbf.views import recording

        runs = [(f"/{be}/{case}/{c}", tr) for (be, case, c), tr in trajs.items()]
        recording.save_recording(args.rerun, runs)
    worst = max(v for case in diffs.values() for v in case.values())
    dt = base.backend_option("physics_dt_s")
    out = {"physics_dt_s": dt, "duration_s": args.duration, "effects": effects,
           "max_abs_theta_diff_rad": diffs, "worst_rad": worst, "target_rad": TARGET_RAD,
           "within_target": worst <= TARGET_RAD, "dt_sweep": sweep or None}
    if args.json:
        print(json.dumps(jsonable(out)))
        return 0
    what = f"MuJoCo with {', '.join(f'{k}={v}' for k, v in effects.items())}" if effects else "MuJoCo"
    print(f"max |theta_mujoco - theta_linear| over {args.duration:g} s, {what} against the ideal linear model, "
          f"physics dt {dt} s (rad)")
    print(f"{'controller':<10}{'no disturbance':>16}{'disturbance':>14}")
    for c in ORDER:
        print(f"{c:<10}{diffs['no_disturbance'][c]:>16.3e}{diffs['disturbance'][c]:>14.3e}")
    if effects:
        print(f"worst {worst:.3e} rad: the effects' size against the ideal model (the {TARGET_RAD:g} rad target "
              "is for the nominal model only)")
    else:
        verdict = "within" if worst <= TARGET_RAD else "OUTSIDE"
        print(f"worst {worst:.3e} rad: {verdict} the {TARGET_RAD:g} rad target")
    if sweep:
        print("\nscaling with the physics timestep (worst over controllers and cases):")
        for dt, d in sweep.items():
            print(f"  dt = {float(dt) * 1e3:g} ms: {max(v for case in d.values() for v in case.values()):.3e} rad")
    return 0
