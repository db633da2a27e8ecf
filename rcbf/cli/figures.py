"""`rcbf figures` and `rcbf recordings`: the paper's figures as PNGs, and the shipped example recordings."""

from __future__ import annotations

import argparse
import os
import sys

from rcbf.core.config import ControllerParams, Scenario
from rcbf.paper.tables import ORDER
from rcbf.runner import simulate

# The robustness case shipped as a recording: a 2-sample (10 ms) delay, where the paper's filter fails, beside
# the delay-predictive filter (safe, but the RC still diverges) and the full remedy (README, "Robustness").
ROBUSTNESS_EFFECT = {"delay_samples": 2}


def _runs(backend: str, disturbance: str, duration_s: float, controllers: tuple[str, ...] = ORDER) -> dict:
    """The controllers (the paper's four), each simulated for ``duration_s``; a progress line per run on stderr."""
    kw = {"physics_dt_s": 1e-4} if backend == "mujoco" else None
    runs = {}
    for c in controllers:
        print(f"rcbf: simulating {c} on {backend}, disturbance {disturbance}, {duration_s:g} s", file=sys.stderr,
              flush=True)
        runs[c] = simulate(Scenario(controller=c, disturbance=disturbance, duration_s=duration_s),
                           backend=backend, mujoco_kwargs=kw)
    return runs


def cmd_figures(args: argparse.Namespace) -> int:
    from rcbf.cli.main import UsageError, check_output_folder
    from rcbf.views.figures import render_all

    if args.backend not in ("linear", "mujoco"):
        raise UsageError(f"--backend must be one of linear, mujoco (got {args.backend!r})")
    if args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s (got {args.duration})")
    check_output_folder("--out", args.out)
    no_dist = _runs("linear", "none", args.duration)
    dist = _runs("linear", "paper", args.duration)
    mujoco = _runs("mujoco", "none", args.duration) if args.backend == "mujoco" else None
    written = render_all(args.out, ControllerParams().q, ControllerParams().ts, no_dist, dist, mujoco=mujoco,
                         linear_for_residual=no_dist)
    for path in written:
        print(path)
    return 0


def make_recordings(out_dir: str, duration_s: float = 20.0) -> list[str]:
    """Write the example recordings: the four controllers with and without disturbance on MuJoCo, and the
    robustness case (10 ms delay, paper's filter vs the predictive remedy)."""
    from rcbf.robustness.cases import simulate_with_effects
    from rcbf.views import recording

    os.makedirs(out_dir, exist_ok=True)
    written = []
    for case, dist in (("no_disturbance", "none"), ("disturbance", "paper")):
        runs = [(f"/{c}", tr) for c, tr in _runs("mujoco", dist, duration_s).items()]
        path = os.path.join(out_dir, f"paper-mujoco-{case}.rrd")
        recording.save_recording(path, runs, max_3d_frames=1000)
        written.append(path)
        print(f"wrote {path}", file=sys.stderr)
    scenario = Scenario(controller="rc-cbf", disturbance="paper", duration_s=duration_s)
    runs = [
        (f"/delay2-{remedy.replace('+', '-')}", simulate_with_effects(scenario, ROBUSTNESS_EFFECT, remedy))
        for remedy in ("none", "predictive", "predictive+delay-rc+margin")
    ]
    path = os.path.join(out_dir, "robustness-delay2-mujoco.rrd")
    recording.save_recording(path, runs, max_3d_frames=1000)
    written.append(path)
    print(f"wrote {path}", file=sys.stderr)
    return written


def cmd_recordings(args: argparse.Namespace) -> int:
    from rcbf.cli.main import UsageError, check_output_folder

    if args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s (got {args.duration})")
    check_output_folder("--out", args.out)
    for path in make_recordings(args.out, args.duration):
        print(path)
    return 0
