"""The paper's Tables 2 and 3: run the four controllers in both cases and set our numbers beside the paper's."""

from __future__ import annotations

import importlib.resources
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from rcbf.build import RunSpec, simulate
from rcbf.core.config import ControllerParams
from rcbf.core.metrics import compute_metrics
from rcbf.core.trajectory import Trajectory
from rcbf.views.files import atomic_path

ORDER = ("rc", "rc-cbf", "pd", "pd-cbf")  # the paper's row order
CASES = ("no_disturbance", "disturbance")
COLUMNS = (("max_error_deg", "Max Error (deg)"), ("rms_ess_deg", "RMS-ESS (deg)"), ("overshoot_pct", "Overshoot (%)"))


def paper_values() -> dict:
    """Tables 2 and 3 as the paper prints them (shipped as package data, ``rcbf/paper/paper_tables.json``)."""
    data = json.loads(importlib.resources.files("rcbf.paper").joinpath("paper_tables.json").read_text())
    return {case: data[case] for case in CASES}


@dataclass
class PaperResult:
    """Metrics and trajectories of the 4 x 2 runs per backend, keyed (backend, case, controller)."""

    metrics: dict[tuple[str, str, str], dict] = field(default_factory=dict)
    trajectories: dict[tuple[str, str, str], Trajectory] = field(default_factory=dict)
    paper: dict = field(default_factory=paper_values)

    def metrics_json(self) -> dict:
        out: dict = {}
        for (be, case, c), m in self.metrics.items():
            out.setdefault(be, {}).setdefault(case, {})[c] = m
        return out


def paper_tables(
    base: RunSpec,
    backends: list[str],
    progress: Callable[[int, int, str], None] | None = None,
    pd_rows_gains: ControllerParams | None = None,
) -> PaperResult:
    """Run every controller of the paper in both cases (with and without its disturbance) on each backend.

    ``base`` gives everything else (reference, parameters, physics timestep); ``pd_rows_gains`` replaces its
    gains for the PD and PD-CBF rows (the ``simulink-pd`` variant). ``progress(done, total, label)`` is called
    after each run.
    """
    result = PaperResult()
    total = len(backends) * len(CASES) * len(ORDER)
    done = 0
    for be in backends:
        for case in CASES:
            for c in ORDER:
                spec = base.replace(controller=c, filter=None, backend=be,
                                    disturbance="none" if case == "no_disturbance" else "paper")
                if pd_rows_gains is not None and spec.controller_name == "pd":
                    spec = spec.replace(gains=pd_rows_gains)
                traj = simulate(spec)
                result.trajectories[(be, case, c)] = traj
                result.metrics[(be, case, c)] = compute_metrics(traj)
                done += 1
                if progress is not None:
                    progress(done, total, f"{be} {case} {c}")
    return result


def _rel(ours: float, theirs: float) -> str:
    if ours is None or (isinstance(ours, float) and math.isnan(ours)):
        return "n/a"
    if theirs == 0:
        return "=" if ours == 0 else f"{ours:+.3g} abs"
    return f"{(ours - theirs) / abs(theirs) * 100:+.1f} %"


def _fmt(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return f"{value:.4f}"


def render_tables(result: PaperResult, variant: str = "stated") -> str:
    """Markdown tables: for each backend and case, ours | paper | relative difference for each metric."""
    lines: list[str] = []
    title = {"no_disturbance": "Table 2 (no disturbance)", "disturbance": "Table 3 (disturbance)"}
    backends = sorted({k[0] for k in result.metrics}, key=["linear", "mujoco"].index)
    for be in backends:
        for case in CASES:
            lines.append(f"### {title[case]}, {be} backend, {variant} design")
            lines.append("")
            head = "| Method |" + "".join(f" {label} ours | paper | diff |" for _, label in COLUMNS)
            lines.append(head)
            lines.append("|---" * (1 + 3 * len(COLUMNS)) + "|")
            for c in ORDER:
                m = result.metrics[(be, case, c)]
                p = result.paper[case][c]
                row = f"| {c.upper()} |"
                for key, _ in COLUMNS:
                    row += f" {_fmt(m[key])} | {p[key]:.4f} | {_rel(m[key], p[key])} |"
                lines.append(row)
            safety = ", ".join(
                f"{c}: max violation {result.metrics[(be, case, c)]['max_violation_rad']:.3g} rad"
                for c in ORDER
            )
            signed = ", ".join(
                f"{c}: {result.metrics[(be, case, c)]['max_error_signed_deg']:.4f}" for c in ORDER
            )
            lines.append("")
            lines.append(f"Safety ({be}, {case.replace('_', ' ')}): {safety}.")
            lines.append("")
            lines.append(f"Diagnostic, signed max(e) in deg (not the paper's definition; see README): {signed}.")
            lines.append("")
    return "\n".join(lines)


def write_markdown(text: str, path: str) -> None:
    """Write ``text`` atomically (temporary file, then rename)."""
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text + "\n")
