"""The redesign changed no trajectory: the same 40 runs on this code and on the last commit before it, bit for bit.

Run: .venv/bin/python bench/bitwise_regression.py [--against 330bafc]
The commit's code is checked out in a temporary git worktree and run with its own API (rcbf.runner.simulate,
rcbf.cases.simulate_with_effects); this code runs the same cases through rcbf.builder.RunSpec. Every array of
every run is compared exactly (qp_time_s, a wall-clock timing, excepted). The cases: the paper's four
controllers with and without its disturbance on both backends, the Simulink-filtered PD rows, five reference
shapes beyond theta_max, input bounds, lambda = 264, a 2-sample delay with four remedies, and ten effects (MuJoCo
model edits and loop effects, seeded noise). About a minute.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BACKLASH = 0.004363323129985824  # 0.25 deg
EFFECT_CASES = [
    ("backlash", {"backlash_rad": BACKLASH}, "mujoco"),
    ("stiff", {"gear_stiffness_Nm_per_rad": 20.0}, "mujoco"),
    ("noise", {"noise_rad": 0.005}, "linear"),
    ("realistic", {"encoder_cpr": 4096, "velocity": "diff", "delay_samples": 1, "voltage_limit_V": 10.0}, "mujoco"),
    ("observer", {"velocity": "observer", "encoder_cpr": 1024}, "linear"),
    ("filtered", {"velocity": "filtered"}, "linear"),
    ("mismatch_lin", {"K_scale": 1.2, "tau_scale": 1.3}, "linear"),
    ("mismatch_mj", {"K_scale": 1.2, "tau_scale": 1.3}, "mujoco"),
    ("coulomb_induct", {"coulomb_Nm": 0.02, "inductance_H": 1e-3, "cogging_Nm": 1e-3}, "mujoco"),
    ("bar", {"load": "bar"}, "mujoco"),
]
REMEDIES = ("none", "predictive", "rc-freeze", "margin", "predictive+delay-rc+margin")
REFERENCES = ("sine", "cosine", "triangle", "trapezoid", "smooth-square")

# The same cases in the old API, run inside the old commit's worktree.
OLD = f'''
import sys, numpy as np
from dataclasses import replace
from rcbf.config import Scenario, ControllerParams, CBFParams
from rcbf.runner import simulate
from rcbf.cases import simulate_with_effects
out = {{}}
def put(name, traj):
    for k, v in traj.arrays().items():
        out[name + "|" + k] = v
for be in ("linear", "mujoco"):
    for dist in ("none", "paper"):
        for c in ("pd", "pd-cbf", "rc", "rc-cbf"):
            put(f"paper/{{be}}/{{dist}}/{{c}}", simulate(Scenario(controller=c, disturbance=dist), backend=be,
                mujoco_kwargs={{"physics_dt_s": 1e-4}} if be == "mujoco" else None))
ctrl = replace(ControllerParams(), pd_filter_s=0.005)
for c in ("pd", "pd-cbf"):
    put(f"simulink/{{c}}", simulate(Scenario(controller=c), controller=ctrl))
for ref in {REFERENCES!r}:
    put(f"ref/{{ref}}", simulate(Scenario(controller="rc-cbf", reference=ref, amplitude_rad=1.25, duration_s=6)))
put("bounds", simulate(Scenario(controller="rc-cbf", duration_s=6), cbf=CBFParams(u_min_V=-10, u_max_V=10)))
put("lambda264", simulate(Scenario(controller="rc-cbf", reference="cosine", amplitude_rad=1.16, duration_s=6),
    cbf=CBFParams(lambda_=264)))
sc = Scenario(controller="rc-cbf", disturbance="paper", duration_s=6)
for rem in {REMEDIES!r}:
    put(f"delay2/{{rem}}", simulate_with_effects(sc, {{"delay_samples": 2}}, rem))
for name, fx, be in {EFFECT_CASES!r}:
    put(f"fx/{{name}}", simulate_with_effects(sc, fx, "none", backend=be, seed=3))
np.savez(sys.argv[1], **out)
'''


def new_cases() -> dict:
    from rcbf.builder import RunSpec
    from rcbf.core.config import CBFParams, ControllerParams, Scenario

    cases = {}
    for be in ("linear", "mujoco"):
        for dist in ("none", "paper"):
            for c in ("pd", "pd-cbf", "rc", "rc-cbf"):
                cases[f"paper/{be}/{dist}/{c}"] = RunSpec(controller=c, backend=be, scenario=Scenario(disturbance=dist))
    for c in ("pd", "pd-cbf"):
        cases[f"simulink/{c}"] = RunSpec(controller=c, gains=ControllerParams(pd_filter_s=0.005))
    for ref in REFERENCES:
        cases[f"ref/{ref}"] = RunSpec(controller="rc-cbf",
                                      scenario=Scenario(reference=ref, amplitude_rad=1.25, duration_s=6))
    cases["bounds"] = RunSpec(controller="rc-cbf", scenario=Scenario(duration_s=6),
                              cbf=CBFParams(u_min_V=-10, u_max_V=10))
    cases["lambda264"] = RunSpec(controller="rc-cbf", cbf=CBFParams(lambda_=264),
                                 scenario=Scenario(reference="cosine", amplitude_rad=1.16, duration_s=6))
    sc = Scenario(disturbance="paper", duration_s=6)
    for rem in REMEDIES:
        cases[f"delay2/{rem}"] = RunSpec(controller="rc-cbf", backend="mujoco", scenario=sc,
                                         effects={"delay_samples": 2}, remedy=rem)
    for name, fx, be in EFFECT_CASES:
        cases[f"fx/{name}"] = RunSpec(controller="rc-cbf", backend=be, scenario=sc, effects=fx, seed=3)
    # MuJoCo at the old default step, given explicitly: the new default (auto) changes MuJoCo trajectories, as
    # intended; an explicit 1e-4 must stay bit for bit.
    return {k: (v.replace(physics_dt_s=1e-4) if v.backend == "mujoco" else v) for k, v in cases.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--against", default="330bafc", help="the commit to compare with (old API)")
    args = ap.parse_args()
    from rcbf.builder import simulate

    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), args.against],
                       check=True, capture_output=True)
        try:
            old_file = Path(tmp) / "old.npz"
            env = {**os.environ, "PYTHONPATH": str(tree)}
            subprocess.run([sys.executable, "-c", OLD, str(old_file)], check=True, cwd=tree, env=env)
            old = np.load(old_file)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=True)
        differing = 0
        cases = new_cases()
        for name, spec in cases.items():
            arrays = simulate(spec).arrays()
            cols = [k.split("|", 1)[1] for k in old.files if k.split("|", 1)[0] == name]
            diff = [c for c in cols if c != "qp_time_s" and not np.array_equal(old[f"{name}|{c}"], arrays[c])]
            differing += bool(diff)
            print(f"{'same' if not diff else 'DIFFERENT':<10}{name:<36}{len(cols) - 1} arrays"
                  + (f"  {', '.join(diff)}" if diff else ""))
    print(f"{len(cases) - differing} of {len(cases)} runs bit for bit identical to {args.against}")
    return 1 if differing else 0


if __name__ == "__main__":
    raise SystemExit(main())
