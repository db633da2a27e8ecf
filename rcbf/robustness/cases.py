"""One robustness case: a controller, a set of effects and a remedy, run and reduced to one result row."""

from __future__ import annotations

import math

import numpy as np

from rcbf.core.config import CBFParams, ControllerParams, PlantParams, Scenario
from rcbf.core.metrics import compute_metrics
from rcbf.core.trajectory import Trajectory
from rcbf.robustness.effects import EFFECTS, build_effects
from rcbf.robustness.remedies import REMEDIES, apply_remedy
from rcbf.runner import simulate

# RC divergence: the error or the RC correction in the last period exceeds this multiple of its value in the
# second period (the first period in which the RC acts), or the run produced non-finite values.
RC_GROWTH_LIMIT = 2.0

ROW_METRICS = ("max_violation_rad", "rms_ess_deg", "max_error_deg", "overshoot_pct", "qp_infeasible",
               "qp_fallback", "steps_outside", "peak_u_V", "cbf_active_fraction", "t_ss_s")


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


def effect_columns(effects: dict) -> dict:
    """Every effect's value in this case (neutral where not set), for one flat result row."""
    return {name: effects.get(name, spec.neutral) for name, spec in EFFECTS.items()}


def simulate_with_effects(
    scenario: Scenario, effects: dict, remedy: str = "none", backend: str = "mujoco", seed: int = 0,
    physics_dt_s: float = 1e-4,
) -> Trajectory:
    """One run of ``scenario`` with unmodeled ``effects`` on and a ``remedy`` applied, controllers designed on
    the paper's plant."""
    plant, ctrl = PlantParams(), ControllerParams()
    fx = build_effects(effects, backend, seed=seed, plant=plant, ts=ctrl.ts, cbf=CBFParams())
    rem = apply_remedy(remedy, fx, plant, ctrl)
    be = fx.backend(backend, plant, ctrl.ts, physics_dt_s)
    return simulate(scenario, fx.plant, ctrl, rem.cbf, backend=be, sensor=rem.sensor, actuator=rem.actuator,
                    design_plant=plant, nominal_hook=rem.nominal_hook, wrap_filter=rem.wrap_filter,
                    design_P=rem.design_P)


def run_case(case: dict) -> dict:
    """Run one case and return its result row.

    Parameters
    ----------
    case : dict with ``case_id`` (str), ``controller``, ``effects`` (dict name -> value), and optionally
        ``backend`` (default mujoco), ``seed``, ``reference``, ``disturbance``, ``duration_s``, ``remedy``.

    Returns
    -------
    dict with case_id, controller, backend, remedy, seed, every effect, the metrics, rc_growth, rc_diverged.
    """
    backend = case.get("backend", "mujoco")
    controller = case["controller"]
    effects = dict(case.get("effects", {}))
    remedy = case.get("remedy", "none")
    seed = int(case.get("seed", 0))
    scen = Scenario(controller=controller, reference=case.get("reference", "paper"),
                    disturbance=case.get("disturbance", "paper"), duration_s=float(case.get("duration_s", 20.0)))
    traj = simulate_with_effects(scen, effects, remedy, backend, seed, float(case.get("physics_dt_s", 1e-4)))
    m = compute_metrics(traj)
    growth = rc_growth(traj, ControllerParams().n_period) if scen.uses_rc else math.nan
    if traj.meta.get("diverged"):
        growth = math.inf
    row = {"case_id": str(case["case_id"]), "controller": controller, "backend": backend, "remedy": remedy,
           "seed": seed, **effect_columns(effects)}
    row.update({k: m[k] for k in ROW_METRICS})
    row["rc_growth"] = growth
    # NaN growth (a run shorter than three periods) is "not measured", not divergence.
    row["rc_diverged"] = bool(scen.uses_rc and (growth == math.inf or growth > RC_GROWTH_LIMIT))
    row["diverged"] = bool(traj.meta.get("diverged", False))
    row["steps_run"] = traj.n_steps
    return row


__all__ = ["REMEDIES", "effect_columns", "rc_growth", "run_case", "simulate_with_effects"]
