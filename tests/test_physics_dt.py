"""The physics step auto: each bound against an independent computation, the check, and auto against a finer step."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from rcbf.backends.mujoco import srv02 as P
from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.backends.mujoco.config import EXPLICIT_STABILITY, MESH_CONTACT_TIMECONST_S, MujocoConfig
from rcbf.backends.mujoco.timestep import (
    NUMERICAL_TOLERANCE_RAD,
    RK4_RELATIVE_ERROR,
    Z_ACCURACY,
    choose_physics_dt,
    dt_bounds,
    mechanical_tau,
    mesh_omega,
)
from rcbf.builder import RunSpec, simulate
from rcbf.cli.main import main
from rcbf.core.config import PAPER_TS, PlantParams, Scenario
from rcbf.robustness.spread import compare


def rk4_factor(z: complex) -> complex:
    """RK4's amplification on x' = lambda x, z = lambda dt (its Taylor polynomial of degree 4)."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


STEP_S = 1e-5  # one physics step, so that no mode aliases (2 pi / STEP_S is far above any mode here)


def step_map(effects: dict) -> np.ndarray:
    """Phi of one STEP_S physics step of the MuJoCo model at rest, x = [qpos, qvel, act], by central differences."""
    be = MujocoBackend(MujocoConfig(physics_dt_s=STEP_S, effects=effects))
    model, data = be.model, be.data
    nq, nv = model.nq, model.nv
    nx = nq + nv + model.na

    def hold(x):
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:], data.act[:] = x[:nq], x[nq:nq + nv], x[nq + nv:]
        mujoco.mj_step(model, data)
        return np.concatenate([data.qpos, data.qvel, data.act])

    return np.column_stack([(hold(e) - hold(-e)) / 2e-4 for e in 1e-4 * np.eye(nx)])


def continuous_modes(effects: dict) -> np.ndarray:
    """The model's continuous-time eigenvalues (1/s): log(eig(Phi)) / STEP_S, the rigid motion (0) dropped."""
    lam = np.log(np.linalg.eigvals(step_map(effects)).astype(complex)) / STEP_S
    return lam[np.abs(lam) > 1e-3]


# ------------------------------------------------------------------------------------------ the bounds


def test_accuracy_bound_is_rk4_relative_error_over_one_time_constant():
    # Independent: RK4's actual error over 1/z steps (one time constant) against exp, at the chosen z.
    z = Z_ACCURACY
    steps = 1 / z
    err = abs(rk4_factor(-z) ** steps - math.exp(-1)) / math.exp(-1)
    assert err == pytest.approx(RK4_RELATIVE_ERROR, rel=0.1)  # z^4/120 is the leading term; the next is ~z/6
    # and on an oscillation: the phase error over one radian, same order
    wrap = abs(rk4_factor(1j * z) ** steps - np.exp(1j))
    assert wrap == pytest.approx(RK4_RELATIVE_ERROR, rel=0.1)


def test_explicit_stability_is_rk4_real_axis_limit():
    # |R(-x)| = 1 at the limit, < 1 just inside, > 1 just outside.
    x = EXPLICIT_STABILITY["RK4"]
    assert abs(rk4_factor(-x)) == pytest.approx(1.0, abs=2e-3)
    assert abs(rk4_factor(-(x - 0.01))) < 1 < abs(rk4_factor(-(x + 0.01)))


def test_mechanical_time_constant_against_the_linearised_model():
    for effects in ({}, {"load": "bar"}, {"tau_scale": 1.3}):
        lam = continuous_modes(effects)
        tau_model = 1 / np.max(np.abs(lam))
        assert mechanical_tau(effects) == pytest.approx(tau_model, rel=1e-6)


def test_mesh_mode_against_the_compiled_model():
    # Independent: the undamped modes of the compiled model, eig(M^-1 K) with MuJoCo's own mass matrix
    # (mj_fullM, armatures included) and joint stiffnesses.
    for k in (5.0, 20.0, 200.0):
        be = MujocoBackend(MujocoConfig(effects={"gear_stiffness_Nm_per_rad": k}))
        model, data = be.model, be.data
        mujoco.mj_forward(model, data)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        w2 = np.linalg.eigvals(np.linalg.solve(M, np.diag(model.jnt_stiffness))).real
        assert mesh_omega({"gear_stiffness_Nm_per_rad": k}) == pytest.approx(math.sqrt(w2.max()), rel=1e-9)
        # With the damping (back-emf on the gear side, the mesh's own) the mode is slower, never faster: the
        # bound is on the safe side, by less than 5 %.
        lam = continuous_modes({"gear_stiffness_Nm_per_rad": k})
        fastest = np.max(np.abs(lam[np.abs(lam.imag) > 1]))
        assert 0.95 * mesh_omega({"gear_stiffness_Nm_per_rad": k}) < fastest <= mesh_omega(
            {"gear_stiffness_Nm_per_rad": k})


def test_electrical_bound_against_the_linearised_model():
    # The fastest mode with an inductance is the armature's: Rm/L alone, a little slower once the back-emf
    # couples it to the shaft (a 2x2 motor model gives 2565 against 2600 1/s at 1 mH; more so as L grows and the
    # two modes approach). The bounds take Rm/L: the safe side, and never by more than a factor 2 here.
    for L in (1e-3, 5e-3):
        lam = continuous_modes({"inductance_H": L})
        fastest = np.max(np.abs(lam))
        assert 0.5 * P.RM_OHM / L < fastest <= P.RM_OHM / L
        bounds = {b.name: b.dt_s for b in dt_bounds({"inductance_H": L})}
        assert bounds["electrical time constant"] == pytest.approx(Z_ACCURACY * L / P.RM_OHM, rel=1e-12)
        assert bounds["explicit stability"] == pytest.approx(EXPLICIT_STABILITY["RK4"] * L / P.RM_OHM, rel=1e-12)
        assert bounds["electrical time constant"] * fastest <= Z_ACCURACY  # the real mode within the accuracy


def test_the_armature_current_is_integrated_at_first_order():
    # MuJoCo's dcmotor updates its current once per physics step (first order), whatever the integrator, while
    # RK4 carries the rest of the servo at fourth order: the observed order log2(e(dt) / e(dt/2)) of the angle
    # under a square-wave voltage is 1 with an inductance, 4 without. Pinned here because the timestep module's
    # bounds and the check's verdicts on inductance runs rest on it (bench/dcmotor_order.py measures more).
    import importlib.util

    where = Path(__file__).resolve().parents[1] / "bench" / "dcmotor_order.py"
    spec = importlib.util.spec_from_file_location("dcmotor_order", where)
    order = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(order)

    _, rigid = order.observed_orders({}, PAPER_TS / 4, halvings=2)
    _, inductive = order.observed_orders({"inductance_H": 5e-3}, PAPER_TS / 50, halvings=2)
    assert all(3.7 < o < 4.3 for o in rigid), rigid
    assert all(0.9 < o < 1.1 for o in inductive), inductive


def test_contact_bound_and_the_choice():
    dt = choose_physics_dt({"backlash_rad": 0.01}, PAPER_TS)
    assert dt <= MESH_CONTACT_TIMECONST_S / 2
    for effects in ({}, {"gear_stiffness_Nm_per_rad": 5.0}, {"inductance_H": 1.8e-4}, {"cogging_Nm": 1e-3}):
        dt = choose_physics_dt(effects, PAPER_TS)
        n = PAPER_TS / dt
        assert abs(n - round(n)) < 1e-9  # divides Ts
        bound = min(b.dt_s for b in dt_bounds(effects))
        assert dt <= bound * (1 + 1e-12)
        assert round(n) == 1 or PAPER_TS / (round(n) - 1) > bound  # the largest such step
    # the rigid servo: Ts / ceil(Ts / (Z tau)), tau = 0.0268 s the paper's (closed form)
    assert choose_physics_dt({}, PAPER_TS) == pytest.approx(PAPER_TS / math.ceil(PAPER_TS / (Z_ACCURACY * 0.0268)))


# ------------------------------------------------------------------------------------------ the check


def test_refined_hold_extremes_against_a_fine_step():
    # Open-loop voltages through a few reversals: the refined extremes at auto (1.25 ms) against 10 us steps (whose
    # sampled extremes miss a peak by at most |theta''| dt^2 / 8 ~ 1e-8 rad at 650 rad/s^2).
    u = 8 * np.sin(np.arange(40) * 0.3)

    def extremes(cfg):
        be = MujocoBackend(cfg)
        prev, out = be.reset().theta_rad, []
        for v in u:
            m = be.step(float(v))
            out.append((min(m.theta_hold_min, prev), max(m.theta_hold_max, prev)))
            prev = m.theta_rad
        return np.array(out)

    fine = extremes(MujocoConfig(physics_dt_s=1e-5))
    auto = extremes(MujocoConfig(physics_dt_s="auto"))
    sampled = extremes(MujocoConfig(physics_dt_s=2.5e-3))  # the same step, sampled extremes only
    assert np.max(np.abs(auto - fine)) < NUMERICAL_TOLERANCE_RAD
    assert np.max(np.abs(sampled - fine)) > 100 * NUMERICAL_TOLERANCE_RAD  # what the refinement is for


def test_explicit_step_keeps_the_sampled_extremes():
    assert not MujocoConfig(physics_dt_s=1e-4).refine_extremes
    assert MujocoConfig().physics_dt_s == 1e-4 and not MujocoConfig().refine_extremes
    assert MujocoConfig(physics_dt_s="auto").refine_extremes
    auto, fixed = RunSpec(backend="mujoco"), RunSpec(backend="mujoco").replace(physics_dt_s=1e-4)
    assert auto.finer(2).backend_options["physics_dt_s"] == "auto/2"
    assert fixed.finer(2).backend_options["physics_dt_s"] == 5e-5
    assert auto.finer(2).finer(2).backend_options["physics_dt_s"] == "auto/4"
    assert RunSpec().finer(2) is None  # the linear backend is exact: no finer step


@pytest.mark.slow
@seed(19)
@settings(max_examples=3, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(stiffness=st.sampled_from([math.inf, 5.0, 50.0]), delay=st.integers(0, 1),
       controller=st.sampled_from(["pd-cbf", "rc-cbf"]))
def test_auto_is_within_its_tolerance_of_a_four_times_finer_step(stiffness, delay, controller):
    effects = {"delay_samples": delay} if delay else {}
    if math.isfinite(stiffness):
        effects["gear_stiffness_Nm_per_rad"] = stiffness
    spec = RunSpec(controller=controller, backend="mujoco", effects=effects,
                   scenario=Scenario(disturbance="paper", duration_s=1.5))
    auto = simulate(spec)
    fine = simulate(spec.replace(physics_dt_s="auto/4"))
    spread = compare(auto, fine, spec.backend_settings()["physics_dt_s"])
    assert spread["within_tolerance"], spread


# ------------------------------------------------------------------------------------------ command line


def test_cli_reports_the_step_and_its_spread(capsys):
    assert main(["run", "--backend", "mujoco", "--duration", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["physics_dt_s"] == pytest.approx(choose_physics_dt({}, PAPER_TS))
    assert out["numerical_spread"]["within_tolerance"] is True
    assert out["numerical_spread"]["check_dt_s"] == pytest.approx(out["settings"]["physics_dt_s"] / 2)
    assert main(["run", "--backend", "mujoco", "--duration", "1", "--json", "--no-dt-check"]) == 0
    assert "numerical_spread" not in json.loads(capsys.readouterr().out)


def test_cli_warns_when_the_step_is_not_converged(capsys):
    # An explicit 2.5 ms step keeps the sampled hold extremes: at half of it they move by |omega| dt / 4.
    assert main(["run", "--backend", "mujoco", "--duration", "1", "--physics-dt", "2.5e-3"]) == 0
    err = capsys.readouterr().err
    assert "rcbf: warning: the run is not converged in the physics step" in err
    assert "first order" not in err  # no inductance: nothing said of the armature current
    # With an inductance the warning says why the step cannot fix it (the current's first-order integration).
    assert main(["run", "--backend", "mujoco", "--duration", "0.1", "--effect", "inductance_H=5e-3"]) == 0
    warning = [line for line in capsys.readouterr().err.splitlines() if "not converged" in line]
    assert len(warning) == 1 and "dcmotor integrates the current at first order" in warning[0]


@pytest.mark.parametrize("bad", ["abc", "-1", "0", "auto/0", "nan"])
def test_cli_bad_physics_dt(bad, capsys):
    assert main(["run", "--backend", "mujoco", "--physics-dt", bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--physics-dt must be auto or a finite number > 0 s" in err[0]


def test_auto_resolves_the_step_from_a_user_models_own_drive(tmp_path):
    # A servo with ten times the shaft damping: its mechanical time constant is Jeq / Bv' with
    # Bv' = b' + Kg^2 km^2 / R' read from the XML here, so auto's accuracy bound Z_ACCURACY tau' is finer than the
    # shipped model's and the step chosen is Ts / ceil(Ts / (Z_ACCURACY tau')).
    import re

    from rcbf.backends.mujoco.srv02 import MODEL_PATH
    from rcbf.backends.mujoco.timestep import Z_ACCURACY

    xml = Path(MODEL_PATH).read_text()
    b = float(re.search(r'name="load_shaft"[^>]*damping="([^"]+)"', xml).group(1))
    motor = re.search(r'<dcmotor[^>]*gear="([^"]+)"[^>]*motorconst="([^" ]+)[^>]*resistance="([^"]+)"', xml)
    gear, km, resistance = (float(x) for x in motor.groups())
    model = tmp_path / "damped.xml"
    model.write_text(re.sub(r'(name="load_shaft"[^>]*damping=")[^"]+"', lambda m: f'{m.group(1)}{10 * b!r}"', xml,
                            count=1))
    bv_ship, bv_mine = b + gear**2 * km**2 / resistance, 10 * b + gear**2 * km**2 / resistance
    tau_ship = PlantParams().tau  # the shipped model is tuned to the paper's tau (README, "The MuJoCo servo")
    tau_mine = tau_ship * bv_ship / bv_mine
    expected = PAPER_TS / math.ceil(PAPER_TS / (Z_ACCURACY * tau_mine))
    assert expected < PAPER_TS / math.ceil(PAPER_TS / (Z_ACCURACY * tau_ship))  # finer than the shipped model's
    mine = RunSpec(backend="mujoco").replace(model_path=str(model))
    assert mine.backend_settings()["physics_dt_s"] == pytest.approx(expected, rel=1e-12)
    assert MujocoBackend(MujocoConfig(physics_dt_s="auto", model_path=model)).config.physics_dt_s == \
        pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("delay, expected_s", [("0.0053", 2.5e-4), ("0.005", 1.25e-3), ("0.00625", 1.25e-3)])
def test_auto_resolves_a_model_delay_that_splits_a_step(tmp_path, delay, expected_s):
    # A calibrated twin's delay (5.3 ms) falls inside the rigid servo's 1.25 ms step: auto takes
    # DELAY_SPLIT_DT_S (the switch's error: 1.3e-6 rad at 1.25 ms, over the tolerance). A delay on the step's
    # grid (5 ms, 6.25 ms) keeps the step: it is applied exactly there.
    from rcbf.backends.mujoco.backend import MujocoBackend
    from rcbf.backends.mujoco.config import DEFAULT_MODEL_PATH, MujocoConfig

    model = tmp_path / "twin.xml"
    model.write_text(DEFAULT_MODEL_PATH.read_text().replace('<dcmotor name="motor"',
                                                           f'<dcmotor name="motor" delay="{delay}" nsample="600"'))
    cfg = MujocoConfig(model_path=model, physics_dt_s="auto")
    assert cfg.physics_dt_s == pytest.approx(expected_s)
    assert MujocoBackend(cfg).input_delay.delay_s == pytest.approx(float(delay))
