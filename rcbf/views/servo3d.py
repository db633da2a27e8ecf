"""The MJCF servo in Rerun 3D: static geometry per body, shaft poses on the sim_time timeline, the safe set.

A :class:`ServoScene` reads the model once; :meth:`ServoScene.record` then draws it for each run of a
recording. Each body's geoms are batched, one Rerun primitive entity per kind (``boxes``, ``cylinders``,
``capsules``, ``ellipsoids``) with one instance per geom, labelled with the geom's name; each mesh is one
entity, ``meshes/{geom name}``. Logging one entity per geom made the static geometry the largest part of a
recording's cost.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rcbf.backends.mujoco.srv02 import MODEL_PATH
from rcbf.core.trajectory import Trajectory

TIMELINE = "sim_time"
DEFAULT_MODEL = MODEL_PATH
SHAFT_JOINT = "load_shaft"
# Entity name (below the body) of each batched primitive kind.
KIND_ENTITY = {"box": "boxes", "cylinder": "cylinders", "capsule": "capsules", "ellipsoid": "ellipsoids"}


def _safe_name(name: str, fallback: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]", "_", name) if name else fallback


def _rgba_u8(model: mujoco.MjModel, g: int) -> np.ndarray:
    rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
    return np.clip(np.round(np.asarray(rgba) * 255), 0, 255).astype(np.uint8)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's (w, x, y, z) quaternion as Rerun's (x, y, z, w)."""
    return np.asarray(q_wxyz, dtype=float)[[1, 2, 3, 0]]


def _geom_instance(model: mujoco.MjModel, g: int) -> tuple[str, dict] | None:
    """(kind, fields) of geom ``g`` as one instance of a batched primitive, in its body frame; None if not drawn.

    ``kind`` is a key of :data:`KIND_ENTITY` or ``"mesh"``. MuJoCo sizes are half sizes; a cylinder or capsule
    is (radius, half length) along the geom's z, centred on the geom frame.
    """
    size = np.asarray(model.geom_size[g], dtype=float)
    pos = np.asarray(model.geom_pos[g], dtype=float)
    quat = np.asarray(model.geom_quat[g], dtype=float)
    fields = {"center": pos, "quat": _xyzw(quat), "color": _rgba_u8(model, g)}
    G = mujoco.mjtGeom
    kind = model.geom_type[g]
    if kind == G.mjGEOM_BOX:
        return "box", {**fields, "half_size": size}
    if kind == G.mjGEOM_PLANE and size[0] > 0 and size[1] > 0:  # a finite plane as a thin slab
        return "box", {**fields, "half_size": np.array([size[0], size[1], 1e-4])}
    if kind == G.mjGEOM_CYLINDER:
        return "cylinder", {**fields, "radius": size[0], "length": 2 * size[1]}
    if kind == G.mjGEOM_CAPSULE:
        # A Rerun capsule runs from its translation along its own +z: start half a length below the centre.
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat)
        return "capsule", {**fields, "center": pos - size[1] * rot[2::3], "radius": size[0], "length": 2 * size[1]}
    if kind == G.mjGEOM_SPHERE:
        return "ellipsoid", {**fields, "half_size": np.full(3, size[0])}
    if kind == G.mjGEOM_ELLIPSOID:
        return "ellipsoid", {**fields, "half_size": size}
    if kind == G.mjGEOM_MESH and model.geom_dataid[g] >= 0:
        m = model.geom_dataid[g]
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        return "mesh", {**fields, "vertices": model.mesh_vert[va : va + vn], "faces": model.mesh_face[fa : fa + fn]}
    return None


def _batched(kind: str, geoms: list[tuple[str, dict]]) -> rr.AsComponents:
    """One Rerun primitive archetype holding every geom of ``kind`` on a body, labelled by geom name."""
    names = [name for name, _ in geoms]
    f = {key: [fields[key] for _, fields in geoms] for key in geoms[0][1]}
    common = {"colors": f["color"], "quaternions": f["quat"], "labels": names, "show_labels": False}
    if kind == "box":
        return rr.Boxes3D(half_sizes=f["half_size"], centers=f["center"], fill_mode="solid", **common)
    if kind == "cylinder":
        return rr.Cylinders3D(lengths=f["length"], radii=f["radius"], centers=f["center"], fill_mode="solid", **common)
    if kind == "capsule":
        return rr.Capsules3D(lengths=f["length"], radii=f["radius"], translations=f["center"], **common)
    if kind == "ellipsoid":
        return rr.Ellipsoids3D(half_sizes=f["half_size"], centers=f["center"], fill_mode="solid", **common)
    raise ValueError(f"no batched primitive for geom kind {kind!r}")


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
    a = np.linspace(-theta_max, theta_max, 64)[:, None]  # Rodrigues, vectorised over the arc (ref is _|_ axis)
    arc = centre + radius * (ref * np.cos(a) + np.cross(axis, ref) * np.sin(a))
    lim_hi = [centre, centre + 1.1 * (arc[-1] - centre)]  # the limit rays run through the arc's ends
    lim_lo = [centre, centre + 1.1 * (arc[0] - centre)]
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


def _pointer(
    body_xpos: np.ndarray, body_xmat: np.ndarray, frame: tuple[np.ndarray, np.ndarray, np.ndarray, float]
) -> rr.Arrows3D:
    """An arrow in the load body's frame along its theta = 0 direction: it turns with the shaft."""
    centre, _, ref, radius = frame
    rot = body_xmat.reshape(3, 3)
    return rr.Arrows3D(
        origins=[rot.T @ (centre - body_xpos)],
        vectors=[rot.T @ (radius * ref)],
        colors=[[255, 225, 25]],
        radii=[0.02 * radius],
        labels=["theta"],
        show_labels=False,
    )


def _body_name(model: mujoco.MjModel, b: int) -> str:
    return _safe_name(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "", f"body{b}")


@dataclass
class ServoScene:
    """An MJCF with a hinge ``load_shaft``, read once and drawn under ``{prefix}/servo`` for each run.

    Entities below the servo root (``{prefix}/servo``): one per body with drawn geoms (its pose: static,
    or on ``sim_time`` for the shaft's subtree), the body's geoms as children (see the module docstring),
    ``{shaft body}/pointer`` (an arrow that turns with the shaft) and ``safe_set`` (the limits +-theta_max).
    """

    model: mujoco.MjModel
    jid: int
    moving: list[int]  # drawn bodies that turn with the shaft
    body_entity: dict[int, str]  # drawn body -> entity below the servo root
    static: list[tuple[str, tuple[rr.AsComponents, ...]]] = field(default_factory=list)
    frame: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None

    @classmethod
    def load(cls, model_path: str | Path) -> ServoScene:
        """Read ``model_path`` and prepare every static archetype.

        Raises
        ------
        ValueError
            If the model has no hinge joint named ``load_shaft``.
        """
        model = mujoco.MjModel.from_xml_path(str(model_path))
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, SHAFT_JOINT)
        if jid < 0 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"{model_path}: no hinge joint named {SHAFT_JOINT!r}")
        shaft_body = int(model.jnt_bodyid[jid])

        groups: dict[int, dict[str, list[tuple[str, dict]]]] = defaultdict(lambda: defaultdict(list))
        for g in range(model.ngeom):
            if model.geom_group[g] >= 3 or (model.geom_rgba[g][3] == 0 and model.geom_matid[g] < 0):
                continue  # MuJoCo hides groups >= 3 by default (collision-only geoms)
            inst = _geom_instance(model, g)
            if inst is not None:
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                groups[int(model.geom_bodyid[g])][inst[0]].append((_safe_name(name, f"geom{g}"), inst[1]))
        body_entity = {b: _body_name(model, b) for b in sorted({shaft_body, *groups})}

        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)  # qpos0: theta = 0
        subtree = set(_subtree(model, shaft_body))
        scene = cls(model, jid, [b for b in body_entity if b in subtree], body_entity)
        for b, entity in body_entity.items():
            if b not in subtree:  # only load_shaft moves: the rest keeps its qpos0 pose
                pose = rr.Transform3D(translation=data.xpos[b], quaternion=rr.Quaternion(xyzw=_xyzw(data.xquat[b])))
                scene.static.append((entity, (pose,)))
            for kind, geoms in groups.get(b, {}).items():
                if kind != "mesh":
                    scene.static.append((f"{entity}/{KIND_ENTITY[kind]}", (_batched(kind, geoms),)))
                    continue
                for name, f in geoms:
                    place = rr.Transform3D(translation=f["center"], quaternion=rr.Quaternion(xyzw=f["quat"]))
                    mesh = rr.Mesh3D(
                        vertex_positions=f["vertices"], triangle_indices=f["faces"], albedo_factor=f["color"]
                    )
                    scene.static.append((f"{entity}/meshes/{name}", (place, mesh)))
        scene.frame = _shaft_frame(model, data, jid)
        pointer = _pointer(data.xpos[shaft_body], data.xmat[shaft_body], scene.frame)
        scene.static.append((f"{body_entity[shaft_body]}/pointer", (pointer,)))
        return scene

    def eye(self) -> rrb.EyeControls3D:
        """A camera that frames the whole model from above and to the side, from the model's own extent."""
        center, extent = np.asarray(self.model.stat.center, dtype=float), float(self.model.stat.extent)
        # Eye 1.1 extents away, 35 degrees above the horizon, looking at the model's centre.
        elev, dist = math.radians(35.0), 1.1 * extent
        offset = dist * np.array([math.cos(elev) / math.sqrt(2), -math.cos(elev) / math.sqrt(2), math.sin(elev)])
        return rrb.EyeControls3D(position=center + offset, look_target=center, eye_up=[0.0, 0.0, 1.0])

    def record(self, rec: rr.RecordingStream, traj: Trajectory, prefix: str, max_3d_frames: int) -> None:
        """Draw the servo under ``{prefix}/servo`` with the load's pose at evenly decimated control steps."""
        root = f"{prefix}/servo"
        for entity, archetypes in self.static:
            rec.log(f"{root}/{entity}", *archetypes, static=True)
        if math.isfinite(traj.theta_max_rad):
            _log_safe_set(rec, f"{root}/safe_set", self.frame, traj.theta_max_rad)
        n = traj.n_steps
        if n == 0 or not self.moving:
            return
        idx = np.arange(0, n, max(1, math.ceil(n / max_3d_frames)))
        theta = np.asarray(traj.theta, dtype=float)[idx]
        pos, quat = _shaft_poses(self.model, mujoco.MjData(self.model), self.jid, self.moving, theta)
        times = rr.TimeColumn(TIMELINE, duration=np.asarray(traj.t, dtype=float)[idx])
        for i, b in enumerate(self.moving):  # forward kinematics only, no dynamics
            rr.send_columns(
                f"{root}/{self.body_entity[b]}",
                indexes=[times],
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
        quat[turn, :, :3] = w1[:, :, None] * v2 + (w2 * s1)[:, :, None] * axis + s1[:, :, None] * np.cross(axis, v2)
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
