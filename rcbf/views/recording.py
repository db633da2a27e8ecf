"""Runs to Rerun: a run logged on a stream, .rrd files written atomically, a live viewer streamed to.

What a recording holds, on the ``sim_time`` timeline (s), below the run's prefix: the per-step arrays of
:data:`SERIES` (``/signals/...``, ``/cbf/...``, among them the extremes of the true angle between samples), the
per-step series of :data:`DERIVED` (the CBF's correction u - u_nom and the continuous-time violation), the
limits +-theta_max (:data:`LIMITS`), one sample per complete reference period (:data:`PERIOD_SERIES`), the
controller's own signals under ``/user`` and the servo in 3D (``/servo``). Every series carries its legend (and
for most, its colour) as a static ``rr.SeriesLines``; the default blueprint (:func:`default_blueprint`) lays them
out with the legends beside the data.

The series, and how to add your own beside them (a controller's ``signals``, or logged by hand on ``add.rec``):
:mod:`rcbf.views.series`; the layout: :mod:`rcbf.views.blueprint`; the 3D servo: :mod:`rcbf.views.servo3d`; the
viewer: :mod:`rcbf.views.viewer`; reading a file back: :mod:`rcbf.views.readback`. Every public name of these
(but the 3D servo's) is importable from here too.
"""

from __future__ import annotations

import contextlib
import errno
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from rcbf.core.trajectory import Trajectory
from rcbf.views.blueprint import (
    ERROR_ZOOM_DEFAULT_RAD,
    ERROR_ZOOM_FACTOR,
    LEGEND_CORNER,
    RunExtent,
    default_blueprint,
)
from rcbf.views.files import atomic_path
from rcbf.views.readback import read_back, read_back_series
from rcbf.views.series import (
    BLUE,
    COLORS,
    DERIVED,
    GREEN,
    GREY,
    LIMITS,
    LIMITS_LEGEND,
    ORANGE,
    PERIOD_SERIES,
    PURPLE,
    RUN_COLORS,
    SERIES,
    SKY,
    USER_ROOT,
    VERMILLION,
    WIDTHS,
    YELLOW,
    _label,
    _log_series,
    _norm_prefix,
    _stride,
    user_entity_names,
    user_signals,
)
from rcbf.views.servo3d import DEFAULT_MODEL, TIMELINE, ServoScene
from rcbf.views.viewer import check_viewer, viewer_executable

__all__ = [
    # what a recording logs (rcbf.views.series)
    "SERIES", "DERIVED", "LIMITS", "LIMITS_LEGEND", "PERIOD_SERIES", "USER_ROOT", "COLORS", "RUN_COLORS", "WIDTHS",
    "ORANGE", "SKY", "GREEN", "YELLOW", "BLUE", "VERMILLION", "PURPLE", "GREY", "user_entity_names", "user_signals",
    # the layout (rcbf.views.blueprint)
    "LEGEND_CORNER", "ERROR_ZOOM_FACTOR", "ERROR_ZOOM_DEFAULT_RAD", "RunExtent", "default_blueprint",
    # the viewer (rcbf.views.viewer) and reading back (rcbf.views.readback)
    "viewer_executable", "check_viewer", "read_back_series", "read_back",
    # this module
    "TIMELINE", "record_trajectory", "load_scene", "save_recording", "RunRecorder", "open_recording", "RRD_FOOTER",
    "check_complete", "spawn_viewer",
]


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
    run (:mod:`rcbf.cli.recorder`). ``add.rec`` is the file's stream, for series of your own (:mod:`rcbf.views.series`).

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
