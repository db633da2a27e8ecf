"""What measuring between samples costs: each backend with and without the extremes over each hold, in one run.

Run: .venv/bin/python bench/bench_between_samples.py [--duration 20] [--repeats 7]
The linear backend finds the extremes in closed form (an interior peak only where the velocity changes sign);
the MuJoCo backend reads every physics step from MuJoCo sensor histories. The variants without are the same
backends with that part taken out (subclasses below), so the ratio is what the extremes cost. rc-cbf on the
paper's -A cos reference with its disturbance; best of the repeats, interleaved. Targets: at most +10 % on the
linear closed loop, +5 % on MuJoCo.
"""

from __future__ import annotations

import argparse
import time

from rcbf.backends.linear import LinearBackend
from rcbf.backends.mujoco import backend as mj
from rcbf.builder import RunSpec, build
from rcbf.core.config import Scenario
from rcbf.core.protocols import Measurement


class LinearWithoutExtremes(LinearBackend):
    """The exact ZOH step alone, as before the extremes (the endpoints stand in for them)."""

    def step(self, voltage_V: float) -> Measurement:
        th, om = self._theta, self._omega
        th1 = self._a11 * th + self._a12 * om + self._b1 * voltage_V
        om1 = self._a21 * th + self._a22 * om + self._b2 * voltage_V
        self._theta, self._omega = th1, om1
        return Measurement(th1, om1, th1, th1, om1, om1)


class MujocoWithoutHistory(mj.MujocoBackend):
    """The MuJoCo step with no sensor history (the same model and physics otherwise)."""

    def __init__(self, config):
        saved = mj._add_hold_sensors
        mj._add_hold_sensors = lambda spec, n: []
        try:
            super().__init__(config)
        finally:
            mj._add_hold_sensors = saved


def timed(spec: RunSpec, replace_backend) -> float:
    run = build(spec)
    if replace_backend is not None:
        run.backend = replace_backend(run)
    t0 = time.perf_counter()
    run.simulate()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    scen = Scenario(reference="cosine", disturbance="paper", duration_s=args.duration)
    lin = RunSpec(controller="rc-cbf", scenario=scen)
    mjs = RunSpec(controller="rc-cbf", backend="mujoco", scenario=scen.__class__(
        reference="cosine", disturbance="paper", duration_s=min(args.duration, 10.0)))
    cases = {
        "linear, with extremes": (lin, None),
        "linear, without": (lin, lambda run: LinearWithoutExtremes(run.backend.plant, run.backend.ts)),
        "mujoco, with extremes": (mjs, None),
        "mujoco, without": (mjs, lambda run: MujocoWithoutHistory(run.backend.config)),
    }
    walls: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, (spec, swap) in cases.items():
            walls[name].append(timed(spec, swap))
    best = {k: min(v) for k, v in walls.items()}
    for name, wall in best.items():
        print(f"{name:<24}{wall * 1e3:9.1f} ms")
    for be, target in (("linear", 10), ("mujoco", 5)):
        extra = (best[f"{be}, with extremes"] / best[f"{be}, without"] - 1) * 100
        print(f"{be}: measuring between samples costs {extra:+.1f} % (target <= {target} %)")


if __name__ == "__main__":
    main()
