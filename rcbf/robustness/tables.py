"""The report's markdown tables: values with units, cells of violations, RMS-ESS and findings, a table per axis."""

from __future__ import annotations

import math
from collections.abc import Iterable

from rcbf.parts.effects import EFFECTS
from rcbf.robustness.axes import Axis, _axis_values, axis_value, off_baseline, smaller_is_larger
from rcbf.robustness.cases import PARAMETERS
from rcbf.robustness.ensemble import describe, describe_rms, merge
from rcbf.robustness.findings import Finding, _max, is_ensemble
from rcbf.robustness.results import CONTINUOUS, SAMPLED, _select

PREDICTED = "predicted ‖(1 - L Ps~) Q‖inf, at its peak"  # not "||": a pipe splits a markdown table cell


def format_value(name: str, value: object) -> str:
    """An effect or parameter value for a table, with its unit (rad also in degrees; None: the default)."""
    if value is None:
        return "default"
    if isinstance(value, str):
        return value
    unit = EFFECTS[name].unit if name in EFFECTS else PARAMETERS[name][1]
    text = str(value) if isinstance(value, int) else f"{value:.4g}"
    if unit == "rad" and math.isfinite(value):
        return f"{text} rad ({math.degrees(value):.3g} deg)"
    return text if unit == "-" else f"{text} {unit}"


def _fmt(x: float | None, kind: str = "g") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a" if kind == "sampled" else "-"
    if kind in ("viol", "sampled"):
        return "0" if x == 0 else f"{x:.2e}"
    return f"{x:.3g}"


def _steps(rows: list[dict]) -> str:
    steps = [int(r["steps_run"]) for r in rows if math.isfinite(r["steps_run"])]
    return f" after {min(steps)} steps" if steps else ""


def run_flags(rows: list[dict]) -> str:
    """What a cell's numbers cover: "" for complete runs, else which runs diverged or stopped early."""
    div = [r for r in rows if r["diverged"]]
    early = [r for r in rows if r["early"] and not r["diverged"]]
    parts = []
    if div:
        count = "diverged" if len(rows) == 1 else f"{len(div)}/{len(rows)} diverged"
        parts.append(count + _steps(div))
    if early:
        count = "stopped early" if len(rows) == 1 else f"{len(early)}/{len(rows)} stopped early"
        reasons = ", ".join(dict.fromkeys(r["stop_reason"] for r in early))
        parts.append(f"{count} ({reasons}){_steps(early)}")
    return "; ".join(parts)


def violation_pair(rows: list[dict]) -> str:
    """The worst continuous / sampled violation of ``rows`` (rad): ``2.10e-03 / 8.00e-04``; ``-`` for no row."""
    if not rows:
        return "-"
    return f"{_fmt(_max(r[CONTINUOUS] for r in rows), 'viol')} / {_fmt(_max(r[SAMPLED] for r in rows), 'sampled')}"


def _spread_note(rows: list[dict]) -> str:
    """`` ± 4.1e-08`` (the largest half-step spread of single runs, rad) or a not-converged note; "" without one."""
    spreads = [r.get("numerical_spread", math.nan) for r in rows]
    spreads = [x for x in spreads if isinstance(x, float | int) and not math.isnan(x)]
    if not spreads:
        return ""
    worst = max(spreads)
    if any(r.get("converged") is False for r in rows):
        return f" (not converged: spread {worst:.2g} rad)"
    return f" ± {worst:.1e}"


def violation_cell(rows: list[dict]) -> str:
    """A cell's violation. Single runs: :func:`violation_pair` with the half-step spread (`` ± 4.1e-08`` rad) and
    how the runs ended when not all complete (``diverged after 300 steps``). Cases run as an ensemble
    (non-smooth effects, :mod:`rcbf.robustness.ensemble`): ``leaves the safe set in 8 of 8, 0.7-2.6 mrad, median
    1.5`` over the members, continuous time; one member's number is one draw, not the answer."""
    ens = [r for r in rows if is_ensemble(r)]
    single = [r for r in rows if not is_ensemble(r)]
    parts = []
    if ens:
        parts.append(describe(merge(ens)))
    if single:
        text = violation_pair(single) + _spread_note(single)
        parts.append(f"single runs: {text}" if ens else text)
    flags = run_flags(rows)
    text = "; ".join(parts)
    return f"{text} ({flags})" if flags else text


def rms_cell(rows: list[dict]) -> str:
    """The mean RMS-ESS (deg) of the rows that have one; ``-`` with the window when it was too short. A case run
    as an ensemble: the median and range over its members, ``0.21 (0.19-0.25)``."""
    ens = [r for r in rows if is_ensemble(r)]
    if ens:
        text = describe_rms(merge(ens))
        rest = [r for r in rows if not is_ensemble(r)]
        return text if not rest else f"{text}; single runs: {rms_cell(rest)}"
    values = [r["rms_ess_deg"] for r in rows if math.isfinite(r["rms_ess_deg"])]
    if values:
        text = _fmt(sum(values) / len(values))
        return text if len(values) == len(rows) else f"{text} ({len(values)}/{len(rows)} settled)"
    windows = [r["rms_ess_window_s"] for r in rows if math.isfinite(r["rms_ess_window_s"])]
    return f"- (window {max(windows):.3g} s)" if windows else "-"


def _rc_diverged_cell(rows: list[dict]) -> str:
    flags = [r["rc_diverged"] for r in rows if r["rc_diverged"] is not None]
    if not flags:
        return "-"
    if len(flags) == 1:
        return "yes" if flags[0] else "no"
    return f"{sum(flags)}/{len(flags)}"


def _predict(fn, name: str, value: object) -> str:
    """The predicted norm, with the frequency of its peak when the predictor gives one (``11.6 at 45.3 Hz``)."""
    try:
        res = fn(name, value)
        norm = float(getattr(res, "norm", res))
        freq = getattr(res, "freq_at_max_hz", None)
    except Exception:  # a prediction that does not cover this effect leaves a gap, not a broken report
        return "n/a"
    if getattr(res, "clipped", False):
        return "n/a (the amplifier clips the excitation)"
    if freq is None or not math.isfinite(norm) or not math.isfinite(float(freq)):
        return _fmt(norm)
    return f"{_fmt(norm)} at {float(freq):.3g} Hz"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _table(headers: list[str], lines: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(map(_cell, headers)) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(map(_cell, line)) + " |" for line in lines]
    return out


def _label_headers(labels: list[str], bases: dict[str, str]) -> list[str]:
    headers = []
    for c in labels:
        headers += [f"{c} violation cont. / sampled, rad", f"{c} rms_ess_deg"]
        if bases.get(c) == "rc":
            headers.append(f"{c} rc_diverged")
    return headers


def _label_cells(rows: list[dict], labels: list[str], bases: dict[str, str], remedy: str) -> list[str]:
    line = []
    for c in labels:
        sel = _select(rows, c, remedy)
        line += [violation_cell(sel), rms_cell(sel)]
        if bases.get(c) == "rc":
            line.append(_rc_diverged_cell(sel))
    return line


def _parameter_nominal(axis: Axis) -> str:
    if axis.baseline is None and axis.default is not None:
        return f"default, {format_value(axis.name, axis.default)}"
    return format_value(axis.name, axis.baseline)


def axis_table(axis: Axis, group: list[dict], nominal: list[dict], labels: list[str], remedies: list[str],
               bases: dict[str, str], predict=None) -> list[str]:
    """The markdown table of one axis: a line per value (the nominal rows first) and remedy, cells per label."""
    headers = ["value"] + (["remedy"] if len(remedies) > 1 else []) + _label_headers(labels, bases)
    use_predict = axis.kind == "effect" and predict is not None and "rc" in bases.values()
    if use_predict:
        headers.append(PREDICTED)
    lines = []
    nominal_label = "nominal" if axis.kind == "effect" else f"nominal ({_parameter_nominal(axis)})"
    for value, rows in [(axis.baseline, nominal)] + [(v, [r for r in group if axis_value(axis, r) == v])
                                                     for v in _axis_values(axis, group)]:
        label = nominal_label if rows is nominal else format_value(axis.name, value)
        for remedy in remedies:
            line = [label] + ([remedy] if len(remedies) > 1 else []) + _label_cells(rows, labels, bases, remedy)
            if use_predict:
                line.append(_predict(predict, axis.name, value))
            lines.append(line)
    return _table(headers, lines)


def _finding_text(f: Finding) -> str:
    if f.value is None and EFFECTS[f.effect].kind is str:
        text = "none of the choices tried"
    elif EFFECTS[f.effect].kind is str:
        text = f.value
    elif f.value is None:
        bound = "down to" if smaller_is_larger(f.effect) else "up to"
        text = f"none {bound} {format_value(f.effect, f.largest)} (largest size tried)"
    else:
        text = format_value(f.effect, f.value)
        if smaller_is_larger(f.effect):
            text = f"{text} and below"
        text = text if f.monotone else f"{text} (not at every larger size)"
    notes = []
    if f.diverged:
        notes.append("diverged at " + ", ".join(format_value(f.effect, v) for v in f.diverged))
    if f.stopped_early:
        notes.append("stopped early at " + ", ".join(format_value(f.effect, v) for v in f.stopped_early)
                     + ": numbers over the steps run")
    return text + (f" [{'; '.join(notes)}]" if notes else "")


def _long_effects(row: dict, params: Iterable[Axis] = ()) -> str:
    return "; ".join(f"{n}={format_value(n, row[n])}" for n in off_baseline(row, params)) or "nominal"
