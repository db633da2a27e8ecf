"""The CBF filter (eq. 48) against its closed-form answer: the scalar QP's solution is u_nom clipped to the interval
the barrier rows leave, computed here from the servo's constraints written out by hand (see tests/test_barriers.py):

- position, poles (p, p): u <= (tau/K) (omega/tau - 2 p omega + p^2 (theta_max - theta)),
                          u >= (tau/K) (omega/tau - 2 p omega - p^2 (theta_max + theta));
- velocity, pole q:       u <= (tau/K) (omega/tau + q (omega_max - omega)),
                          u >= (tau/K) (omega/tau - q (omega_max + omega)).

proxsuite's answer is checked to the filter's own verification tolerance (VERIFY_TOL_V = 1e-9 V; the QP is solved
to eps_abs = 1e-11 V, so the margin is about 100x).
"""

from __future__ import annotations

import math

import pytest

from rcbf.core.barriers import AffineBarrier
from rcbf.core.cbf import VERIFY_TOL_V, CBFFilter, project
from rcbf.core.config import CBFParams, PlantParams
from rcbf.core.plant import continuous_model
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, Observation

K, TAU, LAM, THETA_MAX = 1.74, 0.0268, 65.0, 1.14
MODEL = continuous_model(PlantParams(K=K, tau=TAU))


def obs(theta: float, omega: float) -> Observation:
    return Observation(k=0, t=0.0, r=0.0, y=theta, omega=omega, e=-theta)


def position_interval(theta, omega, p=LAM, theta_max=THETA_MAX):
    hi = TAU / K * (omega / TAU - 2 * p * omega + p * p * (theta_max - theta))
    lo = TAU / K * (omega / TAU - 2 * p * omega - p * p * (theta_max + theta))
    return lo, hi


def velocity_interval(omega, q, omega_max):
    return TAU / K * (omega / TAU - q * (omega_max + omega)), TAU / K * (omega / TAU + q * (omega_max - omega))


STATES = [(0.0, 0.0), (1.1, 2.0), (-1.0, -3.0), (0.5, -8.0), (1.14, 0.0), (1.2, 1.0)]  # the last one outside
U_NOMS = [0.0, 3.0, -250.0, 400.0]


@pytest.mark.parametrize("theta, omega", STATES)
@pytest.mark.parametrize("u_nom", U_NOMS)
def test_the_paper_filter_clips_u_nom_to_the_barrier_interval(theta, omega, u_nom):
    flt = CBFFilter(MODEL, CBFParams())
    lo, hi = position_interval(theta, omega)
    res = flt.filter(u_nom, obs(theta, omega))
    assert res.status == STATUS_SOLVED
    assert res.u_lower == pytest.approx(lo, rel=1e-12, abs=1e-12)
    assert res.u_upper == pytest.approx(hi, rel=1e-12, abs=1e-12)
    assert abs(res.u - min(max(u_nom, lo), hi)) <= VERIFY_TOL_V
    assert res.active_upper == (u_nom > hi) and res.active_lower == (u_nom < lo)


@pytest.mark.parametrize("theta, omega", STATES)
@pytest.mark.parametrize("u_nom", U_NOMS)
def test_velocity_barrier_and_an_extra_barrier_tighten_the_interval(theta, omega, u_nom):
    cbf = CBFParams(omega_max_rad_s=6.0, lambda_omega=20.0)
    wall = AffineBarrier("wall", (-1.0, 0.0), 0.9, (30.0, 30.0))  # theta <= 0.9 with its own poles
    flt = CBFFilter(MODEL, cbf, extra=[wall])
    p_lo, p_hi = position_interval(theta, omega)
    w_lo, w_hi = velocity_interval(omega, 20.0, 6.0)
    wall_hi = position_interval(theta, omega, p=30.0, theta_max=0.9)[1]
    lo, hi = max(p_lo, w_lo), min(p_hi, w_hi, wall_hi)
    res = flt.filter(u_nom, obs(theta, omega))
    assert (res.u_lower, res.u_upper) == pytest.approx((lo, hi), rel=1e-12, abs=1e-12)
    if lo <= hi:
        assert res.status == STATUS_SOLVED and abs(res.u - min(max(u_nom, lo), hi)) <= VERIFY_TOL_V
    else:  # the rows conflict: reported, and u stays between the two bounds it cannot both meet
        assert res.status == STATUS_INFEASIBLE and res.u_upper <= res.u <= res.u_lower  # (checked to lo, hi above)


@pytest.mark.parametrize("u_nom", U_NOMS)
def test_input_bounds_intersect_the_barrier_interval(u_nom):
    flt = CBFFilter(MODEL, CBFParams(u_min_V=-10.0, u_max_V=10.0))
    lo, hi = position_interval(0.3, 1.0)
    a, b = max(lo, -10.0), min(hi, 10.0)
    assert a <= b  # this state leaves room inside the box
    res = flt.filter(u_nom, obs(0.3, 1.0))
    assert res.status == STATUS_SOLVED and abs(res.u - min(max(u_nom, a), b)) <= VERIFY_TOL_V


def test_when_the_box_excludes_the_safe_interval_the_nearest_input_bound_wins():
    # Near the upper limit and moving out fast, the barrier needs a large negative voltage: hi < -10 V.
    lo, hi = position_interval(1.1, 10.0)
    assert hi < -10.0
    res = CBFFilter(MODEL, CBFParams(u_min_V=-10.0, u_max_V=10.0)).filter(0.0, obs(1.1, 10.0))
    assert res.status == STATUS_INFEASIBLE and res.u == -10.0


def test_project_is_the_clip_to_the_intersection():
    assert project(5.0, -1.0, 2.0, -math.inf, math.inf) == (2.0, True)
    assert project(-5.0, -1.0, 2.0, -math.inf, math.inf) == (-1.0, True)
    assert project(0.5, -1.0, 2.0, -math.inf, math.inf) == (0.5, True)
    assert project(5.0, -1.0, 2.0, -3.0, 1.5) == (1.5, True)
    assert project(0.0, 4.0, 6.0, -3.0, 3.0) == (3.0, False)  # safe interval above the box: the box's top
    assert project(0.0, 2.0, 1.0, -math.inf, math.inf) == (1.0, False)  # rows conflict: between them


def test_a_non_finite_nominal_input_falls_back_without_a_solve():
    res = CBFFilter(MODEL, CBFParams(u_min_V=-10.0, u_max_V=10.0)).filter(math.nan, obs(0.0, 0.0))
    assert res.status == STATUS_FALLBACK and res.u == 0.0 and res.qp_time_s == 0.0
    res = CBFFilter(MODEL, CBFParams()).filter(math.inf, obs(0.0, 0.0))
    lo, hi = position_interval(0.0, 0.0)
    assert res.status == STATUS_FALLBACK and res.u == pytest.approx(hi, rel=1e-12)
