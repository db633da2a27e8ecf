"""The paper's Table 1 design pipeline as pure functions: C(z), Ps(z), L(z) and nL, Q(z), the RC stability norm."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from rcbf.core.config import PAPER_PERIOD, PAPER_TS, ConfigError, ControllerParams, PlantParams
from rcbf.core.plant import plant_tf_discrete

# A pole or zero this close to (or beyond) the unit circle is refused: Ps must be strictly stable and
# minimum phase for L = 1/Ps to be a stable filter (paper, after eq. 13).
UNIT_CIRCLE_MARGIN = 1e-9


@dataclass(frozen=True)
class RCDesign:
    """Everything the plug-in RC and the PD need, designed from the plant (paper Table 1, steps 1-7).

    Attributes
    ----------
    P : discrete plant P(z) (ZOH).
    C : PD controller C(z) = Kp + Kd (1 - z^-1)/Ts (with optional derivative filter).
    Ps : stabilized plant C P / (1 + C P), eq. 11.
    L : compensator 1/Ps (improper in general), eq. 13.
    n_L : relative degree of Ps = excess of L's numerator degree over its denominator degree.
    L_num, L_den : coefficients (in powers of z^-1) of the proper filter z^-nL L(z).
    n_period : N = Tr/Ts.
    q : symmetric Q coefficients (q0, ..., qn).
    """

    P: ct.TransferFunction
    C: ct.TransferFunction
    Ps: ct.TransferFunction
    L: ct.TransferFunction
    n_L: int
    L_num: np.ndarray
    L_den: np.ndarray
    n_period: int
    q: tuple[float, ...]


def validate_q(q: tuple[float, ...]) -> None:
    """Check eq. 10: q0 + 2 sum_j qj = 1 (symmetry is built into the (q0, q1, ..., qn) form)."""
    total = q[0] + 2.0 * sum(q[1:])
    if not math.isclose(total, 1.0, rel_tol=0, abs_tol=1e-12):
        raise ConfigError(f"Q coefficients must satisfy q0 + 2*sum(qj) = 1 (eq. 10); got {total:.12g}")


def validate_symmetric(taps: list[float] | tuple[float, ...]) -> tuple[float, ...]:
    """Turn the full tap list (q_-n, ..., q0, ..., q_n) into (q0, ..., qn), refusing asymmetric taps."""
    taps = list(taps)
    if len(taps) % 2 != 1:
        raise ConfigError(f"Q taps must be an odd count (q_-n..q_n); got {len(taps)}")
    if any(not math.isclose(a, b, rel_tol=0, abs_tol=1e-12) for a, b in zip(taps, taps[::-1], strict=True)):
        raise ConfigError(f"Q taps must be symmetric (zero phase, eq. 9); got {taps}")
    n = len(taps) // 2
    q = tuple(taps[n:])
    validate_q(q)
    return q


def q_response(q: tuple[float, ...], omega_ts: np.ndarray) -> np.ndarray:
    """Q(e^{j w Ts}) = q0 + 2 sum_j qj cos(j w Ts): real, since Q is zero phase.

    Parameters
    ----------
    q : (q0, ..., qn).
    omega_ts : normalised frequency w Ts in rad/sample, any shape.
    """
    omega_ts = np.asarray(omega_ts, dtype=float)
    out = np.full_like(omega_ts, q[0])
    for j, qj in enumerate(q[1:], start=1):
        out = out + 2.0 * qj * np.cos(j * omega_ts)
    return out


def q_bandwidth_hz(q: tuple[float, ...], ts: float) -> float:
    """The -3 dB frequency of Q (first w with |Q| = 1/sqrt(2)), in Hz, found by bisection on a fine grid.

    NaN when |Q| never falls that low below Nyquist (e.g. Q = 1).
    """
    target = 1.0 / math.sqrt(2.0)
    grid = np.linspace(0.0, math.pi, 200001)
    mag = np.abs(q_response(q, grid))
    below = np.nonzero(mag < target)[0]
    if below.size == 0:
        return math.nan
    i = int(below[0])
    lo, hi = grid[i - 1], grid[i]
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if abs(q_response(q, np.array(mid))) >= target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) / (2.0 * math.pi * ts)


def pd_controller(ctrl: ControllerParams, ts: float) -> ct.TransferFunction:
    """C(z) = Kp + Kd (1 - z^-1)/Ts; with a derivative filter Tf: Kp + Kd (1 - z^-1)/(Ts + Tf (1 - z^-1)).

    The filtered form is the backward-Euler discretization of Kd s / (Tf s + 1), as block-diagram PID blocks
    do by default; Tf = 0 (the paper's stated design) gives the zero Kd/(Kp Ts + Kd) = 0.833 of eq. 32.
    """
    kp, kd, tf = ctrl.kp, ctrl.kd, ctrl.pd_filter_s
    # Derivative part Kd (z - 1) / ((Ts + Tf) z - Tf), over the common denominator.
    den = np.array([ts + tf, -tf])
    num = kp * den + kd * np.array([1.0, -1.0])
    return ct.tf(num, den, ts)


def _roots_outside(values: np.ndarray) -> list[complex]:
    return [complex(v) for v in values if abs(v) >= 1.0 - UNIT_CIRCLE_MARGIN]


def _fmt(values: list[complex]) -> str:
    return ", ".join(f"{v.real:.4g}{v.imag:+.4g}j" if abs(v.imag) > 1e-12 else f"{v.real:.4g}" for v in values)


# The RC keeps two delay lines of about N samples; past this N (a period of 14 h at 5 ms) they would not be a
# repetitive controller's memory but most of the machine's.
MAX_N_PERIOD = 10_000_000


def n_period_for(period_s: float, ts: float) -> int:
    """N = Tr/Ts, which the RC's delay line needs to be a whole number of samples."""
    ratio = period_s / ts
    if not ratio <= MAX_N_PERIOD:
        raise ConfigError(f"--period {period_s:g} s is {ratio:.3g} samples of --ts; the RC's delay line takes at "
                          f"most {MAX_N_PERIOD:.0e}")
    n = round(ratio)
    if n < 1 or abs(ratio - n) >= 1e-9 * max(1.0, ratio):
        raise ConfigError(f"--period must be a whole number of --ts for the RC (Tr/Ts = {ratio:.6g})")
    return n


def design_rc(
    plant: PlantParams,
    ctrl: ControllerParams | None = None,
    ts: float = PAPER_TS,
    period_s: float = PAPER_PERIOD,
    P: ct.TransferFunction | None = None,
) -> RCDesign:
    """Run Table 1, steps 1-7: P(z), C(z), Ps(z) (eq. 11), L = 1/Ps (eq. 13) with nL, N, Q.

    Parameters
    ----------
    plant : the design model K/(s(tau s+1)).
    ctrl : PD gains and Q (the paper's by default).
    ts : control period in s.
    period_s : reference period Tr in s; N = Tr/Ts must be a whole number.
    P : overrides the discrete plant (default: the ZOH of K/(s(tau s+1)) from ``plant``), e.g. a plant with a
        known delay (the ``delay-rc`` remedy).

    Raises
    ------
    ConfigError
        If Ps is unstable or non-minimum-phase (the offending poles or zeros are named), or Q violates eq. 10.
    """
    ctrl = ctrl or ControllerParams()
    validate_q(ctrl.q)
    n_period = n_period_for(period_s, ts)
    n_q = len(ctrl.q) - 1
    pole = math.exp(-ts / plant.tau)
    if not (0.0 < pole < 1.0 - 1e-12):
        raise ConfigError(f"--tau {plant.tau:g} s against --ts {ts:g} s puts the plant's pole exp(-Ts/tau) = "
                          f"{pole:.17g} on 0 or 1: the design is not defined (give Ts/tau in 1e-12 .. 700)")
    P = plant_tf_discrete(plant, ts) if P is None else P
    C = pd_controller(ctrl, ts)
    Ps = ct.minreal(ct.feedback(C * P, 1), tol=1e-10, verbose=False)
    bad_poles = _roots_outside(Ps.poles())
    if bad_poles:
        raise ConfigError(f"Ps(z) is unstable: poles {_fmt(bad_poles)} on or outside the unit circle (--kp/--kd)")
    bad_zeros = _roots_outside(Ps.zeros())
    if bad_zeros:
        raise ConfigError(
            f"Ps(z) is non-minimum-phase: zeros {_fmt(bad_zeros)} on or outside the unit circle, "
            "so L = 1/Ps is unstable"
        )
    num = np.trim_zeros(np.atleast_1d(np.squeeze(Ps.num[0][0])), "f")
    den = np.trim_zeros(np.atleast_1d(np.squeeze(Ps.den[0][0])), "f")
    n_L = (len(den) - 1) - (len(num) - 1)
    if n_L < 0:
        raise ConfigError("Ps(z) is improper; C(z) must be proper")
    if n_period <= n_q + n_L:
        raise ConfigError(
            f"N = Tr/Ts = {n_period} must exceed the Q order plus nL ({n_q} + {n_L}) for a causal RC"
        )
    L = ct.tf(den, num, ts)
    # z^-nL L(z) = den(z) / (num(z) z^nL): both polynomials have degree len(den)-1; in powers of z^-1 the
    # coefficient lists are den and num padded with nL trailing zeros.
    L_num = den / num[0]
    L_den = np.concatenate([num, np.zeros(n_L)]) / num[0]
    return RCDesign(P=P, C=C, Ps=Ps, L=L, n_L=n_L, L_num=L_num, L_den=L_den, n_period=n_period, q=ctrl.q)


def rc_stability_norm(
    design: RCDesign, Ps_true: ct.TransferFunction | None = None, n_grid: int = 4096
) -> float:
    """||(1 - L Ps~) Q||_inf on the unit circle (eq. 12); < 1 is the RC stability condition.

    Parameters
    ----------
    design : the RC design (its L and Q).
    Ps_true : the stabilized plant actually present (e.g. with a perturbed plant); defaults to the design's Ps,
        for which the norm is 0 up to rounding.
    n_grid : frequency points in [0, pi] rad/sample.
    """
    Ps_true = design.Ps if Ps_true is None else Ps_true
    w = np.linspace(0.0, math.pi, n_grid)
    z = np.exp(1j * w)
    L = design.L(z)
    Pt = Ps_true(z)
    return float(np.max(np.abs((1.0 - L * Pt) * q_response(design.q, w))))


def plant_with_delay(plant: PlantParams, ts: float, delay_samples: int) -> ct.TransferFunction:
    """P(z) z^-d: the ZOH plant seen through d samples of computation/actuation delay."""
    return plant_tf_discrete(plant, ts) * ct.tf([1.0], [1.0] + [0.0] * delay_samples, ts)
