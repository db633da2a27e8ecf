"""The two-mass design model (rcbf.flex.two_mass) against the MuJoCo backend with a compliant gear mesh."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.backends.mujoco.config import MujocoConfig
from rcbf.core.config import PAPER_K, PAPER_TAU, PAPER_TS, ConfigError, PlantParams
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.flex.two_mass import TwoMassParams, continuous_two_mass, srv02_two_mass, two_mass_zoh

# The brief's agreement target for the exact ZOH of the 4-state model against MuJoCo's RK4 at its default step.
AGREEMENT_RAD = 1e-8


def _mujoco_vs_model(k: float, load: str, physics_dt_s: float, n_steps: int) -> tuple[float, np.ndarray]:
    effects = {"gear_stiffness_Nm_per_rad": k, "load": load}
    backend = MujocoBackend(MujocoConfig(physics_dt_s=physics_dt_s, effects=effects))
    backend.reset()
    Ad, Bd = two_mass_zoh(srv02_two_mass(k, load), PAPER_TS)
    rng = np.random.default_rng(1)
    x, worst = np.zeros(4), 0.0
    for _ in range(n_steps):
        u = float(rng.uniform(-5.0, 5.0))
        meas = backend.step(u)
        x = Ad @ x + Bd[:, 0] * u
        worst = max(worst, abs(meas.theta_rad - x[0]))
    q, v = backend.data.qpos, backend.data.qvel
    state = np.array([q[0] + q[1], v[0] + v[1], q[1], v[1]])
    return worst, np.abs(state - x)


@pytest.mark.parametrize("k,load", [(5.0, "disc"), (10.0, "disc"), (5.0, "bar")])
def test_zoh_matches_mujoco_at_default_step(k: float, load: str) -> None:
    worst, _ = _mujoco_vs_model(k, load, 1e-4, 200)
    assert worst <= AGREEMENT_RAD


def test_agreement_is_rk4_truncation() -> None:
    # RK4's global error goes as dt^4: a step 10x finer must shrink the gap by about 1e4 (>= 1e3 asked), so the
    # residual at the default step is the integrator's, not a model difference.
    coarse, _ = _mujoco_vs_model(5.0, "disc", 1e-4, 100)
    fine, state = _mujoco_vs_model(5.0, "disc", 1e-5, 100)
    assert fine <= coarse / 1e3
    assert np.all(state[[0, 2]] <= 1e-11)  # the hidden deflection agrees as well as the measured angle


def test_mass_matrix_is_the_two_rotors() -> None:
    backend = MujocoBackend(MujocoConfig(effects={"gear_stiffness_Nm_per_rad": 5.0}))
    p = srv02_two_mass(5.0)
    # Generalised coordinates (theta_g, phi): M = [[J1 + JL, JL], [JL, JL]].
    import mujoco

    mujoco.mj_forward(backend.model, backend.data)
    M = np.zeros((2, 2))
    mujoco.mj_fullM(backend.model, backend.data, M)
    assert M == pytest.approx(np.array([[p.J_total, p.J_load], [p.J_load, p.J_load]]), rel=1e-12)
    assert p.J_load == pytest.approx(0.5 * 0.04 * 0.05**2, rel=1e-15)  # disc, m r^2 / 2
    assert p.c == pytest.approx(2 * 0.05 * math.sqrt(5.0 * p.J_load), rel=1e-15)


def test_rigid_limit_is_the_paper_plant() -> None:
    # As k -> inf the load follows the gear: theta_L tends to the ZOH of K/(s(tau s + 1)).
    p = srv02_two_mass(1e7)
    Ad, Bd = two_mass_zoh(p, PAPER_TS)
    rigid = discretize_zoh(continuous_model(PlantParams(PAPER_K, PAPER_TAU)), PAPER_TS)
    x4, x2 = np.zeros(4), np.zeros(2)
    for u in np.sin(np.arange(200) * 0.1):
        x4 = Ad @ x4 + Bd[:, 0] * u
        x2 = rigid.A @ x2 + rigid.B[:, 0] * u
        assert x4[0] == pytest.approx(x2[0], abs=1e-6)
    assert p.Am / p.B == pytest.approx(PAPER_K) and p.J_total / p.B == pytest.approx(PAPER_TAU)


def test_resonance_and_bad_input() -> None:
    p = srv02_two_mass(5.0)
    A, _ = continuous_two_mass(p)
    omega = np.abs(np.linalg.eigvals(A)).max()
    assert omega / (2 * math.pi) == pytest.approx(p.resonance_hz, rel=0.01)  # light damping: |s| ~ omega_n
    with pytest.raises(ConfigError):
        srv02_two_mass(0.0)
    with pytest.raises(ConfigError):
        TwoMassParams(1e-3, 5e-5, 0.07, 0.13, math.inf, 0.0)
