"""Predict RC divergence: the stability norm ||(1 - L Ps~) Q||inf with the stabilized plant measured, effect on.

The paper's RC stability condition (eq. 12) uses the stabilized plant Ps = C P / (1 + C P). With an unmodeled
effect the real Ps~ differs from the design's, and L = 1/Ps no longer cancels it. We measure Ps~ the way a
test engineer would on the bench: close the PD loop (no RC, no CBF) around the backend with the effect on and
excite the reference; Ps~(e^{jw Ts}) = Y(w)/R(w) from a DFT over whole periods in steady state. By default
the excitation is a Schroeder multisine on 398 lines, 0.5 Hz to Nyquist (:mod:`rcbf.robustness.multisine`);
``method="stepped"`` keeps the 18 stepped sines (which step over the compliant gear's resonance). The norm is
evaluated on that frequency grid, with the frequency of its peak. Norm >= 1 predicts divergence. Where an
amplifier limit clipped the multisine (its peak |u| reached voltage_limit_V) the loop was not linear: no norm
(NaN, ``clipped``), not a false alarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from rcbf.builder import RunSpec, build
from rcbf.core.config import PAPER_PERIOD, PAPER_TS, ControllerParams, PlantParams, Scenario
from rcbf.core.design import design_rc, q_response
from rcbf.core.loop import run
from rcbf.parts.effects import EFFECTS

# Stepped-sine grid: f = m / WINDOW_S Hz, whole cycles in the 2 s window; geometric-ish spacing to 95 Hz
# (Nyquist is 100 Hz at Ts = 5 ms).
WINDOW_S = 2.0
SETTLE_S = 1.0
HARMONICS = (1, 2, 4, 8, 16, 24, 32, 48, 64, 80, 96, 112, 128, 144, 160, 170, 180, 190)
AMPLITUDE_RAD = 0.2  # reference amplitude: small, inside the safe set, large against Coulomb friction


@dataclass(frozen=True)
class MarginResult:
    """Measured Ps~ on the grid and the RC stability norm it implies."""

    freq_hz: np.ndarray
    Ps_measured: np.ndarray
    norm: float
    freq_at_max_hz: float
    clipped: bool = False  # an amplifier limit clipped the excitation: no frequency response, norm NaN


def measure_stabilized_plant(
    effects: dict, backend: str = "mujoco", ctrl: ControllerParams | None = None, seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Ps~(e^{jw Ts}) = Y/R of the PD loop with the effects on, at the grid frequencies (Hz, complex)."""
    ctrl = ctrl or ControllerParams()
    ts = PAPER_TS
    n_settle = round(SETTLE_S / ts)
    n_win = round(WINDOW_S / ts)
    t = np.arange(n_settle + n_win) * ts
    # The PD loop with the effects, as any run builds it; only the reference is the stepped sine.
    spec = RunSpec(controller="pd", backend=backend, effects=effects, seed=seed, gains=ctrl,
                   scenario=Scenario(duration_s=t.size * ts))
    freqs, resp = [], []
    for m in HARMONICS:
        f = m / WINDOW_S
        r = AMPLITUDE_RAD * np.sin(2 * math.pi * f * t)
        parts = build(spec)
        traj = run(parts.backend, parts.controller, None, r, np.zeros_like(r), theta_max_rad=math.inf,
                   sensor=parts.sensor, actuator=parts.actuator)
        if traj.n_steps < t.size:  # the PD loop itself diverged with this effect
            freqs.append(f)
            resp.append(complex(math.inf, 0))
            continue
        k = np.arange(n_win)
        basis = np.exp(-2j * math.pi * m * k / n_win)
        Y = np.sum(traj.y[n_settle:] * basis)
        R = np.sum(r[n_settle:] * basis)
        freqs.append(f)
        resp.append(Y / R)
    return np.asarray(freqs), np.asarray(resp)


def rc_margin(effects: dict, backend: str = "mujoco", method: str = "multisine") -> MarginResult:
    """||(1 - L Ps~) Q||inf on the measured grid (``multisine``: dense; ``stepped``: 18 sines), paper's L and Q."""
    from rcbf.robustness.multisine import measure_with_peak_voltage

    ctrl = ControllerParams()
    design = design_rc(PlantParams(), ctrl, PAPER_TS, PAPER_PERIOD)
    if method == "stepped":
        f, Ps = measure_stabilized_plant(effects, backend, ctrl)
    elif method == "multisine":
        f, Ps, peak_u = measure_with_peak_voltage(effects, backend, ctrl)
        limit = float(effects.get("voltage_limit_V", math.inf) or math.inf)
        if peak_u >= limit * (1 - 1e-9):  # the amplifier clipped the multisine: Y/R is not a response
            return MarginResult(f, Ps, math.nan, math.nan, clipped=True)
    else:
        raise ValueError(f"method must be multisine or stepped (got {method!r})")
    w_ts = 2 * math.pi * f * PAPER_TS
    z = np.exp(1j * w_ts)
    with np.errstate(invalid="ignore"):
        vals = np.abs((1.0 - design.L(z) * Ps) * q_response(design.q, w_ts))
    vals = np.where(np.isfinite(vals), vals, math.inf)
    i = int(np.argmax(vals))
    return MarginResult(f, Ps, float(vals[i]), float(f[i]))


@lru_cache(maxsize=256)
def _cached(effect_name: str, value: object, backend: str) -> MarginResult:
    return rc_margin({effect_name: value}, backend)


def predict_rc_peak(effect_name: str, value: object, backend: str = "mujoco") -> MarginResult:
    """The RC stability norm with one effect at ``value`` and the frequency of its peak (``freq_at_max_hz``), on
    the dense multisine grid (what the report's prediction column shows)."""
    if effect_name not in EFFECTS:
        raise ValueError(f"unknown effect {effect_name!r}")
    if effect_name in ("noise_rad",):  # a random input has no frequency response; not predicted
        return MarginResult(np.array([]), np.array([]), math.nan, math.nan)
    return _cached(effect_name, value, backend)


def predict_rc_margin(effect_name: str, value: object, backend: str = "mujoco") -> float:
    """The predicted RC stability norm with one effect at ``value`` (>= 1 predicts RC divergence)."""
    return predict_rc_peak(effect_name, value, backend).norm
