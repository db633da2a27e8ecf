"""The paper's Tables 2 and 3: run the four controllers in both cases and set our numbers beside the paper's.

What is compared is what the paper's columns measure. Its Max Error column matches MATLAB's signed ``max(e)``
(README, "Reproduction of the paper's tables"), so that is printed beside it; our own max |e| over the run keeps
a column of its own with no paper value. Every difference is labelled: relative (``%``) where the paper's value
is nonzero, absolute (``abs``, in the column's unit) where it is zero. Under each table, one line per residual
gives its likely cause, written from the run's own numbers.
"""

from __future__ import annotations

import importlib.resources
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rcbf.builder import RunSpec, simulate
from rcbf.core.config import ControllerParams
from rcbf.core.metrics import compute_metrics, per_period
from rcbf.core.trajectory import Trajectory
from rcbf.views.files import atomic_path

ORDER = ("rc", "rc-cbf", "pd", "pd-cbf")  # the paper's row order
CASES = ("no_disturbance", "disturbance")
BACKEND_ORDER = ("linear", "mujoco")
TITLES = {
    "no_disturbance": "Table 2 (no disturbance)",
    "disturbance": "Table 3 (disturbance d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t) V at the input)",
}
VARIANT_NOTES = {
    "stated": "the paper's stated design",
    "simulink-pd": "PD and PD-CBF rows with the derivative filter of Simulink's discrete PID, N = 100, Forward Euler",
}
# Columns set beside the paper's: (our metric, the paper's key, heading, decimals as the paper prints them).
COMPARED = (
    ("max_error_signed_deg", "max_error_deg", "signed max(e) (deg)", 4),
    ("rms_ess_deg", "rms_ess_deg", "RMS-ESS (deg)", 4),
    ("overshoot_pct", "overshoot_pct", "Overshoot (%)", 2),
)
DIFF_HEADING = "diff"
# Two errors equal to the printed 4 decimals are one value: np.argmax alone would pick, among the equal maxima
# of a periodic steady state, whichever period's rounding (1e-9 deg) happens to be highest.
TIE_DEG = 5e-5
STEADY_REL = 0.1  # last period's RMS within 10 % of the window's: a longer run barely moves RMS-ESS
# What each column is, under every table (a reader with only the terminal has no README).
LEGEND = (
    "Columns: signed max(e) is MATLAB's max(e), the quantity the paper's Max Error column matches (README, "
    "Reproduction); max |e| is the largest error magnitude over the whole run (our metric; the paper has no "
    "column for it); t of max(e) is when e first reaches its maximum; diff is relative (%) where the paper's "
    "value is nonzero and absolute (abs, in the column's unit) where it is zero; max violation is how far |theta| "
    "left the safe set, over continuous time (between samples included) / at the control instants only."
)


def paper_values() -> dict:
    """Tables 2 and 3 as the paper prints them (shipped as package data, ``rcbf/paper/paper_tables.json``)."""
    data = json.loads(importlib.resources.files("rcbf.paper").joinpath("paper_tables.json").read_text())
    return {case: data[case] for case in CASES}


@dataclass
class PaperResult:
    """Metrics and trajectories of the 4 x 2 runs per backend, keyed (backend, case, controller)."""

    metrics: dict[tuple[str, str, str], dict] = field(default_factory=dict)
    trajectories: dict[tuple[str, str, str], Trajectory] = field(default_factory=dict)
    paper: dict = field(default_factory=paper_values)

    def metrics_json(self) -> dict:
        """The metrics as {backend: {case: {controller: metrics}}}."""
        out: dict = {}
        for (be, case, c), m in self.metrics.items():
            out.setdefault(be, {}).setdefault(case, {})[c] = m
        return out

    def backends(self) -> list[str]:
        """The backends that ran, linear first."""
        names = {k[0] for k in self.metrics}
        return sorted(names, key=lambda b: (BACKEND_ORDER.index(b) if b in BACKEND_ORDER else len(BACKEND_ORDER), b))


def paper_tables(
    base: RunSpec,
    backends: list[str],
    progress: Callable[[int, int, str], None] | None = None,
    pd_rows_gains: ControllerParams | None = None,
) -> PaperResult:
    """Run every controller of the paper in both cases (with and without its disturbance) on each backend.

    ``base`` gives everything else (reference, parameters, physics timestep); ``pd_rows_gains`` replaces its
    gains for the PD and PD-CBF rows (the ``simulink-pd`` variant). ``progress(done, total, label)`` is called
    after each run. Besides :func:`rcbf.core.metrics.compute_metrics`, each run's metrics hold the times of its
    maxima (:func:`maxima_times`).
    """
    result = PaperResult()
    total = len(backends) * len(CASES) * len(ORDER)
    done = 0
    for be in backends:
        for case in CASES:
            for c in ORDER:
                spec = base.replace(controller=c, filter=None, backend=be,
                                    disturbance="none" if case == "no_disturbance" else "paper")
                if pd_rows_gains is not None and spec.controller_name == "pd":
                    spec = spec.replace(gains=pd_rows_gains)
                traj = simulate(spec)
                result.trajectories[(be, case, c)] = traj
                result.metrics[(be, case, c)] = {**compute_metrics(traj), **maxima_times(traj)}
                done += 1
                if progress is not None:
                    progress(done, total, f"{be} {case} {c}")
    return result


# --- where the maxima are ------------------------------------------------------------------------------------


def first_max_index(x: np.ndarray, tol: float) -> int:
    """The first index where ``x`` comes within ``tol`` of its maximum (the argmax, ties at ``tol`` resolved early)."""
    return int(np.argmax(x >= np.max(x) - tol))


def periods_reaching(traj: Trajectory, x: np.ndarray, tol: float) -> tuple[int, int]:
    """(how many complete reference periods reach max(x) within ``tol``, how many complete periods there are)."""
    if not traj.period_s:
        return 0, 0
    n_period = round(float(traj.period_s) / traj.ts)
    n = traj.n_steps // n_period if n_period > 0 else 0
    if n == 0:
        return 0, 0
    peaks = np.max(np.asarray(x[: n * n_period]).reshape(n, n_period), axis=1)
    return int(np.count_nonzero(peaks >= np.max(x) - tol)), n


def maxima_times(traj: Trajectory) -> dict[str, float | int | None]:
    """When the signed max(e) and the max |e| occur, from the trajectory.

    Returns
    -------
    dict
        ``t_max_error_signed_s``: the first time e reaches max(e) (to the printed 4 decimals, TIE_DEG);
        ``max_error_signed_periods``: in how many complete reference periods it does;
        ``t_max_error_s``: the first time |e| reaches max |e|. None for an empty run.
    """
    if traj.n_steps == 0:
        return {"t_max_error_signed_s": None, "max_error_signed_periods": None, "t_max_error_s": None}
    e_deg = np.degrees(traj.e)
    return {
        "t_max_error_signed_s": float(traj.t[first_max_index(e_deg, TIE_DEG)]),
        "max_error_signed_periods": periods_reaching(traj, e_deg, TIE_DEG)[0],
        "t_max_error_s": float(traj.t[first_max_index(np.abs(e_deg), TIE_DEG)]),
    }


# --- cells ---------------------------------------------------------------------------------------------------


def _missing(value) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def fmt(value, decimals: int = 4) -> str:
    """A number to ``decimals`` places, or ``n/a``."""
    return "n/a" if _missing(value) else f"{value:.{decimals}f}"


def difference(ours, paper: float, decimals: int) -> str:
    """Ours against the paper's, labelled: ``-0.3 %`` (relative) if the paper's is nonzero, else ``+0.23 abs``."""
    if _missing(ours):
        return "n/a"
    if paper != 0:
        return f"{(ours - paper) / abs(paper) * 100:+.1f} %"
    d = round(ours - paper, decimals) or 0.0  # no "-0.00"
    return f"{d:+.{decimals}f} abs"


def _violation(m: dict) -> str:
    return f"{m['max_violation_rad']:.3g} / {m['max_violation_sampled_rad']:.3g}"


# --- one table -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CaseRuns:
    """The four runs of one table (one backend, one case) with the paper's values for them."""

    backend: str
    case: str
    variant: str
    metrics: dict[str, dict]
    trajectories: dict[str, Trajectory]
    paper: dict[str, dict]

    def label(self, c: str) -> str:
        """The row name the paper uses (RC, RC-CBF, PD, PD-CBF)."""
        return c.upper()


@dataclass(frozen=True)
class Table:
    """One rendered table: heading, column headings (name, sub-heading), rows, notes and residual lines."""

    heading: str
    columns: tuple[tuple[str, str], ...]
    rows: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...]
    residuals: tuple[str, ...]


COLUMN_HEADINGS = (
    ("Method", ""),
    ("signed max(e) (deg)", "ours / paper"), (DIFF_HEADING, ""),
    ("t of max(e) (s)", "ours"),
    ("max |e| (deg)", "ours, no paper"),
    ("RMS-ESS (deg)", "ours / paper"), (DIFF_HEADING, ""),
    ("Overshoot (%)", "ours / paper"), (DIFF_HEADING, ""),
    ("max violation (rad)", "continuous / sampled"),
)


def _compared(m: dict, p: dict, column: tuple[str, str, str, int]) -> tuple[str, str]:
    """The two cells of a compared column: ``ours / paper`` and the labelled difference."""
    key, paper_key, _, dec = column
    return f"{fmt(m[key], dec)} / {p[paper_key]:.{dec}f}", difference(m[key], p[paper_key], dec)


def _row(runs: CaseRuns, c: str) -> tuple[str, ...]:
    """One controller's cells, in COLUMN_HEADINGS order."""
    m, p = runs.metrics[c], runs.paper[c]
    signed, rms, overshoot = (_compared(m, p, column) for column in COMPARED)
    return (runs.label(c), *signed, fmt(m["t_max_error_signed_s"], 3), fmt(m["max_error_deg"]), *rms, *overshoot,
            _violation(m))


def heading(backend: str, case: str, variant: str) -> str:
    """The table's title: which table, which backend, which variant."""
    return f"{TITLES[case]}, {backend} backend, variant {variant} ({VARIANT_NOTES.get(variant, variant)})"


def build_table(runs: CaseRuns) -> Table:
    """The table of one backend and case, with its notes and residual lines."""
    notes = tuple(shared_maxima_notes(runs))
    residuals = tuple(line for make in RESIDUALS if (line := make(runs)))
    return Table(heading(runs.backend, runs.case, runs.variant), COLUMN_HEADINGS,
                 tuple(_row(runs, c) for c in ORDER), notes, residuals)


def case_runs(result: PaperResult, backend: str, case: str, variant: str) -> CaseRuns:
    """The runs of one table out of a :class:`PaperResult`."""
    return CaseRuns(backend, case, variant, {c: result.metrics[(backend, case, c)] for c in ORDER},
                    {c: result.trajectories[(backend, case, c)] for c in ORDER if (backend, case, c)
                     in result.trajectories}, result.paper[case])


def build_tables(result: PaperResult, variant: str = "stated") -> list[Table]:
    """Every table of ``result``: per backend, Table 2 then Table 3."""
    return [build_table(case_runs(result, be, case, variant)) for be in result.backends() for case in CASES]


# --- notes: shared maxima ------------------------------------------------------------------------------------


def _names(labels: list[str]) -> str:
    return labels[0] if len(labels) == 1 else ", ".join(labels[:-1]) + " and " + labels[-1]


def _count_word(n: int) -> str:
    return {2: "both", 3: "all three", 4: "all four"}.get(n, f"all {n}")


def _filter_steps(trajs: list[Trajectory], k: int) -> str:
    """When any filter acted up to sample ``k``: ``no filter acted`` or ``the filter acted only at t = ...``."""
    times = sorted({float(t) for tr in trajs for t in tr.t[: k + 1][(tr.active_upper | tr.active_lower)[: k + 1]]})
    if not times:
        return "no filter acted"
    if len(times) <= 3:
        return "the filter acted only at t = " + ", ".join(f"{t:.3f}" for t in times) + " s"
    return f"the filter acted at {len(times)} samples"


def _what_happens_at(runs: CaseRuns, members: list[str], k: int) -> str:
    """What the reference, the RC and the filter did up to sample ``k`` of each member's run (generated)."""
    trajs = [runs.trajectories[c] for c in members]
    tr = trajs[0]
    rising = k + 1 < tr.n_steps and tr.r[k + 1] > tr.r[k]
    text = f"r = {math.degrees(tr.r[k]):+.2f} deg and {'rising' if rising else 'falling'}"
    if tr.e[k] * (1 if rising else -1) > 0:
        text += f", y = {math.degrees(tr.y[k]):+.2f} deg lagging it"
    if all(not np.any(t.u_rc[: k + 1]) for t in trajs):
        spread = math.degrees(max(abs(float(t.e[k] - tr.e[k])) for t in trajs))
        acted = _filter_steps(trajs, k)
        text += f"; up to then u_rc = 0 (the RC has not acted yet) and {acted}"
        if acted != "no filter acted":
            text += f", an effect that has died out there (their errors at that sample differ by {spread:.1g} deg)"
        text += ": each is the PD loop's own lag"
    return text


def _recurrence(runs: CaseRuns, members: list[str]) -> str:
    """Which members reach the maximum again in later periods, and in how many."""
    parts = []
    for c in members:
        tr = runs.trajectories[c]
        hits, n = periods_reaching(tr, np.degrees(tr.e), TIE_DEG)
        if hits > 1:
            parts.append(f"{runs.label(c)} in {hits} of {n} periods")
    return f"; it recurs, {', '.join(parts)} (a periodic steady state)" if parts else ""


def shared_maxima_notes(runs: CaseRuns) -> list[str]:
    """One note per value of signed max(e) shared (to 4 decimals) by several controllers: when each occurs."""
    groups: dict[str, list[str]] = {}
    for c in ORDER:
        v = runs.metrics[c]["max_error_signed_deg"]
        if not _missing(v):
            groups.setdefault(fmt(v), []).append(c)
    notes = []
    for value, members in groups.items():
        if len(members) < 2:
            continue
        labels = [runs.label(c) for c in members]
        times = [runs.metrics[c]["t_max_error_signed_s"] for c in members]
        if len(set(times)) == 1:
            when = f"t = {times[0]:.3f} s for {_count_word(len(members))}"
            if all(c in runs.trajectories for c in members):
                k = first_max_index(np.degrees(runs.trajectories[members[0]].e), TIE_DEG)
                when += f" ({_what_happens_at(runs, members, k)})"
        else:
            when = ", ".join(f"t = {t:.3f} s ({lab})" for t, lab in zip(times, labels, strict=True))
        recur = _recurrence(runs, members) if all(c in runs.trajectories for c in members) else ""
        notes.append(f"Shared signed max(e) {value} deg ({_names(labels)}): first reached at {when}{recur}.")
    return notes


# --- residual lines ------------------------------------------------------------------------------------------


UNITS = {"max_error_signed_deg": "deg", "rms_ess_deg": "deg", "overshoot_pct": "%"}


def _vs(runs: CaseRuns, c: str, key: str, paper_key: str, dec: int) -> str:
    """``RC 51.0644 vs 51.1365 deg (-0.1 %)``: ours, the paper's, the labelled difference."""
    ours, theirs = runs.metrics[c][key], runs.paper[c][paper_key]
    return f"{runs.label(c)} {fmt(ours, dec)} vs {theirs:.{dec}f} {UNITS[key]} ({difference(ours, theirs, dec)})"


def residual_max_error(runs: CaseRuns) -> str:
    """Signed max(e) against max |e|: why the paper's Max Error is compared with the signed maximum."""
    m_rc = runs.metrics["rc"]
    abs_max = {fmt(runs.metrics[c]["max_error_deg"]) for c in ORDER}
    t_abs = {fmt(runs.metrics[c]["t_max_error_s"], 3) for c in ORDER}
    line = "Max Error: signed max(e) vs max |e|. The paper's column matches MATLAB's signed max(e), printed beside it"
    if len(abs_max) == 1 and len(t_abs) == 1:
        line += f"; our max |e| is {abs_max.pop()} deg for all four rows, at t = {t_abs.pop()} s"
        tr = runs.trajectories.get("rc")
        if tr is not None and runs.metrics["rc"]["t_max_error_s"] == 0.0:
            line += (f" (the first sample: r(0) = {math.degrees(tr.r[0]):+.2f} deg with the servo at rest, so "
                     f"e(0) = {math.degrees(tr.e[0]):+.2f} deg, which a signed maximum skips as e < 0)")
    line += f". {_vs(runs, 'rc', 'max_error_signed_deg', 'max_error_deg', 4)}"
    tr = runs.trajectories.get("rc")
    if tr is not None and not _missing(m_rc["t_max_error_signed_s"]):
        k = first_max_index(np.degrees(tr.e), TIE_DEG)
        line += (f" at t = {tr.t[k]:.3f} s, where y = {math.degrees(tr.y[k]):.1f} deg while r = "
                 f"{math.degrees(tr.r[k]):.1f} deg")
        if tr.period_s and tr.period_s <= tr.t[k] < 2 * tr.period_s:
            line += ": the RC replaying its first period's start-up error one period later"
    others = ", ".join(_vs(runs, c, "max_error_signed_deg", "max_error_deg", 4) for c in ORDER if c != "rc")
    return line + f"; {others} (the PD row: see PD overshoot)."


def residual_pd_overshoot(runs: CaseRuns) -> str:
    """PD overshoot 5.37 %: the derivative filter of Simulink's discrete PID (the simulink-pd variant)."""
    ov = _vs(runs, "pd", "overshoot_pct", "overshoot_pct", 2).replace("PD ", "PD overshoot ", 1)
    mx = _vs(runs, "pd", "max_error_signed_deg", "max_error_deg", 4).replace("PD ", "", 1)
    if runs.variant == "simulink-pd":
        text = (f"{ov} and signed max(e) {mx}, with the derivative filter of a Simulink discrete PID (N = 100, "
                "Forward Euler; this variant, PD and PD-CBF rows only)")
        tr = runs.trajectories.get("pd")
        if tr is not None:
            text += (f": it undershoots the first step to min y = {math.degrees(float(np.min(tr.y))):.1f} deg "
                     f"against -A = {-math.degrees(tr.amplitude_rad):.1f} deg")
        return text + "; the stated PD (`rcbf paper`) does not overshoot at all."
    return (f"{ov} and signed max(e) {mx}: the stated PD (no derivative filter) is too well damped to overshoot; "
            "the paper's PD rows look like a Simulink discrete PID with its default derivative filter (N = 100, "
            "Forward Euler), which undershoots the first step: see `rcbf paper --variant simulink-pd`.")


def _rms_trend(runs: CaseRuns, c: str) -> str:
    """How a longer run would move RMS-ESS: the last complete period's RMS error against the window's."""
    m, tr = runs.metrics[c], runs.trajectories.get(c)
    if _missing(m["rms_ess_deg"]):
        return f": {m.get('rms_ess_note') or 'no steady-state window'}"
    if tr is None or _missing(m["t_ss_s"]):
        return ""
    _, per = per_period(tr)
    if per["rms_error"].size == 0:
        return f", t_ss = {m['t_ss_s']:.2f} s"
    last = math.degrees(float(per["rms_error"][-1]))
    if abs(last - m["rms_ess_deg"]) <= STEADY_REL * m["rms_ess_deg"]:
        effect = "steady, so the run length does not explain it"
    else:
        effect = "a longer run lowers it" if last < m["rms_ess_deg"] else "a longer run raises it"
    return f", t_ss = {m['t_ss_s']:.2f} s, last period {last:.4g}: {effect}"


def residual_rms_ess(runs: CaseRuns) -> str:
    """RMS-ESS: eq. 50's window runs from t_ss to the end, so the figure depends on the run length."""
    tr = next(iter(runs.trajectories.values()), None)
    length = f"this run is {tr.n_steps * tr.ts:g} s" if tr is not None else "see --duration"
    rows = "; ".join(_vs(runs, c, "rms_ess_deg", "rms_ess_deg", 4) + _rms_trend(runs, c) for c in ORDER)
    return (f"RMS-ESS depends on the run length through eq. 50's window, which runs from t_ss to the end ({length}; "
            f"the paper does not state its length, and no single length fits every row): {rows}. Where a row is "
            "steady, the cause is not identified.")


def residual_cbf_overshoot(runs: CaseRuns) -> str:
    """CBF overshoot: eq. 49 measures against A, and theta_max > A lets a safe output still score above 0."""
    rows = ", ".join(_vs(runs, c, "overshoot_pct", "overshoot_pct", 2) for c in ("rc-cbf", "pd-cbf"))
    tr = runs.trajectories.get("rc-cbf")
    if tr is None:
        return f"CBF overshoot: {rows}."
    A, th = tr.amplitude_rad, tr.theta_max_rad
    peaks = ", ".join(
        f"{runs.label(c)} max |y| = {float(np.max(np.abs(runs.trajectories[c].y))):.4f} rad, max violation "
        f"{runs.metrics[c]['max_violation_rad']:.3g} rad" for c in ("rc-cbf", "pd-cbf") if c in runs.trajectories)
    if th > A:
        bound = (th - A) / A * 100
        return (f"CBF overshoot vs eq. 49 with theta_max > A: {rows}. Eq. 49 compares max y + |min y| with 2A, and "
                f"theta_max = {th:g} rad > A = {A:g} rad, so an output that never leaves the safe set can still "
                f"score up to {bound:.2f} % ({peaks}); the paper's 0.00 means its output never passed A.")
    return f"CBF overshoot: {rows}; theta_max = {th:g} rad <= A = {A:g} rad ({peaks})."


RESIDUALS: tuple[Callable[[CaseRuns], str], ...] = (
    residual_max_error, residual_pd_overshoot, residual_rms_ess, residual_cbf_overshoot)


# --- markdown and terminal -----------------------------------------------------------------------------------


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def table_markdown(table: Table) -> list[str]:
    """One table as markdown lines: heading, table, legend, notes and a residual list."""
    head = [_md_cell(f"{name} {sub}".strip()) for name, sub in table.columns]
    lines = [f"### {table.heading}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in table.rows]
    lines += ["", LEGEND, ""]
    lines += [*(f"{n}" for n in table.notes), ""] if table.notes else []
    lines += ["Residuals and their likely causes:", "", *(f"- {r}" for r in table.residuals), ""]
    return lines


def _aligned(columns: tuple[tuple[str, str], ...], rows: tuple[tuple[str, ...], ...]) -> list[str]:
    """Columns padded to their width: first left-aligned, the rest right-aligned; two heading rows and a rule."""
    grid = [[n for n, _ in columns], [s for _, s in columns], *[list(r) for r in rows]]
    widths = [max(len(r[i]) for r in grid) for i in range(len(columns))]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths,
                                                                                             strict=True))).rstrip()

    return [line(grid[0]), line(grid[1]), "  ".join("-" * w for w in widths), *(line(r) for r in grid[2:])]


def table_text(table: Table) -> list[str]:
    """One table for the terminal: aligned plain columns, then the same legend, notes and residual lines."""
    lines = [table.heading, "=" * min(len(table.heading), 120), *_aligned(table.columns, table.rows), "", LEGEND, ""]
    lines += [*table.notes, ""] if table.notes else []
    lines += ["Residuals and their likely causes:", *(f"- {r}" for r in table.residuals), "", ""]
    return lines


def document_title(variant: str) -> str:
    """The title over all tables, naming the variant."""
    return f"The paper's Tables 2 and 3, ours beside theirs: variant {variant} ({VARIANT_NOTES.get(variant, variant)})"


def render_tables(result: PaperResult, variant: str = "stated") -> str:
    """Markdown: a title naming the variant, then per backend and case the table, notes and residual lines."""
    lines = [f"# {document_title(variant)}", ""]
    for table in build_tables(result, variant):
        lines += table_markdown(table)
    return "\n".join(lines).rstrip() + "\n"


def render_text(result: PaperResult, variant: str = "stated") -> str:
    """The same content for the terminal: aligned columns instead of markdown pipes."""
    lines = [document_title(variant), ""]
    for table in build_tables(result, variant):
        lines += table_text(table)
    return "\n".join(lines).rstrip() + "\n"


def write_markdown(text: str, path: str) -> None:
    """Write ``text`` atomically (temporary file, then rename)."""
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text if text.endswith("\n") else text + "\n")
