"""`rcbf identify`: identify K and tau from a backend (with any effects on) and plot the Bode fit."""

from __future__ import annotations

import argparse
import json

from rcbf.core.config import PAPER_TS, ConfigError, PlantParams


def identify_backend(
    backend_name: str, effects: list[str] | dict, physics_dt_s: float = 1e-4, seed: int = 0,
    model_path: str | None = None,
):
    """Identify K and tau (frequency and step methods) of a backend with the given effects.

    Loop-level actuator effects (delay, saturation) are applied in front of the plant, so what is identified is
    what the controller drives. Returns (frequency_result, step_result).
    """
    from rcbf.core.config import CBFParams
    from rcbf.paper.identify import identify
    from rcbf.robustness.effects import build_effects

    fx = build_effects(effects, backend_name, seed=seed, plant=PlantParams(), ts=PAPER_TS, cbf=CBFParams())

    def make():
        be = fx.backend(backend_name, PlantParams(), PAPER_TS, physics_dt_s, model_path)
        return _WithActuator(be, fx.actuator) if fx.actuator is not None else be

    return identify(make(), method="frequency"), identify(make(), method="step")


class _WithActuator:
    """A backend seen through actuator effects (delay, saturation)."""

    def __init__(self, backend, actuator):
        self._b, self._a = backend, actuator
        self.name, self.ts = backend.name, backend.ts

    def reset(self):
        self._a.reset()
        return self._b.reset()

    def step(self, voltage_V: float):
        return self._b.step(self._a.apply(voltage_V))


def cmd_identify(args: argparse.Namespace) -> int:
    from rcbf.cli.main import UsageError, _prepare_output
    from rcbf.paper.identify import plot_bode

    if args.backend not in ("linear", "mujoco"):
        raise UsageError(f"--backend must be one of linear, mujoco (got {args.backend!r})")
    plot = args.plot
    _prepare_output("--plot", plot)
    try:
        freq, step = identify_backend(args.backend, args.effect, args.physics_dt, model_path=args.model)
    except ValueError as ex:
        raise ConfigError(str(ex)) from None
    if plot:
        plot_bode(freq, plot)
    out = {
        "backend": args.backend,
        "effects": args.effect,
        "target": {"K": freq.K_target, "tau": freq.tau_target},
        "frequency": {"K": freq.K, "tau": freq.tau, "K_error_rel": freq.K_error_rel,
                      "tau_error_rel": freq.tau_error_rel},
        "step": {"K": step.K, "tau": step.tau, "K_error_rel": step.K_error_rel, "tau_error_rel": step.tau_error_rel},
        "plot": plot or None,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"identified from the {args.backend} backend (target K = {freq.K_target}, tau = {freq.tau_target} s)")
        for name, r in (("stepped sines", freq), ("voltage step", step)):
            print(f"  {name:<14} K = {r.K:.6f} rad/(V s) ({r.K_error_rel:+.2e})   "
                  f"tau = {r.tau:.6f} s ({r.tau_error_rel:+.2e})")
        if plot:
            print(f"  Bode plot: {plot}")
    return 0
