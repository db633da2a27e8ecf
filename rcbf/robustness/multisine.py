"""P~s on a dense grid: the PD loop excited by one Schroeder multisine over whole periods, Y/R line by line.

The reference is a sum of equal sines at every line f_m = m / (N Ts) of a period of N samples, for f from
F_MIN_HZ to just below Nyquist, with Schroeder's phases phi_m = -pi m (m - 1) / M (a low crest factor, so the
peak stays small for the power put in). After N_SETTLE_PERIODS periods (the loop's transient, and a lightly
damped gear mode, ring out) the response is averaged over N_MEASURE_PERIODS whole periods and taken at each
line by FFT: no leakage, every line at once. N = 800 at Ts = 5 ms: 0.25 Hz lines, 398 of them from 0.5 Hz to
99.75 Hz (the 18 stepped sines of :mod:`rcbf.robustness.prediction` step over the compliant gear's resonance).
"""

from __future__ import annotations

import math

import numpy as np

from rcbf.backends import backend_type
from rcbf.builder import RunSpec, build
from rcbf.core.config import PAPER_TS, ControllerParams, Scenario
from rcbf.core.loop import run

N_PERIOD = 800  # samples in one period: lines every 1 / (N_PERIOD Ts) = 0.25 Hz
F_MIN_HZ = 0.5
N_SETTLE_PERIODS = 1
N_MEASURE_PERIODS = 2
PEAK_RAD = 0.2  # the multisine's peak: inside the safe set, large against Coulomb friction (as the stepped sines)


def lines(n_period: int = N_PERIOD, ts: float = PAPER_TS, f_min_hz: float = F_MIN_HZ) -> np.ndarray:
    """The excited DFT bins m of a period of ``n_period`` samples: f_min <= m / (n Ts) < Nyquist."""
    m0 = math.ceil(f_min_hz * n_period * ts - 1e-9)
    return np.arange(m0, (n_period + 1) // 2)


def schroeder_multisine(n_period: int, bins: np.ndarray, peak: float) -> np.ndarray:
    """One period (``n_period`` samples) of equal sines at ``bins`` with Schroeder's phases, scaled to ``peak``."""
    k = np.arange(n_period)
    m_count = bins.size
    idx = np.arange(1, m_count + 1)
    phases = -math.pi * idx * (idx - 1) / m_count
    x = np.sum(np.cos(2 * math.pi * np.outer(bins, k) / n_period + phases[:, None]), axis=0)
    return peak * x / np.max(np.abs(x))


def measure_stabilized_plant_dense(
    effects: dict, backend: str = "mujoco", ctrl: ControllerParams | None = None, seed: int = 0,
    physics_dt_s: object = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """P~s(e^{jw Ts}) = Y/R of the PD loop with the effects on, at every multisine line (Hz, complex)."""
    freqs, ps, _ = measure_with_peak_voltage(effects, backend, ctrl, seed, physics_dt_s)
    return freqs, ps


def measure_with_peak_voltage(
    effects: dict, backend: str = "mujoco", ctrl: ControllerParams | None = None, seed: int = 0,
    physics_dt_s: object = "auto",
) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`measure_stabilized_plant_dense` and the peak |u| (V) the plant received during it: where an
    amplifier limit clipped it, Y/R is not a frequency response (a clipping loop is not linear)."""
    ctrl = ctrl or ControllerParams()
    ts, n = PAPER_TS, N_PERIOD
    bins = lines(n, ts)
    period = schroeder_multisine(n, bins, PEAK_RAD)
    n_total = (N_SETTLE_PERIODS + N_MEASURE_PERIODS) * n
    r = np.tile(period, N_SETTLE_PERIODS + N_MEASURE_PERIODS)
    options = {"physics_dt_s": physics_dt_s} if backend_type(backend).option("physics_dt_s") else {}
    spec = RunSpec(controller="pd", backend=backend, effects=effects, seed=seed, gains=ctrl,
                   scenario=Scenario(duration_s=n_total * ts), backend_options=options)
    parts = build(spec)
    traj = run(parts.backend, parts.controller, None, r, np.zeros_like(r), theta_max_rad=math.inf,
               sensor=parts.sensor, actuator=parts.actuator)
    freqs = bins / (n * ts)
    peak_u = float(np.max(np.abs(traj.u))) if traj.n_steps else math.nan
    if traj.n_steps < n_total or not np.all(np.isfinite(traj.y)):  # the PD loop itself diverged
        return freqs, np.full(bins.size, complex(math.inf, 0)), peak_u
    y = traj.y[N_SETTLE_PERIODS * n:].reshape(N_MEASURE_PERIODS, n).mean(axis=0)
    return freqs, np.fft.fft(y)[bins] / np.fft.fft(period)[bins], peak_u


def linearised_stabilized_plant(effects: dict, freqs_hz: np.ndarray, ctrl: ControllerParams | None = None,
                                physics_dt_s: object = "auto") -> np.ndarray:
    """P~s at ``freqs_hz`` from the MuJoCo model linearised at rest, in closed form.

    The hold map x+ = Phi x + Gamma u (one control period of MuJoCo steps, x = [qpos, qvel, act]) is found by
    central differences of MuJoCo's own stepping (``mjd_transitionFD`` does not take RK4); the load angle is
    theta = c x (shaft + mesh). Then P(z) = c (z I - Phi)^-1 Gamma, the paper's PD
    C(z) = Kp + Kd (1 - z^-1) / Ts and P~s = C P / (1 + C P). Valid where the effects are smooth (no contact,
    no friction loss): an independent check of :func:`measure_stabilized_plant_dense`, which measures the
    closed loop the controller code runs.
    """
    import mujoco

    from rcbf.backends.mujoco.backend import MujocoBackend
    from rcbf.backends.mujoco.config import MESH_JOINT, MujocoConfig

    ctrl = ctrl or ControllerParams()
    be = MujocoBackend(MujocoConfig(physics_dt_s=physics_dt_s, effects=effects))
    model, data = be.model, be.data
    nq, nv, na = model.nq, model.nv, model.na
    nx = nq + nv + na

    def hold(x: np.ndarray, u: float) -> np.ndarray:
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:], data.act[:] = x[:nq], x[nq:nq + nv], x[nq + nv:]
        data.ctrl[be._actuator] = u * float(be.config.effect("K_scale"))
        mujoco.mj_step(model, data, nstep=be.n_substeps)
        return np.concatenate([data.qpos, data.qvel, data.act])

    eps = 1e-4  # the model is linear at rest (no contact, no friction loss): differences are exact to rounding
    phi = np.column_stack([(hold(e, 0.0) - hold(-e, 0.0)) / (2 * eps) for e in eps * np.eye(nx)])
    gamma = (hold(np.zeros(nx), eps) - hold(np.zeros(nx), -eps)) / (2 * eps)
    c = np.zeros(nx)
    for joint in ("load_shaft", MESH_JOINT):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        if jid >= 0:
            c[int(model.jnt_qposadr[jid])] = 1.0
    z = np.exp(2j * math.pi * np.asarray(freqs_hz) * PAPER_TS)
    P = np.array([c @ np.linalg.solve(zi * np.eye(nx) - phi, gamma) for zi in z])
    C = ctrl.kp + ctrl.kd * (1 - 1 / z) / PAPER_TS
    return C * P / (1 + C * P)


__all__ = ["linearised_stabilized_plant", "lines", "measure_stabilized_plant_dense", "schroeder_multisine"]
