"""``rcbf experiment``: design a safe identification experiment; write its plan; run it and write a measured run."""

from __future__ import annotations

import argparse
import json

from rcbf.cli.common import finite_float, prepare_output, whole_number


def add_parser(sub) -> None:
    from rcbf.backends import BACKENDS
    from rcbf.calibration.experiment import EXCITATIONS

    p = sub.add_parser(
        "experiment", help="design a safe identification experiment; run it and write a measured run",
        description="Design an experiment from the model's K and tau: broadband voltage (multisine, chirp or "
        "PRBS) around a position-holding PD, a slow dwell (Coulomb friction, backlash) and voltage steps, with "
        "the CBF keeping |theta| <= theta_max and the QP keeping |u| within the amplifier's range. Writes the "
        "plan (t,r,u_cmd CSV + controller settings JSON) and, with --out, runs it on a backend and writes a "
        "measured-run CSV (t,u,counts or t,u,theta).")
    p.add_argument("--plan", default="out/experiment-plan.csv", help="plan CSV (settings in PLAN.json)")
    p.add_argument("--out", default=None, help="run the plan and write the measured run here")
    p.add_argument("--excitation", default="multisine", choices=EXCITATIONS, help="the broadband phase")
    p.add_argument("--duration", type=finite_float("--duration"), default=40.0, help="length, s")
    p.add_argument("--theta-max", type=finite_float("--theta-max"), default=1.14, help="safe set, rad")
    p.add_argument("--u-limit", type=finite_float("--u-limit"), default=10.0, help="amplifier range, V")
    p.add_argument("--seed", type=whole_number("--seed"), default=0, help="seed (PRBS; noise effect)")
    p.add_argument("--backend", default="mujoco", choices=tuple(BACKENDS), help="where --out runs it")
    p.add_argument("--model", default=None, help="MJCF to design on and run (default: the shipped SRV02)")
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                   help="effects of the run, e.g. encoder_cpr=4096, noise_rad=4e-4 (see `rcbf effects`)")
    p.add_argument("--physics-dt", type=finite_float("--physics-dt"), default=1e-4, help="MuJoCo step, s")


def cmd_experiment(args: argparse.Namespace) -> int:
    from rcbf.backends.mujoco.srv02 import MODEL_PATH
    from rcbf.calibration.experiment import (
        ExperimentSettings,
        design_experiment,
        measured_columns,
        run_plan,
        write_plan,
    )
    from rcbf.calibration.measured import write_measured
    from rcbf.calibration.params import lumped_plant
    from rcbf.parts.effects import parse_effects

    prepare_output("--plan", args.plan)
    prepare_output("--out", args.out)
    effects = parse_effects(args.effect)
    plant = lumped_plant(args.model or MODEL_PATH)
    plan = design_experiment(plant, ExperimentSettings(duration_s=args.duration, excitation=args.excitation,
                                                       theta_max_rad=args.theta_max, u_limit_V=args.u_limit,
                                                       seed=args.seed))
    out = {"plan": args.plan, **plan.describe()}
    if args.out:
        traj = run_plan(plan, args.backend, args.model, effects, args.seed, args.physics_dt)
        cpr = int(effects.get("encoder_cpr", 0)) if not effects.get("noise_rad") else 0
        write_measured(args.out, **measured_columns(traj, cpr or None))
        out.update(measured=args.out, steps=int(traj.t.size), stop_reason=traj.stop_reason,
                   theta_peak_rad=float(abs(traj.theta).max()), u_peak_V=float(abs(traj.u).max()),
                   max_violation_rad=float(max(0.0, abs(traj.theta).max() - args.theta_max)))
    write_plan(args.plan, plan)
    print(json.dumps(out, indent=2))
    return 0
