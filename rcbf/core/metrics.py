"""Tracking and safety metrics as pure functions of a trajectory (eq. 49, 50 and DESIGN.md)."""

from __future__ import annotations

import math

import numpy as np

from rcbf.core.trajectory import STATUS_FALLBACK, STATUS_NONE, Trajectory

SETTLE_FRACTION = 0.05  # t_ss: |e| stays within 5 % of the reference peak (paper, after eq. 50)


def overshoot_pct(y: np.ndarray, amplitude: float) -> float:
    """Eq. 49: ((max y + |min y|) - 2A) / (2A) x 100, reported as 0 when negative."""
    value = ((float(np.max(y)) + abs(float(np.min(y)))) - 2.0 * amplitude) / (2.0 * amplitude) * 100.0
    return max(0.0, value)


def settling_index(e: np.ndarray, r_peak: float) -> int | None:
    """First sample index after which |e| stays within 5 % of the reference peak; None if it never does."""
    outside = np.nonzero(np.abs(e) > SETTLE_FRACTION * r_peak)[0]
    if outside.size == 0:
        return 0
    k = int(outside[-1]) + 1
    return k if k < e.shape[0] else None


def rms_ess(e: np.ndarray, k_ss: int | None) -> float:
    """Eq. 50: RMS of the error over the samples from the settling index on (NaN if never settled)."""
    if k_ss is None:
        return math.nan
    tail = e[k_ss:]
    return float(np.sqrt(np.mean(tail**2)))


def compute_metrics(traj: Trajectory, theta_max_rad: float | None = None) -> dict[str, float | int | None]:
    """All metrics of one run; degrees only in names ending ``_deg``.

    Tracking figures use the measured output y and error e (what the paper computes); safety figures use the
    true angle theta (what the hardware does).
    """
    meta = traj.meta
    A = float(meta.get("amplitude_rad", np.max(np.abs(traj.r))))
    theta_max = float(theta_max_rad if theta_max_rad is not None else meta.get("theta_max_rad", math.inf))
    r_peak = float(np.max(np.abs(traj.r)))
    k_ss = settling_index(traj.e, r_peak)
    excess = np.abs(traj.theta) - theta_max
    has_qp = traj.qp_status != STATUS_NONE
    qp_times = traj.qp_time_s[traj.qp_time_s > 0]
    n = traj.n_steps
    return {
        "max_error_deg": math.degrees(float(np.max(np.abs(traj.e)))),
        # Diagnostic only (not the paper's definition): the signed maximum max(e), as MATLAB's max(e) gives.
        # The paper's Max Error column is consistent with it (README, "Reproduction").
        "max_error_signed_deg": math.degrees(float(np.max(traj.e))),
        "rms_ess_deg": math.degrees(rms_ess(traj.e, k_ss)),
        "overshoot_pct": overshoot_pct(traj.y, A),
        "t_ss_s": None if k_ss is None else float(traj.t[k_ss]) if k_ss < n else None,
        "max_violation_rad": max(0.0, float(np.max(excess))),
        "steps_outside": int(np.count_nonzero(excess > 0)),
        "min_h_rad": float(min(np.min(traj.h_upper), np.min(traj.h_lower))),
        "cbf_active_fraction": float(np.mean(traj.active_upper | traj.active_lower)) if n else 0.0,
        "qp_infeasible": int(np.count_nonzero(traj.qp_infeasible)),
        "qp_fallback": int(np.count_nonzero(traj.qp_status == STATUS_FALLBACK)),
        "qp_solves": int(np.count_nonzero(has_qp)),
        "peak_u_V": float(np.max(np.abs(traj.u))),
        "peak_u_nom_V": float(np.max(np.abs(traj.u_nom))),
        "qp_time_median_s": float(np.median(qp_times)) if qp_times.size else 0.0,
        "qp_time_max_s": float(np.max(qp_times)) if qp_times.size else 0.0,
        "n_steps": n,
    }


def per_period(traj: Trajectory) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """How the run evolves period by period: one value per complete reference period.

    A repetitive controller learns once per period, so its convergence (or divergence) shows in these numbers
    long before it shows in a plot of the whole run.

    Returns
    -------
    t_end : array, shape (P,)
        The end of each complete period, P Ts_period in s (P = 1 .. number of complete periods).
    values : dict of arrays, shape (P,)
        ``max_abs_error`` and ``rms_error`` (rad): max |e| and RMS e over the period; ``max_abs_u_rc`` (rad):
        the largest RC correction; ``max_violation`` (rad): the most |theta| exceeded theta_max (0 if never).
        Empty arrays when the run is shorter than one period or its metadata gives no period.
    """
    period_s, ts = traj.meta.get("period_s"), traj.meta.get("ts")
    names = ("max_abs_error", "rms_error", "max_abs_u_rc", "max_violation")
    if not period_s or not ts:
        return np.empty(0), {k: np.empty(0) for k in names}
    n_period = round(float(period_s) / float(ts))
    n_periods = traj.n_steps // n_period if n_period > 0 else 0
    cut = n_periods * n_period

    def by_period(x: np.ndarray) -> np.ndarray:
        return np.asarray(x[:cut], dtype=float).reshape(n_periods, n_period)

    e = by_period(traj.e)
    theta_max = float(traj.meta.get("theta_max_rad", math.inf))
    values = {
        "max_abs_error": np.max(np.abs(e), axis=1, initial=0.0),
        "rms_error": np.sqrt(np.mean(e**2, axis=1)) if n_periods else np.empty(0),
        "max_abs_u_rc": np.max(np.abs(by_period(traj.u_rc)), axis=1, initial=0.0),
        "max_violation": np.max(np.maximum(np.abs(by_period(traj.theta)) - theta_max, 0.0), axis=1, initial=0.0),
    }
    return np.arange(1, n_periods + 1) * n_period * float(ts), values
