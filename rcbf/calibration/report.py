"""Views of a calibration: measured vs start vs calibrated angle and the residuals (PNG); the sysid HTML report."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rcbf.views.files import atomic_path


def _series(replay, values):
    per = replay.predict([values])[0]
    t = np.concatenate([s.t0 + s.t_rel for s in replay.segments])
    meas = np.concatenate([s.theta for s in replay.segments])
    pred = np.concatenate(per)
    res = np.concatenate(replay.residual_by_segment(values))
    return t, meas, pred, res


def plot_fit(replay, result, path: str | os.PathLike) -> Path:
    """Measured vs start-model vs calibrated angle, and both residuals, over the fitted segments (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    start = {**result.start, **result.initial}
    t, meas, pred0, res0 = _series(replay, start)
    _, _, pred1, res1 = _series(replay, result.values)
    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    a.plot(t, meas, ".", ms=1.5, color="k", label="measured")
    a.plot(t, pred0, lw=0.8, label="start model (each segment from the measured state)")
    a.plot(t, pred1, lw=0.8, label="calibrated")
    a.set_ylabel("theta, rad")
    a.legend(loc="upper right", fontsize=8)
    b.plot(t, res0, lw=0.6, label=f"start model (RMS {np.sqrt(np.mean(res0**2)):.2g} rad)")
    b.plot(t, res1, lw=0.6, label=f"calibrated (RMS {np.sqrt(np.mean(res1**2)):.2g} rad)")
    b.set_ylabel("residual, rad (offsets removed)")
    b.set_xlabel("t, s")
    b.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return Path(path)


def write_html_report(replay, result, folder: str | os.PathLike) -> str:
    """The toolbox's HTML report (parameters, intervals, covariance) in ``folder``; returns the file's path."""
    import mujoco.sysid as sysid
    from mujoco.sysid.report.builder import ReportBuilder
    from mujoco.sysid.report.sections.covariance import Covariance
    from mujoco.sysid.report.sections.optimization_trace import OptimizationTrace
    from mujoco.sysid.report.sections.parameter_distribution import ParameterDistribution
    from mujoco.sysid.report.sections.parameters import ParametersTable

    names = result.names
    initial = sysid.ParameterDict({n: sysid.Parameter(n, result.initial[n], *result.bounds[n]) for n in names})
    opt = initial.copy()
    opt.update_from_vector(np.array([result.values[n] for n in names]))
    half = np.array([result.half_width[n] for n in names])
    sd = half / 1.959963984540054
    cov = result.correlation * np.outer(sd, sd)
    rb = ReportBuilder("rcbf calibrate")
    rb.add_section(ParametersTable("Parameters", opt, initial, anchor="parameters"))
    rb.add_section(ParameterDistribution("Parameter distribution", opt, initial, confidence_intervals=half,
                                         anchor="distribution"))
    rb.add_section(Covariance("Covariance and correlation", cov, opt, anchor="covariance"))
    if result.objective_trace and len(result.candidate_trace) == len(result.objective_trace):
        lows = [result.bounds[n][0] for n in names]
        highs = [result.bounds[n][1] for n in names]
        rb.add_section(OptimizationTrace("Optimisation trace", result.objective_trace,
                                         [np.asarray(c) for c in result.candidate_trace], bounds=(lows, highs),
                                         param_names=names, anchor="trace"))
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "report.html"
    html = rb.build()
    with atomic_path(target) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(html)
    return str(target)
