"""The physics step chosen per case against a fixed 0.1 ms: the smooth cases of bench/robustness.toml, side by side.

Run: .venv/bin/python bench/physics_dt_speed.py [--workers 2] [--effects delay_samples,K_scale] [--out FILE.md]
Smooth cases: no non-smooth effect (rcbf.robustness.ensemble.NON_SMOOTH_EFFECTS) and no quantising encoder
(encoder_cpr: a count boundary makes two runs part by a count). The same cases run three ways on the same
workers, one after another in one process: fixed 0.1 ms (no check: today's sweep), auto with the half-step
check (the proven figure), auto without it. Each auto row's numerical_spread is the largest difference (rad) of
theta, of the hold extremes and of the violations between its step and half of it.

A fourth way measures a cheaper check that was considered and rejected: the run's plant inputs replayed
open-loop at half the step through ``mujoco.rollout`` (:func:`rcbf.robustness.spread.replay_spread`); each
case's replayed spread is set beside the closed-loop one, to show whether it would under-report.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from rcbf.robustness.ensemble import is_non_smooth
from rcbf.robustness.scenarios import expand
from rcbf.robustness.sweep import run_local

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE_RAD = 1e-6  # the target for each smooth case


def smooth(case: dict) -> bool:
    fx = case.get("effects", {})
    return not is_non_smooth(fx) and "encoder_cpr" not in fx


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def timed(cases: list[dict], workers: int) -> tuple[float, float, dict[str, dict]]:
    """Wall time, the workers' CPU time (reaped when the pool stops: robust to other jobs' load), rows."""
    t0, c0 = time.perf_counter(), _children_cpu_s()
    rows = {r["case_id"]: r for r in run_local(cases, workers)}
    return time.perf_counter() - t0, _children_cpu_s() - c0, rows


def _replay_case(case: dict) -> tuple[str, float]:
    """One case at auto without the check, then its open-loop replay at half the step: (case id, spread rad)."""
    from rcbf.builder import simulate
    from rcbf.robustness.cases import case_spec
    from rcbf.robustness.spread import replay_spread

    spec = case_spec(case)
    traj = simulate(spec)
    try:
        return str(case["case_id"]), float(replay_spread(spec, traj)["max_rad"])
    except Exception as ex:  # noqa: BLE001 - one case's replay failing leaves a gap, not a lost bench
        print(f"replay of {case['case_id']} failed: {type(ex).__name__}: {ex}", flush=True)
        return str(case["case_id"]), math.nan


def timed_replay(cases: list[dict], workers: int) -> tuple[float, float, dict[str, float]]:
    """As :func:`timed`, for the open-loop replay check (its own pool of ``workers`` spawned processes)."""
    t0, c0 = time.perf_counter(), _children_cpu_s()
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        out = dict(pool.map(_replay_case, cases))
    return time.perf_counter() - t0, _children_cpu_s() - c0, out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "bench/results/physics_dt_speed.md"))
    p.add_argument("--limit", type=int, default=0, help="only the first N smooth cases (a quick look)")
    p.add_argument("--effects", default="", help="only the nominal cases and those of these effects (comma list)")
    a = p.parse_args()
    cases = [c for c in expand(ROOT / "bench/robustness.toml") if smooth(c)]
    if a.effects:
        keep = set(a.effects.split(","))
        cases = [c for c in cases if set(c.get("effects", {})) <= keep]
    if a.limit:
        cases = cases[: a.limit]
    fixed = [{**c, "physics_dt_s": 1e-4, "dt_check": False} for c in cases]
    auto_checked = [{**c, "physics_dt_s": "auto", "dt_check": True} for c in cases]
    auto_bare = [{**c, "physics_dt_s": "auto", "dt_check": False} for c in cases]
    t_fixed, c_fixed, r_fixed = timed(fixed, a.workers)
    print(f"fixed 0.1 ms: {t_fixed:.1f} s wall, {c_fixed:.1f} s CPU", flush=True)
    t_auto, c_auto, r_auto = timed(auto_checked, a.workers)
    print(f"auto + check: {t_auto:.1f} s wall, {c_auto:.1f} s CPU", flush=True)
    t_bare, c_bare, _ = timed(auto_bare, a.workers)
    print(f"auto bare: {t_bare:.1f} s wall, {c_bare:.1f} s CPU", flush=True)
    t_rep, c_rep, spread_rep = timed_replay(auto_bare, a.workers)
    print(f"auto + replay: {t_rep:.1f} s wall, {c_rep:.1f} s CPU", flush=True)
    errors = [r for r in (*r_fixed.values(), *r_auto.values()) if r.get("error")]
    lines = [f"# Physics step auto against a fixed 0.1 ms: {len(cases)} smooth cases of bench/robustness.toml, "
             f"{a.workers} workers", "",
             "| run | wall s | speed-up (wall) | workers' CPU s | speed-up (CPU) |", "|---|---|---|---|---|",
             f"| fixed 0.1 ms, no check | {t_fixed:.1f} | 1 | {c_fixed:.1f} | 1 |",
             f"| auto, with the half-step check | {t_auto:.1f} | {t_fixed / t_auto:.2f}x | {c_auto:.1f} | "
             f"{c_fixed / c_auto:.2f}x |",
             f"| auto, --no-dt-check | {t_bare:.1f} | {t_fixed / t_bare:.2f}x | {c_bare:.1f} | "
             f"{c_fixed / c_bare:.2f}x |",
             f"| auto, open-loop replay check (rejected, see below) | {t_rep:.1f} | {t_fixed / t_rep:.2f}x | "
             f"{c_rep:.1f} | {c_fixed / c_rep:.2f}x |", ""]
    within, diverged, over = 0, 0, []
    for cid, r in r_auto.items():
        s = r.get("numerical_spread")
        s = math.inf if s in (None, "") else float(s)
        if r.get("diverged"):
            diverged += 1
        elif s <= TOLERANCE_RAD:
            within += 1
        else:
            over.append((cid, r, s))
    lines += [f"Spread <= {TOLERANCE_RAD:g} rad: {within} of {len(cases)}; diverged (judged by the divergence): "
              f"{diverged}; over: {len(over)}; errors: {len(errors)}.", ""]
    if over:
        lines += ["| case | controller | effects | physics dt (s) | spread (rad) | converged (relative tol.) |",
                  "|---|---|---|---|---|---|"]
        for cid, r, s in sorted(over, key=lambda x: -x[2]):
            fx = next(c for c in cases if c["case_id"] == cid).get("effects", {})
            lines.append(f"| {cid} | {r['controller']} | {fx} | {float(r['physics_dt_s']):.3g} | {s:.2g} | "
                         f"{r.get('converged')} |")
    pairs = []
    for cid, r in r_auto.items():
        s = r.get("numerical_spread")
        if s in (None, "") or r.get("diverged") or not math.isfinite(spread_rep.get(cid, math.nan)):
            continue
        pairs.append((cid, r, float(s), spread_rep[cid]))
    under = [p for p in pairs if p[3] < p[2]]
    lines += [f"Open-loop replay against the closed-loop check ({len(pairs)} cases that did not diverge): the "
              f"replay reports less than the closed loop in {len(under)}; replay / closed-loop spread from "
              f"{min((p[3] / p[2] for p in pairs if p[2] > 0), default=math.nan):.3g} to "
              f"{max((p[3] / p[2] for p in pairs if p[2] > 0), default=math.nan):.3g}; closed-loop spread over "
              f"{TOLERANCE_RAD:g} rad with the replay within it: "
              f"{sum(p[2] > TOLERANCE_RAD >= p[3] for p in pairs)}.", "",
              "| case | controller | effects | closed-loop spread (rad) | replayed spread (rad) | ratio |",
              "|---|---|---|---|---|---|"]
    for cid, r, s, rep in sorted(pairs, key=lambda p: p[3] / p[2] if p[2] else math.inf):
        fx = next(c for c in cases if c["case_id"] == cid).get("effects", {})
        lines.append(f"| {cid} | {r['controller']} | {fx} | {s:.2g} | {rep:.2g} | "
                     f"{rep / s if s else math.inf:.3g} |")
    dts = sorted({(str(next(c for c in cases if c['case_id'] == cid).get('effects', {})), float(r['physics_dt_s']))
                  for cid, r in r_auto.items()})
    lines += ["", "Auto step per effect set:", ""] + [f"- {fx}: {dt * 1e3:.4g} ms" for fx, dt in dts]
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
