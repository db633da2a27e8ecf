"""Wall time of a 20 s RC-CBF run (linear or MuJoCo) alone and with a Rerun recording to a temporary .rrd (headless)."""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from rcbf.config import Scenario
from rcbf.recording import save_recording
from rcbf.runner import simulate

TARGET_OVERHEAD = 0.20  # recording may add at most 20 % to the run


def main(argv: list[str] | None = None) -> int:
    """Time ``repeats`` runs alone and ``repeats`` runs + recording; print medians and the overhead."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions of each case (median kept)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--max-3d-frames", type=int, default=2000)
    parser.add_argument("--backend", default="linear", choices=["linear", "mujoco"])
    args = parser.parse_args(argv)
    scenario = Scenario(controller="rc-cbf", disturbance="paper", duration_s=args.duration)

    simulate(scenario, backend=args.backend)  # warm-up: imports, first QP set-up
    with tempfile.TemporaryDirectory() as tmp:
        save_recording(Path(tmp) / "warm.rrd", [("/rc-cbf", simulate(scenario, backend=args.backend))])
        sim_s, both_s, rec_s, sim_cpu, rec_cpu, size = [], [], [], [], [], 0
        for i in range(args.repeats):  # interleaved, so background load affects both cases alike
            t0, c0 = time.perf_counter(), time.process_time()
            simulate(scenario, backend=args.backend)
            sim_s.append(time.perf_counter() - t0)
            sim_cpu.append(time.process_time() - c0)

            path = Path(tmp) / f"run{i}.rrd"
            t0 = time.perf_counter()
            traj = simulate(scenario, backend=args.backend)
            t1, c1 = time.perf_counter(), time.process_time()
            save_recording(path, [("/rc-cbf", traj)], max_3d_frames=args.max_3d_frames)
            t2 = time.perf_counter()
            rec_cpu.append(time.process_time() - c1)  # all threads, including Rerun's encoder
            both_s.append(t2 - t0)
            rec_s.append(t2 - t1)
            size = path.stat().st_size

    sim, both, rec = statistics.median(sim_s), statistics.median(both_s), statistics.median(rec_s)
    overhead = both / sim - 1.0
    print(f"backend: {args.backend}")
    print(f"steps: {traj.n_steps}  3D frames <= {args.max_3d_frames}  repeats: {args.repeats}")
    print(f"simulation alone:       {sim * 1e3:8.1f} ms (median)")
    print(f"simulation + recording: {both * 1e3:8.1f} ms (median)")
    print(f"recording alone:        {rec * 1e3:8.1f} ms (median), file {size / 1e6:.2f} MB")
    cpu = statistics.median(rec_cpu) / statistics.median(sim_cpu)
    print(f"CPU time (all threads): recording / simulation = {cpu:.3f}")
    print(f"ratio (run+rec)/run:    {both / sim:8.3f}  -> overhead {overhead * 100:.1f} %")
    verdict = "met" if overhead <= TARGET_OVERHEAD else "NOT met"
    print(f"target: overhead <= {TARGET_OVERHEAD * 100:.0f} %: {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
