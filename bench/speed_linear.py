"""Speed of the linear backend: simulated seconds per wall second for each controller, and QP time per step.

Run: .venv/bin/python bench/speed_linear.py [--duration 20] [--repeats 7]
Target: rc-cbf at least 300x real time on this 2-core machine. Prints the best of the repeats (the machine is
shared; the minimum is the least disturbed measurement), the controllers interleaved so they see the same load.

It also times the **floor** of an rc-cbf step: the same run's RC controller, barrier rows, proxsuite QP (its
update and solve) and exact plant step in a bare loop, with nothing else: no validation of what the parts
return, no check of the QP's answer, no fallback, nothing recorded. No loop that solves the QP every step can
be faster than this; the ratio floor / full is what the loop's checks and its record of the run cost.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from rcbf.builder import RunSpec, build
from rcbf.core.config import Scenario

RUNS = (("pd", "none"), ("pd", "cbf"), ("rc", "none"), ("rc", "cbf"), ("rc", "sampled-cbf"))


def _spec(controller: str, filter_: str, duration: float) -> RunSpec:
    return RunSpec(controller=controller, filter=filter_,
                   scenario=Scenario(reference="cosine", disturbance="paper", duration_s=duration))


def floor_seconds(duration: float) -> tuple[float, float]:
    """Wall time of the bare rc-cbf loop (module docstring), and its largest |u| difference from the full run."""
    run = build(_spec("rc", "cbf", duration))
    full_u = build(_spec("rc", "cbf", duration)).simulate().u
    rc, pd, backend = run.controller.rc, run.controller.pd, run.backend
    qpw = run.filter._qp
    qp, g, lvec, x = qpw._qp, qpw._g, qpw._l, qpw._x
    rows = run.filter._coef
    r, d = run.r.tolist(), run.d.tolist()
    backend.reset()
    run.controller.reset()
    u_out = []
    theta = omega = 0.0
    t0 = time.perf_counter()
    for k in range(len(r)):
        e = r[k] - theta
        u_nom = pd.step(e + rc.step(e))
        for i, (m0, m1, c, g_abs, _lower) in enumerate(rows):
            lvec[i] = -(m0 * theta + m1 * omega + c) / g_abs
        g[0] = -u_nom
        qp.update(None, g, None, None, None, lvec, None, False)
        qp.solve()
        u = float(x[0])
        meas = backend.step(u + d[k])
        theta, omega = meas.theta_rad, meas.omega_rad_s
        u_out.append(u)
    wall = time.perf_counter() - t0
    n = min(len(u_out), len(full_u))
    return wall, float(np.max(np.abs(np.asarray(u_out[:n]) - full_u[:n])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    walls: dict = {r: [] for r in RUNS}
    qp: dict = {r: [] for r in RUNS}
    floors: list[float] = []
    floor_du = 0.0
    for _ in range(args.repeats):
        for c, f in RUNS:
            run = build(_spec(c, f, args.duration))
            t0 = time.perf_counter()
            traj = run.simulate()
            walls[(c, f)].append(time.perf_counter() - t0)
            qp[(c, f)].extend(traj.qp_time_s[traj.qp_time_s > 0].tolist())
        wall, du = floor_seconds(args.duration)
        floors.append(wall)
        floor_du = max(floor_du, du)
    print(f"{'controller':<12}{'filter':<13}{'best wall s':>12}{'x real time':>13}{'QP median us':>14}"
          f"{'QP p99 us':>11}")
    for c, f in RUNS:
        best = min(walls[(c, f)])
        med = statistics.median(qp[(c, f)]) * 1e6 if qp[(c, f)] else 0.0
        p99 = float(np.percentile(qp[(c, f)], 99)) * 1e6 if qp[(c, f)] else 0.0
        print(f"{c:<12}{f:<13}{best:>12.4f}{args.duration / best:>13.0f}{med:>14.2f}{p99:>11.2f}")
    steps = round(args.duration / 0.005)
    full = min(walls[("rc", "cbf")])
    floor = min(floors)
    print(f"rc-cbf floor (bare loop): {floor:.4f} s, {args.duration / floor:.0f}x real time, "
          f"{floor / steps * 1e6:.2f} us a step against {full / steps * 1e6:.2f} (floor / full = {floor / full:.3f}); "
          f"its input differs from the full run's by at most {floor_du:.1e} V")


if __name__ == "__main__":
    main()
