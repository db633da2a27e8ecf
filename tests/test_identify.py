"""Identification of K and tau, on an exact ZOH plant with other values and on the MuJoCo SRV02."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.core.config import PAPER_K, PAPER_TAU
from rcbf.core.protocols import Measurement, at_rest
from rcbf.paper.identify import identify, plot_bode


class ExactPlant:
    """K/(s(tau s + 1)) stepped exactly under ZOH (matrix exponential), independent of the backends."""

    name = "exact"

    def __init__(self, K: float, tau: float, ts: float = 0.005) -> None:
        self.ts = ts
        A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
        B = np.array([[0.0], [K / tau]])
        M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * ts)
        self.Ad, self.Bd = M[:2, :2], M[:2, 2]
        self.x = np.zeros(2)

    def reset(self) -> Measurement:
        self.x = np.zeros(2)
        return at_rest()

    def step(self, voltage_V: float) -> Measurement:
        self.x = self.Ad @ self.x + self.Bd * voltage_V
        return at_rest(float(self.x[0]), float(self.x[1]))  # identification needs no hold extremes


@pytest.mark.parametrize("method", ["frequency", "step"])
@pytest.mark.parametrize(("K", "tau"), [(1.2, 0.04), (2.5, 0.015)])
def test_recovers_an_exact_plant(method: str, K: float, tau: float) -> None:
    r = identify(lambda: ExactPlant(K, tau), method=method, K_target=K, tau_target=tau)
    # Noiseless exact data: the fit is limited by float rounding and the solver's 1e-15 tolerances.
    assert abs(r.K_error_rel) < 1e-9 and abs(r.tau_error_rel) < 1e-9


@pytest.mark.parametrize("method", ["frequency", "step"])
def test_mujoco_srv02_identifies_as_the_papers_plant(method: str) -> None:
    r = identify(MujocoBackend, method=method)
    assert r.K_target == PAPER_K and r.tau_target == PAPER_TAU
    # Required: 0.2 %. RK4 at 0.1 ms tracks the exact ZOH model to ~1e-12 rad, so 1e-8 holds with room.
    assert abs(r.K_error_rel) < 2e-3 and abs(r.tau_error_rel) < 2e-3
    assert abs(r.K_error_rel) < 1e-8 and abs(r.tau_error_rel) < 1e-8


def test_frequency_result_and_bode_plot(tmp_path) -> None:
    r = identify(ExactPlant(PAPER_K, PAPER_TAU))
    assert r.freq_hz.shape == r.magnitude.shape == r.phase_rad.shape == r.velocity_response.shape
    # theta/V of K/(s(tau s+1)) at the lowest frequency: ~K/w in magnitude (ZOH adds < 0.1 % at 0.5 Hz).
    w = 2 * np.pi * r.freq_hz[0]
    assert r.magnitude[0] == pytest.approx(abs(PAPER_K / (1j * w * (1j * w * PAPER_TAU + 1))), rel=1e-3)
    png = plot_bode(r, tmp_path / "bode.png")
    assert png.stat().st_size > 1000


def test_unknown_method_is_rejected() -> None:
    with pytest.raises(ValueError, match="method"):
        identify(ExactPlant(1.0, 0.02), method="chirp")
