"""A safe identification experiment: broadband excitation around a position-holding PD, a slow dwell, the CBF on.

The plan has three phases, sized from the start model's K and tau:

1. **broadband** (half the length): a voltage ``multisine`` (Schroeder phases, low crest factor), ``chirp`` or
   ``prbs`` added to a PD holding theta = 0. Band ``f_lo`` = 2 / (phase length) to ``f_hi`` = min(BAND_FACTOR x
   the corner 1/(2 pi tau), a quarter of the sample rate): inertia and gain show around and above the corner,
   the damping below it, the delay as phase at the top of the band.
2. **dwell** (a third): the PD tracks slow triangles of theta at DWELL_SPEEDS (rad/s): at constant low speed the
   voltage is Coulomb friction plus viscous damping times the speed (two speeds separate them), and each
   reversal crosses the gear play (backlash).
3. **steps** (the rest): voltage steps of the broadband amplitude around the hold, for the time constant.

Amplitude: the largest that keeps the design model's closed loop within SAFE_FRACTION of theta_max and the
voltage within SAFE_FRACTION of the amplifier's range. During the run the paper's CBF filter keeps
|theta| <= theta_max and its QP keeps |u| <= the amplifier's range, on any backend and on the hardware.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rcbf.backends.mujoco.srv02 import AMPLIFIER_RANGE_V
from rcbf.core.config import PAPER_KD, PAPER_KP, PAPER_LAMBDA, PAPER_THETA_MAX, PAPER_TS, ConfigError, PlantParams
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.views.files import atomic_path

EXCITATIONS = ("multisine", "chirp", "prbs")
BAND_FACTOR = 5.0  # top of the band, in corners 1/(2 pi tau)
SAFE_FRACTION = 0.5  # predicted peaks at most half of theta_max and of the amplifier's range
DWELL_SPEEDS = (0.2, 0.6)  # rad/s: slow enough for friction to dominate the voltage, two to separate viscous
DWELL_ANGLE_FRACTION = 0.4  # the dwell's triangles span +-0.4 theta_max
BROADBAND_FRACTION, DWELL_FRACTION = 0.5, 1 / 3
MIN_DURATION_S = 10.0
STEP_HOLD_S = 0.5  # each voltage step of phase 3 lasts this long


@dataclass(frozen=True)
class ExperimentSettings:
    """The experiment's design inputs (SI units)."""

    duration_s: float = 40.0
    excitation: str = "multisine"
    theta_max_rad: float = PAPER_THETA_MAX
    u_limit_V: float = AMPLIFIER_RANGE_V
    kp: float = PAPER_KP
    kd: float = PAPER_KD
    lambda_: float = PAPER_LAMBDA
    ts: float = PAPER_TS
    seed: int = 0

    def __post_init__(self) -> None:
        if self.excitation not in EXCITATIONS:
            raise ConfigError(f"--excitation must be one of {', '.join(EXCITATIONS)} (got {self.excitation!r})")
        if not (math.isfinite(self.duration_s) and self.duration_s >= MIN_DURATION_S):
            raise ConfigError(f"--duration must be at least {MIN_DURATION_S:g} s for the three phases "
                              f"(got {self.duration_s!r})")
        for name, v in (("--theta-max", self.theta_max_rad), ("--u-limit", self.u_limit_V), ("--kp", self.kp),
                        ("--kd", self.kd), ("--lambda", self.lambda_), ("--ts", self.ts)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a finite number > 0 (got {v!r})")


@dataclass(frozen=True)
class Plan:
    """A designed experiment: per control step the PD's set-point r (rad) and the added voltage u_exc (V)."""

    t: np.ndarray
    r: np.ndarray
    u_exc: np.ndarray
    settings: ExperimentSettings
    band_hz: tuple[float, float]
    amplitude_V: float
    predicted_theta_peak_rad: float
    predicted_u_peak_V: float
    design_plant: PlantParams

    def describe(self) -> dict:
        """The controller settings and design numbers, JSON-able (beside the plan's CSV)."""
        return {
            "controller": {"kind": "pd-hold + excitation", "kp_V_per_rad": self.settings.kp,
                           "kd_V_s_per_rad": self.settings.kd, "ts_s": self.settings.ts,
                           "law": "u = kp e_k + kd (e_k - e_{k-1})/ts + u_cmd_k, e = r - theta"},
            "filter": {"kind": "cbf", "theta_max_rad": self.settings.theta_max_rad,
                       "lambda": self.settings.lambda_, "u_min_V": -self.settings.u_limit_V,
                       "u_max_V": self.settings.u_limit_V},
            "settings": asdict(self.settings),
            "design_plant": asdict(self.design_plant),
            "band_hz": list(self.band_hz), "amplitude_V": self.amplitude_V,
            "predicted_theta_peak_rad": self.predicted_theta_peak_rad,
            "predicted_u_peak_V": self.predicted_u_peak_V,
        }


def _broadband(kind: str, n: int, ts: float, f_lo: float, f_hi: float, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) * ts
    if kind == "multisine":
        length = n * ts
        ks = np.arange(max(1, math.ceil(f_lo * length)), math.floor(f_hi * length) + 1)
        phases = -np.pi * ks * (ks - 1) / len(ks)  # Schroeder phases
        x = np.sum(np.cos(2 * np.pi * np.outer(t, ks) / length + phases), axis=1)
    elif kind == "chirp":
        length = n * ts  # logarithmic sweep f_lo -> f_hi
        beta = math.log(f_hi / f_lo) / length
        x = np.sin(2 * np.pi * f_lo * (np.exp(beta * t) - 1) / beta)
    else:  # PRBS held for a whole number of samples so its spectrum is flat up to about f_hi
        hold = max(1, int(round(1 / (2 * f_hi * ts))))
        bits = rng.integers(0, 2, size=n // hold + 1) * 2 - 1
        x = np.repeat(bits, hold)[:n].astype(float)
    return x / np.max(np.abs(x))


def _closed_loop_peaks(plant: PlantParams, kp: float, kd: float, ts: float, r: np.ndarray,
                       u_exc: np.ndarray) -> tuple[float, float]:
    """Peak |theta| and |u| of the design model under the PD + excitation (no filter), exact ZOH."""
    d = discretize_zoh(continuous_model(plant), ts)
    x = np.zeros(2)
    e_prev, th_peak, u_peak = 0.0, 0.0, 0.0
    for k in range(r.size):
        e = r[k] - x[0]
        u = kp * e + kd * (e - e_prev) / ts + u_exc[k]
        e_prev = e
        th_peak, u_peak = max(th_peak, abs(x[0])), max(u_peak, abs(u))
        x = d.A @ x + d.B[:, 0] * u
    return th_peak, u_peak


def design_experiment(plant: PlantParams, settings: ExperimentSettings | None = None) -> Plan:
    """Design the three-phase plan for a servo whose linear model is ``plant`` (see the module docstring)."""
    s = settings or ExperimentSettings()
    rng = np.random.default_rng(s.seed)
    n = int(round(s.duration_s / s.ts))
    n_bb, n_dw = int(n * BROADBAND_FRACTION), int(n * DWELL_FRACTION)
    n_st = n - n_bb - n_dw
    corner_hz = 1 / (2 * math.pi * plant.tau)
    f_hi = min(BAND_FACTOR * corner_hz, 0.25 / s.ts)
    f_lo = 2 / (n_bb * s.ts)
    shape = _broadband(s.excitation, n_bb, s.ts, f_lo, f_hi, rng)
    # Dwell: triangles of theta at each speed, +-DWELL_ANGLE_FRACTION theta_max.
    amp = DWELL_ANGLE_FRACTION * s.theta_max_rad
    dwell = []
    per_speed = n_dw // len(DWELL_SPEEDS)
    for v in DWELL_SPEEDS:
        # Whole triangles (start and end at 0: no step in the set-point), as many as fit at this speed.
        span = min(amp, v * per_speed * s.ts / 4)
        period = 4 * span / v
        n_tri = int(round(period / s.ts)) * max(1, int(per_speed * s.ts // period))
        phase = (np.arange(n_tri) * s.ts / period) % 1.0
        tri = span * np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))
        dwell.append(np.concatenate([tri, np.zeros(per_speed - n_tri)]))
    r_dw = np.concatenate(dwell)
    r_dw = np.concatenate([r_dw, np.zeros(n_dw - r_dw.size)])
    steps_hold = max(1, int(round(STEP_HOLD_S / s.ts)))
    levels = np.tile([1.0, 0.0, -1.0, 0.0], n_st // (4 * steps_hold) + 1)
    step_shape = np.repeat(levels, steps_hold)[:n_st]
    r = np.concatenate([np.zeros(n_bb), r_dw, np.zeros(n_st)])
    unit = np.concatenate([shape, np.zeros(n_dw), step_shape])
    th_unit, u_unit = _closed_loop_peaks(plant, s.kp, s.kd, s.ts, np.zeros(n), unit)
    _, u_dwell = _closed_loop_peaks(plant, s.kp, s.kd, s.ts, r, np.zeros(n))
    room_u = SAFE_FRACTION * s.u_limit_V - u_dwell
    if room_u <= 0:
        raise ConfigError(f"the dwell alone needs {u_dwell:.3g} V, over {SAFE_FRACTION:g} x --u-limit; "
                          "lower --kp/--kd or raise --u-limit")
    amplitude = min(SAFE_FRACTION * s.theta_max_rad / th_unit, room_u / u_unit, s.u_limit_V)
    u_exc = amplitude * unit
    th_peak, u_peak = _closed_loop_peaks(plant, s.kp, s.kd, s.ts, r, u_exc)
    return Plan(np.arange(n) * s.ts, r, u_exc, s, (f_lo, f_hi), float(amplitude), th_peak, u_peak, plant)


class ExcitationController:
    """The plan's controller: PD on r - y (the paper's form, zero initial state) plus the planned voltage."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.reset()

    def reset(self) -> None:
        self._e_prev = 0.0

    def step(self, obs) -> float:
        s, k = self.plan.settings, min(obs.k, self.plan.r.size - 1)
        e = float(self.plan.r[k]) - obs.y
        u = s.kp * e + s.kd * (e - self._e_prev) / s.ts + float(self.plan.u_exc[k])
        self._e_prev = e
        return u


def write_plan(path: str | Path, plan: Plan) -> tuple[Path, Path]:
    """Write the plan as CSV (t, r, u_cmd) and its settings as JSON beside it (``PATH.json``), atomically."""
    path = Path(path)
    meta = path.with_suffix(".json")
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write("t,r,u_cmd\n")
        for row in zip(plan.t, plan.r, plan.u_exc, strict=True):
            f.write(",".join(f"{v:.9g}" for v in row) + "\n")
    with atomic_path(meta) as tmp, open(tmp, "w") as f:
        json.dump(plan.describe(), f, indent=2)
    return path, meta


def run_plan(plan: Plan, backend: str = "mujoco", model_path: str | None = None, effects: dict | None = None,
             seed: int = 0, physics_dt_s: float | None = None):
    """Run the plan in closed loop (PD + excitation, CBF filter) on a backend; return the trajectory."""
    from rcbf.builder import RunSpec, build
    from rcbf.core.config import CBFParams, Scenario

    s = plan.settings
    scen = Scenario(reference="sine", amplitude_rad=DWELL_ANGLE_FRACTION * s.theta_max_rad,
                    period_s=plan.t.size * s.ts, duration_s=plan.t.size * s.ts, ts=s.ts)
    cbf = CBFParams(lambda_=s.lambda_, theta_max_rad=s.theta_max_rad, u_min_V=-s.u_limit_V, u_max_V=s.u_limit_V)
    fields = dict(controller=ExcitationController(plan), filter="cbf", backend=backend, scenario=scen, cbf=cbf,
                  effects=dict(effects or {}), seed=seed, plant=plan.design_plant)
    options = {k: v for k, v in (("model_path", model_path), ("physics_dt_s", physics_dt_s)) if v is not None}
    return build(RunSpec(**fields).replace(**options)).simulate()


def measured_columns(traj, counts_per_rev: int | None, delay_samples: int = 0, true_angle: bool = False) -> dict:
    """A trajectory as measured-run columns: t, u (applied), and counts (encoder) or theta (measured y).

    ``delay_samples``: u is the command, which reached the motor that many samples later (u[k] = traj.u[k + d];
    the last d samples, whose command is unknown, are left out). ``true_angle``: theta is the noise-free load
    angle instead of the measured y (no counts).
    """
    m = len(traj.t) - delay_samples
    out = {"t": np.asarray(traj.t)[:m], "u": np.asarray(traj.u)[delay_samples:delay_samples + m]}
    angle = np.asarray(traj.theta if true_angle else traj.y)[:m]
    if counts_per_rev and not true_angle:
        out["counts"] = np.rint(angle / (2 * math.pi / counts_per_rev)).astype(np.int64)
    else:
        out["theta"] = angle
    return out


__all__ = ["EXCITATIONS", "ExcitationController", "ExperimentSettings", "Plan", "design_experiment",
           "measured_columns", "run_plan", "write_plan"]
