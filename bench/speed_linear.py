"""Speed of the linear backend: simulated seconds per wall second for each controller, and QP time per step.

Run: .venv/bin/python bench/speed_linear.py [--duration 20] [--repeats 5]
Target (issue 2): rc-cbf at least 200x real time on this 2-core machine. Prints the best of the repeats (the
machine is shared; the minimum is the least disturbed measurement).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from rcbf.core.config import Scenario
from rcbf.runner import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"{'controller':<10}{'best wall s':>12}{'x real time':>13}{'QP median us':>14}{'QP p99 us':>11}")
    for c in ("pd", "pd-cbf", "rc", "rc-cbf"):
        walls, qp = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            traj = simulate(Scenario(controller=c, reference="cosine", disturbance="paper",
                                     duration_s=args.duration))
            walls.append(time.perf_counter() - t0)
            qp.extend(traj.qp_time_s[traj.qp_time_s > 0].tolist())
        best = min(walls)
        med = statistics.median(qp) * 1e6 if qp else 0.0
        p99 = float(np.percentile(qp, 99)) * 1e6 if qp else 0.0
        print(f"{c:<10}{best:>12.4f}{args.duration / best:>13.0f}{med:>14.2f}{p99:>11.2f}")


if __name__ == "__main__":
    main()
