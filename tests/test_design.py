"""Table 1 pipeline against the paper's printed numbers and closed forms."""

import math

import numpy as np
import pytest

from rcbf.core.config import ConfigError, ControllerParams, PlantParams
from rcbf.core.design import (
    design_rc,
    pd_controller,
    q_bandwidth_hz,
    q_response,
    rc_stability_norm,
    validate_q,
    validate_symmetric,
)
from rcbf.core.plant import continuous_model, discretize_zoh, plant_tf_discrete


def test_zoh_matches_eq30():
    # Paper eq. 30 prints 5 significant figures; compare to half a unit in the last printed place.
    d = discretize_zoh(continuous_model(PlantParams()), 0.005)
    assert d.A[0, 0] == 1.0 and d.A[1, 0] == 0.0
    assert d.A[0, 1] == pytest.approx(0.0045613, abs=5e-8)
    assert d.A[1, 1] == pytest.approx(0.8298, abs=5e-5)
    assert d.B[0, 0] == pytest.approx(0.00076337, abs=5e-9)
    assert d.B[1, 0] == pytest.approx(0.29614, abs=5e-6)


def test_zoh_closed_form():
    # Closed form of the ZOH of K/(s(tau s+1)): a = exp(-Ts/tau).
    K, tau, ts = 1.74, 0.0268, 0.005
    a = math.exp(-ts / tau)
    d = discretize_zoh(continuous_model(PlantParams(K, tau)), ts)
    np.testing.assert_allclose(d.A, [[1, tau * (1 - a)], [0, a]], rtol=1e-13)
    np.testing.assert_allclose(d.B[:, 0], [K * (ts - tau * (1 - a)), K * (1 - a)], rtol=1e-12)


def test_plant_pole_zero_eq31():
    P = plant_tf_discrete(PlantParams(), 0.005)
    poles = sorted(P.poles().real)
    # The paper prints 0.8285 for the second pole, but exp(-Ts/tau) = 0.8298 (and eq. 30 prints 0.8298):
    # eq. 31's 0.8285 is a typo or rounding slip, so we hold the pole to the closed form.
    assert poles[0] == pytest.approx(math.exp(-0.005 / 0.0268), abs=1e-12)
    assert poles[0] == pytest.approx(0.8298, abs=5e-5)
    assert poles[1] == pytest.approx(1.0, abs=1e-12)
    assert P.zeros()[0].real == pytest.approx(-0.9397, abs=1e-4)


def test_pd_zero_eq32():
    C = pd_controller(ControllerParams(), 0.005)
    assert C.zeros()[0].real == pytest.approx(0.833, abs=5e-4)


def test_ps_poles_zeros(paper_design):
    poles = paper_design.Ps.poles()
    real = poles[np.abs(poles.imag) < 1e-9].real
    cplx = poles[poles.imag > 1e-9]
    assert real[0] == pytest.approx(0.836, abs=5e-4)
    assert cplx[0].real == pytest.approx(0.4073, abs=5e-5)
    assert cplx[0].imag == pytest.approx(0.0444, abs=5e-5)
    zeros = sorted(paper_design.Ps.zeros().real)
    assert zeros == pytest.approx([-0.9397, 0.833], abs=5e-4)
    # Leading coefficient 0.17924 of eq. 32.
    # Ours is (Kp + Kd/Ts) * Bd[0] = 0.179201; the paper's 0.17924 matches that to 2e-4 relative (its
    # coefficients are printed rounded, e.g. Bd[0] as 0.0007634).
    assert float(np.squeeze(paper_design.Ps.num[0][0])[0]) == pytest.approx(0.17924, rel=3e-4)


def test_relative_degree_and_n(paper_design):
    assert paper_design.n_L == 1  # eq. 32: "a relative degree of one"
    assert paper_design.n_period == 400  # N = Tr/Ts = 2/0.005


def test_L_times_Ps_is_one(paper_design):
    z = np.exp(1j * np.linspace(0.01, 3.1, 50))
    np.testing.assert_allclose(paper_design.L(z) * paper_design.Ps(z), 1.0, atol=1e-10)
    assert rc_stability_norm(paper_design) < 1e-9


def test_proper_compensator_is_z_minus_nL_L(paper_design):
    z = np.exp(1j * np.linspace(0.01, 3.1, 50))
    zi = 1 / z
    num = np.polyval(paper_design.L_num[::-1], zi)
    den = np.polyval(paper_design.L_den[::-1], zi)
    np.testing.assert_allclose(num / den, paper_design.L(z) * z ** (-paper_design.n_L), rtol=1e-10)


def test_q_bandwidth_closed_form():
    # |Q| = 0.5 + 0.5 cos(w Ts) = 1/sqrt(2)  =>  w Ts = acos(sqrt(2) - 1).
    expected = math.acos(math.sqrt(2) - 1) / (2 * math.pi * 0.005)
    assert q_bandwidth_hz((0.5, 0.25), 0.005) == pytest.approx(expected, rel=1e-9)
    # The paper prints 36.35 Hz, 0.15 % below the closed form 36.41 Hz (likely read off a frequency grid).
    assert q_bandwidth_hz((0.5, 0.25), 0.005) == pytest.approx(36.35, rel=2e-3)


@pytest.mark.parametrize("q", [(0.5, 0.25), (0.4, 0.2, 0.1), (1.0,), (0.2, 0.2, 0.1, 0.1)])
def test_q_unity_dc_gain_and_zero_phase(q):
    assert q_response(q, np.array(0.0)) == pytest.approx(1.0, abs=1e-12)
    assert np.isrealobj(q_response(q, np.linspace(0, 3, 10)))


def test_q_refuses_bad_coefficients():
    with pytest.raises(ConfigError, match="q0"):
        validate_q((0.5, 0.3))
    with pytest.raises(ConfigError, match="symmetric"):
        validate_symmetric([0.2, 0.5, 0.3])
    assert validate_symmetric([0.25, 0.5, 0.25]) == (0.5, 0.25)


def test_period_not_whole_number_of_samples():
    with pytest.raises(ConfigError, match="whole number"):
        design_rc(PlantParams(), ControllerParams(), ts=0.005, period_s=2.0025)


def test_unstable_ps_refused():
    # A large Kp with the derivative removed destabilises the loop: 1 + C P has roots outside the circle.
    with pytest.raises(ConfigError, match="unstable"):
        design_rc(PlantParams(), ControllerParams(kp=2000.0, kd=0.0))


def test_non_minimum_phase_ps_refused():
    # K/(s(tau s+1)) under ZOH always gives a minimum-phase Ps, so use a discrete plant with a zero at 1.5.
    import control as ct

    P = ct.tf([1.0, -1.5], [1.0, -0.5, 0.0], 0.005)
    with pytest.raises(ConfigError, match="non-minimum-phase: zeros 1.5"):
        design_rc(PlantParams(), ControllerParams(kp=0.1, kd=0.0), P=P)
