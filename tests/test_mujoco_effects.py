"""MuJoCo-side effects show their physical signature: backlash dead band, Coulomb break-away, cogging ripple."""

import math

import mujoco
import numpy as np
import pytest

from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.backends.mujoco.config import MESH_JOINT, MujocoConfig
from rcbf.backends.mujoco.srv02 import derive_params


def _mesh_angle(be: MujocoBackend) -> float:
    j = mujoco.mj_name2id(be.model, mujoco.mjtObj.mjOBJ_JOINT, MESH_JOINT)
    return float(be.data.qpos[be.model.jnt_qposadr[j]])


def test_backlash_is_a_dead_band_between_gear_and_load():
    b = 0.02  # rad of total play
    be = MujocoBackend(MujocoConfig(effects={"backlash_rad": b}))
    be.reset()
    rel = []
    for k in range(800):  # 4 s of a 1 Hz, 1 V sine: the gear reverses and the load lags inside the play
        be.step(math.sin(2 * math.pi * k * 0.005))
        rel.append(_mesh_angle(be))
    rel = np.array(rel)
    # The limit is stiffened (time constant 4 dt), so it can be pressed slightly past b/2.
    assert np.max(np.abs(rel)) <= b / 2 * 1.05
    assert np.max(rel) > 0.8 * b / 2 and np.min(rel) < -0.8 * b / 2  # both flanks of the play are reached


def test_coulomb_friction_holds_below_break_away_voltage():
    p = derive_params()
    coulomb = 0.02  # N m at the load shaft
    breakaway_V = coulomb / p.Am  # torque per volt Am at stall
    be = MujocoBackend(MujocoConfig(effects={"coulomb_Nm": coulomb}))
    be.reset()
    for _ in range(100):
        m = be.step(0.5 * breakaway_V)
    # MuJoCo's frictionloss is a soft constraint: below break-away the shaft creeps instead of sticking. The
    # free-running speed at this voltage would be K V; friction must hold it to a small fraction of that.
    free_speed = p.K * 0.5 * breakaway_V
    assert abs(m.omega_rad_s) < 0.05 * free_speed
    be.reset()
    for _ in range(100):
        m = be.step(3.0 * breakaway_V)
    # Above break-away the shaft runs at the speed where Am V = Bv w + coulomb: w = (Am V - coulomb) / Bv.
    w_expected = (p.Am * 3.0 * breakaway_V - coulomb) / (p.damping + p.B_emf)  # damping is the retuned Beq
    assert m.omega_rad_s == pytest.approx(w_expected, rel=0.02)


def test_cogging_makes_velocity_ripple_at_constant_voltage():
    plain = MujocoBackend(MujocoConfig())
    cog = MujocoBackend(MujocoConfig(effects={"cogging_Nm": 2e-3}))
    w_plain, w_cog = [], []
    plain.reset()
    cog.reset()
    for _ in range(400):
        w_plain.append(plain.step(3.0).omega_rad_s)
        w_cog.append(cog.step(3.0).omega_rad_s)
    tail_plain, tail_cog = np.array(w_plain[200:]), np.array(w_cog[200:])
    assert np.ptp(tail_plain) < 1e-9  # steady speed without cogging
    assert np.ptp(tail_cog) > 1e-3  # ripple with it
