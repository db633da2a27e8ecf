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


def merge(rows: list[Mapping[str, object]]) -> dict:
    """One summary of several ensemble rows (several seeds of one cell): counts added, ranges joined; the median
    of the union is not known from the rows' medians, so it is None unless there is one row."""
    rows = [r for r in rows if _members(r)]
    if len(rows) == 1:
        return dict(rows[0])
    out: dict[str, object] = {"ensemble_members": sum(_members(r) for r in rows),
                              "ensemble_outside": sum(int(_number(r.get("ensemble_outside")) or 0) for r in rows)}
    for name in ENSEMBLE_METRICS:
        lo = [_number(r.get(f"{name}_min")) for r in rows]
        hi = [_number(r.get(f"{name}_max")) for r in rows]
        lo, hi = [v for v in lo if math.isfinite(v)], [v for v in hi if math.isfinite(v)]
        out.update({f"{name}_median": None, f"{name}_min": min(lo) if lo else None,
                    f"{name}_max": max(hi) if hi else None})
    return out


def _number(x: object) -> float:
    try:
        return math.nan if x is None or x == "" else float(x)
    except (TypeError, ValueError):
        return math.nan


def _members(row: Mapping[str, object]) -> int:
    n = _number(row.get("ensemble_members"))
    return int(n) if math.isfinite(n) and n > 0 else 0


def describe(row: Mapping[str, object]) -> str:
    """``leaves the safe set in 8 of 8, 0.7-2.6 mrad, median 1.5`` (or ``inside in all 8``) for reports: how many
    members leave the safe set, the range of the continuous-time violation over all members and its median."""
    n, out = _members(row), int(_number(row.get("ensemble_outside")) or 0)
    if not n:
        return ""
    if not out:
        return f"inside in all {n}"
    lo, hi = _number(row.get("max_violation_rad_min")), _number(row.get("max_violation_rad_max"))
    med = _number(row.get("max_violation_rad_median"))
    # mrad to two figures below 0.1 rad (0.7-2.6 mrad); rad to three above (a diverging RC: 0.941-0.945 rad)
    scale, unit, fmt = (1e3, "mrad", ".2g") if not hi >= 0.1 else (1.0, "rad", ".3g")
    text = f"leaves the safe set in {out} of {n}, {lo * scale:{fmt}}-{hi * scale:{fmt}} {unit}"
    return text + (f", median {med * scale:{fmt}}" if math.isfinite(med) else "")


def describe_rms(row: Mapping[str, object]) -> str:
    """The ensemble's RMS-ESS (deg): ``0.21 (0.19-0.25)``, the median and the range over the members that settled
    (``-`` when none did)."""
    med, lo, hi = (_number(row.get(f"rms_ess_deg_{s}")) for s in ("median", "min", "max"))
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "-"
    return (f"{med:.3g} " if math.isfinite(med) else "") + f"({lo:.3g}-{hi:.3g})"


NUMERICS_COLUMNS = ("physics_dt_s", "numerical_spread", "spread_tolerance", "converged", *ENSEMBLE_COLUMNS)


def numerics_columns(spec, traj: Trajectory, dt_check: bool = True) -> dict:
    """A sweep row's numerics: the step used and, with ``dt_check``, the half-step spread (``numerical_spread``,
    the largest difference in rad; ``converged``) and, for a case that does not converge, its ensemble."""
    from rcbf.robustness.spread import half_step_check

    if spec.finer(2) is None:  # an exact backend (linear): no physics step to check
        return {}
    row: dict[str, object] = {"physics_dt_s": spec.backend_settings()["physics_dt_s"]}
    if not dt_check:
        return row
    check, spread = half_step_check(spec, traj)
    row.update(numerical_spread=spread["max_rad"], spread_tolerance=spread["tolerance_rad"],
               converged=spread["within_tolerance"])
    if is_non_smooth(spec.effects) or not (spread["within_tolerance"] or traj.diverged):
        row.update(run_ensemble(spec, {0: traj, ENSEMBLE_PERTURBATIONS: check}))
    return row


__all__ = ["ENSEMBLE_COLUMNS", "NON_SMOOTH_EFFECTS", "NUMERICS_COLUMNS", "describe", "describe_rms", "is_non_smooth",
           "member_specs", "merge", "numerics_columns", "run_ensemble", "summarize"]
