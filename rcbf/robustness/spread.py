"""The physics step proven per run: the same run at half the step, compared on theta and every safety metric.

``numerical_spread`` is the largest difference between the two: of theta at the control instants, of the hold
extremes (what the continuous-time violation is taken from), of each safety metric in rad, and of the counts
(steps outside, infeasible QPs, steps run). A run is converged when every difference in rad is within its
tolerance and every count is equal. The tolerance is NUMERICAL_TOLERANCE_RAD (1e-6 rad) scaled by the run's
largest angle in rad when that exceeds 1 rad: an integrator's error is relative to the state it integrates, so
a run that diverges to 1e3 rad is held to 1e-3 rad.
"""

from __future__ import annotations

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


def numerical_spread(spec, traj: Trajectory) -> dict | None:
    """Run ``spec`` again at half its physics step and compare with ``traj`` (None for an exact backend)."""
    from rcbf.builder import simulate

    finer = spec.finer(2)
    if finer is None:
        return None
    check = simulate(finer)
    return compare(traj, check, spec.backend_settings()["physics_dt_s"])


def describe_spread(spread: dict) -> str:
    """One line on what went over the tolerance, for ``rcbf: warning:``."""
    parts = [f"theta by {spread['theta_rad']:.3g} rad", f"hold extremes by {spread['theta_hold_rad']:.3g} rad"]
    parts += [f"{n} by {spread[n]:.3g}" for n in SAFETY_METRICS_RAD if spread[n] > spread["tolerance_rad"]]
    parts += [f"{n} by {spread[n]}" for n in (*SAFETY_COUNTS, "steps_run") if spread[n]]
    return (f"the run is not converged in the physics step: at half the step ({spread['check_dt_s']:.3g} s) it "
            f"differs in {', '.join(parts)} (tolerance {spread['tolerance_rad']:.3g} rad); its numbers depend on "
            "the step (an ensemble over steps is the honest answer, see rcbf sweep)")


__all__ = ["compare", "describe_spread", "numerical_spread"]
