"""`rcbf report`: markdown tables, plots and first-violation sizes from a sweep's results CSV.

A row's controller is the pair (``controller``, ``filter``) of the CSV, named by a label as the paper names
it where it can: ``rc-cbf`` for (rc-cbf, "") and (rc, cbf), ``rc`` for (rc, "") and (rc, none), and
``controller+filter`` otherwise (``rc+sampled-cbf``). Every table and finding is by label.

Safety is ``max_violation_rad``, the violation of |theta| <= theta_max over continuous time (the true angle's
extremes between samples included); ``max_violation_sampled_rad``, the one at the control instants, is shown
beside it. A run that stopped early (``stop_reason``) has safety numbers over the steps it ran only, and the
report says so where it uses one; a diverged run counts as violating at every threshold, whatever its numbers.

Older results files (without ``filter``, ``max_violation_sampled_rad``, ``diverged``, ``stop_reason``, the
parameter columns, ...) are read with the defaults of :data:`OPTIONAL` and the report names what was missing.
In a file without ``max_violation_sampled_rad``, ``max_violation_rad`` is the older figure, taken at the control
instants only (the continuous-time one came with the sampled column): it is read as the sampled violation, the
continuous one is unknown, and the report judges the sampled one and says so.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from rcbf.core.config import ConfigError
from rcbf.core.controllers import CONTROLLER_ALIASES
from rcbf.robustness.cases import PARAMETERS
from rcbf.robustness.effects import EFFECTS

# Two thresholds on the violation: any excursion at all (> 0; it also catches sub-microradian numerical
# excursions), and 1e-3 rad (0.057 deg, below one 4096-count encoder step of 1.5e-3 rad), the practical one.
STRICT_RAD = 0.0
PRACTICAL_RAD = 1e-3
THRESHOLDS = (STRICT_RAD, PRACTICAL_RAD)
CONTINUOUS = "max_violation_rad"
SAMPLED = "max_violation_sampled_rad"
# How an effect's value maps to its size: most grow with the value; these grow as the value falls (finer
# encoders, stiffer gears and higher voltage limits are closer to the ideal plant); the scales are two-sided.
SMALLER_IS_LARGER = frozenset({"encoder_cpr", "gear_stiffness_Nm_per_rad", "voltage_limit_V"})
TWO_SIDED = frozenset({"K_scale", "tau_scale"})
REQUIRED = ("case_id", "controller", "max_violation_rad", "rms_ess_deg")
# Columns added after the first results layout: how a file without them is read.
OPTIONAL = {
    "filter": "empty (the controller's own filter: cbf for the -cbf names, else none)",
    SAMPLED: "absent: this file's max_violation_rad is the older figure at the control instants, read as the "
             "sampled violation; the continuous-time one is unknown (n/a) and findings judge the sampled one",
    "rms_ess_window_s": "unknown",
    "diverged": "from stop_reason if present, else unknown (a diverged run cannot be told apart)",
    "steps_run": "unknown",
    "stop_reason": "empty (ran to the end)",
    **{name: "empty (the default)" for name in PARAMETERS},
}
PREDICTED = "predicted ‖(1 - L Ps~) Q‖inf"  # not "||": a pipe splits a markdown table cell
# Label order: the paper's controllers first, each unfiltered, with the CBF, with the sampled-data CBF.
BASE_ORDER = ("pd", "rc")
FILTER_ORDER = ("none", "cbf", "sampled-cbf")
# Short effect names for plot labels.
SHORT = {"inductance_H": "L", "coulomb_Nm": "coulomb", "backlash_rad": "backlash",
         "gear_stiffness_Nm_per_rad": "k_gear", "cogging_Nm": "cogging", "encoder_cpr": "enc",
         "voltage_limit_V": "Vlim", "delay_samples": "delay",
         "velocity": "vel", "noise_rad": "noise", "K_scale": "K", "tau_scale": "tau", "load": "load"}
MARKERS = "osD^v<>ph*"
KEY = "filled = continuous time, hollow = at the control instants, x = the run diverged"
SYMLOG_LINTHRESH = 1e-5  # rad: shows 0 (safe) beside violations of 1e-5 to 1e3 rad


# --------------------------------------------------------------------------------------------- reading


def _number(text: str | None) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _flag(text: str | None) -> bool | None:
    return {"True": True, "False": False, "true": True, "false": False, "1": True, "0": False}.get(text or "")


def _typed_effect(name: str, text: str | None) -> object:
    spec = EFFECTS[name]
    if text in ("", None):
        return spec.neutral
    if spec.kind is str:
        return text
    value = _number(text)
    return int(value) if spec.kind is int and math.isfinite(value) else value


def _parameter(text: str | None) -> float | None:
    """A parameter column's value: None when empty (the run's default)."""
    if text in ("", None):
        return None
    value = _number(text)
    return None if math.isnan(value) else value


def split_controller(controller: str, filter_name: str = "") -> tuple[str, str]:
    """The base controller and the filter of a row (``("rc", "cbf")`` for ``rc-cbf`` with no filter)."""
    if controller in CONTROLLER_ALIASES:
        base, implied = CONTROLLER_ALIASES[controller]
        return base, filter_name or implied
    return controller, filter_name or "none"


def controller_label(controller: str, filter_name: str = "") -> str:
    """The name of a row's controller and filter: ``rc-cbf``, ``rc``, ``rc+sampled-cbf``, ``ctl.py:X+cbf``.

    Parameters
    ----------
    controller : str
        The CSV's ``controller`` (a registered name, a ``-cbf`` shorthand or user code).
    filter_name : str
        The CSV's ``filter``: empty (the controller's own), ``none``, ``cbf``, ``sampled-cbf`` or user code.
    """
    base, flt = split_controller(controller, filter_name)
    if flt == "none":
        return base
    if flt == "cbf" and f"{base}-cbf" in CONTROLLER_ALIASES:
        return f"{base}-cbf"
    return f"{base}+{flt}"


def _typed_row(r: dict) -> dict:
    base, flt = split_controller(r["controller"], r.get("filter") or "")
    row = {"case_id": r["case_id"], "controller": r["controller"], "filter": r.get("filter") or "",
           "base": base, "filter_name": flt, "label": controller_label(r["controller"], r.get("filter") or ""),
           "remedy": r.get("remedy") or "none", "seed": r.get("seed") or "0", "error": r.get("error") or "",
           "stop_reason": r.get("stop_reason") or ""}
    for name in EFFECTS:
        row[name] = _typed_effect(name, r.get(name))
    for name in PARAMETERS:
        row[name] = _parameter(r.get(name))
    for key in (CONTINUOUS, SAMPLED, "rms_ess_deg", "rms_ess_window_s", "max_error_deg", "rc_growth", "steps_run"):
        row[key] = _number(r.get(key))
    row["rc_diverged"] = _flag(r.get("rc_diverged"))
    if row["rc_diverged"] is False and "rc_growth" in r and math.isnan(row["rc_growth"]):
        row["rc_diverged"] = None  # a run shorter than three periods: the growth test was not made
    stop = row["stop_reason"]
    diverged = _flag(r.get("diverged"))
    row["diverged"] = bool(diverged or stop == "diverged" or stop.startswith("unstable"))
    row["early"] = bool(stop) or row["diverged"]
    return row


def load_results(path: str | os.PathLike) -> tuple[list[dict], list[str]]:
    """Read a sweep results CSV into typed rows, and name the optional columns it lacks.

    Returns
    -------
    rows : list of dict
        One per CSV row: identification (``label`` the controller and filter), effects typed as in the
        registry, parameters (None: default), metrics as floats (NaN: empty), ``diverged`` and ``early``
        (stopped before the end).
    missing : list of str
        The columns of :data:`OPTIONAL` the file lacks (an older layout); they are read with its defaults.
        Without ``max_violation_sampled_rad``, the file's ``max_violation_rad`` becomes the sampled violation
        and the continuous one is NaN (see :func:`judged_metric`).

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
    rows = [_typed_row(r) for r in raw]
    if SAMPLED not in header:  # the older layout: its one violation was taken at the samples
        for row in rows:
            row[SAMPLED], row[CONTINUOUS] = row[CONTINUOUS], math.nan
    return rows, [c for c in OPTIONAL if c not in header]


def read_results(path: str | os.PathLike) -> list[dict]:
    """The typed rows of a sweep results CSV (see :func:`load_results`)."""
    return load_results(path)[0]


def active_effects(row: dict) -> list[str]:
    """The effects of a row that are not at their neutral value."""
    return [name for name, spec in EFFECTS.items() if row[name] != spec.neutral]


# --------------------------------------------------------------------------------------------- axes


@dataclass(frozen=True)
class Axis:
    """One swept quantity: an effect, or a parameter column that varies across rows.

    ``baseline`` is the value of the nominal rows (an effect's neutral value; for a parameter, None = the
    run's default, or the value most rows share when every row sets it). ``default`` is the value the run
    used where ``baseline`` is None (for plots and labels).
    """

    name: str
    kind: str  # "effect" or "parameter"
    unit: str
    baseline: object
    categorical: bool = False
    default: object = None

    def sort_key(self, value: object) -> tuple:
        """Order of the values in tables and plots (by size for effects)."""
        if self.kind == "effect":
            if self.categorical:
                return (0, 0.0)
            return (_side(self.name, value) == "above 1", effect_size(self.name, value))
        return (0, float(value))


def effect_axis(name: str) -> Axis:
    """The axis of one registered effect."""
    spec = EFFECTS[name]
    return Axis(name, "effect", spec.unit, spec.neutral, spec.kind is str, spec.neutral)


def parameter_default(name: str) -> object:
    """The value a run uses for parameter ``name`` when its column is empty (None if unknown)."""
    try:
        from rcbf.build import RunSpec

        spec = RunSpec()
    except Exception:  # the report does not need it: the default is then named "default"
        return None
    target = PARAMETERS[name][0]
    for group in (spec.gains, spec.cbf, spec.scenario):
        if hasattr(group, target):
            return getattr(group, target)
    return None


def _baseline(values: list[object], with_effects: list[object]) -> object:
    if None in values:
        return None
    pool = with_effects or values
    return max(dict.fromkeys(pool), key=pool.count)  # ties: the first one in the file


def parameter_axes(rows: list[dict]) -> list[Axis]:
    """The parameters swept in ``rows``: those whose column takes more than one value (empty counts as one).

    The baseline is the default (an empty column) where some rows leave it empty; else the value most rows
    with an active effect share (all rows when none has one).
    """
    axes = []
    for name, (_, unit) in PARAMETERS.items():
        values = [r[name] for r in rows]
        if len(set(values)) < 2:
            continue
        with_effects = [r[name] for r in rows if active_effects(r)]
        baseline = _baseline(values, with_effects)
        axes.append(Axis(name, "parameter", unit, baseline, False,
                         parameter_default(name) if baseline is None else baseline))
    return axes


def fixed_parameters(rows: list[dict]) -> dict[str, float]:
    """Parameters that every row sets to the same value (e.g. ``[sweep].params``)."""
    out = {}
    for name in PARAMETERS:
        values = {r[name] for r in rows}
        if len(values) == 1 and None not in values:
            out[name] = values.pop()
    return out


def off_baseline(row: dict, params: Iterable[Axis]) -> list[str]:
    """The effects and swept parameters of a row that are away from the nominal case."""
    return active_effects(row) + [a.name for a in params if row[a.name] != a.baseline]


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


def _max(values: Iterable[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return max(finite) if finite else math.nan


def _mean(values: Iterable[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


def judged_violation(row: dict, metric: str = CONTINUOUS) -> float:
    """The violation a finding or a count uses: ``inf`` for a diverged run (never safe), else the CSV's."""
    return math.inf if row["diverged"] else row[metric]


def judged_metric(rows: list[dict]) -> str:
    """The violation findings judge: the continuous-time one, or the sampled one where no row has it (an older
    file)."""
    known = any(math.isfinite(r[CONTINUOUS]) for r in rows)
    return CONTINUOUS if known or not any(math.isfinite(r[SAMPLED]) for r in rows) else SAMPLED


def _worst(rows: list[dict], metric: str = CONTINUOUS) -> float:
    return _max(judged_violation(r, metric) for r in rows)


@dataclass(frozen=True)
class Finding:
    """Where one controller first leaves the safe set as one effect grows.

    ``value`` is the effect value (in its unit) of the smallest size whose worst violation (``metric``: the
    continuous-time one unless said otherwise) exceeds ``threshold_rad``; None if no size tried does.
    ``side`` splits two-sided effects ("below 1", "above 1"). ``monotone`` says every larger size tried
    violates too; ``largest`` is the largest value tried. For categorical effects ``value`` is the
    comma-separated list of violating choices. A diverged run counts as violating; ``diverged`` lists the
    values at which one did and ``stopped_early`` those with a run whose numbers cover only the steps it ran.
    """

    effect: str
    controller: str
    remedy: str
    side: str
    threshold_rad: float
    value: object
    monotone: bool
    largest: object
    nominal_violates: bool | None  # None: no nominal row of this controller and remedy
    metric: str = CONTINUOUS
    diverged: tuple = field(default=())
    stopped_early: tuple = field(default=())


def split_rows(rows: list[dict], params: list[Axis] | None = None
               ) -> tuple[dict[str, list[dict]], list[dict], list[dict], list[dict]]:
    """Split rows into one-axis groups, nominal rows, multi-axis ("combined") rows and error rows.

    Parameters
    ----------
    rows : list of dict
        From :func:`read_results`.
    params : list of Axis, optional
        The swept parameters (default: :func:`parameter_axes` of ``rows``).

    Returns
    -------
    single : dict
        Axis name (an effect or a parameter) -> the rows where exactly that one is away from the nominal case.
    nominal, combined, errors : list of dict
    """
    params = parameter_axes(rows) if params is None else params
    single: dict[str, list[dict]] = {}
    nominal, combined, errors = [], [], []
    for row in rows:
        if row["error"]:
            errors.append(row)
            continue
        away = off_baseline(row, params)
        if not away:
            nominal.append(row)
        elif len(away) == 1:
            single.setdefault(away[0], []).append(row)
        else:
            combined.append(row)
    return single, nominal, combined, errors


def by_effect(rows: list[dict]) -> tuple[dict[str, list[dict]], list[dict], list[dict], list[dict]]:
    """:func:`split_rows` with the parameter axes found in ``rows``."""
    return split_rows(rows)


def _select(rows: list[dict], label: str, remedy: str) -> list[dict]:
    return [r for r in rows if r["label"] == label and r["remedy"] == remedy]


def _values_of(name: str, rows: list[dict], flag: str) -> tuple:
    return tuple(dict.fromkeys(r[name] for r in rows if r[flag]))


def _finding(name: str, label: str, remedy: str, side: str, thr: float, pts: list[tuple[object, float]],
             nominal_violates: bool | None, metric: str, flags: tuple[tuple, tuple]) -> Finding:
    """The finding of one effect, side and threshold from its (value, worst violation) points."""
    if EFFECTS[name].kind is str:
        bad = [str(v) for v, w in pts if w > thr]
        return Finding(name, label, remedy, side, thr, ", ".join(bad) or None, len(bad) == len(pts), None,
                       nominal_violates, metric, *flags)
    pts = sorted(pts, key=lambda p: effect_size(name, p[0]))
    first = next((i for i, (_, w) in enumerate(pts) if w > thr), None)
    return Finding(name, label, remedy, side, thr, None if first is None else pts[first][0],
                   first is not None and all(w > thr for _, w in pts[first:]), pts[-1][0], nominal_violates,
                   metric, *flags)


def _effect_findings(name: str, group: list[dict], nominal: list[dict], label: str, remedy: str,
                     metric: str) -> list[Finding]:
    values = list(dict.fromkeys(r[name] for r in group))
    nom = _worst(_select(nominal, label, remedy), metric)
    out = []
    for side in dict.fromkeys(_side(name, v) for v in values):
        sel = {v: _select([r for r in group if r[name] == v], label, remedy) for v in values if _side(name, v) == side}
        pts = [(v, w) for v, w in ((v, _worst(s, metric)) for v, s in sel.items()) if not math.isnan(w)]
        used = [r for v, _ in pts for r in sel[v]]
        flags = (_values_of(name, used, "diverged"), _values_of(name, [r for r in used if not r["diverged"]], "early"))
        out += [_finding(name, label, remedy, side, thr, pts, None if math.isnan(nom) else nom > thr, metric, flags)
                for thr in THRESHOLDS if pts]
    return out


def first_violations(rows: list[dict], controller: str = "rc-cbf", metric: str = CONTINUOUS) -> list[Finding]:
    """For each effect, side, remedy and threshold: the smallest size at which ``controller`` violates.

    Parameters
    ----------
    rows : list of dict
        From :func:`read_results`.
    controller : str
        A controller label (``rc-cbf``, ``rc+sampled-cbf``, ...; see :func:`controller_label`).
    metric : str
        ``max_violation_rad`` (continuous time, the default) or ``max_violation_sampled_rad``.

    Returns
    -------
    list of Finding
        In effect order, then remedy, side and threshold. The worst violation over the rows of one value
        (several seeds) counts; a diverged run counts as violating at every threshold. The nominal rows are
        the size-0 point of every effect. Sizes whose violation is unknown (an empty column) are left out.
    """
    single, nominal, _, _ = split_rows(rows)
    remedies = list(dict.fromkeys(r["remedy"] for r in rows if r["label"] == controller))
    return [f for name in EFFECTS if name in single for remedy in remedies
            for f in _effect_findings(name, single[name], nominal, controller, remedy, metric)]


# --------------------------------------------------------------------------------------------- formatting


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


def violation_cell(rows: list[dict]) -> str:
    """:func:`violation_pair`, with how the runs ended when not all complete (``diverged after 300 steps``)."""
    text = violation_pair(rows)
    flags = run_flags(rows)
    return f"{text} ({flags})" if flags else text


def rms_cell(rows: list[dict]) -> str:
    """The mean RMS-ESS (deg) of the rows that have one; ``-`` with the window when it was too short."""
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


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _table(headers: list[str], lines: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(map(_cell, headers)) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(map(_cell, line)) + " |" for line in lines]
    return out


def labels_of(rows: list[dict]) -> list[str]:
    """The controller labels present, the paper's first (pd, pd-cbf, pd+sampled-cbf, rc, ...)."""
    first: dict[str, tuple] = {}
    for i, r in enumerate(rows):
        b, f = r["base"], r["filter_name"]
        key = (BASE_ORDER.index(b) if b in BASE_ORDER else len(BASE_ORDER),
               FILTER_ORDER.index(f) if f in FILTER_ORDER else len(FILTER_ORDER), i)
        first.setdefault(r["label"], key)
    return sorted(first, key=first.get)


def _bases(rows: list[dict]) -> dict[str, str]:
    return {r["label"]: r["base"] for r in rows}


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


def axis_value(axis: Axis, row: dict) -> object:
    """A row's value on ``axis``."""
    return row[axis.name]


def _axis_values(axis: Axis, group: list[dict]) -> list[object]:
    values = list(dict.fromkeys(axis_value(axis, r) for r in group))
    return values if axis.categorical else sorted(values, key=axis.sort_key)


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
        bound = "down to" if f.effect in SMALLER_IS_LARGER else "up to"
        text = f"none {bound} {format_value(f.effect, f.largest)} (largest size tried)"
    else:
        text = format_value(f.effect, f.value)
        if f.effect in SMALLER_IS_LARGER:
            text = f"{text} and below"
        text = text if f.monotone else f"{text} (not at every larger size)"
    notes = []
    if f.diverged:
        notes.append("diverged at " + ", ".join(format_value(f.effect, v) for v in f.diverged))
    if f.stopped_early:
        notes.append("stopped early at " + ", ".join(format_value(f.effect, v) for v in f.stopped_early)
                     + ": numbers over the steps run")
    return text + (f" [{'; '.join(notes)}]" if notes else "")


def short_effects(row: dict, params: Iterable[Axis] = ()) -> str:
    """A short text of a row's effects and swept parameters, for plot labels (``enc 4096, delay 1``)."""
    parts = []
    for name in off_baseline(row, params):
        v = row[name]
        if isinstance(v, str):
            text = v
        elif name in EFFECTS and EFFECTS[name].unit == "rad":
            text = f"{math.degrees(v):.2g}deg"
        else:
            text = str(v) if isinstance(v, int) else f"{v:.3g}"
        parts.append(f"{SHORT.get(name, name)} {text}")
    return ", ".join(parts)


def _long_effects(row: dict, params: Iterable[Axis] = ()) -> str:
    return "; ".join(f"{n}={format_value(n, row[n])}" for n in off_baseline(row, params)) or "nominal"


# --------------------------------------------------------------------------------------------- plots


def _figure(width: float, height: float, ncols: int = 1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)  # headless: no pyplot, no GUI backend, no global state
    axes = fig.subplots(1, ncols, sharex=ncols > 1)
    return fig, axes


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Write ``fig`` as a PNG."""
    fig.savefig(path, dpi=110)
    return Path(path)


def _style(i: int) -> dict:
    return {"color": f"C{i % 10}", "marker": MARKERS[i % len(MARKERS)], "markersize": max(3.0, 9.0 - 1.3 * i)}


def _violation_points(ax, xs: list[float], cont: list[float], sampled: list[float], diverged: list[bool],
                      style: dict, label: str, horizontal: bool = False) -> None:
    """Markers only (no line: a line across a symlog gap would invent values): filled continuous-time,
    hollow sampled, a black x over a diverged run. ``horizontal``: the violations are the x coordinates."""

    def plot(pos, values, **kw):
        ax.plot(*((values, pos) if horizontal else (pos, values)), linestyle="none", clip_on=False, **kw)

    plot(xs, cont, label=f"{label} (continuous)", **style)
    plot(xs, sampled, markerfacecolor="none", label=f"{label} (sampled)",
         **{**style, "markersize": style["markersize"] + 2})
    bad = [(x, v) for x, v, d in zip(xs, cont, diverged, strict=True) if d and math.isfinite(v)]
    if bad:
        pos, values = zip(*bad, strict=True)
        plot(pos, values, marker="x", color="k", markersize=7, gid="diverged")


def _violation_axis(ax, horizontal: bool = False) -> None:
    """Symlog scale from 0 (safe) to above the largest violation, the practical threshold, the label."""
    data = [v for line in ax.get_lines() for v in (line.get_xdata() if horizontal else line.get_ydata())]
    finite = [float(v) for v in data if math.isfinite(float(v))]
    top = max([10 * PRACTICAL_RAD] + [3 * v for v in finite])
    line = ax.axvline if horizontal else ax.axhline
    line(PRACTICAL_RAD, color="k", lw=0.8, ls=":", label=f"{PRACTICAL_RAD:g} rad", gid="threshold")
    set_scale, set_lim = (ax.set_xscale, ax.set_xlim) if horizontal else (ax.set_yscale, ax.set_ylim)
    set_scale("symlog", linthresh=SYMLOG_LINTHRESH)
    set_lim(0.0, top)
    (ax.set_xlabel if horizontal else ax.set_ylabel)("max violation of |theta| <= theta_max, rad")


def _legend(fig, ax) -> None:
    """One legend beside the plot (not over its points), of the labelled lines."""
    handles = [h for h in ax.get_lines() if not h.get_label().startswith("_")]
    fig.legend(handles=handles, loc="outside right upper", fontsize=7)


def _plot_x(axis: Axis, values: list[object]) -> tuple[list[object], list[float], bool]:
    """The values plotted (the nominal one where it has a place on the axis), their x, and whether x is log."""
    if axis.categorical:
        values = [axis.baseline] + values
        return values, list(range(len(values))), False
    nominal_x = axis.default if axis.kind == "parameter" else axis.baseline
    place = nominal_x is not None and math.isfinite(float(nominal_x)) and axis.name not in SMALLER_IS_LARGER
    values = ([axis.baseline] if place else []) + values
    xs = [float(nominal_x) if v == axis.baseline and place else float(v) for v in values]
    order = sorted(range(len(xs)), key=xs.__getitem__)
    values, xs = [values[i] for i in order], [xs[i] for i in order]
    positive = [x for x in xs if x > 0]
    log = axis.name in ("encoder_cpr", "gear_stiffness_Nm_per_rad") or (
        axis.kind == "parameter" and len(positive) == len(xs) and max(xs) / min(xs) >= 20)
    return values, xs, log


def axis_figure(axis: Axis, group: list[dict], nominal: list[dict], labels: list[str], remedies: list[str]):
    """The figure of one axis: violations (symlog, markers only) and RMS-ESS (log) against the axis' values.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes: violation (continuous filled, sampled hollow, a black x on a diverged run) and RMS-ESS
        (thin lines only between neighbouring sizes that both have a value).
    """
    values, xs, log = _plot_x(axis, _axis_values(axis, group))
    fig, axes = _figure(11, 4, 2)
    any_rms = False
    for i, (c, remedy) in enumerate((c, m) for c in labels for m in remedies):
        style = _style(i)
        sels = [_select(nominal if v == axis.baseline else [r for r in group if axis_value(axis, r) == v], c, remedy)
                for v in values]
        name = c if len(remedies) == 1 else f"{c} / {remedy}"
        _violation_points(axes[0], xs, [_max(r[CONTINUOUS] for r in s) for s in sels],
                          [_max(r[SAMPLED] for r in s) for s in sels], [any(r["diverged"] for r in s) for s in sels],
                          style, name)
        rms = [_mean(r["rms_ess_deg"] for r in s) for s in sels]
        rms = [v if v > 0 else math.nan for v in rms]  # NaN breaks the line: no segment across a missing size
        any_rms = any_rms or any(math.isfinite(v) for v in rms)
        axes[1].plot(xs, rms, lw=0.6, alpha=0.6, label=name, **style)
    _violation_axis(axes[0])
    finite_rms = [v for line in axes[1].get_lines() for v in line.get_ydata() if math.isfinite(v)]
    if not any_rms:  # every run may have diverged or not settled: RMS-ESS undefined
        axes[1].text(0.5, 0.5, "no run settled (RMS-ESS undefined)", transform=axes[1].transAxes, ha="center")
    elif max(finite_rms) >= 10 * min(finite_rms):  # a log axis only across a decade
        axes[1].set_yscale("log")
    axes[1].set_ylabel("RMS steady-state error, deg")
    _axis_labels(axis, axes, values, xs, log)
    _legend(fig, axes[0])
    fig.suptitle(f"{axis.name}: one {axis.kind} at a time")
    fig.supxlabel(f"violation: {KEY}; markers only (no line between sizes)", fontsize=8)
    return fig


def _axis_labels(axis: Axis, axes, values: list[object], xs: list[float], log: bool) -> None:
    from matplotlib.ticker import MaxNLocator

    xlabel = axis.name if axis.unit == "-" else f"{axis.name} ({axis.unit})"
    if axis.baseline not in values:
        xlabel += f"; nominal = {format_value(axis.name, axis.baseline)}"
    elif axis.kind == "parameter" and axis.baseline is None:
        xlabel += f"; nominal = {_parameter_nominal(axis)}"
    for ax in axes:
        ax.set_xlabel(xlabel)
        ax.grid(True, alpha=0.3)
        if axis.categorical:
            ax.set_xticks(xs, [str(v) for v in values])
        elif log:
            ax.set_xscale("log")
        elif all(float(x).is_integer() for x in xs):
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def combined_cases(combined: list[dict], params: Iterable[Axis] = ()) -> list[tuple[str, list[dict]]]:
    """The combined cases, one per effect (and parameter) set and remedy, with the rows of every label.

    Ordered by the number of effects, then by their text (a realistic loop before the random mixtures).
    """
    params = list(params)
    cases: dict[tuple, list[dict]] = {}
    for r in combined:
        key = (tuple((n, r[n]) for n in off_baseline(r, params)), r["remedy"])
        cases.setdefault(key, []).append(r)
    ordered = sorted(cases.items(), key=lambda kv: (len(kv[0][0]), short_effects(kv[1][0], params), kv[0][1]))
    return [(short_effects(rows[0], params), rows) for _, rows in ordered]


def combined_figure(cases: list[tuple[str, list[dict]]], labels: list[str], multi_remedy: bool = False):
    """A dot plot of the combined cases: a line per case (``#n`` as in the table), a dot per label.

    Returns
    -------
    matplotlib.figure.Figure
        Violation on a symlog x axis: continuous filled, sampled hollow, a black x on a diverged run.
    """
    fig, ax = _figure(11, max(3.0, 0.3 * len(cases) + 1.6))
    width = 0.8 / max(1, len(labels))
    for j, c in enumerate(labels):
        ys, cont, sampled, div = [], [], [], []
        for i, (_, rows) in enumerate(cases):
            sel = [r for r in rows if r["label"] == c]
            if not sel:
                continue
            ys.append(i + (j - (len(labels) - 1) / 2) * width)
            cont.append(_max(r[CONTINUOUS] for r in sel))
            sampled.append(_max(r[SAMPLED] for r in sel))
            div.append(any(r["diverged"] for r in sel))
        _violation_points(ax, ys, cont, sampled, div, _style(j), c, horizontal=True)
    _violation_axis(ax, horizontal=True)
    names = [f"#{i + 1} {text}" + (f" [{rows[0]['remedy']}]" if multi_remedy else "")
             for i, (text, rows) in enumerate(cases)]
    ax.set_yticks(range(len(cases)), names, fontsize=7)
    ax.set_ylim(len(cases) - 0.5, -0.5)
    ax.grid(True, axis="x", alpha=0.3)
    _legend(fig, ax)
    fig.suptitle("Combined effects: one line per case")
    fig.supxlabel(KEY, fontsize=8)
    return fig


# --------------------------------------------------------------------------------------------- report sections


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
          "growth from the second to the last period) `-`: not measured (a run shorter than three periods).", ""]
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


# --------------------------------------------------------------------------------------------- report


def make_report(csv_path: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """Write ``report.md`` and its PNGs into ``out_dir``; return the path of ``report.md``.

    The PNGs: one per effect (``NAME.png``), one per swept parameter (``param-NAME.png``) and, when there
    are combined cases, ``combined.png``.

    Parameters
    ----------
    csv_path : str or PathLike
        Results of ``rcbf sweep``.
    out_dir : str or PathLike
        Folder for the report (created if missing).
    """
    rows, missing = load_results(csv_path)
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
    path.write_text("\n".join(md))
    return path

