"""``rcbf figures`` and ``rcbf recordings``: the paper's figures as PNGs, and the shipped example recordings."""

from __future__ import annotations

import argparse
import os
import sys

from rcbf.cli.common import check_output_folder, finite_float

# The robustness case shipped as a recording: a 2-sample (10 ms) delay, where the paper's filter fails, beside
# the delay-predictive filter (safe, but the RC still diverges) and the full remedy (README, "Robustness").
ROBUSTNESS_EFFECT = {"delay_samples": 2}
ROBUSTNESS_REMEDIES = ("none", "predictive", "predictive+delay-rc+margin")
# Shipped recordings draw the servo at this many evenly spaced instants and keep this many samples per series
# (every 8th step of a 20 s run, window extremes kept): they stay within 5 MiB together (README, Rerun).
SHIPPED_3D_FRAMES = 200
SHIPPED_SAMPLES = 500


def add_parsers(sub) -> None:
    from rcbf.core.config import PAPER_DURATION

    figs = sub.add_parser("figures", help="render the paper's figures as PNGs",
                          description="The paper's Fig. 8-13 (and the period-by-period error) from runs on the "
                          "backend asked for; with mujoco also the MuJoCo-minus-linear residual.")
    figs.add_argument("--out", default="out/figures", help="folder for the PNGs")
    figs.add_argument("--backend", default="linear", choices=("linear", "mujoco"),
                      help="the backend the figures' runs use (mujoco adds the residual plot)")
    figs.add_argument("--duration", type=finite_float("--duration"), default=PAPER_DURATION, help="s")

    recs = sub.add_parser("recordings", help="regenerate the example Rerun recordings in recordings/",
                          description="The shipped Rerun recordings: the paper's four controllers on MuJoCo "
                          "with and without its disturbance, and the 10 ms delay case with two remedies.")
    recs.add_argument("--out", default="recordings", help="folder for the .rrd files")
    recs.add_argument("--duration", type=finite_float("--duration"), default=PAPER_DURATION, help="s")


def _runs(backend: str, disturbance: str, duration_s: float, controllers: tuple[str, ...] | None = None) -> dict:
    """The paper's four controllers (or ``controllers``), each simulated for ``duration_s``; a line per run."""
    from rcbf.builder import RunSpec, simulate
    from rcbf.core.config import Scenario
    from rcbf.paper.tables import ORDER

    runs = {}
    for c in controllers or ORDER:
        print(f"rcbf: simulating {c} on {backend}, disturbance {disturbance}, {duration_s:g} s", file=sys.stderr,
              flush=True)
        runs[c] = simulate(RunSpec(controller=c, backend=backend,
                                   scenario=Scenario(disturbance=disturbance, duration_s=duration_s)))
    return runs


def _check_duration(duration: float) -> None:
    from rcbf.cli.common import UsageError

    if not duration > 0 or duration == float("inf"):
        raise UsageError(f"--duration must be a finite number > 0 s (got {duration})")


def cmd_figures(args: argparse.Namespace) -> int:
    from rcbf.core.config import PAPER_TS, ControllerParams
    from rcbf.views.figures import render_all

    _check_duration(args.duration)
    check_output_folder("--out", args.out)
    no_dist = _runs(args.backend, "none", args.duration)
    dist = _runs(args.backend, "paper", args.duration)
    mujoco, linear = (no_dist, _runs("linear", "none", args.duration)) if args.backend == "mujoco" else (None, None)
    written = render_all(args.out, ControllerParams().q, PAPER_TS, no_dist, dist, mujoco=mujoco,
                         linear_for_residual=linear, backend=args.backend)
    for path in written:
        print(path)
    return 0


def make_recordings(out_dir: str, duration_s: float = 20.0) -> list[str]:
    """Write the example recordings: the four controllers with and without disturbance on MuJoCo, and the
    robustness case (10 ms delay, the paper's filter against the remedies)."""
    from rcbf.builder import RunSpec, simulate
    from rcbf.core.config import Scenario
    from rcbf.views import recording

    os.makedirs(out_dir, exist_ok=True)
    written = []
    for case, dist in (("no_disturbance", "none"), ("disturbance", "paper")):
        runs = [(f"/{c}", tr) for c, tr in _runs("mujoco", dist, duration_s).items()]
        path = os.path.join(out_dir, f"paper-mujoco-{case}.rrd")
        recording.save_recording(path, runs, max_3d_frames=SHIPPED_3D_FRAMES, max_samples=SHIPPED_SAMPLES)
        written.append(path)
        print(f"rcbf: wrote {path}", file=sys.stderr)
    base = RunSpec(controller="rc-cbf", backend="mujoco", effects=ROBUSTNESS_EFFECT,
                   scenario=Scenario(disturbance="paper", duration_s=duration_s))
    runs = []
    for remedy in ROBUSTNESS_REMEDIES:
        print(f"rcbf: simulating rc-cbf on mujoco, delay 2 samples, remedy {remedy}", file=sys.stderr, flush=True)
        runs.append((f"/delay2-{remedy.replace('+', '-')}", simulate(base.replace(remedy=remedy))))
    path = os.path.join(out_dir, "robustness-delay2-mujoco.rrd")
    recording.save_recording(path, runs, max_3d_frames=SHIPPED_3D_FRAMES, max_samples=SHIPPED_SAMPLES)
    written.append(path)
    print(f"rcbf: wrote {path}", file=sys.stderr)
    return written


def cmd_recordings(args: argparse.Namespace) -> int:
    _check_duration(args.duration)
    check_output_folder("--out", args.out)
    for path in make_recordings(args.out, args.duration):
        print(path)
    return 0
