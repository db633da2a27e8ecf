"""The flags commands share (scenario, plant, gains, safe set, physics) and the RunSpec they describe."""

from __future__ import annotations

import argparse
import math

from rcbf.backends import BACKENDS
from rcbf.builder import RunSpec
from rcbf.cli.common import finite_float, whole_number
from rcbf.core.config import (
    DISTURBANCES,
    INJECTIONS,
    PAPER_AMPLITUDE,
    PAPER_DURATION,
    PAPER_KD,
    PAPER_KP,
    PAPER_LAMBDA,
    PAPER_PERIOD,
    PAPER_THETA_MAX,
    PAPER_TS,
    REFERENCES,
    CBFParams,
    ControllerParams,
    PlantParams,
    Scenario,
)
from rcbf.core.controllers import CONTROLLER_ALIASES, CONTROLLERS
from rcbf.core.filters import FILTERS
from rcbf.parts.remedies import REMEDIES


def controller_names() -> list[str]:
    """Every name ``--controller`` takes (besides user code), from the registry."""
    return [*CONTROLLERS, *CONTROLLER_ALIASES]


def add_scenario(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario")
    g.add_argument("--reference", default="paper", choices=REFERENCES,
                   help="reference shape; paper = our reconstruction of the paper's Fig. 6 (-A cos)")
    g.add_argument("--reference-file", default="", help="CSV with one period of samples (for --reference csv)")
    g.add_argument("--amplitude", type=finite_float("--amplitude"), default=PAPER_AMPLITUDE,
                   help="reference amplitude A, rad")
    g.add_argument("--period", type=finite_float("--period"), default=PAPER_PERIOD, help="reference period, s")
    g.add_argument("--ramp-fraction", type=finite_float("--ramp-fraction"), default=0.25,
                   help="for --reference trapezoid: fraction of the half period spent ramping")
    g.add_argument("--disturbance", default="none", choices=DISTURBANCES,
                   help="paper: d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t) V")
    g.add_argument("--injection", default="input", choices=INJECTIONS,
                   help="where the disturbance enters: the plant's input voltage or the measured angle")
    g.add_argument("--duration", type=finite_float("--duration"), default=PAPER_DURATION, help="simulated time, s")
    g.add_argument("--ts", type=finite_float("--ts"), default=PAPER_TS, help="control period (the hold), s")


def add_plant_and_gains(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("design model and the paper's gains")
    g.add_argument("--K", type=finite_float("--K"), default=PlantParams().K, help="plant gain, rad/(V s)")
    g.add_argument("--tau", type=finite_float("--tau"), default=PlantParams().tau, help="time constant, s")
    g.add_argument("--design-model", default="paper", choices=("paper", "model"),
                   help="design the RC and CBF on --K/--tau (paper) or on the K and tau of --model's MJCF (model: "
                        "its lumped Am/Bv and Jeq/Bv, e.g. a calibrated twin)")
    g.add_argument("--kp", type=finite_float("--kp"), default=PAPER_KP, help="PD proportional gain, V/rad")
    g.add_argument("--kd", type=finite_float("--kd"), default=PAPER_KD, help="PD derivative gain, V s/rad")
    g.add_argument("--pd-filter", type=finite_float("--pd-filter"), default=0.0,
                   help="derivative filter time constant, s (0 = the paper's pure backward difference)")


def add_safety(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("safe set and the CBF filters")
    g.add_argument("--theta-max", type=finite_float("--theta-max"), default=PAPER_THETA_MAX,
                   help="position limit |theta| <= theta_max, rad (the safety metrics use it on every run)")
    g.add_argument("--lambda", dest="lambda_", type=finite_float("--lambda"), default=PAPER_LAMBDA,
                   help="CBF poles p1 = p2 = lambda, 1/s")
    g.add_argument("--omega-max", type=finite_float("--omega-max"), default=math.inf,
                   help="velocity limit |omega| <= omega_max, rad/s (a relative-degree-1 barrier; inf: none)")
    g.add_argument("--lambda-omega", type=finite_float("--lambda-omega"), default=None,
                   help="pole of the velocity barrier, 1/s (default: --lambda)")
    g.add_argument("--u-min", type=finite_float("--u-min"), default=-math.inf, help="lower input bound in the QP, V")
    g.add_argument("--u-max", type=finite_float("--u-max"), default=math.inf, help="upper input bound in the QP, V")
    g.add_argument("--disturbance-bound", type=finite_float("--disturbance-bound"), default=0.0,
                   help="peak input disturbance D that sampled-cbf is made robust to, V")


def add_physics(p: argparse.ArgumentParser, dt_check: bool = True) -> None:
    """The backends' own options (from their registry entries: MuJoCo's physics step, integrator, model file),
    and --no-dt-check."""
    g = p.add_argument_group("backend options")
    seen: set[str] = set()
    for name in BACKENDS.names():
        for opt in BACKENDS[name].options:
            if opt.flag not in seen:
                seen.add(opt.flag)
                default = "" if opt.default is None else f"; default {opt.default}"
                g.add_argument(opt.flag, dest=_dest(opt.flag), default=None,
                               help=f"{opt.help} (--backend {name}{default})")
    if dt_check:
        g.add_argument("--no-dt-check", dest="dt_check", action="store_false",
                       help="skip the check of the physics step (the same run at half the step, compared)")


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def backend_options(args: argparse.Namespace, backend: str | None = None) -> dict[str, object]:
    """The backend options given on the command line (a flag left out takes the backend's default)."""
    backend = backend or getattr(args, "backend", "linear")
    given = {}
    for name in BACKENDS.names():
        for opt in BACKENDS[name].options:
            value = getattr(args, _dest(opt.flag), None)
            if value is not None:
                given[opt.name] = value
    return given


def add_run_choice(p: argparse.ArgumentParser, controller_default: str | None = "rc-cbf") -> None:
    """--controller, --filter, --backend, --effect, --remedy, --seed."""
    g = p.add_argument_group("what runs")
    names = ", ".join(controller_names())
    if controller_default is not None:
        g.add_argument("--controller", default=controller_default,
                       help=f"{names}, or your own as FILE.py:NAME or package.module:NAME (a class or factory "
                            "whose object has step(obs) -> volts)")
        g.add_argument("--filter", default=None,
                       help=f"{', '.join(FILTERS)}, or your own as FILE.py:NAME or package.module:NAME (a class or "
                            "factory whose object has filter(u_nom, obs)) (default: cbf for the -cbf names, else none)")
    g.add_argument("--backend", default="linear", choices=tuple(BACKENDS), help="the plant")
    g.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                   help="an unmodelled effect (repeatable); see `rcbf effects`")
    g.add_argument("--remedy", default="none",
                   help=f"none, or remedies joined by + from {', '.join(REMEDIES)} (README, Robustness)")
    g.add_argument("--seed", type=whole_number("--seed"), default=0, help="seed of random effects (noise)")


def spec_from_args(args: argparse.Namespace, **overrides) -> RunSpec:
    """The RunSpec the shared flags describe (validated: a bad value is a one-line ConfigError)."""
    scen = Scenario(reference=args.reference, amplitude_rad=args.amplitude, period_s=args.period,
                    disturbance=args.disturbance, injection=args.injection, duration_s=args.duration, ts=args.ts,
                    ramp_fraction=args.ramp_fraction, csv_path=args.reference_file)
    cbf = CBFParams(lambda_=args.lambda_, theta_max_rad=args.theta_max, u_min_V=args.u_min, u_max_V=args.u_max,
                    omega_max_rad_s=args.omega_max, lambda_omega=args.lambda_omega,
                    disturbance_bound_V=args.disturbance_bound)
    fields = dict(
        scenario=scen,
        plant=_design_plant(args),
        gains=ControllerParams(kp=args.kp, kd=args.kd, pd_filter_s=args.pd_filter),
        cbf=cbf,
        backend=getattr(args, "backend", "linear"),
        effects=_effects(getattr(args, "effect", [])),
        remedy=getattr(args, "remedy", "none"),
        seed=getattr(args, "seed", 0),
        backend_options=backend_options(args, overrides.get("backend")),
    )
    if hasattr(args, "controller"):
        fields.update(controller=args.controller, filter=args.filter)
    fields.update(overrides)
    return RunSpec(**fields)


def _design_plant(args: argparse.Namespace) -> PlantParams:
    if getattr(args, "design_model", "paper") == "model":
        from rcbf.backends.mujoco.srv02 import MODEL_PATH
        from rcbf.calibration.params import lumped_plant

        return lumped_plant(args.model or MODEL_PATH)
    return PlantParams(K=args.K, tau=args.tau)


def _effects(specs: list[str]) -> dict[str, object]:
    from rcbf.parts.effects import parse_effects

    return parse_effects(specs)
