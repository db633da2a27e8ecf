"""Closed-loop behaviour on the exact linear plant against closed forms."""

import math

import numpy as np
import pytest

from rcbf.builder import simulate
from rcbf.core.cbf import project
from rcbf.core.config import PAPER_TS, CBFParams, ControllerParams, PlantParams
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import STATUS_SOLVED


def _freq_response_P(w_ts: float) -> complex:
    """P(e^{jw}) = C (zI - Ad)^-1 Bd from the ZOH matrices (independent of python-control's tf)."""
    d = discretize_zoh(continuous_model(PlantParams()), 0.005)
    z = np.exp(1j * w_ts)
    return complex((d.C @ np.linalg.solve(z * np.eye(2) - d.A, d.B))[0, 0])


def _sensitivity(w_ts: float) -> complex:
    ctrl = ControllerParams()
    z = np.exp(1j * w_ts)
    C = ctrl.kp + ctrl.kd * (1 - 1 / z) / PAPER_TS
    return 1.0 / (1.0 + C * _freq_response_P(w_ts))


def test_pd_steady_state_error_is_S_times_A():
    A, T = 1.134, 2.0
    traj = simulate(controller="pd", reference="sine", amplitude_rad=A, duration_s=10.0)
    w_ts = 2 * math.pi / T * 0.005
    expected = abs(_sensitivity(w_ts)) * A
    last = traj.e[-400:]  # the last full period; the PD transient (poles |z| <= 0.84) is long gone
    # Peak of a sampled sinusoid: 400 samples a period put the sample within pi/400 of the crest, so the
    # sampled peak is at least cos(pi/400) = 0.99997 of the amplitude.
    assert np.max(np.abs(last)) == pytest.approx(expected, rel=1e-4)


def test_rc_error_converges_to_S_times_one_minus_Q():
    # With L = 1/Ps the error is e = S (1 - Q z^-N) r (see README "Closed forms"): at the reference frequency
    # (z^N = 1) its amplitude is |S| |1 - Q| A, reached one period after the start.
    A, T, ts = 1.134, 2.0, 0.005
    traj = simulate(controller="rc", reference="sine", amplitude_rad=A, duration_s=8.0)
    w_ts = 2 * math.pi / T * ts
    one_minus_q = 1 - (0.5 + 0.5 * math.cos(w_ts))
    expected = abs(_sensitivity(w_ts)) * one_minus_q * A
    first_period = np.max(np.abs(traj.e[:400]))
    last_period = np.max(np.abs(traj.e[-400:]))
    assert last_period < 1e-3 * first_period
    # The tiny remaining error also carries Q's second-harmonic-free residue of the start; 5 % covers the
    # sampled peak and the decay of the PD transient through S.
    assert last_period == pytest.approx(expected, rel=0.05)


def test_qp_answer_equals_closed_form_clip_every_step():
    traj = simulate(controller="rc-cbf", reference="cosine", disturbance="paper", duration_s=8.0)
    assert np.all(traj.qp_status == STATUS_SOLVED)
    clip = np.array([project(un, lo, hi, -math.inf, math.inf)[0]
                     for un, lo, hi in zip(traj.u_nom, traj.u_lower, traj.u_upper, strict=True)])
    # eps_abs = 1e-11 on rows normalised to volts; the filter's own check is 1e-9 V.
    np.testing.assert_allclose(traj.u, clip, rtol=0, atol=1e-9)
    assert np.any(traj.active_upper) and np.any(traj.active_lower)  # the test exercised both bounds


def test_qp_with_input_bounds_counts_infeasible_and_respects_bounds():
    cbf = CBFParams(u_min_V=-10.0, u_max_V=10.0)
    traj = simulate(controller="rc-cbf", reference="cosine", duration_s=4.0, cbf=cbf)
    assert np.all(np.abs(traj.u) <= 10.0 + 1e-12)
    assert np.all(np.isfinite(traj.u))
    infeasible = traj.qp_infeasible
    # Where infeasible, the applied input is an input bound; elsewhere it is the clip.
    assert np.all(np.isin(traj.u[infeasible], [-10.0, 10.0]))
    ok = ~infeasible
    clip = np.array([project(un, lo, hi, -10, 10)[0]
                     for un, lo, hi in zip(traj.u_nom[ok], traj.u_lower[ok], traj.u_upper[ok], strict=True)])
    np.testing.assert_allclose(traj.u[ok], clip, atol=1e-9)


@pytest.mark.parametrize("reference", ["sine", "cosine", "triangle", "paper"])
def test_cbf_keeps_linear_plant_inside_without_disturbance(reference):
    for controller in ("rc-cbf", "pd-cbf"):
        traj = simulate(controller=controller, reference=reference, duration_s=20.0)
        assert np.max(np.abs(traj.theta)) <= 1.14 + 1e-9, (controller, reference)


def test_unfiltered_rc_leaves_the_safe_set_on_cosine():
    # The check can fail: without the filter, RC's transient after t = 2 s leaves |theta| <= 1.14.
    traj = simulate(controller="rc", reference="cosine", duration_s=6.0)
    assert np.max(np.abs(traj.theta)) > 1.14


def test_determinism():
    a = simulate(controller="rc-cbf", reference="cosine", disturbance="paper", duration_s=4.0)
    b = simulate(controller="rc-cbf", reference="cosine", disturbance="paper", duration_s=4.0)
    for name, arr in a.arrays().items():
        if name != "qp_time_s":
            np.testing.assert_array_equal(arr, getattr(b, name), err_msg=name)


def test_trace_times_and_reference_phases():
    traj = simulate(controller="pd", reference="cosine", duration_s=2.0)
    assert traj.n_steps == 400
    assert traj.t[1] == pytest.approx(0.005)
    assert traj.r[0] == pytest.approx(-1.134)
    assert traj.y[0] == 0.0 and traj.theta[0] == 0.0


def test_output_injection_adds_to_measurement():
    traj = simulate(controller="pd", reference="sine", disturbance="paper", injection="output",
                             duration_s=2.0)
    np.testing.assert_allclose(traj.y, traj.theta + traj.d, atol=0)
