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


def test_rc_flex_designs_at_a_twins_own_gear_stiffness(tmp_path):
    # A calibrated twin with a compliant gear carries its mesh (7 N m/rad here): a run on it declares nothing,
    # and rc-flex designs at the twin's stiffness, as if the run had declared it; a declared stiffness wins.
    from rcbf.backends.mujoco.backend import _load_spec
    from rcbf.backends.mujoco.config import MujocoConfig
    from rcbf.backends.mujoco.edits import apply_effects
    from rcbf.builder import RunSpec, build_parts

    spec = _load_spec(MujocoConfig().model_path)
    apply_effects(spec, MujocoConfig(effects={"gear_stiffness_Nm_per_rad": 7.0}))
    twin = tmp_path / "twin.xml"
    twin.write_text(spec.to_xml())
    run = RunSpec(controller="rc-flex", backend="mujoco").replace(model_path=str(twin))
    assert dict(build_parts(run).context.effects) == {"gear_stiffness_Nm_per_rad": 7.0}
    assert build_parts(run).controller.design.params.k == 7.0
    declared = run.replace(effects={"gear_stiffness_Nm_per_rad": 9.0})
    assert build_parts(declared).controller.design.params.k == 9.0
    assert dict(build_parts(RunSpec(controller="rc", backend="mujoco")).context.effects) == {}  # shipped: rigid
