"""What the between-samples guarantee costs in tracking: the paper's cases with its filter and with sampled-cbf.

Run: .venv/bin/python bench/sampled_cbf_cost.py
The paper's four runs that have a filter (RC-CBF, PD-CBF; with and without its disturbance; 20 s of -A cos) on
the linear and the MuJoCo backend, once with the paper's filter (cbf) and once with sampled-cbf (told the
disturbance's peak where there is one), side by side: RMS-ESS (deg) and the violation over continuous time and at
the samples (rad). About half a minute.
"""

from __future__ import annotations

import math

from rcbf.builder import RunSpec, simulate
from rcbf.core.config import Scenario
from rcbf.core.metrics import compute_metrics
from rcbf.parts.remedies import paper_disturbance_peak_V


def fmt(x: float | None, spec: str) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def main() -> int:
    peak = paper_disturbance_peak_V()
    print("| backend | case | controller | RMS-ESS (deg) cbf / sampled-cbf | max violation (rad) cbf: continuous / "
          "sampled | sampled-cbf: continuous | peak u (V) cbf / sampled-cbf |")
    print("|---|---|---|---|---|---|---|")
    for backend in ("linear", "mujoco"):
        for case, dist in (("no disturbance", "none"), ("disturbance", "paper")):
            for ctrl in ("rc", "pd"):
                m = {}
                for flt in ("cbf", "sampled-cbf"):
                    bound = peak if (flt == "sampled-cbf" and dist == "paper") else 0.0
                    spec = RunSpec(controller=ctrl, filter=flt, backend=backend,
                                   scenario=Scenario(disturbance=dist)).replace(disturbance_bound_V=bound)
                    m[flt] = compute_metrics(simulate(spec))
                a, b = m["cbf"], m["sampled-cbf"]
                print(f"| {backend} | {case} | {ctrl.upper()} | {fmt(a['rms_ess_deg'], '.4f')} / "
                      f"{fmt(b['rms_ess_deg'], '.4f')} | {a['max_violation_rad']:.3g} / "
                      f"{a['max_violation_sampled_rad']:.3g} | {b['max_violation_rad']:.3g} | "
                      f"{a['peak_u_V']:.1f} / {b['peak_u_V']:.1f} |")
    print(f"\n(sampled-cbf with the disturbance is told D = {peak:.4f} V, the paper's d(t) peak)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
