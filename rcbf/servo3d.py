"""The MJCF servo in Rerun 3D: static geometry per body, shaft poses on the sim_time timeline, the safe set."""

from __future__ import annotations

import math
import re
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rcbf.trajectory import Trajectory

TIMELINE = "sim_time"
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "srv02.xml"
SHAFT_JOINT = "load_shaft"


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


def record_servo(
    rec: rr.RecordingStream, traj: Trajectory, prefix: str, model_path: str, max_3d_frames: int
) -> None:
    """Draw the MJCF at ``model_path`` under ``{prefix}/servo``: geoms, pointer, safe set, shaft poses over time."""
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


def default_eye() -> rrb.EyeControls3D | None:
    """A camera that frames the whole servo from above and to the side, from the model's own extent."""
    if not DEFAULT_MODEL.exists():
        return None
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL))
    center, extent = np.asarray(model.stat.center, dtype=float), float(model.stat.extent)
    # Eye 1.1 extents away, 35 degrees above the horizon, looking at the model's centre.
    elev, dist = math.radians(35.0), 1.1 * extent
    offset = dist * np.array([math.cos(elev) / math.sqrt(2), -math.cos(elev) / math.sqrt(2), math.sin(elev)])
    return rrb.EyeControls3D(position=center + offset, look_target=center, eye_up=[0.0, 0.0, 1.0])
