"""Frozen, validated configuration: plant, controller, CBF and scenario (SI units throughout)."""

from __future__ import annotations

import math
from dataclasses import dataclass


class ConfigError(ValueError):
    """A configuration value is out of its allowed range.

    The message names the parameter and what is allowed; the CLI prints it as one line and exits with status 2.
    """


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def _finite_positive(name: str, value: float) -> None:
    _require(
        isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
        f"{name} must be a finite number > 0 (got {value!r})",
    )


# Paper values (Section 3.1). Kept here, in one place, so every default traces back to the paper.
PAPER_K = 1.74  # rad/(V s), identified steady-state velocity gain
PAPER_TAU = 0.0268  # s, identified mechanical time constant
PAPER_TS = 0.005  # s, sampling period
PAPER_KP = 39.125  # V/rad
PAPER_KD = 0.97813  # V s/rad
PAPER_Q = (0.5, 0.25)  # (q0, q1): Q(z) = 0.25 z^-1 + 0.5 + 0.25 z, eq. 34
PAPER_PERIOD = 2.0  # s, reference period Tr
PAPER_AMPLITUDE = 1.134  # rad (65 deg), reference amplitude
PAPER_LAMBDA = 65.0  # 1/s, CBF poles p1 = p2 = lambda
PAPER_THETA_MAX = 1.14  # rad, position limit
# Not stated in the paper; chosen by the reproduction search (bench/reproduction_search.py, README).
PAPER_DURATION = 20.0  # s


@dataclass(frozen=True)
class PlantParams:
    """First-order-lag-plus-integrator servo K/(s(tau s + 1)).

    Parameters
    ----------
    K : float
        Steady-state velocity gain in rad/(V s).
    tau : float
        Mechanical time constant in s.
    """

    K: float = PAPER_K
    tau: float = PAPER_TAU

    def __post_init__(self) -> None:
        _finite_positive("--K", self.K)
        _finite_positive("--tau", self.tau)


@dataclass(frozen=True)
class ControllerParams:
    """PD gains, sampling period and the plug-in RC's period and Q filter.

    Parameters
    ----------
    kp : float
        Proportional gain in V/rad.
    kd : float
        Derivative gain in V s/rad, applied to the backward difference (1 - z^-1)/Ts.
    ts : float
        Control (sampling) period in s.
    period_s : float
        Reference period Tr in s; N = Tr/Ts must be a whole number.
    q : tuple of float
        Symmetric Q-filter coefficients (q0, q1, ..., qn) of eq. 9; q0 + 2 sum(qj) = 1 (eq. 10).
    pd_filter_s : float
        Time constant of an optional first-order filter on the derivative term, in s. 0 (the paper's stated
        design) means the pure backward difference.
    """

    kp: float = PAPER_KP
    kd: float = PAPER_KD
    ts: float = PAPER_TS
    period_s: float = PAPER_PERIOD
    q: tuple[float, ...] = PAPER_Q
    pd_filter_s: float = 0.0

    def __post_init__(self) -> None:
        _require(math.isfinite(self.kp) and self.kp > 0, f"--kp must be a finite number > 0 (got {self.kp!r})")
        _require(math.isfinite(self.kd) and self.kd >= 0, f"--kd must be a finite number >= 0 (got {self.kd!r})")
        _finite_positive("--ts", self.ts)
        _finite_positive("--period", self.period_s)
        _require(
            math.isfinite(self.pd_filter_s) and self.pd_filter_s >= 0,
            f"--pd-filter must be a finite number >= 0 s (got {self.pd_filter_s!r})",
        )
        ratio = self.period_s / self.ts
        _require(
            abs(ratio - round(ratio)) < 1e-9 * max(1.0, ratio) and round(ratio) >= 1,
            f"--period must be a whole number of --ts (Tr/Ts = {ratio:.6g}; N = Tr/Ts must be an integer)",
        )
        _require(len(self.q) >= 1, "Q coefficients must hold at least q0")

    @property
    def n_period(self) -> int:
        """Samples per reference period, N = Tr/Ts."""
        return round(self.period_s / self.ts)


@dataclass(frozen=True)
class CBFParams:
    """Exponential CBF on |theta| <= theta_max with poles p_i, and optional input bounds.

    Parameters
    ----------
    lambda_ : float
        Repeated real pole p1 = p2 = lambda in 1/s.
    theta_max_rad : float
        Position limit in rad; the safe set is |theta| <= theta_max.
    u_min_V, u_max_V : float
        Optional input bounds in V (-inf, inf when absent).
    margin_rad : float
        Extra tightening of the barrier, h = theta_max - margin - |theta|; 0 is the paper's filter.
    """

    lambda_: float = PAPER_LAMBDA
    theta_max_rad: float = PAPER_THETA_MAX
    u_min_V: float = -math.inf
    u_max_V: float = math.inf
    margin_rad: float = 0.0

    def __post_init__(self) -> None:
        _finite_positive("--lambda", self.lambda_)
        _finite_positive("--theta-max", self.theta_max_rad)
        _require(
            self.u_min_V < self.u_max_V,
            f"input bounds need u_min < u_max (got {self.u_min_V!r}, {self.u_max_V!r})",
        )
        _require(
            math.isfinite(self.margin_rad) and 0 <= self.margin_rad < self.theta_max_rad,
            f"CBF margin must be in [0, theta_max) rad (got {self.margin_rad!r})",
        )

    @property
    def poles(self) -> tuple[float, float]:
        """The CBF poles p1, p2 (relative degree 2)."""
        return (self.lambda_, self.lambda_)


CONTROLLERS = ("pd", "pd-cbf", "rc", "rc-cbf")
REFERENCES = ("sine", "cosine", "triangle", "trapezoid", "smooth-square", "paper", "csv")
DISTURBANCES = ("none", "paper")
INJECTIONS = ("input", "output")


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: which controller, what to track, what disturbs it, for how long.

    Parameters
    ----------
    controller : str
        One of ``pd``, ``pd-cbf``, ``rc``, ``rc-cbf``.
    reference : str
        Reference kind (see :mod:`rcbf.core.references`).
    amplitude_rad : float
        Reference amplitude A in rad.
    disturbance : str
        ``none`` or ``paper`` (d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t)).
    injection : str
        Where the disturbance enters: ``input`` (volts added to the plant input) or ``output`` (read as rad
        added to the measured angle).
    duration_s : float
        Simulated time in s; the run has round(duration/Ts) control steps.
    ramp_fraction : float
        For ``trapezoid``: fraction of the half period spent ramping.
    csv_path : str
        For ``csv``: a file of one period of samples (one column, or columns t,r).
    disturbance_gain : float
        Multiplies the disturbance (1 = the paper's d(t)).
    """

    controller: str = "rc-cbf"
    reference: str = "paper"
    amplitude_rad: float = PAPER_AMPLITUDE
    disturbance: str = "none"
    injection: str = "input"
    duration_s: float = PAPER_DURATION
    ramp_fraction: float = 0.25
    csv_path: str = ""
    disturbance_gain: float = 1.0

    def __post_init__(self) -> None:
        _require(
            self.controller in CONTROLLERS,
            f"--controller must be one of {', '.join(CONTROLLERS)} (got {self.controller!r})",
        )
        _require(
            self.reference in REFERENCES,
            f"--reference must be one of {', '.join(REFERENCES)} (got {self.reference!r})",
        )
        _require(
            self.disturbance in DISTURBANCES,
            f"--disturbance must be one of {', '.join(DISTURBANCES)} (got {self.disturbance!r})",
        )
        _require(
            self.injection in INJECTIONS,
            f"--injection must be one of {', '.join(INJECTIONS)} (got {self.injection!r})",
        )
        _require(
            math.isfinite(self.amplitude_rad) and self.amplitude_rad > 0,
            f"--amplitude must be a finite number > 0 rad (got {self.amplitude_rad!r})",
        )
        _finite_positive("--duration", self.duration_s)
        _require(
            math.isfinite(self.disturbance_gain) and self.disturbance_gain >= 0,
            f"disturbance gain must be a finite number >= 0 (got {self.disturbance_gain!r})",
        )
        _require(
            0 < self.ramp_fraction <= 1,
            f"--ramp-fraction must be in (0, 1] (got {self.ramp_fraction!r})",
        )
        _require(
            self.reference != "csv" or bool(self.csv_path),
            "--reference csv needs --reference-file FILE.csv",
        )

    @property
    def uses_rc(self) -> bool:
        return self.controller.startswith("rc")

    @property
    def uses_cbf(self) -> bool:
        return self.controller.endswith("cbf")
