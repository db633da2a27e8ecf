"""Identify a backend as K/(s(tau s + 1)) from stepped sines or a voltage step, through its own step."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.optimize

from rcbf.core.config import PAPER_K, PAPER_TAU
from rcbf.core.protocols import Backend, Measurement, Observation

METHODS = ("frequency", "step")
# Stepped-sine design: a 2 s window (N = 400 samples at 5 ms) holds a whole number m of cycles of each sine,
# so the DFT bin m is exact; 0.5 Hz to 30 Hz brackets the corner 1/(2 pi tau) ~ 6 Hz.
N_WINDOW = 400
CYCLES = (1, 2, 4, 6, 8, 12, 16, 24, 32, 48, 60)
N_SETTLE = 200  # 1 s (~37 tau) of settling before each window: the transient a^k is below 1e-15
# Above this relative misfit the identified K and tau describe the backend poorly: a first-order model does not
# fit (a delay, a resonance, backlash...). 1 % is far above the floor of an exact first-order plant (1e-15: float
# rounding; MuJoCo's nominal SRV02 gives the same) and below the misfit of one sample of delay (35 % for the
# stepped sines, 2.1 % for the step; tests/test_identify.py derives both without this module).
FIT_WARN_REL = 0.01


@dataclass(frozen=True)
class IdentifyResult:
    """Identified velocity gain and time constant, with the measurements they came from.

    Attributes
    ----------
    method : str
        ``frequency`` (stepped sines) or ``step`` (voltage step).
    K, tau : float
        Identified gain in rad/(V s) and time constant in s.
    K_target, tau_target : float
        The values the backend should identify as.
    ts : float
        Sampling period in s.
    freq_hz : ndarray
        Stepped-sine frequencies in Hz (empty for ``step``).
    magnitude : ndarray
        Measured |theta/V| in rad/V at `freq_hz`.
    phase_rad : ndarray
        Measured phase of theta/V in rad at `freq_hz`.
    velocity_response : ndarray
        Measured complex omega/V in rad/(V s) at `freq_hz`.
    t_s, omega_rad_s : ndarray
        Step method: sample times in s and the measured velocity in rad/s (empty for ``frequency``).
    fit_residual_rel : float
        How well the fitted first-order model explains the measurements: the RMS over the measured points of
        |model - measured| / |measured| (frequency), or RMS(model - measured) / RMS(measured) (step).
        Near 1e-15 for the exact linear plant; above FIT_WARN_REL the plant is not K/(s(tau s+1)).
    """

    method: str
    K: float
    tau: float
    K_target: float
    tau_target: float
    ts: float
    freq_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    magnitude: np.ndarray = field(default_factory=lambda: np.zeros(0))
    phase_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    velocity_response: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    omega_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fit_residual_rel: float = math.nan

    @property
    def K_error_rel(self) -> float:
        """(K - K_target) / K_target."""
        return (self.K - self.K_target) / self.K_target

    @property
    def tau_error_rel(self) -> float:
        """(tau - tau_target) / tau_target."""
        return (self.tau - self.tau_target) / self.tau_target


def velocity_zoh(K: float, tau: float, ts: float, z: np.ndarray) -> np.ndarray:
    """ZOH-sampled K/(tau s + 1): omega_k / u_k = K (1 - a) / (z - a), a = exp(-ts/tau)."""
    a = math.exp(-ts / tau)
    return K * (1 - a) / (z - a)


def position_zoh(K: float, tau: float, ts: float, z: np.ndarray) -> np.ndarray:
    """ZOH-sampled K/(s (tau s + 1)): theta_k / u_k, from the exact discretisation (rad/V)."""
    a = math.exp(-ts / tau)
    b1 = K * (ts - tau * (1 - a))  # numerator b1 z + b0 of the exact ZOH transfer function
    b0 = K * (tau * (1 - a) - a * ts)
    return (b1 * z + b0) / ((z - 1) * (z - a))


def _fit_first_order(ts: float, residual_at: Callable[[float, float], np.ndarray], a0: float, b0: float):
    """Refine (a, b) -> (K, tau) from a linear first guess by least squares on log K, log tau."""
    K0, tau0 = b0 / (1 - a0), -ts / math.log(a0)

    def res(x: np.ndarray) -> np.ndarray:
        return residual_at(math.exp(x[0]), math.exp(x[1]))

    sol = scipy.optimize.least_squares(
        res, [math.log(K0), math.log(tau0)], xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    return math.exp(sol.x[0]), math.exp(sol.x[1])


def _stepped_sines(backend: Backend, amplitude_V: float, cycles: Sequence[int]):
    k = np.arange(N_SETTLE + N_WINDOW)
    vel, pos = [], []
    for m in cycles:
        u = amplitude_V * np.sin(2 * np.pi * m * k / N_WINDOW)
        theta, omega = np.zeros(k.size), np.zeros(k.size)
        meas = backend.reset()
        for i, uk in enumerate(u):  # theta_k, omega_k are measured before u_k is applied
            theta[i], omega[i] = meas.theta_rad, meas.omega_rad_s
            meas = backend.step(float(uk))
        basis = np.exp(-2j * np.pi * m * k[N_SETTLE:] / N_WINDOW)
        U = u[N_SETTLE:] @ basis
        vel.append((omega[N_SETTLE:] @ basis) / U)
        pos.append((theta[N_SETTLE:] @ basis) / U)
    return np.array(vel), np.array(pos)


def _identify_frequency(backend: Backend, K_target: float, tau_target: float, amplitude_V: float):
    ts = backend.ts
    cycles = tuple(CYCLES)
    freq_hz = np.array(cycles) / (N_WINDOW * ts)
    z = np.exp(2j * np.pi * freq_hz * ts)
    G, P = _stepped_sines(backend, amplitude_V, cycles)
    # G z = a G + b is linear in the real pair (a, b): a first guess, exact for a noiseless linear plant.
    A = np.column_stack([G, np.ones_like(G)])
    A, rhs = np.vstack([A.real, A.imag]), np.concatenate([(G * z).real, (G * z).imag])
    a0, b0 = np.linalg.lstsq(A, rhs, rcond=None)[0]

    def residual(K: float, tau: float) -> np.ndarray:
        r = (velocity_zoh(K, tau, ts, z) - G) / np.abs(G)  # relative, so every frequency weighs alike
        return np.concatenate([r.real, r.imag])

    K, tau = _fit_first_order(ts, residual, a0, b0)
    misfit = float(np.sqrt(np.mean(np.abs((velocity_zoh(K, tau, ts, z) - G) / G) ** 2)))
    return IdentifyResult(
        "frequency", K, tau, K_target, tau_target, ts, freq_hz, np.abs(P), np.unwrap(np.angle(P)), G,
        fit_residual_rel=misfit,
    )


def _identify_step(backend: Backend, K_target: float, tau_target: float, amplitude_V: float, n_steps: int):
    ts = backend.ts
    omega = np.zeros(n_steps + 1)
    omega[0] = backend.reset().omega_rad_s
    for i in range(n_steps):
        omega[i + 1] = backend.step(amplitude_V).omega_rad_s
    # Under a held step the samples obey omega_{k+1} = a omega_k + b V exactly: linear first guess.
    A = np.column_stack([omega[:-1], np.full(n_steps, amplitude_V)])
    a0, b0 = np.linalg.lstsq(A, omega[1:], rcond=None)[0]
    t = ts * np.arange(n_steps + 1)

    def residual(K: float, tau: float) -> np.ndarray:
        return K * amplitude_V * (1 - np.exp(-t / tau)) - omega

    K, tau = _fit_first_order(ts, residual, a0, b0)
    rms = float(np.sqrt(np.mean(omega**2)))
    misfit = float(np.sqrt(np.mean(residual(K, tau) ** 2))) / rms if rms > 0 else math.nan
    return IdentifyResult("step", K, tau, K_target, tau_target, ts, t_s=t, omega_rad_s=omega,
                          fit_residual_rel=misfit)


def identify(
    backend: Backend | Callable[[], Backend],
    method: str = "frequency",
    K_target: float = PAPER_K,
    tau_target: float = PAPER_TAU,
    amplitude_V: float = 2.0,
    n_steps: int = 100,
) -> IdentifyResult:
    """Identify K/(s(tau s + 1)) from a backend driven open loop through its own `step`.

    Parameters
    ----------
    backend : Backend or callable returning one
        The plant; reset before each experiment.
    method : str
        ``frequency``: stepped sines (0.5-30 Hz), complex omega/V fitted to the ZOH-sampled K/(tau s + 1).
        ``step``: a held voltage step, omega fitted to K V (1 - exp(-t/tau)) at the sample instants (exact
        under ZOH).
    K_target, tau_target : float
        Expected K in rad/(V s) and tau in s, for the reported errors.
    amplitude_V : float
        Sine amplitude or step height in V.
    n_steps : int
        Step method: control periods recorded after the step (default 0.5 s at 5 ms, ~19 tau).

    Returns
    -------
    IdentifyResult
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)} (got {method!r})")
    plant = backend() if isinstance(backend, type) or not hasattr(backend, "step") else backend
    if method == "frequency":
        return _identify_frequency(plant, K_target, tau_target, amplitude_V)
    return _identify_step(plant, K_target, tau_target, amplitude_V, n_steps)


def plot_bode(result: IdentifyResult, path: str | Path) -> Path:
    """Bode plot of the measured theta/V against K/(s(tau s + 1)) (ZOH) at the target and at the fitted values.

    Parameters
    ----------
    result : IdentifyResult
        A ``frequency`` result.
    path : str or Path
        PNG file to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if result.freq_hz.size == 0:
        raise ValueError("plot_bode needs a frequency-response result (method='frequency')")
    f = np.logspace(np.log10(result.freq_hz[0] / 2), np.log10(0.45 / result.ts), 400)  # stop short of Nyquist
    z = np.exp(2j * np.pi * f * result.ts)
    K, tau = result.K_target, result.tau_target
    target = position_zoh(K, tau, result.ts, z)
    fitted = position_zoh(result.K, result.tau, result.ts, z)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for ax, fn in (
        (ax_m, lambda g: 20 * np.log10(np.abs(g))),
        (ax_p, lambda g: np.degrees(np.unwrap(np.angle(g)))),
    ):
        ax.semilogx(f, fn(target), label=f"target K/(s(tau s+1)), K={K:g}, tau={tau:g} (ZOH, Ts={result.ts:g} s)")
        ax.semilogx(f, fn(fitted), "--", label=f"fitted, K={result.K:.5g}, tau={result.tau:.5g}")
        ax.grid(True, which="both", alpha=0.3)
    ax_m.semilogx(result.freq_hz, 20 * np.log10(result.magnitude), "o", label="measured")
    ax_p.semilogx(result.freq_hz, np.degrees(result.phase_rad), "o", label="measured")
    ax_m.set_ylabel("|theta/V| (dB rad/V)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_m.set_title(
        f"identified K={result.K:.5g} (error {result.K_error_rel:+.1e}), tau={result.tau:.5g} "
        f"(error {result.tau_error_rel:+.1e}); fit residual {result.fit_residual_rel:.1e}", fontsize=9
    )
    ax_m.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


class _Driven:
    """The run's plant as its controller drives it: the loop's stepper given each u_nom (actuator effects on,
    no filter, the true state read)."""

    _OBS = Observation(0, 0.0, 0.0, 0.0, 0.0, 0.0)  # no filter reads it

    def __init__(self, run) -> None:
        from rcbf.core.stepper import Stepper

        self._stepper = Stepper(run.backend, None, None, None, run.actuator)
        self.name, self.ts = run.backend.name, run.backend.ts

    def reset(self) -> Measurement:
        return self._stepper.reset()

    def step(self, voltage_V: float) -> Measurement:
        return self._stepper.step(self._OBS, 0.0, u_nom=voltage_V).meas


def identify_backend(spec, methods: Sequence[str] = METHODS) -> dict[str, IdentifyResult]:
    """Identify K and tau of the backend of the run ``spec`` (a :class:`rcbf.builder.RunSpec`), effects on.

    Loop-level actuator effects (delay, saturation) are applied in front of the plant, so what is identified is
    what the controller drives. The controller and filter of ``spec`` are not used. Returns a result per method.
    """
    from rcbf.builder import build

    return {m: identify(_Driven(build(spec)), method=m) for m in methods}
