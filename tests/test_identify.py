"""Identification of K and tau, on an exact ZOH plant with other values and on the MuJoCo SRV02."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.cli.main import main
from rcbf.core.config import PAPER_K, PAPER_TAU
from rcbf.core.protocols import Measurement, at_rest
from rcbf.paper.identify import CYCLES, FIT_WARN_REL, N_WINDOW, identify, plot_bode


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


# --- `rcbf identify`: the fit residual, its warning, the JSON ------------------------------------------------


def _identify_cli(capsys, *argv: str) -> tuple[dict, str]:
    code = main(["identify", "--json", *argv])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out), captured.err


@pytest.mark.parametrize(("backend", "floor"), [("linear", 1e-9), ("mujoco", 1e-6)])
def test_nominal_backends_fit_first_order_without_warning(capsys, backend: str, floor: float) -> None:
    # linear: the plant is exactly K/(s(tau s+1)) under ZOH, so the misfit is float rounding (~1e-15).
    # mujoco: RK4 at 0.1 ms tracks that model to ~1e-12 rad (tests/test_compare.py); 1e-6 leaves room.
    out, err = _identify_cli(capsys, "--backend", backend, "--plot", "")
    for method in ("frequency", "step"):
        assert 0 <= out[method]["fit_residual_rel"] < floor < FIT_WARN_REL, method
    assert out["fit_warn_rel"] == FIT_WARN_REL
    assert "warning" not in err


def _best_first_order_misfit_of_delayed_sines(K: float, tau: float, ts: float) -> float:
    """The least relative RMS misfit of any K'/(tau' s+1) (ZOH) to z^-1 K/(tau s+1) (ZOH) at the stepped sines.

    Written from the closed form K (1 - a)/(z - a), a = exp(-ts/tau), and minimised by Nelder-Mead: no code of
    rcbf.paper.identify is used, only its design frequencies (0.5-30 Hz, whole cycles in a 2 s window).
    """
    f = np.array(CYCLES) / (N_WINDOW * ts)
    z = np.exp(2j * np.pi * f * ts)

    def g(k: float, t: float) -> np.ndarray:
        a = np.exp(-ts / t)
        return k * (1 - a) / (z - a)

    delayed = g(K, tau) / z

    def cost(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.abs((g(np.exp(x[0]), np.exp(x[1])) - delayed) / delayed) ** 2)))

    sol = scipy.optimize.minimize(cost, [np.log(K), np.log(tau)], method="Nelder-Mead",
                                  options={"xatol": 1e-12, "fatol": 1e-15, "maxiter": 20000})
    return float(sol.fun)


def _best_first_order_misfit_of_delayed_step(K: float, tau: float, ts: float, V: float = 2.0, n: int = 100) -> float:
    """The same for a held step: omega delayed one sample against K' V (1 - exp(-t/tau')), RMS relative."""
    t = ts * np.arange(n + 1)
    delayed = np.where(t >= ts, K * V * (1 - np.exp(-(t - ts) / tau)), 0.0)
    sol = scipy.optimize.least_squares(lambda x: x[0] * V * (1 - np.exp(-t / x[1])) - delayed, [K, tau],
                                       xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return float(np.sqrt(np.mean(sol.fun**2)) / np.sqrt(np.mean(delayed**2)))


def test_one_sample_delay_gives_the_expected_misfit_and_a_warning(capsys, tmp_path) -> None:
    # One sample of delay multiplies the response by z^-1 = exp(-j w Ts): 54 deg of extra lag at 30 Hz, which no
    # first-order model reproduces together with its magnitude. The expected misfit is computed independently
    # (above): about 0.35 for the stepped sines and 0.021 for the step, both above FIT_WARN_REL.
    png = tmp_path / "bode.png"
    out, err = _identify_cli(capsys, "--backend", "mujoco", "--effect", "delay_samples=1", "--plot", str(png))
    sines = _best_first_order_misfit_of_delayed_sines(PAPER_K, PAPER_TAU, 0.005)
    step = _best_first_order_misfit_of_delayed_step(PAPER_K, PAPER_TAU, 0.005)
    assert out["frequency"]["fit_residual_rel"] == pytest.approx(sines, rel=1e-4)
    assert out["step"]["fit_residual_rel"] == pytest.approx(step, rel=1e-4)
    assert min(sines, step) > FIT_WARN_REL
    warnings = [ln for ln in err.splitlines() if ln.startswith("rcbf: warning:")]
    assert len(warnings) == 2 and "stepped sines" in warnings[0] and "voltage step" in warnings[1]
    assert out["effects"] == {"delay_samples": 1} and png.stat().st_size > 1000


def test_bode_plot_draws_the_fitted_model_beside_the_measured_points(tmp_path, monkeypatch) -> None:
    import matplotlib.figure

    drawn: list[list[str]] = []
    save = matplotlib.figure.Figure.savefig

    def spy(fig, *args, **kwargs):
        drawn.extend([line.get_label() for line in ax.get_lines()] for ax in fig.axes)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    plot_bode(identify(ExactPlant(PAPER_K, PAPER_TAU)), tmp_path / "bode.png")
    assert len(drawn) == 2  # magnitude and phase
    for labels in drawn:
        assert any(lab.startswith("fitted") for lab in labels) and "measured" in labels
        assert any(lab.startswith("target") for lab in labels)
