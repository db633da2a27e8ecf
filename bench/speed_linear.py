"""Speed of the linear backend: simulated seconds per wall second for each controller, and QP time per step.

Run: .venv/bin/python bench/speed_linear.py [--duration 20] [--repeats 7]
Target: rc-cbf at least 300x real time on this 2-core machine. Prints the best of the repeats (the machine is
shared; the minimum is the least disturbed measurement), the controllers interleaved so they see the same load.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from rcbf.builder import RunSpec, build
from rcbf.core.config import Scenario

RUNS = (("pd", "none"), ("pd", "cbf"), ("rc", "none"), ("rc", "cbf"), ("rc", "sampled-cbf"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    walls: dict = {r: [] for r in RUNS}
    qp: dict = {r: [] for r in RUNS}
    for _ in range(args.repeats):
        for c, f in RUNS:
            run = build(RunSpec(controller=c, filter=f, scenario=Scenario(reference="cosine", disturbance="paper",
                                                                          duration_s=args.duration)))
            t0 = time.perf_counter()
            traj = run.simulate()
            walls[(c, f)].append(time.perf_counter() - t0)
            qp[(c, f)].extend(traj.qp_time_s[traj.qp_time_s > 0].tolist())
    print(f"{'controller':<12}{'filter':<13}{'best wall s':>12}{'x real time':>13}{'QP median us':>14}"
          f"{'QP p99 us':>11}")
    for c, f in RUNS:
        best = min(walls[(c, f)])
        med = statistics.median(qp[(c, f)]) * 1e6 if qp[(c, f)] else 0.0
        p99 = float(np.percentile(qp[(c, f)], 99)) * 1e6 if qp[(c, f)] else 0.0
        print(f"{c:<12}{f:<13}{best:>12.4f}{args.duration / best:>13.0f}{med:>14.2f}{p99:>11.2f}")


if __name__ == "__main__":
    main()
