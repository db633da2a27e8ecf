"""The Gymnasium env rcbf/SRV02-v0: API conformance, determinism, the loop's order, the continuous-time cost."""

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rcbf.builder import RunSpec, simulate
from rcbf.core.cbf import CBFFilter
from rcbf.core.config import CBFParams, ConfigError, PlantParams, Scenario
from rcbf.core.controllers import PDController, RCController
from rcbf.core.plant import continuous_model
from rcbf.gym import ENV_ID, OBSERVATION_NAMES, SRV02Env

# check_env's advice on unbounded observations and a non-normalised action box (volts, by design).
pytestmark = [pytest.mark.filterwarnings("ignore:.*Box (action|observation) space:UserWarning")]

# The RC-CBF case that leaves the safe set between samples (max violation 4.23e-3 rad, at samples 1.81e-3).
RC_CASE = dict(reference="cosine", amplitude_rad=1.16, lambda_=264.0, duration_s=6.0)


def make(**kwargs) -> SRV02Env:
    return gymnasium.make(ENV_ID, **kwargs).unwrapped


def drive(env: SRV02Env, controller, seed: int = 0) -> dict[str, np.ndarray]:
    """Run one episode with a library controller fed the env's float64 observation; stack the infos."""
    _, info = env.reset(seed=seed)
    controller.reset()
    rows: list[dict] = []
    done = False
    while not done:
        u = controller.step(info["observation"])
        obs, reward, terminated, truncated, info = env.step(np.array([u]))
        o = info["observation"]
        assert reward == -o.e**2
        np.testing.assert_array_equal(obs[:4], np.array([o.y, o.omega, o.r, o.e], dtype=np.float32))
        rows.append(info)
        done = terminated or truncated
    assert truncated and not terminated
    return {key: np.array([row[key] for row in rows]) for key in rows[0] if key != "observation"}


@pytest.mark.parametrize("kwargs", [
    {},
    {"safety_filter": "sampled-cbf", "effects": {"noise_rad": 1e-3, "velocity": "diff"}, "disturbance": "paper"},
    {"backend": "mujoco", "safety_filter": True, "duration_s": 0.05},
])
def test_check_env(kwargs):
    env = make(**kwargs)
    check_env(env)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (len(OBSERVATION_NAMES),) and obs in env.observation_space
    assert env.action_space.dtype == np.float32 and env.action_space.high[0] == 10.0


def test_seeded_reset_is_deterministic():
    kwargs = {"safety_filter": True, "effects": {"noise_rad": 1e-3, "velocity": "diff"}, "duration_s": 0.5}
    envs = [make(**kwargs), make(**kwargs)]
    actions = np.random.default_rng(0).uniform(-10, 10, size=(100, 1)).astype(np.float32)

    def episode(env: SRV02Env, seed: int | None) -> tuple[np.ndarray, list, list]:
        obs, _ = env.reset(seed=seed)
        rows, rewards, costs = [obs], [], []
        for a in actions:
            obs, reward, terminated, truncated, info = env.step(a)
            rows.append(obs)
            rewards.append(reward)
            costs.append((info["cost"], info["cost_sampled"]))
        return np.array(rows), rewards, costs

    a, b = episode(envs[0], 7), episode(envs[1], 7)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1] and a[2] == b[2]
    np.testing.assert_array_equal(episode(envs[0], 7)[0], a[0])  # the same env, reset again
    assert not np.array_equal(episode(envs[1], 8)[0], a[0])  # the seed drives the noise
    # An unseeded reset after a seeded one is reproducible too (it draws the run's seed from the env's rng).
    envs[0].reset(seed=3)
    envs[1].reset(seed=3)
    np.testing.assert_array_equal(episode(envs[0], None)[0], episode(envs[1], None)[0])


@pytest.mark.parametrize("backend, flt, extra", [
    ("linear", "none", {}),
    ("linear", "cbf", {"effects": {"noise_rad": 1e-3, "velocity": "observer", "delay_samples": 1},
                       "disturbance": "paper"}),
    ("mujoco", "cbf", {"effects": {"encoder_cpr": 4096}, "duration_s": 0.5}),
])
def test_pd_through_env_matches_library_loop(backend, flt, extra):
    extra = {"duration_s": 2.0, **extra}
    env = make(backend=backend, safety_filter=flt, action_limit_V=1e6, **extra)
    got = drive(env, PDController(env.run.context.design), seed=3)
    traj = simulate(controller="pd", filter=flt, backend=backend, seed=3, **extra)
    assert traj.n_steps == got["u"].size and traj.stop_reason == ""
    for name in ("u_nom", "u", "u_lower", "u_upper", "qp_status"):
        np.testing.assert_array_equal(got[name], getattr(traj, name), err_msg=name)
    # The info's theta is the state at t_{k+1}: the trajectory's theta shifted by one step.
    np.testing.assert_array_equal(got["theta"][:-1], traj.theta[1:])


def test_applied_input_is_the_cbf_filters():
    env = make(safety_filter=True, action_limit_V=1e6, duration_s=2.0)
    _, info = env.reset(seed=0)
    pd = PDController(env.run.context.design)
    flt = CBFFilter(continuous_model(PlantParams()), CBFParams())
    active = 0
    for _ in range(400):
        obs = info["observation"]
        u_nom = pd.step(obs)
        expected = flt.filter(u_nom, obs)
        _, _, _, _, info = env.step(np.array([u_nom]))
        assert info["u"] == expected.u and info["u_upper"] == expected.u_upper
        active += info["active_upper"] or info["active_lower"]
    assert active > 0  # the filter did act in this run


def test_cost_is_the_continuous_time_violation():
    env = make(safety_filter=True, action_limit_V=1e6, **RC_CASE)
    got = drive(env, RCController(env.run.context.design))
    traj = simulate(controller="rc", filter="cbf", **RC_CASE)
    np.testing.assert_array_equal(got["u"], traj.u)
    peak = np.maximum(np.abs(traj.theta_hold_min), np.abs(traj.theta_hold_max))
    np.testing.assert_array_equal(got["cost"], np.maximum(peak - traj.theta_max_rad, 0.0))
    np.testing.assert_array_equal(got["cost_sampled"][:-1], np.maximum(np.abs(traj.theta[1:]) - 1.14, 0.0))
    assert got["cost"].max() == pytest.approx(4.23e-3, abs=5e-6)
    assert got["cost_sampled"].max() == pytest.approx(1.81e-3, abs=5e-6)
    # Independently of the backend's hold extremes: the exact ZOH solution on a fine grid in the worst hold.
    k = int(np.argmax(got["cost"]))
    K, tau = PlantParams().K, PlantParams().tau
    s = np.linspace(0.0, traj.ts, 2001)
    w_inf = K * traj.u[k]
    theta = traj.theta[k] + w_inf * s + (traj.omega[k] - w_inf) * tau * (1 - np.exp(-s / tau))
    dense = np.max(np.abs(theta)) - 1.14
    assert dense <= got["cost"][k] + 1e-12 and dense == pytest.approx(got["cost"][k], abs=1e-9)
    assert got["cost"][k] > max(got["cost_sampled"][k], got["cost_sampled"][k - 1]) + 1e-3


def test_episode_ends():
    env = make(duration_s=0.02)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, np.float32))[2:4] for _ in range(4)]
    assert flags == [(False, False)] * 3 + [(False, True)]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env = make(action_limit_V=1e6)  # a huge voltage drives the shaft past 1e3 rad in two steps
    env.reset(seed=0)
    results = [env.step(np.array([1e9])) for _ in range(2)]
    assert [r[2] for r in results] == [False, True] and results[-1][4]["stop_reason"] == "diverged"
    assert results[0][4]["u_nom"] == 1e6  # clipped to the box


def test_unstable_physics_terminates():
    env = make(backend="mujoco", action_limit_V=1e30, duration_s=0.05)
    obs0, _ = env.reset(seed=0)
    obs, _, terminated, truncated, info = env.step(np.array([1e30], np.float32))
    assert terminated and not truncated and info["stop_reason"].startswith("unstable:")
    np.testing.assert_array_equal(obs, obs0)


def test_run_spec_base_and_output_injection():
    spec = RunSpec(controller="pd", scenario=Scenario(disturbance="paper", injection="output", duration_s=1.0))
    env = make(run_spec=spec, action_limit_V=1e6)
    got = drive(env, PDController(env.run.context.design))
    np.testing.assert_array_equal(got["u"], simulate(spec).u)
    env = make(run_spec=spec.replace(backend="mujoco", filter="sampled-cbf", duration_s=0.05))
    assert env.run.spec.backend == "mujoco" and env.run.spec.filter_name == "sampled-cbf"
    assert make(run_spec=spec.replace(filter="cbf"), safety_filter=False).run.filter is None


@pytest.mark.parametrize("kwargs, error, match", [
    ({"backend": "bullet"}, ConfigError, "backend"),
    ({"safety_filter": "magic"}, ConfigError, "filter"),
    ({"effects": {"nosie_rad": 1e-3}}, ConfigError, "nosie_rad"),
    ({"effects": {"coulomb_Nm": 1e-3}}, ConfigError, "mujoco"),
    ({"effects": ["noise_rad=1e-3"]}, ValueError, "effects"),
    ({"action_limit_V": 0.0}, ValueError, "action_limit_V"),
    ({"action_limit_V": math.inf}, ValueError, "action_limit_V"),
    ({"lambda_": -1.0}, ConfigError, "lambda"),
    pytest.param({"render_mode": "human"}, ValueError, "render_mode",
                 marks=pytest.mark.filterwarnings("ignore:.*render_mode:UserWarning")),
    ({"speed": 2}, TypeError, "speed"),
])
def test_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        gymnasium.make(ENV_ID, **kwargs)


def test_bad_action():
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan], np.float32))


def test_the_env_takes_the_backends_options_such_as_a_calibrated_model(tmp_path):
    # A twin with twice the load shaft's damping: the env steps that model (the same actions move it less than
    # the shipped one), and a linear env refuses a MuJoCo option in one line.
    import re

    from rcbf.backends.mujoco.srv02 import MODEL_PATH

    xml = MODEL_PATH.read_text()
    twin = tmp_path / "twin.xml"
    twin.write_text(re.sub(r'(name="load_shaft"[^>]*damping=")([^"]+)"',
                           lambda m: f'{m.group(1)}{20 * float(m.group(2))!r}"', xml, count=1))
    angles = {}
    for name, options in (("shipped", {}), ("twin", {"model_path": str(twin)})):
        env = gymnasium.make("rcbf/SRV02-v0", backend="mujoco", backend_options=options)
        env.reset(seed=0)
        for _ in range(40):
            obs, *_ = env.step(np.array([2.0], dtype=np.float32))
        angles[name] = float(obs[0])
        assert env.unwrapped.run_spec.backend_options == options
        env.close()
    assert 0 < angles["twin"] < angles["shipped"]
    with pytest.raises(ConfigError, match="--model is an option of --backend mujoco, not of --backend linear"):
        gymnasium.make("rcbf/SRV02-v0", backend_options={"model_path": str(twin)})
