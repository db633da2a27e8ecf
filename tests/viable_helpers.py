"""Test helpers for viable-cbf: a linear plant started at a given state, adversarial controllers, one run."""

from __future__ import annotations

import math

import numpy as np

from rcbf.backends.linear import LinearBackend
from rcbf.core.config import CBFParams, PlantParams
from rcbf.core.loop import run
from rcbf.core.metrics import compute_metrics
from rcbf.core.protocols import Measurement, at_rest
from rcbf.core.viable_cbf import ViableCBFFilter


class StartedLinear(LinearBackend):
    """The exact linear plant, reset to (theta0, omega0) instead of rest."""

    def __init__(self, plant: PlantParams, ts: float, theta0: float, omega0: float) -> None:
        self._start = (theta0, omega0)
        super().__init__(plant, ts)

    def reset(self) -> Measurement:
        self._theta, self._omega = getattr(self, "_start", (0.0, 0.0))
        return at_rest(self._theta, self._omega)


class RandomSign:
    """The issue's adversary: +-amplitude V, the sign drawn from numpy's default_rng(seed) every step."""

    def __init__(self, amplitude: float = 1e4, seed: int = 0) -> None:
        self.amplitude, self.seed = amplitude, seed
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def step(self, obs) -> float:
        return self.amplitude * (1.0 if self._rng.random() < 0.5 else -1.0)


class TowardNearestLimit:
    """Bang-bang at +-amplitude V toward the limit the measured angle is nearer to."""

    def __init__(self, amplitude: float = 1e4) -> None:
        self.amplitude = amplitude

    def step(self, obs) -> float:
        return self.amplitude if obs.y >= 0.0 else -self.amplitude


class FarReference:
    """A stiff P controller on a square reference at +-factor theta_max (far beyond the safe set)."""

    def __init__(self, theta_max: float, factor: float = 10.0, kp: float = 400.0, period_s: float = 1.0) -> None:
        self.r, self.kp, self.period_s = factor * theta_max, kp, period_s

    def step(self, obs) -> float:
        r = self.r if math.sin(2 * math.pi * obs.t / self.period_s) >= 0.0 else -self.r
        return self.kp * (r - obs.y)


ADVERSARIES = ("random", "nearest", "far")


def adversary(kind: str, theta_max: float, seed: int = 0):
    if kind == "random":
        return RandomSign(seed=seed)
    if kind == "nearest":
        return TowardNearestLimit()
    return FarReference(theta_max)


def disturbance(kind: str, D: float, n: int, seed: int = 0) -> np.ndarray:
    """Held input disturbances of peak D: uniform, random sign, constant +D or -D."""
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        return D * rng.uniform(-1.0, 1.0, n)
    if kind == "sign":
        return D * rng.choice([-1.0, 1.0], n)
    return np.full(n, D if kind == "plus" else -D)


def run_viable(flt: ViableCBFFilter, controller, theta0: float, omega0: float, n: int, d: np.ndarray,
               plant: PlantParams | None = None):
    """Run ``controller`` behind ``flt`` on the exact linear plant from (theta0, omega0); return the metrics."""
    plant = plant or PlantParams()
    backend = StartedLinear(plant, flt.hold.ts, theta0, omega0)
    traj = run(backend, controller, flt, np.zeros(n), d, theta_max_rad=flt.cbf.theta_max_rad,
               amplitude_rad=flt.cbf.theta_max_rad)  # the metrics need an amplitude; the reference is 0
    return traj, compute_metrics(traj)


def safe_state(flt: ViableCBFFilter, omega_frac: float, theta_frac: float) -> tuple[float, float] | None:
    """A state in the filter's declared safe set C: omega by a fraction of a speed scale, theta in the slice."""
    w_scale = 4.0 * max(flt.brake_upper.w_bar, flt.brake_lower.w_bar)
    omega = omega_frac * w_scale
    hi = flt._L_v - flt.brake_upper.travel(omega)
    lo = -flt._L_v + flt.brake_lower.travel(-omega)
    if lo > hi:
        return None
    return lo + theta_frac * (hi - lo), omega


def make_filter(theta_max=1.14, lam=65.0, ts=0.005, bound=10.0, D=0.0, **kw) -> ViableCBFFilter:
    return ViableCBFFilter(PlantParams(), ts, CBFParams(lambda_=lam, theta_max_rad=theta_max, u_min_V=-bound,
                                                         u_max_V=bound, disturbance_bound_V=D), **kw)
