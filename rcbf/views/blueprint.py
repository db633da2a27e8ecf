"""The default Rerun blueprint of a recording: the servo in 3D beside each run's plots, legends beside the data."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import rerun.blueprint as rrb

from rcbf.core.trajectory import Trajectory
from rcbf.views.series import (
    DERIVED,
    LIMITS,
    LIMITS_LEGEND,
    PERIOD_SERIES,
    SERIES,
    USER_ROOT,
    _label,
    _legend,
    _norm_prefix,
    user_signals,
)

# Legend placement: every time-series view puts its legend in this corner of a margin to the right of the data
# (the time axis runs past the run's end), so no legend covers a curve.
LEGEND_CORNER = rrb.components.Corner2D.RightTop
# The legend's width in logical pixels is about this per character plus a fixed part (marker, padding), measured
# on the viewer's screenshots; the plots are taken to be this wide (a 1600-point window with the servo beside).
_LEGEND_PX_PER_CHAR, _LEGEND_PX_FIXED, _PLOT_WIDTH_PX = 6.0, 40.0, 900.0
# The zoomed error view spans +-this factor times max |e| over the run's second half (its steady state), or
# +-ERROR_ZOOM_DEFAULT_RAD before any run is known.
ERROR_ZOOM_FACTOR = 1.25
ERROR_ZOOM_DEFAULT_RAD = 0.02

# Legend and unit of every built-in series, by entity path below the prefix.
_LEGENDS: dict[str, tuple[str, str]] = {
    **{sub: (legend, unit) for sub, _, legend, unit in SERIES + DERIVED + PERIOD_SERIES},
    **{sub: LIMITS_LEGEND for sub, _, _ in LIMITS},
}


@dataclass(frozen=True)
class RunExtent:
    """What the layout takes from one recorded run (:meth:`of`).

    Attributes
    ----------
    label : the run's name in the legends.
    t0, t1 : its first and last instants in s.
    e_steady : max |e| over the run's second half in rad (its steady state); 0 when unknown.
    signals : legends of its controller signals (``/user``).
    """

    label: str
    t0: float
    t1: float
    e_steady: float = 0.0
    signals: tuple[str, ...] = field(default_factory=tuple)

    @classmethod
    def of(cls, traj: Trajectory, prefix: str) -> RunExtent | None:
        """The extent of ``traj`` recorded under ``prefix``; None for a run without steps."""
        n = traj.n_steps
        if n == 0:
            return None
        label = _label(_norm_prefix(prefix), traj)
        tail = np.abs(np.asarray(traj.e, dtype=float)[n // 2 :])
        tail = tail[np.isfinite(tail)]
        t = np.asarray(traj.t, dtype=float)
        return cls(label, float(t[0]), float(t[-1]), float(tail.max()) if tail.size else 0.0,
                   tuple(_legend(label, name, "") for name in user_signals(traj)))


def _margin_s(span: float, names: Sequence[str]) -> float:
    """Seconds of time axis after a run's end that hold a legend of ``names`` (the plot assumed 900 px wide)."""
    chars = max((len(name) for name in names), default=0)
    share = min(0.6, (_LEGEND_PX_FIXED + _LEGEND_PX_PER_CHAR * chars) / _PLOT_WIDTH_PX)
    return span * share / (1.0 - share)


def _time_axis(t0: float, t1: float, margin: float) -> rrb.TimeAxis:
    """The run's time span, and ``margin`` seconds after it for the legend."""
    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=t0),
            end=rrb.TimeRangeBoundary.absolute(seconds=t1 + max(margin, 1e-9)),
        )
    )


def _zoom(e_steady: float) -> tuple[float, float]:
    z = ERROR_ZOOM_FACTOR * e_steady if e_steady > 0 and math.isfinite(e_steady) else ERROR_ZOOM_DEFAULT_RAD
    return (-z, z)


class _Column:
    """Time-series views of one tab: every legend beside its data, on one time axis wide enough for the widest."""

    def __init__(self, t0: float | None, t1: float | None) -> None:
        self.t0, self.t1 = t0, t1
        self.views: list[tuple[str, list[str], list[str], dict]] = []  # (title, entities, legends, options)

    def view(self, title: str, entities: list[str], legends: list[str], **options) -> int:
        self.views.append((title, entities, legends, options))
        return len(self.views) - 1

    def build(self, aligned: Sequence[int]) -> list[rrb.TimeSeriesView]:
        """The views; those in ``aligned`` share one time axis, the others get at least that margin."""
        known = self.t0 is not None and self.t1 is not None
        span = (self.t1 - self.t0) if known else 0.0
        shared = max((_margin_s(span, self.views[i][2]) for i in aligned), default=0.0)
        out = []
        for i, (title, entities, legends, options) in enumerate(self.views):
            axis_x = None
            if known:
                margin = shared if i in aligned else max(shared, _margin_s(span, legends))
                axis_x = _time_axis(self.t0, self.t1, margin)
            out.append(
                rrb.TimeSeriesView(
                    name=title,
                    contents=entities,
                    plot_legend=rrb.PlotLegend(corner=LEGEND_CORNER, visible=True),
                    axis_x=axis_x,
                    **options,
                )
            )
        return out


def _names(label: str, subs: Sequence[str]) -> list[str]:
    return [_legend(label, *_LEGENDS[sub]) for sub in subs]


# The detail views, a row of tabs: (title, entities below a run's prefix). The signals view is added per run.
_DETAILS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Tracking error e = r − y, full range [rad]", ("/signals/error",)),
    ("Safety between samples: violation max(|θ(t)| − θmax, 0) over each hold [rad]", ("/cbf/violation",)),
    ("Barrier values h (safe while ≥ 0) [rad]", ("/cbf/h_upper", "/cbf/h_lower")),
    (
        "RC learning, period by period: max |e|, max |u_rc|, max violation [rad]",
        ("/periods/max_abs_error", "/periods/max_abs_u_rc", "/periods/max_violation"),
    ),
    ("Where the CBF changed the command: u − u_nom [V]", ("/cbf/correction",)),
    (
        "Safety filter: active bounds, QP status (0 solved, 1 fallback, 2 infeasible, −1 no filter)",
        ("/cbf/active_upper", "/cbf/active_lower", "/cbf/qp_status", "/cbf/qp_infeasible"),
    ),
    ("QP solve time [s]", ("/cbf/qp_time_s",)),
    ("Disturbance d [V] and RC correction u_rc [rad]", ("/signals/disturbance", "/signals/u_rc")),
)


def _details(col: _Column, ps: Sequence[str], labels: Mapping[str, str], signals: Sequence[str]) -> list[int]:
    """The detail views of the runs ``ps`` (overlaid when several) in ``col``; their indices."""
    out = [
        col.view(title, [f"{p}{s}" for p in ps for s in subs], [n for p in ps for n in _names(labels[p], subs)])
        for title, subs in _DETAILS
    ]
    where = ", ".join(f"{p}{USER_ROOT}" for p in ps)
    out.append(col.view(f"Controller signals ({where})", [f"{p}{USER_ROOT}/**" for p in ps], list(signals)))
    return out


def _main_views(col: _Column, p: str, label: str, e_steady: float) -> list[int]:
    """One run's angle (with the hold extremes and the limits), zoomed error and voltages in ``col``."""

    def view(title: str, subs: Sequence[str], **options) -> int:
        return col.view(title, [f"{p}{s}" for s in subs], _names(label, subs), **options)

    return [
        view(
            "Angle: reference r, output y, true θ and its min/max over each hold, limits ±θmax [rad]",
            ["/signals/theta_hold_min", "/signals/theta_hold_max", "/cbf/limit_upper", "/cbf/limit_lower",
             "/signals/theta", "/signals/reference", "/signals/output"],
        ),
        view(
            "Tracking error e = r − y, zoomed on the steady state (±1.25 max |e| of the second half) [rad]",
            ["/signals/error"],
            axis_y=rrb.ScalarAxis(range=_zoom(e_steady)),
        ),
        view(
            "Voltages: nominal u_nom, applied u, CBF bounds [V]",
            ["/signals/u_nom", "/signals/u", "/cbf/u_lower", "/cbf/u_upper"],
        ),
    ]


def _run_plots(p: str, ext: RunExtent | None, details: bool) -> rrb.Vertical:
    """One run's plots: angle, zoomed error, voltages and, with ``details``, a row of detail tabs."""
    label = ext.label if ext else (p.strip("/") or "run")
    col = _Column(ext.t0 if ext else None, ext.t1 if ext else None)
    main = _main_views(col, p, label, ext.e_steady if ext else 0.0)
    more = _details(col, [p], {p: label}, ext.signals if ext else ()) if details else []
    views = col.build(aligned=main)
    rows = [views[i] for i in main] + ([rrb.Tabs(*(views[i] for i in more))] if more else [])
    return rrb.Vertical(*rows)


def _all_runs(ps: Sequence[str], extents: Mapping[str, RunExtent | None]) -> rrb.Vertical:
    """Every run in one view per quantity: outputs, zoomed errors, and the detail views overlaid.

    The output, error, violation and max |e| per period have one colour per run (:data:`~rcbf.views.series.RUN_COLORS`);
    the other detail series keep Rerun's own colours, one per entity.
    """
    known = [e for e in extents.values() if e is not None]
    col = _Column(min((e.t0 for e in known), default=None), max((e.t1 for e in known), default=None))
    labels = {p: (extents[p].label if extents.get(p) else (p.strip("/") or "run")) for p in ps}
    e_steady = max((e.e_steady for e in known), default=0.0)

    def view(title: str, sub: str, **options) -> int:
        return col.view(title, [f"{p}{sub}" for p in ps], [_legend(labels[p], *_LEGENDS[sub]) for p in ps],
                        **options)

    main = [
        view("Output y of every run [rad]", "/signals/output"),
        view(
            "Tracking error e of every run, zoomed on the steady state [rad]",
            "/signals/error",
            axis_y=rrb.ScalarAxis(range=_zoom(e_steady)),
        ),
    ]
    more = _details(col, ps, labels, [s for e in known for s in e.signals])
    views = col.build(aligned=main)
    return rrb.Vertical(*(views[i] for i in main), rrb.Tabs(*(views[i] for i in more)), name="All runs")


def default_blueprint(
    prefixes: Sequence[str],
    eye: rrb.EyeControls3D | None = None,
    runs: Mapping[str, Trajectory] | None = None,
) -> rrb.Blueprint:
    """Layout: the servo in 3D beside the angle, the zoomed error, the voltages and a row of detail tabs.

    One run fills the window. Several runs get one tab each (the servo, angle, zoomed error and voltages of that
    run alone, so that the legends stay short) and a last tab, "All runs", that overlays every run's output and
    zoomed error above the detail tabs (barrier values, violation, period by period, the filter, the
    disturbance, controller signals) of every run. Every time-series view puts its legend at its top right, in
    a margin of time axis after the run's end, so that no legend covers a curve; the zoomed error view spans
    +-1.25 max |e| of the run's second half. Both need the runs: without ``runs`` (or for a prefix it lacks)
    the time axis is left to Rerun and the zoom is +-20 mrad.

    Parameters
    ----------
    prefixes : sequence of str
        The run prefixes (as passed to :func:`~rcbf.views.recording.record_trajectory`).
    eye : rerun.blueprint.EyeControls3D, optional
        The 3D camera (:meth:`rcbf.views.servo3d.ServoScene.eye` frames the servo); Rerun's default when None.
    runs : mapping of prefix to Trajectory, optional
        The recorded runs, for the time axes and the zoom.
    """
    ps = [_norm_prefix(p) for p in prefixes] or [""]
    given = {_norm_prefix(p): traj for p, traj in (runs or {}).items()}
    extents = {p: RunExtent.of(given[p], p) if p in given else None for p in ps}

    def tab(p: str, details: bool) -> rrb.Horizontal:
        servo = rrb.Spatial3DView(
            name=" ".join(filter(None, ["Servo", p.strip("/"), "with limits ±θmax"])),
            origin=f"{p}/servo",
            eye_controls=eye,
        )
        name = extents[p].label if extents[p] else (p.strip("/") or "run")
        return rrb.Horizontal(servo, _run_plots(p, extents[p], details), column_shares=[2, 3], name=name)

    if len(ps) == 1:
        return rrb.Blueprint(tab(ps[0], details=True), collapse_panels=True)
    tabs = [tab(p, details=False) for p in ps]
    return rrb.Blueprint(rrb.Tabs(*tabs, _all_runs(ps, extents), active_tab=0), collapse_panels=True)
