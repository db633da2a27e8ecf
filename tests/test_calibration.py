"""Calibration: the measured-run format and its bad inputs, the model parameters, the replay, the CLI."""

import math
import subprocess
import sys

import numpy as np
import pytest

from rcbf.backends.mujoco.srv02 import MODEL_PATH
from rcbf.calibration.measured import read_measured, write_measured
from rcbf.calibration.params import load_spec, lumped_plant, read_start, write_model
from rcbf.cli.main import main
from rcbf.core.config import PAPER_K, PAPER_TAU, ConfigError

TS = 0.005


def _good(n=400, dt=TS):
    t = np.arange(n) * dt
    u = np.sin(2 * np.pi * 2 * t)
    counts = np.rint(200 * np.sin(2 * np.pi * 0.5 * t)).astype(int)
    return t, u, counts


def _write(path, header, rows):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def test_measured_run_round_trip_counts_to_radians(tmp_path):
    t, u, counts = _good()
    write_measured(tmp_path / "run.csv", t=t, u=u, counts=counts)
    run = read_measured(tmp_path / "run.csv", counts_per_rev=4096)
    # theta = 2 pi counts / counts_per_rev (the SRV02's 4096 counts a turn in quadrature)
    np.testing.assert_allclose(run.theta, 2 * np.pi * counts / 4096, rtol=0, atol=1e-15)
    assert run.quantum_rad == pytest.approx(2 * math.pi / 4096)
    np.testing.assert_allclose(run.t, t, atol=1e-9)


def test_documented_example_parses(tmp_path):
    # The README's example: a 1 kHz log of a 5 ms controller (u repeated 5 times), angle in counts.
    t = np.arange(1500) * 1e-3
    u = np.repeat(np.where(np.arange(300) % 40 < 20, 1.5, -1.5), 5)
    counts = np.rint(np.cumsum(u) * 0.05).astype(int)
    write_measured(tmp_path / "log.csv", t=t, u=u, counts=counts)
    text = (tmp_path / "log.csv").read_text().splitlines()
    assert text[0] == "t,u,counts"
    run = read_measured(tmp_path / "log.csv")
    assert run.n == 1500 and run.duration_s == pytest.approx(1.499)


@pytest.mark.parametrize("case, line, words", [
    ("nan", 5, "NaN"),
    ("inf", 5, "NaN or inf"),
    ("repeated", 5, "repeated"),
    ("backwards", 5, "backwards"),
    ("short", None, "at least 1 s"),
    ("slow", 5, "slower than the control rate"),
    ("constant", None, "constant"),
    ("degrees", 5, "degrees"),
    ("nocol", 1, "exactly one of the columns theta"),
])
def test_bad_measured_runs_name_file_and_line(tmp_path, case, line, words):
    t = np.arange(400) * TS
    u = np.sin(t * 9)
    th = 0.3 * np.sin(t * 3)
    rows = [[a, b, c] for a, b, c in zip(t, u, th, strict=True)]
    header = "t,u,theta"
    if case == "nan":
        rows[3][2] = "nan"
    elif case == "inf":
        rows[3][1] = "inf"
    elif case == "repeated":
        rows[3][0] = rows[2][0]
    elif case == "backwards":
        rows[3][0] = rows[2][0] - 0.001
    elif case == "short":
        rows = rows[:100]
    elif case == "slow":
        for r in rows[3:]:
            r[0] += 0.004
    elif case == "constant":
        for r in rows:
            r[1] = 2.0
    elif case == "degrees":
        for r in rows:
            r[2] = math.degrees(r[2])
        rows[3][2] = rows[2][2] + 4.0
    elif case == "nocol":
        header = "t,u,angle"
    path = _write(tmp_path / f"{case}.csv", header, rows)
    with pytest.raises(ConfigError) as ex:
        read_measured(path)
    msg = str(ex.value)
    assert words in msg
    assert f"{path}:{line}" in msg if line is not None else str(path) in msg
    assert "\n" not in msg


def test_written_gain_and_inertia_give_the_closed_form_plant(tmp_path):
    # K_scale k is a voltage factor: K = k K_shipped and tau unchanged (torque/volt x k, back-emf kept).
    # J_load + dJ: tau = (Jeq + dJ)/Bv at the same K. Expected from the shipped model's K, tau and Jeq.
    from rcbf.backends.mujoco.srv02 import derive_params

    p = derive_params()
    start = read_start(load_spec(str(MODEL_PATH)))
    k, dj = 0.85, 3e-5
    out = write_model(tmp_path / "m.xml", MODEL_PATH, {"K_scale": k, "J_load": start["J_load"] + dj})
    plant = lumped_plant(out)
    assert plant.K == pytest.approx(k * PAPER_K, rel=1e-5)  # 6 significant digits in the written XML
    assert plant.tau == pytest.approx(PAPER_TAU * (p.Jeq + dj) / p.Jeq, rel=1e-5)


def test_written_delay_and_friction_read_back(tmp_path):
    out = write_model(tmp_path / "m.xml", MODEL_PATH, {"delay": 0.004, "coulomb": 0.02, "damping": 0.006})
    back = read_start(load_spec(str(out)))
    assert back["delay"] == pytest.approx(0.004)
    assert back["coulomb"] == pytest.approx(0.02)
    assert back["damping"] == pytest.approx(0.006)


def test_replay_of_the_true_model_matches_its_run(tmp_path):
    # Data from a servo perturbed straight in its spec and by the backend's effects (an independent truth);
    # replaying the same values through the calibration's parametrisation must reproduce it to far below an
    # encoder count, and the shipped model must not.
    from rcbf.calibration.experiment import ExperimentSettings, design_experiment, run_plan
    from rcbf.calibration.measured import MeasuredRun
    from rcbf.calibration.replay import Replay
    from rcbf.calibration.truth import write_truth

    truth = write_truth(tmp_path, backlash=False)
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=10))
    traj = run_plan(plan, "mujoco", truth.model_path, dict(truth.effects), physics_dt_s=5e-4)
    run = MeasuredRun(**truth.columns(traj, true_angle=True), omega=None, source="x")
    start = read_start(load_spec(str(MODEL_PATH)))
    shipped = {k: v for k, v in start.items() if k != "am_per_volt"}
    with Replay([run], MODEL_PATH, start, 1e-3, 1.0) as rp:
        r_true = rp.residuals([{**shipped, **truth.values}])
        r_ship = rp.residuals([shipped])
    count = 2 * math.pi / 4096
    assert np.sqrt(np.mean(r_true**2)) < 0.1 * count
    assert np.sqrt(np.mean(r_ship**2)) > 5 * count


@pytest.mark.parametrize("argv, words", [
    (["--fit", "nope"], "unknown parameter 'nope'"),
    (["--fit", "damping", "--bound", "damping=0.1:0.2"], "outside its bounds"),
    (["--fit", "damping", "--set", "damping=0.01"], "either set or fitted"),
])
def test_calibrate_bad_arguments_exit_2_and_write_nothing(tmp_path, capsys, argv, words):
    t, u, counts = _good()
    write_measured(tmp_path / "run.csv", t=t, u=u, counts=counts)
    out = tmp_path / "cal.xml"
    code = main(["calibrate", str(tmp_path / "run.csv"), "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert words in err and err.count("\n") == 1
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_calibrate_bad_file_exit_2_one_line_subprocess(tmp_path):
    bad = _write(tmp_path / "bad.csv", "t,u,theta", [[0, 1, 0], [0.005, 1, "nan"]])
    out = tmp_path / "cal.xml"
    p = subprocess.run([sys.executable, "-m", "rcbf", "calibrate", str(bad), "--fit", "damping", "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert f"{bad}:3" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("effect", [{"inductance_H": 0.18e-3}, {"cogging_Nm": 1.77e-4}])
def test_motor_effects_keep_a_calibrated_amplifier_gain(tmp_path, effect):
    # rcbf calibrate writes K_scale k into the dcmotor as km/k, R'/k^2: torque per volt gear km/R' grows by k,
    # back-emf damping gear^2 km^2/R' stays. The inductance and cogging effects re-set the dcmotor block: they
    # must keep the model's constants, not the datasheet's (expected: k x the datasheet's Am, its B_emf).
    from rcbf.backends.mujoco.backend import MujocoBackend
    from rcbf.backends.mujoco.config import MujocoConfig
    from rcbf.backends.mujoco.srv02 import derive_params

    p = derive_params()
    am, b_emf = p.gear * p.motorconst / p.resistance_ohm, p.gear**2 * p.motorconst**2 / p.resistance_ohm
    k = 0.85
    cal = write_model(tmp_path / "cal.xml", MODEL_PATH, {"K_scale": k})
    model = MujocoBackend(MujocoConfig(model_path=cal, effects=effect)).model
    act = model.actuator("motor")
    resistance, km, gear = float(act.gainprm[0]), float(act.gainprm[1]), float(act.gear[0])
    assert gear * km / resistance == pytest.approx(k * am, rel=1e-5)  # 6 digits in the written XML
    assert gear**2 * km**2 / resistance == pytest.approx(b_emf, rel=1e-5)
    if "inductance_H" in effect:
        assert float(act.dynprm[0]) == pytest.approx(0.18e-3 / 2.6)  # L/Rm, the electrical time constant
    else:
        assert float(act.biasprm[0]) == pytest.approx(1.77e-4)


def test_written_rotor_inertia_reflects_by_gear_squared(tmp_path):
    # J_rotor is the dcmotor's armature, reflected to the load by gear^2: tau = (Jeq + (a - a0) G^2)/Bv, K kept.
    from rcbf.backends.mujoco.srv02 import derive_params

    p = derive_params()
    a0 = read_start(load_spec(str(MODEL_PATH)))["J_rotor"]
    a = 1.2 * a0
    out = write_model(tmp_path / "m.xml", MODEL_PATH, {"J_rotor": a})
    assert read_start(load_spec(str(out)))["J_rotor"] == pytest.approx(a, rel=1e-5)
    plant = lumped_plant(out)
    assert plant.K == pytest.approx(PAPER_K, rel=1e-5)
    assert plant.tau == pytest.approx(PAPER_TAU * (p.Jeq + (a - a0) * p.gear**2) / p.Jeq, rel=1e-5)


@pytest.mark.slow  # ~6 s alone, 15 s on the shared machine
def test_calibrate_cli_writes_model_json_and_report_with_its_trace(tmp_path, capsys):
    # Data from the shipped model with its damping x 1.3 (written straight into the spec), angle exact: one
    # parameter fitted; the HTML report has the toolbox's optimisation trace.
    import json

    import mujoco

    from rcbf.calibration.experiment import ExperimentSettings, design_experiment, measured_columns, run_plan

    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    damping = 1.3 * float(spec.joint("load_shaft").damping[0])
    spec.joint("load_shaft").damping = [damping, 0.0, 0.0]
    (tmp_path / "true.xml").write_text(spec.to_xml())
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=10))
    traj = run_plan(plan, "mujoco", str(tmp_path / "true.xml"), {}, physics_dt_s=1e-3)
    write_measured(tmp_path / "run.csv", **measured_columns(traj, None))
    out = tmp_path / "cal.xml"
    code = main(["calibrate", str(tmp_path / "run.csv"), "--fit", "damping", "--out", str(out), "--quiet",
                 "--plots", ""])
    assert code == 0, capsys.readouterr().err
    fit = json.loads(out.with_suffix(".json").read_text())["parameters"]["damping"]
    assert abs(fit["value"] - damping) <= fit["half_width_95"]
    html = (tmp_path / "cal-report" / "report.html").read_text()
    assert "Optimisation trace" in html


@pytest.mark.slow  # a 10 s truth run at 0.1 ms and three replays at 0.2 ms
def test_replay_of_the_true_backlash_model_with_lead_in_and_screen(tmp_path):
    # The true servo has 0.35 deg of play (the backend's own effect). With the lead-in and the chaotic segments
    # screened out, its own values replay it to far below an encoder count; the screen keeps most segments and
    # what it leaves out really is not reproducible (a 1e-8 change moves it by more than 1e-6 rad). This was an
    # expected failure until the true servo was written at full precision (a change of ~1e-7 in its values): its
    # first segment (no lead-in) replayed at 6.8e-4 rad RMS at 0.2 ms, now at 1.6e-4 (1e-12 at the truth's own
    # 0.1 ms): the impacts' timing still depends on the physics step, and this passes by that segment's luck.
    from rcbf.calibration.experiment import ExperimentSettings, design_experiment, run_plan
    from rcbf.calibration.measured import MeasuredRun
    from rcbf.calibration.replay import LEAD_IN_S, Replay
    from rcbf.calibration.truth import write_truth

    truth = write_truth(tmp_path, backlash=True)
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=10))
    traj = run_plan(plan, "mujoco", truth.model_path, dict(truth.effects), physics_dt_s=1e-4)
    run = MeasuredRun(**truth.columns(traj, true_angle=True), omega=None, source="x")
    start = read_start(load_spec(str(MODEL_PATH)))
    values = {**{k: v for k, v in start.items() if k != "am_per_volt"}, **truth.values}
    with Replay([run], MODEL_PATH, start, 2e-4, 1.0, lead_s=LEAD_IN_S) as rp:
        n_all = len(rp.segments)
        dropped = rp.screen(values)
        r = rp.residuals([values])
    count = 2 * math.pi / 4096
    assert len(dropped) <= n_all // 2
    assert np.sqrt(np.mean(r**2)) < 0.1 * count


def test_backlash_resting_on_few_segments_is_reported_as_not_pinned_down():
    # With gear play, segments whose replay is chaotic are left out; when they are the majority the report says
    # in plain words that the fitted backlash is not pinned down.
    from rcbf.calibration.calibrate import FitResult

    def result(n_kept, n_chaotic, structured=False):
        return FitResult(
            names=["backlash"], start={}, initial={"backlash": 4e-3}, values={"backlash": 5e-3},
            half_width={"backlash": 1e-4}, half_width_white={"backlash": 1e-4}, bounds={"backlash": (0.0, 0.08)},
            correlation=np.eye(1), rms_rad=4.5e-4, rms_start_rad=1e-3, rms_rel=0.01, noise_floor_rad=4.4e-4,
            whiteness_p=0.5, autocorr_lag1=0.1, structured=structured, iterations=5, converged=True, at_bound=[],
            indistinct=[], loose=[], fit_time_s=1.0, n_residuals=1000, n_segments=n_kept, physics_dt_s=2e-4,
            objective_trace=[], candidate_trace=[], n_chaotic=n_chaotic)

    assert any("not pinned down" in w for w in result(4, 6).warnings())
    assert not any("not pinned down" in w for w in result(6, 4).warnings())
    assert any("left out of the fit" in w for w in result(6, 4).warnings())
    assert any("backlash is not identified" in w for w in result(6, 4, structured=True).warnings())
    assert not any("backlash is not identified" in w for w in result(6, 4).warnings())
    # the play's values are never reported as trusted, even with a residual at the noise floor (measured: from
    # the pipeline at the truth's own physics step, damping 9 % off with a 0.2 % interval, the residual white)
    assert any("cannot be fully trusted" in w for w in result(6, 4).warnings())
    assert result(6, 4).to_dict()["intervals_trusted"] is False
    from dataclasses import replace
    rigid = replace(result(6, 0), names=["damping"], values={"damping": 5e-3, "backlash": 0.0})
    assert not rigid.has_play and not any("cannot be fully trusted" in w for w in rigid.warnings())
    assert replace(rigid, values={"damping": 5e-3, "backlash": 6e-3}).has_play  # play set, not fitted


def test_the_replay_delays_a_held_voltage_off_the_physics_grid_exactly():
    # A delay that does not fall on the 1 ms replay step (5.3 ms: 0.3 of a step): the replay's voltage keeps
    # the held voltage's impulse and first moment over every step. Against the closed form of the linear servo
    # (the shipped model is K/(s(tau s + 1)) to 1e-9 rad): the residual at the true delay is RK4's, and the
    # delay of least residual is the true one. The mean over each step alone left 6.8e-6 rad RMS here and moved
    # the delay of least residual by +4.3 us (the 40 s bench's 95 % interval is +-6 us).
    from scipy.optimize import minimize_scalar
    from test_mujoco_backend import exact_zoh_delayed

    from rcbf.calibration.measured import MeasuredRun
    from rcbf.calibration.replay import Replay
    from rcbf.core.config import PAPER_TS

    u = np.random.default_rng(3).uniform(-2.0, 2.0, 400)
    delay = 5.3e-3
    t = np.arange(u.size + 1) * PAPER_TS
    theta = np.concatenate([[0.0], exact_zoh_delayed(u, delay)[:, 0]])
    run = MeasuredRun(t, np.concatenate([u, [0.0]]), theta, None, "closed form")
    start = read_start(load_spec(str(MODEL_PATH)))
    values = {k: v for k, v in start.items() if k != "am_per_volt"}
    with Replay([run], str(MODEL_PATH), start, 1e-3, 1.0, 1) as rp:
        def cost(d: float) -> float:
            return float(np.sum(np.concatenate(rp.residual_by_segment({**values, "delay": d})) ** 2))

        assert math.sqrt(cost(delay) / rp.n_residuals) < 1e-6
        best = minimize_scalar(cost, bounds=(delay - 2e-4, delay + 2e-4), method="bounded",
                               options={"xatol": 1e-9}).x
    assert abs(best - delay) < 1e-6


def test_a_calibrated_twin_runs_the_delay_it_was_fitted_with(tmp_path):
    # The chain's two halves agree: a written model (delay 5.3 ms, off the physics grid; gain, damping) run
    # closed loop by the MuJoCo backend at the replay's 1 ms step, its log replayed through the calibration's
    # Replay at the written values. The backend's InputDelay and the replay's controls are two implementations
    # of one pure delay (measured 1.6e-9 rad RMS). No Coulomb friction: from rest, its stick-slip makes the first
    # segment's start velocity, estimated from the samples, matter beyond first order (2e-4 rad, delay or not).
    from rcbf.builder import RunSpec, simulate
    from rcbf.calibration.experiment import measured_columns
    from rcbf.calibration.replay import Replay

    values = {"delay": 5.3e-3, "K_scale": 0.9, "damping": 0.006}
    model = write_model(tmp_path / "twin.xml", MODEL_PATH, values)
    spec = RunSpec(controller="pd-cbf", backend="mujoco",
                   backend_options={"model_path": str(model), "physics_dt_s": 1e-3}).replace(duration_s=2.0)
    traj = simulate(spec)
    cols = measured_columns(traj, None, true_angle=True)
    write_measured(tmp_path / "log.csv", **cols)
    run = read_measured(tmp_path / "log.csv")
    start = read_start(load_spec(str(model)))
    assert start["delay"] == pytest.approx(5.3e-3)
    with Replay([run], str(model), start, 1e-3, 1.0, 1) as rp:
        res = np.concatenate(rp.residual_by_segment({k: v for k, v in start.items() if k != "am_per_volt"}))
    assert np.sqrt(np.mean(res**2)) < 1e-6


def test_the_joint_scan_finds_the_floor_of_a_diagonal_valley():
    # The residual of a narrow valley in which a later delay trades for less play, with its floor at
    # (5.1 ms, 6.2e-3 rad), as the gear play's objective has; scans of one parameter at a time, started at
    # (6.7 ms, 4.4e-3), would zigzag down it. The grid and its parabolas land on the floor to a fraction of
    # their spacing (0.25 ms; 19 % in the play).
    from rcbf.calibration.calibrate import scan_delay_and_mesh

    d_true, b_true = 5.1e-3, 6.2e-3

    class Valley:
        n_residuals = 1

        def residuals(self, sets):
            cols = []
            for v in sets:
                along = (v["delay"] - d_true) / 1e-3 + math.log(v["backlash"] / b_true) / 0.6
                across = (v["delay"] - d_true) / 1e-3 - math.log(v["backlash"] / b_true) / 0.6
                cols.append([1e-4 * math.sqrt(0.05 * along**2 + across**2 + 1e-6)])
            return np.array(cols).T

    d, b = scan_delay_and_mesh(Valley(), {"delay": 6.7e-3, "backlash": 4.4e-3}, "backlash", (0.0, 0.02),
                               (0.0, 0.08), lambda _: None)
    assert abs(d - d_true) < 0.1e-3
    assert abs(math.log(b / b_true)) < 0.1


def test_jackknife_matches_the_closed_form_of_a_linear_fit():
    # A linear least-squares problem in segments (r = X_j b - y_j, so J = X): each replicate of the jackknife is
    # then the least-squares solution without group j of segments, known in closed form (numpy's lstsq), and
    # with g groups the half-width is t(0.975, g - 1) sqrt((g - 1) / g sum (b_j - mean b)^2); one segment per
    # group, and grouped.
    import scipy.stats

    from rcbf.calibration.calibrate import _linear_jackknife

    rng = np.random.default_rng(3)
    n_seg, m = 7, 40
    xs = [np.stack([np.ones(m), rng.normal(size=m)], axis=1) * [1.0, 2.0] for _ in range(n_seg)]
    ys = [x @ [0.8, 0.006] + rng.normal(scale=0.05, size=m) + rng.normal(scale=0.05) for x in xs]

    def lstsq(keep):
        return np.linalg.lstsq(np.concatenate([xs[k] for k in keep]), np.concatenate([ys[k] for k in keep]),
                               rcond=None)[0]

    full = lstsq(range(n_seg))
    jac = np.concatenate(xs)
    res = jac @ full - np.concatenate(ys)
    for max_groups, groups in ((10, [[k] for k in range(n_seg)]), (3, [[0, 1, 2], [3, 4], [5, 6]])):
        half = _linear_jackknife(jac, res, [m] * n_seg, max_groups=max_groups)
        reps = np.array([lstsq([k for k in range(n_seg) if k not in g]) for g in groups])
        g = len(groups)
        expected = scipy.stats.t.ppf(0.975, g - 1) * np.sqrt((g - 1) / g * np.sum((reps - reps.mean(axis=0)) ** 2,
                                                                                  axis=0))
        np.testing.assert_allclose(half, expected, rtol=1e-9)
    assert _linear_jackknife(jac[:4 * m], res[:4 * m], [m] * 4) is None  # too few segments to say anything


@pytest.mark.parametrize("values", [
    {"K_scale": 0.850541236123, "damping": 0.0062244957123, "coulomb": 0.024323237123, "delay": 0.0049876995123,
     "backlash": 0.0060376367123, "J_load": 5.1234567123e-5},
    {"gear_stiffness": 5.02151234567, "J_rotor": 3.8311912345e-07, "K_scale": 1.0123456789},
])
def test_a_written_twin_holds_its_values_to_full_precision(tmp_path, values):
    # MuJoCo's XML writer keeps 6 significant digits; the twin must compile to the same numbers as the spec it
    # was written from (the fitted values), not to their 6-digit roundings.
    import mujoco

    from rcbf.calibration.params import apply_values

    path = write_model(tmp_path / "twin.xml", MODEL_PATH, values)
    spec = load_spec(str(MODEL_PATH))
    apply_values(spec, values, read_start(spec), with_delay=True)
    want, got = spec.compile(), mujoco.MjModel.from_xml_path(str(path))
    for field in ("dof_damping", "dof_frictionloss", "dof_armature", "body_mass", "body_inertia", "jnt_range",
                  "jnt_stiffness", "actuator_gainprm", "actuator_biasprm", "actuator_gear"):
        np.testing.assert_array_max_ulp(getattr(got, field), getattr(want, field), maxulp=4)
    written = read_start(load_spec(str(path)))
    for name, v in values.items():
        if name != "K_scale":  # K_scale reads back as 1: it is relative to the file it is read from
            assert written[name] == pytest.approx(v, rel=1e-14), name


def test_place_start_starts_a_resting_load_where_it_sits_in_the_play(tmp_path):
    # A load held at rest through a segment's lead-in (the experiment's voltage steps: Coulomb friction and the
    # PD hold) keeps its place in the gear play, which the encoder cannot see. Replayed at the truth's own values
    # and physics step, a segment started at that place follows the true angle exactly (to the solver's
    # rounding); started centred, a resting one does not. place_start must find the place for each. (20 s PRBS of
    # seed 2: three of its step-phase segments rest through their lead-in and are not chaotic.)
    from rcbf.calibration.experiment import ExperimentSettings, design_experiment, run_plan
    from rcbf.calibration.measured import MeasuredRun
    from rcbf.calibration.replay import LEAD_IN_S, Replay
    from rcbf.calibration.truth import write_truth

    truth = write_truth(tmp_path, backlash=True)
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=20, excitation="prbs", seed=2))
    traj = run_plan(plan, "mujoco", truth.model_path, dict(truth.effects), physics_dt_s=1e-4)
    run = MeasuredRun(**truth.columns(traj, true_angle=True), omega=None, source="x")
    start = read_start(load_spec(str(MODEL_PATH)))
    values = {**{k: v for k, v in start.items() if k != "am_per_volt"}, **truth.values}
    with Replay([run], MODEL_PATH, start, 1e-4, 1.0, lead_s=LEAD_IN_S) as rp:
        rp.screen(values)
        centred = np.array([np.sqrt(np.mean(r**2)) for r in rp.residual_by_segment(values)])
        moved = rp.place_start(values)
        placed = np.array([np.sqrt(np.mean(r**2)) for r in rp.residual_by_segment(values)])
        again = rp.place_start(values)
    count = 2 * math.pi / 4096
    assert np.max(centred) > 0.1 * count  # some segment starts off-centre and its centred replay misses
    assert moved >= 1 and again == 0
    assert np.all(placed <= centred * (1 + 1e-9))
    assert np.max(placed) < 1e-3 * count


def test_unseen_speed_is_the_slowest_motion_the_encoder_can_hide():
    # A load creeping at constant speed w through an encoder of q rad per count, sampled at 1 kHz: where the
    # reading holds one count over t_i +- VELOCITY_WINDOW_S the encoder cannot tell w from 0, and any speed below
    # q / (2 window) could cross no count edge in that window; where an edge falls inside it, the quadratic fit
    # sees the motion. Logged omega or angles without counts (quantum 0) hide nothing.
    from rcbf.calibration.measured import MeasuredRun
    from rcbf.calibration.replay import VELOCITY_WINDOW_S, unseen_speed

    q = 2 * math.pi / 4096
    t = np.arange(0.0, 1.0, 1e-3)
    w = 0.25 * q / (2 * VELOCITY_WINDOW_S)  # one count every 80 ms
    theta = q * np.floor(w * (t - 0.0005) / q + 0.5)  # edges half-way between samples
    run = MeasuredRun(t, np.zeros_like(t), theta, None, "x", q)
    edges = (np.arange(1, 13) - 0.5) * q / w + 0.0005  # the instants the reading steps up a count
    checked = [0, 0]
    for i in range(10, t.size - 10):
        gap = np.min(np.abs(edges - t[i]))
        if abs(gap - VELOCITY_WINDOW_S) < 1e-3:  # an edge by the window's end: which side is rounding
            continue
        hides = bool(gap > VELOCITY_WINDOW_S)
        checked[hides] += 1
        assert unseen_speed(run, i) == (pytest.approx(q / (2 * VELOCITY_WINDOW_S), rel=1e-12) if hides else 0.0)
    assert min(checked) > 100
    assert unseen_speed(MeasuredRun(t, 0 * t, theta, np.full_like(t, w), "x", q), 500) == 0.0
    assert unseen_speed(MeasuredRun(t, 0 * t, w * t, None, "x", 0.0), 500) == 0.0


def test_valley_point_finds_the_floor_along_the_least_determined_direction():
    # A linear least-squares problem r = A x - b with one direction much less determined than the other. Started
    # off its minimum along exactly that direction (between two grid points of the scan), the cost along the line
    # is a parabola, so the scan's three-point parabola lands on the minimum exactly (closed form: the least
    # squares, numpy's lstsq); started at the minimum, no point gains a 95 % interval's worth: None.
    from rcbf.calibration.calibrate import _valley_point

    rng = np.random.default_rng(5)
    m = 400
    q, _ = np.linalg.qr(rng.normal(size=(m, 2)))
    rot = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    a = q @ np.diag([1.0, 0.02]) @ rot.T  # singular values 1 and 0.02; the weak one along rot[:, 1]
    x_true = np.array([0.8, 0.006])
    scale = np.array([1.0, 0.01])
    b = a @ (x_true / scale) + 1e-3 * rng.normal(size=m)
    x_min = np.linalg.lstsq(a, b, rcond=None)[0] * scale

    class Linear:  # the part of a Replay that _valley_point uses
        def residuals(self, sets):
            return np.stack([a @ (np.array([s["k"], s["d"]]) / scale) - b for s in sets], axis=1)

    def value_sets(x):
        x = np.asarray(x, float).reshape(2, -1)
        return [{"k": x[0, c], "d": x[1, c]} for c in range(x.shape[1])]

    def jacobian(x, r):
        return a / scale[None, :]

    lo, hi = np.array([0.0, 0.0]), np.array([2.0, 0.02])
    weak = rot[:, 1] * scale
    start = x_min + 0.13 * weak / np.max(np.abs(weak) / np.maximum(np.abs(x_min), scale))
    found = _valley_point(Linear(), ["k", "d"], start, value_sets, jacobian, scale, lo, hi, lambda text: None)
    np.testing.assert_allclose(found, x_min, rtol=1e-9, atol=1e-12)
    assert _valley_point(Linear(), ["k", "d"], x_min, value_sets, jacobian, scale, lo, hi, lambda t: None) is None


def test_trend_minimum_finds_the_least_squares_through_impact_jumps(monkeypatch):
    # Three "segments" of a linear least-squares problem r_j = A_j x - b_j (so each segment's cost is exactly a
    # quadratic of x, and the sum's minimum is numpy's lstsq over all of them: the closed form). The third one
    # jumps, as an impact moved by a physics step does: wherever a fixed hash of x falls in the top 10 %, its
    # residual gets an extra 0.5 (its cost rises by ~15x). Started 1.5 intervals away, the trend minimum lands on
    # the closed form to the precision of the trimmed fit (the jumps all left out: exact), with a half-width that
    # holds it; with no jumps it is found as well; and a cost that curves down (a saddle) gives None.
    from rcbf.calibration.calibrate import SURFACE_BOXES, _trend_minimum

    rng = np.random.default_rng(11)
    sizes = (60, 50, 40)
    mats = [rng.normal(size=(m, 2)) for m in sizes]
    x_true = np.array([0.8, 0.3])
    vecs = [a @ x_true + 0.05 * rng.normal(size=a.shape[0]) for a in mats]
    x_min = np.linalg.lstsq(np.vstack(mats), np.concatenate(vecs), rcond=None)[0]

    class Segments:  # the part of a Replay that _trend_minimum uses
        def __init__(self, jumps: bool, saddle: bool = False):
            self.segments = [type("S", (), {"theta": np.zeros(m)})() for m in sizes]
            self.jumps, self.saddle = jumps, saddle

        def residuals(self, sets):
            cols = []
            for s in sets:
                x = np.array([s["k"], s["d"]])
                parts = [a @ x - b for a, b in zip(mats, vecs, strict=True)]
                # a saddle: one more residual whose square, 20 (1 + cos((d - 0.3) / 0.05)), curves down more
                # steeply in d (-8e3 at 0.3) than the rest curves up (A'A's entries are ~150), in either box
                parts[0] = np.append(parts[0][:-1], np.sqrt(20 * (1 + np.cos((x[1] - 0.3) / 0.05)))) \
                    if self.saddle else parts[0]
                if self.jumps and (np.sin(1e4 * x[0]) * np.cos(7e3 * x[1])) % 1.0 > 0.9:
                    parts[2] = parts[2] + 0.5
                cols.append(np.concatenate(parts))
            return np.stack(cols, axis=1)

    def value_sets(x):
        x = np.asarray(x, float).reshape(2, -1)
        return [{"k": x[0, c], "d": x[1, c]} for c in range(x.shape[1])]

    half = np.array([0.02, 0.02])
    start = x_min + 1.5 * half * np.array([1.0, -0.6])
    lo, hi = np.array([0.0, 0.0]), np.array([2.0, 2.0])
    for jumps in (True, False):
        found = _trend_minimum(Segments(jumps), ["k", "d"], start, half, value_sets, lo, hi, lambda t: None)
        assert found is not None
        assert np.all(np.abs(found.x - x_min) <= np.maximum(found.half_width, 1e-9))
        np.testing.assert_allclose(found.x, x_min, atol=1e-9)
        assert (found.n_trimmed > 0) == jumps
    assert _trend_minimum(Segments(False, saddle=True), ["k", "d"], x_min, half, value_sets, lo, hi,
                          lambda t: None) is None
    # Started 3 intervals away the minimum lies outside the first box (+-2) and inside the second (+-4): found
    # there, on the closed form, and only there.
    far = x_min + 3 * half * np.array([1.0, -0.6])
    found = _trend_minimum(Segments(False), ["k", "d"], far, half, value_sets, lo, hi, lambda t: None)
    assert found is not None and found.box == SURFACE_BOXES[1] == 2 * SURFACE_BOXES[0]
    np.testing.assert_allclose(found.x, x_min, atol=1e-9)
    monkeypatch.setattr("rcbf.calibration.calibrate.SURFACE_BOXES", SURFACE_BOXES[:1])
    assert _trend_minimum(Segments(False), ["k", "d"], far, half, value_sets, lo, hi, lambda t: None) is None
