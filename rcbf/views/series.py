"""What a recording logs per run: the scalar series, their legends, colours and widths, decimation, columnar logging.

The series of :data:`SERIES`, :data:`DERIVED`, :data:`LIMITS` and :data:`PERIOD_SERIES` and the controller's
signals under :data:`USER_ROOT`, each with its legend (and for most, its colour) as a static ``rr.SeriesLines``;
:func:`_log_series` sends them in a few Arrow record batches. How a recording is written and laid out:
:mod:`rcbf.views.recording`, :mod:`rcbf.views.blueprint`.

Adding your own series
----------------------
Two ways, both shown in the viewer beside the built-in ones:

- **As a controller signal.** Give the controller a ``signals`` tuple of attribute names (floats); the loop
  reads each attribute at every control step into ``Trajectory.signals[name]``, and the recording logs it at
  ``{prefix}/user/{name}`` (legend ``"{run}: {name}"``), one sample per control step, shown in the
  "Controller signals" detail tab. Your own barrier, for instance::

      class MyController:
          signals = ("my_barrier",)

          def step(self, obs):
              self.my_barrier = 0.9 - obs.y**2  # h(x), safe while >= 0
              return 2.0 * obs.e

      traj = rcbf.simulate(controller=MyController)  # or: rcbf run --controller mine.py:MyController --rerun r.rrd
      save_recording("run.rrd", [("/mine", traj)])    # /mine/user/my_barrier

  A name outside ``[A-Za-z0-9_-]`` is made an entity name with ``_`` in place of the other characters (the
  legend keeps it as written). A signal equal to the Trajectory column of the same name (the paper's RC
  exposes ``u_rc``, which is also ``/signals/u_rc``) is not logged twice.
- **Logged by hand.** :func:`~rcbf.views.recording.open_recording` yields ``add`` (a
  :class:`~rcbf.views.recording.RunRecorder`); ``add.rec`` is the file's ``rerun.RecordingStream``, open until the
  block ends, so anything can be logged beside the runs::

      with open_recording("run.rrd", ["/mine"]) as add:
          add("/mine", traj)
          add.rec.send_columns("/mine/user/energy", indexes=[rr.TimeColumn("sim_time", duration=traj.t)],
                               columns=rr.Scalars.columns(scalars=0.5 * traj.omega**2))

  Whatever is logged under ``{prefix}/user`` appears in the "Controller signals" view too.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import rerun as rr

from rcbf.core.metrics import hold_excess, per_period
from rcbf.core.trajectory import Trajectory
from rcbf.views.servo3d import TIMELINE

# (entity path below the prefix, Trajectory field, legend label, unit).
SERIES: tuple[tuple[str, str, str, str], ...] = (
    ("/signals/reference", "r", "reference r", "rad"),
    ("/signals/output", "y", "output y (measured angle)", "rad"),
    ("/signals/error", "e", "tracking error e = r - y", "rad"),
    ("/signals/u_nom", "u_nom", "nominal voltage u_nom", "V"),
    ("/signals/u", "u", "applied voltage u", "V"),
    ("/signals/disturbance", "d", "disturbance d", "V"),
    ("/signals/u_rc", "u_rc", "RC correction u_rc", "rad"),
    ("/signals/theta", "theta", "true angle theta", "rad"),
    # The extremes of the true angle over the hold [t_k, t_k + Ts) that starts at each sample: where the shaft
    # went between samples. One legend for both, so the viewer shows them as one entry.
    ("/signals/theta_hold_min", "theta_hold_min", "true angle, min/max over the hold", "rad"),
    ("/signals/theta_hold_max", "theta_hold_max", "true angle, min/max over the hold", "rad"),
    ("/cbf/h_upper", "h_upper", "barrier h_upper = theta_max - theta", "rad"),
    ("/cbf/h_lower", "h_lower", "barrier h_lower = theta + theta_max", "rad"),
    ("/cbf/u_lower", "u_lower", "CBF lower bound on u", "V"),
    ("/cbf/u_upper", "u_upper", "CBF upper bound on u", "V"),
    ("/cbf/active_upper", "active_upper", "upper bound active", "0/1"),
    ("/cbf/active_lower", "active_lower", "lower bound active", "0/1"),
    ("/cbf/qp_status", "qp_status", "QP status", ""),  # 0 solved, 1 fallback, 2 infeasible, -1 no filter
    ("/cbf/qp_infeasible", "qp_infeasible", "QP infeasible", "0/1"),
    ("/cbf/qp_time_s", "qp_time_s", "QP solve time", "s"),
)
# Series drawn as steps rather than interpolated lines (discrete values).
_STEP_SERIES = {"active_upper", "active_lower", "qp_status", "qp_infeasible"}
# Series whose samples may be +-inf (no CBF, or an unbounded side): only finite samples are logged.
_FINITE_ONLY = {"u_lower", "u_upper"}
# Series computed from the arrays, one sample per control step: (entity, key, legend, unit). ``correction`` is
# u - u_nom (where the safety filter changed the command); ``violation`` is max(|theta(t)| - theta_max, 0) over
# the hold that starts at the sample, between samples included (rcbf.core.metrics.hold_excess), 0 while safe.
DERIVED: tuple[tuple[str, str, str, str], ...] = (
    ("/cbf/correction", "correction", "CBF correction u - u_nom", "V"),
    ("/cbf/violation", "violation", "violation max(|theta(t)| - theta_max, 0)", "rad"),
)
# The safe set's limits +theta_max and -theta_max, drawn beside theta: two samples each (the run's first and last
# instants), one legend for both; not logged when theta_max is infinite.
LIMITS: tuple[tuple[str, str, float], ...] = (
    ("/cbf/limit_upper", "limit_upper", 1.0),
    ("/cbf/limit_lower", "limit_lower", -1.0),
)
LIMITS_LEGEND = ("limits ±theta_max", "rad")
# One sample per complete reference period, at its end (rcbf.core.metrics.per_period): (entity, key, legend, unit).
PERIOD_SERIES: tuple[tuple[str, str, str, str], ...] = (
    ("/periods/max_abs_error", "max_abs_error", "max |e| in the period", "rad"),
    ("/periods/rms_error", "rms_error", "RMS e in the period", "rad"),
    ("/periods/max_abs_u_rc", "max_abs_u_rc", "max |u_rc| in the period", "rad"),
    ("/periods/max_violation", "max_violation", "max (|theta| - theta_max) in the period", "rad"),
)
# The controller's own signals (Trajectory.signals): {prefix}{USER_ROOT}/{name}.
USER_ROOT = "/user"

# Colours (RGB) of the series in a run's main views (angle, zoomed error, voltages), by key: the Okabe-Ito palette,
# distinct for colour-blind readers and readable on the viewer's dark background. Within one view no two series
# share a colour, except the pairs that share a legend (theta's hold min/max, the two limits). The series that the
# "All runs" tab overlays (_RUN_COLORED) take their run's colour, RUN_COLORS[i] for the i-th run of a recording,
# which no other series of their views uses. Every other series (the detail tabs, the controller signals) keeps
# Rerun's own colour, one per entity, so that runs overlaid there differ too.
ORANGE, SKY, GREEN, YELLOW = (230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66)
BLUE, VERMILLION, PURPLE, GREY = (0, 114, 178), (213, 94, 0), (204, 121, 167), (170, 170, 170)
COLORS: dict[str, tuple[int, ...]] = {
    "r": GREY,
    "theta": YELLOW,
    "theta_hold_min": ORANGE,
    "theta_hold_max": ORANGE,
    "limit_upper": VERMILLION,
    "limit_lower": VERMILLION,
    "u_nom": ORANGE,
    "u": SKY,
    "u_lower": GREEN,
    "u_upper": PURPLE,
}
RUN_COLORS: tuple[tuple[int, int, int], ...] = (
    SKY, GREEN, PURPLE, BLUE, (170, 220, 245), (130, 215, 185), (235, 185, 215), (110, 170, 225)
)
_RUN_COLORED = {"y", "e", "violation", "max_abs_error"}
# Line widths in points where not Rerun's default. Rerun draws a view's series in the order of their entity paths,
# so in the angle view the output comes first and the hold extremes last; where they coincide (y = theta without
# sensor effects, the hold extremes within a few mrad of theta) the output shows as a wide halo around theta,
# with the hold extremes as thin lines on top.
WIDTHS: dict[str, float] = {"y": 4.0, "r": 1.5, "theta": 2.5, "theta_hold_min": 1.0, "theta_hold_max": 1.0}

# With ``max_samples``, how a window of ``stride`` control steps becomes one sample (at the window's first
# instant): the extremes stay extremes over the longer hold, a flag is set if it was set at any step of the
# window, the correction keeps its largest change; every other series keeps the window's first sample. Then the
# samples inside a stretch of equal values are dropped (the plot is the same: a flat line either way).
_AGGREGATE = {
    "theta_hold_min": "min",
    "theta_hold_max": "max",
    "violation": "max",
    "active_upper": "max",
    "active_lower": "max",
    "qp_status": "max",
    "qp_infeasible": "max",
    "qp_time_s": "max",
    "correction": "absmax",
}


def _norm_prefix(prefix: str) -> str:
    """'' -> '', 'pd' -> '/pd', '/mujoco/rc/' -> '/mujoco/rc'."""
    prefix = prefix.strip("/")
    return f"/{prefix}" if prefix else ""


def _label(prefix: str, traj: Trajectory) -> str:
    """A run's name in the legends: its prefix, else ``meta["label"]``, else the controller and its filter."""
    if prefix.strip("/") or traj.meta.get("label"):
        return prefix.strip("/") or str(traj.meta["label"])
    controller, safety = traj.meta.get("controller"), traj.meta.get("filter")
    if not controller:
        return "run"
    return f"{controller}-{safety}" if safety and safety != "none" else str(controller)


def _legend(label: str, legend: str, unit: str) -> str:
    """The name a series shows in the legend: ``"{run}: {legend} [{unit}]"``."""
    return f"{label}: {legend}" + (f" [{unit}]" if unit else "")


def _data_field(entity: str, descriptor: rr.ComponentDescriptor, arrow_type: pa.DataType) -> pa.Field:
    """An Arrow field that Rerun reads as ``descriptor``'s component of ``entity`` (its ``rerun:*`` metadata)."""
    return pa.field(
        f"{entity}:{descriptor.component}",
        arrow_type,
        metadata={
            "rerun:kind": "data",
            "rerun:entity_path": entity,
            "rerun:archetype": descriptor.archetype,
            "rerun:component": descriptor.component,
            "rerun:component_type": descriptor.component_type,
        },
    )


def user_entity_names(names: Sequence[str]) -> dict[str, str]:
    """Entity name below ``/user`` of each controller signal: ``[A-Za-z0-9_-]`` kept, the rest ``_``, made unique."""
    out: dict[str, str] = {}
    for name in names:
        base = re.sub(r"[^A-Za-z0-9_\-]", "_", name) or "signal"
        entity, i = base, 2
        while entity in out.values():
            entity, i = f"{base}_{i}", i + 1
        out[name] = entity
    return out


def user_signals(traj: Trajectory) -> dict[str, np.ndarray]:
    """The controller signals a recording logs under ``/user``, by name (see the module docstring).

    A signal equal to the Trajectory column of the same name (the paper's RC's ``u_rc``) is left out: that column
    is logged already.

    Raises
    ------
    ValueError
        If a signal does not have one value per control step.
    """
    arrays = traj.arrays()
    out = {}
    for name, values in traj.signals.items():
        values = np.asarray(values, dtype=float)
        if values.shape != (traj.n_steps,):
            raise ValueError(f"controller signal {name!r} has shape {values.shape}, not ({traj.n_steps},)")
        if name in arrays and np.array_equal(values, np.asarray(arrays[name], dtype=float), equal_nan=True):
            continue
        out[name] = values
    return out


def _stride(n: int, max_samples: int | None) -> int:
    """Control steps per logged sample: 1, or the least that keeps ``n`` steps within ``max_samples``."""
    if max_samples is None:
        return 1
    if max_samples < 1:
        raise ValueError(f"max_samples must be >= 1 (got {max_samples})")
    return max(1, math.ceil(n / max_samples))


def _decimate(values: np.ndarray, stride: int, how: str = "first") -> np.ndarray:
    """One value per window of ``stride`` steps (the last window may be shorter), as :data:`_AGGREGATE` says."""
    if stride == 1 or values.size == 0:
        return values
    starts = np.arange(0, values.size, stride)
    if how == "first":
        return values[starts]
    if how == "min":
        return np.minimum.reduceat(values, starts)
    if how == "max":
        return np.maximum.reduceat(values, starts)
    if how == "absmax":  # the signed value of largest magnitude in each window
        padded = np.zeros(starts.size * stride)
        padded[: values.size] = values
        rows = padded.reshape(starts.size, stride)
        return rows[np.arange(starts.size), np.argmax(np.abs(rows), axis=1)]
    raise ValueError(f"unknown aggregation {how!r}")


@dataclass(frozen=True)
class _Series:
    """One scalar series of a run, ready to log."""

    entity: str
    times: np.ndarray  # s
    values: np.ndarray
    styles: tuple[rr.AsComponents, ...]
    name: str  # its legend


def _thin(times: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Without the samples inside runs of equal values (the first and last of each run stay): the same plot."""
    if values.size <= 2:
        return times, values
    same = values[1:] == values[:-1]
    keep = ~(np.r_[False, same] & np.r_[same, False])
    return times[keep], values[keep]


def _series(
    traj: Trajectory, prefix: str, label: str, max_samples: int | None = None, run_index: int = 0
) -> list[_Series]:
    """Every scalar series of a run; none for an empty run.

    With ``max_samples`` the per-step series are decimated to at most that many samples and thinned (see
    :data:`_AGGREGATE`); the period series are not. ``run_index`` picks the colour of :data:`_RUN_COLORED`.
    """
    n = traj.n_steps
    if n == 0:
        return []
    stride = _stride(n, max_samples)
    t = np.asarray(traj.t, dtype=float)
    t_s = _decimate(t, stride)

    def style(key: str, legend: str, unit: str, step: bool = False, points: bool = False) -> tuple:
        name = _legend(label, legend, unit)
        rgb = RUN_COLORS[run_index % len(RUN_COLORS)] if key in _RUN_COLORED else COLORS.get(key)
        colors = None if rgb is None else [rgb]
        lines = rr.SeriesLines(
            names=name, colors=colors, widths=WIDTHS.get(key), interpolation_mode="StepAfter" if step else None
        )
        styles = (lines, rr.SeriesPoints(names=name, colors=colors, marker_sizes=4.0)) if points else (lines,)
        return styles, name

    out = []

    def add(entity: str, times: np.ndarray, values: np.ndarray, styles_name: tuple, thin: bool = True) -> None:
        if stride > 1 and thin:
            times, values = _thin(times, values)
        out.append(_Series(f"{prefix}{entity}", times, values, *styles_name))

    arrays = traj.arrays()
    for sub, key, legend, unit in SERIES:
        values = _decimate(np.asarray(arrays[key], dtype=float), stride, _AGGREGATE.get(key, "first"))
        keep = np.isfinite(values) if key in _FINITE_ONLY else slice(None)
        if values[keep].size:
            add(sub, t_s[keep], values[keep], style(key, legend, unit, step=key in _STEP_SERIES))
    derived = {
        "correction": np.asarray(traj.u, dtype=float) - np.asarray(traj.u_nom, dtype=float),
        "violation": np.maximum(hold_excess(traj), 0.0),
    }
    for sub, key, legend, unit in DERIVED:
        add(sub, t_s, _decimate(derived[key], stride, _AGGREGATE.get(key, "first")), style(key, legend, unit))
    theta_max = float(traj.theta_max_rad)
    if math.isfinite(theta_max):
        ends = t[[0, -1]]
        for sub, key, sign in LIMITS:
            add(sub, ends, np.full(2, sign * theta_max), style(key, *LIMITS_LEGEND))
    signals = user_signals(traj)
    for name, entity in user_entity_names(list(signals)).items():
        add(f"{USER_ROOT}/{entity}", t_s, _decimate(signals[name], stride), style("", name, ""))
    t_end, per = per_period(traj)
    if t_end.size:
        for sub, key, legend, unit in PERIOD_SERIES:
            add(sub, t_end, per[key], style(key, legend, unit, points=True), thin=False)
    return out


def _log_series(
    rec: rr.RecordingStream,
    traj: Trajectory,
    prefix: str,
    label: str,
    max_samples: int | None = None,
    run_index: int = 0,
) -> None:
    """Every series of ``traj`` as ``Scalars`` on ``sim_time``, and their legends and colours as static styles.

    Series that share their sample times go in one Arrow record batch (Rerun splits it into one chunk per
    entity), and all styles in one static batch: a few calls instead of two per series.
    """
    series = _series(traj, prefix, label, max_samples, run_index)
    if not series:
        return
    by_time: dict[bytes, tuple[np.ndarray, list[_Series]]] = {}
    for s in series:
        by_time.setdefault(s.times.tobytes(), (s.times, []))[1].append(s)
    scalar = rr.Scalars.descriptor_scalars()
    index = pa.field(TIMELINE, pa.duration("ns"), metadata={"rerun:kind": "index", "rerun:index_name": TIMELINE})
    for times, group in by_time.values():
        fields = [index] + [_data_field(s.entity, scalar, pa.float64()) for s in group]
        columns = [rr.TimeColumn(TIMELINE, duration=times).as_arrow_array()]  # Rerun's own s -> ns conversion
        columns += [pa.array(s.values, pa.float64()) for s in group]
        rr.send_record_batch(pa.RecordBatch.from_arrays(columns, schema=pa.schema(fields)), recording=rec)
    fields, columns = [], []
    for s in series:  # one static row per entity: each component is a list of one batch
        for batch in (b for archetype in s.styles for b in archetype.as_component_batches()):
            values = batch.as_arrow_array()
            fields.append(_data_field(s.entity, batch.component_descriptor(), pa.list_(values.type)))
            columns.append(pa.ListArray.from_arrays(pa.array([0, len(values)], pa.int32()), values))
    rr.send_record_batch(pa.RecordBatch.from_arrays(columns, schema=pa.schema(fields)), recording=rec, index=None)
