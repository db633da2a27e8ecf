"""`rcbf report`: markdown tables, plots and first-violation sizes from a sweep's results CSV."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rcbf.core.config import ConfigError
from rcbf.robustness.effects import EFFECTS
from rcbf.robustness.scenarios import DEFAULT_CONTROLLERS as CONTROLLERS

# Two thresholds on max_violation_rad: any excursion at all (> 0; it also catches sub-microradian numerical
# excursions), and 1e-3 rad (0.057 deg, below one 4096-count encoder step of 1.5e-3 rad), the practical one.
STRICT_RAD = 0.0
PRACTICAL_RAD = 1e-3
THRESHOLDS = (STRICT_RAD, PRACTICAL_RAD)
# How an effect's value maps to its size: most grow with the value; these grow as the value falls (finer
# encoders, stiffer gears and higher voltage limits are closer to the ideal plant); the scales are two-sided.
SMALLER_IS_LARGER = frozenset({"encoder_cpr", "gear_stiffness_Nm_per_rad", "voltage_limit_V"})
TWO_SIDED = frozenset({"K_scale", "tau_scale"})
REQUIRED = ("case_id", "controller", "max_violation_rad", "rms_ess_deg")
PREDICTED = "predicted ||(1 - L Ps~) Q||inf"


# --------------------------------------------------------------------------------------------- reading


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _typed_effect(name: str, text: str) -> object:
    spec = EFFECTS[name]
    if text in ("", None):
        return spec.neutral
    if spec.kind is str:
        return text
    value = _number(text)
    return int(value) if spec.kind is int and math.isfinite(value) else value


def read_results(path: str | os.PathLike) -> list[dict]:
    """Read a sweep results CSV into typed rows (effects typed as in the registry, metrics as floats).

    Raises
    ------
    ConfigError
        When the file cannot be read or lacks the columns of a results file.
    """
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            raw = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as ex:
        raise ConfigError(f"report FILE {path}: cannot read ({ex})") from None
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise ConfigError(f"report FILE {path}: not a sweep results file "
                          f"(missing columns {', '.join(missing)})")
    rows = []
    for r in raw:
        row = {"case_id": r["case_id"], "controller": r["controller"], "remedy": r.get("remedy") or "none",
               "error": r.get("error") or ""}
        for name in EFFECTS:
            row[name] = _typed_effect(name, r.get(name, ""))
        for key in ("max_violation_rad", "rms_ess_deg", "max_error_deg", "rc_growth"):
            row[key] = _number(r.get(key, ""))
        row["rc_diverged"] = {"True": True, "False": False}.get(r.get("rc_diverged", ""))
        rows.append(row)
    return rows


def active_effects(row: dict) -> list[str]:
    """The effects of a row that are not at their neutral value."""
    return [name for name, spec in EFFECTS.items() if row[name] != spec.neutral]


# --------------------------------------------------------------------------------------------- analysis


def effect_size(name: str, value: object) -> float | None:
    """How far ``value`` is from the ideal plant, on a scale growing with the effect (None: categorical)."""
    if EFFECTS[name].kind is str:
        return None
    v = float(value)
    if name in TWO_SIDED:
        return abs(math.log(v))
    if name in SMALLER_IS_LARGER:
        return 0.0 if v == EFFECTS[name].neutral else 1.0 / v
    return v


def _side(name: str, value: object) -> str:
    if name in TWO_SIDED and float(value) != EFFECTS[name].neutral:
        return "below 1" if float(value) < 1.0 else "above 1"
    return ""


def _max(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return max(finite) if finite else math.nan


def _mean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


@dataclass(frozen=True)
class Finding:
    """Where one controller first leaves the safe set as one effect grows.

    ``value`` is the effect value (in its unit) of the smallest size whose worst violation exceeds
    ``threshold_rad``; None if no size tried does. ``side`` splits two-sided effects ("below 1", "above 1").
    ``monotone`` says every larger size tried violates too; ``largest`` is the largest value tried.
    For categorical effects ``value`` is the comma-separated list of violating choices.
    """

    effect: str
    controller: str
    remedy: str
    side: str
    threshold_rad: float
    value: object
    monotone: bool
    largest: object
    nominal_violates: bool


def by_effect(rows: list[dict]) -> tuple[dict[str, list[dict]], list[dict], list[dict], list[dict]]:
    """Split rows into single-effect groups, nominal rows, multi-effect ("combined") rows and error rows."""
    single: dict[str, list[dict]] = {}
    nominal, combined, errors = [], [], []
    for row in rows:
        if row["error"]:
            errors.append(row)
            continue
        active = active_effects(row)
        if not active:
            nominal.append(row)
        elif len(active) == 1:
            single.setdefault(active[0], []).append(row)
        else:
            combined.append(row)
    return single, nominal, combined, errors


def _worst(rows: list[dict], controller: str, remedy: str) -> float:
    sel = [r for r in rows if r["controller"] == controller and r["remedy"] == remedy]
    return _max([r["max_violation_rad"] for r in sel])


def first_violations(rows: list[dict], controller: str = "rc-cbf") -> list[Finding]:
    """For each effect, side, remedy and threshold: the smallest size at which ``controller`` violates.

    The worst violation over the rows of one value (several seeds) counts. The nominal rows are the size-0
    point of every effect.
    """
    single, nominal, _, _ = by_effect(rows)
    remedies = list(dict.fromkeys(r["remedy"] for r in rows if r["controller"] == controller))
    findings = []
    for name, group in ((n, single[n]) for n in EFFECTS if n in single):
        values = list(dict.fromkeys(r[name] for r in group))
        sides = list(dict.fromkeys(_side(name, v) for v in values))
        for remedy, side, thr in ((m, s, t) for m in remedies for s in sides for t in THRESHOLDS):
            nom = _worst(nominal, controller, remedy)
            nominal_violates = nom > thr
            pts = [(v, _worst([r for r in group if r[name] == v], controller, remedy)) for v in values
                   if _side(name, v) == side]
            pts = [(v, w) for v, w in pts if not math.isnan(w)]
            if not pts:
                continue
            if EFFECTS[name].kind is str:
                bad = [str(v) for v, w in pts if w > thr]
                findings.append(Finding(name, controller, remedy, side, thr, ", ".join(bad) or None,
                                        len(bad) == len(pts), None, nominal_violates))
                continue
            pts.sort(key=lambda p: effect_size(name, p[0]))
            first = next((i for i, (_, w) in enumerate(pts) if w > thr), None)
            findings.append(Finding(
                name, controller, remedy, side, thr, None if first is None else pts[first][0],
                first is not None and all(w > thr for _, w in pts[first:]), pts[-1][0], nominal_violates))
    return findings


# --------------------------------------------------------------------------------------------- formatting


def format_value(name: str, value: object) -> str:
    """An effect value for a table, with its unit (rad also in degrees)."""
    if isinstance(value, str) or value is None:
        return str(value)
    unit = EFFECTS[name].unit
    if isinstance(value, int):
        text = str(value)
    else:
        text = f"{value:.4g}"
    if unit == "rad" and math.isfinite(value):
        return f"{text} rad ({math.degrees(value):.3g} deg)"
    return text if unit == "-" else f"{text} {unit}"


def _fmt(x: float, kind: str = "g") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if kind == "viol":
        return "0" if x == 0 else f"{x:.2e}"
    return f"{x:.3g}"


def _diverged(rows: list[dict]) -> str:
    flags = [r["rc_diverged"] for r in rows if r["rc_diverged"] is not None]
    if not flags:
        return "-"
    if len(flags) == 1:
        return "yes" if flags[0] else "no"
    return f"{sum(flags)}/{len(flags)}"


def _predictor() -> Callable[[str, object], float] | None:
    try:
        from rcbf.robustness.prediction import predict_rc_margin
    except ImportError:
        return None
    return predict_rc_margin


def _predict(fn, name: str, value: object) -> str:
    try:
        return _fmt(float(fn(name, value)))
    except Exception:  # a prediction that does not cover this effect leaves a gap, not a broken report
        return "n/a"


def _table(headers: list[str], lines: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return out


def _controllers(rows: list[dict]) -> list[str]:
    present = list(dict.fromkeys(r["controller"] for r in rows))
    return [c for c in CONTROLLERS if c in present] + [c for c in present if c not in CONTROLLERS]


def _effect_table(name: str, group: list[dict], nominal: list[dict], controllers: list[str],
                  remedies: list[str], predict) -> list[str]:
    headers = ["value"] + (["remedy"] if len(remedies) > 1 else [])
    for c in controllers:
        headers += [f"{c} max_violation_rad", f"{c} rms_ess_deg"]
        if c.startswith("rc"):
            headers.append(f"{c} rc_diverged")
    use_predict = predict is not None and any(c.startswith("rc") for c in controllers)
    if use_predict:
        headers.append(PREDICTED)
    values = list(dict.fromkeys(r[name] for r in group))
    if EFFECTS[name].kind is not str:
        values.sort(key=lambda v: (_side(name, v) == "above 1", effect_size(name, v)))
    lines = []
    for value, rows in [(EFFECTS[name].neutral, nominal)] + [(v, [r for r in group if r[name] == v])
                                                              for v in values]:
        label = "nominal" if rows is nominal else format_value(name, value)
        for remedy in remedies:
            line = [label] + ([remedy] if len(remedies) > 1 else [])
            for c in controllers:
                sel = [r for r in rows if r["controller"] == c and r["remedy"] == remedy]
                line += [_fmt(_max([r["max_violation_rad"] for r in sel]), "viol"),
                         _fmt(_mean([r["rms_ess_deg"] for r in sel]))]
                if c.startswith("rc"):
                    line.append(_diverged(sel))
            if use_predict:
                line.append(_predict(predict, name, value))
            lines.append(line)
    return _table(headers, lines)


def _finding_text(f: Finding) -> str:
    if EFFECTS[f.effect].kind is str:
        return f.value or "none of the choices tried"
    if f.value is None:
        bound = "down to" if f.effect in SMALLER_IS_LARGER else "up to"
        return f"none {bound} {format_value(f.effect, f.largest)} (largest size tried)"
    text = format_value(f.effect, f.value)
    if f.effect in SMALLER_IS_LARGER:
        text = f"{text} and below"
    return text if f.monotone else f"{text} (not at every larger size)"


# --------------------------------------------------------------------------------------------- plots


def _plot_effect(name: str, group: list[dict], nominal: list[dict], controllers: list[str],
                 remedies: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = EFFECTS[name]
    categorical = spec.kind is str
    values = list(dict.fromkeys(r[name] for r in group))
    neutral_finite = not categorical and math.isfinite(float(spec.neutral)) and name not in SMALLER_IS_LARGER
    if categorical:
        values = [spec.neutral] + values
    elif neutral_finite:
        values = [spec.neutral] + values
    if not categorical:
        values.sort()
    xs = list(range(len(values))) if categorical else [float(v) for v in values]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    any_rms = False
    for c in controllers:
        for remedy in remedies:
            viol, rms = [], []
            for v in values:
                rows = nominal if v == spec.neutral else [r for r in group if r[name] == v]
                sel = [r for r in rows if r["controller"] == c and r["remedy"] == remedy]
                viol.append(_max([r["max_violation_rad"] for r in sel]))
                rms.append(_mean([r["rms_ess_deg"] for r in sel]))
            label = c if len(remedies) == 1 else f"{c} / {remedy}"
            style = "-" if remedy == remedies[0] else "--"
            axes[0].plot(xs, viol, style, marker="o", label=label)
            rms_pos = [v if v > 0 else math.nan for v in rms]
            any_rms = any_rms or any(math.isfinite(v) for v in rms_pos)
            axes[1].plot(xs, rms_pos, style, marker="o", label=label)
    axes[0].axhline(PRACTICAL_RAD, color="k", lw=0.8, ls=":", label=f"{PRACTICAL_RAD:g} rad")
    axes[0].set_yscale("symlog", linthresh=1e-5)  # shows 0 (safe) beside violations of 1e-5 to 1e3 rad
    axes[0].set_ylim(bottom=0.0)
    axes[0].set_ylabel("max violation of |theta| <= theta_max, rad")
    if any_rms:  # a log axis needs one positive value (every run may have diverged: RMS-ESS undefined)
        axes[1].set_yscale("log")
    else:
        axes[1].text(0.5, 0.5, "no run settled (RMS-ESS undefined)", transform=axes[1].transAxes, ha="center")
    axes[1].set_ylabel("RMS steady-state error, deg")
    xlabel = name if spec.unit == "-" else f"{name} ({spec.unit})"
    for ax in axes:
        ax.set_xlabel(xlabel + ("" if neutral_finite or categorical else f"; nominal = {spec.neutral}"))
        ax.grid(True, alpha=0.3)
        if categorical:
            ax.set_xticks(xs, [str(v) for v in values])
        elif name in ("encoder_cpr", "gear_stiffness_Nm_per_rad"):
            ax.set_xscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{name}: one effect at a time")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------- report


def make_report(csv_path: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """Write ``report.md`` and one PNG per effect into ``out_dir``; return the path of ``report.md``.

    Parameters
    ----------
    csv_path : str or PathLike
        Results of ``rcbf sweep``.
    out_dir : str or PathLike
        Folder for the report (created if missing).
    """
    rows = read_results(csv_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    single, nominal, combined, errors = by_effect(rows)
    controllers = _controllers(rows)
    remedies = list(dict.fromkeys(r["remedy"] for r in rows))
    predict = _predictor()
    md = [f"# Robustness report: {Path(csv_path).name}", "",
          f"{len(rows)} cases: {len(nominal)} nominal, {sum(map(len, single.values()))} with one effect, "
          f"{len(combined)} combined, {len(errors)} raised. Controllers: {', '.join(controllers)}; "
          f"remedies: {', '.join(remedies)}.", "",
          "A row belongs to an effect when exactly that effect is away from its neutral value; rows with "
          "several effects are in *Combined*. Where a value was run with several seeds, the table shows the "
          "worst violation and the mean RMS-ESS. Violations are of |theta| <= theta_max (rad); "
          f"two thresholds are used: > {STRICT_RAD:g} (any excursion, including numerical ones) and "
          f"> {PRACTICAL_RAD:g} rad (the practical one: below one encoder count, 1.5e-3 rad).", ""]
    for controller in [c for c in ("rc-cbf", "pd-cbf") if c in controllers]:
        findings = first_violations(rows, controller)
        if not findings:
            continue
        md += [f"## Where {controller.upper()} first leaves the safe set", ""]
        strict = {(f.effect, f.remedy, f.side): f for f in findings if f.threshold_rad == STRICT_RAD}
        lines = []
        for f in (f for f in findings if f.threshold_rad == PRACTICAL_RAD):
            s = strict[(f.effect, f.remedy, f.side)]
            effect = f.effect + (f" ({f.side})" if f.side else "")
            nom = "yes" if s.nominal_violates else "no"
            lines.append([effect] + ([f.remedy] if len(remedies) > 1 else [])
                         + [_finding_text(s), _finding_text(f), nom])
        headers = (["effect"] + (["remedy"] if len(remedies) > 1 else [])
                   + [f"smallest size with violation > {STRICT_RAD:g}",
                      f"smallest size with violation > {PRACTICAL_RAD:g} rad", "nominal violates (> 0)"])
        md += _table(headers, lines) + [""]
    if predict is None:
        md += ["(No `rcbf.robustness.prediction` module: the predicted RC stability margin column is omitted.)", ""]
    md += ["## One effect at a time", ""]
    for name in (n for n in EFFECTS if n in single):
        spec = EFFECTS[name]
        png = out / f"{name}.png"
        _plot_effect(name, single[name], nominal, controllers, remedies, png)
        md += [f"### {name}", "", f"Unit: {spec.unit}; neutral {spec.neutral}; default "
               f"{format_value(name, spec.default)} ({spec.source}).", ""]
        md += _effect_table(name, single[name], nominal, controllers, remedies, predict)
        md += ["", f"![{name}]({png.name})", ""]
    if combined:
        md += ["## Combined", "", "Cases with several effects at once.", ""]
        lines = []
        for c in controllers:
            for r in (r for r in combined if r["controller"] == c):
                fx = "; ".join(f"{n}={format_value(n, r[n])}" for n in active_effects(r))
                lines.append([c] + ([r["remedy"]] if len(remedies) > 1 else [])
                             + [fx, _fmt(r["max_violation_rad"], "viol"), _fmt(r["rms_ess_deg"]),
                                _diverged([r]) if c.startswith("rc") else "-"])
        headers = ["controller"] + (["remedy"] if len(remedies) > 1 else []) + [
            "effects", "max_violation_rad", "rms_ess_deg", "rc_diverged"]
        md += _table(headers, lines) + [""]
        for c in controllers:
            sel = [r for r in combined if r["controller"] == c]
            n_bad = sum(r["max_violation_rad"] > PRACTICAL_RAD for r in sel)
            md.append(f"- {c}: {n_bad} of {len(sel)} combined cases violate by more than "
                      f"{PRACTICAL_RAD:g} rad")
        md.append("")
    if errors:
        md += ["## Cases that raised", ""]
        md += _table(["case_id", "controller", "effects", "error"],
                     [[r["case_id"], r["controller"],
                       "; ".join(f"{n}={format_value(n, r[n])}" for n in active_effects(r)) or "nominal",
                       r["error"].replace("|", "/")] for r in errors]) + [""]
    path = out / "report.md"
    path.write_text("\n".join(md))
    return path
