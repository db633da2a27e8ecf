"""The open-loop replay of a run's plant inputs (rcbf.robustness.spread.replay): the run itself at its own step."""

from __future__ import annotations

import numpy as np
import pytest

from rcbf.builder import RunSpec, simulate
from rcbf.robustness.spread import replay, replay_spread


@pytest.mark.parametrize("controller, effects", [
    ("rc-cbf", {}),
    # the input path: a delay queue, the amplifier's clip, K_scale in the backend, a compliant mesh (angle =
    # shaft + mesh), the paper's disturbance added to the input
    ("rc", {"delay_samples": 1, "voltage_limit_V": 10.0, "K_scale": 1.12, "gear_stiffness_Nm_per_rad": 20.0}),
])
def test_replay_at_the_runs_own_step_is_the_run(controller, effects):
    spec = RunSpec(controller=controller, backend="mujoco", effects=effects).replace(duration_s=1.0)
    traj = simulate(spec)
    same = replay(spec, traj)
    # The same model, step and held inputs through mujoco.rollout: equal to the last bit, hold extremes included.
    np.testing.assert_array_equal(same.theta, traj.theta)
    np.testing.assert_array_equal(same.omega, traj.omega)
    np.testing.assert_array_equal(same.theta_hold_max, np.fmax(traj.theta_hold_max, traj.theta))
    np.testing.assert_array_equal(same.theta_hold_min, np.fmin(traj.theta_hold_min, traj.theta))
    half = replay(spec.finer(2), traj)
    assert 0 < np.max(np.abs(half.theta - traj.theta)) < 1e-6  # RK4 at 1/2 the auto step: a small, nonzero error
    assert replay_spread(spec, traj)["within_tolerance"]


def test_the_replay_applies_the_models_own_input_delay(tmp_path):
    # A model file with a motor delay (as a calibrated twin writes it; 7.33 ms splits a physics step): the
    # backend applies it, so the replay must too, or the half-step check compares a delayed run with an
    # undelayed replay.
    from rcbf.backends.mujoco.config import DEFAULT_MODEL_PATH

    text = DEFAULT_MODEL_PATH.read_text()
    model = tmp_path / "delayed.xml"
    model.write_text(text.replace('<dcmotor name="motor"', '<dcmotor name="motor" delay="0.00733" nsample="400"'))
    spec = RunSpec(controller="pd-cbf", backend="mujoco", backend_options={"model_path": str(model)},
                   effects={"voltage_limit_V": 10.0}).replace(duration_s=1.0)
    traj = simulate(spec)
    same = replay(spec, traj)
    np.testing.assert_array_equal(same.theta, traj.theta)
    np.testing.assert_array_equal(same.omega, traj.omega)
