"""Trajectory to Rerun: columnar scalar series, the servo in 3D, a default blueprint, atomic .rrd files."""

from __future__ import annotations

import math
import os
import re
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rcbf.atomic import _default_mode
from rcbf.trajectory import Trajectory

TIMELINE = "sim_time"
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "srv02.xml"
SHAFT_JOINT = "load_shaft"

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
    ("/cbf/qp_status", "qp_status", "QP status (0 ok, 1 fallback, -1 none)", ""),
    ("/cbf/qp_infeasible", "qp_infeasible", "QP infeasible", "0/1"),
    ("/cbf/qp_time_s", "qp_time_s", "QP solve time", "s"),
)
# Series drawn as steps rather than interpolated lines (discrete values).
_STEP_SERIES = {"active_upper", "active_lower", "qp_status", "qp_infeasible"}
# Series whose samples may be +-inf (no CBF, or an unbounded side): only finite samples are logged.
_FINITE_ONLY = {"u_lower", "u_upper"}


def _norm_prefix(prefix: str) -> str:
    """'' -> '', 'pd' -> '/pd', '/mujoco/rc/' -> '/mujoco/rc'."""
    prefix = prefix.strip("/")
    return f"/{prefix}" if prefix else ""


def _label(prefix: str, traj: Trajectory) -> str:
    return prefix.strip("/") or str(traj.meta.get("controller", "run"))


def record_trajectory(
    rec: rr.RecordingStream,
    traj: Trajectory,
    prefix: str = "",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
) -> None:
    """Log one run to ``rec`` under ``prefix``, on the ``sim_time`` timeline (s).

    Every per-step array of :data:`SERIES` is sent in one ``rr.send_columns`` call as ``rr.Scalars``, one
    sample per control step, at ``{prefix}{path}``. The CBF bounds ``u_lower``/``u_upper`` are logged only at
    the steps where they are finite (an infinite bound means "no constraint" and would flatten the plot); an
    all-infinite bound (no CBF) is not logged at all. Booleans are logged as 0.0/1.0.

    The servo is drawn under ``{prefix}/servo`` from the MJCF: each body with visible geoms is an entity with
    a ``Transform3D`` per 3D frame (at most ``max_3d_frames``, evenly decimated control steps), the geoms are
    static children, and ``{prefix}/servo/safe_set`` shows the limits +-theta_max about the load shaft.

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

    Raises
    ------
    FileNotFoundError
        If an explicit ``model_path`` does not exist.
    ValueError
        If the model has no hinge joint ``load_shaft`` or ``max_3d_frames`` < 1.
    """
    prefix = _norm_prefix(prefix)
    if max_3d_frames < 1:
        raise ValueError(f"max_3d_frames must be >= 1 (got {max_3d_frames})")
    t = np.asarray(traj.t, dtype=float)
    label = _label(prefix, traj)
    arrays = traj.arrays()
    full_time = rr.TimeColumn(TIMELINE, duration=t)  # shared by every complete series
    for sub, name, legend, unit in SERIES:
        values = np.asarray(arrays[name], dtype=float)
        time_col = full_time
        if name in _FINITE_ONLY:
            keep = np.isfinite(values)
            if not keep.any():
                continue
            if not keep.all():
                time_col, values = rr.TimeColumn(TIMELINE, duration=t[keep]), values[keep]
        entity = f"{prefix}{sub}"
        style = rr.SeriesLines(
            names=f"{label}: {legend}" + (f" [{unit}]" if unit else ""),
            interpolation_mode="StepAfter" if name in _STEP_SERIES else None,
        )
        rec.log(entity, style, static=True)
        rr.send_columns(
            entity,
            indexes=[time_col],
            columns=rr.Scalars.columns(scalars=values),
            recording=rec,
        )
    if traj.meta:
        text = "\n".join(f"- **{k}**: {v}" for k, v in traj.meta.items())
        rec.log(f"{prefix}/run_info", rr.TextDocument(text, media_type="text/markdown"), static=True)
    if model_path is None:
        if not DEFAULT_MODEL.exists():
            warnings.warn(f"{DEFAULT_MODEL} not found: the 3D servo is not recorded", stacklevel=2)
            return
        model_path = str(DEFAULT_MODEL)
    elif not Path(model_path).exists():
        raise FileNotFoundError(f"MJCF model not found: {model_path}")
    _record_servo(rec, traj, prefix, str(model_path), max_3d_frames)


def _safe_name(name: str, fallback: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]", "_", name) if name else fallback


def _rgba_u8(model: mujoco.MjModel, g: int) -> np.ndarray:
    rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
    return np.clip(np.round(np.asarray(rgba) * 255), 0, 255).astype(np.uint8)


def _geom_archetype(model: mujoco.MjModel, g: int) -> rr.AsComponents | None:
    """The Rerun primitive of geom ``g`` in the geom frame, or None for types that are not drawn."""
    size = np.asarray(model.geom_size[g], dtype=float)
    color = _rgba_u8(model, g)
    kind = model.geom_type[g]
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_CYLINDER:  # size = (radius, half length), axis z, centred
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_CAPSULE:  # Rerun capsules run from the origin along +z: shift down by the half length
        return rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=[color]
        )
    if kind == G.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_PLANE and size[0] > 0 and size[1] > 0:  # finite plane as a thin slab
        return rr.Boxes3D(half_sizes=[[size[0], size[1], 1e-4]], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_MESH and model.geom_dataid[g] >= 0:
        m = model.geom_dataid[g]
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        return rr.Mesh3D(
            vertex_positions=model.mesh_vert[va : va + vn],
            triangle_indices=model.mesh_face[fa : fa + fn],
            albedo_factor=color,
        )
    return None


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of vector ``v`` about unit ``axis`` by ``angle`` rad."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * np.dot(axis, v) * (1 - c)


def _subtree(model: mujoco.MjModel, root: int) -> list[int]:
    out = []
    for b in range(model.nbody):
        a = b
        while a != 0 and a != root:
            a = model.body_parentid[a]
        if a == root:
            out.append(b)
    return out


def _shaft_frame(
    model: mujoco.MjModel, data: mujoco.MjData, jid: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Where to draw about the shaft at the current pose: (centre, unit axis, theta = 0 direction, radius).

    The theta = 0 direction points from the shaft to the load geom farthest from it (an SRV02 bar load); for
    a load symmetric about the shaft (a disc) it is the joint body's x axis projected off the shaft axis.
    """
    axis = np.asarray(data.xaxis[jid], dtype=float)
    anchor = np.asarray(data.xanchor[jid], dtype=float)
    bodies = set(_subtree(model, int(model.jnt_bodyid[jid])))
    best, radius, axial = None, 0.0, 0.0
    for g in range(model.ngeom):
        if model.geom_bodyid[g] not in bodies or model.geom_group[g] >= 3:
            continue
        rel = data.geom_xpos[g] - anchor
        along = float(np.dot(rel, axis))
        perp = rel - along * axis
        dist = float(np.linalg.norm(perp))
        radius = max(radius, dist + float(model.geom_rbound[g]))
        # Top of the geom along the shaft, from its local bounding box (centre, half sizes in the geom frame).
        axis_local = data.geom_xmat[g].reshape(3, 3).T @ axis
        aabb = model.geom_aabb[g]
        top = float(axis_local @ aabb[:3] + np.abs(axis_local) @ aabb[3:])
        axial = max(axial, along + top)
        if best is None or dist > best[0]:
            best = (dist, perp)
    if best is not None and best[0] > 1e-9:
        ref = best[1] / best[0]
    else:
        frame = data.xmat[model.jnt_bodyid[jid]].reshape(3, 3)
        ref = frame[:, 0] - np.dot(frame[:, 0], axis) * axis
        if np.linalg.norm(ref) < 1e-9:
            ref = frame[:, 1] - np.dot(frame[:, 1], axis) * axis
        ref = ref / np.linalg.norm(ref)
    radius = 1.15 * radius if radius > 0 else 0.05
    return anchor + (axial + 0.002) * axis, axis, ref, radius


def _log_safe_set(
    rec: rr.RecordingStream,
    entity: str,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray, float],
    theta_max: float,
) -> None:
    """Static world-frame rays at +-theta_max and the allowed arc between them, about the load shaft."""
    centre, axis, ref, radius = frame
    a = np.linspace(-theta_max, theta_max, 64)[
        :, None
    ]  # Rodrigues, vectorised over the arc (ref is _|_ axis)
    arc = centre + radius * (ref * np.cos(a) + np.cross(axis, ref) * np.sin(a))
    lim_hi = [centre, centre + 1.1 * radius * _rotate(ref, axis, theta_max)]
    lim_lo = [centre, centre + 1.1 * radius * _rotate(ref, axis, -theta_max)]
    deg = math.degrees(theta_max)
    rec.log(
        entity,
        rr.LineStrips3D(
            [arc, lim_hi, lim_lo],
            colors=[[60, 180, 75], [230, 25, 75], [230, 25, 75]],
            radii=[0.02 * radius] * 3,
            labels=[
                "safe set |theta| <= theta_max",
                f"+theta_max = {deg:.1f} deg",
                f"-theta_max = {-deg:.1f} deg",
            ],
            show_labels=False,
        ),
        static=True,
    )


def _log_pointer(
    rec: rr.RecordingStream,
    entity: str,
    body_xpos: np.ndarray,
    body_xmat: np.ndarray,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray, float],
) -> None:
    """A static arrow in the load body's frame along its theta = 0 direction: it turns with the shaft."""
    centre, _, ref, radius = frame
    rot = body_xmat.reshape(3, 3)
    origin = rot.T @ (centre - body_xpos)
    rec.log(
        entity,
        rr.Arrows3D(
            origins=[origin],
            vectors=[rot.T @ (radius * ref)],
            colors=[[255, 225, 25]],
            radii=[0.02 * radius],
            labels=["theta"],
            show_labels=False,
        ),
        static=True,
    )


def _body_entity(model: mujoco.MjModel, b: int, root: str) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
    return f"{root}/{_safe_name(name, f'body{b}')}"


def _record_servo(
    rec: rr.RecordingStream, traj: Trajectory, prefix: str, model_path: str, max_3d_frames: int
) -> None:
    model = mujoco.MjModel.from_xml_path(model_path)
    data = mujoco.MjData(model)
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, SHAFT_JOINT)
    if jid < 0 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
        raise ValueError(f"{model_path}: no hinge joint named {SHAFT_JOINT!r}")
    root = f"{prefix}/servo"
    shaft_body = int(model.jnt_bodyid[jid])

    # Static geometry: one entity per body with drawable geoms, the geoms as children in their body frame.
    drawn: dict[int, str] = {shaft_body: _body_entity(model, shaft_body, root)}
    for g in range(model.ngeom):
        if model.geom_group[g] >= 3 or (model.geom_rgba[g][3] == 0 and model.geom_matid[g] < 0):
            continue  # MuJoCo hides groups >= 3 by default (collision-only geoms)
        arche = _geom_archetype(model, g)
        if arche is None:
            continue
        b = int(model.geom_bodyid[g])
        if b not in drawn:
            drawn[b] = _body_entity(model, b, root)
        gname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        entity = f"{drawn[b]}/{_safe_name(gname, f'geom{g}')}"
        q = model.geom_quat[g]
        rec.log(
            entity,
            rr.Transform3D(
                translation=model.geom_pos[g], quaternion=rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]])
            ),
            arche,
            static=True,
        )

    # The safe set (world frame) and a pointer on the load, both from the pose at qpos0 (theta = 0).
    mujoco.mj_kinematics(model, data)
    frame = _shaft_frame(model, data, jid)
    _log_pointer(rec, f"{drawn[shaft_body]}/pointer", data.xpos[shaft_body], data.xmat[shaft_body], frame)
    theta_max = traj.meta.get("theta_max_rad")
    if theta_max is not None and math.isfinite(float(theta_max)):
        _log_safe_set(rec, f"{root}/safe_set", frame, float(theta_max))

    # Poses at evenly decimated control steps (forward kinematics only, no dynamics).
    n = traj.n_steps
    stride = max(1, math.ceil(n / max_3d_frames))
    idx = np.arange(0, n, stride)
    bodies = sorted(drawn)
    moving = set(_subtree(model, shaft_body))
    pos, quat = _shaft_poses(model, data, jid, bodies, np.asarray(traj.theta, dtype=float)[idx])
    times = np.asarray(traj.t, dtype=float)[idx]
    pos0, quat0 = _shaft_poses(model, data, jid, bodies, model.qpos0[[model.jnt_qposadr[jid]]])
    for i, b in enumerate(bodies):
        if b not in moving or idx.size == 0:  # only load_shaft moves: the rest keeps its qpos0 pose
            rec.log(
                drawn[b],
                rr.Transform3D(translation=pos0[i, 0], quaternion=rr.Quaternion(xyzw=quat0[i, 0])),
                static=True,
            )
            continue
        rr.send_columns(
            drawn[b],
            indexes=[rr.TimeColumn(TIMELINE, duration=times)],
            columns=rr.Transform3D.columns(translation=pos[i], quaternion=quat[i]),
            recording=rec,
        )


def _shaft_poses(
    model: mujoco.MjModel, data: mujoco.MjData, jid: int, bodies: list[int], theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World poses of ``bodies`` with qpos = qpos0 except load_shaft = theta[k], for every k.

    ``mj_kinematics`` gives the poses at qpos0; since only the hinge moves, each body of its subtree then
    turns rigidly about the hinge axis through its anchor by theta - qpos0, applied vectorised (a Python loop
    of ``mj_kinematics`` calls was the largest cost of a recording). The result is checked against
    ``mj_kinematics`` at the extreme and last angles.

    Returns
    -------
    pos : array, shape (n_bodies, n_frames, 3)
        Positions in m.
    quat : array, shape (n_bodies, n_frames, 4)
        Orientations as Rerun xyzw quaternions.
    """
    qadr = int(model.jnt_qposadr[jid])
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    p0 = data.xpos[bodies].copy()
    q0 = data.xquat[bodies].copy()  # wxyz
    axis = data.xaxis[jid].copy()
    anchor = data.xanchor[jid].copy()
    subtree = set(_subtree(model, int(model.jnt_bodyid[jid])))
    turn = np.array([b in subtree for b in bodies], dtype=bool)
    n_frames = theta.size
    pos = np.repeat(p0[:, None, :], n_frames, axis=1)
    quat = np.repeat(q0[:, None, [1, 2, 3, 0]], n_frames, axis=1)  # xyzw
    if turn.any():
        delta = theta - model.qpos0[qadr]
        c, s = np.cos(delta)[None, :, None], np.sin(delta)[None, :, None]
        v = (p0[turn] - anchor)[:, None, :]  # Rodrigues: v c + (a x v) s + a (a . v)(1 - c)
        pos[turn] = anchor + v * c + np.cross(axis, v) * s + (v @ axis)[:, :, None] * axis * (1 - c)
        w1, s1 = np.cos(delta / 2)[None, :], np.sin(delta / 2)[None, :]  # r = (w1, s1 a); r (x) q0
        w2, v2 = q0[turn, None, 0], q0[turn, None, 1:]
        quat[turn, :, 3] = w1 * w2 - s1 * (v2 @ axis)
        quat[turn, :, :3] = (
            w1[:, :, None] * v2 + (w2 * s1)[:, :, None] * axis + s1[:, :, None] * np.cross(axis, v2)
        )
    if theta.size:
        for k in {int(np.argmax(theta)), int(np.argmin(theta)), theta.size - 1}:
            data.qpos[qadr] = theta[k]
            mujoco.mj_kinematics(model, data)
            ok_pos = np.allclose(data.xpos[bodies], pos[:, k], rtol=0, atol=1e-9)
            dots = np.abs(np.sum(data.xquat[bodies][:, [1, 2, 3, 0]] * quat[:, k], axis=1))
            if not (ok_pos and np.allclose(dots, 1.0, rtol=0, atol=1e-9)):
                raise RuntimeError(f"servo poses disagree with mj_kinematics at theta = {theta[k]!r} rad")
        data.qpos[:] = model.qpos0
    return pos, quat


def _default_eye() -> rrb.EyeControls3D | None:
    """A camera that frames the whole servo from above and to the side, from the model's own extent."""
    if not DEFAULT_MODEL.exists():
        return None
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL))
    center, extent = np.asarray(model.stat.center, dtype=float), float(model.stat.extent)
    # Eye 1.1 extents away, 35 degrees above the horizon, looking at the model's centre.
    elev, dist = math.radians(35.0), 1.1 * extent
    offset = dist * np.array([math.cos(elev) / math.sqrt(2), -math.cos(elev) / math.sqrt(2), math.sin(elev)])
    return rrb.EyeControls3D(position=center + offset, look_target=center, eye_up=[0.0, 0.0, 1.0])


def default_blueprint(prefixes: Sequence[str]) -> rrb.Blueprint:
    """Layout: the servo in 3D beside output vs reference, error, voltages and barrier values.

    Parameters
    ----------
    prefixes : sequence of str
        The run prefixes (as passed to :func:`record_trajectory`); every plot overlays all runs.
    """
    ps = [_norm_prefix(p) for p in prefixes] or [""]

    def paths(*subs: str) -> list[str]:
        return [f"{p}{s}" for p in ps for s in subs]

    eye = _default_eye()
    servo = [
        rrb.Spatial3DView(
            name=" ".join(filter(None, ["Servo", p.strip("/"), "with limits ±θmax"])), origin=f"{p}/servo",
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
                name="Safety filter: active bounds, QP status",
                contents=paths(
                    "/cbf/active_upper", "/cbf/active_lower", "/cbf/qp_status", "/cbf/qp_infeasible"
                ),
            ),
            rrb.TimeSeriesView(name="QP solve time [s]", contents=paths("/cbf/qp_time_s")),
            rrb.TimeSeriesView(
                name="Disturbance d [V] and RC correction u_rc [rad]",
                contents=paths("/signals/disturbance", "/signals/u_rc"),
            ),
        ),
    )
    return rrb.Blueprint(rrb.Horizontal(left, plots, column_shares=[2, 3]), collapse_panels=True)


def _check_unique(runs: Sequence[tuple[str, Trajectory]]) -> list[str]:
    prefixes = [_norm_prefix(p) for p, _ in runs]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"run prefixes must be distinct (got {prefixes})")
    return prefixes


def _open_temporary(path: str | os.PathLike) -> tuple[Path, str]:
    """(absolute target, an empty temporary file beside it); OSError if the target cannot be written."""
    target = Path(os.fspath(path)).absolute()
    if target.is_dir():
        raise IsADirectoryError(f"--rerun path is a directory: {target}")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(fd)
    return target, tmp


def check_recording_path(path: str | os.PathLike) -> None:
    """Raise OSError now if :func:`save_recording` could not write ``path`` (call before a long run).

    Creates and removes a temporary file beside ``path``; ``path`` itself is not touched.
    """
    _, tmp = _open_temporary(path)
    os.unlink(tmp)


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
    prefixes = _check_unique(runs)
    target, tmp = _open_temporary(path)  # OSError here, before any recording work
    rec = None
    try:
        rec = rr.RecordingStream(application_id)
        rec.save(tmp, default_blueprint=default_blueprint(prefixes))
        for prefix, traj in zip(prefixes, (t for _, t in runs), strict=True):
            record_trajectory(rec, traj, prefix, model_path, max_3d_frames)
        rec.flush()
        rec.disconnect()
        rec = None
        os.chmod(tmp, _default_mode())  # mkstemp creates 0o600; give the file an ordinary mode
        os.replace(tmp, target)
    except BaseException:
        if rec is not None:
            try:
                rec.disconnect()
            except Exception:  # noqa: BLE001 - the original error matters more
                pass
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def spawn_viewer(
    runs: Sequence[tuple[str, Trajectory]],
    application_id: str = "rcbf",
    model_path: str | None = None,
    max_3d_frames: int = 2000,
) -> None:
    """Spawn a Rerun Viewer and stream every run to it, each under its prefix (interactive use only)."""
    prefixes = _check_unique(runs)
    rec = rr.RecordingStream(application_id)
    rec.spawn(default_blueprint=default_blueprint(prefixes))
    for prefix, (_, traj) in zip(prefixes, runs, strict=True):
        record_trajectory(rec, traj, prefix, model_path, max_3d_frames)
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
