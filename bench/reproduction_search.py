"""Reproduction search: which reference (Fig. 6, missing) and simulation length reproduce the paper's Tables 2-3?

Run: ``/work/main/.venv/bin/python bench/reproduction_search.py`` (about 1-2 min on 2 cores). It prints a ranked
table and writes ``bench/reproduction_results.md`` beside this file. Nothing in ``rcbf/`` is changed.

What is searched (a coarse grid of plausible choices only; no continuous fitting of free parameters)
-------------------------------------------------------------------------------------------------------
Every candidate = SHAPE x DURATION x SIM-VARIANT x METRIC-VARIANT, and for each candidate all 8 table rows
(PD, PD-CBF, RC, RC-CBF; no disturbance / the paper's input disturbance) are simulated on the exact ZOH linear
plant with the paper's parameters (K = 1.74, tau = 0.0268, Ts = 5 ms, N = 400, Q, Kp, Kd, lambda = 65,
theta_max = 1.14 rad, A = 1.134 rad, T = 2 s).

SHAPE (what Fig. 6 might show; every shape is rescaled so max |r| over one period = A):
  sin@phi        A sin(2 pi t/T + phi), phi in 0, 45, ..., 315 deg. sin@0 is the repo's ``sine`` (starts at the
                 resting plant, r(0) = 0); sin@270 = -A cos, the repo's ``cosine`` (starts at -A, a 65 deg initial
                 error with the plant at rest at 0).
  tri@phi        triangle wave (sine's phase at phi = 0; tri@270 starts at -A).
  trap<f>@phi    trapezoid, fraction f of each half period spent ramping (f = 1 would be the triangle).
  ssq<s>@phi     smoothed square A tanh(s sin(.))/tanh(s).
  cos3(c)        -(cos wt + c cos 3wt), rescaled: c > 0 sharpens the peaks (triangle-like, the triangle's
                 Fourier series has c = 1/9), c < 0 flattens them (square-like, c = -1/3).
  sin3(c)        sin wt + c sin 3wt: c < 0 triangle-like, c > 0 square-like (sine phase, starts at 0).
  cos2(c)        -(cos wt + c sin 2wt): an even harmonic, asymmetric rising/falling halves.
DURATION: 4, 6, 8, 10, 12, 16, 20, 24, 30, 40 s. The loop is causal, so a run of length D is the first
  round(D/Ts) samples of the 40 s run; each configuration is simulated once at 40 s and truncated (checked).
SIM-VARIANT ("how the paper probably simulated it"; each changes the simulation, never a metric):
  spec           the paper's stated design: C(z) = Kp + Kd (1 - z^-1)/Ts, L = 1/Ps from that C (eq. 32-33).
  pdf-fe100      the PD is a Simulink discrete PID block with its default filter coefficient N = 100 and default
                 Forward-Euler filter method: D N (z-1)/(z-1+N Ts). Simulink's filter is Kd s/(s/N + 1), i.e.
                 Tf = 1/N = 0.01 s independent of Kp (not 0.01 Kd/Kp). With Forward Euler the pole is
                 1 - N Ts = 0.5 and the gain Kd N; rcbf's backward-Euler form Kd (z-1)/((Ts+Tf) z - Tf) has the
                 same pole and gain for Tf = 1/N - Ts = 0.005 s, so this is ``pd_filter_s = 0.005``. L is
                 redesigned from the filtered Ps (what rcbf does for any --pd-filter).
  pdf-be100      the same block with the Backward-Euler filter method: Tf = 1/N = 0.01 s.
  pdf-fe100-L33  the Simulink-filtered PD block (as pdf-fe100) simulated with the compensator L(z) of eq. 33,
                 i.e. L designed from the unfiltered Ps of eq. 32 as the paper prints it (design/plant mismatch).
METRIC-VARIANT (the definitions of eq. 49, max |e| and eq. 50 with the 5 % t_ss rule are never changed; only
  WHICH samples they are computed on):
  samples        the control samples t = k Ts from t = 0 (rcbf.core.metrics.compute_metrics, the repo's convention).
  from<t0>       the same definitions on the samples with t >= t0, t0 in 0.05, 0.1, 0.25, 0.5 s: the paper may
                 have started its metrics after the initial step of a reference that starts at -A.
  continuous     the same definitions on the continuous-time output between samples (exact ZOH intersample
                 response, 10 points per Ts, with the continuous reference): a Simulink scope/To-Workspace on a
                 continuous plant would see this.

SCORE = mean over the 24 table entries of |ours - paper| / max(|paper|, floor), floor = 0.1 deg for the deg
columns and 1 % for overshoot (so paper zeros are compared on an absolute scale). A NaN metric (never settled)
scores 1 for that entry (as if 100 % off).

A diagnostic section explains the PD-row and RC-row mismatches (initial error, derivative filter, the RC's
first replay at t = 2 s). A signed max(e) is printed there as a diagnostic only; it is a different metric and is
never used in the score.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from rcbf.backends.linear import LinearBackend
from rcbf.builder import simulate
from rcbf.core.cbf import CBFFilter
from rcbf.core.config import CBFParams, ControllerParams, PlantParams
from rcbf.core.controllers import PDController, RCController
from rcbf.core.design import design_rc
from rcbf.core.loop import run
from rcbf.core.metrics import compute_metrics, overshoot_pct, rms_ess, settling_index
from rcbf.core.plant import continuous_model
from rcbf.core.references import paper_disturbance, smooth_square, trapezoid, triangle

HERE = Path(__file__).resolve().parent
TABLES = Path(__file__).resolve().parents[1] / "rcbf" / "paper" / "paper_tables.json"
A = 1.134
T = 2.0
TS = 0.005
DURATIONS = (4, 6, 8, 10, 12, 16, 20, 24, 30, 40)
T_MAX = max(DURATIONS)
CONTROLLERS = ("rc", "rc-cbf", "pd", "pd-cbf")
CASES = ("no_disturbance", "disturbance")
COLS = ("max_error_deg", "rms_ess_deg", "overshoot_pct")
FLOOR = {"max_error_deg": 0.1, "rms_ess_deg": 0.1, "overshoot_pct": 1.0}
WINDOWS = (0.05, 0.1, 0.25, 0.5)
N_SUB = 10  # intersample points per Ts for the continuous metric variant
W = 2 * math.pi / T


# ----------------------------------------------------------------------------------------------- shapes
def _normalised(fn):
    grid = np.arange(4000) * (T / 4000)
    peak = float(np.max(np.abs(fn(grid))))
    return lambda t: A * fn(np.asarray(t, dtype=float)) / peak


def _shifted(fn, phi_deg):
    """fn(t + phi T / 360): the shape advanced by phi degrees of the period."""
    dt = phi_deg / 360.0 * T
    return lambda t: fn(np.asarray(t, dtype=float) + dt)


def shapes() -> dict[str, object]:
    s: dict[str, object] = {}
    for phi in range(0, 360, 45):
        s[f"sin@{phi}"] = _normalised(_shifted(lambda t: np.sin(W * t), phi))
    for phi in (0, 270):
        s[f"tri@{phi}"] = _normalised(_shifted(lambda t: triangle(t, 1.0, T), phi))
        for f in (0.25, 0.5, 0.75):
            s[f"trap{f}@{phi}"] = _normalised(_shifted(lambda t, f=f: trapezoid(t, 1.0, T, f), phi))
        for sh in (2.0, 5.0):
            s[f"ssq{sh:g}@{phi}"] = _normalised(_shifted(lambda t, sh=sh: smooth_square(t, 1.0, T, sh), phi))
    for c in (-1 / 3, -1 / 9, -1 / 27, 1 / 27, 1 / 9):
        s[f"cos3({c:+.3f})"] = _normalised(lambda t, c=c: -(np.cos(W * t) + c * np.cos(3 * W * t)))
    for c in (-1 / 9, 1 / 9):
        s[f"sin3({c:+.3f})"] = _normalised(lambda t, c=c: np.sin(W * t) + c * np.sin(3 * W * t))
    for c in (-0.1, 0.1):
        s[f"cos2({c:+.1f})"] = _normalised(lambda t, c=c: -(np.cos(W * t) + c * np.sin(2 * W * t)))
    return s


SIM_VARIANTS = {
    # name: (pd_filter_s used in the simulated C(z), pd_filter_s used to design L)
    "spec": (0.0, 0.0),
    "pdf-fe100": (0.005, 0.005),
    "pdf-be100": (0.01, 0.01),
    "pdf-fe100-L33": (0.005, 0.0),
}
METRIC_VARIANTS = ("samples",) + tuple(f"from{t0:g}" for t0 in WINDOWS) + ("continuous",)


# ----------------------------------------------------------------------------------------------- simulation
def simulate_run(ref_fn, controller: str, disturbance: str, duration: float, sim_variant: str):
    """One run with the same components rcbf.simulate uses, but any reference array and PD/L variant."""
    plant, cbf = PlantParams(), CBFParams()
    tf_c, tf_l = SIM_VARIANTS[sim_variant]
    design = design_rc(plant, ControllerParams(pd_filter_s=tf_l))
    if tf_c != tf_l:
        design = dataclasses.replace(design, C=design_rc(plant, ControllerParams(pd_filter_s=tf_c)).C)
    n = round(duration / TS)
    t = np.arange(n) * TS
    r = ref_fn(t)
    d = paper_disturbance(t) if disturbance == "paper" else np.zeros(n)
    safety = CBFFilter(continuous_model(plant), cbf) if controller.endswith("cbf") else None
    nominal = RCController(design) if controller.startswith("rc") else PDController(design)
    return run(LinearBackend(plant, TS), nominal, safety, r, d, theta_max_rad=cbf.theta_max_rad, amplitude_rad=A,
               period_s=2.0)


def _metrics(e: np.ndarray, y: np.ndarray, r: np.ndarray) -> dict[str, float]:
    """max |e|, eq. 50 with the 5 % rule and eq. 49, via rcbf.core.metrics' own functions."""
    k_ss = settling_index(e, float(np.max(np.abs(r))))
    return {
        "max_error_deg": math.degrees(float(np.max(np.abs(e)))),
        "rms_ess_deg": math.degrees(rms_ess(e, k_ss)),
        "overshoot_pct": overshoot_pct(y, A),
    }


def _intersample(traj, ref_fn):
    """Exact continuous output of K/(s(tau s+1)) between samples under the held input u + d."""
    K, tau = PlantParams().K, PlantParams().tau
    s = np.arange(N_SUB) * (TS / N_SUB)
    v = (traj.u + traj.d)[:, None]
    w0 = traj.omega[:, None]
    decay = np.exp(-s / tau)[None, :]
    theta = traj.theta[:, None] + K * v * s[None, :] + tau * (w0 - K * v) * (1 - decay)
    tf = traj.t[:, None] + s[None, :]
    return tf.ravel(), theta.ravel(), ref_fn(tf.ravel())


def evaluate(task):
    """All metric variants and durations for one (shape, sim variant): {case: {ctrl: {mvar: {D: metrics}}}}."""
    shape_name, sim_variant = task
    ref_fn = shapes()[shape_name]
    out: dict = {}
    for case, dist in zip(CASES, ("none", "paper"), strict=True):
        out[case] = {}
        for ctrl in CONTROLLERS:
            traj = simulate_run(ref_fn, ctrl, dist, T_MAX, sim_variant)
            tc, yc, rc = _intersample(traj, ref_fn)
            res: dict = {mv: {} for mv in METRIC_VARIANTS}
            for D in DURATIONS:
                n = round(D / TS)
                e, y, r, t = traj.e[:n], traj.y[:n], traj.r[:n], traj.t[:n]
                res["samples"][D] = _metrics(e, y, r)
                for t0 in WINDOWS:
                    m = t >= t0 - 1e-12
                    res[f"from{t0:g}"][D] = _metrics(e[m], y[m], r[m])
                nc = n * N_SUB
                res["continuous"][D] = _metrics(rc[:nc] - yc[:nc], yc[:nc], rc[:nc])
            out[case][ctrl] = res
    return shape_name, sim_variant, out


# ----------------------------------------------------------------------------------------------- scoring
def load_paper() -> dict:
    return json.loads(TABLES.read_text())


def entry_residual(ours: float, paper: float, col: str) -> float:
    if not math.isfinite(ours):
        return 1.0
    return abs(ours - paper) / max(abs(paper), FLOOR[col])


def score(rows: dict, paper: dict) -> tuple[float, list[float]]:
    res = [
        entry_residual(rows[case][ctrl][col], paper[case][ctrl][col], col)
        for case in CASES for ctrl in CONTROLLERS for col in COLS
    ]
    return float(np.mean(res)), res


def self_check() -> list[str]:
    """The custom runner equals rcbf.simulate + compute_metrics, and truncation equals a shorter run."""
    notes = []
    sh = shapes()
    for kind, name in (("sine", "sin@0"), ("cosine", "sin@270")):
        for ctrl in ("pd", "rc-cbf"):
            ref = simulate(controller=ctrl, reference=kind, amplitude_rad=A, disturbance="paper", duration_s=8.0)
            mine = simulate_run(sh[name], ctrl, "paper", 8.0, "spec")
            assert np.allclose(ref.y, mine.y, atol=1e-9, rtol=0), (kind, ctrl)
            m_ref = compute_metrics(ref)
            m_mine = _metrics(mine.e, mine.y, mine.r)
            for c in COLS:
                a, b = m_ref[c], m_mine[c]
                a = math.nan if a is None else a  # rcbf reports an unsettled RMS-ESS as None
                assert (math.isnan(a) and math.isnan(b)) or abs(a - b) < 1e-9, (kind, ctrl, c, a, b)
    long = simulate_run(sh["sin@270"], "rc-cbf", "paper", 12.0, "spec")
    short = simulate_run(sh["sin@270"], "rc-cbf", "paper", 6.0, "spec")
    assert np.allclose(long.y[: short.n_steps], short.y, atol=1e-12, rtol=0)
    notes.append("self-check: custom runner == rcbf.simulate (sine, cosine; pd, rc-cbf; y within 1e-9 rad, "
                 "metrics within 1e-9); a 6 s run == first 6 s of a 12 s run.")
    return notes


# ----------------------------------------------------------------------------------------------- diagnostics
def diagnostics() -> list[str]:
    """Why the PD rows (6.887 deg, 5.37 %) and the RC max error (51.1 deg) differ from pure sine / -A cos runs."""
    sh = shapes()
    lines = ["| shape | sim variant | case | ctrl | max abs e (all) | max abs e t>=0.1 s | [signed max e] | "
             "t of max abs e (t>=0.1) | min y deg | max y deg | overshoot % | RMS-ESS 20 s | t_ss |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("sin@0", "sin@270"):
        for sv in ("spec", "pdf-fe100", "pdf-fe100-L33"):
            for case, dist in zip(CASES, ("none", "paper"), strict=True):
                for ctrl in CONTROLLERS:
                    tr = simulate_run(sh[name], ctrl, dist, 20.0, sv)
                    e = np.degrees(tr.e)
                    late = tr.t >= 0.1
                    m = compute_metrics(tr)
                    k_late = int(np.argmax(np.abs(e) * late))
                    lines.append(
                        f"| {name} | {sv} | {case} | {ctrl} | {np.max(np.abs(e)):.3f} | {np.max(np.abs(e[late])):.3f} "
                        f"| [{np.max(e):.3f}] | {tr.t[k_late]:.3f} | {np.degrees(tr.y.min()):.2f} | "
                        f"{np.degrees(tr.y.max()):.2f} | {m['overshoot_pct']:.2f} | {m['rms_ess_deg']:.4f} | "
                        f"{m['t_ss_s']} |"
                    )
    return lines


def duration_table(results: dict, shape: str, sv: str, mv: str) -> list[str]:
    lines = ["| D s | " + " | ".join(f"{c} RMS-ESS {k[:4]}" for k in CASES for c in ("rc", "rc-cbf", "pd", "pd-cbf"))
             + " |", "|---" * 9 + "|"]
    for D in DURATIONS:
        vals = [results[(shape, sv)][k][c][mv][D]["rms_ess_deg"]
                for k in CASES for c in ("rc", "rc-cbf", "pd", "pd-cbf")]
        lines.append(f"| {D} | " + " | ".join(f"{v:.4f}" for v in vals) + " |")
    return lines


FINDINGS = """### Interpretation (written from the deterministic numbers above; re-check if the model changes)

* The score ranks shapes that start at the resting plant (trapezoid f=0.5, sin3, sine; long runs) first under the
  repo's conventions only because max |e| then has no 65 deg initial error; none of them reproduces the paper's
  headline RC transient (RC overshoot 39.40 %, "pronounced overshoot around t = 2 s"): they give 0-1 %.
* -A cos (sin@270) reproduces the RC rows: overshoot 39.29 / 39.38 % (paper 39.40 / 39.53; the disturbance
  increment +0.09 vs +0.13), and its largest error after the initial step, 51.06 / 51.18 deg at t = 2.005 s
  (paper 51.14 / 51.25, increment +0.12 vs +0.11). That excursion is the RC's first replay: at t = 2 s the internal
  model plays back the first period's error, which is dominated by the -65 deg initial error, drives y to
  -116 deg while r = -65 deg, and e = r - y = +51 deg. So the paper's 51.1 deg is NOT the 65 deg initial error.
* The paper's max-error column is consistent with a signed max(e) (MATLAB max(e) rather than max(abs(e))): for
  -A cos, signed max e is 51.06 (RC), 3.00 (RC-CBF, PD-CBF; paper 2.78) and 7.14 (PD with a Simulink N=100
  derivative filter; paper 6.887), because the initial error is negative. This is a diagnostic only; the repo's
  max |e| is kept (DESIGN.md) and is never changed to fit.
* PD overshoot 5.37 % cannot come from the paper's stated PD (Tf = 0): its loop is so well damped that no shape
  with peak A gives more than ~1 %. A derivative filter as Simulink's discrete PID has (N = 100, Forward Euler,
  equal to rcbf's pd_filter_s = 0.005) makes the PD's initial step from 0 to -A undershoot to -71.7 deg: overshoot
  5.17 / 5.13 % (paper 5.37 / 5.39) and e = +7.1 deg (paper max error 6.887). The same filter on the RC rows
  gives 43.0 % / 55.9 deg (worse than Tf = 0), so the paper's RC rows look unfiltered (eq. 32-33) and its PD rows
  filtered; pdf-fe100-L33 (filtered PD block, L from eq. 33) gives 40.9 % / 53.2 deg.
* RC-CBF under -A cos: max |e| after the initial step is 17 deg at t = 2.015 s (the CBF stops the RC's replay at
  -theta_max and y then lags the rising r: e < 0), against the paper's 2.78; with signed max(e) this row is 3.0.
* Duration: RMS-ESS of RC falls with length (0.057 at 20 s, 0.040 at 40 s; paper 0.020), RC-CBF is nearest at
  12 s (0.150; paper 0.155), PD is insensitive; no length fits all rows, 20 s is a reasonable compromise.
"""


# ----------------------------------------------------------------------------------------------- main
def main() -> int:
    t_start = time.time()
    paper = load_paper()
    notes = self_check()
    tasks = [(s, v) for s in shapes() for v in SIM_VARIANTS]
    with ProcessPoolExecutor(max_workers=2) as ex:
        raw = list(ex.map(evaluate, tasks, chunksize=2))
    results = {(s, v): out for s, v, out in raw}

    cands = []
    for (s, v), out in results.items():
        for mv in METRIC_VARIANTS:
            for D in DURATIONS:
                rows = {case: {c: out[case][c][mv][D] for c in CONTROLLERS} for case in CASES}
                sc, res = score(rows, paper)
                cands.append({"shape": s, "sim": v, "metric": mv, "D": D, "score": sc, "res": res, "rows": rows})
    cands.sort(key=lambda c: c["score"])

    hdr_entries = [f"{case[:2]}/{ctrl}/{col.split('_')[0]}" for case in CASES for ctrl in CONTROLLERS for col in COLS]

    def table(cs, title):
        out = [f"### {title}", "",
               "| # | shape | sim | metric | D s | score | " + " | ".join(hdr_entries) + " |",
               "|---" * (6 + len(hdr_entries)) + "|"]
        for i, c in enumerate(cs, 1):
            vals = []
            for case in CASES:
                for ctrl in CONTROLLERS:
                    for col in COLS:
                        vals.append(f"{c['rows'][case][ctrl][col]:.4g}")
            out.append(f"| {i} | {c['shape']} | {c['sim']} | {c['metric']} | {c['D']} | {c['score']:.3f} | "
                       + " | ".join(vals) + " |")
        out.append("")
        out.append("Signed residuals (ours - paper) / max(|paper|, floor) of the same rows:")
        out.append("")
        out.append("| # | " + " | ".join(hdr_entries) + " |")
        out.append("|---" * (1 + len(hdr_entries)) + "|")
        for i, c in enumerate(cs, 1):
            sres = []
            for case in CASES:
                for ctrl in CONTROLLERS:
                    for col in COLS:
                        o, p = c["rows"][case][ctrl][col], paper[case][ctrl][col]
                        sres.append("nan" if not math.isfinite(o) else f"{(o - p) / max(abs(p), FLOOR[col]):+.2f}")
            out.append(f"| {i} | " + " | ".join(sres) + " |")
        out.append("")
        return out

    def best_per(key, pool):
        seen, outl = set(), []
        for c in pool:
            k = key(c)
            if k not in seen:
                seen.add(k)
                outl.append(c)
        return outl

    spec = [c for c in cands if c["sim"] == "spec" and c["metric"] == "samples"]
    paper_row = ["| paper | | | | | | " + " | ".join(
        f"{paper[case][ctrl][col]:.4g}" for case in CASES for ctrl in CONTROLLERS for col in COLS) + " |"]
    md = ["# Reproduction search (generated by bench/reproduction_search.py)", "",
          f"{len(cands)} candidates = {len(shapes())} shapes x {len(SIM_VARIANTS)} sim variants x "
          f"{len(METRIC_VARIANTS)} metric variants x {len(DURATIONS)} durations; each candidate = 8 simulated rows.",
          "",
          "score = mean over the 24 entries of |ours - paper| / max(|paper|, floor); floor = 0.1 deg (max error, "
          "RMS-ESS), 1 % (overshoot). NaN (never settled) counts 1. Column keys: no/di = no disturbance / "
          "disturbance; max/rms/overshoot.", "", *notes, "",
          "Paper values (same column order):", "", *paper_row[0:1], ""]
    md += table(cands[:10], "Top 10 overall (any sim and metric variant)")
    md += table(spec[:10], "Top 10 under the repo's conventions (sim = spec, metrics on samples from t = 0)")
    md += table(best_per(lambda c: c["shape"], spec)[:15],
                "Best duration per shape, repo conventions (sim = spec, metric = samples)")
    md += table(best_per(lambda c: (c["sim"], c["metric"]), cands)[:24],
                "Best shape/duration per (sim variant, metric variant)")
    md += table([c for c in cands if c["shape"] == "sin@270" and c["sim"] in ("spec", "pdf-fe100")
                 and c["metric"] in ("samples", "from0.1") and c["D"] in (8, 12, 20, 40)],
                "-A cos (sin@270): durations 8/12/20/40 s, spec and pdf-fe100, samples and from0.1")
    md += table([c for c in cands if c["shape"] in ("sin@0", "sin@270") and c["sim"] == "spec"
                 and c["metric"] == "samples" and c["D"] == 20], "Reference points: sine and -A cos, spec, 20 s")
    md += ["### RMS-ESS against duration, -A cos (sin@270), spec, from0.1 metrics", ""]
    md += duration_table(results, "sin@270", "spec", "from0.1") + [""]
    md += ["### RMS-ESS against duration, sine (sin@0), spec, samples", ""]
    md += duration_table(results, "sin@0", "spec", "samples") + [""]
    md += ["### Diagnostics (20 s runs; [signed max e] is a diagnostic, never scored)", ""] + diagnostics() + [""]
    md += [FINDINGS, ""]
    md += [f"Run time {time.time() - t_start:.1f} s on {os.cpu_count()} CPUs (2 workers)."]
    text = "\n".join(md) + "\n"
    (HERE / "reproduction_results.md").write_text(text)

    print("score = mean_24 |ours - paper| / max(|paper|, floor), floor 0.1 deg / 1 %")
    for title, pool in (("TOP 10 OVERALL", cands[:10]), ("TOP 10 SPEC/SAMPLES", spec[:10])):
        print(f"\n{title}")
        print(f"{'shape':14s} {'sim':14s} {'metric':10s} {'D':>3s} {'score':>6s}  residuals (24, signed order as md)")
        for c in pool:
            print(f"{c['shape']:14s} {c['sim']:14s} {c['metric']:10s} {c['D']:3d} {c['score']:6.3f}  "
                  + " ".join(f"{r:.2f}" for r in c["res"]))
    print(f"\nwrote {HERE / 'reproduction_results.md'} in {time.time() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
