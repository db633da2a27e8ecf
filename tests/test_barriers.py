"""rcbf.core.barriers against the exponential-CBF conditions written out by hand for the servo (eq. 36-47).

The plant is x = [theta, omega], theta' = omega, omega' = (K u - omega)/tau. For h = theta_max - theta:
h' = -omega, h'' = (omega - K u)/tau, and h'' + (p1 + p2) h' + p1 p2 h >= 0 reads
-(K/tau) u + [-p1 p2, 1/tau - (p1 + p2)] . x + p1 p2 theta_max >= 0. For h = omega_max - omega (relative degree 1):
h' = (omega - K u)/tau, and h' + p h >= 0 reads -(K/tau) u + [0, 1/tau - p] . x + p omega_max >= 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcbf.core.barriers import (
    AffineBarrier,
    barrier_constraint,
    constraint_for,
    position_limits,
    relative_degree,
    safe_set_barriers,
    velocity_limits,
)
from rcbf.core.config import CBFParams, ConfigError, PlantParams
from rcbf.core.plant import continuous_model

K, TAU = 1.74, 0.0268
MODEL = continuous_model(PlantParams(K=K, tau=TAU))


def test_h_is_the_affine_function_of_the_state():
    b = AffineBarrier("mine", (2.0, -0.5), 0.25)
    assert b.h(0.1, 0.4) == pytest.approx(2.0 * 0.1 - 0.5 * 0.4 + 0.25, rel=1e-15)
    assert b.c == (2.0, -0.5) and isinstance(b.c[0], float)


@pytest.mark.parametrize("kwargs", [
    dict(c=(math.nan, 0.0), d=1.0), dict(c=(1.0, 0.0), d=math.inf), dict(c=(1.0, 0.0), d=1.0, poles=(0.0, 5.0)),
    dict(c=(1.0, 0.0), d=1.0, poles=(-1.0,)), dict(c=(1.0, 0.0), d=1.0, poles=(math.inf, 1.0)),
])
def test_non_finite_coefficients_and_non_positive_poles_are_refused(kwargs):
    with pytest.raises(ConfigError, match="barrier bad"):
        AffineBarrier("bad", **kwargs)


def test_position_and_velocity_limits():
    upper, lower = position_limits(1.14)
    assert (upper.h(1.0, 0.0), lower.h(1.0, 0.0)) == pytest.approx((0.14, 2.14), rel=1e-15)  # theta_max -/+ theta
    assert (upper.h(-1.2, 9.0), lower.h(-1.2, 9.0)) == pytest.approx((2.34, -0.06), rel=1e-14)
    w_up, w_lo = velocity_limits(5.0, 20.0)
    assert (w_up.h(0.3, 4.0), w_lo.h(0.3, 4.0)) == (1.0, 9.0) and w_up.poles == w_lo.poles == (20.0,)


def test_safe_set_barriers_of_a_run():
    names = [b.name for b in safe_set_barriers(CBFParams())]
    assert names == ["upper", "lower"]  # no velocity limit by default
    tight = safe_set_barriers(CBFParams(theta_max_rad=1.0, margin_rad=0.25, omega_max_rad_s=6.0))
    assert [b.name for b in tight] == ["upper", "lower", "omega_upper", "omega_lower"]
    assert tight[0].h(0.75, 0.0) == pytest.approx(0.0, abs=1e-15)  # theta_max - margin
    assert tight[2].h(0.0, 6.0) == 0.0
    extra = AffineBarrier("wall", (-1.0, 0.0), 0.5)
    assert safe_set_barriers(CBFParams(), [extra])[-1] is extra
    with pytest.raises(ConfigError, match="unique"):
        safe_set_barriers(CBFParams(), [AffineBarrier("upper", (1.0, 0.0), 0.1)])


def test_relative_degree_of_the_servo():
    assert relative_degree(np.array([-1.0, 0.0]), MODEL) == 2  # position: u acts through omega
    assert relative_degree(np.array([0.0, 1.0]), MODEL) == 1
    assert relative_degree(np.array([1.0, 1.0]), MODEL) == 1
    with pytest.raises(ConfigError, match="relative degree"):
        relative_degree(np.array([0.0, 0.0]), MODEL)


@pytest.mark.parametrize("p1, p2", [(65.0, 65.0), (30.0, 80.0)])
def test_position_constraint_in_closed_form(p1, p2):
    con = barrier_constraint("upper", np.array([-1.0, 0.0]), 1.14, MODEL, (p1, p2))
    assert con.relative_degree == 2
    assert con.g == pytest.approx(-K / TAU, rel=1e-14)
    np.testing.assert_allclose(con.m, [-p1 * p2, 1 / TAU - (p1 + p2)], rtol=1e-14)
    assert con.c == pytest.approx(p1 * p2 * 1.14, rel=1e-14)
    low = barrier_constraint("lower", np.array([1.0, 0.0]), 1.14, MODEL, (p1, p2))
    # The mirror image: h = theta + theta_max gives g -> -g, m -> -m, the same c.
    assert low.g == pytest.approx(K / TAU, rel=1e-14) and low.c == pytest.approx(con.c, rel=1e-14)
    np.testing.assert_allclose(low.m, -con.m, rtol=1e-14)


def test_velocity_constraint_in_closed_form():
    con = barrier_constraint("omega_upper", np.array([0.0, -1.0]), 5.0, MODEL, (20.0,))
    assert con.relative_degree == 1
    assert con.g == pytest.approx(-K / TAU, rel=1e-14)
    np.testing.assert_allclose(con.m, [0.0, 1 / TAU - 20.0], rtol=1e-14, atol=0.0)
    assert con.c == pytest.approx(100.0, rel=1e-15)


def test_pole_count_must_equal_the_relative_degree_and_huge_poles_are_refused():
    with pytest.raises(ConfigError, match="relative degree 2; 1 poles"):
        barrier_constraint("upper", np.array([-1.0, 0.0]), 1.14, MODEL, (65.0,))
    with pytest.raises(ConfigError, match="non-finite"):
        barrier_constraint("upper", np.array([-1.0, 0.0]), 1.14, MODEL, (1e200, 1e200))


def test_constraint_for_uses_the_barriers_poles_or_the_runs():
    cbf = CBFParams(lambda_=40.0, omega_max_rad_s=5.0, lambda_omega=15.0)
    default = constraint_for(position_limits(1.14)[0], MODEL, cbf)
    np.testing.assert_allclose(default.m, [-1600.0, 1 / TAU - 80.0], rtol=1e-14)  # (lambda, lambda)
    own = constraint_for(AffineBarrier("upper", (-1.0, 0.0), 1.14, (10.0, 20.0)), MODEL, cbf)
    np.testing.assert_allclose(own.m, [-200.0, 1 / TAU - 30.0], rtol=1e-14)
    vel = constraint_for(velocity_limits(5.0)[0], MODEL, cbf)
    np.testing.assert_allclose(vel.m, [0.0, 1 / TAU - 15.0], rtol=1e-14)  # the velocity pole
    assert vel.c == pytest.approx(75.0, rel=1e-15)
