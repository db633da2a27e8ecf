"""Benchmark of rcbf calibrate against servos it does not know; writes docs/calibration-results.md.

Every number in that file comes from one run of this script (nothing typed by hand). Three cases, each a true
servo from rcbf.calibration.truth (the shipped MJCF with a 1.4x load, 1.3x damping, 0.85 amplifier gain,
Coulomb friction 0.025 N m and a one-sample, 5 ms, input delay in the drive), simulated at the fine 0.1 ms physics step
(Coulomb friction's soft constraint depends on the step) and read through the 4096-count encoder:

1. **five parameters** (K_scale, damping, coulomb, delay, gear_stiffness) of a servo with a compliant gear
   (5 N m/rad), fitted to `rcbf experiment`'s 40 s plan: the timing case (target: at most 2 minutes on this
   2-core machine); validated on a held-out closed-loop run (the paper's PD-CBF tracking its reference, 10 s):
   calibrated vs shipped model.
2. **gear play**: K_scale, damping, coulomb, delay and backlash of the servo with 0.35 deg of play (20 s),
   simulated at 0.05 ms instead (PLAY_TRUTH_DT_S).
3. **out of family**: a Stribeck friction curve (friction above the Coulomb level at low speed) that no --fit
   parameter can express: the report must call the residual structured.

The load's inertia is set to its known value in every case (voltage and angle fix only ratios to the inertia:
docs/calibration.md).

    python bench/calibration_bench.py [--out docs/calibration-results.md] [--skip-backlash]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from rcbf.backends.mujoco.srv02 import MODEL_PATH, PHYSICS_DT_S
from rcbf.builder import RunSpec, build
from rcbf.calibration.calibrate import FitSettings, calibrate, replay_rms
from rcbf.calibration.experiment import ExperimentSettings, design_experiment, run_plan
from rcbf.calibration.measured import read_measured, write_measured
from rcbf.calibration.params import PARAMS, lumped_plant, write_model
from rcbf.calibration.truth import PLAY_TRUTH_DT_S, StribeckMujoco, write_truth
from rcbf.core.config import Scenario

ENCODER = {"encoder_cpr": 4096}
STIFFNESS_NM_PER_RAD = 5.0
FIVE = ("K_scale", "damping", "coulomb", "delay", "gear_stiffness")
PLAY = ("K_scale", "damping", "coulomb", "delay", "backlash")
STRIBECK = ("K_scale", "damping", "coulomb")
DURATION_S, HELD_OUT_S = 40.0, 10.0
# Gear play's case on half the data: its replay steps at 0.2 ms with a lead-in (about 6x the rigid work), and
# 40 s of it took over 10 minutes on this machine.
PLAY_DURATION_S = 20.0


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _data(folder: Path, truth, name: str, duration_s: float,
          truth_dt_s: float = PHYSICS_DT_S) -> tuple[list, list]:
    """The experiment and the held-out run of ``truth`` (simulated at ``truth_dt_s``), written as measured-run
    CSVs and read back."""
    plan = design_experiment(lumped_plant(MODEL_PATH), ExperimentSettings(duration_s=duration_s))
    traj = run_plan(plan, "mujoco", truth.model_path, {**truth.effects, **ENCODER}, physics_dt_s=truth_dt_s)
    write_measured(folder / f"{name}-exp.csv", **truth.columns(traj, 4096))
    held = build(RunSpec(controller="pd-cbf", backend="mujoco",
                         backend_options={"model_path": truth.model_path, "physics_dt_s": truth_dt_s},
                         effects={**truth.effects, **ENCODER},
                         scenario=Scenario(duration_s=HELD_OUT_S))).simulate()
    write_measured(folder / f"{name}-held.csv", **truth.columns(held, 4096))
    return [read_measured(folder / f"{name}-exp.csv")], [read_measured(folder / f"{name}-held.csv")]


def _fit(runs, fit, fixed):
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    res, rp = calibrate(runs, str(MODEL_PATH), FitSettings(fit=fit, fixed=fixed), _say)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rp.close()
    return res, wall, cpu, load


def _table(res, truth, fit) -> list[str]:
    lines = ["| parameter | unit | true | start | fitted | 95 % interval | error | inside |",
             "|---|---|---|---|---|---|---|---|"]
    for n in fit:
        v, h, tv = res.values[n], res.half_width[n], truth.values[n]
        lines.append(f"| {n} | {PARAMS[n].unit} | {tv:.5g} | {res.initial[n]:.5g} | {v:.5g} | "
                     f"[{v - h:.5g}, {v + h:.5g}] | {100 * (v - tv) / tv:+.2f} % | "
                     f"{'yes' if abs(v - tv) <= h else '**no**'} |")
    return lines


def _summary(res, wall, cpu, load, fit) -> list[str]:
    verdict = ("structured, not noise" if res.structured else
               "at the measurement floor (the report's test: RMS within 1.5x the floor, or white)")
    out = [f"- residual RMS {res.rms_rad:.3g} rad (encoder floor q/sqrt(12) = {res.noise_floor_rad:.3g} rad): "
           f"{verdict}; whiteness p = {res.whiteness_p:.2g}",
           f"- fit: {len(fit)} parameters, {res.iterations} iterations, {wall:.0f} s wall time, {cpu:.0f} s CPU "
           f"({os.cpu_count()} cores shared with other work; load average {load:.1f} at the start), physics step "
           f"{res.physics_dt_s:g} s"]
    out += [f"- warning: {w}" for w in res.warnings()]
    return out


def _validation(folder: Path, val, fit, res, fixed) -> tuple[str, float]:
    model = write_model(folder / "cal.xml", MODEL_PATH, {**fixed, **{n: res.values[n] for n in fit}})
    rms_cal, r1 = replay_rms(val, str(model))
    rms_ship, r2 = replay_rms(val, str(MODEL_PATH))
    r1.close()
    r2.close()
    ratio = rms_ship / rms_cal
    return (f"- held-out closed-loop run (PD-CBF, paper reference, {HELD_OUT_S:g} s): RMS calibrated "
            f"{rms_cal:.3g} rad, shipped {rms_ship:.3g} rad: **{ratio:.0f}x smaller** (target: at least 5x)", ratio)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docs/calibration-results.md")
    ap.add_argument("--skip-backlash", action="store_true", help="leave out the gear-play case (~10 min)")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp())
    lines = ["# Calibration results", "",
             f"Generated by `python bench/calibration_bench.py` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})"
             "; every number below is from that run. True servos: rcbf.calibration.truth (the shipped MJCF with "
             "a 1.4x load, set as known; damping x1.3; amplifier gain 0.85; Coulomb friction 0.025 N m; a 5 ms "
             "input delay, the drive's one-sample delay stage), simulated at a 0.1 ms physics step (the gear-play "
             f"servo at {PLAY_TRUTH_DT_S * 1e3:g} ms, a step neither of its replays uses), read through "
             "the 4096-count encoder; experiment: "
             f"`rcbf experiment`'s {DURATION_S:g} s plan.", ""]

    # 1. Five parameters of a compliant-gear servo: the timing case.
    (folder / "k").mkdir()
    truth = write_truth(folder / "k", backlash=False, stiffness_Nm_per_rad=STIFFNESS_NM_PER_RAD)
    runs, val = _data(folder, truth, "k", DURATION_S)
    fixed = {"J_load": truth.values["J_load"]}
    res, wall, cpu, load = _fit(runs, FIVE, fixed)
    valid, _ = _validation(folder, val, FIVE, res, fixed)
    lines += [f"## 1. Five parameters (the timing case), compliant gear ({STIFFNESS_NM_PER_RAD:g} N m/rad), "
              f"{DURATION_S:g} s", "",
              *_table(res, truth, FIVE), "", *_summary(res, wall, cpu, load, FIVE), valid,
              f"- timing target (5 parameters, {DURATION_S:g} s, at most 120 s): "
              f"{'met' if wall <= 120 else '**not met**'} in wall time ({wall:.0f} s at load average {load:.1f} on "
              f"{os.cpu_count()} cores), CPU time {cpu:.0f} s", ""]

    # 2. Gear play.
    if not args.skip_backlash:
        (folder / "b").mkdir()
        truth = write_truth(folder / "b", backlash=True)
        runs, val = _data(folder, truth, "b", PLAY_DURATION_S, PLAY_TRUTH_DT_S)
        res, wall, cpu, load = _fit(runs, PLAY, fixed)
        valid, _ = _validation(folder, val, PLAY, res, fixed)
        lines += [f"## 2. Gear play ({math.degrees(truth.values['backlash']):.2f} deg), {PLAY_DURATION_S:g} s", "",
                  *_table(res, truth, PLAY), "", *_summary(res, wall, cpu, load, PLAY), valid, ""]
    else:
        lines += ["## 2. Gear play: not run in this generation (--skip-backlash; see docs/calibration.md, \"Gear "
                  "play\")", ""]

    # 3. Stribeck friction: out of the model's family.
    (folder / "s").mkdir()
    truth = write_truth(folder / "s", backlash=False)
    import mujoco

    import rcbf.backends.mujoco.backend as backend_module

    backend_module.mujoco = StribeckMujoco(mujoco)
    try:
        runs, _ = _data(folder, truth, "s", 12.0)
    finally:
        backend_module.mujoco = mujoco
    set_too = {**fixed, "delay": truth.values["delay"]}
    res, wall, cpu, load = _fit(runs, STRIBECK, set_too)
    lines += ["## 3. Out of family: Stribeck friction (12 s)", "",
              "The true servo's friction rises above the Coulomb level at low speed (rcbf.calibration.truth."
              "StribeckMujoco); the model has viscous and Coulomb friction only.", "",
              *_table(res, truth, STRIBECK), "", *_summary(res, wall, cpu, load, STRIBECK),
              f"- the report says: {'the residual is structured, not noise' if res.structured else '**noise**'}",
              ""]
    text = "\n".join(lines)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        f.write(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
