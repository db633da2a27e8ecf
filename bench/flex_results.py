"""The compliant gear's numbers for docs/compliant-gear.md: rc-flex-cbf on MuJoCo at the declared stiffness and load,
the range of stiffness a 5 N m/rad design holds, the learning start, and the hold rows' guarantee tried to break.

Run: OMP_NUM_THREADS=1 .venv/bin/python bench/flex_results.py [--only main,bounded,range,learn,stress]
Writes bench/results/flex.csv (one row per MuJoCo run), bench/results/flex_stress.csv and bench/results/flex.md, and
puts the same tables in docs/compliant-gear.md between its markers.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

import rcbf
from rcbf.core.config import PAPER_TS, CBFParams
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, Observation
from rcbf.flex.flex_cbf import FlexCBFFilter
from rcbf.flex.flex_rc import LEARN_START_S, FlexRCController
from rcbf.flex.two_mass import continuous_two_mass, discretize, srv02_two_mass

OUT = Path(__file__).parent / "results"
DOC = Path(__file__).parent.parent / "docs" / "compliant-gear.md"
BEGIN, END = "<!-- bench/flex_results.py: begin -->", "<!-- bench/flex_results.py: end -->"
DURATION_S = 20.0
CPR = 4096
COUNT_DEG = 360.0 / CPR
MAIN = [(k, load) for load in ("disc", "bar") for k in (2.0, 4.0, 5.0, 10.0)]
RANGE = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 20.0, 50.0, 100.0, 1e3)  # 1e4: the physics step shrinks 10x
LEARN = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0)
N_PERIOD = 400


def _run(label: str, controller: object, filt: object, effects: dict, **fields: object) -> dict:
    t0 = time.perf_counter()
    tr = rcbf.simulate(controller=controller, filter=filt, backend="mujoco", disturbance="paper",
                       duration_s=DURATION_S, effects=effects, **fields)
    m = rcbf.compute_metrics(tr)
    e = np.degrees(np.abs(tr.e))
    per = [float(e[p * N_PERIOD:(p + 1) * N_PERIOD].max()) for p in range(len(e) // N_PERIOD)]
    # Converges: ran to the end and the largest |e| over the last three periods is at most that over periods 3-5
    # (after the learning transient) plus one encoder count: no growth over the second half of the run.
    full = not m["diverged"] and len(per) == round(DURATION_S / PAPER_TS) // N_PERIOD
    converges = full and max(per[-3:]) <= max(per[2:5]) + COUNT_DEG
    row = {"case": label, "stiffness_Nm_per_rad": effects.get("gear_stiffness_Nm_per_rad", math.inf),
           "load": effects.get("load", "disc"), "encoder_cpr": effects.get("encoder_cpr", 0),
           "rms_ess_deg": m["rms_ess_deg"], "t_ss_s": m["t_ss_s"], "max_violation_rad": m["max_violation_rad"],
           "max_violation_sampled_rad": m["max_violation_sampled_rad"], "min_h_rad": m["min_h_rad"],
           "qp_infeasible": m["qp_infeasible"], "qp_fallback": m["qp_fallback"], "diverged": m["diverged"],
           "steps_run": m["steps_run"], "period2_max_err_deg": per[1] if len(per) > 1 else math.nan,
           "last_period_max_err_deg": per[-1] if per else math.nan, "converges": converges,
           "per_period_max_err_deg": " ".join(f"{v:.3f}" for v in per),
           "wall_s": round(time.perf_counter() - t0, 1)}
    print(f"{label:28s} k={row['stiffness_Nm_per_rad']:<8g} {row['load']:5s} rms {row['rms_ess_deg']} "
          f"viol {row['max_violation_rad']:.3g} infeasible {row['qp_infeasible']} "
          f"last {row['last_period_max_err_deg']:.3f}", flush=True)
    return row


def main_rows() -> list[dict]:
    rows = [_run("rigid rc-cbf ideal sensor", "rc", "cbf", {}),
            _run("rigid rc-cbf encoder", "rc", "cbf", {"encoder_cpr": CPR})]
    for k, load in MAIN:
        rows.append(_run("rc-flex-cbf declared", "rc-flex", "flex-cbf",
                         {"gear_stiffness_Nm_per_rad": k, "load": load, "encoder_cpr": CPR}))
    return rows


def bounded_rows() -> list[dict]:
    """The SRV02's command range (+-10 V, the DAQ) as input bounds in the QP."""
    return [_run("rc-flex-cbf, u in [-10, 10] V", "rc-flex", "flex-cbf",
                 {"gear_stiffness_Nm_per_rad": k, "load": load, "encoder_cpr": CPR}, u_min_V=-10.0, u_max_V=10.0)
            for k, load in ((5.0, "disc"), (10.0, "disc"), (5.0, "bar"))]


def _at5(ctx):
    return FlexRCController(ctx, stiffness=5.0, load="disc")


def _cbf_at5(ctx):
    return FlexCBFFilter.from_context(ctx, stiffness=5.0, load="disc")


def range_rows() -> list[dict]:
    return [_run("design at 5, disc", _at5, _cbf_at5, {"gear_stiffness_Nm_per_rad": k, "encoder_cpr": CPR})
            for k in RANGE]


def learn_rows() -> list[dict]:
    rows = []
    for start in LEARN:
        rows.append(_run(f"learn start {start:g} s", lambda ctx, s=start: FlexRCController(ctx, learn_start_s=s),
                         "flex-cbf", {"gear_stiffness_Nm_per_rad": 5.0, "encoder_cpr": CPR}))
    return rows


def stress_trial(seed: int, gain_max: float, noise_max: float, n_steps: int = 2000, n_sub: int = 173,
                 mode_swing: bool = True) -> dict:
    """flex-cbf on the exact design model at a random stiffness and load (designed there), encoder rounding, a
    disturbance random walk at the observer's largest rate, a nominal PD towards +-1.5 rad (past the limits) with
    random gain and noise; the angle checked at n_sub instants per hold (none on the filter's grid)."""
    rng = np.random.default_rng(seed)
    k = float(np.exp(rng.uniform(math.log(2.0), math.log(50.0))))
    load = str(rng.choice(["disc", "bar"]))
    p = srv02_two_mass(k, load)
    filt = FlexCBFFilter(p, CBFParams(), PAPER_TS, mode_swing=mode_swing)
    A, B = continuous_two_mass(p)
    sub = [discretize(A, B, PAPER_TS * (j + 0.5) / n_sub) for j in range(n_sub)] + [discretize(A, B, PAPER_TS)]
    q = 2 * math.pi / CPR
    x, d, target = np.zeros(4), 0.0, 1.5
    gain, noise = rng.uniform(20, gain_max), rng.uniform(0, noise_max)
    counts = {STATUS_SOLVED: 0, STATUS_INFEASIBLE: 0, STATUS_FALLBACK: 0}
    worst_solved, worst_all = -math.inf, -math.inf
    for step in range(n_steps):
        if step % 300 == 0:
            target = -target
        y = math.floor(x[0] / q + 0.5) * q
        res = filt.filter(gain * (target - y) + noise * rng.uniform(-1, 1),
                          Observation(step, step * PAPER_TS, target, y, 0.0, target - y))
        states = np.array([Ad @ x + Bd[:, 0] * (res.u + d) for Ad, Bd in sub])
        peak = float(np.abs(states[:, 0]).max())
        if not math.isfinite(peak):
            worst_all = math.inf
            break
        counts[res.status] = counts.get(res.status, 0) + 1
        if res.status == STATUS_SOLVED:
            worst_solved = max(worst_solved, peak - filt.hold_limit_rad)
        worst_all = max(worst_all, peak - filt.cbf.theta_max_rad)
        x = states[-1]
        d += filt.observer.w_max * rng.uniform(-1, 1)
    return {"seed": seed, "stiffness_Nm_per_rad": round(k, 3), "load": load, "gain_V_per_rad": round(gain, 1),
            "noise_V": round(noise, 1), "solved": counts[STATUS_SOLVED], "infeasible": counts[STATUS_INFEASIBLE],
            "fallback": counts[STATUS_FALLBACK], "worst_excess_solved_rad": worst_solved,
            "worst_excess_all_rad": worst_all}


def stress_rows() -> list[dict]:
    rows = []
    families = (("moderate", 100.0, 20.0, True), ("harsh", 200.0, 30.0, True), ("brutal", 1000.0, 100.0, True),
                ("moderate, no swing term", 100.0, 20.0, False))
    for family, gain_max, noise_max, swing in families:
        for seed in range(10):
            row = {"family": family, **stress_trial(seed, gain_max, noise_max, mode_swing=swing)}
            print(row, flush=True)
            rows.append(row)
    return rows


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _read_csv(path: Path) -> list[dict]:
    return list(csv.DictReader(path.open())) if path.exists() else []


def _fmt(v: object) -> str:
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            return v
    if isinstance(v, float):
        return "0" if v == 0 else f"{v:.3g}"
    return str(v)


def _table(rows: list[dict], cols: tuple[str, ...]) -> list[str]:
    out = ["| " + " | ".join(cols) + " |", "|---" * len(cols) + "|"]
    out += ["| " + " | ".join(_fmt(r[c]) for c in cols) + " |" for r in rows]
    return out


def _range_sentence(rows: list[dict]) -> str:
    """The contiguous stiffness range around the design point over which the design is safe and converges."""
    def good(r: dict) -> bool:
        return float(r["max_violation_rad"]) == 0 and str(r["converges"]) == "True"
    ks = [float(r["stiffness_Nm_per_rad"]) for r in rows]
    i = ks.index(5.0)
    if not good(rows[i]):
        return "The design is not safe and convergent at its own stiffness."
    lo = hi = i
    while lo > 0 and good(rows[lo - 1]):
        lo -= 1
    while hi < len(rows) - 1 and good(rows[hi + 1]):
        hi += 1
    outside = [j for j in range(len(rows)) if not lo <= j <= hi]
    safe = [f"{ks[j]:g}" for j in outside if float(rows[j]["max_violation_rad"]) == 0]
    unsafe = [f"{ks[j]:g}" for j in outside if float(rows[j]["max_violation_rad"]) != 0]
    return (f"The 5 N·m/rad design is safe and converges over the stiffnesses tried from {ks[lo]:g} to {ks[hi]:g} "
            f"N·m/rad{'' if hi < len(rows) - 1 else ' (the stiffest tried)'}; outside it, safe without converging at "
            f"{', '.join(safe) or 'none'} and unsafe at {', '.join(unsafe) or 'none'} N·m/rad.")


def write_md(runs: list[dict], stress: list[dict]) -> None:
    lines = ["# Compliant gear: measured (generated by bench/flex_results.py)", "",
             f"MuJoCo, {DURATION_S:g} s, the paper's reference and disturbance; `rc-flex-cbf` reads a {CPR}-count "
             "encoder and nothing else (observer); learning starts at "
             f"{LEARN_START_S:g} s. Converges: the largest |e| over the last three periods is at most that over "
             f"periods 3-5 plus one count ({COUNT_DEG:.3f} deg); per-period figures in bench/results/flex.csv.", ""]
    cols = ("case", "stiffness_Nm_per_rad", "load", "rms_ess_deg", "t_ss_s", "max_violation_rad",
            "qp_infeasible", "qp_fallback", "period2_max_err_deg", "last_period_max_err_deg", "converges")
    sections = (("At the declared stiffness and load", ("main", "bounded")),
                ("A design at 5 N m/rad (disc) run at other stiffnesses", ("range",)),
                ("Learning start (5 N m/rad)", ("learn",)))
    rigid = [float(r["rms_ess_deg"]) for r in runs if r["case"] == "rigid rc-cbf ideal sensor"]
    flex = [r for r in runs if r["part"] in ("main", "bounded") and r["case"].startswith("rc-flex-cbf")]
    if rigid and flex:
        rms = [float(r["rms_ess_deg"]) for r in flex]
        safe = all(float(r["max_violation_rad"]) == 0 for r in flex)
        lines += [f"Headline: over the {len(flex)} rc-flex-cbf runs below, RMS-ESS {min(rms):.3f}–{max(rms):.3f} deg, "
                  f"at most {max(rms) / rigid[0]:.2f}× the rigid servo's RC-CBF ({rigid[0]:.3f} deg, ideal sensor); "
                  f"continuous violation {'0 in every one' if safe else 'not 0 in every one'}.", ""]
    for title, part in sections:
        sel = [r for r in runs if r["part"] in part]
        if sel:
            lines += [f"## {title}", ""] + _table(sel, cols) + [""]
        if part == ("range",) and sel:
            lines += [_range_sentence(sel), ""]
    if stress:
        lines += ["## The hold rows' guarantee, tried to break (design model, bench/results/flex_stress.csv)", "",
                  "Excess: largest |theta_L| over the hold minus the limit (solved holds: theta_max - margin; all "
                  "holds: theta_max); <= 0 is inside.", ""]
        lines += _table(stress, ("family", "seed", "stiffness_Nm_per_rad", "load", "gain_V_per_rad", "noise_V",
                                 "solved", "infeasible", "fallback", "worst_excess_solved_rad",
                                 "worst_excess_all_rad"))
    sweep = OUT / "flex_remedies.csv"
    if sweep.exists():  # the remedies sweep on the compliant gear (rcbf sweep bench/flex_remedies.toml), its table
        import contextlib
        import io
        import sys

        sys.path.insert(0, str(Path(__file__).parent))
        import remedies_table

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            remedies_table.main(str(sweep))
        table = [[c.strip() for c in line.strip().strip("|").split("|")] for line in buf.getvalue().splitlines()]
        keep = [j for j in range(len(table[0])) if j < 2 or any(row[j] for row in table[2:])]  # drop empty columns
        lines += ["", "## The remedies sweep on the compliant gear (bench/flex_remedies.toml)", "",
                  "Max violation over continuous time (rad) / RMS-ESS (deg); – where the error never settled. "
                  "rc-flex-cbf rows without `encoder_cpr` read the angle exactly.", ""]
        lines += ["| " + " | ".join(row[j] for j in keep) + " |" for row in table]
    text = "\n".join(lines) + "\n"
    (OUT / "flex.md").write_text(text)
    # The doc's measured section is this file's view too, between its markers (headings one level down).
    doc = DOC.read_text()
    if BEGIN in doc and END in doc:
        body = text.replace("\n## ", "\n### ").split("\n", 2)[2]  # drop the title line
        head, rest = doc.split(BEGIN, 1)
        DOC.write_text(head + BEGIN + "\n" + body + END + rest.split(END, 1)[1])


PARTS = {"main": main_rows, "bounded": bounded_rows, "range": range_rows, "learn": learn_rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(PARTS) + ",stress")
    chosen = parser.parse_args().only.split(",")
    OUT.mkdir(exist_ok=True)
    # A part not run this time keeps its earlier rows (the CSVs are the record; the markdown is their view).
    runs = [r for r in _read_csv(OUT / "flex.csv") if r.get("part") not in chosen]
    for name, rows_of in PARTS.items():
        if name in chosen:
            runs += [{"part": name, **row} for row in rows_of()]
    runs.sort(key=lambda r: list(PARTS).index(r["part"]))
    stress = stress_rows() if "stress" in chosen else _read_csv(OUT / "flex_stress.csv")
    if runs:
        _write_csv(OUT / "flex.csv", runs)
    if stress:
        _write_csv(OUT / "flex_stress.csv", stress)
    write_md(runs, stress)


if __name__ == "__main__":
    main()
