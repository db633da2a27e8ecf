"""Where a controller first leaves the safe set as one effect grows: the thresholds, judged violations, findings."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from rcbf.parts.effects import EFFECTS
from rcbf.robustness.axes import _side, effect_size, split_rows
from rcbf.robustness.results import CONTINUOUS, SAMPLED, _select

# Two thresholds on the violation: any excursion at all (> 0; it also catches sub-microradian numerical
# excursions), and 1e-3 rad (0.057 deg, below one 4096-count encoder step of 1.5e-3 rad), the practical one.
STRICT_RAD = 0.0
PRACTICAL_RAD = 1e-3
THRESHOLDS = (STRICT_RAD, PRACTICAL_RAD)


def _max(values: Iterable[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return max(finite) if finite else math.nan


def is_ensemble(row: dict) -> bool:
    """Whether the row's case ran as an ensemble (non-smooth or not converged; :mod:`rcbf.robustness.ensemble`)."""
    n = row.get("ensemble_members", math.nan)
    return isinstance(n, float | int) and math.isfinite(n) and n > 0


def judged_violation(row: dict, metric: str = CONTINUOUS) -> float:
    """The violation a finding or a count uses: ``inf`` for a diverged run (never safe); for a case run as an
    ensemble, the continuous violation of its worst member (one member is one draw, and safety is a worst case);
    else the CSV's."""
    if row["diverged"]:
        return math.inf
    if metric == CONTINUOUS and is_ensemble(row):
        return _max((row[metric], row.get("max_violation_rad_max", math.nan)))
    return row[metric]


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
        From :func:`~rcbf.robustness.results.read_results`.
    controller : str
        A controller label (``rc-cbf``, ``rc+sampled-cbf``, ...; see :func:`~rcbf.robustness.results.controller_label`).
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
