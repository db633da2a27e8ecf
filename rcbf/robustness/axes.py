"""The swept quantities of a results table: effect and parameter axes, effect sizes, rows split by axis."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from rcbf.parts.effects import EFFECTS
from rcbf.robustness.cases import PARAMETERS
from rcbf.robustness.results import active_effects


def smaller_is_larger(name: str) -> bool:
    """Whether the effect grows as its value falls (finer encoders, stiffer gears: its record's ``grows``)."""
    return name in EFFECTS and EFFECTS[name].grows == "down"


def two_sided(name: str) -> bool:
    """Whether the effect is a scale factor around 1 (its record's ``grows``)."""
    return name in EFFECTS and EFFECTS[name].grows == "both"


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
        from rcbf.builder import RunSpec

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


def effect_size(name: str, value: object) -> float | None:
    """How far ``value`` is from the ideal plant, on a scale growing with the effect (None: categorical)."""
    if EFFECTS[name].kind is str:
        return None
    v = float(value)
    if two_sided(name):
        return abs(math.log(v))
    if smaller_is_larger(name):
        return 0.0 if v == EFFECTS[name].neutral else 1.0 / v
    return v


def _side(name: str, value: object) -> str:
    if two_sided(name) and float(value) != EFFECTS[name].neutral:
        return "below 1" if float(value) < 1.0 else "above 1"
    return ""


def split_rows(rows: list[dict], params: list[Axis] | None = None
               ) -> tuple[dict[str, list[dict]], list[dict], list[dict], list[dict]]:
    """Split rows into one-axis groups, nominal rows, multi-axis ("combined") rows and error rows.

    Parameters
    ----------
    rows : list of dict
        From :func:`~rcbf.robustness.results.read_results`.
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


def axis_value(axis: Axis, row: dict) -> object:
    """A row's value on ``axis``."""
    return row[axis.name]


def _axis_values(axis: Axis, group: list[dict]) -> list[object]:
    values = list(dict.fromkeys(axis_value(axis, r) for r in group))
    return values if axis.categorical else sorted(values, key=axis.sort_key)
