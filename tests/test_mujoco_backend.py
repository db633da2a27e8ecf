"""The MuJoCo SRV02 backend against the exact ZOH discretisation of K/(s(tau s + 1))."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import scipy.linalg

from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.backends.mujoco.config import DEFAULT_MODEL_PATH, EFFECT_NEUTRAL, MESH_JOINT, MujocoConfig
from rcbf.core.config import PAPER_K, PAPER_TAU, PAPER_TS, ConfigError


def exact_zoh(u: np.ndarray, K: float = PAPER_K, tau: float = PAPER_TAU, ts: float = PAPER_TS) -> np.ndarray:
    """States [theta, omega] after each held input, from the matrix exponential of the augmented system."""
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    B = np.array([[0.0], [K / tau]])
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * ts)
    Ad, Bd = M[:2, :2], M[:2, 2]
    x, out = np.zeros(2), []
    for uk in u:
        x = Ad @ x + Bd * uk
        out.append(x)
    return np.array(out)


def run(backend: MujocoBackend, u: np.ndarray) -> np.ndarray:
    backend.reset()
    return np.array([backend.step(float(uk)) for uk in u])


VOLTS = np.random.default_rng(7).uniform(-10.0, 10.0, 200)  # 1 s of random held voltages, +-10 V


def test_model_compiles_with_named_motor_and_load_shaft() -> None:
    b = MujocoBackend()
    motor, shaft = b.model.actuator("motor"), b.model.joint("load_shaft")
    assert shaft.type[0] == mujoco.mjtJoint.mjJNT_HINGE
    # The voltage actuator drives the load shaft through its joint, unclipped (the paper's RC peaks above 10 V).
    assert b.model.actuator_trntype[motor.id] == mujoco.mjtTrn.mjTRN_JOINT
    assert b.model.actuator_trnid[motor.id, 0] == shaft.id
    assert not b.model.actuator_ctrllimited[motor.id]
    assert b.model.opt.timestep == 1e-4 and b.n_substeps == 50
    assert b.reset()[:2] == (0.0, 0.0)


def test_open_loop_matches_exact_zoh() -> None:
    # RK4 at 0.1 ms has local error O(dt^5): about 1e-12 rad here, so 1e-9 rad leaves wide room.
    got = run(MujocoBackend(), VOLTS)
    want = exact_zoh(VOLTS)
    assert np.max(np.abs(got[:, 0] - want[:, 0])) < 1e-9
    assert np.max(np.abs(got[:, 1] - want[:, 1])) < 1e-7


def test_config_sets_the_physics_timestep() -> None:
    b = MujocoBackend(MujocoConfig(physics_dt_s=5e-4))
    assert b.model.opt.timestep == 5e-4 and b.n_substeps == 10


def test_neutral_effects_are_bit_for_bit_identical() -> None:
    neutral = dict(EFFECT_NEUTRAL)
    assert set(neutral) >= {"inductance_H", "coulomb_Nm", "backlash_rad", "gear_stiffness_Nm_per_rad", "load"}
    a = run(MujocoBackend(), VOLTS[:50])
    b = run(MujocoBackend(MujocoConfig(effects=neutral)), VOLTS[:50])
    assert np.array_equal(a, b)


def test_load_effect_changes_the_inertia() -> None:
    from rcbf.backends.mujoco import srv02 as P

    b = MujocoBackend(MujocoConfig(effects={"load": "bar"}))
    mujoco.mj_forward(b.model, b.data)
    want = P.derive_params().Jeq - P.load_inertia("disc") + P.load_inertia("bar")
    assert b.data.M[0] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize(("K_scale", "tau_scale"), [(1.12, 1.0), (1.0, 1.1), (0.9, 0.9)])
def test_K_and_tau_scales_match_the_scaled_exact_zoh(K_scale: float, tau_scale: float) -> None:
    effects = {"K_scale": K_scale, "tau_scale": tau_scale}
    got = run(MujocoBackend(MujocoConfig(effects=effects)), VOLTS[:100])
    want = exact_zoh(VOLTS[:100], K=PAPER_K * K_scale, tau=PAPER_TAU * tau_scale)
    # Same RK4 error budget as the nominal comparison.
    assert np.max(np.abs(got[:, 0] - want[:, 0])) < 1e-9


def test_compliance_adds_a_mesh_joint_and_still_tracks_at_low_frequency() -> None:
    b = MujocoBackend(MujocoConfig(effects={"backlash_rad": 0.004, "gear_stiffness_Nm_per_rad": 20.0}))
    assert b.model.nq == 2 and b.model.joint(MESH_JOINT).limited[0]
    got = run(b, np.full(100, 1.0))
    want = exact_zoh(np.full(100, 1.0))
    # 0.5 s at 1 V: the load (2.5 % of Jeq) hangs on a 100 Hz spring; the shaft angle stays within 1 %.
    assert abs(got[-1, 0] - want[-1, 0]) < 0.01 * want[-1, 0]


def test_inductance_effect_adds_a_current_state() -> None:
    b = MujocoBackend(MujocoConfig(effects={"inductance_H": 0.18e-3}))
    assert b.model.na == 1


def test_control_period_not_whole_physics_steps_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="--physics-dt"):
        MujocoConfig(physics_dt_s=3e-4)


@pytest.mark.parametrize("content", [None, "<mujoco><worldbody><body></mujoco>", "not xml at all"])
def test_missing_or_malformed_model_is_a_one_line_config_error(tmp_path, content) -> None:
    path = tmp_path / "srv02.xml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ConfigError) as info:
        MujocoBackend(MujocoConfig(model_path=path))
    message = str(info.value)
    assert "\n" not in message and str(path) in message


def test_model_without_load_shaft_is_a_config_error(tmp_path) -> None:
    path = tmp_path / "other.xml"
    path.write_text(
        '<mujoco><worldbody><body><joint name="j"/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ConfigError, match="load_shaft|motor"):
        MujocoBackend(MujocoConfig(model_path=path))


def test_a_model_with_its_own_compliant_mesh_keeps_it_unless_an_effect_replaces_it(tmp_path):
    # A calibrated twin carries its gear mesh (stiffness 7 N m/rad here): backlash alone adds the play to that
    # hinge, a stiffness replaces its spring; no second hinge either way.
    from rcbf.backends.mujoco.backend import _load_spec
    from rcbf.backends.mujoco.edits import apply_effects

    spec = _load_spec(MujocoConfig().model_path)
    apply_effects(spec, MujocoConfig(effects={"gear_stiffness_Nm_per_rad": 7.0}))
    twin = tmp_path / "twin.xml"
    twin.write_text(spec.to_xml())

    def mesh(effects):
        model = MujocoBackend(MujocoConfig(model_path=twin, physics_dt_s=1e-5, effects=effects)).model
        names = [model.joint(i).name for i in range(model.njnt)]
        assert names.count(MESH_JOINT) == 1
        j = model.joint(MESH_JOINT)
        return float(j.stiffness[0]), bool(model.jnt_limited[j.id]), list(model.jnt_range[j.id])

    assert mesh({}) == (7.0, False, [0.0, 0.0])
    assert mesh({"backlash_rad": 0.01}) == (7.0, True, [-0.005, 0.005])
    assert mesh({"gear_stiffness_Nm_per_rad": 12.0})[0] == 12.0


def exact_zoh_delayed(u: np.ndarray, delay_s: float, K: float = PAPER_K, tau: float = PAPER_TAU,
                      ts: float = PAPER_TS) -> np.ndarray:
    """[theta, omega] after each hold with the held input reaching the plant ``delay_s`` later (any real delay):
    with d = m ts + f, each hold is integrated exactly over [0, f) on the command of m + 1 holds ago and over
    [f, ts) on the one of m holds ago (matrix exponentials of the augmented system, zeros before the start)."""
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    B = np.array([[0.0], [K / tau]])

    def piece(h: float) -> tuple[np.ndarray, np.ndarray]:
        M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * h)
        return M[:2, :2], M[:2, 2]

    m = int(np.floor(delay_s / ts + 1e-9))
    (A1, B1), (A2, B2) = piece(delay_s - m * ts), piece(ts - (delay_s - m * ts))
    past = np.concatenate([np.zeros(m + 1), u])
    x, out = np.zeros(2), []
    for k in range(u.size):
        x = A2 @ (A1 @ x + B1 * past[k]) + B2 * past[k + 1]
        out.append(x)
    return np.array(out)


def model_with_delay(tmp_path, delay: str):
    """The shipped MJCF with a ``delay`` on its motor, edited as text (MjSpec.to_xml keeps 6 digits only)."""
    text = DEFAULT_MODEL_PATH.read_text()
    assert text.count('<dcmotor name="motor"') == 1
    path = tmp_path / "delayed.xml"
    path.write_text(text.replace('<dcmotor name="motor"', f'<dcmotor name="motor" delay="{delay}" nsample="400"'))
    return path


@pytest.mark.parametrize("delay_s", [PAPER_TS, 7.3e-3])
def test_a_model_input_delay_on_physics_steps_is_exact(tmp_path, delay_s: float) -> None:
    # The switch of each hold falls on a physics step's edge (7.3 ms = 5 ms + 23 steps of 0.1 ms): only RK4's
    # error is left, as in test_open_loop_matches_exact_zoh.
    b = MujocoBackend(MujocoConfig(model_path=model_with_delay(tmp_path, repr(delay_s))))
    assert b.model.actuator_delay[b.model.actuator("motor").id] == 0  # taken out: applied once, by the backend
    got, want = run(b, VOLTS), exact_zoh_delayed(VOLTS, delay_s)
    assert np.max(np.abs(got[:, 0] - want[:, 0])) < 1e-9
    assert np.max(np.abs(got[:, 1] - want[:, 1])) < 1e-7


@pytest.mark.parametrize("delay", ["0.00733", "0.00501"])
def test_a_model_input_delay_within_a_physics_step_keeps_its_impulse_and_moment(tmp_path, delay: str) -> None:
    # 7.33 ms and 5.01 ms: the switch lies 0.3 and 0.1 of the way into a 0.1 ms physics step. The two steps
    # around it match the switched voltage's impulse and first moment (InputDelay.weights), which leaves an
    # error of third order in dt (measured 1.7e-9 rad); the time-weighted average over the one step that the
    # switch splits would leave up to (K/tau) |dV| dt^2 / 8 per switch (8e-6 rad for a 10 V jump; 1e-6 measured).
    b = MujocoBackend(MujocoConfig(model_path=model_with_delay(tmp_path, delay)))
    assert b.input_delay is not None and 0 < np.count_nonzero((b.input_delay.weight > 0) & (b.input_delay.weight < 1))
    err = np.abs(run(b, VOLTS)[:, 0] - exact_zoh_delayed(VOLTS, float(delay))[:, 0])
    assert np.max(err) < 1e-8
    # at a coarse step (the rigid servo's auto step, 1.25 ms), within what RK4 leaves of a delayed edge there
    coarse = MujocoBackend(MujocoConfig(model_path=model_with_delay(tmp_path, delay), physics_dt_s=1.25e-3))
    assert np.max(np.abs(run(coarse, VOLTS)[:, 0] - exact_zoh_delayed(VOLTS, float(delay))[:, 0])) < 1e-5


@pytest.mark.parametrize("switch, n", [(0.3, 50), (23.3, 50), (49.6, 50), (0.7, 1), (3.0, 50)])
def test_the_delay_weights_keep_the_impulse_and_first_moment(switch: float, n: int) -> None:
    # The old command's share of each physics step of a hold: its sum is the impulse (the switch, in steps) and
    # sum (j + 1/2) w_j the first moment (switch^2 / 2), as for the voltage switched at ``switch``.
    from rcbf.backends.mujoco.backend import InputDelay

    w = InputDelay.weights(switch, n)
    assert w.sum() == pytest.approx(switch, abs=1e-12)
    if n > 1:
        assert np.sum((np.arange(n) + 0.5) * w) == pytest.approx(switch**2 / 2, abs=1e-12)


def test_a_model_delay_of_one_period_is_the_command_shifted_by_one_hold(tmp_path) -> None:
    # Bit for bit what the drive's one-sample delay stage (the delay_samples effect) gives: the previous command.
    delayed = run(MujocoBackend(MujocoConfig(model_path=model_with_delay(tmp_path, repr(PAPER_TS)))), VOLTS)
    shifted = run(MujocoBackend(MujocoConfig()), np.concatenate([[0.0], VOLTS[:-1]]))
    assert np.array_equal(delayed, shifted)


@pytest.mark.parametrize("delay", ["-0.001", "nan", "1e9"])
def test_a_bad_model_delay_is_a_config_error(tmp_path, delay: str) -> None:
    with pytest.raises(ConfigError, match="delay") as err:
        MujocoBackend(MujocoConfig(model_path=model_with_delay(tmp_path, delay)))
    assert "\n" not in str(err.value)
