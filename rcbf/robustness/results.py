"""A sweep's results CSV read into typed rows: controller labels, effects and parameters typed, older layouts.

A row's controller is the pair (``controller``, ``filter``) of the CSV, named by a label as the paper names
it where it can: ``rc-cbf`` for (rc-cbf, "") and (rc, cbf), ``rc`` for (rc, "") and (rc, none), and
``controller+filter`` otherwise (``rc+sampled-cbf``). Every table and finding is by label.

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

from rcbf.core.config import ConfigError
from rcbf.core.controllers import CONTROLLER_ALIASES
from rcbf.robustness.cases import PARAMETERS
from rcbf.robustness.effects import EFFECTS

CONTINUOUS = "max_violation_rad"
SAMPLED = "max_violation_sampled_rad"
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
# Label order: the paper's controllers first, each unfiltered, with the CBF, with the sampled-data CBF.
BASE_ORDER = ("pd", "rc")
FILTER_ORDER = ("none", "cbf", "sampled-cbf")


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
        and the continuous one is NaN (see :func:`~rcbf.robustness.findings.judged_metric`).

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


def _select(rows: list[dict], label: str, remedy: str) -> list[dict]:
    return [r for r in rows if r["label"] == label and r["remedy"] == remedy]
