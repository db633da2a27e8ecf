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
- Combinations join names with ``+`` (e.g. ``predictive+rc-freeze``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import control as ct
import numpy as np

from rcbf.core.cbf import FilterResult, SafetyFilter
from rcbf.core.config import CBFParams, ControllerParams, PlantParams
from rcbf.core.loop import Actuator, Sensor
from rcbf.core.plant import continuous_model, discretize_zoh, plant_tf_discrete
from rcbf.core.references import paper_disturbance

BASE_REMEDIES = ("predictive", "rc-freeze", "margin", "delay-rc")
REMEDIES = (
    "none", *BASE_REMEDIES, "predictive+rc-freeze", "predictive+margin", "predictive+rc-freeze+margin",
    "predictive+delay-rc", "predictive+delay-rc+margin",
)


@dataclass(frozen=True)
class Remedy:
    """What a remedy changes in a run (None: as the paper)."""

    cbf: CBFParams
    sensor: Sensor | None
    actuator: Actuator | None
    nominal_hook: object = None
    wrap_filter: object = None
    design_P: ct.TransferFunction | None = None


def delayed_design_plant(plant: PlantParams, ts: float, delay_samples: int) -> ct.TransferFunction:
    """P(z) z^-d: the ZOH plant seen through d samples of delay."""
    return plant_tf_discrete(plant, ts) * ct.tf([1.0], [1.0] + [0.0] * delay_samples, ts)


def disturbance_margin_rad(plant: PlantParams, cbf: CBFParams, d_peak_V: float) -> float:
    """K D / (tau lambda^2): how far a constant input disturbance D can hold the barrier below zero."""
    return plant.K * d_peak_V / (plant.tau * cbf.lambda_**2)


def paper_disturbance_peak_V() -> float:
    """Peak of d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t) over one 2 s period (sampled finely)."""
    t = np.linspace(0.0, 2.0, 200001)
    return float(np.max(np.abs(paper_disturbance(t))))


class PredictiveFilter:
    """Wraps a SafetyFilter: the CBF is evaluated at the state predicted when the command takes effect."""

    def __init__(self, inner: SafetyFilter, actuator, plant: PlantParams, ts: float) -> None:
        self.inner, self.actuator = inner, actuator
        d = discretize_zoh(continuous_model(plant), ts)
        self._Ad, self._Bd = d.A, d.B[:, 0]

    def filter(self, u_nom: float, theta: float, omega: float) -> FilterResult:
        queue = list(getattr(self.actuator, "_queue", ()))
        limit = getattr(self.actuator, "limit_V", math.inf)
        x = np.array([theta, omega])
        for u in queue:
            x = self._Ad @ x + self._Bd * min(max(u, -limit), limit)
        return self.inner.filter(u_nom, float(x[0]), float(x[1]))


def rc_freeze_hook(nominal, u_nom: float, u: float, res: FilterResult) -> None:
    """After the filter: if it changed the command, the RC forgets this sample's learning input."""
    if nominal.rc is not None and (res.active_upper or res.active_lower):
        nominal.rc.forget_last()


def apply_remedy(name: str, fx, plant: PlantParams, ctrl: ControllerParams) -> Remedy:
    """What the named remedy changes for a run with the effects ``fx`` (see the module docstring)."""
    parts = [] if name == "none" else name.split("+")
    if name not in REMEDIES or any(p not in BASE_REMEDIES for p in parts):
        raise ValueError(f"remedy must be one of {', '.join(REMEDIES)} (got {name!r})")
    cbf = fx.cbf
    if "margin" in parts:
        margin = disturbance_margin_rad(plant, cbf, paper_disturbance_peak_V())
        cbf = replace(cbf, margin_rad=margin)
    hook = rc_freeze_hook if "rc-freeze" in parts else None
    wrap = None
    if "predictive" in parts and fx.actuator is not None and getattr(fx.actuator, "delay_samples", 0):
        actuator = fx.actuator

        def wrap(safety: SafetyFilter) -> PredictiveFilter:
            return PredictiveFilter(safety, actuator, plant, ctrl.ts)

    delay = int(getattr(fx.actuator, "delay_samples", 0) or 0)
    design_P = delayed_design_plant(plant, ctrl.ts, delay) if "delay-rc" in parts and delay else None
    return Remedy(cbf, fx.sensor, fx.actuator, hook, wrap, design_P)
