"""The physics step proven per run: the same run at half the step, compared on theta and every safety metric.

``numerical_spread`` is the largest difference between the two: of theta at the control instants, of the hold
extremes (what the continuous-time violation is taken from), of each safety metric in rad, and of the counts
(steps outside, infeasible QPs, steps run). A run is converged when every difference in rad is within its
tolerance and every count is equal. The tolerance is NUMERICAL_TOLERANCE_RAD (1e-6 rad) scaled by the run's
largest angle in rad when that exceeds 1 rad: an integrator's error is relative to the state it integrates, so
a run that diverges to 1e3 rad is held to 1e-3 rad.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rcbf.backends.mujoco.timestep import NUMERICAL_TOLERANCE_RAD
from rcbf.core.metrics import compute_metrics
from rcbf.core.trajectory import Trajectory

SAFETY_METRICS_RAD = ("max_violation_rad", "max_violation_sampled_rad")
SAFETY_COUNTS = ("steps_outside", "qp_infeasible")


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    n = min(a.size, b.size)
    if n == 0:
        return 0.0
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.abs(a[:n] - b[:n])
    d = np.where(np.isnan(d) & (np.isnan(a[:n]) == np.isnan(b[:n])), 0.0, d)  # NaN in both: the same
    return float(np.max(np.where(np.isnan(d), math.inf, d)))


def _metric_diff(a: object, b: object) -> float:
    if a is None and b is None:
        return 0.0
    if a is None or b is None:
        return math.inf
    a, b = float(a), float(b)
    if math.isnan(a) and math.isnan(b):
        return 0.0
    d = abs(a - b)
    return math.inf if math.isnan(d) else d


def compare(traj: Trajectory, check: Trajectory, physics_dt_s: float) -> dict:
    """The spread between a run and the same run at half the step (see the module docstring)."""
    m0, m1 = compute_metrics(traj), compute_metrics(check)
    spread: dict[str, object] = {"physics_dt_s": physics_dt_s, "check_dt_s": physics_dt_s / 2}
    spread["theta_rad"] = _max_abs_diff(traj.theta, check.theta)
    # Each hold's extremes over the closed hold (its start theta_k included: an explicit step's sampled extremes
    # start one physics step in, which would differ by |omega| dt / 2 from a run at another step).
    hi0, hi1 = np.fmax(traj.theta_hold_max, traj.theta), np.fmax(check.theta_hold_max, check.theta)
    lo0, lo1 = np.fmin(traj.theta_hold_min, traj.theta), np.fmin(check.theta_hold_min, check.theta)
    spread["theta_hold_rad"] = max(_max_abs_diff(hi0, hi1), _max_abs_diff(lo0, lo1))
    for name in SAFETY_METRICS_RAD:
        spread[name] = _metric_diff(m0.get(name), m1.get(name))
    for name in SAFETY_COUNTS:
        spread[name] = int(abs(int(m0.get(name) or 0) - int(m1.get(name) or 0)))
    spread["steps_run"] = abs(traj.n_steps - check.n_steps)
    with np.errstate(invalid="ignore"):
        scale = float(np.nanmax(np.abs(traj.theta), initial=0.0))
    tol = NUMERICAL_TOLERANCE_RAD * max(1.0, scale if math.isfinite(scale) else 1.0)
    spread["tolerance_rad"] = tol
    worst = max(spread["theta_rad"], spread["theta_hold_rad"], *(spread[n] for n in SAFETY_METRICS_RAD))
    spread["max_rad"] = worst
    spread["within_tolerance"] = bool(worst <= tol and not any(spread[n] for n in (*SAFETY_COUNTS, "steps_run")))
    return spread


# The half-step check runs the closed loop again at twice the physics steps: the run and its check cost about
# three times the run alone (the factor the up-front time estimates of rcbf run and rcbf sweep use).
CHECK_COST_FACTOR = 3


def estimated_wall_s(spec, dt_check: bool = True) -> float:
    """About how many wall seconds ``spec`` takes (its backend's measured speed at its settings), with its
    half-step check when ``dt_check`` and the backend has a numerical step."""
    from rcbf.backends import backend_type

    wall = backend_type(spec.backend).wall_s(spec.backend_request(), spec.scenario.duration_s)
    return wall * (CHECK_COST_FACTOR if dt_check and spec.finer(2) is not None else 1)


def half_step_check(spec, traj: Trajectory) -> tuple[Trajectory, dict] | None:
    """Run ``spec`` again at half its physics step: that run and its :func:`compare` with ``traj`` (None for an
    exact backend)."""
    from rcbf.builder import simulate

    finer = spec.finer(2)
    if finer is None:
        return None
    check = simulate(finer)
    return check, compare(traj, check, spec.backend_settings()["physics_dt_s"])


def numerical_spread(spec, traj: Trajectory) -> dict | None:
    """Run ``spec`` again at half its physics step and compare with ``traj`` (None for an exact backend)."""
    checked = half_step_check(spec, traj)
    return None if checked is None else checked[1]


def describe_spread(spread: dict) -> str:
    """One line on what went over the tolerance, for ``rcbf: warning:``."""
    parts = [f"theta by {spread['theta_rad']:.3g} rad", f"hold extremes by {spread['theta_hold_rad']:.3g} rad"]
    parts += [f"{n} by {spread[n]:.3g}" for n in SAFETY_METRICS_RAD if spread[n] > spread["tolerance_rad"]]
    parts += [f"{n} by {spread[n]}" for n in (*SAFETY_COUNTS, "steps_run") if spread[n]]
    return (f"the run is not converged in the physics step: at half the step ({spread['check_dt_s']:.3g} s) it "
            f"differs in {', '.join(parts)} (tolerance {spread['tolerance_rad']:.3g} rad); its numbers depend on "
            "the step (an ensemble over steps is the honest answer, see rcbf sweep)")


# ------------------------------------------------------------------ the open-loop replay (measured, not used)
# The closed-loop check runs the whole loop again: the controller, the QP and the Python around them are paid a
# second time each control step. ``replay`` redoes only the physics: the voltages the run's plant received
# (u + d under input injection, times K_scale as the backend applies it), each held for its control period,
# through the same model in MuJoCo's C loop (``mujoco.rollout``). At the run's own step it is the run itself, to
# the last bit (tested). At half the step it measures the integration error propagated open-loop, and that does
# NOT bound the closed-loop spread: the closed loop amplifies it (the RC learns its own error period after
# period; a delay adds phase). Measured (bench/physics_dt_speed.py, docs/speed.md): rc-cbf with 2 steps of delay
# 2.5e-7 rad replayed against 3.7e-6 closed-loop; the unfiltered RC with 1 step 1.2e-7 against 2.1e-6. So the
# sweep keeps the closed-loop check; ``replay_spread`` stays for the bench that measured this.


REPLAY_CHUNK_DOUBLES = 2_000_000  # 16 MB of state per rollout call


def replay(spec, traj: Trajectory) -> Trajectory:
    """``traj`` with its angle, hold extremes and velocity replaced by those of its plant inputs replayed
    open-loop on the model and physics step of ``spec`` (``spec.finer(2)`` for the half-step check).

    Everything else (the commands, the QP's record, the reference) is the run's: only the physics is redone.
    """
    import mujoco
    from mujoco import rollout

    from rcbf.backends.mujoco.backend import hermite_peaks  # the backend's own refinement of the hold extremes
    from rcbf.builder import build

    be = build(spec).backend
    be.reset()
    model, data = be.model, be.data
    n, m = traj.n_steps, be.n_substeps
    volts = np.asarray(traj.u[:n], float)
    if spec.scenario.injection == "input":
        volts = volts + np.asarray(traj.d[:n], float)
    volts = volts * be._K_scale
    ctrl = np.tile(np.asarray(data.ctrl, float), (n * m, 1))
    # the model's own input delay as the backend applies it (InputDelay), else each command over its hold
    ctrl[:, be._actuator] = np.repeat(volts, m) if be.input_delay is None else be.input_delay.per_step(volts)
    what = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(model, what))
    mujoco.mj_getState(model, data, state0, what)
    th0, om0 = be._state()  # before the rollout, which leaves ``data`` at its last state
    q0, v0 = 1, 1 + model.nq  # FULLPHYSICS: time, qpos, qvel, act, ... (and the sensors' histories)
    th, om = np.empty(n * m), np.empty(n * m)
    # Whole holds at a time, at most REPLAY_CHUNK_DOUBLES of state out (the hold sensors' histories make a
    # compliant mesh's state thousands of numbers long); each chunk starts from the last one's final state.
    per_chunk = max(1, REPLAY_CHUNK_DOUBLES // (state0.size * m)) * m
    for start in range(0, n * m, per_chunk):
        stop = min(start + per_chunk, n * m)
        states, _ = rollout.rollout(model, data, state0, ctrl[None, start:stop], nstep=stop - start)
        states = states[0]
        th[start:stop] = states[:, q0 + be._qpos]
        om[start:stop] = states[:, v0 + be._qvel]
        if be._mesh is not None:
            th[start:stop] += states[:, q0 + be._mesh[0]]
            om[start:stop] += states[:, v0 + be._mesh[1]]
        state0 = states[-1].copy()
    th = np.concatenate(([th0], th))
    om = np.concatenate(([om0], om))
    holds = np.lib.stride_tricks.sliding_window_view(th, m + 1)[::m]  # hold k: th[k m .. (k + 1) m]
    lo, hi = holds.min(axis=1), holds.max(axis=1)
    turn, peak = hermite_peaks(th, om, be.config.physics_dt_s)
    np.minimum.at(lo, turn // m, peak)
    np.maximum.at(hi, turn // m, peak)
    return dataclasses.replace(traj, theta=th[:-1:m][:n].copy(), omega=om[:-1:m][:n].copy(),
                               theta_hold_min=lo, theta_hold_max=hi)


def replay_spread(spec, traj: Trajectory) -> dict:
    """:func:`compare` of ``traj`` with its plant inputs replayed open-loop at half its step (see above: a lower
    figure than the closed-loop check's, not a bound on it)."""
    return compare(traj, replay(spec.finer(2), traj), spec.backend_settings()["physics_dt_s"])


__all__ = ["CHECK_COST_FACTOR", "compare", "describe_spread", "estimated_wall_s", "half_step_check", "numerical_spread",
           "replay", "replay_spread"]
