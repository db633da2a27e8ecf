"""rcbf.core.hold against an independent reference: the matrix exponential of the augmented ZOH system, sampled densely.

Nothing here reuses the module's closed forms. The reference state at time s into a hold is
expm([[A, B], [0, 0]] s) @ [theta0, omega0, u] (scipy.linalg.expm, Pade with scaling and squaring); extremes over
the hold are the best of 20001 grid points refined by scipy.optimize.minimize_scalar; input bounds are found by
bisection on u with that dense evaluation.

Each property has a fast test over its pinned cases (the examples found or chosen so far, run by the default
``pytest``) and a wide hypothesis search over the same check, marked ``slow`` (``pytest -m slow``, run by CI).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.optimize import minimize_scalar

from rcbf.core.hold import HoldModel

PAPER = (1.74, 0.0268, 0.005)  # K rad/(V s), tau s, Ts s: the paper's plant, Ts/tau = 0.187
FAST = (1.74, 1e-4, 0.005)  # tau much smaller than Ts (Ts/tau = 50): omega settles within the hold
SLOW = (1.74, 2.0, 0.005)  # tau much larger than Ts (Ts/tau = 0.0025): nearly a double integrator
STIFF = (25.0, 0.004, 0.02)  # another gain and period, Ts/tau = 5
PLANTS = (PAPER, FAST, SLOW, STIFF)
LIMIT = 1.14  # rad, the paper's position limit

N_GRID = 20001  # dense grid over [0, Ts]
N_FINE = 200  # grid built as coarse x fine products (below)

# Hypothesis: deterministic, so CI sees the same examples every run.
PROPERTY = settings(derandomize=True, max_examples=150, deadline=None, database=None)
BISECTION = settings(derandomize=True, max_examples=25, deadline=None, database=None)


# --- the independent reference -------------------------------------------------------------------------------------


def _augmented(K: float, tau: float) -> np.ndarray:
    """[[A, B], [0, 0]] for x = [theta, omega], theta' = omega, omega' = (K u - omega)/tau."""
    return np.array([[0.0, 1.0, 0.0], [0.0, -1.0 / tau, K / tau], [0.0, 0.0, 0.0]])


def _phi(plant: tuple[float, float, float], s: float) -> np.ndarray:
    """expm([[A, B], [0, 0]] s): its first two rows map [theta0, omega0, u] to [theta(s), omega(s)]."""
    K, tau, _ = plant
    return expm(_augmented(K, tau) * s)


@functools.cache
def _grid(plant: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Times s_k = k Ts/(N_GRID - 1) and the (N_GRID, 2, 3) rows of expm(M s_k).

    One expm per point would cost about 0.4 s per plant; the semigroup property expm(M (a + b)) = expm(M a) expm(M b)
    gives the same matrices from 101 coarse and 200 fine exponentials and one product each (a few ulps of error).
    """
    K, tau, ts = plant
    m = _augmented(K, tau)
    h = ts / (N_GRID - 1)
    n_coarse = -(-N_GRID // N_FINE)
    fine = np.array([expm(m * (j * h)) for j in range(N_FINE)])
    coarse = np.array([expm(m * (i * N_FINE * h)) for i in range(n_coarse)])
    rows = np.einsum("iab,jbc->ijac", coarse[:, :2, :], fine).reshape(-1, 2, 3)[:N_GRID]
    rows[-1] = _phi(plant, ts)[:2]  # the end point exactly at Ts
    s = np.arange(N_GRID) * h
    s[-1] = ts
    return s, rows


def ref_state(plant, theta0: float, omega0: float, u: float, s: float) -> tuple[float, float]:
    theta, omega = _phi(plant, s)[:2] @ np.array([theta0, omega0, u])
    return float(theta), float(omega)


def _ref_extreme(plant, row: int, sign: float, theta0: float, omega0: float, u: float) -> float:
    """max over s in [0, Ts] of sign * (row of the state): grid argmax, refined between its neighbours."""
    s, rows = _grid(plant)
    v = np.array([theta0, omega0, u])
    values = sign * (rows[:, row, :] @ v)
    k = int(np.argmax(values))
    best = float(values[k])
    a, b = s[max(k - 1, 0)], s[min(k + 1, N_GRID - 1)]
    # Brent's bounded search brackets the maximiser to ~sqrt(eps) |s| <~ 1e-10 s; theta is flat there (omega = 0), so
    # the value is off by ~|omega'| (1e-10 s)^2 / 2: 5e-13 rad at u = 1e4 V on the fast plant (omega' = K u / tau),
    # far below the tolerances used with it (1e-12 of theta_scale, 85 rad in that case).
    res = minimize_scalar(lambda t: -sign * float(_phi(plant, t)[row] @ v), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-16})
    return max(best, -float(res.fun))


def ref_theta_max(plant, theta0, omega0, u):
    return _ref_extreme(plant, 0, 1.0, theta0, omega0, u)


def ref_theta_min(plant, theta0, omega0, u):
    return -_ref_extreme(plant, 0, -1.0, theta0, omega0, u)


def theta_scale(plant, theta0, omega0, u) -> float:
    """Size of the terms summed into theta(Ts): rounding errors, of both sides, are a few ulps of this (rad)."""
    row = _phi(plant, plant[2])[0]
    return abs(theta0) + abs(row[1] * omega0) + abs(row[2] * u)


def bisect_sup(feasible, lo: float, hi: float, rtol: float = 1e-14) -> float:
    """The boundary of {u : feasible(u)} = (-inf, U], given feasible(lo) and not feasible(hi)."""
    assert feasible(lo) and not feasible(hi)
    while hi - lo > rtol * max(abs(lo), abs(hi), 1.0):
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def model(plant) -> HoldModel:
    return HoldModel(*plant)


# --- strategies ----------------------------------------------------------------------------------------------------

plants = st.sampled_from(PLANTS)
thetas = st.floats(-1.2, 1.2)
omegas = st.one_of(st.just(0.0), st.floats(-15.0, 15.0), st.floats(-1e-6, 1e-6))
signs = st.sampled_from([-1.0, 1.0])
inputs = st.one_of(
    st.floats(-100.0, 100.0),  # the paper's range
    st.just(0.0),
    st.builds(lambda m, sg: sg * m, st.floats(1e-12, 1e-3), signs),  # tiny |u|
    st.builds(lambda m, sg: sg * m, st.floats(1e3, 1e4), signs),  # huge |u|
)


@st.composite
def hold_cases(draw):
    """(plant, theta0, omega0, u); a third of the draws put the zero of omega inside the hold on purpose."""
    plant = draw(plants)
    theta0, omega0 = draw(thetas), draw(omegas)
    if omega0 != 0.0 and draw(st.integers(0, 2)) == 0:
        K, tau, ts = plant
        frac = draw(st.floats(1e-6, 1.0 - 1e-6))  # omega(frac Ts) = 0: u = -omega0 / (K (e^{frac Ts/tau} - 1))
        u = -omega0 / (K * math.expm1(frac * ts / tau))
    else:
        u = draw(inputs)
    return plant, theta0, omega0, u


# --- the model's construction --------------------------------------------------------------------------------------


@pytest.mark.parametrize("field", ["K", "tau", "ts"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, -math.inf, "1", None, True])
def test_rejects_non_finite_or_non_positive_parameters(field, bad):
    kwargs = dict(K=1.74, tau=0.0268, ts=0.005)
    kwargs[field] = bad
    with pytest.raises(ValueError, match=field) as info:
        HoldModel(**kwargs)
    assert "\n" not in str(info.value)


def test_is_frozen_and_compares_by_its_parameters():
    m = HoldModel(*PAPER)
    assert m == HoldModel(*PAPER) and hash(m) == hash(HoldModel(*PAPER))
    with pytest.raises(AttributeError):
        m.K = 2.0  # type: ignore[misc]


# --- trajectory within the hold ------------------------------------------------------------------------------------


@pytest.mark.parametrize("plant", PLANTS)
def test_end_state_is_the_exact_zoh_discretisation(plant):
    # The columns of [Ad | Bd] are the end states from the unit vectors. expm is accurate to a few ulps of the
    # matrix entries here (norm of M Ts <= 50), the closed form to a few ulps too: 1e-12 relative leaves a margin of
    # three orders of magnitude while catching any wrong coefficient (an O(1) relative error).
    m = model(plant)
    phi = _phi(plant, plant[2])[:2]
    got = np.array([m.end_state(*e) for e in np.eye(3)]).T
    np.testing.assert_allclose(got, phi, rtol=1e-12, atol=0.0)


# --- extremes over the hold ----------------------------------------------------------------------------------------


THETA_EXTREMES_CASES = [
    (PAPER, 1.0, 0.0, 0.0),  # at rest
    (PAPER, 1.0, 0.0, -50.0),  # omega0 = 0: no interior extremum, monotone from the start
    (PAPER, 1.0, 10.0, -1e4),  # huge braking input: the peak is 1e-5 s into the hold
    (PAPER, -0.5, -3.0, 1e-9),  # tiny input, no sign change
    (FAST, 0.2, 12.0, -40.0),  # peak well inside the hold on the fast plant
    (SLOW, 0.0, -1.0, 1e4),  # trough on the slow plant
    (FAST, 0.0, 15.0, -1e4),  # omega settles within the hold, huge input
    (STIFF, 0.3, 5.0, -3.0),
]


def check_theta_extremes(case):
    plant, theta0, omega0, u = case
    lo, hi = model(plant).theta_extremes(theta0, omega0, u)
    # The reference adds the grid/refinement error (<= 1e-12 rad, see _ref_extreme) to the rounding of both sides.
    tol = 1e-12 * theta_scale(plant, theta0, omega0, u) + 1e-12
    assert lo <= hi
    assert abs(hi - ref_theta_max(plant, theta0, omega0, u)) <= tol
    assert abs(lo - ref_theta_min(plant, theta0, omega0, u)) <= tol


@pytest.mark.parametrize("case", THETA_EXTREMES_CASES)
def test_theta_extremes_match_dense_reference(case):
    check_theta_extremes(case)


@pytest.mark.slow
@PROPERTY
@given(case=hold_cases())
def test_theta_extremes_match_dense_reference_search(case):
    check_theta_extremes(case)


def test_theta_extremes_include_the_interior_peak():
    # A braking input that stops the shaft mid-hold: the maximum is strictly above both endpoints.
    m = model(PAPER)
    theta0, omega0 = 1.0, 10.0
    u = -omega0 / (PAPER[0] * math.expm1(0.5 * PAPER[2] / PAPER[1]))  # omega = 0 at Ts/2
    lo, hi = m.theta_extremes(theta0, omega0, u)
    end = m.end_state(theta0, omega0, u)[0]
    assert hi > max(theta0, end) + 1e-3
    assert lo == min(theta0, end)
    assert hi == pytest.approx(ref_theta_max(PAPER, theta0, omega0, u), abs=1e-12)


# --- input bounds for the angle ------------------------------------------------------------------------------------


@st.composite
def bound_cases(draw):
    """(plant, theta0, omega0, limit) with theta0 at least 1e-4 rad inside the limit (so U -/+ delta is resolvable)."""
    plant = draw(plants)
    limit = draw(st.sampled_from([LIMIT, 0.3, 2.0]))
    gap = draw(st.one_of(st.floats(1e-4, 1e-2), st.floats(1e-2, 2.0 * limit)))
    omega0 = draw(st.one_of(st.just(0.0), st.floats(-15.0, 15.0), st.floats(0.0, 15.0)))
    return plant, limit - gap, omega0, limit


def _delta(bound: float) -> float:
    # A relative step, 1e-6 of |U| (1e-6 V at least). It moves the binding maximum by b delta, b = K (s - tau (1 -
    # e^{-s/tau})) at the binding time: >= 1e-11 rad at the end of the hold on the slow plant, and ~1e-6 of the gap
    # (>= 1e-10 rad here) when an early interior peak binds with a large negative U. Both are far above the reference's
    # rounding (~1e-15 rad), so the strict inequalities below are decided by the maths, not by noise.
    return 1e-6 * max(abs(bound), 1.0)


UPPER_BOUND_CASES = [
    (PAPER, 1.13, 15.0, LIMIT),  # the interior peak binds
    (PAPER, 1.0, 15.0, LIMIT),  # rho just above phi(Ts/tau): the end binds
    (PAPER, LIMIT - 1e-4, 15.0, LIMIT),  # very close: the peak comes ~1e-6 s into the hold
    (PAPER, 0.0, -10.0, LIMIT),  # moving away from the limit
    (FAST, 1.13, 15.0, LIMIT),
    (SLOW, 1.13, 15.0, LIMIT),
    (STIFF, 1.0, 15.0, LIMIT),
]
LOWER_BOUND_CASES = [(PAPER, 1.13, 15.0, LIMIT), (FAST, 1.0, 15.0, LIMIT), (SLOW, 0.2, 3.0, 0.3)]
BISECTION_CASES = [(PAPER, 1.13, 15.0, LIMIT), (PAPER, 0.5, -15.0, LIMIT)]


def check_upper_input_bound_is_tight(case):
    plant, theta0, omega0, limit = case
    U = model(plant).upper_input_bound(theta0, omega0, limit)
    assert math.isfinite(U)
    # At U the binding maximum sits on the limit: observed within ~2e-15 rad, 1e-12 rad allows ~500x that.
    assert abs(ref_theta_max(plant, theta0, omega0, U) - limit) <= 1e-12
    d = _delta(U)
    assert ref_theta_max(plant, theta0, omega0, U + d) > limit
    assert ref_theta_max(plant, theta0, omega0, U - d) < limit


@pytest.mark.parametrize("case", UPPER_BOUND_CASES)
def test_upper_input_bound_is_tight(case):
    check_upper_input_bound_is_tight(case)


@pytest.mark.slow
@PROPERTY
@given(case=bound_cases())
def test_upper_input_bound_is_tight_search(case):
    check_upper_input_bound_is_tight(case)


def check_lower_input_bound_is_tight(case):
    plant, theta0, omega0, limit = case
    theta0, omega0 = -theta0, -omega0  # the mirror image: approaching -limit from above
    L = model(plant).lower_input_bound(theta0, omega0, limit)
    assert math.isfinite(L)
    assert abs(ref_theta_min(plant, theta0, omega0, L) + limit) <= 1e-12
    d = _delta(L)
    assert ref_theta_min(plant, theta0, omega0, L - d) < -limit
    assert ref_theta_min(plant, theta0, omega0, L + d) > -limit


@pytest.mark.parametrize("case", LOWER_BOUND_CASES)
def test_lower_input_bound_is_tight(case):
    check_lower_input_bound_is_tight(case)


@pytest.mark.slow
@PROPERTY
@given(case=bound_cases())
def test_lower_input_bound_is_tight_search(case):
    check_lower_input_bound_is_tight(case)


def check_upper_input_bound_matches_bisection(case):
    plant, theta0, omega0, limit = case
    U = model(plant).upper_input_bound(theta0, omega0, limit)

    def feasible(u):
        return ref_theta_max(plant, theta0, omega0, u) <= limit

    lo, hi = -1.0, 1.0
    while not feasible(lo):
        lo *= 10.0
    while feasible(hi):
        hi *= 10.0
    # The bisection is limited by the reference's rounding of theta (~1e-15 rad) over the slope dtheta/du (>= 1e-5
    # rad/V here), ~1e-10 V; 1e-9 relative (1e-9 V at least) is a comfortable bound.
    assert U == pytest.approx(bisect_sup(feasible, lo, hi), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("case", BISECTION_CASES)
def test_upper_input_bound_matches_bisection(case):
    check_upper_input_bound_matches_bisection(case)


@pytest.mark.slow
@BISECTION
@given(case=bound_cases())
def test_upper_input_bound_matches_bisection_search(case):
    check_upper_input_bound_matches_bisection(case)


@pytest.mark.parametrize("plant", PLANTS)
def test_input_bounds_when_infeasible_or_on_the_limit(plant):
    m = model(plant)
    assert m.upper_input_bound(LIMIT + 1e-12, -15.0, LIMIT) == -math.inf  # already beyond
    assert m.upper_input_bound(LIMIT, 1e-9, LIMIT) == -math.inf  # on the limit and moving out: no finite input helps
    assert m.lower_input_bound(-LIMIT - 1e-12, 15.0, LIMIT) == math.inf
    assert m.lower_input_bound(-LIMIT, -1e-9, LIMIT) == math.inf
    # On the limit at rest: u = 0 holds it there, any positive input leaves.
    assert m.upper_input_bound(LIMIT, 0.0, LIMIT) == 0.0
    assert m.lower_input_bound(-LIMIT, 0.0, LIMIT) == 0.0
    # On the limit moving back in: the end of the hold binds, and at U the angle returns exactly to the limit.
    U = m.upper_input_bound(LIMIT, -5.0, LIMIT)
    assert U > 0.0
    assert abs(ref_theta_max(plant, LIMIT, -5.0, U) - LIMIT) <= 1e-10
    assert ref_theta_max(plant, LIMIT, -5.0, U * (1 + 1e-6)) > LIMIT


def _phi_of(x: float) -> float:
    """1 - x/(e^x - 1): only to construct states on either side of the peak/end switch, never as an expected value."""
    return 1.0 - x / math.expm1(x)


def _switch_state(plant, factor: float, omega0: float = 15.0) -> tuple:
    """(plant, theta0, omega0, LIMIT) with rho = factor * phi(Ts/tau): the peak binds for factor < 1, the end above."""
    K, tau, ts = plant
    return plant, LIMIT - factor * tau * omega0 * _phi_of(ts / tau), omega0, LIMIT


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("factor", [0.5, 1.0 - 1e-9, 1.0, 1.0 + 1e-9, 2.0])
def test_upper_input_bound_across_the_peak_end_switch(plant, factor):
    # Either side of rho = phi(Ts/tau), where the binding constraint changes from the interior peak to the end of the
    # hold (and the root sigma* of phi(sigma*) = rho approaches the end of its bracket, Ts/tau).
    _, theta0, omega0, limit = _switch_state(plant, factor)
    U = model(plant).upper_input_bound(theta0, omega0, limit)
    assert abs(ref_theta_max(plant, theta0, omega0, U) - limit) <= 1e-12
    assert ref_theta_max(plant, theta0, omega0, U + _delta(U)) > limit
    assert ref_theta_max(plant, theta0, omega0, U - _delta(U)) < limit


def test_upper_input_bound_is_continuous_across_the_switch():
    m = model(PAPER)
    below = m.upper_input_bound(*_switch_state(PAPER, 1.0 - 1e-12)[1:])
    above = m.upper_input_bound(*_switch_state(PAPER, 1.0 + 1e-12)[1:])
    assert below == pytest.approx(above, rel=1e-9)


@pytest.mark.parametrize(
    "plant, theta0, omega0, limit",
    [
        (PAPER, LIMIT - 1e-12, 15.0, LIMIT),  # 1e-12 rad inside at 15 rad/s
        (FAST, LIMIT - 1e-9, 1.0, LIMIT),
        (SLOW, 0.0, 15.0, 1e-17),  # rho = 3e-19: the solver's start equals its lower bound 2 rho
        (PAPER, 0.0, 1e-3, 1e-300),
    ],
)
def test_upper_input_bound_very_close_to_the_limit(plant, theta0, omega0, limit):
    # Only a huge braking voltage keeps the peak in: with gap = limit - theta0 and rho = gap/(tau omega0) -> 0,
    # sigma* = 2 rho (1 + rho/3 + ...), e^sigma* - 1 = 2 rho (1 + 4 rho/3 + ...), so
    # U = -omega0^2 tau / (2 K gap) (1 - 4 rho/3 + O(rho^2)), an asymptote derived independently of the module.
    K, tau, _ = plant
    gap = limit - theta0
    rho = gap / (tau * omega0)
    U = model(plant).upper_input_bound(theta0, omega0, limit)
    assert U == pytest.approx(-(omega0**2) * tau / (2 * K * gap) * (1 - 4 * rho / 3), rel=1e-14 + rho**2)
    # The first case's peak lies ~1e-13 s into the hold, inside the reference's first grid cell, and is still
    # resolved: the reference's maximum climbs the whole gap (to within rounding of theta ~ 1, 2e-4 of a 1e-12 gap).
    if gap > 1e-13:
        top = ref_theta_max(plant, theta0, omega0, U)
        assert abs(top - limit) <= 1e-3 * gap
        assert top - theta0 >= 0.999 * gap


def test_upper_input_bound_without_a_limit():
    assert model(PAPER).upper_input_bound(0.0, 15.0, math.inf) == math.inf
