"""Affine barriers h(x) = c . x + d >= 0 and their exponential-CBF constraints on a linear plant (eq. 36-47)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rcbf.core.config import CBFParams, ConfigError
from rcbf.core.plant import StateSpace


@dataclass(frozen=True)
class AffineBarrier:
    """A safety constraint h(x) = c . x + d >= 0 on the state x = [theta, omega].

    Parameters
    ----------
    name : str
        Label in diagnostics and recordings (e.g. ``"upper"``).
    c : tuple of float
        Coefficients on [theta (rad), omega (rad/s)].
    d : float
        Offset (same unit as h).
    poles : tuple of float or None
        Exponential-CBF poles p_1 .. p_r (> 0, 1/s), as many as the relative degree of h; None: the filter's
        default (lambda repeated for position barriers, the velocity pole for relative degree 1).
    """

    name: str
    c: tuple[float, ...]
    d: float
    poles: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "c", tuple(float(v) for v in self.c))
        if not all(math.isfinite(v) for v in (*self.c, self.d)):
            raise ConfigError(f"barrier {self.name}: coefficients must be finite (got c={self.c}, d={self.d})")
        if self.poles is not None:
            object.__setattr__(self, "poles", tuple(float(p) for p in self.poles))
            if not all(math.isfinite(p) and p > 0 for p in self.poles):
                raise ConfigError(f"barrier {self.name}: poles must be finite numbers > 0 (got {self.poles})")

    def h(self, theta: float, omega: float) -> float:
        """The barrier's value at the state (>= 0 inside the safe set)."""
        return self.c[0] * theta + self.c[1] * omega + self.d


def position_limits(theta_max_rad: float, poles: tuple[float, ...] | None = None) -> tuple[AffineBarrier, ...]:
    """|theta| <= theta_max as two barriers: h_upper = theta_max - theta, h_lower = theta + theta_max (eq. 36)."""
    return (AffineBarrier("upper", (-1.0, 0.0), theta_max_rad, poles),
            AffineBarrier("lower", (1.0, 0.0), theta_max_rad, poles))


def velocity_limits(omega_max_rad_s: float, pole: float | None = None) -> tuple[AffineBarrier, ...]:
    """|omega| <= omega_max as two barriers of relative degree 1: omega_max - omega, omega + omega_max."""
    poles = None if pole is None else (pole,)
    return (AffineBarrier("omega_upper", (0.0, -1.0), omega_max_rad_s, poles),
            AffineBarrier("omega_lower", (0.0, 1.0), omega_max_rad_s, poles))


def safe_set_barriers(cbf: CBFParams, extra: Sequence[AffineBarrier] = ()) -> tuple[AffineBarrier, ...]:
    """The barriers of a run: |theta| <= theta_max - margin, |omega| <= omega_max when finite, then ``extra``."""
    out = list(position_limits(cbf.theta_max_rad - cbf.margin_rad, cbf.poles))
    if math.isfinite(cbf.omega_max_rad_s):
        out += velocity_limits(cbf.omega_max_rad_s, cbf.omega_pole)
    names = [b.name for b in out]
    for b in extra:
        if b.name in names:
            raise ConfigError(f"barrier names must be unique (got {b.name!r} twice)")
        names.append(b.name)
        out.append(b)
    return tuple(out)


@dataclass(frozen=True)
class BarrierConstraint:
    """One exponential-CBF constraint, affine in u: g u + m . x + c >= 0.

    For h(x) = ch . x + dh with relative degree r and poles p_i, the condition
    h^(r) + alpha_{r-1} h^(r-1) + ... + alpha_0 h >= 0, with prod (s + p_i) = s^r + ... + alpha_0, reads
    ch A^(r-1) B u + (ch A^r + sum_k alpha_k ch A^k) x + alpha_0 dh >= 0 (Lie derivatives of a linear plant).
    """

    name: str
    g: float
    m: np.ndarray
    c: float
    relative_degree: int


def relative_degree(ch: np.ndarray, model: StateSpace, max_degree: int = 10) -> int:
    """The smallest r with ch A^(r-1) B != 0 (L_g L_f^(r-1) h != 0, eq. 19)."""
    Ak = np.eye(model.A.shape[0])
    for r in range(1, max_degree + 1):
        if abs(float(ch @ Ak @ model.B[:, 0])) > 1e-12:
            return r
        Ak = Ak @ model.A
    raise ConfigError("barrier has no finite relative degree with respect to u")


def barrier_constraint(
    name: str, ch: np.ndarray, dh: float, model: StateSpace, poles: tuple[float, ...]
) -> BarrierConstraint:
    """Build the exponential-CBF constraint of h(x) = ch . x + dh for the continuous plant ``model``.

    Parameters
    ----------
    ch, dh : the barrier h(x) = ch . x + dh (e.g. [-1, 0], theta_max for the upper barrier).
    model : continuous-time plant x' = A x + B u.
    poles : p_1 .. p_r (> 0); their count must equal the relative degree.

    Raises
    ------
    ConfigError
        When the pole count does not match the relative degree, or a coefficient is not finite (poles so large
        that their product overflows: the constraint would silently turn the filter off).
    """
    ch = np.asarray(ch, dtype=float)
    r = relative_degree(ch, model)
    if len(poles) != r:
        raise ConfigError(f"barrier {name} has relative degree {r}; {len(poles)} poles given")
    alpha = np.poly([-p for p in poles])[::-1]  # alpha[k] multiplies s^k; alpha[r] = 1
    A = model.A
    m = np.zeros_like(ch)
    Ak = np.eye(A.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(r + 1):
            m = m + alpha[k] * (ch @ Ak)
            if k < r:
                Ak = Ak @ A
        g = float(ch @ np.linalg.matrix_power(A, r - 1) @ model.B[:, 0])
        c = float(alpha[0] * dh)
    if not (np.all(np.isfinite(m)) and math.isfinite(g) and math.isfinite(c) and np.all(np.isfinite(alpha))):
        raise ConfigError(
            f"barrier {name}: poles {tuple(poles)} give non-finite constraint coefficients (lower --lambda)"
        )
    return BarrierConstraint(name=name, g=g, m=m, c=c, relative_degree=r)


def constraint_for(barrier: AffineBarrier, model: StateSpace, cbf: CBFParams) -> BarrierConstraint:
    """The exponential-CBF constraint of ``barrier``, with its own poles or the defaults of ``cbf``."""
    ch = np.asarray(barrier.c, dtype=float)
    poles = barrier.poles
    if poles is None:
        r = relative_degree(ch, model)
        poles = (cbf.omega_pole,) if r == 1 else (cbf.lambda_,) * r
    return barrier_constraint(barrier.name, ch, barrier.d, model, poles)
