"""A robustness case that does not converge in the physics step, reported as an ensemble instead of one number.

Tooth impacts (backlash) and stick-slip (Coulomb friction) make a run sensitive to differences far below
anything measurable: trajectories at two physics steps agree to 1e-7 rad for a while, then part by 1e-2 rad
at every step size. One run's violation is then one draw, not the answer. Such a case runs as an ensemble:
ENSEMBLE_STEPS physics steps (the case's step divided by 1, 2, ...) times ENSEMBLE_PERTURBATIONS seeded
perturbations of the reference amplitude by PERTURBATION_REL (about 1e-9 rad on the paper's 1.13 rad: a
millionth of an encoder count), and reports how many members leave the safe set and the median and range of
the violation and of RMS-ESS. Member 0 (the case's own step, unperturbed) is the row's single run.

A case is an ensemble when it has a non-smooth effect (NON_SMOOTH_EFFECTS), or when its half-step check
(:mod:`rcbf.robustness.spread`) finds it not converged and it did not diverge (a diverging run is judged by
its divergence, not by where it got to).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from rcbf.core.datasheet import ENCODER_CPR
from rcbf.core.metrics import compute_metrics
from rcbf.core.trajectory import Trajectory

NON_SMOOTH_EFFECTS = ("backlash_rad", "coulomb_Nm")
ENSEMBLE_STEPS = (1, 2)  # divisors of the case's physics step
ENSEMBLE_PERTURBATIONS = 4  # per step: the unperturbed run and 3 seeded perturbations
# Relative perturbation of the reference amplitude: 1e-9 x 1.134 rad ~ 1e-9 rad, ~1e-6 of one encoder count
# (2 pi / ENCODER_CPR = 1.53e-3 rad): nothing a controller or a test could tell apart.
PERTURBATION_REL = 1e-9
ENCODER_COUNT_RAD = 2 * math.pi / ENCODER_CPR
ENSEMBLE_METRICS = ("max_violation_rad", "rms_ess_deg")
ENSEMBLE_COLUMNS = ("ensemble_members", "ensemble_outside",
                    *(f"{m}_{s}" for m in ENSEMBLE_METRICS for s in ("median", "min", "max")))


def is_non_smooth(effects: Mapping[str, object]) -> bool:
    """Whether the effects include one whose runs do not converge in the physics step (impacts, stick-slip)."""
    return any(float(effects.get(name, 0.0) or 0.0) > 0 for name in NON_SMOOTH_EFFECTS)


def member_specs(spec) -> list:
    """The ensemble's run descriptions: every step divisor x every perturbation, member 0 the case itself."""
    members = []
    for divisor in ENSEMBLE_STEPS:
        for k in range(ENSEMBLE_PERTURBATIONS):
            s = spec.finer(divisor) if divisor > 1 else spec
            if k:
                rng = np.random.default_rng([spec.seed, divisor, k])
                scale = 1 + PERTURBATION_REL * rng.standard_normal()
                s = s.replace(amplitude_rad=spec.scenario.amplitude_rad * scale)
            members.append(s)
    return members


def summarize(metrics: list[Mapping[str, object]]) -> dict:
    """Member count, how many leave the safe set, and the median and range of each ENSEMBLE_METRICS."""
    row: dict[str, object] = {"ensemble_members": len(metrics),
                              "ensemble_outside": sum(1 for m in metrics if (m.get("max_violation_rad") or 0) > 0)}
    for name in ENSEMBLE_METRICS:
        values = np.array([math.nan if m.get(name) is None else float(m[name]) for m in metrics])
        finite = values[np.isfinite(values)]
        if finite.size:
            row.update({f"{name}_median": float(np.median(finite)), f"{name}_min": float(finite.min()),
                        f"{name}_max": float(finite.max())})
        else:
            row.update({f"{name}_median": None, f"{name}_min": None, f"{name}_max": None})
    return row


def run_ensemble(spec, known: Mapping[int, Trajectory] | None = None) -> dict:
    """Run the ensemble of ``spec`` (members already run given by index in ``known``) and summarise it."""
    from rcbf.builder import simulate

    known = dict(known or {})
    metrics = []
    for i, member in enumerate(member_specs(spec)):
        traj = known[i] if i in known else simulate(member)
        metrics.append(compute_metrics(traj))
    return summarize(metrics)


def describe(row: Mapping[str, object]) -> str:
    """``leaves the safe set in 8 of 8, 0.7-2.6 mrad`` (or ``inside in all 8``) for reports."""
    n, out = row.get("ensemble_members"), row.get("ensemble_outside")
    if not n:
        return ""
    if not out:
        return f"inside in all {n}"
    lo, hi = float(row["max_violation_rad_min"]) * 1e3, float(row["max_violation_rad_max"]) * 1e3
    return f"leaves the safe set in {out} of {n}, {lo:.2g}-{hi:.2g} mrad"




NUMERICS_COLUMNS = ("physics_dt_s", "numerical_spread", "spread_tolerance", "converged", *ENSEMBLE_COLUMNS)


def numerics_columns(spec, traj: Trajectory, dt_check: bool = True) -> dict:
    """A sweep row's numerics: the step used and, with ``dt_check``, the half-step spread (``numerical_spread``,
    the largest difference in rad; ``converged``) and, for a case that does not converge, its ensemble."""
    from rcbf.builder import simulate
    from rcbf.robustness.spread import compare

    if spec.finer(2) is None:  # an exact backend (linear): no physics step to check
        return {}
    dt = spec.backend_settings()["physics_dt_s"]
    row: dict[str, object] = {"physics_dt_s": dt}
    if not dt_check:
        return row
    check = simulate(spec.finer(2))
    spread = compare(traj, check, dt)
    row.update(numerical_spread=spread["max_rad"], spread_tolerance=spread["tolerance_rad"],
               converged=spread["within_tolerance"])
    if is_non_smooth(spec.effects) or not (spread["within_tolerance"] or traj.diverged):
        row.update(run_ensemble(spec, {0: traj, ENSEMBLE_PERTURBATIONS: check}))
    return row


__all__ = ["ENSEMBLE_COLUMNS", "NON_SMOOTH_EFFECTS", "NUMERICS_COLUMNS", "describe", "is_non_smooth", "member_specs",
           "numerics_columns", "run_ensemble", "summarize"]
