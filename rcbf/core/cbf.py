"""Exponential CBF constraints from the plant (eq. 36-47) and the proxsuite safety filter (eq. 48)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import proxsuite

from rcbf.core.config import CBFParams
from rcbf.core.plant import StateSpace
from rcbf.core.trajectory import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED  # the codes of Trajectory.qp_status

# proxsuite tolerance. Constraint rows are normalised to unit input coefficient, so the primal residual is in
# volts: eps_abs = 1e-11 puts the returned u within ~1e-11 V of its bounds, far inside the 1e-9 V check below.
QP_EPS_ABS = 1e-11
# Every answer is checked against the constraints to this many volts; a larger violation triggers the fallback.
VERIFY_TOL_V = 1e-9
# The scalar QP converges in about 10 iterations; a cap keeps a pathological input from stalling a run.
QP_MAX_ITER = 1000
# Inputs beyond this magnitude (a diverging loop) skip proxsuite, which can stall on them; the closed-form
# projection is used instead and the step is marked STATUS_FALLBACK.
QP_INPUT_LIMIT = 1e9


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
    raise ValueError("barrier has no finite relative degree with respect to u")


def barrier_constraint(
    name: str, ch: np.ndarray, dh: float, model: StateSpace, poles: tuple[float, ...]
) -> BarrierConstraint:
    """Build the exponential-CBF constraint of h(x) = ch . x + dh for the continuous plant ``model``.

    Parameters
    ----------
    ch, dh : the barrier h(x) = ch . x + dh (e.g. [-1, 0], theta_max for the upper barrier).
    model : continuous-time plant x' = A x + B u.
    poles : p_1 .. p_r (> 0); their count must equal the relative degree.
    """
    ch = np.asarray(ch, dtype=float)
    r = relative_degree(ch, model)
    if len(poles) != r:
        raise ValueError(f"barrier {name} has relative degree {r}; {len(poles)} poles given")
    alpha = np.poly([-p for p in poles])[::-1]  # alpha[k] multiplies s^k; alpha[r] = 1
    A = model.A
    m = np.zeros_like(ch)
    Ak = np.eye(A.shape[0])
    for k in range(r + 1):
        m = m + alpha[k] * (ch @ Ak)
        if k < r:
            Ak = Ak @ A
    g = float(ch @ np.linalg.matrix_power(A, r - 1) @ model.B[:, 0])
    return BarrierConstraint(name=name, g=g, m=m, c=float(alpha[0] * dh), relative_degree=r)


def position_barriers(model: StateSpace, cbf: CBFParams) -> tuple[BarrierConstraint, BarrierConstraint]:
    """h_upper = theta_max - theta and h_lower = theta + theta_max (eq. 36), tightened by ``margin_rad``."""
    limit = cbf.theta_max_rad - cbf.margin_rad
    upper = barrier_constraint("upper", np.array([-1.0, 0.0]), limit, model, cbf.poles)
    lower = barrier_constraint("lower", np.array([1.0, 0.0]), limit, model, cbf.poles)
    return upper, lower


class FilterResult(NamedTuple):
    """What the safety filter did at one step.

    Attributes
    ----------
    u : applied voltage in V.
    u_lower, u_upper : the CBF bounds on u in V at this state.
    active_lower, active_upper : whether u sits on that bound (the filter changed u_nom).
    status : STATUS_SOLVED, STATUS_FALLBACK or STATUS_INFEASIBLE.
    qp_time_s : wall time of the proxsuite update + solve, in s.
    """

    u: float
    u_lower: float
    u_upper: float
    active_lower: bool
    active_upper: bool
    status: int
    qp_time_s: float


def project(u_nom: float, lo: float, hi: float, u_min: float, u_max: float) -> tuple[float, bool]:
    """Closed-form answer of the scalar QP: clip u_nom to [lo, hi] ∩ [u_min, u_max].

    Returns (u, feasible). When the intersection is empty the input bounds win (the amplifier cannot exceed
    them anyway): u is the input bound nearest the CBF interval.
    """
    a, b = max(lo, u_min), min(hi, u_max)
    if a <= b:
        return min(max(u_nom, a), b), True
    return (u_min if hi < u_min else u_max), False


class SafetyFilter:
    """The CBF-QP of eq. 48, set up once in proxsuite and solved each control step.

    minimise 1/2 (u - u_nom)^2 subject to each barrier constraint (normalised to unit |g|) and optional
    u_min <= u <= u_max. Every answer is checked against the constraints; see STATUS_* for the policy.
    """

    def __init__(self, model: StateSpace, cbf: CBFParams) -> None:
        self.cbf = cbf
        self.barriers = position_barriers(model, cbf)
        for b in self.barriers:
            if b.g == 0:
                raise ValueError("barrier input coefficient is zero")
        self._coef = [(float(b.m[0]), float(b.m[1]), b.c, b.g) for b in self.barriers]
        self._has_box = math.isfinite(cbf.u_min_V) or math.isfinite(cbf.u_max_V)
        n_in = len(self.barriers) + (1 if self._has_box else 0)
        # Row i: sign(g_i) u >= -(m_i x + c_i)/|g_i|.
        self._C = np.zeros((n_in, 1))
        for i, b in enumerate(self.barriers):
            self._C[i, 0] = math.copysign(1.0, b.g)
        self._l = np.full(n_in, -1e20)
        self._u = np.full(n_in, 1e20)
        if self._has_box:
            self._C[-1, 0] = 1.0
            self._l[-1] = cbf.u_min_V if math.isfinite(cbf.u_min_V) else -1e20
            self._u[-1] = cbf.u_max_V if math.isfinite(cbf.u_max_V) else 1e20
        self._g = np.zeros(1)
        qp = proxsuite.proxqp.dense.QP(1, 0, n_in)
        qp.settings.eps_abs = QP_EPS_ABS
        qp.settings.eps_rel = 0.0
        qp.settings.verbose = False
        qp.settings.max_iter = QP_MAX_ITER
        # Cold start every solve: warm starts returned wrong answers marked solved (DESIGN.md, measured).
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        qp.init(np.eye(1), self._g, None, None, self._C, self._l, self._u, compute_preconditioner=False)
        qp.solve()  # solve once right after init (DESIGN.md: update+solve before any solve can crash)
        self._qp = qp
        self._solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED

    def bounds(self, theta: float, omega: float) -> tuple[float, float]:
        """The CBF interval [lo, hi] for u at the state (theta, omega)."""
        lo, hi = -math.inf, math.inf
        for m0, m1, c, g in self._coef:
            rhs = -(m0 * theta + m1 * omega + c) / g
            if g > 0:
                lo = max(lo, rhs)
            else:
                hi = min(hi, rhs)
        return lo, hi

    def filter(self, u_nom: float, theta: float, omega: float) -> FilterResult:
        """Solve the QP at the state (theta, omega) for the nominal input u_nom (V)."""
        cbf = self.cbf
        lo, hi = self.bounds(theta, omega)
        if not (abs(u_nom) < QP_INPUT_LIMIT and abs(lo) < QP_INPUT_LIMIT and abs(hi) < QP_INPUT_LIMIT):
            # Diverged or non-finite: no QP. NaN anywhere gives u = 0 (then the input bounds).
            if math.isnan(u_nom) or math.isnan(lo) or math.isnan(hi):
                u = min(max(0.0, cbf.u_min_V), cbf.u_max_V)
            else:
                u = project(u_nom, lo, hi, cbf.u_min_V, cbf.u_max_V)[0]
            return FilterResult(u, lo, hi, False, False, STATUS_FALLBACK, 0.0)
        u_proj, feasible = project(u_nom, lo, hi, cbf.u_min_V, cbf.u_max_V)
        if not feasible:
            return FilterResult(u_proj, lo, hi, False, False, STATUS_INFEASIBLE, 0.0)
        for i, (m0, m1, c, g) in enumerate(self._coef):
            self._l[i] = -(m0 * theta + m1 * omega + c) / abs(g)
        self._g[0] = -u_nom
        qp = self._qp
        t0 = time.perf_counter()
        qp.update(g=self._g, l=self._l, update_preconditioner=False)
        qp.solve()
        dt = time.perf_counter() - t0
        u = float(qp.results.x[0])
        ok = (
            qp.results.info.status == self._solved
            and math.isfinite(u)
            and u >= lo - VERIFY_TOL_V
            and u <= hi + VERIFY_TOL_V
            and u >= cbf.u_min_V - VERIFY_TOL_V
            and u <= cbf.u_max_V + VERIFY_TOL_V
        )
        status = STATUS_SOLVED
        if not ok:
            u, status = u_proj, STATUS_FALLBACK
        else:
            # A verified answer may sit up to eps_abs outside a hard input bound; the amplifier cannot exceed
            # it, so clamp (a change of at most VERIFY_TOL_V).
            u = min(max(u, cbf.u_min_V), cbf.u_max_V)
        # Active: the nominal input was outside the bound and u sits on it (within the check tolerance).
        active_upper = u_nom > hi and abs(u - hi) <= VERIFY_TOL_V
        active_lower = u_nom < lo and abs(u - lo) <= VERIFY_TOL_V
        return FilterResult(u, lo, hi, active_lower, active_upper, status, dt)
