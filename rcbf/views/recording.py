"""Trajectory to Rerun: columnar scalar series, a default blueprint, atomic .rrd files (3D servo: views.servo3d).

What a recording holds, on the ``sim_time`` timeline (s), below the run's prefix: the per-step arrays of
:data:`SERIES` (``/signals/...``, ``/cbf/...``, among them the extremes of the true angle between samples), the
per-step series of :data:`DERIVED` (the CBF's correction u - u_nom and the continuous-time violation), the
limits +-theta_max (:data:`LIMITS`), one sample per complete reference period (:data:`PERIOD_SERIES`), the
controller's own signals under ``/user`` and the servo in 3D (``/servo``). Every series carries its legend (and
for most, its colour) as a static ``rr.SeriesLines``; the default blueprint (:func:`default_blueprint`) lays them
out with the legends beside the data.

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
- **Logged by hand.** :func:`open_recording` yields ``add`` (a :class:`RunRecorder`); ``add.rec`` is the file's
  ``rerun.RecordingStream``, open until the block ends, so anything can be logged beside the runs::

      with open_recording("run.rrd", ["/mine"]) as add:
          add("/mine", traj)
          add.rec.send_columns("/mine/user/energy", indexes=[rr.TimeColumn("sim_time", duration=traj.t)],
                               columns=rr.Scalars.columns(scalars=0.5 * traj.omega**2))

  Whatever is logged under ``{prefix}/user`` appears in the "Controller signals" view too.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import re
import shutil
import sys
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from rcbf.core.metrics import hold_excess, per_period
from rcbf.core.trajectory import Trajectory
from rcbf.views.files import atomic_path
from rcbf.views.servo3d import DEFAULT_MODEL, TIMELINE, ServoScene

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
# Legend placement: every time-series view puts its legend in this corner of a margin to the right of the data
# (the time axis runs past the run's end), so no legend covers a curve.
LEGEND_CORNER = rrb.components.Corner2D.RightTop
# The legend's width in logical pixels is about this per character plus a fixed part (marker, padding), measured
# on the viewer's screenshots; the plots are taken to be this wide (a 1600-point window with the servo beside).
_LEGEND_PX_PER_CHAR, _LEGEND_PX_FIXED, _PLOT_WIDTH_PX = 6.0, 40.0, 900.0
# The zoomed error view spans +-this factor times max |e| over the run's second half (its steady state), or
# +-ERROR_ZOOM_DEFAULT_RAD before any run is known.
ERROR_ZOOM_FACTOR = 1.25
ERROR_ZOOM_DEFAULT_RAD = 0.02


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


def record_trajectory(
    rec: rr.RecordingStream,
    traj: Trajectory,
    prefix: str = "",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
    scene: ServoScene | None = None,
    max_samples: int | None = None,
    run_index: int = 0,
) -> None:
    """Log one run to ``rec`` under ``prefix``, on the ``sim_time`` timeline (s).

    Every per-step array of :data:`SERIES` is logged as ``rr.Scalars``, whole series at once (columnar),
    one sample per control step, at ``{prefix}{path}``, with its legend, unit and colour as a static
    ``rr.SeriesLines``. The CBF bounds ``u_lower``/``u_upper`` are logged only at the steps where they are
    finite (an infinite bound means "no constraint" and would flatten the plot); an all-infinite bound (no
    CBF) is not logged at all. Booleans are logged as 0.0/1.0. Also logged: :data:`DERIVED` (u - u_nom and the
    violation over each hold, per step), :data:`LIMITS` (+-theta_max, at the first and last instants),
    :data:`PERIOD_SERIES` (one sample per complete reference period, at its end) and the controller's signals
    (:func:`user_signals`) at ``{prefix}/user/{name}``.

    The servo is drawn under ``{prefix}/servo`` from the MJCF (see :class:`rcbf.views.servo3d.ServoScene`): each
    body with visible geoms is an entity, the shaft's with a ``Transform3D`` per 3D frame (at most
    ``max_3d_frames``, evenly decimated control steps), and ``{prefix}/servo/safe_set`` shows the limits
    +-theta_max about the load shaft.

    Parameters
    ----------
    rec : rerun.RecordingStream
        Stream to log to (an explicit stream; no global Rerun state is used).
    traj : Trajectory
        The run.
    prefix : str
        Entity-path prefix, e.g. ``"/rc-cbf"``; ``""`` logs at the root.
    model_path : str, optional
        MJCF with a hinge named ``load_shaft``; default ``models/srv02.xml`` of the repository. When the
        default is absent the 3D part is skipped with a warning; an explicit path that is absent raises.
    max_3d_frames : int
        Upper bound on the number of 3D poses logged (>= 1).
    scene : ServoScene, optional
        The model already read (several runs of one recording share it); overrides ``model_path``.
    max_samples : int, optional
        Upper bound on the samples of each per-step series (>= 1); None (the default) logs every control step.
        A bound of m keeps one sample per window of s = ceil(n / m) steps, at the window's first instant: the
        hold extremes become the extremes over the window, the violation its largest value, the flags and the
        QP status and time their largest, the correction its largest change, everything else the value at
        that instant; then the samples inside stretches of equal values are dropped (a flat line either way). For
        small example files (``rcbf recordings``); the period series are always complete.
    run_index : int
        The run's place in its recording: its output, error, violation and max |e| per period take
        ``RUN_COLORS[run_index]`` (the "All runs" tab overlays them).

    Raises
    ------
    FileNotFoundError
        If an explicit ``model_path`` does not exist.
    ValueError
        If the model has no hinge joint ``load_shaft``, ``max_3d_frames`` < 1, ``max_samples`` < 1, or a
        controller signal does not have one value per step.
    """
    scene = scene if scene is not None else load_scene(model_path)
    _record_run(rec, traj, prefix, scene, max_3d_frames, max_samples, run_index)


def _record_run(
    rec: rr.RecordingStream,
    traj: Trajectory,
    prefix: str,
    scene: ServoScene | None,
    max_3d_frames: int,
    max_samples: int | None = None,
    run_index: int = 0,
) -> None:
    """:func:`record_trajectory` once the model is read; ``scene`` None draws no servo (no second attempt)."""
    if max_3d_frames < 1:
        raise ValueError(f"max_3d_frames must be >= 1 (got {max_3d_frames})")
    _stride(traj.n_steps, max_samples)  # checks max_samples before anything is logged
    prefix = _norm_prefix(prefix)
    _log_series(rec, traj, prefix, _label(prefix, traj), max_samples, run_index)
    if traj.meta:
        text = "\n".join(f"- **{k}**: {v}" for k, v in traj.meta.items())
        if traj.stop_reason:
            text += f"\n- **stopped early**: {traj.stop_reason} after {traj.n_steps} of {traj.n_planned} steps"
        rec.log(f"{prefix}/run_info", rr.TextDocument(text, media_type="text/markdown"), static=True)
    if scene is not None:
        scene.record(rec, traj, prefix, max_3d_frames)


def load_scene(model_path: str | None = None) -> ServoScene | None:
    """The servo to draw: ``model_path``, or the repository's model (None, with a warning, if it is absent).

    Raises
    ------
    FileNotFoundError
        If an explicit ``model_path`` does not exist.
    """
    if model_path is None:
        if not DEFAULT_MODEL.exists():
            warnings.warn(f"{DEFAULT_MODEL} not found: the 3D servo is not recorded", stacklevel=3)
            return None
        model_path = str(DEFAULT_MODEL)
    elif not Path(model_path).exists():
        raise FileNotFoundError(f"MJCF model not found: {model_path}")
    return ServoScene.load(model_path)


# ---------------------------------------------------------------------------------------------------- layout

# Legend and unit of every built-in series, by entity path below the prefix.
_LEGENDS: dict[str, tuple[str, str]] = {
    **{sub: (legend, unit) for sub, _, legend, unit in SERIES + DERIVED + PERIOD_SERIES},
    **{sub: LIMITS_LEGEND for sub, _, _ in LIMITS},
}


@dataclass(frozen=True)
class RunExtent:
    """What the layout takes from one recorded run (:meth:`of`).

    Attributes
    ----------
    label : the run's name in the legends.
    t0, t1 : its first and last instants in s.
    e_steady : max |e| over the run's second half in rad (its steady state); 0 when unknown.
    signals : legends of its controller signals (``/user``).
    """

    label: str
    t0: float
    t1: float
    e_steady: float = 0.0
    signals: tuple[str, ...] = field(default_factory=tuple)

    @classmethod
    def of(cls, traj: Trajectory, prefix: str) -> RunExtent | None:
        """The extent of ``traj`` recorded under ``prefix``; None for a run without steps."""
        n = traj.n_steps
        if n == 0:
            return None
        label = _label(_norm_prefix(prefix), traj)
        tail = np.abs(np.asarray(traj.e, dtype=float)[n // 2 :])
        tail = tail[np.isfinite(tail)]
        t = np.asarray(traj.t, dtype=float)
        return cls(label, float(t[0]), float(t[-1]), float(tail.max()) if tail.size else 0.0,
                   tuple(_legend(label, name, "") for name in user_signals(traj)))


def _margin_s(span: float, names: Sequence[str]) -> float:
    """Seconds of time axis after a run's end that hold a legend of ``names`` (the plot assumed 900 px wide)."""
    chars = max((len(name) for name in names), default=0)
    share = min(0.6, (_LEGEND_PX_FIXED + _LEGEND_PX_PER_CHAR * chars) / _PLOT_WIDTH_PX)
    return span * share / (1.0 - share)


def _time_axis(t0: float, t1: float, margin: float) -> rrb.TimeAxis:
    """The run's time span, and ``margin`` seconds after it for the legend."""
    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=t0),
            end=rrb.TimeRangeBoundary.absolute(seconds=t1 + max(margin, 1e-9)),
        )
    )


def _zoom(e_steady: float) -> tuple[float, float]:
    z = ERROR_ZOOM_FACTOR * e_steady if e_steady > 0 and math.isfinite(e_steady) else ERROR_ZOOM_DEFAULT_RAD
    return (-z, z)


class _Column:
    """Time-series views of one tab: every legend beside its data, on one time axis wide enough for the widest."""

    def __init__(self, t0: float | None, t1: float | None) -> None:
        self.t0, self.t1 = t0, t1
        self.views: list[tuple[str, list[str], list[str], dict]] = []  # (title, entities, legends, options)

    def view(self, title: str, entities: list[str], legends: list[str], **options) -> int:
        self.views.append((title, entities, legends, options))
        return len(self.views) - 1

    def build(self, aligned: Sequence[int]) -> list[rrb.TimeSeriesView]:
        """The views; those in ``aligned`` share one time axis, the others get at least that margin."""
        known = self.t0 is not None and self.t1 is not None
        span = (self.t1 - self.t0) if known else 0.0
        shared = max((_margin_s(span, self.views[i][2]) for i in aligned), default=0.0)
        out = []
        for i, (title, entities, legends, options) in enumerate(self.views):
            axis_x = None
            if known:
                margin = shared if i in aligned else max(shared, _margin_s(span, legends))
                axis_x = _time_axis(self.t0, self.t1, margin)
            out.append(
                rrb.TimeSeriesView(
                    name=title,
                    contents=entities,
                    plot_legend=rrb.PlotLegend(corner=LEGEND_CORNER, visible=True),
                    axis_x=axis_x,
                    **options,
                )
            )
        return out


def _names(label: str, subs: Sequence[str]) -> list[str]:
    return [_legend(label, *_LEGENDS[sub]) for sub in subs]


# The detail views, a row of tabs: (title, entities below a run's prefix). The signals view is added per run.
_DETAILS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Tracking error e = r − y, full range [rad]", ("/signals/error",)),
    ("Safety between samples: violation max(|θ(t)| − θmax, 0) over each hold [rad]", ("/cbf/violation",)),
    ("Barrier values h (safe while ≥ 0) [rad]", ("/cbf/h_upper", "/cbf/h_lower")),
    (
        "RC learning, period by period: max |e|, max |u_rc|, max violation [rad]",
        ("/periods/max_abs_error", "/periods/max_abs_u_rc", "/periods/max_violation"),
    ),
    ("Where the CBF changed the command: u − u_nom [V]", ("/cbf/correction",)),
    (
        "Safety filter: active bounds, QP status (0 solved, 1 fallback, 2 infeasible, −1 no filter)",
        ("/cbf/active_upper", "/cbf/active_lower", "/cbf/qp_status", "/cbf/qp_infeasible"),
    ),
    ("QP solve time [s]", ("/cbf/qp_time_s",)),
    ("Disturbance d [V] and RC correction u_rc [rad]", ("/signals/disturbance", "/signals/u_rc")),
)


def _details(col: _Column, ps: Sequence[str], labels: Mapping[str, str], signals: Sequence[str]) -> list[int]:
    """The detail views of the runs ``ps`` (overlaid when several) in ``col``; their indices."""
    out = [
        col.view(title, [f"{p}{s}" for p in ps for s in subs], [n for p in ps for n in _names(labels[p], subs)])
        for title, subs in _DETAILS
    ]
    where = ", ".join(f"{p}{USER_ROOT}" for p in ps)
    out.append(col.view(f"Controller signals ({where})", [f"{p}{USER_ROOT}/**" for p in ps], list(signals)))
    return out


def _main_views(col: _Column, p: str, label: str, e_steady: float) -> list[int]:
    """One run's angle (with the hold extremes and the limits), zoomed error and voltages in ``col``."""

    def view(title: str, subs: Sequence[str], **options) -> int:
        return col.view(title, [f"{p}{s}" for s in subs], _names(label, subs), **options)

    return [
        view(
            "Angle: reference r, output y, true θ and its min/max over each hold, limits ±θmax [rad]",
            ["/signals/theta_hold_min", "/signals/theta_hold_max", "/cbf/limit_upper", "/cbf/limit_lower",
             "/signals/theta", "/signals/reference", "/signals/output"],
        ),
        view(
            "Tracking error e = r − y, zoomed on the steady state (±1.25 max |e| of the second half) [rad]",
            ["/signals/error"],
            axis_y=rrb.ScalarAxis(range=_zoom(e_steady)),
        ),
        view(
            "Voltages: nominal u_nom, applied u, CBF bounds [V]",
            ["/signals/u_nom", "/signals/u", "/cbf/u_lower", "/cbf/u_upper"],
        ),
    ]


def _run_plots(p: str, ext: RunExtent | None, details: bool) -> rrb.Vertical:
    """One run's plots: angle, zoomed error, voltages and, with ``details``, a row of detail tabs."""
    label = ext.label if ext else (p.strip("/") or "run")
    col = _Column(ext.t0 if ext else None, ext.t1 if ext else None)
    main = _main_views(col, p, label, ext.e_steady if ext else 0.0)
    more = _details(col, [p], {p: label}, ext.signals if ext else ()) if details else []
    views = col.build(aligned=main)
    rows = [views[i] for i in main] + ([rrb.Tabs(*(views[i] for i in more))] if more else [])
    return rrb.Vertical(*rows)


def _all_runs(ps: Sequence[str], extents: Mapping[str, RunExtent | None]) -> rrb.Vertical:
    """Every run in one view per quantity: outputs, zoomed errors, and the detail views overlaid.

    The output, error, violation and max |e| per period have one colour per run (:data:`RUN_COLORS`); the other
    detail series keep Rerun's own colours, one per entity.
    """
    known = [e for e in extents.values() if e is not None]
    col = _Column(min((e.t0 for e in known), default=None), max((e.t1 for e in known), default=None))
    labels = {p: (extents[p].label if extents.get(p) else (p.strip("/") or "run")) for p in ps}
    e_steady = max((e.e_steady for e in known), default=0.0)

    def view(title: str, sub: str, **options) -> int:
        return col.view(title, [f"{p}{sub}" for p in ps], [_legend(labels[p], *_LEGENDS[sub]) for p in ps],
                        **options)

    main = [
        view("Output y of every run [rad]", "/signals/output"),
        view(
            "Tracking error e of every run, zoomed on the steady state [rad]",
            "/signals/error",
            axis_y=rrb.ScalarAxis(range=_zoom(e_steady)),
        ),
    ]
    more = _details(col, ps, labels, [s for e in known for s in e.signals])
    views = col.build(aligned=main)
    return rrb.Vertical(*(views[i] for i in main), rrb.Tabs(*(views[i] for i in more)), name="All runs")


def default_blueprint(
    prefixes: Sequence[str],
    eye: rrb.EyeControls3D | None = None,
    runs: Mapping[str, Trajectory] | None = None,
) -> rrb.Blueprint:
    """Layout: the servo in 3D beside the angle, the zoomed error, the voltages and a row of detail tabs.

    One run fills the window. Several runs get one tab each (the servo, angle, zoomed error and voltages of that
    run alone, so that the legends stay short) and a last tab, "All runs", that overlays every run's output and
    zoomed error above the detail tabs (barrier values, violation, period by period, the filter, the
    disturbance, controller signals) of every run. Every time-series view puts its legend at its top right, in
    a margin of time axis after the run's end, so that no legend covers a curve; the zoomed error view spans
    +-1.25 max |e| of the run's second half. Both need the runs: without ``runs`` (or for a prefix it lacks)
    the time axis is left to Rerun and the zoom is +-20 mrad.

    Parameters
    ----------
    prefixes : sequence of str
        The run prefixes (as passed to :func:`record_trajectory`).
    eye : rerun.blueprint.EyeControls3D, optional
        The 3D camera (:meth:`rcbf.views.servo3d.ServoScene.eye` frames the servo); Rerun's default when None.
    runs : mapping of prefix to Trajectory, optional
        The recorded runs, for the time axes and the zoom.
    """
    ps = [_norm_prefix(p) for p in prefixes] or [""]
    given = {_norm_prefix(p): traj for p, traj in (runs or {}).items()}
    extents = {p: RunExtent.of(given[p], p) if p in given else None for p in ps}

    def tab(p: str, details: bool) -> rrb.Horizontal:
        servo = rrb.Spatial3DView(
            name=" ".join(filter(None, ["Servo", p.strip("/"), "with limits ±θmax"])),
            origin=f"{p}/servo",
            eye_controls=eye,
        )
        name = extents[p].label if extents[p] else (p.strip("/") or "run")
        return rrb.Horizontal(servo, _run_plots(p, extents[p], details), column_shares=[2, 3], name=name)

    if len(ps) == 1:
        return rrb.Blueprint(tab(ps[0], details=True), collapse_panels=True)
    tabs = [tab(p, details=False) for p in ps]
    return rrb.Blueprint(rrb.Tabs(*tabs, _all_runs(ps, extents), active_tab=0), collapse_panels=True)


def _check_unique(prefixes: Sequence[str]) -> list[str]:
    prefixes = [_norm_prefix(p) for p in prefixes]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"run prefixes must be distinct (got {prefixes})")
    return prefixes


def _target(path: str | os.PathLike) -> Path:
    """The absolute target path; IsADirectoryError if it names a folder."""
    target = Path(os.fspath(path)).absolute()
    if target.is_dir():
        raise IsADirectoryError(f"--rerun path is a directory: {target}")
    return target


def save_recording(
    path: str | os.PathLike,
    runs: Sequence[tuple[str, Trajectory]],
    application_id: str = "rcbf",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
    max_samples: int | None = None,
) -> None:
    """Write every run, each under its prefix, to one .rrd at ``path`` with :func:`default_blueprint`.

    The file is written under a temporary name in the same folder and renamed onto ``path`` only once
    complete, so ``path`` never holds a partial recording.

    Parameters
    ----------
    path : str or path-like
        Target .rrd file.
    runs : sequence of (prefix, Trajectory)
        E.g. ``[("/pd", traj_pd), ("/rc-cbf", traj_rc_cbf)]``; prefixes must be distinct.
    application_id : str
        Rerun application id.
    model_path : str, optional
        MJCF for the 3D servo (see :func:`record_trajectory`).
    max_3d_frames : int
        Upper bound on 3D poses per run.
    max_samples : int, optional
        Upper bound on the samples of each per-step series (see :func:`record_trajectory`); None: every step.

    Raises
    ------
    OSError
        If ``path`` is a directory or its folder does not exist or is not writable; raised before any
        recording work, and nothing is left behind.
    """
    prefixes = [prefix for prefix, _ in runs]
    with open_recording(path, prefixes, application_id, model_path, max_3d_frames, max_samples) as add:
        for prefix, traj in runs:
            add(prefix, traj)


class RunRecorder:
    """What :func:`open_recording` yields: ``add(prefix, traj)`` records a run; ``rec`` is the file's stream.

    Attributes
    ----------
    rec : rerun.RecordingStream
        The stream of the file being written, open until the ``with`` block ends (for series of your own).
    runs : dict of str to Trajectory
        The runs recorded so far, by prefix (the blueprint is laid out from them when the block ends).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        prefixes: Sequence[str],
        scene: ServoScene | None,
        max_3d_frames: int,
        max_samples: int | None,
    ) -> None:
        self.rec, self.prefixes, self.scene = rec, list(prefixes), scene
        self.max_3d_frames, self.max_samples = max_3d_frames, max_samples
        self.runs: dict[str, Trajectory] = {}

    def __call__(self, prefix: str, traj: Trajectory) -> None:
        """Record ``traj`` under ``prefix`` (one of the prefixes opened).

        Raises
        ------
        ValueError
            If ``prefix`` was not opened.
        """
        prefix = _norm_prefix(prefix)
        if prefix not in self.prefixes:
            raise ValueError(f"prefix {prefix!r} was not opened (opened: {self.prefixes})")
        index = self.prefixes.index(prefix)
        _record_run(self.rec, traj, prefix, self.scene, self.max_3d_frames, self.max_samples, index)
        self.runs[prefix] = traj

    def blueprint(self) -> rrb.Blueprint:
        """:func:`default_blueprint` for the prefixes opened, laid out from the runs recorded."""
        return default_blueprint(self.prefixes, self.scene.eye() if self.scene else None, self.runs)


@contextlib.contextmanager
def open_recording(
    path: str | os.PathLike,
    prefixes: Sequence[str],
    application_id: str = "rcbf",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
    max_samples: int | None = None,
) -> Iterator[RunRecorder]:
    """Open the .rrd at ``path`` for runs under ``prefixes``; yield ``add`` (``add(prefix, traj)`` records each).

    Everything that does not need a run is done on entry: the MJCF is read and the file opened under a
    temporary name. When the block ends without an error the blueprint, laid out from the runs recorded
    (:func:`default_blueprint`; about 6 ms for one run), is sent and the file renamed onto ``path``; on an
    error it is removed.
    :func:`save_recording` is this for runs already made; ``rcbf run`` opens it in a child process before the
    run (:mod:`rcbf.cli.recorder`). ``add.rec`` is the file's stream, for series of your own (module docstring).

    Raises
    ------
    ValueError
        If ``prefixes`` are not distinct, or ``max_samples`` < 1.
    OSError
        As :func:`save_recording`.
    """
    prefixes = _check_unique(prefixes)
    _stride(0, max_samples)
    # atomic_path raises OSError before any recording work if the folder cannot take a file.
    with atomic_path(_target(path)) as tmp:
        rec = rr.RecordingStream(application_id)
        try:
            scene = load_scene(model_path)  # read once for every run
            rec.save(tmp)
            add = RunRecorder(rec, prefixes, scene, max_3d_frames, max_samples)
            add.blueprint()  # built once ahead and dropped: a first build takes ~10 ms, later ones ~2 ms
            yield add
            rec.send_blueprint(add.blueprint(), make_active=True, make_default=True)
        except BaseException:
            with contextlib.suppress(Exception):  # the original error matters more
                rec.disconnect()
            raise
        rec.disconnect()  # flushes: the file is complete when this returns
        check_complete(tmp)


# Every .rrd that Rerun 0.41 finished writing ends with this footer; a file cut short (a full disk, a write limit)
# does not, and the viewer refuses it ("Missing RRD footer"). Rerun only logs its write errors.
RRD_FOOTER = b"RRF2FOOT"


def check_complete(path: str | os.PathLike) -> None:
    """Raise OSError when the .rrd at ``path`` does not end with Rerun's footer (it was not written in full)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 12))
        tail = f.read()
    if tail[:8] != RRD_FOOTER:
        raise OSError(errno.EIO, f"the recording was not written in full ({size} bytes, no Rerun footer; is the "
                      "disk full?)")


def viewer_executable() -> str:
    """The Rerun viewer that rerun-sdk installs: ``rerun`` on PATH, else beside this Python (a venv's bin).

    Rerun itself only searches PATH, which misses the viewer when ``.venv/bin/rcbf`` runs without the venv
    activated (as in the Quickstart).

    Raises
    ------
    FileNotFoundError
        If neither place has it.
    """
    name = "rerun.exe" if os.name == "nt" else "rerun"
    found = shutil.which(name)
    if found:
        return found
    beside = Path(sys.executable).parent / name  # not resolved: a venv's python is a symlink
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    raise FileNotFoundError(
        f"the Rerun viewer '{name}' is neither on PATH nor in {beside.parent} (rerun-sdk installs it)"
    )


def check_viewer() -> str:
    """The viewer executable, once it is clear that one can open here; raise before any run if not.

    Raises
    ------
    FileNotFoundError
        If the viewer is not installed (:func:`viewer_executable`).
    RuntimeError
        On Linux with neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` set: the viewer would fail to open a window,
        and the stream would wait several seconds for it before failing.
    """
    viewer = viewer_executable()
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset): save with --rerun FILE.rrd and open it"
            " with `rerun FILE.rrd` where there is a screen"
        )
    return viewer


def spawn_viewer(
    runs: Sequence[tuple[str, Trajectory]],
    application_id: str = "rcbf",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
    max_samples: int | None = None,
) -> None:
    """Spawn a Rerun Viewer and stream every run to it, each under its prefix (interactive use only)."""
    prefixes = _check_unique([prefix for prefix, _ in runs])
    _stride(0, max_samples)
    viewer = check_viewer()
    rec = rr.RecordingStream(application_id)
    scene = load_scene(model_path)
    laid_out = {prefix: traj for prefix, (_, traj) in zip(prefixes, runs, strict=True)}
    blueprint = default_blueprint(prefixes, scene.eye() if scene else None, laid_out)
    rr.spawn(executable_path=viewer, recording=rec, default_blueprint=blueprint)
    for index, (prefix, traj) in enumerate(laid_out.items()):
        _record_run(rec, traj, prefix, scene, max_3d_frames, max_samples, index)
    rec.flush()


def read_back_series(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Scalar series of a .rrd by entity path, as (sim_time in s, values), sorted by time.

    Reads the first recording store with ``rerun.chunk.RrdReader(path).store()`` and keeps the chunks that
    carry ``Scalars:scalars`` on the ``sim_time`` timeline.
    """
    from rerun.chunk import RrdReader

    store = RrdReader(os.fspath(path)).store()
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in store.stream().filter(components="Scalars:scalars", has_timeline=TIMELINE):
        batch = chunk.to_record_batch()
        t_ns = batch.column(TIMELINE).cast("int64").to_numpy(zero_copy_only=False)
        lists = batch.column("Scalars:scalars")
        values = lists.flatten().to_numpy(zero_copy_only=False).astype(float)
        if values.size != t_ns.size:
            raise ValueError(f"{chunk.entity_path}: expected one scalar per row")
        parts.setdefault(chunk.entity_path, []).append((t_ns, values))
    out = {}
    for entity, chunks in parts.items():
        t_ns = np.concatenate([c[0] for c in chunks])
        values = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t_ns, kind="stable")
        out[entity] = (t_ns[order] * 1e-9, values[order])
    return out


def read_back(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Scalar values of a .rrd by entity path (e.g. ``"/rc-cbf/signals/output"``), sorted by ``sim_time``."""
    return {entity: values for entity, (_, values) in read_back_series(path).items()}
