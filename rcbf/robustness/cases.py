"""One robustness case: a run described by a flat dict (a sweep's unit of work), run and reduced to one result row."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from rcbf.builder import RunSpec, simulate
from rcbf.core.config import Scenario
from rcbf.core.metrics import compute_metrics
from rcbf.core.trajectory import Trajectory
from rcbf.parts.effects import EFFECTS

# RC divergence: the error or the RC correction in the last period exceeds this multiple of its value in the
# second period (the first period in which the RC acts), or the run produced non-finite values.
RC_GROWTH_LIMIT = 2.0

ROW_METRICS = ("max_violation_rad", "max_violation_sampled_rad", "rms_ess_deg", "rms_ess_window_s",
               "max_error_deg", "max_error_signed_deg", "overshoot_pct", "qp_infeasible", "qp_fallback",
               "steps_outside", "peak_u_V", "cbf_active_fraction", "t_ss_s")

# Controller and filter parameters a case (a sweep axis) may set: the name in a scenario file -> the RunSpec
# field, with its unit.
PARAMETERS: dict[str, tuple[str, str]] = {
    "kp": ("kp", "V/rad"),
    "kd": ("kd", "V s/rad"),
    "lambda": ("lambda_", "1/s"),
    "theta_max": ("theta_max_rad", "rad"),
    "omega_max": ("omega_max_rad_s", "rad/s"),
    "lambda_omega": ("lambda_omega", "1/s"),
    "period": ("period_s", "s"),
    "amplitude": ("amplitude_rad", "rad"),
    "u_min": ("u_min_V", "V"),
    "u_max": ("u_max_V", "V"),
    "disturbance_bound": ("disturbance_bound_V", "V"),
}
DEFAULT_BACKEND = "mujoco"


def rc_growth(traj: Trajectory, n_period: int) -> float:
    """max(|e| growth, |u_rc| growth) from the second to the last period (inf if non-finite); NaN if too short."""
    n = traj.n_steps
    if n < 3 * n_period:
        return math.nan
    if not (np.all(np.isfinite(traj.e)) and np.all(np.isfinite(traj.u_rc))):
        return math.inf
    second = slice(n_period, 2 * n_period)
    last = slice(n - n_period, n)
    ratios = []
    for x in (traj.e, traj.u_rc):
        base = float(np.max(np.abs(x[second])))
        end = float(np.max(np.abs(x[last])))
        if base > 0:
            ratios.append(end / base)
    return max(ratios) if ratios else 0.0


def effect_columns(effects: Mapping) -> dict:
    """Every effect's value in this case (neutral where not set), for one flat result row."""
    return {name: effects.get(name, spec.neutral) for name, spec in EFFECTS.items()}


def parameter_columns(params: Mapping) -> dict:
    """Every sweepable parameter's value in this case (empty where the run's default applies)."""
    return {name: params.get(name) for name in PARAMETERS}


def case_spec(case: Mapping) -> RunSpec:
    """The RunSpec of a case dict.

    Parameters
    ----------
    case : dict with ``controller`` (a registered name or user code ``FILE.py:NAME``), and optionally
        ``filter``, ``effects`` (name -> value), ``params`` (see PARAMETERS), ``backend`` (default mujoco),
        ``seed``, ``reference``, ``disturbance``, ``duration_s``, ``physics_dt_s`` (a number or ``auto``),
        ``model_path`` (an MJCF), ``remedy``, ``dt_check`` (default true: the half-step check and, where it
        fails, the ensemble).
    """
    scen = Scenario(reference=case.get("reference", "paper"), disturbance=case.get("disturbance", "paper"),
                    duration_s=float(case.get("duration_s", 20.0)))
    spec = RunSpec(controller=case["controller"], filter=case.get("filter"),
                   backend=case.get("backend", DEFAULT_BACKEND), scenario=scen,
                   effects=dict(case.get("effects", {})), remedy=case.get("remedy", "none"),
                   seed=int(case.get("seed", 0)))
    if "physics_dt_s" in case:
        dt = case["physics_dt_s"]
        spec = spec.replace(physics_dt_s=dt if isinstance(dt, str) else float(dt))
    if "model_path" in case:
        spec = spec.replace(model_path=str(case["model_path"]))
    params = {PARAMETERS[k][0]: v for k, v in dict(case.get("params", {})).items()}
    return spec.replace(**params) if params else spec


def case_row_head(case: Mapping) -> dict:
    """The identification columns of a case's row (also for a case that raised)."""
    return {"case_id": str(case["case_id"]), "controller": case["controller"],
            "filter": case.get("filter") or "", "backend": case.get("backend", DEFAULT_BACKEND),
            "remedy": case.get("remedy", "none"), "seed": int(case.get("seed", 0)),
            **effect_columns(case.get("effects", {})), **parameter_columns(case.get("params", {}))}


def run_case(case: Mapping) -> dict:
    """Run one case and return its result row: identification, every effect and parameter, the metrics,
    ``rc_growth``, ``rc_diverged``, ``diverged`` and ``steps_run``."""
    spec = case_spec(case)
    traj = simulate(spec)
    m = compute_metrics(traj)
    uses_rc = getattr(spec, "controller_name", "") == "rc"
    n_period = spec.scenario.n_period
    growth = rc_growth(traj, n_period) if uses_rc and n_period else math.nan
    if traj.diverged:
        growth = math.inf
    row = case_row_head(case)
    row.update({k: m.get(k) for k in ROW_METRICS})
    row["rc_growth"] = growth
    # NaN growth (a run shorter than three periods) is "not measured": left empty, neither True nor False.
    measured = uses_rc and not math.isnan(growth)
    row["rc_diverged"] = bool(growth == math.inf or growth > RC_GROWTH_LIMIT) if measured else None
    row["diverged"] = traj.diverged
    row["steps_run"] = traj.n_steps
    row["n_planned"] = traj.n_planned
    row["stop_reason"] = traj.stop_reason
    from rcbf.robustness.ensemble import numerics_columns  # the step, its check and, if needed, the ensemble

    row.update(numerics_columns(spec, traj, bool(case.get("dt_check", True))))
    return row


__all__ = ["PARAMETERS", "ROW_METRICS", "case_spec", "effect_columns", "rc_growth", "run_case"]
