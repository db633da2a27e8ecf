"""viable-cbf against the paper's filter on the paper's cases: RMS-ESS over one fixed window and compute per step.

RMS-ESS is computed for every filter over the SAME window [T0, T1] s (not each run's own settling time), and the
filter's compute per step is the wall time of its filter() call (QP and rows), median over the run, in one process
so that the ratio is measured on the same machine at the same time.

    .venv/bin/python bench/viable_cbf_cost.py
"""

from __future__ import annotations

import math
import time

import numpy as np

from rcbf.builder import RunSpec, build
from rcbf.core.config import CBFParams, Scenario

T0, T1 = 4.0, 20.0  # s: the window every RMS-ESS below is taken over
FILTERS = ("cbf", "sampled-cbf", "viable-cbf")
CASES = (("rc", "none"), ("rc", "paper"), ("pd", "none"), ("pd", "paper"))
D_PAPER_V = 0.44  # the paper's d(t) peaks at 0.4397 V: the bound sampled-cbf and viable-cbf are told


class Timed:
    """Wraps a filter and records the wall time of each filter() call."""

    def __init__(self, inner) -> None:
        self.inner, self.times = inner, []

    def reset(self) -> None:
        self.times.clear()
        self.inner.reset()

    def filter(self, u_nom, obs):
        t = time.perf_counter()
        out = self.inner.filter(u_nom, obs)
        self.times.append(time.perf_counter() - t)
        return out


def rms_window(traj) -> float:
    t = np.arange(traj.n_steps) * traj.ts
    sel = (t >= T0) & (t <= T1)
    return math.degrees(float(np.sqrt(np.mean(traj.e[sel] ** 2))))


def main() -> None:
    print(f"RMS-ESS over [{T0:g}, {T1:g}] s (deg) and filter compute per step (median us)")
    print("| case | " + " | ".join(f"{f} RMS-ESS" for f in FILTERS) + " | " + " | ".join(f"{f} us" for f in FILTERS)
          + " | viable/cbf time |")
    print("|---" * (2 * len(FILTERS) + 2) + "|")
    for controller, dist in CASES:
        rms, us = [], []
        for flt in FILTERS:
            D = D_PAPER_V if dist == "paper" and flt != "cbf" else 0.0
            run = build(RunSpec(controller=controller, filter=flt, scenario=Scenario(disturbance=dist),
                                cbf=CBFParams(disturbance_bound_V=D)))
            run.filter = Timed(run.filter)
            traj = run.simulate()
            rms.append(rms_window(traj))
            us.append(1e6 * float(np.median(run.filter.times)))
        print(f"| {controller}, disturbance {dist} | " + " | ".join(f"{v:.4f}" for v in rms) + " | "
              + " | ".join(f"{v:.1f}" for v in us) + f" | {us[2] / us[0]:.2f} |")


if __name__ == "__main__":
    main()
