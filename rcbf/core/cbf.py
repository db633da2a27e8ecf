"""The CBF safety filter (eq. 48): any affine barriers and input bounds in one proxsuite QP, verified every step."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
import proxsuite

from rcbf.core.barriers import AffineBarrier, BarrierConstraint, constraint_for, safe_set_barriers
from rcbf.core.config import CBFParams, ConfigError
from rcbf.core.plant import StateSpace
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, FilterResult, Observation

# proxsuite tolerance. Constraint rows are normalised to unit input coefficient, so the primal residual is in
# volts: eps_abs = 1e-11 puts the returned u within ~1e-11 V of its bounds, far inside the 1e-9 V check below.
QP_EPS_ABS = 1e-11
# Every answer is checked against the constraints to this many volts; a larger violation triggers the fallback.
VERIFY_TOL_V = 1e-9
# The scalar QP converges in about 10 iterations. When two rows of one side nearly tie at small values proxsuite
# was seen to need 10^3-10^5 iterations or never reach eps_abs (sampled-cbf therefore passes only the tightest
# row of each side); the cap ends such a solve, and the step falls back to the exact closed-form answer.
QP_MAX_ITER = 10000
# proxsuite's infeasibility test (default 1e-4) declared feasible scalar QPs with a far-away u_nom "primal
# infeasible" after two iterations (found by the property tests on sampled-cbf). The QP is only called once the
# closed-form check has found the constraints feasible, so its own test is turned down to this.
QP_EPS_INFEASIBLE = 1e-14
# Inputs beyond this magnitude (a diverging loop) skip proxsuite, which can stall on them; the closed-form
# projection is used instead and the step is marked STATUS_FALLBACK.
QP_INPUT_LIMIT = 1e9
_NO_BOUND = 1e20  # proxsuite's stand-in for an absent bound


def project(u_nom: float, lo: float, hi: float, u_min: float, u_max: float) -> tuple[float, bool]:
    """Closed-form answer of the scalar QP: clip u_nom to [lo, hi] ∩ [u_min, u_max].

    Returns (u, feasible). When the intersection is empty the input bounds win (the amplifier cannot exceed
    them anyway): u is the input bound nearest the safe interval. When the constraints conflict among
    themselves (lo > hi, no input bound in the way), u stays between the two bounds it cannot both meet.
    """
    a, b = max(lo, u_min), min(hi, u_max)
    if a <= b:
        return min(max(u_nom, a), b), True
    return min(max(min(max(u_nom, b), a), u_min), u_max), False


class ScalarQP:
    """minimise 1/2 (u - u_nom)^2 subject to rows s_i u >= b_i (s_i = +-1) and u_min <= u <= u_max, in proxsuite.

    The QP is set up once and solved cold every step (warm starts were measured to return wrong answers marked
    solved); every answer is checked against the rows and the box, and a failed check falls back to the
    closed-form projection. The rows are normalised to unit input coefficient, so residuals are in volts.

    Parameters
    ----------
    signs : +1 for a row bounding u from below, -1 for one bounding it from above.
    u_min_V, u_max_V : input bounds (infinite when absent).
    """

    def __init__(self, signs: Sequence[float], u_min_V: float = -math.inf, u_max_V: float = math.inf) -> None:
        self.u_min, self.u_max = u_min_V, u_max_V
        self._has_box = math.isfinite(u_min_V) or math.isfinite(u_max_V)
        n_rows = len(signs)
        n_in = n_rows + (1 if self._has_box else 0)
        self._C = np.zeros((n_in, 1))
        self._C[:n_rows, 0] = signs
        self._l = np.full(n_in, -_NO_BOUND)
        self._u = np.full(n_in, _NO_BOUND)
        if self._has_box:
            self._C[-1, 0] = 1.0
            self._l[-1] = u_min_V if math.isfinite(u_min_V) else -_NO_BOUND
            self._u[-1] = u_max_V if math.isfinite(u_max_V) else _NO_BOUND
        self._g = np.zeros(1)
        qp = proxsuite.proxqp.dense.QP(1, 0, n_in)
        qp.settings.eps_abs = QP_EPS_ABS
        qp.settings.eps_rel = 0.0
        qp.settings.verbose = False
        qp.settings.max_iter = QP_MAX_ITER
        qp.settings.eps_primal_inf = QP_EPS_INFEASIBLE
        qp.settings.eps_dual_inf = QP_EPS_INFEASIBLE
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        qp.init(np.eye(1), self._g, None, None, self._C, self._l, self._u, compute_preconditioner=False)
        qp.solve()  # solve once right after init: update + solve before any solve can crash (proxsuite 0.8)
        self._qp = qp
        # A view onto proxsuite's solution vector: it is updated in place by every solve (checked by the tests
        # through the closed-form clip), which saves building a new array each step.
        self._x = qp.results.x
        self._info = qp.results.info  # likewise updated in place (reading it through qp.results costs a lookup)
        self._solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED

    def solve(self, u_nom: float, row_bounds: Sequence[float], lo: float, hi: float) -> tuple[float, int, float]:
        """Solve with row i reading s_i u >= row_bounds[i]; [lo, hi] is the rows' interval, for the check.

        Returns (u, status, solve time in s).
        """
        u_min, u_max = self.u_min, self.u_max
        if not (abs(u_nom) < QP_INPUT_LIMIT and abs(lo) < QP_INPUT_LIMIT and abs(hi) < QP_INPUT_LIMIT):
            # Diverged or non-finite: no QP. NaN anywhere gives u = 0 (then the input bounds).
            if math.isnan(u_nom) or math.isnan(lo) or math.isnan(hi):
                return min(max(0.0, u_min), u_max), STATUS_FALLBACK, 0.0
            return project(u_nom, lo, hi, u_min, u_max)[0], STATUS_FALLBACK, 0.0
        u_proj, feasible = project(u_nom, lo, hi, u_min, u_max)
        if not feasible:
            return u_proj, STATUS_INFEASIBLE, 0.0
        lvec = self._l
        for i, b in enumerate(row_bounds):
            lvec[i] = b
        self._g[0] = -u_nom
        qp = self._qp
        t0 = time.perf_counter()
        # update(H, g, A, b, C, l, u, update_preconditioner) by position: a keyword call costs 0.9 us more a step
        qp.update(None, self._g, None, None, None, lvec, None, False)
        qp.solve()
        dt = time.perf_counter() - t0
        u = float(self._x[0])
        ok = (
            self._info.status == self._solved
            and math.isfinite(u)
            and u >= lo - VERIFY_TOL_V
            and u <= hi + VERIFY_TOL_V
            and u >= u_min - VERIFY_TOL_V
            and u <= u_max + VERIFY_TOL_V
        )
        if not ok:
            return u_proj, STATUS_FALLBACK, dt
        # A verified answer may sit up to eps_abs outside a hard input bound; the amplifier cannot exceed it,
        # so clamp (a change of at most VERIFY_TOL_V).
        return min(max(u, u_min), u_max), STATUS_SOLVED, dt


_new_tuple = tuple.__new__


def _result(u: float, u_nom: float, lo: float, hi: float, status: int, dt: float) -> FilterResult:
    # Active: the nominal input was outside the bound and u sits on it (within the check tolerance).
    active_upper = u_nom > hi and abs(u - hi) <= VERIFY_TOL_V
    active_lower = u_nom < lo and abs(u - lo) <= VERIFY_TOL_V
    # FilterResult(...) without its Python-level __new__ (every field given, in order): once per control step
    return _new_tuple(FilterResult, (u, lo, hi, active_lower, active_upper, status, dt))


class CBFFilter:
    """The exponential-CBF QP of eq. 48 for any affine barriers, at the measured state (y, omega).

    minimise 1/2 (u - u_nom)^2 subject to every barrier's constraint g u + m . x + c >= 0 (normalised to unit
    |g|) and optional u_min <= u <= u_max, solved by proxsuite each control step and verified.

    Parameters
    ----------
    model : the continuous design model x' = A x + B u the constraints are derived from.
    cbf : limits, poles, input bounds (the paper's by default).
    barriers : the barriers; default: |theta| <= theta_max - margin, plus |omega| <= omega_max when finite.
    extra : further barriers added to the default ones.
    """

    def __init__(
        self,
        model: StateSpace,
        cbf: CBFParams | None = None,
        barriers: Sequence[AffineBarrier] | None = None,
        extra: Sequence[AffineBarrier] = (),
    ) -> None:
        self.cbf = cbf = cbf or CBFParams()
        self.barriers = tuple(barriers) if barriers is not None else safe_set_barriers(cbf, extra)
        self.constraints: tuple[BarrierConstraint, ...] = tuple(constraint_for(b, model, cbf) for b in self.barriers)
        for con in self.constraints:
            if con.g == 0:
                raise ConfigError(f"barrier {con.name}: input coefficient is zero")
        # Row i: sign(g_i) u >= -(m_i x + c_i) / |g_i|.
        self._coef = [(float(k.m[0]), float(k.m[1]), k.c, abs(k.g), k.g > 0) for k in self.constraints]
        self._qp = ScalarQP([math.copysign(1.0, k.g) for k in self.constraints], cbf.u_min_V, cbf.u_max_V)
        self._rows = [0.0] * len(self._coef)

    def reset(self) -> None:
        """Nothing to forget: the filter is memoryless (the QP is solved cold)."""

    def bounds(self, theta: float, omega: float, rows: list[float] | None = None) -> tuple[float, float]:
        """The interval [lo, hi] of inputs every barrier row admits at the state (theta, omega), in V.

        The one evaluation of the rows, shared by this filter's QP and by the filters built on it (``sampled-cbf``,
        ``viable-cbf``); ``rows`` (given) receives each row's bound, in the QP's sign convention.
        """
        lo, hi = -math.inf, math.inf
        for i, (m0, m1, c, g_abs, lower) in enumerate(self._coef):
            v = -(m0 * theta + m1 * omega + c) / g_abs
            if rows is not None:
                rows[i] = v
            if lower:
                lo = max(lo, v)
            else:
                hi = min(hi, -v)
        return lo, hi

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        """Solve the QP at the measured state (obs.y, obs.omega) for the nominal input u_nom (V)."""
        return self.filter_state(u_nom, obs.y, obs.omega)

    def filter_state(self, u_nom: float, theta: float, omega: float) -> FilterResult:
        """Solve the QP at the state (theta, omega) (used by filters that predict the state, e.g. under delay)."""
        lo, hi = self.bounds(theta, omega, self._rows)
        u, status, dt = self._qp.solve(u_nom, self._rows, lo, hi)
        return _result(u, u_nom, lo, hi, status, dt)
