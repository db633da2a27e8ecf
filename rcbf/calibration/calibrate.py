"""Fit MJCF parameters to measured runs with ``mujoco.sysid``: values, 95 % intervals, what the data cannot tell.

The toolbox supplies the parameters with bounds (``Parameter``/``ParameterDict``), the bounded least squares
(``optimize`` with MuJoCo's ``minimize.least_squares``) and the white-noise confidence intervals
(``calculate_intervals``); the rollouts go through ``mujoco.rollout`` (:mod:`.replay`). Two parts are ours,
because the toolbox's defaults do not fit a servo under a zero-order-hold controller:

* the replay (segments from measured states, the held voltage shifted by a continuous delay, nuisances
  projected out; the toolbox resamples the control linearly, which smears every step of a held voltage);
* the intervals also come heteroskedasticity-and-autocorrelation consistent (Newey-West, lags up to where the
  residual's autocorrelation dies out): encoder quantisation is not white noise (at rest its error is a
  constant), so the white-noise intervals would be too narrow;
* and from an encoder-zero ensemble (the fitted angle re-read through the encoder at many zero offsets, one
  Gauss-Newton step each): quantisation is a deterministic function of the angle. The report gives the widest;
* with gear play, whose impacts make the objective rough, also a jackknife over the segments, plus the
  Gauss-Newton step the optimiser left and the move at half the physics step (both biases, added).
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.stats

from rcbf.calibration.measured import MeasuredRun
from rcbf.calibration.params import PARAMS, check_names, load_spec, read_start, start_value
from rcbf.calibration.replay import LEAD_IN_S, Replay
from rcbf.core.config import PAPER_TS, ConfigError

# Finite-difference step of the Jacobian, as a fraction of each parameter's typical scale: large against the
# solver's tolerance inside a rollout, small against the curvature of the fit.
FD_REL_STEP = 1e-3
# With gear play every parameter's secant spans 1 % of its scale: the impacts (the load hitting a tooth a
# physics step earlier or later) make the objective rough at finer scales in every parameter, not only in the
# play (measured, 20 s, 0.35 deg of play: the residual along damping is not monotone between 0.9 and 1.1 of the
# truth). With the 1e-3 step the fit stayed where it started in damping (-22.7 % with the delay set, a 0.34 %
# interval); with 1e-2 it came to -6.7 %, K_scale, Coulomb and the play within 1.6 % (inside their intervals).
FD_REL_STEP_PLAY = 1e-2
CORRELATION_LIMIT = 0.95  # |correlation| above this: the data cannot tell two parameters apart
Z95 = scipy.stats.norm.ppf(0.975)
AT_BOUND_REL = 1e-3  # a value this close to a bound (fraction of the range) "ends at a bound"
# The residual is "at the noise floor" when its RMS is within this factor of the measurement's own noise (the
# encoder's quantisation, q / sqrt(12), and any stated sensor noise); above it, whiteness decides.
NOISE_FLOOR_FACTOR = 1.5
WHITENESS_LAGS = 20  # Ljung-Box lags, in samples
WHITENESS_P = 0.01  # below this p-value the residual is not white
DEFAULT_SEGMENT_S = 1.0
XTOL = 1e-5  # stop when a step changes the scaled parameters by less than this (relative)
DEFAULT_MAX_ITERS = 30
# Stop when two accepted steps in a row each lowered the objective S by less than STOP_FRACTION of what moving
# one parameter by its 95 % interval costs (chi2_1(0.95) S / N): the rest of the way is far inside the interval.
# (The step-size test XTOL alone kept 4 more iterations at an unchanged 4-digit RMS: 40 s of a 5-parameter fit.)
STOP_FRACTION = 0.01
# Encoder zero offsets of the interval's ensemble (_encoder_ensemble). A spread estimated from M members is itself
# uncertain by about 1/sqrt(2 (M - 1)) (relative): 16 members left +-18 %, enough to put a half-width 10 % below
# the converged one (measured, 40 s compliant case: K_scale 0.130 % with 16, 0.117 % with 256). 256 members keep
# it below 5 %; each member is one projection and one matrix-vector product, no replay (0.1 s in all for 40 s).
ENSEMBLE_MEMBERS = 256
CHI2_95_1DOF = float(scipy.stats.chi2.ppf(0.95, 1))
# The regularizer's factor on a rejected step. The toolbox's default, 10^0.1, needs ~140 rejected trials (each
# a full replay) to go from mu_min to mu_max; near the optimum, where Coulomb friction's stick-slip makes the
# objective rough at the 1e-7 level, that was measured as one "iteration" of 150-190 s. Marquardt's 10: 14.
MU_FACTOR = 10.0
# The replay's physics step: RK4 at 1 ms holds the rigid servo (tau ~ 27 ms) to 1e-7 rad against 0.1 ms; the
# tooth contact of the backlash needs half its time constant (MESH_CONTACT_TIMECONST_S / 2).
FIT_DT_RIGID_S = 1e-3
FIT_DT_MESH_S = 2e-4
# A compliant mesh without play is a smooth load-on-spring mode, omega = sqrt(k / J_load): RK4 at omega dt = 0.7
# errs by (omega dt)^5 / 120 ~ 1.4e-3 rad of phase per step (frequency, hence stiffness, ~2e-3 relative) and adds
# a numerical damping ratio of ~1e-3, against the mesh's own MESH_DAMPING_RATIO of 0.05. What that costs the fit,
# measured (40 s, 5 N m/rad, omega dt = 0.27 at 1 ms): the true values replayed at 1 ms and at 0.1 ms differ by
# 2.3e-6 rad RMS (0.5 % of the encoder floor), and the Gauss-Newton step that difference induces moves damping
# by 0.02 % and the others by less than 0.01 %, under 2 % of their 95 % half-widths.
MESH_OMEGA_DT_MAX = 0.7
MESH_PARAMS = ("backlash", "gear_stiffness")
SCAN_ROUNDS_PLAY = 2
STAGE1_MAX_ITERS = 6  # stage 1 (delay and mesh held, so biased) only brings the others close
DELAY_SCAN_STEP_S, DELAY_SCAN_BEFORE_S, DELAY_SCAN_AFTER_S = 2.5e-4, 2.5e-3, 5e-4
# The mesh parameters' scan (scan_parameter): factors on their start, a factor sqrt(2) apart.
SCAN_FACTORS = tuple(2.0 ** (k / 2) for k in range(-6, 5))
# The joint scan of the delay and a mesh parameter (scan_delay_and_mesh), two rounds: the delay scan's span
# times SCAN_FACTORS, then +-JOINT_REPEAT_SPAN_S of delay times MESH_GRID_FACTORS (0.6x..1.7x, 19 % apart).
MESH_GRID_FACTORS = tuple(2.0 ** (k / 4) for k in range(-3, 4))
JOINT_SCAN_ROUNDS = 2
JOINT_REPEAT_SPAN_S = 7.5e-4
HALF_STEP_MAX_ITERS = 8  # the refit at half the physics step (gear play) starts at the answer: a few steps
# With gear play the intervals also come from a delete-one-group jackknife of segments (_linear_jackknife), at
# most this many groups of neighbouring segments, and none with fewer segments than JACKKNIFE_MIN_SEGMENTS.
JACKKNIFE_MAX_GROUPS = 12
JACKKNIFE_MIN_SEGMENTS = 5
MAX_RESCREENS = 2  # with gear play: fit resumed at most this often after leaving out newly chaotic segments
# With gear play the optimiser stops where the cost still falls along its least-determined directions (damping
# against the gain, mostly): the rough objective rejects its steps there. Measured on the coverage's 20 s draws, in
# the fit's own objective: stage 2 stopped at 5.323e-4 rad RMS and the scan below found 5.297e-4 (multisine);
# after the segments were placed in the play, 4.424e-4 -> 4.378e-4; PRBS of seed 2, 5.904e-4 -> 5.701e-4. So
# when the fit stops, the cost is scanned along the VALLEY_DIRECTIONS least-determined directions of the scaled
# J'J (VALLEY_POINTS each, until the largest relative component moves +-VALLEY_SPAN), and the fit resumed from
# the best point if it gains more than moving one parameter by its 95 % interval costs (chi2_1(0.95) S / N); at
# most VALLEY_ROUNDS times.
VALLEY_DIRECTIONS = 2
VALLEY_POINTS = 16
VALLEY_SPAN = 0.4
VALLEY_ROUNDS = 3
# With gear play the fit's end is then moved to the minimum of the cost's smooth trend (_trend_minimum): each
# segment's cost at SURFACE_POINTS points (a scrambled Sobol design, seed SURFACE_SEED, at least three per
# coefficient) in a box of +-SURFACE_BOXES[0] current half-widths around the fit is fitted by a quadratic, leaving out
# the points further than SURFACE_TRIM_SIGMA robust standard deviations from it (an impact event that jumps that
# segment's cost: measured, PRBS of seed 1, two of its 13 segments carried all the jumps of up to 12 % of the
# total cost along the line from the fit to the truth), and the segments' quadratics summed. Value sets are
# replayed SURFACE_BATCH at a time. When that trend does not curve up in every direction or its minimum lies
# outside the box, the next of SURFACE_BOXES is sampled: measured on the PRBS of seed 4 at the fit's end (0.1 ms),
# in +-2 half-widths the trend curved down along the delay (whose cost jumps most there), and in +-4 it curved
# up everywhere, its minimum inside, replaying at 0.945 of the fit's cost with every error smaller (damping
# +4.9 -> -1.1 %, the play -2.3 -> -1.2 %, the others within 0.3 %).
SURFACE_POINTS = 64
SURFACE_SEED = 0
SURFACE_BOXES = (2.0, 4.0)
SURFACE_TRIM_SIGMA = 3.0
SURFACE_BATCH = 16
SG_HALF_WINDOW_S = 0.01  # Savitzky-Golay half-window of the delay's start regression: several samples, < tau


class _Settled(Exception):
    """Raised from the optimiser's iteration callback when the fit has settled (STOP_FRACTION)."""


@dataclass(frozen=True)
class FitSettings:
    """What to fit and how.

    fit : parameter names; start, bounds : overrides by name; physics_dt_s : None chooses FIT_DT_*;
    noise_rad : stated sensor noise (RMS, rad) beyond the encoder's quantisation.
    """

    fit: tuple[str, ...]
    start: Mapping[str, float] = field(default_factory=dict)
    fixed: Mapping[str, float] = field(default_factory=dict)  # values set, not fitted (e.g. a known load)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    physics_dt_s: float | None = None
    segment_s: float = DEFAULT_SEGMENT_S
    max_iters: int = DEFAULT_MAX_ITERS
    noise_rad: float = 0.0
    nthread: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "fit", tuple(check_names(list(self.fit))))
        for name in self.fixed:
            if name not in PARAMS:
                raise ConfigError(f"--set: unknown parameter {name!r}; allowed: {', '.join(PARAMS)}")
            if name in self.fit:
                raise ConfigError(f"--set {name}: it is also in --fit; a parameter is either set or fitted")
        for name in (*self.start, *self.bounds):
            if name not in PARAMS:
                raise ConfigError(f"--start/--bound: unknown parameter {name!r}; allowed: {', '.join(PARAMS)}")
        if not (math.isfinite(self.segment_s) and self.segment_s >= 0.1):
            raise ConfigError(f"--segment must be a number >= 0.1 s (got {self.segment_s!r})")
        if self.physics_dt_s is not None and not (self.physics_dt_s > 0 and math.isfinite(self.physics_dt_s)):
            raise ConfigError(f"--physics-dt must be a finite number > 0 s (got {self.physics_dt_s!r})")
        if not (self.noise_rad >= 0 and math.isfinite(self.noise_rad)):
            raise ConfigError(f"--noise-rad must be a finite number >= 0 (got {self.noise_rad!r})")


@dataclass
class FitResult:
    """The outcome of a calibration (JSON-able through :meth:`to_dict`)."""

    names: list[str]
    start: dict[str, float]  # every parameter in the start model
    initial: dict[str, float]  # where the fitted ones started
    values: dict[str, float]  # fitted values (and the others at their start)
    half_width: dict[str, float]  # 95 % interval half-widths (the widest of white-noise, HAC, ensemble)
    half_width_white: dict[str, float]
    bounds: dict[str, tuple[float, float]]
    correlation: np.ndarray
    rms_rad: float
    rms_start_rad: float
    rms_rel: float
    noise_floor_rad: float
    whiteness_p: float
    autocorr_lag1: float
    structured: bool
    iterations: int
    converged: bool
    at_bound: list[str]
    indistinct: list[tuple[str, str, float]]
    loose: list[str]
    fit_time_s: float
    n_residuals: int
    n_segments: int
    physics_dt_s: float
    objective_trace: list[float]
    candidate_trace: list[list[float]]
    n_chaotic: int = 0  # segments left out as chaotic (Replay.screen)
    n_mesh_placed: int = 0  # segments whose load starts off-centre in the play (Replay.place_start)
    n_speed_placed: int = 0  # segments started at a speed the encoder could not see (Replay.place_start)
    # With gear play (empty without): the jackknife's half-widths (the statistical part is the widest of it and
    # the local ones), the optimiser's error (where the minimum of the cost's trend lies, see _trend_minimum, or
    # the Gauss-Newton step left at the fit's end when it was not moved there) and how far each value moved when
    # refitted at half the physics step (the impacts' numerics); the last two are added to it.
    half_width_jackknife: dict[str, float] = field(default_factory=dict)
    half_width_optimizer: dict[str, float] = field(default_factory=dict)
    half_width_numerics: dict[str, float] = field(default_factory=dict)
    # With gear play, when the fit was moved to the minimum of the cost's trend (_trend_minimum): its sampled
    # points, the segment costs left out as impact events, and the cost there over the cost where the optimiser
    # stopped. None when it was not moved.
    trend: dict | None = None

    @property
    def has_play(self) -> bool:
        """Whether the fitted model has gear play (fitted, or set above zero)."""
        return "backlash" in self.names or float(self.values.get("backlash", 0.0)) > 0

    def warnings(self) -> list[str]:
        """The plain-words findings about identifiability, bounds and convergence (one line each)."""
        out = []
        for a, b, c in self.indistinct:
            out.append(f"the data cannot tell {a} from {b} apart (correlation {c:+.2f}): only a combination is "
                       "pinned down; fit one of them, or excite what separates them")
        for n in self.loose:
            out.append(f"{n} is not identified: its 95 % interval (+-{self.half_width[n]:.3g}) is wider than "
                       f"its value ({self.values[n]:.3g}); the experiment does not excite it enough, or it is ~0")
        for n in self.at_bound:
            lo, hi = self.bounds[n]
            out.append(f"{n} ended at a bound ({self.values[n]:.4g} in [{lo:.4g}, {hi:.4g}]): widen it with "
                       f"--bound {n}=LO:HI or fix the model")
        if not self.converged:
            out.append(f"the fit did not converge in {self.iterations} iterations: raise --max-iters or start "
                       "closer (--start NAME=VALUE)")
        if self.has_play:
            out.append("with gear play the intervals cannot be fully trusted: the impacts make the objective rough "
                       "and the model differs with the physics step, so the fit is moved to the minimum of the "
                       "cost's smooth trend and each interval adds a jackknife over the segments, where that "
                       "minimum lies and the move at half the step; they held the truth on synthetic experiments "
                       "but rest on few of them, and are widest for damping (docs/calibration.md, 'Gear play'); "
                       "set damping if you know it (--set damping=...)")
        if "backlash" in self.names and self.structured:
            out.append("backlash is not identified: with it the residual stays structured; the objective is rough "
                       "in the play and the delay together, and the fit can stop in a wrong basin of the two. Set "
                       "the delay if you know it (--set delay=...), or treat the fitted play as a guess")
        if "backlash" in self.names and self.n_chaotic > self.n_segments:
            out.append(f"backlash rests on {self.n_segments} of {self.n_chaotic + self.n_segments} segments only (the "
                       "others rattle chaotically): treat it as not pinned down; excite with broadband voltage "
                       "(rcbf experiment's first phase), where the play shows without rattle")
        if self.n_chaotic:
            out.append(f"{self.n_chaotic} of {self.n_chaotic + self.n_segments} segments were left out of the fit: "
                       "their replay is chaotic (the load rattling in the gear play; a change of 1e-8 in one "
                       "parameter moves it by more than 1e-6 rad), so no model can follow them")
        if self.structured:
            out.append(f"the residual is structured, not noise (RMS {self.rms_rad:.3g} rad, "
                       f"{self.rms_rad / self.noise_floor_rad:.1f}x the measurement floor; whiteness p = "
                       f"{self.whiteness_p:.1e}): the model misses an effect (e.g. a friction curve or a "
                       "compliance it cannot express)" if self.noise_floor_rad > 0 else
                       f"the residual is structured, not noise (whiteness p = {self.whiteness_p:.1e})")
        return out

    def to_dict(self) -> dict:
        return {
            "fit": self.names,
            "parameters": {n: {"value": self.values[n], "half_width_95": self.half_width[n],
                               "interval_95": [self.values[n] - self.half_width[n],
                                               self.values[n] + self.half_width[n]],
                               "half_width_95_white_noise": self.half_width_white[n],
                               "start": self.initial[n], "bounds": list(self.bounds[n]),
                               "unit": PARAMS[n].unit, "what": PARAMS[n].doc} for n in self.names},
            "correlation": self.correlation.tolist(),
            "residual": {"rms_rad": self.rms_rad, "rms_rad_at_start": self.rms_start_rad, "rms_rel": self.rms_rel,
                         "noise_floor_rad": self.noise_floor_rad, "whiteness_p": self.whiteness_p,
                         "autocorr_lag1": self.autocorr_lag1, "structured": self.structured},
            "converged": self.converged, "iterations": self.iterations, "at_bound": self.at_bound,
            "indistinct": [list(x) for x in self.indistinct], "not_identified": self.loose,
            "warnings": self.warnings(), "intervals_trusted": not self.has_play,
            "fit_time_s": self.fit_time_s, "n_residuals": self.n_residuals,
            "n_segments": self.n_segments, "n_segments_chaotic": self.n_chaotic,
            "n_segments_mesh_placed": self.n_mesh_placed, "n_segments_speed_placed": self.n_speed_placed,
            "physics_dt_s": self.physics_dt_s,
            "half_width_95_numerics": self.half_width_numerics,
            "half_width_95_jackknife": self.half_width_jackknife,
            "half_width_95_optimizer": self.half_width_optimizer,
            "trend_minimum": self.trend,
        }


def _hac_covariance(jac: np.ndarray, res: np.ndarray, segments: Sequence[int],
                    per_segment: bool = True) -> tuple[np.ndarray, int]:
    """Newey-West covariance of least-squares estimates, Bartlett weights, a bandwidth per segment.

    Each segment's bandwidth is the first lag at which its own residual autocorrelation drops below
    2/sqrt(m) (m its samples; at most m/4). Encoder quantisation is white while the shaft turns fast and a
    constant while it creeps, so one bandwidth pooled over all segments follows the fast ones and leaves the
    slow ones' correlation out (measured: a 5-parameter fit of a compliant servo had the truth 1.5-1.7 of its
    pooled-bandwidth intervals away). ``per_segment=False``: one pooled bandwidth (returned: the largest used).
    """
    h_inv = np.linalg.pinv(jac.T @ jac)

    def bandwidth(e: np.ndarray, limit: int) -> int:
        e = e - e.mean()
        denom = float(e @ e) or 1.0
        lag = 1
        while lag < limit and abs(float(e[:-lag] @ e[lag:]) / denom) > 2 / math.sqrt(e.size):
            lag += 1
        return lag

    pooled = bandwidth(res, min(200, min(segments) // 4))
    omega = np.zeros((jac.shape[1], jac.shape[1]))
    start, largest = 0, 0
    for m in segments:
        lag = bandwidth(res[start:start + m], max(1, m // 4)) if per_segment else pooled
        largest = max(largest, lag)
        g = jac[start:start + m] * res[start:start + m, None]
        omega += g.T @ g
        for ell in range(1, min(lag, m - 1) + 1):
            w = 1 - ell / (lag + 1)
            c = g[ell:].T @ g[:-ell]
            omega += w * (c + c.T)
        start += m
    return h_inv @ omega @ h_inv, largest


def _encoder_ensemble(replay: Replay, pred: Sequence[np.ndarray], jac: np.ndarray, noise_rad: float,
                      n_members: int = ENSEMBLE_MEMBERS) -> np.ndarray | None:
    """95 % half-widths from the spread of the estimate over the encoder's unknown zero (None: no encoder).

    The fitted model's angle is read through the encoder again with n_members zero offsets (0..1 count, the
    place of the counts' edges relative to the shaft, which a user's encoder has at random), plus ``noise_rad``;
    each reading gives one Gauss-Newton step from the fit, (J'J)^-1 J' r, with no new replay. Quantisation is a
    deterministic function of the angle, neither white nor stationary: measured on a compliant servo (40 s, 5
    parameters, at the true values), the estimate's spread over the offsets is 1.05-1.12x the white-noise
    half-width and 1.04-1.07x the HAC one. Checked against what the offset does in a closed loop (the experiment
    re-run for 32 encoder zeros, the controller acting on each reading, one Gauss-Newton step from the truth for
    each): the spread of those estimates (1.96 standard deviations) was 0.97-1.12x the widest of the three
    half-widths per parameter (32 members pin a spread to about +-13 %), their mean within 0.1 of a half-width
    of the truth; each parameter's interval held the truth in 28-31 of the 32 runs. The report gives the widest.
    """
    quanta = [replay.runs[sg.run].quantum_rad for sg in replay.segments]
    if max(quanta) <= 0:
        return None
    h_inv_jt = np.linalg.pinv(jac.T @ jac) @ jac.T
    rng = np.random.default_rng(0)
    steps = []
    for c in (np.arange(n_members) + 0.5) / n_members:
        parts = []
        for j, (p, q) in enumerate(zip(pred, quanta, strict=True)):
            read = q * np.round(p / q + c) - c * q if q > 0 else p.copy()
            if noise_rad > 0:
                read = read + rng.normal(0.0, noise_rad, read.size)
            parts.append(replay._project(j, p - read))
        steps.append(h_inv_jt @ np.concatenate(parts))
    return Z95 * np.std(np.array(steps), axis=0, ddof=1)


def _ljung_box(res_by_seg: Sequence[np.ndarray], lags: int) -> tuple[float, float]:
    """Ljung-Box p-value of the pooled per-segment autocorrelations, and the lag-1 autocorrelation."""
    num = np.zeros(lags + 1)
    n = 0
    for e in res_by_seg:
        e = e - e.mean()
        n += e.size
        for k in range(lags + 1):
            if k < e.size:
                num[k] += float(e[: e.size - k] @ e[k:])
    rho = num[1:] / num[0] if num[0] > 0 else np.zeros(lags)
    q = n * (n + 2) * float(np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    return float(scipy.stats.chi2.sf(q, lags)), float(rho[0])


def has_mesh(settings: FitSettings, start: Mapping[str, float]) -> bool:
    """Whether the fitted model has the gear_mesh hinge (play or compliance)."""
    return any(n in settings.fit for n in ("backlash", "gear_stiffness")) or \
        settings.fixed.get("backlash", start["backlash"]) > 0 or \
        math.isfinite(settings.fixed.get("gear_stiffness", start["gear_stiffness"]))


def has_play(settings: FitSettings, start: Mapping[str, float]) -> bool:
    return "backlash" in settings.fit or settings.fixed.get("backlash", start["backlash"]) > 0


def choose_physics_dt(settings: FitSettings, start: Mapping[str, float],
                      values: Mapping[str, float] | None = None) -> float:
    """The replay's physics step: ``settings.physics_dt_s``, else FIT_DT_MESH_S with gear play, else the rigid
    FIT_DT_RIGID_S or, with a compliant mesh, what resolves its load-on-spring mode (MESH_OMEGA_DT_MAX)."""
    if settings.physics_dt_s is not None:
        return settings.physics_dt_s
    if has_play(settings, start):
        return FIT_DT_MESH_S
    if not has_mesh(settings, start):
        return FIT_DT_RIGID_S
    values = values or {}
    stiffness = float(values.get("gear_stiffness", settings.fixed.get("gear_stiffness", start["gear_stiffness"])))
    if not math.isfinite(stiffness):
        stiffness = start_value("gear_stiffness", stiffness)
    j_load = float(values.get("J_load", settings.fixed.get("J_load", start["J_load"])))
    if j_load <= 0:
        return FIT_DT_MESH_S
    omega = math.sqrt(stiffness / j_load)
    return min(FIT_DT_RIGID_S, MESH_OMEGA_DT_MAX / omega)


def equation_error(runs: Sequence[MeasuredRun], upper_s: float,
                   step_s: float = PAPER_TS / 20) -> tuple[float, np.ndarray | None]:
    """Starts from an equation-error regression, cheap and free of local minima: (delay s, coefficients).

    For each delay d on a grid 0..``upper_s`` the held voltage u(t - d) is regressed on the load's acceleration,
    velocity and a smoothed sign of the velocity (J theta'' + Bv theta' + Fc sgn theta' = k Am u(t - d), the
    coefficients free); derivatives and voltage go through the same Savitzky-Golay filter (quadratic, +-10 ms),
    whose zero phase leaves the delay unbiased. Returns the delay of least residual (parabola through the best
    three) and the pooled coefficients (a, b, c) of u = a theta'' + b theta' + c sgn theta' at the grid delay
    nearest it (None when the runs are too short). The output-error fit that follows starts there: started at
    0, it can stop in a local minimum where damping and gain make up for the missing phase (measured: 20 s of
    data, 4.1 ms for a true 5 ms).
    """
    grid = np.arange(0.0, upper_s + step_s / 2, step_s)
    cost = np.zeros(grid.size)
    rows: list[tuple[np.ndarray, list[np.ndarray]]] = []
    for run in runs:
        t, u, theta = run.t, run.u, run.theta
        h = float(np.median(np.diff(t)))
        w = max(2, int(round(SG_HALF_WINDOW_S / h)))
        if run.n < 4 * w + 8:
            continue
        x = np.arange(-w, w + 1) * h
        coef_rows = np.linalg.pinv(np.vander(x, 3, increasing=True))

        def smooth(y: np.ndarray, row: int, rows=coef_rows) -> np.ndarray:
            return np.convolve(y, rows[row][::-1], mode="same")

        vel, acc = smooth(theta, 1), 2 * smooth(theta, 2)
        speed_scale = max(float(np.percentile(np.abs(vel), 50)), 1e-3)
        inner = slice(2 * w, run.n - 2 * w)
        regressors = np.stack([acc, vel, np.tanh(vel / (0.1 * speed_scale))], axis=1)[inner]
        integral = np.concatenate([[0.0], np.cumsum(u[:-1] * np.diff(t))])
        targets = []
        for i, d in enumerate(grid):
            held = (np.interp(t - d + h / 2, t, integral) - np.interp(t - d - h / 2, t, integral)) / h
            target = smooth(held, 0)[inner]
            coef, *_ = np.linalg.lstsq(regressors, target, rcond=None)
            cost[i] += float(np.sum((target - regressors @ coef) ** 2))
            targets.append(target)
        rows.append((regressors, targets))
    if not rows:
        return 0.0, None
    k = int(np.argmin(cost))
    best = float(grid[k])
    if 0 < k < grid.size - 1:
        c0, c1, c2 = cost[k - 1: k + 2]
        curvature = c0 - 2 * c1 + c2
        if curvature > 0:
            best = float(grid[k] + step_s * 0.5 * (c0 - c2) / curvature)
    a_mat = np.concatenate([r for r, _ in rows])
    b_vec = np.concatenate([tg[k] for _, tg in rows])
    coef, *_ = np.linalg.lstsq(a_mat, b_vec, rcond=None)
    return best, coef


def delay_start(runs: Sequence[MeasuredRun], upper_s: float, step_s: float = PAPER_TS / 20) -> float:
    """The delay of :func:`equation_error`, s."""
    return equation_error(runs, upper_s, step_s)[0]


def coulomb_start(coef: np.ndarray, model, k_scale: float) -> float | None:
    """Coulomb friction's start from the equation-error coefficients, N m (None if of the wrong sign).

    u = a theta'' + b theta' + c sgn theta' with k Am u = J theta'' + Bv theta' + Fc sgn theta': Fc = c k Am,
    Am the torque per volt of ``model`` (the start model, whose amplifier gain is ``k_scale``). Only Coulomb
    friction is started here: its model start (0) is the furthest from any servo's. The inertia and damping
    terms are not: the Savitzky-Golay derivatives of encoder counts bias a (measured: K_scale 1.01 for a true
    0.85) and Beq is 7 % of Bv (damping 6x too high).
    """
    c = float(coef[2])
    if not c > 0:
        return None
    act = model.actuator("motor")
    am = float(act.gear[0]) * float(act.gainprm[1]) / float(act.gainprm[0])
    return c * k_scale * am


def calibrate(runs: Sequence[MeasuredRun], model_path: str, settings: FitSettings,
              progress: Callable[[str], None] | None = None) -> tuple[FitResult, Replay]:
    """Fit ``settings.fit`` of the MJCF at ``model_path`` to ``runs``; return the result and the replay used.

    The replay is returned open (for plots and reports); close it when done.
    """
    import mujoco.sysid as sysid  # the optional toolbox: `pip install "mujoco[sysid]"`

    say = progress or (lambda text: None)
    spec = load_spec(model_path)
    start = read_start(spec)
    names = list(settings.fit)
    initial, bounds, scales = {}, {}, {}
    delay_hi = PARAMS["delay"].bounds(start["delay"], start["am_per_volt"])[1]
    if "delay" in settings.bounds:
        delay_hi = settings.bounds["delay"][1]
    reg_delay, coef = equation_error(runs, delay_hi)
    reg: dict[str, float] = {}
    if coef is not None and "coulomb" in names:
        fc = coulomb_start(coef, spec.compile(), float(settings.fixed.get("K_scale", start["K_scale"])))
        if fc is not None:
            reg["coulomb"] = fc
    for n in names:
        p = PARAMS[n]
        v0 = float(settings.start.get(n, start_value(n, start[n])))
        lo, hi = settings.bounds.get(n, p.bounds(v0, start["am_per_volt"]))
        if not (lo < hi):
            raise ConfigError(f"--bound {n}: the lower bound {lo:g} must be below the upper {hi:g}")
        if not (lo <= v0 <= hi):
            raise ConfigError(f"{n}: the start {v0:.6g} {p.unit} is outside its bounds [{lo:.6g}, {hi:.6g}]; "
                              f"widen --bound {n}=LO:HI or give --start {n}=VALUE inside")
        if not math.isfinite(v0):
            raise ConfigError(f"{n}: the start is not finite ({v0}); give --start {n}=VALUE")
        if n not in settings.start and (n == "delay" or n in reg):
            margin = 0.01 * (hi - lo)
            v0 = min(max(reg_delay if n == "delay" else reg[n], lo + margin), hi - margin)
            say(f"calibrate: {n} starts at {v0:.4g} {p.unit} (equation-error regression)")
        initial[n], bounds[n], scales[n] = v0, (float(lo), float(hi)), float(p.scale(v0))
    dt = choose_physics_dt(settings, start, initial)
    lead = LEAD_IN_S if has_mesh(settings, start) else 0.0
    replay = Replay(runs, model_path, start, dt, settings.segment_s, settings.nthread, lead_s=lead)
    try:
        if has_play(settings, start):
            n_all = len(replay.segments)
            at_start = {**{k: v for k, v in start.items() if k != "am_per_volt"},
                        **{k: float(v) for k, v in settings.fixed.items()}, **initial}
            replay.place_start(at_start)
            dropped = replay.screen(at_start)
            if dropped:
                say(f"calibrate: {len(dropped)} of {n_all} segments left out: their replay is chaotic (the load "
                    "rattling in the gear play), not reproducible")
        result = _staged_fit(sysid, replay, names, start, initial, bounds, scales, settings, say)
        finer = choose_physics_dt(settings, start, result.values)
        if finer < replay.dt * (1 - 1e-9):
            # The fitted mesh is stiffer than the step chosen from the start resolves: once more, finer.
            say(f"calibrate: the fitted gear stiffness needs a physics step of {finer:.3g} s; fit resumed there")
            replay.close()
            replay = Replay(runs, model_path, start, finer, settings.segment_s, settings.nthread, lead_s=lead)
            again = _fit(sysid, replay, names, start, {n: result.values[n] for n in names}, bounds, scales,
                         settings, say)
            again.initial, again.rms_start_rad = result.initial, result.rms_start_rad
            again.iterations += result.iterations
            again.fit_time_s += result.fit_time_s
            result = again
        if has_play(settings, start):
            result, replay = _refit_at_half_step(sysid, runs, model_path, replay, result, names, start, bounds,
                                                 scales, settings, lead, say)
        return result, replay
    except BaseException:
        replay.close()
        raise


def _refit_at_half_step(sysid, runs, model_path, replay: Replay, result: FitResult, names, start, bounds, scales,
                        settings: FitSettings, lead: float, say) -> tuple[FitResult, Replay]:
    """With gear play: the fit resumed at half the physics step and its values reported, each interval its own
    (statistical and optimiser's parts, :func:`_fit`) plus how far the value moved (returns the finer result and
    its replay; the coarser replay is closed).

    Impacts do not converge in the physics step (the load reaches a tooth a step earlier or later), so the
    model with play is a different model at every step: measured on 20 s with 0.35 deg of play, the residual's
    minimum along damping sits 5 % apart at 0.2 and 0.1 ms. The move between the two steps is the first-order
    estimate of the finer step's own error. It is a bias, not noise: it shifts where the interval is centred,
    so it is added to the statistical half-width (a 95 % interval for an estimate with a bias up to B and a
    random error of 95 % half-width H), not compared with it.
    """
    say(f"calibrate: gear play: fit resumed at half the physics step ({replay.dt / 2:g} s), to measure how much "
        "the values depend on it")
    finer = Replay(runs, model_path, start, replay.dt / 2, settings.segment_s, settings.nthread, lead_s=lead)
    try:
        finer.place_start(result.values)
        finer.screen(result.values)
        fine = _fit(sysid, finer, names, start, {n: result.values[n] for n in names}, bounds, scales,
                    replace(settings, max_iters=min(settings.max_iters, HALF_STEP_MAX_ITERS)), say, valley=True)
    except BaseException:
        finer.close()
        raise
    replay.close()
    moved = {n: abs(fine.values[n] - result.values[n]) for n in names}
    fine.half_width = {n: fine.half_width[n] + moved[n] for n in names}
    fine.half_width_numerics = moved
    fine.loose = [n for n in names if not fine.half_width[n] < abs(fine.values[n])]
    fine.initial, fine.rms_start_rad = result.initial, result.rms_start_rad
    fine.iterations += result.iterations
    fine.fit_time_s += result.fit_time_s
    fine.objective_trace = result.objective_trace + fine.objective_trace
    fine.candidate_trace = result.candidate_trace + fine.candidate_trace
    return fine, finer


def _linear_jackknife(jac: np.ndarray, res: np.ndarray, sizes: Sequence[int],
                      max_groups: int = JACKKNIFE_MAX_GROUPS) -> np.ndarray | None:
    """95 % half-widths from a delete-one-group jackknife of segments, each replicate one Gauss-Newton step.

    The segments are cut into at most ``max_groups`` groups of neighbours (one segment each when there are no
    more); replicate j is the Gauss-Newton step from the fit on the residual without group j,
    -(J_j' J_j)^-1 J_j' r_j, with J the fit's secant Jacobian. With g groups the half-width is t(0.975, g - 1)
    times sqrt((g - 1) / g * sum (v_j - mean v)^2). For a linear model each step lands on that replicate's least
    squares exactly. It sees how much each part of the data pulls the fit, with no assumption on how the
    residual is correlated within a segment. None with fewer than JACKKNIFE_MIN_SEGMENTS segments.

    Not a refit from the fit's values: with gear play such refits mostly did not move (measured: 10 of 11
    replicates of one 20 s fit stayed on its values to 4 digits), the rough objective rejecting every step, so
    their spread said nothing.
    """
    n = len(sizes)
    if n < JACKKNIFE_MIN_SEGMENTS:
        return None
    edges = np.concatenate([[0], np.cumsum(sizes)])
    groups = np.array_split(np.arange(n), min(n, max_groups))
    steps = []
    for group in groups:
        keep = np.ones(res.size, bool)
        for j in group:
            keep[edges[j]:edges[j + 1]] = False
        jk, rk = jac[keep], res[keep]
        steps.append(-np.linalg.lstsq(jk.T @ jk, jk.T @ rk, rcond=None)[0])
    steps = np.array(steps)
    g = len(groups)
    spread = np.sqrt((g - 1) / g * np.sum((steps - steps.mean(axis=0)) ** 2, axis=0))
    return float(scipy.stats.t.ppf(0.975, g - 1)) * spread


def _parabola_min(grid: np.ndarray, cost: np.ndarray, k: int, log: bool) -> float:
    """The vertex of the parabola through the grid's best point ``k`` and its two neighbours (in log(grid) when
    ``log``), kept between them; the grid point itself at an end of the grid or without an upward curvature."""
    if not 0 < k < grid.size - 1 or (log and grid[k - 1] <= 0):
        return float(grid[k])
    x = np.log(grid[k - 1: k + 2]) if log else grid[k - 1: k + 2]
    coef = np.polyfit(x, cost[k - 1: k + 2], 2)
    if coef[0] <= 0:
        return float(grid[k])
    best = min(max(-coef[1] / (2 * coef[0]), x[0]), x[2])
    return float(np.exp(best) if log else best)


def scan_parameter(replay: Replay, name: str, values: Mapping[str, float], bounds: tuple[float, float],
                   say: Callable[[str], None]) -> float:
    """The value of ``name`` of least residual on a geometric grid around ``values[name]`` (others held).

    Gear play and a compliant mesh change the response's shape, not its size: least squares started far from
    them can stop in a minimum where the other parameters make up for them (measured: a 5 N m/rad mesh started
    at 20 N m/rad stopped at 50x the noise floor). One batched replay of the grid SCAN_FACTORS x the value,
    refined by a parabola in log through the best three, gives a start inside the right basin.
    """
    v0 = float(values[name])
    grid = [min(max(v0 * f, bounds[0] + 1e-3 * (bounds[1] - bounds[0])), bounds[1]) for f in SCAN_FACTORS]
    grid = sorted(set(grid))
    res = replay.residuals([{**values, name: g} for g in grid])
    cost = np.sum(res**2, axis=0)
    k = int(np.argmin(cost))
    best = _parabola_min(np.asarray(grid), cost, k, log=True)
    say(f"calibrate: {name} scanned over {grid[0]:.3g}..{grid[-1]:.3g}: best near {best:.4g} "
        f"(RMS {math.sqrt(cost[k] / replay.n_residuals):.3g} rad)")
    return best


def scan_delay(replay: Replay, values: Mapping[str, float], bounds: tuple[float, float],
               say: Callable[[str], None]) -> float:
    """The delay of least residual on a grid DELAY_SCAN_STEP_S apart around ``values['delay']`` (others held).

    With gear play or compliance the equation-error start of the delay is biased late (the load lags the gear;
    measured: +0.74 ms with a 5 N m/rad mesh, +1.75 ms with 0.35 deg of play), by more than the spacing of the
    output error's local minima in the delay (~0.3 ms), so the grid spans DELAY_SCAN_BEFORE_S before it and
    DELAY_SCAN_AFTER_S after, refined by a parabola through the best three.
    """
    d0 = float(values["delay"])
    lo = max(bounds[0], d0 - DELAY_SCAN_BEFORE_S)
    hi = min(bounds[1], d0 + DELAY_SCAN_AFTER_S)
    grid = np.arange(lo, hi + DELAY_SCAN_STEP_S / 2, DELAY_SCAN_STEP_S)
    res = replay.residuals([{**values, "delay": float(d)} for d in grid])
    cost = np.sum(res**2, axis=0)
    k = int(np.argmin(cost))
    best = float(grid[k])
    if 0 < k < grid.size - 1:
        c0, c1, c2 = cost[k - 1: k + 2]
        if c0 - 2 * c1 + c2 > 0:
            best += DELAY_SCAN_STEP_S * 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2)
    say(f"calibrate: delay scanned over {lo * 1e3:.2f}..{hi * 1e3:.2f} ms: best near {best * 1e3:.3f} ms "
        f"(RMS {math.sqrt(cost[k] / replay.n_residuals):.3g} rad)")
    return best


def scan_delay_and_mesh(replay: Replay, values: Mapping[str, float], name: str, delay_bounds: tuple[float, float],
                        mesh_bounds: tuple[float, float], say: Callable[[str], None],
                        before_s: float = DELAY_SCAN_BEFORE_S, after_s: float = DELAY_SCAN_AFTER_S,
                        factors: Sequence[float] = SCAN_FACTORS) -> tuple[float, float]:
    """The (delay, ``name``) of least residual on a grid of both (others held): the delay from ``before_s``
    before its value to ``after_s`` after, DELAY_SCAN_STEP_S apart; the mesh parameter (backlash or
    gear_stiffness) ``factors`` x its value; each refined by a parabola through its best three, along its own
    axis through the best grid point."""
    d0, m0 = float(values["delay"]), float(values[name])
    lo, hi = max(delay_bounds[0], d0 - before_s), min(delay_bounds[1], d0 + after_s)
    delays = np.arange(lo, hi + DELAY_SCAN_STEP_S / 2, DELAY_SCAN_STEP_S)
    margin = 1e-3 * (mesh_bounds[1] - mesh_bounds[0])
    mesh = np.array(sorted({min(max(m0 * f, mesh_bounds[0] + margin), mesh_bounds[1]) for f in factors}))
    cost = np.empty((delays.size, mesh.size))
    for i, d in enumerate(delays):  # a row at a time: the rollout's states of the whole grid would not fit
        res = replay.residuals([{**values, "delay": float(d), name: float(m)} for m in mesh])
        cost[i] = np.sum(res**2, axis=0)
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    delay, value = _parabola_min(delays, cost[:, j], i, log=False), _parabola_min(mesh, cost[i], j, log=True)
    say(f"calibrate: delay and {name} scanned together ({delays.size} x {mesh.size}: {lo * 1e3:.2f}..{hi * 1e3:.2f}"
        f" ms, {mesh[0]:.3g}..{mesh[-1]:.3g}): best near {delay * 1e3:.3f} ms, {value:.4g} "
        f"(RMS {math.sqrt(cost[i, j] / replay.n_residuals):.3g} rad)")
    return delay, value


def _staged_fit(sysid, replay: Replay, names, start, initial, bounds, scales, settings: FitSettings,
                say) -> FitResult:
    """The fit in stages: the delay and the gear mesh held first, the mesh scanned, then everything together.

    Output error in the delay has local minima about 0.3 ms apart (measured, 20 s of data: started from the
    equation-error delay with the gain, damping and friction at the shipped model's values, all four together
    stopped at 5.6 ms, RMS 1.5x the truth's). With the delay held at its regression start (within 0.05 ms) and
    the mesh (backlash, gear stiffness) at its start, the others come close first; each mesh parameter is then
    scanned (:func:`scan_parameter`), and all are released. With gear play, segments that turn chaotic at the
    fitted values are left out and the fit resumed (at most MAX_RESCREENS times).
    """
    t0 = time.perf_counter()
    iterations = 0
    current = dict(initial)
    rms_start = None
    objective_trace: list[float] = []
    candidate_trace: list[list[float]] = []
    held_names = [n for n in names if n == "delay" or n in MESH_PARAMS]
    free = [n for n in names if n not in held_names]
    fixed_all = _fixed_values(start, settings)

    def fit_held() -> FitResult:
        """The free parameters fitted from ``current`` with the delay and the mesh held there (stage 1)."""
        held = {n: current[n] for n in held_names}
        stage = replace(settings, fit=tuple(free), fixed={**settings.fixed, **held},
                        max_iters=min(settings.max_iters, STAGE1_MAX_ITERS))
        return _fit(sysid, replay, free, start, {n: current[n] for n in free}, bounds, scales, stage, say)

    if free and held_names:
        held = {n: current[n] for n in held_names}
        say("calibrate: stage 1, held: " + ", ".join(f"{n} {v:.4g}" for n, v in held.items()))
        first = fit_held()
        iterations += first.iterations
        rms_start = first.rms_start_rad
        objective_trace = list(first.objective_trace)
        candidate_trace = [[dict(zip(free, c, strict=True)).get(n, held.get(n)) for n in names]
                           for c in first.candidate_trace]
        current.update({n: first.values[n] for n in free})
    meshes = [n for n in MESH_PARAMS if n in names and n not in settings.start]
    joint = len(meshes) == 1 and "delay" in names and "delay" not in settings.start
    if joint:
        # The mesh parameter and the delay trade along a narrow diagonal valley of the residual (a later delay,
        # less play or a stiffer mesh: measured, 20 s, 0.35 deg, -15 % of play per +0.25 ms), in which scans of
        # one at a time zigzag (two rounds went 5.85 -> 5.50 ms for a true 5) and the fit stopped. Both are
        # scanned on a grid, wide in the mesh parameter; the others are refitted at its best (they were fitted
        # at the biased start), and the grid repeated, narrower in both.
        name = meshes[0]
        for rnd in range(JOINT_SCAN_ROUNDS):
            span = (DELAY_SCAN_BEFORE_S, DELAY_SCAN_AFTER_S, SCAN_FACTORS) if rnd == 0 else \
                (JOINT_REPEAT_SPAN_S, JOINT_REPEAT_SPAN_S, MESH_GRID_FACTORS)
            current["delay"], current[name] = scan_delay_and_mesh(
                replay, {**fixed_all, **current}, name, bounds["delay"], bounds[name], say, *span)
            if free and rnd < JOINT_SCAN_ROUNDS - 1:
                again = fit_held()
                iterations += again.iterations
                current.update({n: again.values[n] for n in free})
    # With play, the scans alternate twice: the play scanned at the delay's biased start comes out low (measured,
    # 20 s: 3.8e-3 rad for a true 6.1e-3, then the delay 5.6 ms for a true 5), and stage 2 stopped there.
    for _round in range(0 if joint else SCAN_ROUNDS_PLAY if has_play(settings, start) else 1):
        scanned = False
        for n in names:
            if n in MESH_PARAMS and n not in settings.start:
                current[n] = scan_parameter(replay, n, {**fixed_all, **current}, bounds[n], say)
                scanned = True
        if scanned and "delay" in names and "delay" not in settings.start:
            current["delay"] = scan_delay(replay, {**fixed_all, **current}, bounds["delay"], say)
    if len(names) > 1:
        say("calibrate: stage 2, all parameters")
    for _ in range(MAX_RESCREENS + 1):
        result = _fit(sysid, replay, names, start, current, bounds, scales, settings, say,
                      valley=has_play(settings, start))
        iterations += result.iterations
        objective_trace += result.objective_trace
        candidate_trace += result.candidate_trace
        current = {n: result.values[n] for n in names}
        if not has_play(settings, start):
            break
        moved = replay.place_start(result.values)
        dropped = replay.screen(result.values)
        if (not dropped and not moved) or len(replay.segments) == 0:
            break
        if moved:
            say(f"calibrate: {moved} segments start better with the load elsewhere in the play (at rest through "
                "their lead-in, or creeping unseen by the encoder): placed, fit resumed")
        if dropped:
            say(f"calibrate: {len(dropped)} more segments chaotic at the fitted values: left out, fit resumed")
    result.initial = dict(initial)
    result.objective_trace, result.candidate_trace = objective_trace, candidate_trace
    result.rms_start_rad = result.rms_start_rad if rms_start is None else rms_start
    result.iterations = iterations
    result.fit_time_s = time.perf_counter() - t0
    return result


def _fixed_values(start, settings: FitSettings) -> dict[str, float]:
    """Every parameter's value where it is not fitted: the start model's, then what ``settings.fixed`` sets."""
    fixed = {k: v for k, v in start.items() if k != "am_per_volt"}
    fixed.update({k: float(v) for k, v in settings.fixed.items()})
    return fixed


def _fit(sysid, replay: Replay, names, start, initial, bounds, scales, settings: FitSettings, say,
         valley: bool = False) -> FitResult:
    """The toolbox's bounded least squares from ``initial``, stopped when it has settled (STOP_FRACTION), and its
    statistics: intervals, correlations, residual tests. ``valley``: when it stops, look along the
    least-determined directions for lower ground and resume from there (:func:`_valley_point`)."""
    play = has_play(settings, start)
    params = sysid.ParameterDict({n: sysid.Parameter(n, initial[n], bounds[n][0], bounds[n][1]) for n in names})
    scale = np.array([scales[n] for n in names])
    lo = np.array([bounds[n][0] for n in names])
    hi = np.array([bounds[n][1] for n in names])
    fixed = _fixed_values(start, settings)

    def value_sets(x: np.ndarray) -> list[dict[str, float]]:
        x = x.reshape(len(names), -1)
        return [{**fixed, **{n: float(x[i, c]) for i, n in enumerate(names)}} for c in range(x.shape[1])]

    def residual_fn(x, _params, return_pred_all=False, **_):
        r = replay.residuals(value_sets(np.asarray(x, float)))
        return [r if np.ndim(x) > 1 else r[:, 0]], [], []

    def jacobian(x, r):
        x = np.asarray(x, float).reshape(-1)
        h = (FD_REL_STEP_PLAY if play else FD_REL_STEP) * scale
        h = np.where(x + h > hi, -h, h)  # step inward at the upper bound
        cols = x[:, None] + np.diag(h)
        rh = replay.residuals(value_sets(cols))
        return (rh - np.asarray(r).reshape(-1, 1)) / h[None, :]

    r0 = replay.residuals(value_sets(np.array([initial[n] for n in names])))[:, 0]
    rms0 = float(np.sqrt(np.mean(r0**2)))
    say(f"calibrate: {len(names)} parameters ({', '.join(names)}), {replay.n_residuals} samples in "
        f"{len(replay.segments)} segments, physics step {replay.dt:g} s; start RMS {rms0:.3g} rad")
    t_start = time.perf_counter()

    objective_trace: list[float] = []
    candidate_trace: list[list[float]] = []

    def on_iter(trace) -> None:
        last = trace[-1]
        objective_trace.append(float(last.objective))
        candidate_trace.append([float(v) for v in np.asarray(last.candidate).reshape(-1)])
        rms = math.sqrt(2 * float(last.objective) / replay.n_residuals)
        say(f"calibrate: iteration {len(objective_trace)}: RMS {rms:.4g} rad ({time.perf_counter() - t_start:.0f} s)")
        small = STOP_FRACTION * CHI2_95_1DOF / replay.n_residuals * float(last.objective)
        if len(trace) >= 2 and all(float(t.reduction) < small for t in trace[-2:]):
            raise _Settled

    from absl import logging as absl_logging  # the toolbox logs through absl; its warnings are ours to word

    absl_logging.set_verbosity(absl_logging.ERROR)

    def descend(x_from: np.ndarray) -> tuple[np.ndarray, int]:
        """The toolbox's least squares from ``x_from``; its end and its iteration count."""
        for n, v in zip(names, x_from, strict=True):
            params[n].value = np.atleast_1d(v)
        done = len(objective_trace)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                opt_params, _ = sysid.optimize(
                    params, residual_fn, optimizer="mujoco", verbose=False, max_iters=settings.max_iters,
                    x_scale=scale, jacobian=jacobian, iter_callback=on_iter, xtol=XTOL, mu_factor=MU_FACTOR)
            x_end = opt_params.as_vector()
        except _Settled:  # the last two steps each gained less than STOP_FRACTION of an interval's worth
            x_end = np.asarray(candidate_trace[-1], float)
        return np.asarray(x_end, float), len(objective_trace) - done

    x, n_iter = descend(np.array([initial[n] for n in names], float))
    iterations, converged = n_iter, n_iter < settings.max_iters
    for _round in range(VALLEY_ROUNDS if valley else 0):
        lower = _valley_point(replay, names, x, value_sets, jacobian, scale, lo, hi, say)
        if lower is None:
            break
        x, n_iter = descend(lower)
        iterations += n_iter
        converged = converged and n_iter < settings.max_iters

    def statistics(x: np.ndarray) -> dict:
        """The residual at ``x`` and its statistical half-widths (the widest of the white-noise, HAC and encoder
        ones, and with play the jackknife's), with play also the Gauss-Newton step left at ``x``."""
        values = {**fixed, **{n: float(x[i]) for i, n in enumerate(names)}}
        pred = replay.predict([values])[0]
        by_seg = [replay._project(j, p - sg.theta) for j, (sg, p) in
                  enumerate(zip(replay.segments, pred, strict=True))]
        res = np.concatenate(by_seg)
        jac = jacobian(x, res)
        _, white = sysid.calculate_intervals([res], jac)
        cov, _lag = _hac_covariance(jac, res, [e.size for e in by_seg])
        half = np.maximum(np.asarray(white, float), Z95 * np.sqrt(np.maximum(np.diag(cov), 0)))
        ens = _encoder_ensemble(replay, pred, jac, settings.noise_rad)
        if ens is not None:
            half = np.maximum(half, ens)
        jk = gn = None
        if play:
            jk = _linear_jackknife(jac, res, [e.size for e in by_seg])
            if jk is not None:
                half = np.maximum(half, jk)
            gn = np.abs(np.linalg.lstsq(jac.T @ jac, jac.T @ res, rcond=None)[0])
        return {"values": values, "by_seg": by_seg, "res": res, "white": white, "cov": cov, "half": half,
                "jackknife": jk, "gn": gn}

    fit_time = time.perf_counter() - t_start
    st = statistics(x)
    trend = None
    if valley and play:
        # The roughness: move to the minimum of the cost's smooth trend around the fit (a box of twice the
        # interval so far), and take where that minimum lies, not the Gauss-Newton step, as the optimiser's part.
        t_trend = time.perf_counter()
        trend = _trend_minimum(replay, names, x, st["half"] + st["gn"], value_sets, lo, hi, say)
        fit_time += time.perf_counter() - t_trend
        if trend is not None:
            x = trend.x
            st = statistics(x)
    values, by_seg, res, white, cov, half = (st[k] for k in ("values", "by_seg", "res", "white", "cov", "half"))
    jackknife, optimizer = {}, {}
    if play:
        # With play the impacts make the objective rough: an interval from its local slope is too narrow, and the
        # fit stops where no step lowers it, not at the least squares of the smooth trend. The jackknife takes in
        # how unevenly the segments pull; the optimiser's part is added, as a bias: where the trend's minimum
        # lies (when the fit was moved there), else the Gauss-Newton step left at the end, -(J'J)^-1 J'r.
        if st["jackknife"] is not None:
            jackknife = {n: float(st["jackknife"][i]) for i, n in enumerate(names)}
        part = trend.half_width if trend is not None else st["gn"]
        half = half + part
        optimizer = {n: float(part[i]) for i, n in enumerate(names)}
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd, sd)
    rms = float(np.sqrt(np.mean(res**2)))
    signal = np.concatenate([replay._project(j, -s.theta) for j, s in enumerate(replay.segments)])
    quantum = max(run.quantum_rad for run in replay.runs)
    floor = math.sqrt(quantum**2 / 12 + settings.noise_rad**2)
    p_white, rho1 = _ljung_box(by_seg, WHITENESS_LAGS)
    structured = (rms > NOISE_FLOOR_FACTOR * floor) and p_white < WHITENESS_P if floor > 0 else \
        p_white < WHITENESS_P
    at_bound = [n for i, n in enumerate(names)
                if min(x[i] - lo[i], hi[i] - x[i]) <= AT_BOUND_REL * (hi[i] - lo[i]) and not
                (n in ("coulomb", "delay", "backlash") and lo[i] == 0 and x[i] - lo[i] <= AT_BOUND_REL * (hi[i] - lo[i])
                 and half[i] >= x[i])]
    indistinct = [(names[i], names[j], float(corr[i, j])) for i in range(len(names)) for j in range(i + 1, len(names))
                  if abs(corr[i, j]) > CORRELATION_LIMIT]
    loose = [n for i, n in enumerate(names) if not half[i] < abs(x[i])]
    return FitResult(
        names=names, start=fixed, initial=dict(initial), values=values,
        half_width={n: float(half[i]) for i, n in enumerate(names)},
        half_width_white={n: float(white[i]) for i, n in enumerate(names)},
        bounds=bounds, correlation=corr, rms_rad=rms, rms_start_rad=rms0,
        rms_rel=rms / float(np.sqrt(np.mean(signal**2))), noise_floor_rad=floor, whiteness_p=p_white,
        autocorr_lag1=rho1, structured=bool(structured), iterations=iterations, converged=converged,
        at_bound=at_bound, indistinct=indistinct, loose=loose, fit_time_s=fit_time,
        n_residuals=int(res.size), n_segments=len(replay.segments), physics_dt_s=replay.dt,
        objective_trace=objective_trace, candidate_trace=candidate_trace, n_chaotic=len(replay.excluded),
        half_width_jackknife=jackknife, half_width_optimizer=optimizer,
        n_mesh_placed=int(np.count_nonzero(replay.mesh_start)),
        n_speed_placed=int(np.count_nonzero(replay.speed_shift)),
        trend=None if trend is None else {"points": trend.n_points, "segment_costs_left_out": trend.n_trimmed,
                                          "cost_over_fit": trend.cost_ratio, "box_half_widths": trend.box},
    )


def _valley_point(replay: Replay, names, x: np.ndarray, value_sets, jacobian, scale: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray, say) -> np.ndarray | None:
    """A point of lower cost than ``x`` along the least-determined directions (VALLEY_*), or None.

    The directions are the eigenvectors of the smallest eigenvalues of the scaled J'J at ``x`` (the secant
    Jacobian of the fit): along them the cost changes least, so a rough objective stops the optimiser there
    first. Each is scanned on one batched replay, within the bounds; the best point is refined by a parabola.
    """
    r0 = replay.residuals(value_sets(x))[:, 0]
    cost0 = float(r0 @ r0)
    jac = jacobian(x, r0) * scale[None, :]
    _w, vecs = np.linalg.eigh(jac.T @ jac)
    gain_needed = CHI2_95_1DOF / r0.size * cost0
    best_x, best_cost = None, cost0 - gain_needed
    for k in range(min(VALLEY_DIRECTIONS, len(names))):
        d = vecs[:, k] * scale
        d = d / np.max(np.abs(d) / np.maximum(np.abs(x), scale))  # largest relative component: 1
        ts = np.linspace(-VALLEY_SPAN, VALLEY_SPAN, VALLEY_POINTS + 1)
        ts = np.array([t for t in ts if t != 0 and np.all(x + t * d >= lo) and np.all(x + t * d <= hi)])
        if ts.size == 0:
            continue
        pts = x[:, None] + d[:, None] * ts[None, :]
        res = replay.residuals(value_sets(pts))
        cost = np.sum(res**2, axis=0)
        grid, costs = np.append(ts, 0.0), np.append(cost, cost0)
        order = np.argsort(grid)
        grid, costs = grid[order], costs[order]
        j = int(np.argmin(costs))
        t_best = _parabola_min(grid, costs, j, log=False)
        cand = [(float(costs[j]), x + grid[j] * d)]
        if t_best != grid[j]:
            r = replay.residuals(value_sets(x + t_best * d))[:, 0]
            cand.append((float(r @ r), x + t_best * d))
        c, p = min(cand, key=lambda a: a[0])
        if c < best_cost:
            best_cost, best_x = c, p
    if best_x is None:
        return None
    say("calibrate: the fit stopped in a valley; resumed from lower along it (RMS "
        f"{math.sqrt(cost0 / r0.size):.4g} -> {math.sqrt(best_cost / r0.size):.4g} rad): "
        + ", ".join(f"{n} {v:.4g}" for n, v in zip(names, best_x, strict=True)))
    return best_x


@dataclass
class TrendMinimum:
    """The minimum of the cost's smooth trend around a fit (:func:`_trend_minimum`)."""

    x: np.ndarray  # where it is
    half_width: np.ndarray  # 95 % half-width of where it is, from the scatter of the segments' costs about the trend
    cost_ratio: float  # the cost there over the cost at the fit (both replayed)
    n_points: int
    n_trimmed: int  # segment costs left out as impact events (of n_points x segments)
    box: float  # the box it was found in, +- this many half-widths (SURFACE_BOXES)


def _quadratic_features(u: np.ndarray) -> np.ndarray:
    """Columns 1, u_i, and u_i u_j (i < j) or u_i^2 / 2 (i = j): a quadratic a + g'u + u'Hu / 2."""
    p = u.shape[1]
    iu = np.triu_indices(p)
    quad = np.stack([u[:, i] * u[:, j] * (0.5 if i == j else 1.0) for i, j in zip(*iu, strict=True)], axis=1)
    return np.hstack([np.ones((u.shape[0], 1)), u, quad])


def _unpack_quadratic(coef: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """(g, H) of a quadratic's coefficients in the order of :func:`_quadratic_features`."""
    g, hess = coef[1:1 + p], np.zeros((p, p))
    for m, (i, j) in enumerate(zip(*np.triu_indices(p), strict=True)):
        hess[i, j] = hess[j, i] = coef[1 + p + m]
    return g, hess


def _trimmed_quadratic(feats: np.ndarray, cost: np.ndarray, n_sigma: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Least-squares quadratic through ``cost`` without the points further than ``n_sigma`` robust standard
    deviations (1.4826 x the median absolute deviation) from it, iterated; its coefficients, their covariance
    and how many points were left out. Trimming stops before it would leave fewer points than twice the
    coefficients, and when the quadratic fits the costs to rounding (nothing jumps)."""
    k = feats.shape[1]
    keep = np.ones(cost.size, bool)
    for _ in range(10):
        coef = np.linalg.lstsq(feats[keep], cost[keep], rcond=None)[0]
        dev = cost - feats @ coef
        sigma = 1.4826 * float(np.median(np.abs(dev[keep] - np.median(dev[keep]))))
        if not sigma > 1e-12 * float(np.max(np.abs(cost))):  # the quadratic is exact (to rounding): no jumps
            break
        new = np.abs(dev) <= n_sigma * sigma
        if np.count_nonzero(new) < 2 * k or (new == keep).all():
            break
        keep = new
    coef = np.linalg.lstsq(feats[keep], cost[keep], rcond=None)[0]
    dev = cost[keep] - feats[keep] @ coef
    var = float(dev @ dev) / max(int(keep.sum()) - k, 1)
    return coef, var * np.linalg.pinv(feats[keep].T @ feats[keep]), int(cost.size - keep.sum())


def _trend_minimum(replay: Replay, names, x: np.ndarray, half: np.ndarray, value_sets, lo: np.ndarray,
                   hi: np.ndarray, say) -> TrendMinimum | None:
    """With gear play: the minimum of the smooth trend of the cost around the fit ``x``, or None.

    The impacts make the objective rough: a segment's cost jumps when a parameter moves an impact a physics step
    earlier or later (measured: up to 12 % of the whole cost for a 0.7 % change of damping), so the optimiser
    stops in a dip of the roughness, not at the minimum of the trend that the data define (measured, PRBS of seed
    1: the true values replayed 3 % below the fit, along a smooth basin the fit never entered; the secant
    Jacobian's linear model put them 67 % above). Each segment's cost is sampled in the box x +- SURFACE_BOXES[0]
    ``half`` (inside the bounds) and fitted by a quadratic without its jumps (:func:`_trimmed_quadratic`); the
    sum is the trend. Its minimum is returned if the trend curves up in every direction and the minimum lies in
    the box, else the next box is tried (None after the last: the trend says nothing the fit can use), with the
    95 % half-width of where it lies from the quadratics' covariance (delta method): how well the roughness lets
    the sampled costs place it.
    """
    p = len(names)
    for k, box in enumerate(SURFACE_BOXES):
        found = _trend_in_box(replay, names, x, half, value_sets, lo, hi, box, say)
        if isinstance(found, tuple):
            break
        last = k == len(SURFACE_BOXES) - 1
        say(f"calibrate: {found}: " + ("the fit kept" if last else
                                       f"sampled again in a box of +-{SURFACE_BOXES[k + 1]:g} intervals"))
    else:
        return None
    z, h_inv, coef, cov, centre, radius, cost0, n, trimmed = found
    # Delta method: dz = -H^-1 (dg + dH z), column by column of the coefficients.
    dz = np.zeros((p, coef.size))
    dz[:, 1:1 + p] = -h_inv
    for m, (i, j) in enumerate(zip(*np.triu_indices(p), strict=True)):
        d_hess = np.zeros((p, p))
        d_hess[i, j] = d_hess[j, i] = 1.0
        dz[:, 1 + p + m] = -h_inv @ d_hess @ z
    z_cov = dz @ cov @ dz.T
    x_new = centre + radius * z
    r = replay.residuals(value_sets(x_new))[:, 0]
    ratio = float(r @ r) / cost0
    say(f"calibrate: moved to the minimum of the cost's trend ({n + 1} points, {trimmed} segment costs left out "
        f"as impact events; cost there {ratio:.4f} of the fit's): "
        + ", ".join(f"{nm} {v:.4g}" for nm, v in zip(names, x_new, strict=True)))
    return TrendMinimum(x=x_new, half_width=Z95 * radius * np.sqrt(np.maximum(np.diag(z_cov), 0)),
                        cost_ratio=ratio, n_points=n + 1, n_trimmed=trimmed, box=box)


def _trend_in_box(replay: Replay, names, x: np.ndarray, half: np.ndarray, value_sets, lo: np.ndarray,
                  hi: np.ndarray, box: float, say):
    """The cost's trend sampled in x +- ``box`` ``half`` (:func:`_trend_minimum`): (z, H^-1, coefficients and
    their covariance, the box's centre and radius, the cost at x, points, costs trimmed), or why not (a str)."""
    p = len(names)
    box_lo = np.maximum(lo, x - box * half)
    box_hi = np.minimum(hi, x + box * half)
    centre, radius = (box_lo + box_hi) / 2, (box_hi - box_lo) / 2
    if not np.all(radius > 0):
        return "a parameter has no room inside its bounds"
    n_coef = 1 + p + p * (p + 1) // 2
    n = max(SURFACE_POINTS, 2 ** int(math.ceil(math.log2(3 * n_coef))))
    design = scipy.stats.qmc.Sobol(p, scramble=True, seed=SURFACE_SEED).random(n) * 2 - 1
    u = np.vstack([(x - centre) / radius, design])
    pts = centre[:, None] + radius[:, None] * u.T
    edges = np.concatenate([[0], np.cumsum([s.theta.size for s in replay.segments])])
    say(f"calibrate: the cost's trend around the fit: {n + 1} points in a box of +-{box:g} intervals")
    costs = []
    for b in range(0, pts.shape[1], SURFACE_BATCH):
        res = replay.residuals(value_sets(pts[:, b:b + SURFACE_BATCH]))
        costs.append(np.stack([np.sum(res[edges[j]:edges[j + 1]] ** 2, axis=0)
                               for j in range(len(replay.segments))], axis=1))
    costs = np.vstack(costs)  # (point, segment)
    cost0 = float(costs[0].sum())
    feats = _quadratic_features(u)
    coef, cov, trimmed = np.zeros(feats.shape[1]), np.zeros((feats.shape[1],) * 2), 0
    for j in range(costs.shape[1]):
        cj, vj, tj = _trimmed_quadratic(feats, costs[:, j] / cost0, SURFACE_TRIM_SIGMA)
        coef, cov, trimmed = coef + cj, cov + vj, trimmed + tj
    g, hess = _unpack_quadratic(coef, p)
    if not np.all(np.linalg.eigvalsh(hess) > 0):
        return "the cost's trend around the fit does not curve up in every direction"
    h_inv = np.linalg.inv(hess)
    z = -h_inv @ g
    if np.max(np.abs(z)) > 1:
        return "the minimum of the cost's trend lies outside the sampled box"
    return z, h_inv, coef, cov, centre, radius, cost0, n, trimmed


def replay_rms(runs: Sequence[MeasuredRun], model_path: str, physics_dt_s: float | None = None,
               segment_s: float = DEFAULT_SEGMENT_S) -> tuple[float, Replay]:
    """RMS (rad) of a model's replay of ``runs`` against the measured angle, with its own values and delay.

    The replay is returned open (for plots); close it when done.
    """
    start = read_start(load_spec(model_path))
    mesh = start["backlash"] > 0 or math.isfinite(start["gear_stiffness"])
    dt = physics_dt_s or (FIT_DT_MESH_S if mesh else FIT_DT_RIGID_S)
    replay = Replay(runs, model_path, start, dt, segment_s, lead_s=LEAD_IN_S if mesh else 0.0)
    values = {k: v for k, v in start.items() if k != "am_per_volt"}
    replay.place_start(values)  # where the load starts in any play: a nuisance of each segment (Replay.place_start)
    res = np.concatenate(replay.residual_by_segment(values))
    return float(np.sqrt(np.mean(res**2))), replay


__all__ = ["FitResult", "FitSettings", "calibrate", "replay_rms"]
