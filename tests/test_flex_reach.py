"""rc-flex-cbf reached from a scenario file, the Python API and the Gymnasium env, with the same numbers."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium
import numpy as np

import rcbf
from rcbf.flex.flex_rc import FlexRCController
from rcbf.gym import ENV_ID
from rcbf.robustness.cases import run_case
from rcbf.robustness.scenarios import expand

COMPLIANT = {"gear_stiffness_Nm_per_rad": 5.0, "encoder_cpr": 4096}
SCENARIO = """
[sweep]
backend = "mujoco"
disturbance = "paper"
duration_s = 0.25
controllers = ["rc-flex-cbf"]
[[grid]]
effects = { gear_stiffness_Nm_per_rad = [5.0], encoder_cpr = [4096] }
[[grid]]
effects = { gear_stiffness_Nm_per_rad = [10.0], load = ["bar"] }
controllers = ["rc-flex"]
filters = ["flex-cbf"]
"""


def test_scenario_file_runs_rc_flex_cbf(tmp_path) -> None:
    path = tmp_path / "flex.toml"
    path.write_text(SCENARIO)
    cases = expand(path)
    assert len(cases) == 3  # a sweep always has its nominal case too (rigid gear: the 5 N m/rad design)
    assert {c["controller"] for c in cases} == {"rc-flex-cbf", "rc-flex"}
    rows = [run_case(case) for case in cases]
    for case, row in zip(cases, rows, strict=True):
        assert row["max_violation_rad"] == 0.0 and not row["diverged"] and row["steps_run"] == 50
        effects = dict(case["effects"])
        traj = rcbf.simulate(controller="rc-flex", filter="flex-cbf", backend="mujoco", disturbance="paper",
                             duration_s=0.25, effects=effects)
        # The case is the API's run with the same settings (designed at the stiffness the case declares).
        assert row["max_error_deg"] == rcbf.compute_metrics(traj)["max_error_deg"]


def test_gym_env_with_flex_cbf_matches_the_library_loop() -> None:
    extra = {"backend": "mujoco", "disturbance": "paper", "duration_s": 0.25, "effects": COMPLIANT}
    env = gymnasium.make(ENV_ID, safety_filter="flex-cbf", action_limit_V=1e6, **extra).unwrapped
    _, info = env.reset(seed=0)
    ctrl = FlexRCController(env.run.context)
    ctrl.reset()
    u, done = [], False
    while not done:
        u_nom = ctrl.step(info["observation"])
        _, _, terminated, truncated, info = env.step(np.array([u_nom]))
        ctrl.after_filter(SimpleNamespace(u=info["u_cmd"]))  # as the loop does: the observer sees the applied u
        u.append(info["u"])
        done = terminated or truncated
    traj = rcbf.simulate(controller="rc-flex", filter="flex-cbf", seed=0, **extra)
    np.testing.assert_array_equal(np.array(u), traj.u)
    assert ctrl.design.params.k == COMPLIANT["gear_stiffness_Nm_per_rad"]
