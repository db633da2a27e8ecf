"""Tracking and safety metrics as pure functions of a trajectory (eq. 49, 50 and the safe set)."""

from __future__ import annotations

import math

import numpy as np

from rcbf.core.protocols import STATUS_FALLBACK, STATUS_NONE
from rcbf.core.trajectory import Trajectory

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


# The figures compute_metrics reports for every run (some more with a velocity limit).
METRIC_KEYS = ("max_error_deg", "max_error_signed_deg", "rms_ess_deg", "rms_ess_window_s", "rms_ess_note",
               "overshoot_pct", "t_ss_s", "theta_max_rad", "max_violation_rad", "max_violation_sampled_rad",
               "steps_outside", "steps_outside_sampled", "min_h_rad", "min_h_sampled_rad", "cbf_active_fraction",
               "qp_infeasible", "qp_fallback", "qp_solves", "peak_u_V", "peak_u_nom_V")


def _unknown_is_outside(excess: np.ndarray) -> np.ndarray:
    """A non-finite angle is never inside: NaN excess becomes +inf (counted outside by every safety figure)."""
    return np.where(np.isnan(excess), np.inf, excess)


def hold_excess(traj: Trajectory) -> np.ndarray:
    """How far the true angle left the safe set anywhere in each hold, max(|theta(t)|) - theta_max (rad, (n,)).

    Uses the hold extremes (between samples included) and the sample itself; negative inside the safe set,
    +inf where the state is not finite (NaN or inf: nothing says it stayed inside).
    """
    peak = np.maximum(np.abs(traj.theta_hold_min), np.abs(traj.theta_hold_max))
    return _unknown_is_outside(np.maximum(peak, np.abs(traj.theta)) - traj.theta_max_rad)


def compute_metrics(traj: Trajectory) -> dict[str, float | int | bool | str | None]:
    """All metrics of one run; degrees only in names ending ``_deg``. Wall-clock timings: :func:`timing_metrics`.

    Tracking figures use the measured output y and error e (what the paper computes); safety figures use the
    true angle theta (what the hardware does), over continuous time: ``max_violation_rad``, ``steps_outside``
    and ``min_h_rad`` include the extremes between samples; the ``_sampled`` variants use the control
    instants only.
    """
    theta_max = traj.theta_max_rad
    n = traj.n_steps
    if n == 0:  # nothing was simulated: every figure is unknown, none is zero
        return {**dict.fromkeys(METRIC_KEYS), "theta_max_rad": theta_max, "n_steps": 0, "steps_run": 0,
                "n_planned": traj.n_planned, "diverged": traj.diverged, "stop_reason": traj.stop_reason or "no step"}
    A = traj.amplitude_rad
    r_peak = float(np.max(np.abs(traj.r)))
    k_ss = settling_index(traj.e, r_peak)
    window_s = None if k_ss is None else (n - k_ss) * traj.ts
    rms = rms_ess(traj.e, k_ss)
    rms_note = ""
    if k_ss is None:
        rms_note = "the error never settled within 5 % of the reference peak"
    elif traj.period_s and window_s < traj.period_s - 0.5 * traj.ts:
        band = f"5 % of the reference peak ({math.degrees(SETTLE_FRACTION * r_peak):.3g} deg)"
        n_period = round(traj.period_s / traj.ts)
        outside = np.abs(traj.e) > SETTLE_FRACTION * r_peak
        periodic = n >= 3 * n_period and all(outside[n - (j + 1) * n_period:n - j * n_period].any() for j in range(3))
        if periodic:  # the error leaves the band in every one of the last three periods: it does not settle
            rms_note = (f"|e| leaves {band} in each of the last three reference periods (last at "
                        f"t = {(k_ss - 1) * traj.ts:.4g} s): the error does not settle into the band, so there is "
                        "no steady-state window")
        else:
            rms_note = (f"|e| was above {band} at t = {(k_ss - 1) * traj.ts:.4g} s, less than one reference period "
                        f"({traj.period_s:g} s) before the end: the run ({n * traj.ts:.3g} s) is too short to tell "
                        "whether it settles")
        rms = math.nan
    sampled = _unknown_is_outside(np.abs(traj.theta) - theta_max)
    excess = hold_excess(traj)
    has_qp = traj.qp_status != STATUS_NONE
    out: dict[str, float | int | bool | str | None] = {
        "max_error_deg": math.degrees(float(np.max(np.abs(traj.e)))),
        # Diagnostic only (not the paper's definition): the signed maximum max(e), as MATLAB's max(e) gives.
        # The paper's Max Error column is consistent with it (README, "Reproduction").
        "max_error_signed_deg": math.degrees(float(np.max(traj.e))),
        "rms_ess_deg": None if math.isnan(rms) else math.degrees(rms),
        "rms_ess_window_s": window_s,
        "rms_ess_note": rms_note,
        "overshoot_pct": overshoot_pct(traj.y, A),
        "t_ss_s": None if k_ss is None else float(traj.t[k_ss]),
        "theta_max_rad": theta_max,
        "max_violation_rad": max(0.0, float(np.max(excess))),
        "max_violation_sampled_rad": max(0.0, float(np.max(sampled))),
        "steps_outside": int(np.count_nonzero(excess > 0)),
        "steps_outside_sampled": int(np.count_nonzero(sampled > 0)),
        "min_h_rad": float(-np.max(excess)),
        "min_h_sampled_rad": float(-np.max(sampled)),
        "cbf_active_fraction": float(np.mean(traj.active_upper | traj.active_lower)),
        "qp_infeasible": int(np.count_nonzero(traj.qp_infeasible)),
        "qp_fallback": int(np.count_nonzero(traj.qp_status == STATUS_FALLBACK)),
        "qp_solves": int(np.count_nonzero(has_qp)),
        "peak_u_V": float(np.max(np.abs(traj.u))),
        "peak_u_nom_V": float(np.max(np.abs(traj.u_nom))),
    }
    if math.isfinite(traj.omega_max_rad_s):
        w_peak = np.maximum(np.abs(traj.omega_hold_min), np.abs(traj.omega_hold_max))
        w_excess = _unknown_is_outside(np.maximum(w_peak, np.abs(traj.omega)) - traj.omega_max_rad_s)
        w_sampled = _unknown_is_outside(np.abs(traj.omega) - traj.omega_max_rad_s)
        out["omega_max_rad_s"] = traj.omega_max_rad_s
        out["max_omega_violation_rad_s"] = max(0.0, float(np.max(w_excess)))
        out["max_omega_violation_sampled_rad_s"] = max(0.0, float(np.max(w_sampled)))
    out.update({
        "n_steps": n,
        "steps_run": n,
        "n_planned": traj.n_planned,
        "diverged": traj.diverged,
        "stop_reason": traj.stop_reason,
    })
    return out


def timing_metrics(traj: Trajectory) -> dict[str, float]:
    """Wall-clock figures of a run (they differ between identical runs; kept apart from :func:`compute_metrics`)."""
    qp_times = traj.qp_time_s[traj.qp_time_s > 0]
    return {
        "qp_time_median_s": float(np.median(qp_times)) if qp_times.size else 0.0,
        "qp_time_max_s": float(np.max(qp_times)) if qp_times.size else 0.0,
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
        the largest RC correction; ``max_violation`` (rad): the most |theta(t)| exceeded theta_max, between
        samples included (0 if never). Empty arrays when the run is shorter than one period or not periodic.
    """
    names = ("max_abs_error", "rms_error", "max_abs_u_rc", "max_violation")
    if not traj.period_s:
        return np.empty(0), {k: np.empty(0) for k in names}
    ts = traj.ts
    n_period = round(float(traj.period_s) / ts)
    n_periods = traj.n_steps // n_period if n_period > 0 else 0
    cut = n_periods * n_period

    def by_period(x: np.ndarray) -> np.ndarray:
        return np.asarray(x[:cut], dtype=float).reshape(n_periods, n_period)

    e = by_period(traj.e)
    values = {
        "max_abs_error": np.max(np.abs(e), axis=1, initial=0.0),
        "rms_error": np.sqrt(np.mean(e**2, axis=1)) if n_periods else np.empty(0),
        "max_abs_u_rc": np.max(np.abs(by_period(traj.u_rc)), axis=1, initial=0.0),
        "max_violation": np.max(np.maximum(by_period(hold_excess(traj)), 0.0), axis=1, initial=0.0),
    }
    return np.arange(1, n_periods + 1) * n_period * ts, values
