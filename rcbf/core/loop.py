"""The one closed-loop simulation: sensor, controller, safety filter, actuator and plant, joined step by step."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rcbf.core.protocols import (
    STATUS_INFEASIBLE,
    STATUS_NONE,
    Backend,
    Controller,
    Measurement,
    SafetyFilter,
    UnstableError,
)
from rcbf.core.stepper import Actuator, Actuators, Sensor, Sensors, StepError, Stepper
from rcbf.core.trajectory import ARRAY_FIELDS, Trajectory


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
_ROW_NAMES = ("y", "omega_meas", "e", "u_nom", "u", "theta", "omega", "u_lower", "u_upper", "qp_time_s",
              "theta_hold_min", "theta_hold_max", "omega_hold_min", "omega_hold_max")


_UNKNOWN = Measurement(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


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
    stepper = Stepper(backend, controller, safety, sensor, actuator, injection=injection)
    # Per-step values go to plain lists (cheaper than numpy element writes) and move into arrays every
    # CHUNK_STEPS steps (flush below).
    rows: dict[str, list] = {name: [] for name in _ROW_NAMES}
    au_l: list[bool] = []
    al_l: list[bool] = []
    st_l: list[int] = []
    stop_reason = ""
    failure: StepError | None = None
    try:
        meas = stepper.reset()
    except StepError as ex:
        failure = ex
    signal_names = stepper.signal_names
    sig_l: dict[str, list] = {name: [] for name in signal_names}
    r_list, d_list = r.tolist(), d.tolist()
    every = max(1, n // 100)
    inf = math.inf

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
    observe, step = stepper.observe, stepper.step
    # Bound appends: about 20 a step, each an attribute lookup saved.
    y_a, ym_a, e_a, un_a, u_a = (rows[k].append for k in ("y", "omega_meas", "e", "u_nom", "u"))
    th_a, om_a, lo_a, hi_a, qt_a = (rows[k].append for k in ("theta", "omega", "u_lower", "u_upper", "qp_time_s"))
    tmin_a, tmax_a, wmin_a, wmax_a = (rows[k].append for k in ("theta_hold_min", "theta_hold_max",
                                                                "omega_hold_min", "omega_hold_max"))
    au_a, al_a, st_a = au_l.append, al_l.append, st_l.append
    sig_a = [sig_l[name].append for name in signal_names]
    done = 0
    try:
        for k in range(0 if failure is not None else n):
            dk = d_list[k]
            obs = observe(k, r_list[k], dk)
            theta_k, omega_k = meas.theta_rad, meas.omega_rad_s
            try:
                u_nom, res, u, sigs, meas = step(obs, dk)
            except StepError as ex:
                if ex.kind != "non-finite":
                    failure = ex
                    break
                stop_reason = f"non-finite: the {ex.part} {ex} at step {ex.step}"
                if ex.part != "plant":
                    break
                # The plant overflowed over this hold: its row is kept, NaN (counted outside the safe set).
                u_nom = u = math.nan
                res, sigs, meas = None, (math.nan,) * len(signal_names), _UNKNOWN
            except UnstableError as ex:
                stop_reason = f"unstable: {ex}"
                break
            if res is None:
                lo_a(-inf)
                hi_a(inf)
                au_a(False)
                al_a(False)
                st_a(STATUS_NONE)
                qt_a(0.0)
            else:
                lo_a(res.u_lower)
                hi_a(res.u_upper)
                au_a(res.active_upper)
                al_a(res.active_lower)
                st_a(res.status)
                qt_a(res.qp_time_s)
            y_a(obs.y)
            ym_a(obs.omega)
            e_a(obs.e)
            un_a(u_nom)
            u_a(u)
            th_a(theta_k)
            om_a(omega_k)
            for append, value in zip(sig_a, sigs, strict=True):
                append(value)
            theta_n, _, t_lo, t_hi, w_lo, w_hi = meas
            tmin_a(t_lo)
            tmax_a(t_hi)
            wmin_a(w_lo)
            wmax_a(w_hi)
            done = k + 1
            if stop_reason:
                break
            if not abs(theta_n) < DIVERGED_RAD:
                if math.isfinite(theta_n):
                    stop_reason = "diverged"
                else:
                    stop_reason = f"non-finite: the plant's state became {theta_n} rad over step {k}"
                break
            if not (-inf < t_lo <= t_hi < inf and -inf < w_lo <= w_hi < inf):
                stop_reason = f"non-finite: the plant's state became non-finite over step {k}"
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
        where = "before the first step" if traj.n_steps == 0 and str(failure).startswith(("reset()", "its signals")) \
            else f"at step {failure.step} (t = {failure.step * ts:g} s)"
        raise RunError(f"{where}: {failure}", traj, failure.step, failure.part)
    return traj


__all__ = ["CHUNK_STEPS", "DIVERGED_RAD", "Actuator", "Actuators", "RunError", "Sensor", "Sensors", "run"]
