"""The report's figures, drawn headless with matplotlib: violations and RMS-ESS per axis, the combined cases."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

from rcbf.parts.effects import EFFECTS
from rcbf.robustness.axes import Axis, _axis_values, axis_value, off_baseline, smaller_is_larger
from rcbf.robustness.findings import PRACTICAL_RAD, _max, is_ensemble
from rcbf.robustness.results import CONTINUOUS, SAMPLED, _select
from rcbf.robustness.tables import _parameter_nominal, format_value

MARKERS = "osD^v<>ph*"
KEY = "filled = continuous time, hollow = at the control instants, x = the run diverged"
SYMLOG_LINTHRESH = 1e-5  # rad: shows 0 (safe) beside violations of 1e-5 to 1e3 rad


def _mean(values: Iterable[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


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
        label = EFFECTS[name].label if name in EFFECTS and EFFECTS[name].label else name
        parts.append(f"{label} {text}")
    return ", ".join(parts)


def _figure(width: float, height: float, ncols: int = 1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)  # headless: no pyplot, no GUI backend, no global state
    axes = fig.subplots(1, ncols, sharex=ncols > 1)
    return fig, axes


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Write ``fig`` as a PNG, whole or not at all (a temporary name renamed onto ``path``).

    Raises
    ------
    OSError
        When it cannot be written; its ``filename`` is ``path``.
    """
    from rcbf.views.files import atomic_path

    try:
        with atomic_path(path, suffix=".png.part") as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    except OSError as ex:
        raise OSError(ex.errno, ex.strerror or str(ex), str(path)) from None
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


def _ensemble_ranges(ax, xs: list[float], sels: list[list[dict]], color: str) -> None:
    """A vertical bar from the smallest to the largest member's continuous violation where a size ran as an
    ensemble (the marker is its member 0, one draw)."""
    for x, sel in zip(xs, sels, strict=True):
        ens = [r for r in sel if is_ensemble(r)]
        lo = _max(-r.get("max_violation_rad_min", math.nan) for r in ens)
        hi = _max(r.get("max_violation_rad_max", math.nan) for r in ens)
        if ens and math.isfinite(lo) and math.isfinite(hi):
            ax.vlines(x, -lo, hi, colors=color, lw=2.5, alpha=0.35, gid="ensemble")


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
    place = nominal_x is not None and math.isfinite(float(nominal_x)) and not smaller_is_larger(axis.name)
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
        _ensemble_ranges(axes[0], xs, sels, style["color"])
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
