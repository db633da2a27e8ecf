"""The paper's Fig. 8-13 and a MuJoCo-vs-linear residual as PNGs, drawn headless from trajectories."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display is ever needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rcbf.core.design import q_bandwidth_hz, q_response  # noqa: E402 - the Q filter of the design, drawn here
from rcbf.core.metrics import per_period  # noqa: E402
from rcbf.core.trajectory import Trajectory  # noqa: E402

# Panels of Fig. 9/11/12/13: (a) RC vs RC-CBF, (b) PD vs PD-CBF.
PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("(a) RC and RC-CBF", ("rc", "rc-cbf")),
    ("(b) PD and PD-CBF", ("pd", "pd-cbf")),
)
LABELS = {"pd": "PD", "pd-cbf": "PD-CBF", "rc": "RC", "rc-cbf": "RC-CBF"}
COLORS = {"pd": "tab:orange", "pd-cbf": "tab:green", "rc": "tab:red", "rc-cbf": "tab:blue"}
DPI = 120


def _label(key: str) -> str:
    return LABELS.get(key, key)


def _color(key: str) -> str | None:
    return COLORS.get(key)


def _save(fig: plt.Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_q_filter(q: Sequence[float], ts: float, path: str | os.PathLike) -> float:
    """Fig. 8: magnitude (dB) and phase (deg) of Q on the unit circle up to Nyquist, -3 dB bandwidth marked.

    Parameters
    ----------
    q : sequence of float
        (q0, q1, ..., qn) of the symmetric Q filter.
    ts : float
        Sampling period in s.
    path : path-like
        PNG to write.

    Returns
    -------
    float
        The marked -3 dB bandwidth in Hz (nan, and no marking, when |Q| never falls that low).
    """
    f = np.linspace(0.0, 0.5 / ts, 2001)
    resp = q_response(tuple(q), 2 * math.pi * f * ts)
    with np.errstate(divide="ignore"):
        mag_db = 20 * np.log10(np.abs(resp))
    phase_deg = np.where(resp >= 0, 0.0, 180.0)  # a real response: 0 deg, or 180 deg where Q < 0
    fc = q_bandwidth_hz(tuple(q), ts)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
    ax_m.plot(f, mag_db, color="tab:blue")
    ax_m.set_ylabel("magnitude [dB]")
    floor = (
        max(-60.0, float(np.nanmin(mag_db[np.isfinite(mag_db)])) - 3) if np.isfinite(mag_db).any() else -60
    )
    ax_m.set_ylim(floor, 3)
    if math.isfinite(fc):
        ax_m.axhline(-3.0103, color="gray", ls=":", lw=1)
        ax_m.axvline(fc, color="tab:red", ls="--", lw=1)
        ax_m.annotate(
            f"-3 dB at f_c = {fc:.2f} Hz",
            (fc, -3.0103),
            xytext=(8, 10),
            textcoords="offset points",
            color="tab:red",
        )
    ax_p.plot(f, phase_deg, color="tab:blue")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_ylim(-200, 200)
    ax_p.set_xlabel("frequency [Hz]")
    ax_p.set_xlim(0, 0.5 / ts)
    coeffs = ", ".join(f"{c:g}" for c in q)
    fig.suptitle(f"Q filter (q = {coeffs}), Ts = {ts * 1e3:g} ms, zero phase")
    for ax in (ax_m, ax_p):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    return fc


def _panels(runs: Mapping[str, Trajectory]) -> list[tuple[str, list[str]]]:
    """The paper's panels that have at least one run, then one panel for any other runs."""
    panels, used = [], set()
    for title, keys in PANELS:
        present = [k for k in keys if k in runs]
        if present:
            panels.append((title, present))
            used.update(present)
    rest = [k for k in runs if k not in used]
    if rest:
        panels.append(("other runs" if panels else "", rest))
    return panels


def _theta_max(runs: Mapping[str, Trajectory]) -> float | None:
    for traj in runs.values():
        if math.isfinite(traj.theta_max_rad):
            return traj.theta_max_rad
    return None


def _panel_figure(
    runs: Mapping[str, Trajectory], path: str | os.PathLike, title: str, panel_height: float, ylabel: str,
    legend_loc: str, draw: Callable[[plt.Axes, list[str]], None],
) -> Path:
    """One axes per panel of :func:`_panels`, stacked over a shared time axis; ``draw(ax, keys)`` fills each."""
    panels = _panels(runs)
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(8, panel_height * len(panels)), squeeze=False)
    for ax, (name, keys) in zip(axes[:, 0], panels, strict=True):
        draw(ax, keys)
        ax.set_ylabel(ylabel)
        ax.set_title(name, loc="left", fontsize=10)
        ax.legend(loc=legend_loc, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_outputs(runs: Mapping[str, Trajectory], path: str | os.PathLike, title: str) -> Path:
    """Fig. 9 / 12: output y against the reference r (rad), limits +-theta_max, per panel of PANELS."""
    theta_max = _theta_max(runs)

    def draw(ax: plt.Axes, keys: list[str]) -> None:
        ref = runs[keys[0]]
        ax.plot(ref.t, ref.r, color="black", ls="--", lw=1.2, label="reference r")
        for k in keys:
            ax.plot(runs[k].t, runs[k].y, color=_color(k), lw=1.1, label=f"{_label(k)} output y")
        if theta_max is not None:
            ax.axhline(theta_max, color="gray", ls=":", lw=1.2, label=f"±θmax = ±{theta_max:g} rad")
            ax.axhline(-theta_max, color="gray", ls=":", lw=1.2)

    return _panel_figure(runs, path, title, 3.2, "angle [rad]", "lower right", draw)


def plot_errors(runs: Mapping[str, Trajectory], path: str | os.PathLike, title: str) -> Path:
    """Fig. 11 / 13: tracking error e = r - y in degrees, per panel of PANELS."""

    def draw(ax: plt.Axes, keys: list[str]) -> None:
        for k in keys:
            ax.plot(runs[k].t, np.degrees(runs[k].e), color=_color(k), lw=1.0, label=f"{_label(k)} error")
        ax.axhline(0.0, color="black", lw=0.6)

    return _panel_figure(runs, path, title, 3.0, "error e [deg]", "upper right", draw)


def plot_controls(runs: Mapping[str, Trajectory], path: str | os.PathLike, title: str) -> Path:
    """Fig. 10: applied voltage u of RC and RC-CBF (else all runs), full run and last two periods.

    The zoom also shows, dashed, the nominal u_nom of each CBF run, so the safety filter's action is visible.
    """
    keys = [k for k in ("rc", "rc-cbf") if k in runs] or list(runs)
    first = runs[keys[0]]
    period = float(first.period_s or 2.0)
    t_end = max(float(runs[k].t[-1]) for k in keys)
    t_zoom = max(0.0, t_end - 2 * period)
    fig, (ax_full, ax_zoom) = plt.subplots(2, 1, figsize=(8, 6.5))
    for k in keys:
        tr = runs[k]
        ax_full.plot(tr.t, tr.u, color=_color(k), lw=0.9, label=f"{_label(k)} u")
        ax_zoom.plot(tr.t, tr.u, color=_color(k), lw=1.1, label=f"{_label(k)} u")
        if k.endswith("cbf"):
            ax_zoom.plot(
                tr.t, tr.u_nom, color=_color(k), lw=0.8, ls="--", alpha=0.7, label=f"{_label(k)} u_nom"
            )
    ax_full.set_title("full run", loc="left", fontsize=10)
    ax_zoom.set_title(f"steady state: last two periods ({t_zoom:.1f}-{t_end:.1f} s)", loc="left", fontsize=10)
    ax_zoom.set_xlim(t_zoom, t_end)
    zoom_vals = [
        np.asarray(getattr(runs[k], name))[runs[k].t >= t_zoom]
        for k in keys
        for name in (("u", "u_nom") if k.endswith("cbf") else ("u",))
    ]
    zoom_vals = np.concatenate([v[np.isfinite(v)] for v in zoom_vals])
    if zoom_vals.size:
        lo, hi = float(zoom_vals.min()), float(zoom_vals.max())
        pad = 0.05 * (hi - lo) or 1.0
        ax_zoom.set_ylim(lo - pad, hi + pad)
    for ax in (ax_full, ax_zoom):
        ax.set_ylabel("voltage [V]")
        ax.set_xlabel("time [s]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_residual(
    linear: Mapping[str, Trajectory], mujoco: Mapping[str, Trajectory], path: str | os.PathLike
) -> Path:
    """theta_mujoco - theta_linear per controller present in both (rad), and |difference| on a log scale.

    Runs of different length are compared over their common first steps.
    """
    keys = [k for k in mujoco if k in linear]
    if not keys:
        raise ValueError("plot_residual needs at least one controller present in both linear and mujoco runs")
    fig, (ax_d, ax_l) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for k in keys:
        n = min(linear[k].n_steps, mujoco[k].n_steps)
        t = linear[k].t[:n]
        diff = np.asarray(mujoco[k].theta[:n]) - np.asarray(linear[k].theta[:n])
        ax_d.plot(t, diff, color=_color(k), lw=0.9, label=_label(k))
        mag = np.abs(diff)
        ax_l.semilogy(t, np.where(mag > 0, mag, np.nan), color=_color(k), lw=0.9, label=_label(k))
    ax_d.set_ylabel("θ_mujoco − θ_linear [rad]")
    ax_l.set_ylabel("|θ_mujoco − θ_linear| [rad]")
    ax_l.set_xlabel("time [s]")
    for ax in (ax_d, ax_l):
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3, which="both")
    fig.suptitle("MuJoCo plant against the exact ZOH linear model (same controller, same reference)")
    fig.tight_layout()
    return _save(fig, path)


def plot_periods(cases: Mapping[str, Mapping[str, Trajectory]], path: str | os.PathLike,
                 backend: str = "linear backend") -> Path:
    """How each controller's error evolves period by period: max |e| per complete period (deg, log scale).

    Parameters
    ----------
    cases : mapping of panel title to runs by controller key
        E.g. ``{"without disturbance": no_dist, "with disturbance": dist}``; one panel each.
    """
    fig, axes = plt.subplots(1, len(cases), sharey=True, figsize=(4.5 * len(cases), 3.8), squeeze=False)
    for ax, (name, runs) in zip(axes[0], cases.items(), strict=True):
        for k, tr in runs.items():
            _, per = per_period(tr)
            err = np.degrees(per["max_abs_error"])
            k_period = np.arange(1, err.size + 1)
            ax.semilogy(k_period, np.where(err > 0, err, np.nan), "o-", color=_color(k), lw=1.0, ms=3.5,
                        label=_label(k))
        ax.set_title(name, loc="left", fontsize=10)
        ax.set_xlabel("period")
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(loc="upper right", fontsize=8)
    axes[0, 0].set_ylabel("max |e| in the period [deg]")
    fig.suptitle(f"Learning, period by period: max |e| in each complete reference period ({backend})")
    fig.tight_layout()
    return _save(fig, path)


def render_all(
    out_dir: str | os.PathLike,
    q: Sequence[float],
    ts: float,
    no_dist: Mapping[str, Trajectory],
    dist: Mapping[str, Trajectory],
    mujoco: Mapping[str, Trajectory] | None = None,
    linear_for_residual: Mapping[str, Trajectory] | None = None,
    backend: str = "linear",
) -> list[Path]:
    """Write the paper's Fig. 8-13 (and the MuJoCo residual when both run sets are given) into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Folder, created if missing.
    q, ts : Q-filter coefficients and sampling period (s).
    no_dist, dist : runs by controller key (``pd``, ``pd-cbf``, ``rc``, ``rc-cbf``) without / with
        disturbance.
    mujoco, linear_for_residual : runs by controller key on the MuJoCo and linear backends (same scenario);
        ``linear_for_residual`` defaults to ``no_dist``.
    backend : the backend ``no_dist`` and ``dist`` ran on, named in every title.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    on = f"{backend} backend"
    written = []
    plot_q_filter(q, ts, out / "fig08_q_filter.png")
    written.append(out / "fig08_q_filter.png")
    if no_dist:
        written.append(
            plot_outputs(no_dist, out / "fig09_outputs.png", f"Tracking outputs without disturbance ({on})")
        )
        written.append(plot_controls(no_dist, out / "fig10_controls.png", f"Control signal of RC and RC-CBF ({on})"))
        written.append(plot_errors(no_dist, out / "fig11_errors.png", f"Tracking errors without disturbance ({on})"))
    if dist:
        written.append(
            plot_outputs(dist, out / "fig12_outputs_disturbance.png", f"Tracking outputs with disturbance ({on})")
        )
        written.append(
            plot_errors(dist, out / "fig13_errors_disturbance.png", f"Tracking errors with disturbance ({on})")
        )
    cases = {name: runs for name, runs in (("without disturbance", no_dist), ("with disturbance", dist)) if runs}
    if cases:
        written.append(plot_periods(cases, out / "periods_max_error.png", on))
    if mujoco:
        linear = linear_for_residual if linear_for_residual is not None else no_dist
        written.append(plot_residual(linear, mujoco, out / "residual_mujoco_linear.png"))
    return written
