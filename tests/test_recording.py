"""Recordings written through an explicit Rerun stream, read back with the Rerun SDK, compared to arrays."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from rcbf.cli.common import UsageError
from rcbf.cli.common import check_output_path as _check_output_path
from rcbf.core.trajectory import Trajectory
from rcbf.views import recording, servo3d
from rcbf.views.blueprint import _zoom
from rcbf.views.recording import (
    SERIES,
    open_recording,
    read_back,
    read_back_series,
    record_trajectory,
    save_recording,
)
from rcbf.views.series import _RUN_COLORED

# A servo-like MJCF of our own, so these tests do not depend on models/srv02.xml: a base box, a motor
# cylinder, and a load (bar box, disc cylinder, sphere, capsule, ellipsoid) on the hinge "load_shaft" (z).
MJCF = """
<mujoco model="mini_servo">
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom name="housing" type="box" size="0.05 0.04 0.03" rgba="0.3 0.3 0.35 1"/>
      <geom name="motor" type="cylinder" size="0.015 0.03" pos="0.03 0 -0.04" rgba="0.6 0.6 0.6 1"/>
      <body name="load" pos="0 0 0.04">
        <joint name="load_shaft" type="hinge" axis="0 0 1"/>
        <geom name="disc" type="cylinder" size="0.05 0.003" rgba="0.8 0.5 0.1 1"/>
        <geom name="bar" type="box" size="0.076 0.006 0.003" pos="0.0575 0 0.006" rgba="0.2 0.4 0.8 1"/>
        <geom name="tip" type="sphere" size="0.006" pos="0.13 0 0.006"/>
        <geom name="pin" type="capsule" size="0.003 0.01" pos="0 0 0.01"/>
        <geom name="nut" type="ellipsoid" size="0.01 0.008 0.004" pos="-0.01 0 0.01"/>
        <geom name="hidden" type="box" size="0.2 0.2 0.2" group="3"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

TS = 0.005
THETA_MAX = 1.14


@pytest.fixture
def model_path(tmp_path: Path) -> str:
    p = tmp_path / "mini_servo.xml"
    p.write_text(MJCF)
    return str(p)


def synthetic(
    n: int = 801, cbf: bool = True, seed: int = 0, controller: str = "rc-cbf", signals: dict | None = None
) -> Trajectory:
    """A trajectory with distinct, known values in every column (no simulation).

    theta reaches 1.18 rad, past THETA_MAX, so the violation is positive at some steps.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * TS
    r = 1.134 * np.sin(math.pi * t)
    theta = 1.04 * r - 0.05 * np.cos(3 * t)
    y = theta + 1e-3 * rng.standard_normal(n)
    u_nom = 5.0 * np.sin(2 * t) + rng.standard_normal(n)
    if cbf:
        u_upper = 3.0 + np.cos(t)
        u_lower = -3.0 - np.sin(t)
        u_upper[::7] = np.inf  # an unbounded side at some steps
        u_lower[::5] = -np.inf
    else:
        u_upper = np.full(n, np.inf)
        u_lower = np.full(n, -np.inf)
    u = np.clip(u_nom, u_lower, u_upper)
    return Trajectory(
        t=t,
        r=r,
        y=y,
        e=r - y,
        u_nom=u_nom,
        u=u,
        theta=theta,
        omega=np.gradient(theta, TS),
        omega_meas=np.gradient(y, TS),
        d=0.25 * np.sin(math.pi * t) + 0.25 * np.sin(2 * math.pi * t),
        u_rc=0.01 * rng.standard_normal(n),
        u_lower=u_lower,
        u_upper=u_upper,
        h_upper=THETA_MAX - theta,
        h_lower=theta + THETA_MAX,
        active_upper=u < u_nom,
        active_lower=u > u_nom,
        qp_status=np.where(rng.random(n) < 0.1, 1, 0) if cbf else np.full(n, -1),
        qp_infeasible=rng.random(n) < 0.05,
        qp_time_s=rng.random(n) * 2e-5 if cbf else np.zeros(n),
        theta_hold_min=theta - 0.01 * rng.random(n),
        theta_hold_max=theta + 0.01 * rng.random(n),
        omega_hold_min=np.gradient(theta, TS) - 0.1,
        omega_hold_max=np.gradient(theta, TS) + 0.1,
        ts=TS,
        theta_max_rad=THETA_MAX,
        amplitude_rad=1.134,
        period_s=2.0,
        n_planned=n,
        signals=signals or {},
        meta={
            "controller": controller,
            "backend": "linear",
            "reference": "sine",
            "amplitude_rad": 1.134,
            "period_s": 2.0,
            "ts": TS,
            "theta_max_rad": THETA_MAX,
            "disturbance": "paper",
        },
    )


def record_to(path: Path, runs: list[tuple[str, Trajectory]], model_path: str, **kw) -> None:
    """Record through an explicit stream (no rr.init) to ``path``."""
    rec = rr.RecordingStream("rcbf-test")
    rec.save(str(path))
    for prefix, traj in runs:
        record_trajectory(rec, traj, prefix, model_path=model_path, **kw)
    rec.flush()
    rec.disconnect()


@pytest.mark.parametrize("prefix", ["", "/rc-cbf", "/mujoco/rc"])
def test_series_equal_trajectory(tmp_path: Path, model_path: str, prefix: str) -> None:
    traj = synthetic()
    path = tmp_path / "run.rrd"
    record_to(path, [(prefix, traj)], model_path)
    series = read_back_series(path)
    arrays = traj.arrays()
    for sub, name, _, _ in SERIES:
        entity = f"{prefix}{sub}"
        assert entity in series, entity
        t, v = series[entity]
        expected = np.asarray(arrays[name], dtype=float)
        keep = np.isfinite(expected)  # infinite CBF bounds are not logged (documented)
        # sim_time is stored as integer nanoseconds: times agree to 1 ns; values are float64, exactly.
        np.testing.assert_allclose(t, traj.t[keep], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(v, expected[keep])


def test_paper_entity_paths_exact(tmp_path: Path, model_path: str) -> None:
    path = tmp_path / "run.rrd"
    record_to(path, [("", synthetic())], model_path)
    names = set(read_back(path))
    required = {
        "/signals/reference",
        "/signals/output",
        "/signals/error",
        "/signals/u_nom",
        "/signals/u",
        "/signals/disturbance",
        "/signals/u_rc",
        "/cbf/h_upper",
        "/cbf/h_lower",
        "/cbf/u_lower",
        "/cbf/u_upper",
        "/cbf/active_upper",
        "/cbf/active_lower",
        "/cbf/qp_time_s",
        "/cbf/qp_status",
    }
    assert required <= names


def test_no_cbf_bounds_not_logged(tmp_path: Path, model_path: str) -> None:
    path = tmp_path / "pd.rrd"
    traj = synthetic(cbf=False, controller="pd")
    record_to(path, [("/pd", traj)], model_path)
    got = read_back(path)
    assert "/pd/cbf/u_lower" not in got and "/pd/cbf/u_upper" not in got
    np.testing.assert_array_equal(got["/pd/cbf/qp_status"], np.full(traj.n_steps, -1.0))


def test_servo_geometry_and_poses(tmp_path: Path, model_path: str) -> None:
    n, max_frames = 801, 100
    traj = synthetic(n=n)
    path = tmp_path / "run.rrd"
    record_to(path, [("/rc", traj)], model_path, max_3d_frames=max_frames)
    store = RrdReader(str(path)).store()
    entities = {line.split()[0] for line in store.summary().splitlines()}
    # Each body's geoms are batched by kind, one labelled instance per geom, placed as the MJCF says.
    expected = {  # entity: {geom: (centre or capsule start in the body frame, size field, size)}
        "/rc/servo/base/boxes": {"housing": ([0, 0, 0], "half_sizes", [0.05, 0.04, 0.03])},
        "/rc/servo/base/cylinders": {"motor": ([0.03, 0, -0.04], "lengths", 0.06)},
        "/rc/servo/load/cylinders": {"disc": ([0, 0, 0], "radii", 0.05)},
        "/rc/servo/load/boxes": {"bar": ([0.0575, 0, 0.006], "half_sizes", [0.076, 0.006, 0.003])},
        "/rc/servo/load/ellipsoids": {
            "tip": ([0.13, 0, 0.006], "half_sizes", [0.006] * 3),
            "nut": ([-0.01, 0, 0.01], "half_sizes", [0.01, 0.008, 0.004]),
        },
        # A capsule (radius 3 mm, half length 10 mm at z = 10 mm) starts one half length below its centre.
        "/rc/servo/load/capsules": {"pin": ([0, 0, 0], "lengths", 0.02)},
    }
    for entity, geoms in expected.items():
        batch = store.stream().filter(content=entity).to_chunks()[0].to_record_batch()
        kind = next(c.split(":")[0] for c in batch.schema.names if c.endswith(":labels"))
        labels = batch.column(f"{kind}:labels").to_pylist()[0]
        assert sorted(labels) == sorted(geoms), entity  # group 3 ("hidden") is not drawn
        place = "translations" if kind == "Capsules3D" else "centers"
        centres = batch.column(f"{kind}:{place}").to_pylist()[0]
        for name, (centre, size_field, size) in geoms.items():
            i = labels.index(name)
            np.testing.assert_allclose(centres[i], centre, rtol=1e-6, atol=1e-9, err_msg=name)  # float32
            got = batch.column(f"{kind}:{size_field}").to_pylist()[0][i]
            np.testing.assert_allclose(got, size, rtol=1e-6, err_msg=name)  # float32 in Rerun
    assert "/rc/servo/load/pointer" in entities  # turns with the load, so a symmetric disc shows theta too
    # The limit rays (strips 1, 2) make the angle 2 theta_max about the shaft (z); the arc (strip 0) spans it.
    safe = store.stream().filter(content="/rc/servo/safe_set").to_chunks()[0].to_record_batch()
    arc, hi, lo = (np.asarray(s) for s in safe.column("LineStrips3D:strips").to_pylist()[0])
    ang = [math.atan2(*(p[-1] - p[0])[[1, 0]]) for p in (hi, lo)]
    assert math.isclose((ang[0] - ang[1]) % (2 * math.pi), 2 * THETA_MAX, abs_tol=1e-6)
    arc_ang = np.arctan2(arc[:, 1] - hi[0][1], arc[:, 0] - hi[0][0])
    np.testing.assert_allclose(arc_ang[[0, -1]], [ang[1], ang[0]], atol=1e-6)
    # The load's pose is temporal: at most max_frames rows, the rotation about z equals theta at those steps.
    chunks = [c for c in store.stream().filter(content="/rc/servo/load", has_timeline="sim_time")]
    assert chunks
    batch = chunks[0].to_record_batch()
    q = np.array([row[0] for row in batch.column("Transform3D:quaternion").to_pylist()])  # xyzw
    assert 1 <= len(q) <= max_frames
    stride = math.ceil(n / max_frames)
    theta = traj.theta[::stride][: len(q)]
    # A rotation by theta about +z is (0, 0, sin(theta/2), cos(theta/2)) in xyzw.
    np.testing.assert_allclose(q[:, 2], np.sin(theta / 2), atol=1e-6)
    np.testing.assert_allclose(q[:, 3], np.cos(theta / 2), atol=1e-6)
    # The base does not move: logged once, static.
    base = [c for c in store.stream().filter(content="/rc/servo/base")]
    assert base and all(c.is_static for c in base)


def test_missing_joint_raises(tmp_path: Path) -> None:
    p = tmp_path / "nojoint.xml"
    p.write_text(MJCF.replace('name="load_shaft"', 'name="other"'))
    rec = rr.RecordingStream("rcbf-test")
    rec.memory_recording()
    with pytest.raises(ValueError, match="load_shaft"):
        record_trajectory(rec, synthetic(n=10), "", model_path=str(p))


def test_save_recording_multiple_runs(tmp_path: Path, model_path: str) -> None:
    runs = [
        ("/pd", synthetic(seed=1, cbf=False)),
        ("/rc-cbf", synthetic(seed=2)),
        ("/mujoco/rc", synthetic(seed=3)),
    ]
    path = tmp_path / "all.rrd"
    save_recording(str(path), runs, model_path=model_path)
    got = read_back(path)
    for prefix, traj in runs:
        np.testing.assert_array_equal(got[f"{prefix}/signals/output"], traj.y)
        np.testing.assert_array_equal(got[f"{prefix}/signals/u"], traj.u)
    assert [p.name for p in tmp_path.iterdir() if p.suffix != ".xml"] == ["all.rrd"]  # no temporary left
    assert RrdReader(str(path)).blueprints()  # the default blueprint is stored beside the data


def test_save_overwrites_existing(tmp_path: Path, model_path: str) -> None:
    path = tmp_path / "run.rrd"
    path.write_bytes(b"old")
    traj = synthetic(n=50)
    save_recording(path, [("/a", traj)], model_path=model_path)
    np.testing.assert_array_equal(read_back(path)["/a/signals/reference"], traj.r)


@pytest.mark.parametrize("kind", ["missing_folder", "is_directory"])
def test_unwritable_path_raises_and_leaves_nothing(
    tmp_path: Path, model_path: str, kind: str, monkeypatch
) -> None:
    # Tests run as root, so permissions cannot make a folder unwritable: use a missing folder or a directory.
    target = tmp_path / "no" / "such" / "run.rrd" if kind == "missing_folder" else tmp_path / "adir"
    if kind == "is_directory":
        target.mkdir()
    calls = []
    monkeypatch.setattr(recording, "_record_run", lambda *a, **k: calls.append(a))
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(OSError):
        save_recording(str(target), [("/a", synthetic(n=10))], model_path=model_path)
    assert calls == []  # raised before any recording work
    with pytest.raises(UsageError):
        _check_output_path("--rerun", str(target))  # the CLI's check, made before simulating
    assert sorted(tmp_path.rglob("*")) == before
    if kind == "is_directory":
        assert list(target.iterdir()) == []


def test_no_partial_file_at_target_during_write(tmp_path: Path, model_path: str, monkeypatch) -> None:
    target = tmp_path / "run.rrd"
    seen: list[tuple[bool, list[str]]] = []
    real = recording._record_run  # what save_recording calls for each run

    def spy(rec, traj, prefix, *a, **k):
        real(rec, traj, prefix, *a, **k)
        rec.flush()
        seen.append((target.exists(), sorted(p.name for p in tmp_path.iterdir())))

    monkeypatch.setattr(recording, "_record_run", spy)
    save_recording(target, [("/a", synthetic(n=50)), ("/b", synthetic(n=50))], model_path=model_path)
    assert len(seen) == 2
    for exists, names in seen:
        assert not exists
        assert any(n.startswith(".run.rrd.") and n.endswith(".part") for n in names)
    assert target.exists()


def test_failure_midway_leaves_nothing(tmp_path: Path, model_path: str, monkeypatch) -> None:
    target = tmp_path / "run.rrd"

    def boom(*a, **k):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(recording, "_record_run", boom)
    with pytest.raises(RuntimeError):
        save_recording(target, [("/a", synthetic(n=10))], model_path=model_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mini_servo.xml"]


def test_duplicate_prefixes_rejected(tmp_path: Path, model_path: str) -> None:
    with pytest.raises(ValueError, match="distinct"):
        save_recording(
            tmp_path / "x.rrd", [("/a", synthetic(n=5)), ("a", synthetic(n=5))], model_path=model_path
        )
    assert list(tmp_path.glob("*.rrd*")) == []


def test_default_blueprint_builds() -> None:
    # Two runs: a tab each (the servo of that run beside its plots), then the "All runs" tab; the first is shown.
    root = recording.default_blueprint(["/pd", "/rc-cbf"]).root_container
    assert isinstance(root, rrb.Tabs) and root.active_tab == 0
    assert [tab.name for tab in root.contents] == ["pd", "rc-cbf", "All runs"]
    assert [tab.contents[0].origin for tab in root.contents[:2]] == ["/pd/servo", "/rc-cbf/servo"]


TILTED = """
<mujoco model="tilted">
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3" quat="0.9 0.1 0.3 0.2">
      <geom type="box" size="0.05 0.04 0.03"/>
      <body name="arm" pos="0.02 0.01 0.05" euler="10 20 30">
        <joint name="load_shaft" type="hinge" axis="0.3 -0.5 0.8" pos="0.01 0.02 -0.01" ref="0.4"/>
        <geom type="capsule" size="0.01 0.05" pos="0.05 0 0"/>
        <body name="tip" pos="0.1 0.02 0" quat="0.7 0.7 0 0">
          <geom type="ellipsoid" size="0.01 0.02 0.03"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_vectorised_poses_equal_mj_kinematics_every_frame(tmp_path: Path) -> None:
    import mujoco

    p = tmp_path / "tilted.xml"
    p.write_text(TILTED)
    model = mujoco.MjModel.from_xml_path(str(p))
    data = mujoco.MjData(model)
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "load_shaft")
    bodies = [1, 2, 3]
    theta = np.linspace(-3.0, 3.0, 97)
    pos, quat = servo3d._shaft_poses(model, data, jid, bodies, theta)
    for k, th in enumerate(theta):  # the reference: MuJoCo's own forward kinematics at each angle
        data.qpos[:] = model.qpos0
        data.qpos[model.jnt_qposadr[jid]] = th
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(pos[:, k], data.xpos[bodies], rtol=0, atol=1e-12)
        dots = np.abs(np.sum(quat[:, k] * data.xquat[bodies][:, [1, 2, 3, 0]], axis=1))  # q and -q: same pose
        np.testing.assert_allclose(dots, 1.0, rtol=0, atol=1e-12)
    # A recording from this model works end to end (tilted axis, offset anchor, nonzero qpos0).
    traj = synthetic(n=200)
    record_to(tmp_path / "tilted.rrd", [("", traj)], str(p))
    assert "/signals/output" in read_back(tmp_path / "tilted.rrd")


@pytest.mark.parametrize("n", [0, 1, 2])
def test_tiny_runs(tmp_path: Path, model_path: str, n: int) -> None:
    traj = synthetic(n=5).truncated(n)
    save_recording(tmp_path / "tiny.rrd", [("/a", traj)], model_path=model_path)
    got = read_back(tmp_path / "tiny.rrd")
    np.testing.assert_array_equal(got.get("/a/signals/u", np.empty(0)), traj.u)


def test_output_path_check_leaves_nothing(tmp_path: Path) -> None:
    _check_output_path("--rerun", str(tmp_path / "ok.rrd"))  # probes the folder with a temporary file
    assert list(tmp_path.iterdir()) == []


def _static_columns(store, entity: str) -> dict[str, list]:
    """Every static component of ``entity`` in a store, as Python lists by column name."""
    out = {}
    for chunk in store.stream().filter(content=entity).to_chunks():
        if chunk.is_static:
            batch = chunk.to_record_batch()
            out.update({n: batch.column(n).to_pylist() for n in batch.schema.names if ":" in n})
    return out


def test_series_legends_as_rerun_logs_them(tmp_path: Path, model_path: str) -> None:
    # The legends are sent as one hand-built Arrow batch: they must read back as Rerun's own rec.log would store them.
    traj = synthetic(n=20)
    record_to(tmp_path / "ours.rrd", [("/rc", traj)], model_path)
    rec = rr.RecordingStream("rcbf-test")
    rec.save(str(tmp_path / "reference.rrd"))
    for sub, name, legend, unit in SERIES:
        step = name in {"active_upper", "active_lower", "qp_status", "qp_infeasible"}
        rgb = recording.RUN_COLORS[0] if name in _RUN_COLORED else recording.COLORS.get(name)
        style = rr.SeriesLines(names=f"rc: {legend}" + (f" [{unit}]" if unit else ""),
                               colors=None if rgb is None else [rgb], widths=recording.WIDTHS.get(name),
                               interpolation_mode="StepAfter" if step else None)
        rec.log(f"/rc{sub}", style, static=True)
    rec.flush()
    rec.disconnect()
    ours = RrdReader(str(tmp_path / "ours.rrd")).store()
    reference = RrdReader(str(tmp_path / "reference.rrd")).store()
    for sub, *_ in SERIES:
        got = _static_columns(ours, f"/rc{sub}")
        assert got and got == _static_columns(reference, f"/rc{sub}"), sub
    assert _static_columns(ours, "/rc/signals/u")["SeriesLines:names"] == [["rc: applied voltage u [V]"]]


SHIPPED = Path(__file__).resolve().parents[1] / "recordings"
SHIPPED_RUNS = {  # file: run prefixes (README, "Rerun")
    "paper-mujoco-no_disturbance.rrd": {"/pd", "/pd-cbf", "/rc", "/rc-cbf"},
    "paper-mujoco-disturbance.rrd": {"/pd", "/pd-cbf", "/rc", "/rc-cbf"},
    "robustness-delay2-mujoco.rrd": {"/delay2-none", "/delay2-predictive", "/delay2-predictive-delay-rc-margin"},
}


SHIPPED_BUDGET = 5 * 2**20  # bytes, all shipped recordings together: each regeneration adds them to git history
SHIPPED_STEPS = 4000  # 20 s at Ts = 5 ms


def _steps(times: np.ndarray) -> np.ndarray:
    """The control steps k = t / Ts that sample times fall on (checked to be whole steps)."""
    k = np.rint(np.asarray(times) / TS).astype(int)
    np.testing.assert_allclose(times, k * TS, rtol=0, atol=1e-9)
    return k


def _stride_of(times: np.ndarray) -> int:
    """The decimation of a series sampled every ``stride`` steps from step 0 (asserted)."""
    k = _steps(times)
    stride = int(k[1] - k[0])
    np.testing.assert_array_equal(k, np.arange(0, SHIPPED_STEPS, stride))
    return stride


def test_shipped_recordings_open_with_layout_and_fit() -> None:
    files = sorted(SHIPPED.glob("*.rrd"))
    assert {f.name for f in files} == set(SHIPPED_RUNS)
    assert sum(f.stat().st_size for f in files) <= SHIPPED_BUDGET
    for f in files:
        assert RrdReader(str(f)).blueprints(), f.name
        series = read_back_series(f)
        assert {"/" + k.split("/")[1] for k in series} == SHIPPED_RUNS[f.name]
        for prefix in SHIPPED_RUNS[f.name]:
            expected = {f"{prefix}{sub}" for sub, *_ in SERIES if not sub.startswith("/cbf/u_")}
            expected |= {f"{prefix}/cbf/violation", f"{prefix}/cbf/limit_upper", f"{prefix}/cbf/limit_lower"}
            assert expected <= set(series), f.name
            # Decimated evenly from step 0, to no coarser than 50 ms (400 samples of the 20 s).
            stride = _stride_of(series[f"{prefix}/signals/output"][0])
            assert 1 <= stride <= 10
        names = {v["name"] for v in _blueprint_views(f).values()}
        assert "Output y of every run [rad]" in names  # the "All runs" tab
        tabs = _container_names(f)
        assert {p.strip("/") for p in SHIPPED_RUNS[f.name]} | {"All runs"} <= tabs


def test_shipped_recording_is_what_rcbf_recordings_makes_now() -> None:
    # A stale file (recorded before a change to the model or the controllers) fails here: rerun `rcbf recordings`.
    from rcbf.cli.figures import _runs

    shipped = read_back_series(SHIPPED / "paper-mujoco-disturbance.rrd")
    fresh = _runs("mujoco", "paper", 20.0, controllers=("rc-cbf",))["rc-cbf"]
    t, y = shipped["/rc-cbf/signals/output"]
    stride = _stride_of(t)
    k = _steps(t)
    np.testing.assert_allclose(y, fresh.y[k], rtol=0, atol=1e-9)  # the values at the steps kept, exactly
    t, u = shipped["/rc-cbf/signals/u"]
    np.testing.assert_allclose(u, fresh.u[_steps(t)], rtol=0, atol=1e-9)
    # The hold extremes of each window of ``stride`` steps: the extremes over the longer hold.
    t, lo = shipped["/rc-cbf/signals/theta_hold_min"]
    np.testing.assert_allclose(lo, [fresh.theta_hold_min[i : i + stride].min() for i in _steps(t)], atol=1e-9)
    t, hi = shipped["/rc-cbf/signals/theta_hold_max"]
    np.testing.assert_allclose(hi, [fresh.theta_hold_max[i : i + stride].max() for i in _steps(t)], atol=1e-9)


def test_correction_and_period_series(tmp_path: Path, model_path: str) -> None:
    traj = synthetic(n=801)  # period 2 s at Ts = 5 ms: 400 samples, so two complete periods
    record_to(tmp_path / "run.rrd", [("/rc", traj)], model_path)
    series = read_back_series(tmp_path / "run.rrd")
    t, v = series["/rc/cbf/correction"]
    np.testing.assert_array_equal(v, traj.u - traj.u_nom)
    np.testing.assert_allclose(t, traj.t, rtol=0, atol=1e-9)
    t, v = series["/rc/periods/max_abs_error"]
    np.testing.assert_allclose(t, [2.0, 4.0], rtol=0, atol=1e-9)  # at the end of each complete period
    np.testing.assert_array_equal(v, [np.max(np.abs(traj.e[:400])), np.max(np.abs(traj.e[400:800]))])
    t, v = series["/rc/periods/max_abs_u_rc"]
    np.testing.assert_array_equal(v, [np.max(np.abs(traj.u_rc[:400])), np.max(np.abs(traj.u_rc[400:800]))])
    assert {"/rc/periods/rms_error", "/rc/periods/max_violation"} <= set(series)


MESHED = """
<mujoco model="meshed">
  <asset>
    <mesh name="tet" vertex="0 0 0  0.02 0 0  0 0.02 0  0 0 0.02"/>
  </asset>
  <worldbody>
    <body name="load">
      <joint name="load_shaft" type="hinge" axis="0 0 1"/>
      <geom name="disc" type="cylinder" size="0.05 0.003"/>
      <geom name="cylinders" type="mesh" mesh="tet" pos="0.03 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_mesh_geoms_get_their_own_entity(tmp_path: Path) -> None:
    # A mesh named like a batched kind must not share (and move) the batched primitives' entity.
    p = tmp_path / "meshed.xml"
    p.write_text(MESHED)
    record_to(tmp_path / "m.rrd", [("", synthetic(n=20))], str(p))
    store = RrdReader(str(tmp_path / "m.rrd")).store()
    mesh = _static_columns(store, "/servo/load/meshes/cylinders")
    # MuJoCo stores a mesh about its own inertial frame; placed by the entity's transform, the vertices land
    # where the MJCF puts them: the four vertices shifted by pos = (0.03, 0, 0).
    import mujoco

    x, y, z, w = mesh["Transform3D:quaternion"][0][0]
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.array([w, x, y, z]))
    rot = rot.reshape(3, 3)
    placed = np.asarray(mesh["Mesh3D:vertex_positions"][0]) @ rot.T + mesh["Transform3D:translation"][0][0]
    expected = np.array([[0.03, 0, 0], [0.05, 0, 0], [0.03, 0.02, 0], [0.03, 0, 0.02]])
    assert len(placed) == 4
    for v in expected:  # the same set of points, in any order (float32 in Rerun)
        assert np.min(np.linalg.norm(placed - v, axis=1)) < 1e-6, v
    cylinders = _static_columns(store, "/servo/load/cylinders")
    assert cylinders["Cylinders3D:labels"] == [["disc"]] and "Transform3D:translation" not in cylinders


# ------------------------------------------------------------------ safety between samples, user series, layout


def _rgba(rgb: tuple[int, ...]) -> int:
    """Rerun's packed colour 0xRRGGBBAA of an RGB (opaque) or RGBA tuple."""
    r, g, b, a = (*rgb, 255) if len(rgb) == 3 else rgb
    return (r << 24) | (g << 16) | (b << 8) | a


def _blueprint_store(path: Path):
    reader = RrdReader(str(path))
    entries = reader.blueprints()
    assert len(entries) == 1  # one layout per file, sent once the runs are known
    return reader.store(store=entries[0])


def _blueprint_views(path: Path) -> dict[str, dict]:
    """Every view of the file's blueprint by id: name, class, legend corner/visibility, axis ranges, contents."""
    views: dict[str, dict] = {}
    for chunk in _blueprint_store(path).stream().to_chunks():
        parts = chunk.entity_path.strip("/").split("/")
        if parts[0] != "view":
            continue
        batch = chunk.to_record_batch()
        cols = {n: batch.column(n).to_pylist()[-1] for n in batch.schema.names if ":" in n}
        view = views.setdefault(parts[1], {})
        if len(parts) == 2:
            view["name"] = cols["ViewBlueprint:display_name"][0]
            view["class"] = cols["ViewBlueprint:class_identifier"][0]
        elif parts[2] == "PlotLegend":
            view["corner"], view["legend_visible"] = cols["PlotLegend:corner"][0], cols["PlotLegend:visible"][0]
        elif parts[2] == "ScalarAxis":
            view["y_range"] = cols["ScalarAxis:range"][0]
        elif parts[2] == "TimeAxis":
            view["time_range"] = cols["TimeAxis:view_range"][0]
        elif parts[2] == "ViewContents":
            view["contents"] = cols["ViewContents:query"]
    return views


def _container_names(path: Path) -> set[str]:
    names = set()
    for chunk in _blueprint_store(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path.startswith("/container/") and "ContainerBlueprint:display_name" in batch.schema.names:
            names.update(n for row in batch.column("ContainerBlueprint:display_name").to_pylist() for n in row or [])
    return names


def test_hold_extremes_and_violation_read_back(tmp_path: Path, model_path: str) -> None:
    traj = synthetic()
    record_to(tmp_path / "run.rrd", [("/rc", traj)], model_path)
    series = read_back_series(tmp_path / "run.rrd")
    for name in ("theta_hold_min", "theta_hold_max"):
        t, v = series[f"/rc/signals/{name}"]
        np.testing.assert_allclose(t, traj.t, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(v, getattr(traj, name))
    # The continuous-time violation: how far |theta| left the safe set anywhere in the hold, 0 inside it.
    peak = np.max(np.abs(np.stack([traj.theta_hold_min, traj.theta_hold_max, traj.theta])), axis=0)
    expected = np.maximum(peak - THETA_MAX, 0.0)
    assert (expected > 0).any() and (expected == 0).any()  # both cases occur in this run
    t, v = series["/rc/cbf/violation"]
    np.testing.assert_allclose(t, traj.t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(v, expected)
    # The limits: +-theta_max at the first and last instants, drawn as lines beside theta.
    for entity, sign in (("/rc/cbf/limit_upper", 1.0), ("/rc/cbf/limit_lower", -1.0)):
        t, v = series[entity]
        np.testing.assert_allclose(t, traj.t[[0, -1]], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(v, [sign * THETA_MAX] * 2)
    store = RrdReader(str(tmp_path / "run.rrd")).store()
    lo, hi = _static_columns(store, "/rc/signals/theta_hold_min"), _static_columns(store, "/rc/signals/theta_hold_max")
    assert lo["SeriesLines:names"] == hi["SeriesLines:names"] == [["rc: true angle, min/max over the hold [rad]"]]
    assert lo["SeriesLines:colors"] == hi["SeriesLines:colors"]  # one legend entry, one colour
    up, down = _static_columns(store, "/rc/cbf/limit_upper"), _static_columns(store, "/rc/cbf/limit_lower")
    assert up["SeriesLines:names"] == down["SeriesLines:names"]
    assert up["SeriesLines:colors"] == down["SeriesLines:colors"]


def test_no_limits_without_a_safe_set(tmp_path: Path, model_path: str) -> None:
    traj = replace(synthetic(n=50), theta_max_rad=math.inf)
    record_to(tmp_path / "run.rrd", [("", traj)], model_path)
    got = read_back(tmp_path / "run.rrd")
    assert "/cbf/limit_upper" not in got and "/cbf/limit_lower" not in got
    np.testing.assert_array_equal(got["/cbf/violation"], np.zeros(50))


def test_user_signals_read_back(tmp_path: Path, model_path: str) -> None:
    n = 801
    barrier = 0.9 - np.sin(np.arange(n) * 0.01) ** 2
    traj = synthetic(n=n)
    traj = replace(traj, signals={"my_barrier": barrier, "h(x) 2": -barrier, "u_rc": traj.u_rc.copy()})
    record_to(tmp_path / "run.rrd", [("/mine", traj)], model_path)
    series = read_back_series(tmp_path / "run.rrd")
    t, v = series["/mine/user/my_barrier"]
    np.testing.assert_allclose(t, traj.t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(v, barrier)
    np.testing.assert_array_equal(series["/mine/user/h_x__2"][1], -barrier)  # entity name made safe
    assert "/mine/user/u_rc" not in series  # the same as /signals/u_rc: not logged twice
    store = RrdReader(str(tmp_path / "run.rrd")).store()
    assert _static_columns(store, "/mine/user/my_barrier")["SeriesLines:names"] == [["mine: my_barrier"]]
    assert _static_columns(store, "/mine/user/h_x__2")["SeriesLines:names"] == [["mine: h(x) 2"]]


def test_user_signal_of_wrong_length_raises(tmp_path: Path, model_path: str) -> None:
    traj = replace(synthetic(n=20), signals={"short": np.zeros(19)})
    with pytest.raises(ValueError, match="short"):
        save_recording(tmp_path / "run.rrd", [("/a", traj)], model_path=model_path)
    assert not (tmp_path / "run.rrd").exists()


def test_own_series_through_open_recording(tmp_path: Path, model_path: str) -> None:
    # The module docstring's second way: log beside the run on the stream open_recording yields.
    traj = synthetic(n=200)
    energy = 0.5 * traj.omega**2
    with open_recording(tmp_path / "run.rrd", ["/mine"], model_path=model_path) as add:
        add("/mine", traj)
        add.rec.send_columns("/mine/user/energy", indexes=[rr.TimeColumn("sim_time", duration=traj.t)],
                             columns=rr.Scalars.columns(scalars=energy))
    t, v = read_back_series(tmp_path / "run.rrd")["/mine/user/energy"]
    np.testing.assert_allclose(t, traj.t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(v, energy)
    signals = [v for v in _blueprint_views(tmp_path / "run.rrd").values() if v["name"].startswith("Controller")]
    assert len(signals) == 1 and signals[0]["contents"] == ["/mine/user/**"]  # the view that shows them


def test_blueprint_legends_beside_the_data(tmp_path: Path, model_path: str) -> None:
    traj = synthetic(n=801)
    save_recording(tmp_path / "run.rrd", [("/rc", traj)], model_path=model_path)
    views = _blueprint_views(tmp_path / "run.rrd")
    plots = [v for v in views.values() if v["class"] == "TimeSeries"]
    assert len(plots) >= 12
    right_top = rrb.components.Corner2D.RightTop.value
    t0_ns, t1_ns = 0, round(traj.t[-1] * 1e9)
    for v in plots:
        assert (v["corner"], v["legend_visible"]) == (right_top, True), v["name"]
        # The time axis starts with the run and runs on past its end: the legend sits in that margin.
        start, end = v["time_range"]["start"], v["time_range"]["end"]
        assert start == t0_ns and end > t1_ns + 0.2 * (t1_ns - t0_ns), v["name"]
    zoom = [v for v in plots if "zoomed" in v["name"]]
    assert len(zoom) == 1 and zoom[0]["contents"] == ["/rc/signals/error"]
    steady = np.max(np.abs(traj.e[400:]))  # the second half of the run
    np.testing.assert_allclose(zoom[0]["y_range"], [-1.25 * steady, 1.25 * steady], rtol=1e-12)
    angle = next(v for v in plots if v["name"].startswith("Angle"))
    assert {"/rc/signals/theta", "/rc/signals/theta_hold_min", "/rc/signals/theta_hold_max", "/rc/cbf/limit_upper",
            "/rc/cbf/limit_lower"} <= set(angle["contents"])


def test_series_colours(tmp_path: Path, model_path: str) -> None:
    runs = [("/pd", synthetic(seed=1, cbf=False)), ("/rc-cbf", synthetic(seed=2)), ("/rc", synthetic(seed=3))]
    save_recording(tmp_path / "all.rrd", runs, model_path=model_path)
    store = RrdReader(str(tmp_path / "all.rrd")).store()

    def colour(entity: str) -> int:
        return _static_columns(store, entity)["SeriesLines:colors"][0][0]

    # The voltages: u_nom orange, u sky blue, the CBF bounds bluish green and reddish purple (Okabe-Ito).
    expected = {"/signals/u_nom": (230, 159, 0), "/signals/u": (86, 180, 233), "/cbf/u_lower": (0, 158, 115),
                "/cbf/u_upper": (204, 121, 167)}
    got = {sub: colour(f"/rc-cbf{sub}") for sub in expected}
    assert got == {sub: _rgba(rgb) for sub, rgb in expected.items()}
    assert len(set(got.values())) == 4
    # The series overlaid in "All runs" have one colour per run.
    for sub in ("/signals/output", "/signals/error", "/cbf/violation"):
        assert len({colour(f"{p}{sub}") for p, _ in runs}) == 3, sub
    # Within the angle view no two legends share a colour.
    angle = [colour(f"/rc-cbf{sub}") for sub in ("/signals/reference", "/signals/output", "/signals/theta",
                                                 "/signals/theta_hold_min", "/cbf/limit_upper")]
    assert len(set(angle)) == 5


def test_several_runs_get_a_tab_each_and_all_runs(tmp_path: Path, model_path: str) -> None:
    runs = [("/pd", synthetic(seed=1, cbf=False)), ("/rc-cbf", synthetic(seed=2))]
    runs[0] = (runs[0][0], replace(runs[0][1], e=runs[0][1].e * 3))  # the larger steady-state error
    save_recording(tmp_path / "two.rrd", runs, model_path=model_path)
    assert {"pd", "rc-cbf", "All runs"} <= _container_names(tmp_path / "two.rrd")
    views = list(_blueprint_views(tmp_path / "two.rrd").values())
    # Each run's tab shows that run alone.
    for p, _ in runs:
        angle = [v for v in views if v["name"].startswith("Angle") and v["contents"][0].startswith(p + "/")]
        assert len(angle) == 1 and all(c.startswith(p + "/") for c in angle[0]["contents"])
    compare = next(v for v in views if v["name"].startswith("Tracking error e of every run"))
    assert compare["contents"] == ["/pd/signals/error", "/rc-cbf/signals/error"]
    steady = max(np.max(np.abs(traj.e[400:])) for _, traj in runs)
    np.testing.assert_allclose(compare["y_range"], [-1.25 * steady, 1.25 * steady], rtol=1e-12)


def test_blueprint_without_runs_builds() -> None:
    # One run fills the window: its servo beside its plots, no tabs.
    root = recording.default_blueprint(["/pd"]).root_container
    assert isinstance(root, rrb.Horizontal) and root.name == "pd"
    servo = root.contents[0]
    assert isinstance(servo, rrb.Spatial3DView) and servo.origin == "/pd/servo"
    assert _zoom(0.0) == (-0.02, 0.02)  # no run known: +-20 mrad


def test_max_samples_decimates_keeping_the_extremes(tmp_path: Path, model_path: str) -> None:
    n, m = 801, 100
    traj = synthetic(n=n)
    traj = replace(traj, qp_status=np.zeros(n, dtype=int))  # constant: thinned to its ends
    save_recording(tmp_path / "small.rrd", [("/rc", traj)], model_path=model_path, max_samples=m)
    series = read_back_series(tmp_path / "small.rrd")
    stride = math.ceil(n / m)  # 9 steps per sample
    starts = np.arange(0, n, stride)
    t, y = series["/rc/signals/output"]
    np.testing.assert_allclose(t, traj.t[starts], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(y, traj.y[starts])  # the values at the steps kept
    windows = [slice(i, i + stride) for i in starts]
    for name, reduce in (("theta_hold_min", np.min), ("theta_hold_max", np.max)):
        expected = [reduce(getattr(traj, name)[w]) for w in windows]  # the extremes over each longer hold
        np.testing.assert_array_equal(series[f"/rc/signals/{name}"][1], expected)

    def kept(times: np.ndarray) -> np.ndarray:
        """Which windows a thinned series kept (a sample per window start, some dropped)."""
        return np.searchsorted(traj.t[starts], times - 1e-12)

    peak = np.max(np.abs(np.stack([traj.theta_hold_min, traj.theta_hold_max, traj.theta])), axis=0)
    violation = np.array([np.maximum(peak - THETA_MAX, 0.0)[w].max() for w in windows])
    t, v = series["/rc/cbf/violation"]  # thinned where it stays 0, so compare where kept ...
    np.testing.assert_array_equal(v, violation[kept(t)])
    np.testing.assert_allclose(np.interp(traj.t[starts], t, v), violation, rtol=0, atol=1e-15)  # ... and the line
    t, active = series["/rc/cbf/active_upper"]  # set if set at any step of the window
    flags = np.array([traj.active_upper[w].any() for w in windows], dtype=float)
    np.testing.assert_array_equal(active, flags[kept(t)])
    t, status = series["/rc/cbf/qp_status"]  # constant: its first and last samples only
    np.testing.assert_allclose(t, traj.t[starts][[0, -1]], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(status, [0.0, 0.0])
    t, _ = series["/rc/periods/max_abs_error"]
    np.testing.assert_allclose(t, [2.0, 4.0], rtol=0, atol=1e-9)  # the period series stay complete
    with pytest.raises(ValueError, match="max_samples"):
        save_recording(tmp_path / "bad.rrd", [("/rc", traj)], model_path=model_path, max_samples=0)
