"""The one closed-loop simulation: sensor, controller, safety filter, actuator and plant, joined step by step."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from rcbf.core.config import describe
from rcbf.core.protocols import (
    STATUS_INFEASIBLE,
    STATUS_NONE,
    Backend,
    Controller,
    FilterResult,
    Measurement,
    Observation,
    SafetyFilter,
    UnstableError,
)
from rcbf.core.trajectory import ARRAY_FIELDS, Trajectory


class Sensor:
    """Turns the true state into what the controller measures: (y, omega). Ideal: the true state.

    Sensor effects (encoder, noise, velocity estimates) are subclasses, composed in order by :class:`Sensors`.
    """

    def reset(self) -> None:
        pass

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        """Map the (y, omega) of the previous stage (the true state for the first) to this stage's output."""
        return y, omega

    def record_input(self, voltage_V: float) -> None:
        """The voltage the plant received this step (for observers)."""


class Sensors(Sensor):
    """A chain of sensor stages applied in order (e.g. encoder, then noise, then a velocity estimate)."""

    def __init__(self, stages: Sequence[Sensor]) -> None:
        self.stages = tuple(stages)

    def reset(self) -> None:
        for s in self.stages:
            s.reset()

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        for s in self.stages:
            y, omega = s.measure(m, y, omega, k)
        return y, omega

    def record_input(self, voltage_V: float) -> None:
        for s in self.stages:
            s.record_input(voltage_V)


class Actuator:
    """Turns the filtered command into the voltage the plant receives. Ideal: unchanged.

    Actuator effects (delay, amplifier saturation) are subclasses, composed in order by :class:`Actuators`.
    """

    def reset(self) -> None:
        pass

    def apply(self, u: float) -> float:
        return u


class Actuators(Actuator):
    """A chain of actuator stages applied in order (e.g. a delay, then the amplifier's saturation)."""

    def __init__(self, stages: Sequence[Actuator]) -> None:
        self.stages = tuple(stages)

    def reset(self) -> None:
        for s in self.stages:
            s.reset()

    def apply(self, u: float) -> float:
        for s in self.stages:
            u = s.apply(u)
        return u

    def find(self, kind: type) -> Actuator | None:
        """The first stage of type ``kind`` (e.g. the delay, for a filter that predicts through it)."""
        return next((s for s in self.stages if isinstance(s, kind)), None)


class RunError(RuntimeError):
    """User code failed during a run (a controller's or filter's exception, or a step that returned no number).

    Attributes
    ----------
    trajectory : the steps computed before the failure.
    step : the control step at which it happened.
    part : ``"controller"`` or ``"filter"``: whose code failed.
    """

    def __init__(self, message: str, trajectory: Trajectory, step: int, part: str = "controller") -> None:
        super().__init__(message)
        self.trajectory = trajectory
        self.step = step
        self.part = part


ProgressFn = Callable[[int, int], None]
ChunkFn = Callable[[dict[str, np.ndarray]], None]
# Per-step values are kept in lists (cheaper than numpy element writes) and become arrays every this many steps,
# so a long run holds about 200 bytes a step instead of 700 (and its trace can be written as it goes).
CHUNK_STEPS = 65536

# A run whose shaft angle passes this (or goes non-finite) has diverged: it stops there, keeps the steps
# computed, and says so in Trajectory.stop_reason (a diverging RC would otherwise overflow to inf and NaN).
DIVERGED_RAD = 1e3
_NUMBER_TYPES = (int, float, np.floating, np.integer)
_ROW_NAMES = ("y", "omega_meas", "e", "u_nom", "u", "theta", "omega", "u_lower", "u_upper", "qp_time_s",
              "theta_hold_min", "theta_hold_max", "omega_hold_min", "omega_hold_max")


def _as_volts(value: object) -> float:
    """A step's return value as a float, or a ValueError saying what came back."""
    if isinstance(value, _NUMBER_TYPES) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, np.ndarray) and value.size == 1 and np.issubdtype(value.dtype, np.number):
        return float(value.reshape(()))
    raise ValueError(f"step returned {type(value).__name__} {value!r:.60}, not a number of volts")


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _as_result(value: object) -> FilterResult:
    """A filter's return value as a FilterResult: a FilterResult-like tuple, or a number (the applied volts)."""
    if isinstance(value, tuple):
        return FilterResult(*value)
    return FilterResult(_as_volts(value))


def run(
    backend: Backend,
    controller: Controller,
    safety: SafetyFilter | None,
    r: np.ndarray,
    d: np.ndarray,
    *,
    theta_max_rad: float,
    omega_max_rad_s: float = math.inf,
    amplitude_rad: float | None = None,
    period_s: float | None = None,
    injection: str = "input",
    sensor: Sensor | None = None,
    actuator: Actuator | None = None,
    progress: ProgressFn | None = None,
    meta: dict | None = None,
    on_chunk: ChunkFn | None = None,
) -> Trajectory:
    """Simulate len(r) control steps and return the trajectory.

    Each step k: the sensor reads the plant, the controller gets ``Observation(k, t, r, y, omega, e)`` and
    returns u_nom, the filter (if any) returns the applied command, the actuator turns it into the plant's
    voltage u, and the plant holds u (+ the input disturbance) for one control period.

    Parameters
    ----------
    backend : the plant, reset here to rest at theta = 0.
    controller : reset here (if it has ``reset``).
    safety : the safety filter, or None.
    r : reference at t_k = k Ts, rad, shape (n,).
    d : disturbance at t_k, shape (n,): V added to the plant input (``injection="input"``, held with the
        control for the step) or rad added to the measured angle (``injection="output"``).
    theta_max_rad, omega_max_rad_s : the safe set the trajectory is judged against.
    amplitude_rad, period_s : the reference's amplitude and period, kept in the trajectory for its metrics.
    sensor, actuator : measurement and actuation effects (ideal when None).
    progress : called as progress(k, n) every 1 % of the run.
    meta : run description stored in the trajectory.
    on_chunk : called with the trajectory's arrays (by name, ARRAY_FIELDS) of every CHUNK_STEPS steps as they
        complete, and of the last steps at the end, e.g. to write the trace while the run goes on.

    The run stops early, keeping the steps computed, when the shaft diverges, when the backend raises
    :class:`UnstableError`, or on KeyboardInterrupt (``Trajectory.stop_reason`` says which).

    Raises
    ------
    RunError
        When the controller or the filter raises, or a step returns something that is not a number; it carries
        the steps computed so far.
    """
    n = int(r.shape[0])
    ts = backend.ts
    sensor = sensor or Sensor()
    actuator = actuator or Actuator()
    # Per-step values go to plain lists (cheaper than numpy element writes) and become arrays at the end.
    rows: dict[str, list] = {name: [] for name in _ROW_NAMES}
    y_l, ym_l, e_l, un_l, u_l = rows["y"], rows["omega_meas"], rows["e"], rows["u_nom"], rows["u"]
    th_l, om_l = rows["theta"], rows["omega"]
    lo_l, hi_l, qt_l = rows["u_lower"], rows["u_upper"], rows["qp_time_s"]
    tmin_l, tmax_l = rows["theta_hold_min"], rows["theta_hold_max"]
    wmin_l, wmax_l = rows["omega_hold_min"], rows["omega_hold_max"]
    au_l: list[bool] = []
    al_l: list[bool] = []
    st_l: list[int] = []
    signal_names = tuple(getattr(controller, "signals", ()))
    sig_l: dict[str, list] = {name: [] for name in signal_names}
    after_filter = getattr(controller, "after_filter", None)
    r_list, d_list = r.tolist(), d.tolist()
    out_inject = injection == "output"
    every = max(1, n // 100)
    inf = math.inf
    stop_reason = ""
    failure: tuple[str, str, int] | None = None

    chunks: list[dict] = []
    flushed = 0

    def flush(upto: int) -> None:
        """Move the steps flushed..upto out of the lists into one chunk of arrays (and hand it to on_chunk)."""
        nonlocal flushed
        m = upto - flushed
        if m <= 0 and chunks:
            return
        cols = {name: np.asarray(rows[name][:m], dtype=float) for name in _ROW_NAMES}
        status = np.asarray(st_l[:m], dtype=np.int8)
        sigs = {name: np.asarray(values[:m], dtype=float) for name, values in sig_l.items()}
        theta = cols["theta"]
        chunk = {
            **cols,
            "t": np.arange(flushed, upto) * ts,
            "r": np.asarray(r[flushed:upto], dtype=float),
            "d": np.asarray(d[flushed:upto], dtype=float),
            "u_rc": sigs["u_rc"] if "u_rc" in sigs else np.zeros(m),
            "h_upper": theta_max_rad - theta,
            "h_lower": theta + theta_max_rad,
            "active_upper": np.asarray(au_l[:m], dtype=bool),
            "active_lower": np.asarray(al_l[:m], dtype=bool),
            "qp_status": status,
            "qp_infeasible": status == STATUS_INFEASIBLE,
        }
        for lst in (*rows.values(), au_l, al_l, st_l, *sig_l.values()):
            del lst[:m]
        chunk["signals"] = sigs
        chunks.append(chunk)
        flushed = upto  # the steps are safe in the chunk before anyone else sees them
        if on_chunk is not None and m > 0:
            on_chunk({name: chunk[name] for name in ARRAY_FIELDS})

    next_flush = CHUNK_STEPS
    meas = backend.reset()
    for part in (controller, safety):
        reset = getattr(part, "reset", None)
        if reset is not None:
            reset()
    sensor.reset()
    actuator.reset()
    # The ideal sensor and actuator change nothing: skip their calls (three per step) when they are the ones.
    measure = None if type(sensor) is Sensor else sensor.measure
    record_input = None if type(sensor) is Sensor else sensor.record_input
    apply = None if type(actuator) is Actuator else actuator.apply
    step_controller, step_backend = controller.step, backend.step
    filter_ = safety.filter if safety is not None else None
    # Bound appends: about 20 a step, each an attribute lookup saved.
    y_a, ym_a, e_a, un_a, u_a = y_l.append, ym_l.append, e_l.append, un_l.append, u_l.append
    th_a, om_a, lo_a, hi_a, qt_a = th_l.append, om_l.append, lo_l.append, hi_l.append, qt_l.append
    au_a, al_a, st_a = au_l.append, al_l.append, st_l.append
    tmin_a, tmax_a, wmin_a, wmax_a = tmin_l.append, tmax_l.append, wmin_l.append, wmax_l.append
    sig_a = [(sig_l[name].append, name) for name in signal_names]
    theta_k, omega_k = meas.theta_rad, meas.omega_rad_s
    done = 0
    k = 0
    try:
        for k in range(n):
            if measure is None:
                y, omega_meas = theta_k, omega_k
            else:
                y, omega_meas = measure(meas, theta_k, omega_k, k)
            dk = d_list[k]
            if out_inject:
                y += dk
            rk = r_list[k]
            e = rk - y
            obs = Observation(k, k * ts, rk, y, omega_meas, e)
            part = "controller"
            try:
                u_nom = step_controller(obs)
                if type(u_nom) is not float:
                    u_nom = _as_volts(u_nom)
                if filter_ is not None:
                    part = "filter"
                    res = filter_(u_nom, obs)
                    if type(res) is not FilterResult:
                        res = _as_result(res)
                    u_cmd = res.u
                    lo_a(res.u_lower)
                    hi_a(res.u_upper)
                    au_a(res.active_upper)
                    al_a(res.active_lower)
                    st_a(res.status)
                    qt_a(res.qp_time_s)
                else:
                    u_cmd = u_nom
                    res = None
                    lo_a(-inf)
                    hi_a(inf)
                    au_a(False)
                    al_a(False)
                    st_a(STATUS_NONE)
                    qt_a(0.0)
                if after_filter is not None:
                    part = "controller"
                    after_filter(res if res is not None else FilterResult(u_nom, status=STATUS_NONE))
            except Exception as ex:
                failure = (part, describe(ex), k)
                break
            u = u_cmd if apply is None else apply(u_cmd)
            if record_input is not None:
                record_input(u)
            y_a(y)
            ym_a(omega_meas)
            e_a(e)
            un_a(u_nom)
            u_a(u)
            th_a(theta_k)
            om_a(omega_k)
            for append, name in sig_a:
                append(getattr(controller, name))
            try:
                meas = step_backend(u + (0.0 if out_inject else dk))
            except UnstableError as ex:
                stop_reason = f"unstable: {ex}"
                break
            theta_k, omega_k, t_lo, t_hi, w_lo, w_hi = meas
            tmin_a(t_lo)
            tmax_a(t_hi)
            wmin_a(w_lo)
            wmax_a(w_hi)
            done = k + 1
            if not abs(theta_k) < DIVERGED_RAD:
                stop_reason = "diverged"
                break
            if done == next_flush:
                flush(done)
                next_flush += CHUNK_STEPS
            if progress is not None and done % every == 0:
                progress(done, n)
    except KeyboardInterrupt:
        stop_reason = "interrupted"
    if failure is not None:
        stop_reason = "error"
    # A step interrupted half-way may have appended to some lists only: keep the `done` complete rows.
    flush(done)
    signals = {name: _concat([c["signals"][name] for c in chunks]) for name in signal_names}
    fields_ = {}
    for name in ARRAY_FIELDS:  # field by field, dropping the chunks' copies: peak memory about one trajectory
        fields_[name] = _concat([c.pop(name) for c in chunks])
    traj = Trajectory(
        **fields_,
        signals=signals,
        ts=ts,
        theta_max_rad=float(theta_max_rad),
        omega_max_rad_s=float(omega_max_rad_s),
        amplitude_rad=float(amplitude_rad) if amplitude_rad is not None else float(np.max(np.abs(r), initial=0.0)),
        period_s=period_s,
        n_planned=n,
        stop_reason=stop_reason,
        meta=dict(meta or {}),
    )
    if failure is not None:
        part, message, step = failure
        raise RunError(f"at step {step} (t = {step * ts:g} s): {message}", traj, step, part)
    return traj
