"""``Trajectory.from_arrays`` on a log from hardware: what is not given is derived from what is (never zero)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcbf import Trajectory, compute_metrics

TS = 0.005
THETA_MAX = 1.14


def hardware_log():
    """Two periods of a 2 s sine, the servo overshooting to 1.3 rad at t = 0.5 s and -1.3 rad at 1.5 s."""
    t = np.arange(800) * TS
    r = 1.0 * np.sin(math.pi * t)
    y = 1.3 * np.sin(math.pi * t)
    return t, r, y


def test_a_log_of_r_and_y_reports_its_violation_and_error():
    _, r, y = hardware_log()
    traj = Trajectory.from_arrays(TS, THETA_MAX, r=r, y=y)
    m = compute_metrics(traj)
    # |y| peaks at 1.3 rad (sin(pi t) = 1 exactly at t = 0.5 s, sample 100): 1.3 - 1.14 = 0.16 rad outside.
    assert m["max_violation_rad"] == pytest.approx(1.3 - THETA_MAX, rel=1e-12)
    assert m["max_violation_sampled_rad"] == pytest.approx(1.3 - THETA_MAX, rel=1e-12)
    assert m["min_h_rad"] == pytest.approx(THETA_MAX - 1.3, rel=1e-12)
    # Samples outside: |1.3 sin(pi k Ts)| > 1.14, counted independently of the module.
    outside = np.count_nonzero(np.abs(1.3 * np.sin(math.pi * np.arange(800) * TS)) > THETA_MAX)
    assert outside > 0 and m["steps_outside"] == m["steps_outside_sampled"] == outside
    # e = r - y = -0.3 sin(pi t): max |e| = 0.3 rad; overshoot of y over A = 1: 30 %.
    assert m["max_error_deg"] == pytest.approx(math.degrees(0.3), rel=1e-12)
    assert m["overshoot_pct"] == pytest.approx(30.0, rel=1e-12)
    np.testing.assert_array_equal(traj.theta, y)
    np.testing.assert_array_equal(traj.e, r - y)


def test_derived_arrays_of_a_log():
    t, r, y = hardware_log()
    u = 2.0 * np.cos(math.pi * t)
    traj = Trajectory.from_arrays(TS, THETA_MAX, t=t, r=r, theta=y, u=u)
    np.testing.assert_array_equal(traj.y, y)  # y from theta
    np.testing.assert_array_equal(traj.u_nom, u)  # no filter: the nominal voltage was applied
    np.testing.assert_array_equal(traj.theta_hold_max, y)
    np.testing.assert_array_equal(traj.h_upper, THETA_MAX - y)
    # omega: the backward difference (y[k] - y[k-1]) / Ts, 0 at rest at the start.
    np.testing.assert_allclose(traj.omega[1:], (y[1:] - y[:-1]) / TS, rtol=1e-12)
    assert traj.omega[0] == 0.0
    np.testing.assert_array_equal(traj.omega_meas, traj.omega)
    assert np.all(traj.u_lower == -math.inf) and np.all(traj.u_upper == math.inf)  # no filter, no bounds
    assert compute_metrics(traj)["peak_u_nom_V"] == pytest.approx(2.0, rel=1e-12)


def test_r_from_y_and_e():
    _, r, y = hardware_log()
    traj = Trajectory.from_arrays(TS, THETA_MAX, y=y, e=r - y)
    np.testing.assert_allclose(traj.r, r, rtol=0, atol=1e-15)
    assert traj.amplitude_rad == pytest.approx(1.0, abs=1e-15)


def test_given_arrays_are_kept_as_given():
    _, r, y = hardware_log()
    theta = y + 0.01  # the true angle differs from the measurement (an encoder offset)
    traj = Trajectory.from_arrays(TS, THETA_MAX, r=r, y=y, theta=theta, e=np.zeros(800))
    np.testing.assert_array_equal(traj.theta, theta)
    np.testing.assert_array_equal(traj.y, y)
    np.testing.assert_array_equal(traj.e, np.zeros(800))
    assert compute_metrics(traj)["max_violation_rad"] == pytest.approx(1.31 - THETA_MAX, rel=1e-12)
