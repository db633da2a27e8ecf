"""Remedies for the safety failures the robustness sweep finds (beyond the paper). See README "Robustness".

- ``predictive``: the CBF acts on the state predicted at the instant the command will reach the plant. With a
  computation/actuation delay of d samples, the command computed at t_k is applied over [t_(k+d), t_(k+d+1));
  the paper's filter checks it against the state at t_k, which is d samples stale. The predictor rolls the
  design model forward through the d commands already queued (all known to the controller, clipped like the
  amplifier clips them): x_hat(k+d) = Ad^d x(k) + sum_i Ad^(d-1-i) Bd u_queued(i).
- ``rc-freeze``: keep the RC memory from learning what the safety filter removed. At a step where the filter
  changed the command, the RC's learning input for that sample is set to zero, so the internal model repeats
  the previous period there instead of accumulating an error the filter will not let it correct (windup).
- ``margin``: a robust margin for the bounded input disturbance. For h'' + 2 lambda h' + lambda^2 h >= -(K/tau)D
  the barrier settles no lower than -K D / (tau lambda^2); tightening theta_max by that keeps |theta| <= theta_max
  in continuous time for any input disturbance of peak D (here D = the paper's d(t) peak).
- ``delay-rc``: design the RC's compensator on the plant with the delay, L = 1/Ps~ with
  Ps~ = C P z^-d / (1 + C P z^-d) (paper Table 1 steps 5-7 on the delayed plant; nL grows by d). The paper's
  L = 1/Ps leaves ||(1 - L Ps~) Q|| = 2.7 at d = 2, so its RC diverges; with the delay in the design the norm
  is 0 again. The delay is a property of the controller's own hardware, so it is known at design time.
- Combinations join names with ``+`` (e.g. ``predictive+rc-freeze``), in any order; each acts at its own stage.

Each remedy is a composition, not a hook threaded through the runner: it changes the safe-set settings
(``margin``), the design context (``delay-rc``), or wraps the controller (``rc-freeze``) or the filter
(``predictive``). The run builder (:mod:`rcbf.builder`) applies them in that order.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from rcbf.core.config import CBFParams, ConfigError, PlantParams
from rcbf.core.context import Context
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import Controller, FilterResult, Observation, SafetyFilter
from rcbf.core.references import paper_disturbance
from rcbf.core.registry import Registry
from rcbf.parts.effects import Delay, EffectSet, Saturation


def disturbance_margin_rad(plant: PlantParams, cbf: CBFParams, d_peak_V: float) -> float:
    """K D / (tau lambda^2): how far a constant input disturbance D can hold the barrier below zero."""
    return plant.K * d_peak_V / (plant.tau * cbf.lambda_**2)


def paper_disturbance_peak_V() -> float:
    """Peak of d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t) over one 2 s period (sampled finely)."""
    t = np.linspace(0.0, 2.0, 200001)
    return float(np.max(np.abs(paper_disturbance(t))))


class PredictiveFilter:
    """Wraps a safety filter: it certifies the command at the state predicted for when the command takes effect.

    The design model is rolled forward through the commands already queued in the loop's delay (clipped as the
    amplifier clips them); the inner filter then sees that state as its observation.
    """

    def __init__(self, inner: SafetyFilter, delay: Delay, plant: PlantParams, ts: float,
                 limit_V: float = math.inf) -> None:
        self.inner, self.delay, self.limit_V = inner, delay, limit_V
        d = discretize_zoh(continuous_model(plant), ts)
        self._Ad, self._Bd = d.A, d.B[:, 0]

    def reset(self) -> None:
        reset = getattr(self.inner, "reset", None)
        if reset is not None:
            reset()

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        limit = self.limit_V
        x = np.array([obs.y, obs.omega])
        for u in self.delay.queue:
            x = self._Ad @ x + self._Bd * min(max(u, -limit), limit)
        return self.inner.filter(u_nom, obs._replace(y=float(x[0]), omega=float(x[1])))


class FreezeOnFilter:
    """Wraps the paper's RC controller: where the filter changed the command, the RC forgets that sample's input."""

    def __init__(self, inner: Controller) -> None:
        rc = getattr(inner, "rc", None)
        if rc is None or not hasattr(rc, "forget_last"):
            raise ConfigError("--remedy rc-freeze needs a controller with the paper's plug-in RC (rc, rc-cbf)")
        self.inner, self._rc = inner, rc
        self.signals = tuple(getattr(inner, "signals", ()))

    def __getattr__(self, name: str):  # the inner controller's signals (u_rc) and attributes
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, obs: Observation) -> float:
        return self.inner.step(obs)

    def after_filter(self, result: FilterResult) -> None:
        if result.active_upper or result.active_lower:
            self._rc.forget_last()


NO_LOOP_DELAY = "the loop has no delay stage (--effect delay_samples=N)"


class Remedy:
    """A fix beyond the paper. Each stage returns its input unchanged unless the remedy acts there."""

    name = ""
    acts_on_filter = False  # True: it changes only the safety filter, so without one it would do nothing

    def cbf(self, cbf: CBFParams, ctx: Context, fx: EffectSet) -> CBFParams:
        return cbf

    def context(self, ctx: Context, fx: EffectSet) -> Context:
        return ctx

    def controller(self, controller: Controller, ctx: Context, fx: EffectSet) -> Controller:
        return controller

    def filter(self, flt: SafetyFilter | None, ctx: Context, fx: EffectSet) -> SafetyFilter | None:
        return flt

    def idle_reason(self, fx: EffectSet) -> str:
        """Why this remedy changes nothing in a loop with effects ``fx`` ("" when it acts)."""
        return ""


class Margin(Remedy):
    """Tighten theta_max by K D/(tau lambda^2), D = the paper's disturbance peak (see the module docstring)."""

    name = "margin"
    acts_on_filter = True

    def cbf(self, cbf: CBFParams, ctx: Context, fx: EffectSet) -> CBFParams:
        return replace(cbf, margin_rad=disturbance_margin_rad(ctx.plant, cbf, paper_disturbance_peak_V()))


class DelayRC(Remedy):
    """Design the RC's compensator on the plant with the loop's delay, P z^-d."""

    name = "delay-rc"

    def context(self, ctx: Context, fx: EffectSet) -> Context:
        return replace(ctx, design_delay_samples=fx.delay_samples) if fx.delay_samples else ctx

    def idle_reason(self, fx: EffectSet) -> str:
        return "" if fx.delay_samples else NO_LOOP_DELAY


class RCFreeze(Remedy):
    """Stop the RC from learning what the filter removed."""

    name = "rc-freeze"

    def controller(self, controller: Controller, ctx: Context, fx: EffectSet) -> Controller:
        if getattr(controller, "rc", None) is None:
            return controller  # a PD has no RC memory to freeze
        return FreezeOnFilter(controller)


class Predictive(Remedy):
    """Certify each command at the state predicted through the loop's known delay."""

    name = "predictive"
    acts_on_filter = True

    def filter(self, flt: SafetyFilter | None, ctx: Context, fx: EffectSet) -> SafetyFilter | None:
        delay = fx.actuator.find(Delay) if fx.actuator is not None else None
        if flt is None or delay is None:
            return flt
        sat = fx.actuator.find(Saturation)
        return PredictiveFilter(flt, delay, ctx.plant, ctx.ts, sat.limit_V if sat is not None else math.inf)

    def idle_reason(self, fx: EffectSet) -> str:
        return "" if fx.actuator is not None and fx.actuator.find(Delay) is not None else NO_LOOP_DELAY


# The remedy registry (base names); a run's remedy is "none" or base names joined by "+".
REMEDIES: Registry[Remedy] = Registry("remedy", "--remedy")
for _remedy in (Predictive(), RCFreeze(), Margin(), DelayRC()):
    REMEDIES.register(_remedy.name, _remedy, (_remedy.__doc__ or "").strip().splitlines()[0])


def parse_remedy(name: str) -> tuple[Remedy, ...]:
    """``none`` or base remedies joined by ``+`` (each at most once), as Remedy objects.

    The builder calls every remedy's stages in stage order (safe set, design, controller, filter), so the order
    of the names does not matter.
    """
    if not isinstance(name, str) or not name:
        raise ConfigError(f"--remedy must be none or names joined by + from {', '.join(REMEDIES)} (got {name!r})")
    if name == "none":
        return ()
    parts = name.split("+")
    for part in parts:
        REMEDIES.lookup(part)
    if len(set(parts)) != len(parts):
        raise ConfigError(f"--remedy names each remedy at most once (got {name!r})")
    return tuple(REMEDIES[p] for p in parts)
