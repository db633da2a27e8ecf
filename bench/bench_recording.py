"""What a Rerun recording adds to a run's wall time, on both backends and for several run lengths.

Every case times a run alone and a run followed by ``save_recording`` to a temporary .rrd (headless), the two
interleaved in every repeat so that background load affects both alike; medians are kept. The recording's
time is split into a fixed part and a part per control step by a least-squares line through the linear-backend
cases (their recordings differ only in length).

With ``--cli``, the same comparison is made end to end on ``rcbf run`` in a fresh process. There the recording
also pays for importing the Rerun SDK, but ``rcbf run --rerun`` does that, reads the MJCF and opens the file in
a child process while the run imports python-control and simulates (rcbf.cli.recorder): on a machine with a free
core, most of it does not add to the wall time. The CPU time of the process and its children is reported
beside the wall time, since the work is moved, not removed.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rcbf.builder import RunSpec, simulate
from rcbf.core.config import Scenario
from rcbf.views.recording import save_recording

TARGET_OVERHEAD = 0.20  # recording may add at most 20 % to the run
CASES = (("linear", 20.0), ("linear", 100.0), ("linear", 400.0), ("mujoco", 20.0))


def _time_case(backend: str, duration: float, repeats: int, max_frames: int, tmp: Path) -> dict:
    spec = RunSpec(controller="rc-cbf", backend=backend, scenario=Scenario(disturbance="paper", duration_s=duration))
    sim_s, rec_s, steps, size = [], [], 0, 0
    for i in range(repeats):
        t0 = time.perf_counter()
        simulate(spec)
        sim_s.append(time.perf_counter() - t0)
        traj = simulate(spec)
        path = tmp / f"{backend}-{duration:g}-{i}.rrd"
        t1 = time.perf_counter()
        save_recording(path, [("/rc-cbf", traj)], max_3d_frames=max_frames)
        rec_s.append(time.perf_counter() - t1)
        steps, size = traj.n_steps, path.stat().st_size
        path.unlink()
    sim, rec = statistics.median(sim_s), statistics.median(rec_s)
    return {"backend": backend, "duration": duration, "steps": steps, "sim": sim, "rec": rec, "size": size}


def _time_cli(backend: str, repeats: int, tmp: Path) -> dict[str, tuple[float, float]]:
    """Medians of ``rcbf run`` (20 s rc-cbf with the disturbance) without and with ``--rerun``: (wall, CPU) in s.

    CPU time is user + system of the process and every descendant it waited for (the recorder child).
    """
    base = [sys.executable, "-m", "rcbf", "run", "--controller", "rc-cbf", "--disturbance", "paper",
            "--backend", backend, "--json"]
    samples: dict[str, list[tuple[float, float]]] = {"plain": [], "rerun": []}
    for i in range(repeats):
        for key, cmd in (("plain", base), ("rerun", base + ["--rerun", str(tmp / f"cli{i}.rrd")])):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "PYTHONWARNINGS": "ignore"})
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            samples[key].append((wall, cpu))
    return {key: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for key, v in samples.items()}


def _verdict(overhead: float) -> str:
    return "met" if overhead <= TARGET_OVERHEAD else "NOT met"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions of each case (median kept)")
    parser.add_argument("--max-3d-frames", type=int, default=2000)
    parser.add_argument("--cli", action="store_true", help="also time `rcbf run` end to end in fresh processes")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1 (got {args.repeats})")

    warm = RunSpec(controller="rc-cbf", scenario=Scenario(disturbance="paper", duration_s=1.0))
    results = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for backend in ("linear", "mujoco"):  # imports, first QP set-up, first recording
            save_recording(tmp / "warm.rrd", [("/w", simulate(warm.replace(backend=backend)))])
        for backend, duration in CASES:
            print(f"timing {backend} {duration:g} s ...", file=sys.stderr, flush=True)
            results.append(_time_case(backend, duration, args.repeats, args.max_3d_frames, tmp))
        cli = {}
        if args.cli:
            for backend in ("linear", "mujoco"):
                print(f"timing rcbf run --backend {backend} ...", file=sys.stderr, flush=True)
                cli[backend] = _time_cli(backend, args.repeats, tmp)

    print(f"rc-cbf with the paper's disturbance, <= {args.max_3d_frames} 3D frames, median of {args.repeats}\n")
    print("| backend | simulated | steps | run alone | recording | file | overhead | target ≤ 20 % |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        overhead = r["rec"] / r["sim"]
        print(
            f"| {r['backend']} | {r['duration']:g} s | {r['steps']} | {r['sim'] * 1e3:.0f} ms | {r['rec'] * 1e3:.1f} ms"
            f" | {r['size'] / 1e6:.2f} MB | {overhead * 100:+.1f} % | {_verdict(overhead)} |"
        )
    lin = [r for r in results if r["backend"] == "linear"]
    steps = np.array([r["steps"] for r in lin], dtype=float)
    slope, fixed = np.polyfit(steps, [r["rec"] for r in lin], 1)
    sim_slope, _ = np.polyfit(steps, [r["sim"] for r in lin], 1)
    print(
        f"\nrecording = {fixed * 1e3:.1f} ms fixed + {slope * 1e6:.2f} µs per step; the linear run costs"
        f" {sim_slope * 1e6:.1f} µs per step, so the overhead tends to {slope / sim_slope * 100:.1f} % on long runs"
    )
    for backend, times in cli.items():
        (plain, plain_cpu), (rec, rec_cpu) = times["plain"], times["rerun"]
        overhead = rec / plain - 1.0
        print(
            f"rcbf run --backend {backend} (fresh process): {plain:.2f} s alone, {rec:.2f} s with --rerun:"
            f" {overhead * 100:+.1f} % wall time ({_verdict(overhead)}); CPU time {plain_cpu:.2f} s ->"
            f" {rec_cpu:.2f} s ({(rec_cpu / plain_cpu - 1.0) * 100:+.0f} %)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
