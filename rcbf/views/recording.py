"""Trajectory to Rerun: columnar scalar series, a default blueprint, atomic .rrd files (3D servo: views.servo3d)."""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from rcbf.core.metrics import per_period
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
    ("/cbf/h_upper", "h_upper", "barrier h_upper = theta_max - theta", "rad"),
    ("/cbf/h_lower", "h_lower", "barrier h_lower = theta + theta_max", "rad"),
    ("/cbf/u_lower", "u_lower", "CBF lower bound on u", "V"),
    ("/cbf/u_upper", "u_upper", "CBF upper bound on u", "V"),
    ("/cbf/active_upper", "active_upper", "upper bound active", "0/1"),
    ("/cbf/active_lower", "active_lower", "lower bound active", "0/1"),
    ("/cbf/qp_status", "qp_status", "QP status (0 ok, 1 fallback, 2 infeasible, -1 none)", ""),
    ("/cbf/qp_infeasible", "qp_infeasible", "QP infeasible", "0/1"),
    ("/cbf/qp_time_s", "qp_time_s", "QP solve time", "s"),
)
# Series drawn as steps rather than interpolated lines (discrete values).
_STEP_SERIES = {"active_upper", "active_lower", "qp_status", "qp_infeasible"}
# Series whose samples may be +-inf (no CBF, or an unbounded side): only finite samples are logged.
_FINITE_ONLY = {"u_lower", "u_upper"}
# What the safety filter changed, one sample per control step: (entity, legend, unit).
CORRECTION = ("/cbf/correction", "CBF correction u - u_nom", "V")
# One sample per complete reference period, at its end (rcbf.core.metrics.per_period): (entity, key, legend, unit).
PERIOD_SERIES: tuple[tuple[str, str, str, str], ...] = (
    ("/periods/max_abs_error", "max_abs_error", "max |e| in the period", "rad"),
    ("/periods/rms_error", "rms_error", "RMS e in the period", "rad"),
    ("/periods/max_abs_u_rc", "max_abs_u_rc", "max |u_rc| in the period", "rad"),
    ("/periods/max_violation", "max_violation", "max (|theta| - theta_max) in the period", "rad"),
)


def _norm_prefix(prefix: str) -> str:
    """'' -> '', 'pd' -> '/pd', '/mujoco/rc/' -> '/mujoco/rc'."""
    prefix = prefix.strip("/")
    return f"/{prefix}" if prefix else ""


def _label(prefix: str, traj: Trajectory) -> str:
    return prefix.strip("/") or str(traj.meta.get("label") or traj.meta.get("controller", "run"))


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


def _series(
    traj: Trajectory, prefix: str, label: str
) -> list[tuple[str, np.ndarray, np.ndarray, tuple[rr.AsComponents, ...]]]:
    """Every scalar series of a run as (entity, times in s, values, legend styles); none for an empty run."""
    t = np.asarray(traj.t, dtype=float)
    arrays = traj.arrays()

    def style(legend: str, unit: str, step: bool = False, points: bool = False) -> tuple:
        name = f"{label}: {legend}" + (f" [{unit}]" if unit else "")
        lines = rr.SeriesLines(names=name, interpolation_mode="StepAfter" if step else None)
        return (lines, rr.SeriesPoints(names=name, marker_sizes=4.0)) if points else (lines,)

    out = []
    for sub, name, legend, unit in SERIES:
        values = np.asarray(arrays[name], dtype=float)
        keep = np.isfinite(values) if name in _FINITE_ONLY else slice(None)
        if values[keep].size:
            out.append((f"{prefix}{sub}", t[keep], values[keep], style(legend, unit, step=name in _STEP_SERIES)))
    if t.size:
        sub, legend, unit = CORRECTION
        correction = np.asarray(traj.u, dtype=float) - np.asarray(traj.u_nom, dtype=float)
        out.append((f"{prefix}{sub}", t, correction, style(legend, unit)))
    t_end, per = per_period(traj)
    if t_end.size:
        for sub, key, legend, unit in PERIOD_SERIES:
            out.append((f"{prefix}{sub}", t_end, per[key], style(legend, unit, points=True)))
    return out


def _log_series(rec: rr.RecordingStream, traj: Trajectory, prefix: str, label: str) -> None:
    """Every series of ``traj`` as ``Scalars`` on ``sim_time``, and their legends as static styles.

    Series that share their sample times go in one Arrow record batch (Rerun splits it into one chunk per
    entity), and all legends in one static batch: a few calls instead of two per series.
    """
    series = _series(traj, prefix, label)
    if not series:
        return
    by_time: dict[bytes, tuple[np.ndarray, list[tuple[str, np.ndarray]]]] = {}
    for entity, times, values, _ in series:
        by_time.setdefault(times.tobytes(), (times, []))[1].append((entity, values))
    scalar = rr.Scalars.descriptor_scalars()
    index = pa.field(TIMELINE, pa.duration("ns"), metadata={"rerun:kind": "index", "rerun:index_name": TIMELINE})
    for times, group in by_time.values():
        fields = [index] + [_data_field(entity, scalar, pa.float64()) for entity, _ in group]
        columns = [rr.TimeColumn(TIMELINE, duration=times).as_arrow_array()]  # Rerun's own s -> ns conversion
        columns += [pa.array(values, pa.float64()) for _, values in group]
        rr.send_record_batch(pa.RecordBatch.from_arrays(columns, schema=pa.schema(fields)), recording=rec)
    fields, columns = [], []
    for entity, _, _, styles in series:  # one static row per entity: each component is a list of one batch
        for batch in (b for archetype in styles for b in archetype.as_component_batches()):
            values = batch.as_arrow_array()
            fields.append(_data_field(entity, batch.component_descriptor(), pa.list_(values.type)))
            columns.append(pa.ListArray.from_arrays(pa.array([0, len(values)], pa.int32()), values))
    rr.send_record_batch(pa.RecordBatch.from_arrays(columns, schema=pa.schema(fields)), recording=rec, index=None)


def record_trajectory(
    rec: rr.RecordingStream,
    traj: Trajectory,
    prefix: str = "",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
    scene: ServoScene | None = None,
) -> None:
    """Log one run to ``rec`` under ``prefix``, on the ``sim_time`` timeline (s).

    Every per-step array of :data:`SERIES` is logged as ``rr.Scalars``, whole series at once (columnar),
    one sample per control step, at ``{prefix}{path}``, with its legend and unit as a static
    ``rr.SeriesLines``. The CBF bounds ``u_lower``/``u_upper`` are logged only at the steps where they are
    finite (an infinite bound means "no constraint" and would flatten the plot); an all-infinite bound (no
    CBF) is not logged at all. Booleans are logged as 0.0/1.0. Also logged: :data:`CORRECTION` (u - u_nom, per
    step) and :data:`PERIOD_SERIES` (one sample per complete reference period, at its end).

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

    Raises
    ------
    FileNotFoundError
        If an explicit ``model_path`` does not exist.
    ValueError
        If the model has no hinge joint ``load_shaft`` or ``max_3d_frames`` < 1.
    """
    _record_run(rec, traj, prefix, scene if scene is not None else load_scene(model_path), max_3d_frames)


def _record_run(
    rec: rr.RecordingStream, traj: Trajectory, prefix: str, scene: ServoScene | None, max_3d_frames: int
) -> None:
    """:func:`record_trajectory` once the model is read; ``scene`` None draws no servo (no second attempt)."""
    if max_3d_frames < 1:
        raise ValueError(f"max_3d_frames must be >= 1 (got {max_3d_frames})")
    prefix = _norm_prefix(prefix)
    _log_series(rec, traj, prefix, _label(prefix, traj))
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


def default_blueprint(prefixes: Sequence[str], eye: rrb.EyeControls3D | None = None) -> rrb.Blueprint:
    """Layout: the servo in 3D beside output vs reference, error, voltages and barrier values.

    Parameters
    ----------
    prefixes : sequence of str
        The run prefixes (as passed to :func:`record_trajectory`); every plot overlays all runs.
    eye : rerun.blueprint.EyeControls3D, optional
        The 3D camera (:meth:`rcbf.views.servo3d.ServoScene.eye` frames the servo); Rerun's default when None.
    """
    ps = [_norm_prefix(p) for p in prefixes] or [""]

    def paths(*subs: str) -> list[str]:
        return [f"{p}{s}" for p in ps for s in subs]

    servo = [
        rrb.Spatial3DView(
            name=" ".join(filter(None, ["Servo", p.strip("/"), "with limits ±θmax"])),
            origin=f"{p}/servo",
            eye_controls=eye,
        )
        for p in ps
    ]
    left = servo[0] if len(servo) == 1 else rrb.Tabs(*servo)
    plots = rrb.Vertical(
        rrb.TimeSeriesView(
            name="Output angle y vs reference r [rad]",
            contents=paths("/signals/reference", "/signals/output"),
        ),
        rrb.TimeSeriesView(name="Tracking error e = r − y [rad]", contents=paths("/signals/error")),
        rrb.TimeSeriesView(
            name="Voltages: nominal u_nom, applied u, CBF bounds [V]",
            contents=paths("/signals/u_nom", "/signals/u", "/cbf/u_lower", "/cbf/u_upper"),
        ),
        rrb.Tabs(
            rrb.TimeSeriesView(
                name="Barrier values h (safe while ≥ 0) [rad]", contents=paths("/cbf/h_upper", "/cbf/h_lower")
            ),
            rrb.TimeSeriesView(
                name="RC learning, period by period: max |e|, max |u_rc|, max violation [rad]",
                contents=paths("/periods/max_abs_error", "/periods/max_abs_u_rc", "/periods/max_violation"),
            ),
            rrb.TimeSeriesView(
                name="Where the CBF changed the command: u − u_nom [V]", contents=paths("/cbf/correction")
            ),
            rrb.TimeSeriesView(
                name="Safety filter: active bounds, QP status",
                contents=paths("/cbf/active_upper", "/cbf/active_lower", "/cbf/qp_status", "/cbf/qp_infeasible"),
            ),
            rrb.TimeSeriesView(name="QP solve time [s]", contents=paths("/cbf/qp_time_s")),
            rrb.TimeSeriesView(
                name="Disturbance d [V] and RC correction u_rc [rad]",
                contents=paths("/signals/disturbance", "/signals/u_rc"),
            ),
        ),
    )
    return rrb.Blueprint(rrb.Horizontal(left, plots, column_shares=[2, 3]), collapse_panels=True)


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

    Raises
    ------
    OSError
        If ``path`` is a directory or its folder does not exist or is not writable; raised before any
        recording work, and nothing is left behind.
    """
    with open_recording(path, [prefix for prefix, _ in runs], application_id, model_path, max_3d_frames) as add:
        for prefix, traj in runs:
            add(prefix, traj)


@contextlib.contextmanager
def open_recording(
    path: str | os.PathLike,
    prefixes: Sequence[str],
    application_id: str = "rcbf",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
) -> Iterator[Callable[[str, Trajectory], None]]:
    """Open the .rrd at ``path`` for runs under ``prefixes``; yield ``add(prefix, traj)`` to record each.

    Everything that does not need a run is done on entry: the MJCF is read, the file opened under a
    temporary name and the blueprint sent. The file is renamed onto ``path`` when the block ends without an
    error, and removed otherwise. :func:`save_recording` is this for runs already made; ``rcbf run`` opens it
    in a child process before the run (:mod:`rcbf.cli.recorder`).

    Raises
    ------
    ValueError
        If ``prefixes`` are not distinct.
    OSError
        As :func:`save_recording`.
    """
    prefixes = _check_unique(prefixes)
    # atomic_path raises OSError before any recording work if the folder cannot take a file.
    with atomic_path(_target(path)) as tmp:
        rec = rr.RecordingStream(application_id)
        try:
            scene = load_scene(model_path)  # read once for every run
            rec.save(tmp, default_blueprint=default_blueprint(prefixes, scene.eye() if scene else None))

            def add(prefix: str, traj: Trajectory) -> None:
                if _norm_prefix(prefix) not in prefixes:
                    raise ValueError(f"prefix {prefix!r} was not opened (opened: {prefixes})")
                _record_run(rec, traj, prefix, scene, max_3d_frames)

            yield add
        except BaseException:
            with contextlib.suppress(Exception):  # the original error matters more
                rec.disconnect()
            raise
        rec.disconnect()  # flushes: the file is complete when this returns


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
) -> None:
    """Spawn a Rerun Viewer and stream every run to it, each under its prefix (interactive use only)."""
    prefixes = _check_unique([prefix for prefix, _ in runs])
    viewer = check_viewer()
    rec = rr.RecordingStream(application_id)
    scene = load_scene(model_path)
    blueprint = default_blueprint(prefixes, scene.eye() if scene else None)
    rr.spawn(executable_path=viewer, recording=rec, default_blueprint=blueprint)
    for prefix, (_, traj) in zip(prefixes, runs, strict=True):
        _record_run(rec, traj, prefix, scene, max_3d_frames)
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
