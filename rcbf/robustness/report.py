"""`rcbf report`: a sweep's results CSV to ``report.md`` and its PNGs, section by section.

A row's controller is named by a label (:func:`~rcbf.robustness.results.controller_label`: ``rc-cbf``, ``rc``,
``rc+sampled-cbf``, ...); every table and finding is by label.

Safety is ``max_violation_rad``, the violation of |theta| <= theta_max over continuous time (the true angle's
extremes between samples included); ``max_violation_sampled_rad``, the one at the control instants, is shown
beside it. A run that stopped early (``stop_reason``) has safety numbers over the steps it ran only, and the
report says so where it uses one; a diverged run counts as violating at every threshold, whatever its numbers.

Older results files are read with defaults (:mod:`rcbf.robustness.results`) and the report names what was
missing. The parts: reading the CSV (:mod:`rcbf.robustness.results`), the swept axes (:mod:`rcbf.robustness.axes`),
first violations (:mod:`rcbf.robustness.findings`), the tables (:mod:`rcbf.robustness.tables`) and the plots
(:mod:`rcbf.robustness.report_plots`); their public names are importable from here too.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

from rcbf.parts.effects import EFFECTS
from rcbf.robustness.axes import (
    Axis,
    axis_value,
    by_effect,
    effect_axis,
    effect_size,
    fixed_parameters,
    off_baseline,
    parameter_axes,
    parameter_default,
    split_rows,
)
from rcbf.robustness.cases import PARAMETERS
from rcbf.robustness.findings import (
    PRACTICAL_RAD,
    STRICT_RAD,
    THRESHOLDS,
    Finding,
    first_violations,
    judged_metric,
    judged_violation,
)
from rcbf.robustness.report_plots import (
    KEY,
    MARKERS,
    SYMLOG_LINTHRESH,
    axis_figure,
    combined_cases,
    combined_figure,
    save_figure,
    short_effects,
)
from rcbf.robustness.results import (
    BASE_ORDER,
    CONTINUOUS,
    FILTER_ORDER,
    OPTIONAL,
    REQUIRED,
    SAMPLED,
    ResultsRead,
    _bases,
    active_effects,
    controller_label,
    labels_of,
    load_results,
    read_results,
    read_results_file,
    split_controller,
)
from rcbf.robustness.tables import (
    PREDICTED,
    _finding_text,
    _label_cells,
    _label_headers,
    _long_effects,
    _parameter_nominal,
    _table,
    axis_table,
    format_value,
    rms_cell,
    run_flags,
    violation_cell,
    violation_pair,
)

__all__ = [
    # reading (rcbf.robustness.results)
    "CONTINUOUS", "SAMPLED", "REQUIRED", "OPTIONAL", "BASE_ORDER", "FILTER_ORDER", "split_controller",
    "controller_label", "load_results", "read_results", "read_results_file", "ResultsRead", "active_effects",
    "labels_of",
    # axes (rcbf.robustness.axes)
    "Axis", "effect_axis", "parameter_default", "parameter_axes",
    "fixed_parameters", "off_baseline", "effect_size", "split_rows", "by_effect", "axis_value",
    # findings (rcbf.robustness.findings)
    "STRICT_RAD", "PRACTICAL_RAD", "THRESHOLDS", "judged_violation", "judged_metric", "Finding", "first_violations",
    # tables (rcbf.robustness.tables)
    "PREDICTED", "format_value", "run_flags", "violation_pair", "violation_cell", "rms_cell", "axis_table",
    # plots (rcbf.robustness.report_plots)
    "MARKERS", "KEY", "SYMLOG_LINTHRESH", "short_effects", "save_figure", "axis_figure", "combined_cases",
    "combined_figure",
    # this module
    "make_report",
]


def _predictor() -> Callable[[str, object], float] | None:
    try:
        from rcbf.robustness.prediction import predict_rc_peak
    except ImportError:
        return None
    return predict_rc_peak


def _intro(path: Path, rows: list[dict], parts: tuple, ctx: dict, missing: list[str]) -> list[str]:
    single, nominal, combined, errors = parts
    labels, remedies, params = ctx["labels"], ctx["remedies"], ctx["params"]
    judged = ("Findings and counts judge the continuous one." if ctx["judge"] == CONTINUOUS else
              "This file has no continuous-time figure: findings and counts judge the sampled one.")
    n_eff = sum(len(g) for n, g in single.items() if n in EFFECTS)
    n_par = sum(len(g) for n, g in single.items() if n not in EFFECTS)
    md = [f"# Robustness report: {path.name}", "",
          f"{len(rows)} cases: {len(nominal)} nominal, {n_eff} with one effect, "
          + (f"{n_par} with one parameter changed, " if params else "")
          + f"{len(combined)} combined, {len(errors)} raised. Controllers: {', '.join(labels)}; "
          f"remedies: {', '.join(remedies)}.", "",
          "A controller is named with its filter: `rc-cbf` is the RC with the paper's CBF, `rc` the unfiltered "
          "RC, `rc+sampled-cbf` the RC with the CBF that also holds between samples. A row belongs to an effect "
          "(or a swept parameter) when exactly that one is away from the nominal case; rows with several are "
          "in *Combined*. Where a value was run with several seeds, the table shows the worst violation and "
          "the mean RMS-ESS.", "",
          "Violations are of |theta| <= theta_max (rad), shown as *continuous / sampled*: over continuous time "
          "(the true angle's extremes between samples included) and at the control instants only. "
          f"{judged} Two thresholds are used: > {STRICT_RAD:g} (any excursion, "
          f"including numerical ones) and > {PRACTICAL_RAD:g} rad (the practical one: below one encoder count, "
          "1.5e-3 rad). A run that diverged counts as violating whatever its numbers; a run that stopped early "
          "has numbers over the steps it ran only (the cells say so). RMS-ESS `-`: the error never settled; "
          "`- (window X s)`: it settled X s before the end, less than one reference period. rc_diverged (the RC's "
          "growth from the second to the last period) `-`: not measured (a run shorter than three periods).", "",
          "Numerics (MuJoCo): a single run's violation is followed by `± X`, its numerical spread (rad): the largest "
          "difference of theta, of the hold extremes and of each safety metric between the run and the same run "
          "at half its physics step; `not converged` when that exceeds its tolerance. A case whose runs do not "
          "converge (backlash, Coulomb friction: the impacts and stick-slip make one run one draw) is reported as "
          "an ensemble over physics steps and perturbations far below an encoder count: `leaves the safe set in "
          "k of n, lo-hi mrad, median m` (continuous time, over its members) and RMS-ESS as `median (lo-hi)`. "
          "Findings and counts judge an ensemble by its worst member.", ""]
    if missing:
        md += [f"This file has an older layout: it lacks {', '.join(f'`{c}`' for c in missing)}. Read as: "
               + "; ".join(f"{c} {OPTIONAL[c]}" for c in missing if c not in PARAMETERS)
               + ("; parameters empty (the defaults)" if any(c in PARAMETERS for c in missing) else "") + ".", ""]
    fixed = fixed_parameters(rows)
    if fixed:
        md += ["Parameters set in every case: " + ", ".join(f"{n} = {format_value(n, v)}" for n, v in fixed.items())
               + ".", ""]
    return md


def _count_above(rows: list[dict], metric: str) -> str:
    """How many rows violate by more than PRACTICAL_RAD on ``metric`` (n/a when no row has the metric)."""
    if all(math.isnan(judged_violation(r, metric)) for r in rows):
        return "n/a"
    return str(sum(judged_violation(r, metric) > PRACTICAL_RAD for r in rows))


def _overview(rows: list[dict], labels: list[str], judge: str) -> list[str]:
    other = SAMPLED if judge == CONTINUOUS else CONTINUOUS
    lines = []
    for c in labels:
        sel = [r for r in rows if r["label"] == c and not r["error"]]
        lines.append([c, str(len(sel)), violation_pair(sel),
                      str(sum(judged_violation(r, judge) == 0 and not r["early"] for r in sel)),
                      str(sum(judged_violation(r, judge) > PRACTICAL_RAD for r in sel)),
                      _count_above(sel, other),
                      str(sum(r["diverged"] for r in sel)), str(sum(r["early"] and not r["diverged"] for r in sel))])
    name = {CONTINUOUS: "continuous", SAMPLED: "sampled"}
    headers = ["controller", "cases run", "worst violation cont. / sampled, rad",
               f"safe ({name[judge]} = 0, ran to the end)", f"> {PRACTICAL_RAD:g} rad {name[judge]}",
               f"> {PRACTICAL_RAD:g} rad {name[other]}",
               "diverged (not safe)", "stopped early otherwise"]
    return ["## Overview", "", *_table(headers, lines), ""]


def _findings_section(rows: list[dict], label: str, remedies: list[str], judge: str) -> list[str]:
    findings = first_violations(rows, label, judge)
    if not findings:
        return []
    other = {(f.effect, f.remedy, f.side): f for f in first_violations(rows, label, SAMPLED)
             if f.threshold_rad == PRACTICAL_RAD} if judge == CONTINUOUS else {}
    strict = {(f.effect, f.remedy, f.side): f for f in findings if f.threshold_rad == STRICT_RAD}
    nominal = {None: "not run", True: "yes", False: "no"}
    lines = []
    for f in (f for f in findings if f.threshold_rad == PRACTICAL_RAD):
        key = (f.effect, f.remedy, f.side)
        lines.append([f.effect + (f" ({f.side})" if f.side else "")] + ([f.remedy] if len(remedies) > 1 else [])
                     + [_finding_text(strict[key]), _finding_text(f)]
                     + ([_finding_text(other[key]) if key in other else "n/a"] if judge == CONTINUOUS else [])
                     + [nominal[strict[key].nominal_violates]])
    word = "continuous" if judge == CONTINUOUS else "sampled"
    headers = (["effect"] + (["remedy"] if len(remedies) > 1 else [])
               + [f"smallest size with {word} violation > {STRICT_RAD:g}",
                  f"smallest size with {word} violation > {PRACTICAL_RAD:g} rad"]
               + ([f"smallest size with sampled violation > {PRACTICAL_RAD:g} rad"] if judge == CONTINUOUS else [])
               + ["nominal violates (> 0)"])
    about = ("Judged on the continuous-time violation (between samples included); the sampled column is the "
             "same test at the control instants only." if judge == CONTINUOUS else
             "Judged on the violation at the control instants: this file has no continuous-time violation "
             "(between samples), which can only be larger.")
    return [f"## Where {label} first leaves the safe set", "", about + " A diverged run counts as violating.", "",
            *_table(headers, lines), ""]


def _present(labels: list[str], rows: list[dict]) -> list[str]:
    """The labels with a row in ``rows`` (a table has no column of a controller that was not run there)."""
    here = {r["label"] for r in rows}
    return [c for c in labels if c in here]


def _axis_section(axis: Axis, group: list[dict], ctx: dict, out: Path) -> list[str]:
    labels, remedies, nominal = _present(ctx["labels"], group), ctx["remedies"], ctx["nominal"]
    png = out / (f"{axis.name}.png" if axis.kind == "effect" else f"param-{axis.name}.png")
    save_figure(axis_figure(axis, group, nominal, labels, remedies), png)
    if axis.kind == "effect":
        spec = EFFECTS[axis.name]
        about = (f"Unit: {spec.unit}; neutral {spec.neutral}; default {format_value(axis.name, spec.default)} "
                 f"({spec.source}).")
        title = f"### {axis.name}"
    else:
        about = f"Unit: {axis.unit}; nominal {_parameter_nominal(axis)}; each other line changes only this parameter."
        title = f"### {axis.name} (parameter)"
    md = [title, "", about, ""]
    md += axis_table(axis, group, nominal, labels, remedies, ctx["bases"],
                     ctx["predict"] if axis.kind == "effect" else None)
    return md + ["", f"![{axis.name}]({png.name})", ""]


def _combined_section(combined: list[dict], ctx: dict, out: Path) -> list[str]:
    labels, remedies, bases, params = _present(ctx["labels"], combined), ctx["remedies"], ctx["bases"], ctx["params"]
    cases = combined_cases(combined, params)
    save_figure(combined_figure(cases, labels, len(remedies) > 1), out / "combined.png")
    multi = len(remedies) > 1
    lines = [[f"#{i + 1}"] + ([rows[0]["remedy"]] if multi else []) + [_long_effects(rows[0], params)]
             + _label_cells(rows, labels, bases, rows[0]["remedy"]) for i, (_, rows) in enumerate(cases)]
    headers = ["#"] + (["remedy"] if multi else []) + ["effects"] + _label_headers(labels, bases)
    md = ["## Combined", "", "Cases with several effects (or parameters) at once; `#n` is the line of the plot.", ""]
    md += _table(headers, lines) + [""]
    judge = ctx["judge"]
    for c in labels:
        sel = [r for r in combined if r["label"] == c]
        n_bad = sum(judged_violation(r, judge) > PRACTICAL_RAD for r in sel)
        n_other = sum(judged_violation(r, SAMPLED) > PRACTICAL_RAD for r in sel)
        n_div = sum(r["diverged"] for r in sel)
        md.append(f"- {c}: {n_bad} of {len(sel)} combined cases violate by more than {PRACTICAL_RAD:g} rad "
                  + ("over continuous time" + f" ({n_other} at the samples)" if judge == CONTINUOUS
                     else "at the samples (no continuous-time figure in this file)")
                  + (f"; {n_div} diverged (counted as violating)" if n_div else ""))
    return md + ["", "![combined](combined.png)", ""]


def _early_section(rows: list[dict], params: list[Axis]) -> list[str]:
    early = [r for r in rows if r["early"] and not r["error"]]
    if not early:
        return []
    lines = [[r["case_id"], r["label"], _long_effects(r, params), r["stop_reason"] or "diverged",
              str(int(r["steps_run"])) if math.isfinite(r["steps_run"]) else "?", violation_pair([r])] for r in early]
    return ["## Runs that stopped early", "",
            "Their safety numbers cover only the steps they ran; a diverged one counts as violating everywhere.", "",
            *_table(["case_id", "controller", "effects", "stop_reason", "steps_run", "violation cont. / sampled, rad"],
                    lines), ""]


def _errors_section(errors: list[dict], params: list[Axis]) -> list[str]:
    if not errors:
        return []
    return ["## Cases that raised", "",
            *_table(["case_id", "controller", "effects", "error"],
                    [[r["case_id"], r["label"], _long_effects(r, params), r["error"]] for r in errors]), ""]


def _written(path: Path, write: Callable[[str], None]) -> None:
    """``write(tmp)`` into a temporary file renamed onto ``path``; an OSError names ``path`` (its filename)."""
    from rcbf.views.files import atomic_path

    try:
        with atomic_path(path) as tmp:
            write(tmp)
    except OSError as ex:
        raise OSError(ex.errno, ex.strerror or str(ex), str(path)) from None


def make_report(csv_path: str | os.PathLike, out_dir: str | os.PathLike, read: ResultsRead | None = None) -> Path:
    """Write ``report.md`` and its PNGs into ``out_dir``; return the path of ``report.md``.

    The PNGs: one per effect (``NAME.png``), one per swept parameter (``param-NAME.png``) and, when there
    are combined cases, ``combined.png``.

    Parameters
    ----------
    csv_path : str or PathLike
        Results of ``rcbf sweep``.
    out_dir : str or PathLike
        Folder for the report (created if missing).
    read : the file as already read by :func:`~rcbf.robustness.results.read_results_file` (else it is read).

    Raises
    ------
    OSError
        A file of the report could not be written (its ``filename`` says which); each is written whole or not at
        all (temporary name, then renamed).
    """
    read = read or read_results_file(csv_path)
    rows, missing = read.rows, read.missing
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = parameter_axes(rows)
    parts = split_rows(rows, params)
    single, nominal, combined, errors = parts
    labels = labels_of(rows)
    remedies = list(dict.fromkeys(r["remedy"] for r in rows))
    predict = _predictor()
    ctx = {"labels": labels, "remedies": remedies, "nominal": nominal, "bases": _bases(rows), "predict": predict,
           "params": params, "filters": {r["label"]: r["filter_name"] for r in rows}}
    judge = ctx["judge"] = judged_metric([r for r in rows if not r["error"]])
    md = _intro(Path(csv_path), rows, parts, ctx, missing)
    if read.truncated is not None:
        md += [f"The file's last line had no line end (a sweep stopped while writing it): it was dropped "
               f"(`{read.truncated[:40]}`); the {len(rows)} complete rows are read.", ""]
    md += _overview(rows, labels, judge)
    for label in (c for c in labels if ctx["filters"][c] != "none"):
        md += _findings_section(rows, label, remedies, judge)
    if predict is None:
        md += ["(No `rcbf.robustness.prediction` module: the predicted RC stability margin column is omitted.)", ""]
    md += ["## One effect at a time", ""]
    for name in (n for n in EFFECTS if n in single):
        md += _axis_section(effect_axis(name), single[name], ctx, out)
    if params:
        md += ["## One parameter at a time", ""]
        for axis in params:
            group = single.get(axis.name, [])
            md += _axis_section(axis, group, ctx, out) if group else [
                f"### {axis.name} (parameter)", "", "Swept only together with other changes (see *Combined*).", ""]
    if combined:
        md += _combined_section(combined, ctx, out)
    md += _early_section(rows, params) + _errors_section(errors, params)
    path = out / "report.md"
    _written(path, lambda tmp: Path(tmp).write_text("\n".join(md)))
    return path
