"""Calibration end to end against servos rcbf does not know (slow: each fit takes a minute or more)."""

import json
import math

import numpy as np
import pytest

from rcbf.backends.mujoco.srv02 import MODEL_PATH, PHYSICS_DT_S
from rcbf.builder import RunSpec, build
from rcbf.calibration.calibrate import FitSettings, calibrate, replay_rms
from rcbf.calibration.experiment import ExperimentSettings, design_experiment, run_plan
from rcbf.calibration.measured import read_measured, write_measured
from rcbf.calibration.params import lumped_plant, write_model
from rcbf.calibration.truth import PLAY_TRUTH_DT_S, StribeckMujoco, write_truth
from rcbf.cli.main import main
from rcbf.core.config import PAPER_K, Scenario

pytestmark = pytest.mark.slow
ENC = {"encoder_cpr": 4096}
# docs/calibration.md states these: the fitted value within 3 % of the truth (0.25 ms for the delay)
TOLERANCE_REL, DELAY_TOLERANCE_S = 0.03, 2.5e-4


def _experiment(tmp_path, truth, duration, extra=None, name="exp", truth_dt_s=PHYSICS_DT_S):
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=duration))
    # The "real" servo simulated at the fine 0.1 ms step (the default before --physics-dt auto): at the auto
    # step, Coulomb friction's soft constraint behaves differently enough to bias K_scale by 0.5 %.
    traj = run_plan(plan, "mujoco", truth.model_path, {**truth.effects, **ENC, **(extra or {})},
                    physics_dt_s=truth_dt_s)
    write_measured(tmp_path / f"{name}.csv", **truth.columns(traj, 4096))
    return read_measured(tmp_path / f"{name}.csv")


def test_fit_recovers_the_perturbed_servo_and_validates_5x(tmp_path):
    truth = write_truth(tmp_path, backlash=False)
    run = _experiment(tmp_path, truth, 20)
    fit = ("K_scale", "damping", "coulomb", "delay")
    res, rp = calibrate([run], str(MODEL_PATH), FitSettings(fit=fit, fixed={"J_load": truth.values["J_load"]}))
    rp.close()
    _check_fit(res, truth, fit)
    assert not res.structured and res.converged and not res.at_bound
    held = build(RunSpec(controller="pd-cbf", backend="mujoco", backend_options={"model_path": truth.model_path},
                         effects={**truth.effects, **ENC}, scenario=Scenario(duration_s=6))).simulate()
    write_measured(tmp_path / "held.csv", **truth.columns(held, 4096))
    cal = write_model(tmp_path / "cal.xml", MODEL_PATH, {"J_load": truth.values["J_load"],
                                                         **{n: res.values[n] for n in fit}})
    val = [read_measured(tmp_path / "held.csv")]
    rms_cal, a = replay_rms(val, str(cal))
    rms_ship, b = replay_rms(val, str(MODEL_PATH))
    a.close()
    b.close()
    assert rms_ship >= 5 * rms_cal


def _check_fit(res, truth, fit):
    for n in fit:
        v, h, tv = res.values[n], res.half_width[n], truth.values[n]
        assert abs(v - tv) <= h, (n, v, h, tv)
        tol = DELAY_TOLERANCE_S if n == "delay" else TOLERANCE_REL * abs(tv)
        assert abs(v - tv) <= tol, (n, v, tv)


@pytest.mark.parametrize("stiffness", [5.0, 10.0])
def test_fit_recovers_a_compliant_gear(tmp_path, stiffness):
    # A servo whose gear mesh is a spring (the backend's gear_stiffness effect: the disc's resonance at 50 and
    # 71 Hz, in and above the experiment's band) besides the perturbed gain, damping, friction and delay: five
    # parameters fitted, each inside its interval and within the tolerance docs/calibration.md states.
    truth = write_truth(tmp_path, backlash=False, stiffness_Nm_per_rad=stiffness)
    run = _experiment(tmp_path, truth, 20)
    fit = ("K_scale", "damping", "coulomb", "delay", "gear_stiffness")
    res, rp = calibrate([run], str(MODEL_PATH), FitSettings(fit=fit, fixed={"J_load": truth.values["J_load"]}))
    rp.close()
    _check_fit(res, truth, fit)
    assert not res.structured and res.converged and not res.at_bound


def test_fit_recovers_gear_play(tmp_path):
    # The perturbed servo with 0.35 deg of gear play (40 % above rcbf's default, where the fit starts): gain,
    # damping, friction, delay and backlash fitted on 20 s (12-15 minutes), the segments whose replay is chaotic
    # left out, the others' load placed in the play (and in speed where the encoder saw no motion), and the fit
    # moved to the minimum of the cost's trend. What docs/calibration.md claims with play: the residual at the
    # encoder's floor (not structured), every value inside its interval (on this draw; all 3 draws measured on
    # this code there), the gain, friction and the delay within the 3 % / 0.25 ms tolerance; each interval at
    # least the jackknife's half-width plus the optimiser's and the numerics' parts; and the report saying its
    # intervals are approximate. Not claimed, so not tested: damping and the play within 3 % (earlier code: 4.3
    # and 4.6 % off on other draws).
    truth = write_truth(tmp_path, backlash=True)
    run = _experiment(tmp_path, truth, 20, truth_dt_s=PLAY_TRUTH_DT_S)
    res, rp = calibrate([run], str(MODEL_PATH), FitSettings(fit=PLAY_FIT, fixed={"J_load": truth.values["J_load"]}))
    rp.close()
    for n in PLAY_FIT:
        parts = res.half_width_jackknife[n] + res.half_width_optimizer[n] + res.half_width_numerics[n]
        assert res.half_width[n] >= parts > 0
    for n in PLAY_FIT:
        assert abs(res.values[n] - truth.values[n]) <= res.half_width[n], (n, res.values[n], truth.values[n])
    for n in ("K_scale", "coulomb", "delay"):
        tol = DELAY_TOLERANCE_S if n == "delay" else TOLERANCE_REL * truth.values[n]
        assert abs(res.values[n] - truth.values[n]) <= tol, (n, res.values[n], truth.values[n])
    assert not res.structured and res.rms_rad <= 1.5 * res.noise_floor_rad
    assert res.converged and not res.at_bound
    assert not res.to_dict()["intervals_trusted"]
    assert res.to_dict()["trend_minimum"]["points"] == 65  # the final refit moved to the trend's minimum
    assert any("cannot be fully trusted" in w for w in res.warnings())


PLAY_FIT = ("K_scale", "damping", "coulomb", "delay", "backlash")


def test_place_start_finds_the_speed_a_resting_encoder_hides(tmp_path):
    # 20 s PRBS of seed 4 on the servo with play, read through the 4096-count encoder: three step-phase segments
    # start with the load creeping (0.047, -0.008 and 0.044 rad/s) while the count holds, so their velocity
    # estimate is 0. With play that speed decides where the load meets a tooth. Replayed at the truth's own
    # values and physics step, placed in the play only, such a segment misses by more than the encoder's floor
    # (q / sqrt(12): rounding is all that is left at the true values); with its unseen speed placed too, none
    # does. (Only the step phase is replayed: the run cut from 16 s.)
    from dataclasses import replace

    from rcbf.calibration.params import load_spec, read_start
    from rcbf.calibration.replay import LEAD_IN_S, Replay

    truth = write_truth(tmp_path, backlash=True)
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=20, excitation="prbs", seed=4))
    traj = run_plan(plan, "mujoco", truth.model_path, {**truth.effects, **ENC}, physics_dt_s=PLAY_TRUTH_DT_S)
    write_measured(tmp_path / "exp.csv", **truth.columns(traj, 4096))
    run = read_measured(tmp_path / "exp.csv")
    keep = run.t >= 16.0 - 1e-9  # on the full run's 1 s segment grid
    run = replace(run, t=run.t[keep], u=run.u[keep], theta=run.theta[keep])
    start = read_start(load_spec(str(MODEL_PATH)))
    values = {**{k: v for k, v in start.items() if k != "am_per_volt"}, **truth.values}
    floor = run.quantum_rad / math.sqrt(12)
    rms = {}
    for label, hide in (("place only", False), ("place and speed", True)):
        with Replay([run], MODEL_PATH, start, PLAY_TRUTH_DT_S, 1.0, lead_s=LEAD_IN_S) as rp:
            if not hide:
                rp.segments = [replace(sg, unseen_speed=0.0) for sg in rp.segments]
            unseen = [sg.unseen_speed > 0 for sg in rp.segments]
            rp.place_start(values)
            rms[label] = np.array([math.sqrt(np.mean(r**2)) for r in rp.residual_by_segment(values)])
    assert sum(unseen) >= 2
    assert np.max(rms["place only"]) > 1.1 * floor
    assert np.max(rms["place and speed"]) < floor


def test_out_of_family_servo_leaves_a_structured_residual(tmp_path):
    # Cogging torque (position-periodic, 4 cycles per motor turn) at 5x rcbf's estimate: no --fit parameter
    # can express it, so the residual must be flagged as structured, not noise.
    truth = write_truth(tmp_path, backlash=False)
    run = _experiment(tmp_path, truth, 12, extra={"cogging_Nm": 5 * 1.77e-4})
    res, rp = calibrate([run], str(MODEL_PATH), FitSettings(fit=("K_scale", "damping", "coulomb"),
                                                             fixed={"J_load": truth.values["J_load"],
                                                                    "delay": truth.values["delay"]}))
    rp.close()
    assert res.structured
    assert any("structured" in w for w in res.warnings())


def test_stribeck_friction_servo_leaves_a_structured_residual(tmp_path, monkeypatch):
    # A velocity-dependent friction no --fit parameter can express (the model has viscous + Coulomb only): the
    # fit must say the residual is structured, not noise. The true servo is the backend's with a Python-side
    # torque each physics step; the fit's replay is rcbf's own, without it.
    import mujoco

    import rcbf.backends.mujoco.backend as backend_module

    truth = write_truth(tmp_path, backlash=False)
    with monkeypatch.context() as patch:
        patch.setattr(backend_module, "mujoco", StribeckMujoco(mujoco))
        run = _experiment(tmp_path, truth, 12)
    res, rp = calibrate([run], str(MODEL_PATH), FitSettings(fit=("K_scale", "damping", "coulomb"),
                                                             fixed={"J_load": truth.values["J_load"],
                                                                    "delay": truth.values["delay"]}))
    rp.close()
    assert res.structured, (res.rms_rad, res.noise_floor_rad, res.whiteness_p)
    assert any("structured, not noise" in w for w in res.warnings())


def test_load_and_gain_cannot_be_told_apart(tmp_path):
    # J theta'' = k Am u - Bv theta' - Fc: scaling J, k, Bv and Fc together changes nothing that voltage and
    # angle show, so with damping and friction fitted too (as a user must: they are the least known), J_load and
    # K_scale are flagged. (With damping and friction fixed the scaling is broken and both are identifiable.)
    truth = write_truth(tmp_path, backlash=False)
    run = _experiment(tmp_path, truth, 10)
    res, rp = calibrate([run], str(MODEL_PATH), FitSettings(fit=("J_load", "K_scale", "damping", "coulomb"),
                                                             max_iters=8, fixed={"delay": truth.values["delay"]}))
    rp.close()
    assert any({a, b} == {"J_load", "K_scale"} for a, b, _ in res.indistinct)
    assert any("cannot tell" in w for w in res.warnings())


def test_calibrated_model_runs_everywhere(tmp_path, capsys):
    # A written model with K_scale 0.9 (no delay: it would bias identify's first-order fit): run, identify,
    # design-model, Gymnasium and the Python API take it.
    cal = write_model(tmp_path / "cal.xml", MODEL_PATH, {"K_scale": 0.9})
    assert main(["run", "--backend", "mujoco", "--model", str(cal), "--duration", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["model_path"] == str(cal)
    assert main(["run", "--backend", "mujoco", "--model", str(cal), "--design-model", "model",
                 "--controller", "pd-cbf", "--duration", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["plant"]["K"] == pytest.approx(0.9 * PAPER_K, rel=1e-5)
    assert main(["identify", "--model", str(cal), "--json", "--plot", ""]) == 0
    ident = json.loads(capsys.readouterr().out)
    assert ident["frequency"]["K"] == pytest.approx(0.9 * PAPER_K, rel=0.02)  # the method's own error
    import gymnasium as gym

    import rcbf.gym  # noqa: F401

    env = gym.make("rcbf/SRV02-v0", backend="mujoco", run_spec=RunSpec(
        backend="mujoco", backend_options={"model_path": str(cal)}))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0]))
    assert np.all(np.isfinite(obs))
    traj = build(RunSpec(controller="pd", backend="mujoco", backend_options={"model_path": str(cal)},
                         scenario=Scenario(duration_s=0.2))).simulate()
    assert traj.t.size == 40 and math.isfinite(float(traj.theta[-1]))
