"""``rcbf identify``: K and tau of a backend (with any effects on) from stepped sines and a step; a Bode plot."""

from __future__ import annotations

import argparse
import json

from rcbf.cli import args as cli_args
from rcbf.cli.common import prepare_output, warn
from rcbf.core.config import ConfigError


def add_parser(sub) -> None:
    from rcbf.backends import BACKENDS

    ident = sub.add_parser(
        "identify", help="identify K and tau from a backend",
        description="Drive a backend open loop (stepped sines 0.5-30 Hz, and a voltage step) through its own "
        "step() and fit K/(s(tau s+1)). The default backend is mujoco (unlike run's linear): identifying the "
        "linear model only returns its own K and tau, which checks the method, not the plant.")
    ident.add_argument("--backend", default="mujoco", choices=tuple(BACKENDS), help="the plant to identify")
    ident.add_argument("--json", action="store_true", help="print the results as JSON")
    ident.add_argument("--plot", default="out/identify-bode.png", help="Bode plot PNG ('' for none)")
    ident.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                       help="an unmodelled effect (repeatable); see `rcbf effects`")
    cli_args.add_physics(ident, dt_check=False)


def cmd_identify(args: argparse.Namespace) -> int:
    from rcbf.backends import backend_type
    from rcbf.builder import RunSpec
    from rcbf.cli.args import backend_options
    from rcbf.paper.identify import FIT_WARN_REL, identify_backend, plot_bode
    from rcbf.parts.effects import parse_effects

    options = backend_options(args)
    if backend_type(args.backend).option("physics_dt_s"):  # identified at the reference step unless told
        from rcbf.backends.mujoco.srv02 import PHYSICS_DT_S  # 0.1 ms: RK4 within 1e-11 rad of the exact ZOH

        options.setdefault("physics_dt_s", PHYSICS_DT_S)
    spec = RunSpec(controller="pd", backend=args.backend, effects=parse_effects(args.effect), backend_options=options)
    plot = args.plot or None
    prepare_output("--plot", plot)
    try:
        results = identify_backend(spec)
    except ValueError as ex:
        raise ConfigError(str(ex)) from None
    freq, step = results["frequency"], results["step"]
    if plot:
        plot_bode(freq, plot)

    def summary(r) -> dict:
        return {"K": r.K, "tau": r.tau, "K_error_rel": r.K_error_rel, "tau_error_rel": r.tau_error_rel,
                "fit_residual_rel": r.fit_residual_rel}

    out = {"backend": args.backend, "effects": dict(spec.effects), "target": {"K": freq.K_target,
           "tau": freq.tau_target}, "frequency": summary(freq), "step": summary(step), "plot": plot,
           "fit_warn_rel": FIT_WARN_REL}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"identified from the {args.backend} backend (target K = {freq.K_target}, tau = {freq.tau_target} s)")
        for name, r in (("stepped sines", freq), ("voltage step", step)):
            print(f"  {name:<14} K = {r.K:.6f} rad/(V s) (rel. error {r.K_error_rel:+.2e})   "
                  f"tau = {r.tau:.6f} s (rel. error {r.tau_error_rel:+.2e})   fit residual {r.fit_residual_rel:.1e}")
        if plot:
            print(f"  Bode plot: {plot}")
    for name, r in (("stepped sines", freq), ("voltage step", step)):
        if not r.fit_residual_rel <= FIT_WARN_REL:
            warn(f"the {name} fit leaves a relative residual of {r.fit_residual_rel:.2g} (> {FIT_WARN_REL:g}): "
                 "this backend is not a first-order K/(s(tau s+1)), so K and tau describe it poorly")
    return 0
