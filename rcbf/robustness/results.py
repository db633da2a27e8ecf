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
import io
import math
import os
from dataclasses import dataclass

from rcbf.core.config import ConfigError
from rcbf.core.controllers import CONTROLLER_ALIASES
from rcbf.parts.effects import EFFECTS
from rcbf.robustness.cases import PARAMETERS, ROW_METRICS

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
# The numerics of a MuJoCo row (rcbf.robustness.ensemble.NUMERICS_COLUMNS without the flag ``converged``); NaN
# where the file or the row has none (the linear backend, no half-step check, a smooth case: no ensemble).
NUMERICS = ("physics_dt_s", "numerical_spread", "spread_tolerance", "ensemble_members", "ensemble_outside",
            *(f"{m}_{s}" for m in ("max_violation_rad", "rms_ess_deg") for s in ("median", "min", "max")))
# Columns that hold a number or nothing (NaN and inf are numbers); any other text there is refused, naming it.
NUMERIC = (*ROW_METRICS, "rc_growth", "steps_run", "n_planned", "seed", *NUMERICS,
           *(name for name, spec in EFFECTS.items() if spec.kind is not str), *PARAMETERS)
FLAGS = ("rc_diverged", "diverged", "converged")  # True, False (any case), 1, 0 or nothing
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


def _short(name: str) -> str:
    """User code by its file's name and the object (``ctl.py:X``), not the absolute path the CSV keeps."""
    where, sep, obj = name.rpartition(":")
    if not sep or not where.endswith(".py"):
        return name
    return f"{where.replace(chr(92), '/').rsplit('/', 1)[-1]}:{obj}"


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
    base, flt = _short(base), _short(flt)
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
    for key in NUMERICS:  # the physics step, its half-step spread and, for a case run as an ensemble, its summary
        row[key] = _number(r.get(key))
    row["converged"] = _flag(r.get("converged"))
    row["rc_diverged"] = _flag(r.get("rc_diverged"))
    if row["rc_diverged"] is False and "rc_growth" in r and math.isnan(row["rc_growth"]):
        row["rc_diverged"] = None  # a run shorter than three periods: the growth test was not made
    stop = row["stop_reason"]
    diverged = _flag(r.get("diverged"))
    row["diverged"] = bool(diverged or stop == "diverged" or stop.startswith(("unstable", "non-finite")))
    row["early"] = bool(stop) or row["diverged"]
    return row


@dataclass(frozen=True)
class ResultsRead:
    """A results CSV as read: typed rows, the optional columns it lacks, and a truncated last line if it had one.

    Attributes
    ----------
    rows, missing : see :func:`load_results`.
    truncated : the text of a last line without its line end (a sweep killed while writing it), dropped;
        ``None`` when the file ends with a complete line. Every row a sweep writes ends with a line end.
    """

    rows: list[dict]
    missing: list[str]
    truncated: str | None


def _refuse(path, message: str) -> ConfigError:
    return ConfigError(f"report FILE {path}: {message}")


def _check_cells(path, header: list[str], raw: list[list[str]], first_line: list[int]) -> None:
    """Refuse a row of the wrong length, or text in a numeric or a flag column, naming its line and column."""
    numeric = [(i, c) for i, c in enumerate(header) if c in NUMERIC]
    flags = [(i, c) for i, c in enumerate(header) if c in FLAGS]
    for n, (cells, line) in enumerate(zip(raw, first_line, strict=True), start=1):
        where = f"row {n} (line {line}" + (f", case {cells[0]})" if cells and cells[0] else ")")
        if len(cells) != len(header):
            raise _refuse(path, f"{where} has {len(cells)} cells, the header {len(header)}; not a results "
                          "file as a sweep writes it")
        for i, col in numeric:
            text = cells[i]
            if text:
                try:
                    float(text)
                except ValueError:
                    raise _refuse(path, f"{where}, column {col}: {text[:40]!r} is not a number (a results "
                                  "file holds a number there, or nothing)") from None
        for i, col in flags:
            if cells[i] and _flag(cells[i]) is None:
                raise _refuse(path, f"{where}, column {col}: {cells[i][:40]!r} is not True or False")


def read_results_file(path: str | os.PathLike) -> ResultsRead:
    """Read and check a sweep results CSV (see :func:`load_results`); a truncated last line is dropped.

    Raises
    ------
    ConfigError
        One line naming the file: it cannot be read, is not UTF-8 text, holds a NUL byte, lacks the columns
        of a results file, or has a row of the wrong length or a non-number in a numeric column (named by its
        row, line and column).
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as ex:
        raise _refuse(path, f"cannot read ({ex.strerror})") from None
    if b"\0" in data:
        line = data.count(b"\n", 0, data.index(b"\0")) + 1
        raise _refuse(path, f"not a results CSV (a NUL byte on line {line}; a results file is text)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as ex:
        raise _refuse(path, f"not a results CSV (not UTF-8 text: byte {ex.start})") from None
    truncated = None
    end = text.rfind("\n") + 1
    if end and end < len(text):  # a last line without its line end: the sweep was stopped while writing it
        truncated, text = text[end:], text[:end]
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, [])
        raw, first_line = [], []
        while True:
            line = reader.line_num + 1
            cells = next(reader, None)
            if cells is None:
                break
            if cells:
                raw.append(cells)
                first_line.append(line)
    except csv.Error as ex:
        raise _refuse(path, f"not a results CSV (line {reader.line_num}: {ex})") from None
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise _refuse(path, f"not a sweep results file (missing columns {', '.join(missing)})")
    _check_cells(path, header, raw, first_line)
    rows = [_typed_row(dict(zip(header, cells, strict=True))) for cells in raw]
    if SAMPLED not in header:  # the older layout: its one violation was taken at the samples
        for row in rows:
            row[SAMPLED], row[CONTINUOUS] = row[CONTINUOUS], math.nan
    return ResultsRead(rows, [c for c in OPTIONAL if c not in header], truncated)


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

    A truncated last line is dropped (:func:`read_results_file` says whether there was one).

    Raises
    ------
    ConfigError
        When the file cannot be read, lacks the columns of a results file or holds a cell that is not of its
        column's kind (see :func:`read_results_file`).
    """
    read = read_results_file(path)
    return read.rows, read.missing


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
