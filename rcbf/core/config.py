"""Frozen, validated configuration: plant, the paper's controller gains, the safety limits, the scenario (SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass


class ConfigError(ValueError):
    """A configuration value is out of its allowed range.

    The message names the parameter and what is allowed; the CLI prints it as one line and exits with status 2.
    """


def one_line(text: object) -> str:
    """``text`` with its line breaks and runs of blanks made single spaces (for a one-line error message)."""
    return " ".join(str(text).split())


def describe(ex: BaseException) -> str:
    """An exception in one line: ``"TypeName: message"``, or the type's name alone when it has no message."""
    text = one_line(ex)
    return f"{type(ex).__name__}: {text}" if text else type(ex).__name__


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite_positive(name: str, value: float) -> None:
    _require(
        _is_number(value) and math.isfinite(value) and value > 0,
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
    """Gains of the paper's PD and plug-in RC (the built-in controllers; a user's controller may ignore them).

    Parameters
    ----------
    kp : float
        Proportional gain in V/rad.
    kd : float
        Derivative gain in V s/rad, applied to the backward difference (1 - z^-1)/Ts.
    q : tuple of float
        Symmetric Q-filter coefficients (q0, q1, ..., qn) of eq. 9; q0 + 2 sum(qj) = 1 (eq. 10).
    pd_filter_s : float
        Time constant of an optional first-order filter on the derivative term, in s. 0 (the paper's stated
        design) means the pure backward difference.
    """

    kp: float = PAPER_KP
    kd: float = PAPER_KD
    q: tuple[float, ...] = PAPER_Q
    pd_filter_s: float = 0.0

    def __post_init__(self) -> None:
        _require(_is_number(self.kp) and math.isfinite(self.kp) and self.kp > 0,
                 f"--kp must be a finite number > 0 (got {self.kp!r})")
        _require(_is_number(self.kd) and math.isfinite(self.kd) and self.kd >= 0,
                 f"--kd must be a finite number >= 0 (got {self.kd!r})")
        _require(
            _is_number(self.pd_filter_s) and math.isfinite(self.pd_filter_s) and self.pd_filter_s >= 0,
            f"--pd-filter must be a finite number >= 0 s (got {self.pd_filter_s!r})",
        )
        _require(len(self.q) >= 1 and all(_is_number(c) and math.isfinite(c) for c in self.q),
                 "Q coefficients must be finite numbers, at least q0")


# A reference beyond this is not a servo's (1e4 rad is 1600 turns); past it the CBF rows overflow double precision.
MAX_AMPLITUDE_RAD = 1e4
# The largest barrier pole taken (1/s): the rows hold lambda^2 theta terms, kept within double precision with
# room to spare (lambda^2 MAX_AMPLITUDE_RAD = 1e14), and lambda Ts = 500 at the paper's 5 ms is already a wall.
MAX_LAMBDA = 1e5
# The largest finite input bound taken (V): a megavolt is beyond any amplifier, and the QP's rows stay well
# scaled (bounds of 1e40 V took proxsuite minutes, 1e300 V never returned).
MAX_INPUT_BOUND_V = 1e6


@dataclass(frozen=True)
class CBFParams:
    """The safe set |theta| <= theta_max (and optionally |omega| <= omega_max), and how the CBF filters enforce it.

    The limits define safety for every run, filtered or not: the metrics measure violations against them.

    Parameters
    ----------
    lambda_ : float
        Repeated real pole p1 = p2 = lambda of the position barriers, in 1/s.
    theta_max_rad : float
        Position limit in rad; the safe set is |theta| <= theta_max.
    u_min_V, u_max_V : float
        Optional input bounds in V (-inf, inf when absent).
    margin_rad : float
        Extra tightening of the position barriers, h = theta_max - margin - |theta|; 0 is the paper's filter.
    omega_max_rad_s : float
        Optional velocity limit in rad/s (inf: none). A velocity barrier has relative degree 1.
    lambda_omega : float or None
        Pole of the velocity barriers in 1/s; None means ``lambda_``.
    disturbance_bound_V : float
        Peak D of an input disturbance (V, held with the control) that ``sampled-cbf`` keeps the servo safe
        against; 0 assumes none.
    """

    lambda_: float = PAPER_LAMBDA
    theta_max_rad: float = PAPER_THETA_MAX
    u_min_V: float = -math.inf
    u_max_V: float = math.inf
    margin_rad: float = 0.0
    omega_max_rad_s: float = math.inf
    lambda_omega: float | None = None
    disturbance_bound_V: float = 0.0

    def __post_init__(self) -> None:
        for name, value in (("--lambda", self.lambda_), ("--lambda-omega", self.lambda_omega)):
            if value is not None:
                _require(_is_number(value) and math.isfinite(value) and 0 < value <= MAX_LAMBDA,
                         f"{name} must be a number in (0, {MAX_LAMBDA:g}] 1/s (got {value!r}; beyond, the barrier "
                         "rows lose their precision)")
        _require(_is_number(self.theta_max_rad) and math.isfinite(self.theta_max_rad)
                 and 0 < self.theta_max_rad <= MAX_AMPLITUDE_RAD,
                 f"--theta-max must be a number in (0, {MAX_AMPLITUDE_RAD:g}] rad (got {self.theta_max_rad!r})")
        for name, value in (("--u-min", self.u_min_V), ("--u-max", self.u_max_V)):
            _require(_is_number(value) and (math.isinf(value) or abs(value) <= MAX_INPUT_BOUND_V),
                     f"{name} must be a number in [-{MAX_INPUT_BOUND_V:g}, {MAX_INPUT_BOUND_V:g}] V, or -inf/inf "
                     f"for no bound (got {value!r})")
        _require(
            self.u_min_V < self.u_max_V,
            f"--u-min must be below --u-max (got {self.u_min_V!r}, {self.u_max_V!r})",
        )
        _require(
            _is_number(self.margin_rad) and math.isfinite(self.margin_rad)
            and 0 <= self.margin_rad < self.theta_max_rad,
            f"CBF margin must be in [0, theta_max) rad (got {self.margin_rad!r})",
        )
        _require(
            _is_number(self.omega_max_rad_s) and self.omega_max_rad_s > 0,
            f"--omega-max must be a number > 0 rad/s (inf: no limit; got {self.omega_max_rad_s!r})",
        )
        _require(
            _is_number(self.disturbance_bound_V) and math.isfinite(self.disturbance_bound_V)
            and self.disturbance_bound_V >= 0,
            f"--disturbance-bound must be a finite number >= 0 V (got {self.disturbance_bound_V!r})",
        )

    @property
    def poles(self) -> tuple[float, float]:
        """The position-barrier poles p1, p2 (relative degree 2)."""
        return (self.lambda_, self.lambda_)

    @property
    def omega_pole(self) -> float:
        """The velocity-barrier pole (relative degree 1), 1/s."""
        return self.lambda_ if self.lambda_omega is None else self.lambda_omega


REFERENCES = ("sine", "cosine", "triangle", "trapezoid", "smooth-square", "paper", "csv")
DISTURBANCES = ("none", "paper")
INJECTIONS = ("input", "output")


@dataclass(frozen=True)
class Scenario:
    """What the servo tracks, what disturbs it, how often the controller acts, and for how long.

    Parameters
    ----------
    reference : str
        Reference kind (see :mod:`rcbf.core.references`).
    amplitude_rad : float
        Reference amplitude A in rad.
    period_s : float
        Reference period Tr in s.
    disturbance : str
        ``none`` or ``paper`` (d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t)).
    injection : str
        Where the disturbance enters: ``input`` (volts added to the plant input) or ``output`` (read as rad
        added to the measured angle).
    duration_s : float
        Simulated time in s; the run has round(duration/Ts) control steps.
    ts : float
        Control period Ts in s (the zero-order hold's length).
    ramp_fraction : float
        For ``trapezoid``: fraction of the half period spent ramping.
    csv_path : str
        For ``csv``: a file of one period of samples (one column, or columns t,r).
    disturbance_gain : float
        Multiplies the disturbance (1 = the paper's d(t)).
    """

    reference: str = "paper"
    amplitude_rad: float = PAPER_AMPLITUDE
    period_s: float = PAPER_PERIOD
    disturbance: str = "none"
    injection: str = "input"
    duration_s: float = PAPER_DURATION
    ts: float = PAPER_TS
    ramp_fraction: float = 0.25
    csv_path: str = ""
    disturbance_gain: float = 1.0

    def __post_init__(self) -> None:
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
            _is_number(self.amplitude_rad) and math.isfinite(self.amplitude_rad)
            and 0 < self.amplitude_rad <= MAX_AMPLITUDE_RAD,
            f"--amplitude must be a number in (0, {MAX_AMPLITUDE_RAD:g}] rad (got {self.amplitude_rad!r})",
        )
        _finite_positive("--period", self.period_s)
        _finite_positive("--duration", self.duration_s)
        _finite_positive("--ts", self.ts)
        _require(
            self.duration_s >= self.ts,
            f"--duration must be at least one control period --ts {self.ts:g} s (got {self.duration_s!r})",
        )
        _require(
            _is_number(self.disturbance_gain) and math.isfinite(self.disturbance_gain)
            and self.disturbance_gain >= 0,
            f"disturbance gain must be a finite number >= 0 (got {self.disturbance_gain!r})",
        )
        _require(
            _is_number(self.ramp_fraction) and 0 < self.ramp_fraction <= 1,
            f"--ramp-fraction must be in (0, 1] (got {self.ramp_fraction!r})",
        )
        _require(
            self.reference != "csv" or bool(self.csv_path),
            "--reference csv needs --reference-file FILE.csv",
        )

    @property
    def n_steps(self) -> int:
        """Control steps in the run: round(duration / Ts)."""
        return max(1, round(self.duration_s / self.ts))

    @property
    def n_period(self) -> int | None:
        """Samples per reference period N = Tr/Ts when that is a whole number, else None."""
        ratio = self.period_s / self.ts
        n = round(ratio)
        return n if n >= 1 and abs(ratio - n) < 1e-9 * max(1.0, ratio) else None
