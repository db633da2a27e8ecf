"""MuJoCo against the ideal linear model: every controller on both backends, how far apart the two shafts go."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from rcbf.backends.mujoco.srv02 import PHYSICS_DT_S
from rcbf.builder import RunSpec, simulate
from rcbf.core.trajectory import Trajectory
from rcbf.paper.tables import ORDER

TARGET_RAD = 1e-6  # the nominal MuJoCo model stays within 1e-6 rad of the linear one over 20 s
DT_SWEEP_S = (5e-4, 1e-4, 2e-5)
CASES = (("no_disturbance", "none"), ("disturbance", "paper"))


def compare_backends(
    base: RunSpec,
    physics_dt_s: float | None = None,
    effects: Mapping[str, object] | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> tuple[dict, dict[tuple[str, str, str], Trajectory]]:
    """Run each controller with and without the disturbance on both backends.

    The linear run is always the ideal model; ``effects`` (MuJoCo and loop effects) act on the MuJoCo run only,
    so the difference shows what they change against the ideal.

    Returns (differences, trajectories): differences[case][controller] = max |theta_mujoco - theta_linear| in
    rad over the samples; trajectories keyed (backend, case, controller).
    """
    diffs: dict = {}
    trajs: dict = {}
    total, done = len(CASES) * len(ORDER), 0
    dt = base.replace(backend="mujoco").backend_option("physics_dt_s") if physics_dt_s is None else physics_dt_s
    if isinstance(dt, str):  # auto: the backends are compared at the reference step, where RK4 is exact to 1e-11
        dt = PHYSICS_DT_S
    for case, dist in CASES:
        for c in ORDER:
            spec = base.replace(controller=c, filter=None, disturbance=dist, effects={})
            lin = simulate(spec.replace(backend="linear"))
            mj = simulate(spec.replace(backend="mujoco", physics_dt_s=dt, effects=dict(effects or {})))
            trajs[("linear", case, c)] = lin
            trajs[("mujoco", case, c)] = mj
            n = min(lin.n_steps, mj.n_steps)
            diffs.setdefault(case, {})[c] = float(np.max(np.abs(mj.theta[:n] - lin.theta[:n])))
            done += 1
            if progress is not None:
                progress(done, total, f"{case} {c}")
    return diffs, trajs
