"""The Python API: the README's example runs as written, results say what ran, runs are deterministic, and the
velocity barrier holds with the position barrier."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import rcbf
from rcbf.cli.main import main
from rcbf.core.config import PlantParams

README = Path(__file__).resolve().parents[1] / "README.md"
TS = 0.005


def test_the_readme_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    text = README.read_text()
    section = text[text.index("## Python API"):]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "README.md", "exec"), {"__name__": "readme_example"})
    out = capsys.readouterr().out
    printed = eval(out.strip().splitlines()[-1])  # the example prints one dict of metrics
    assert set(printed) >= {"max_error_deg", "max_violation_rad"} and math.isfinite(printed["max_error_deg"])
    assert (tmp_path / "my_run.rrd").stat().st_size > 0


def test_json_says_what_ran(capsys):
    assert main(["run", "--duration", "0.5", "--controller", "pd", "--filter", "sampled-cbf", "--omega-max", "9",
                 "--effect", "noise_rad=1e-4", "--seed", "3", "--kp", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["settings"]
    assert (s["controller"], s["filter"], s["backend"], s["seed"]) == ("pd", "sampled-cbf", "linear", 3)
    assert s["effects"] == {"noise_rad": 1e-4} and s["gains"]["kp"] == 30.0
    assert s["cbf"]["omega_max_rad_s"] == 9.0 and s["rcbf_version"] == rcbf.__version__
    assert {"diverged", "steps_run", "rms_ess_window_s", "max_violation_sampled_rad"} <= set(out)


def test_identical_runs_differ_only_in_their_timing(capsys):
    args = ["run", "--duration", "1", "--effect", "noise_rad=1e-3", "--json"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    second = json.loads(capsys.readouterr().out)
    assert first.pop("timing") and second.pop("timing")
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)


def test_a_trajectory_judges_safety_by_its_own_limit():
    # No filter and no hand-built metadata: the safe set travels with the trajectory.
    traj = rcbf.simulate(controller="rc", reference="cosine", duration_s=4.0, theta_max_rad=1.14)
    m = rcbf.compute_metrics(traj)
    assert traj.theta_max_rad == 1.14
    peak = max(np.max(np.abs(traj.theta_hold_min)), np.max(np.abs(traj.theta_hold_max)), np.max(np.abs(traj.theta)))
    assert m["max_violation_rad"] == pytest.approx(peak - 1.14, abs=1e-15)
    assert m["max_violation_rad"] > 0.5  # the unfiltered RC's transient after t = 2 s


# The velocity barrier h = omega_max - omega has relative degree 1. With the input held over [t_k, t_k + Ts),
# omega(Ts) = a omega_k + (1 - a) K u (a = exp(-Ts/tau)); on the barrier's boundary the CBF row allows
# K u = omega + tau lambda_w (omega_max - omega), which gives h(Ts) = h(0) (1 - (1 - a) tau lambda_w) >= 0 whenever
# (1 - a) tau lambda_w <= 1: then |omega| <= omega_max holds at every sample exactly (and between them, omega
# being monotone over a hold). The position barrier holds at the samples to within one hold of travel, which
# the velocity limit bounds by omega_max Ts.
#
# The two barriers are compatible (their QP rows never cross) when lambda_w >= lambda / 2: near the lower position
# limit the position barrier asks omega' >= -2 lambda omega - lambda^2 (theta + theta_max), the velocity barrier
# allows omega' <= lambda_w (omega_max - omega), and on the states the position barrier keeps (omega >=
# -lambda (theta + theta_max)) the first never exceeds the second if lambda <= 2 lambda_w (continuous-time
# argument; README, "Safety constraints"). Slower velocity poles can conflict: pinned below.
PLANT = PlantParams()
LAMBDA_W_EXACT = 1.0 / ((1.0 - math.exp(-TS / PLANT.tau)) * PLANT.tau)  # 219 1/s for the SRV02


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    controller=st.sampled_from(["rc", "pd"]),
    reference=st.sampled_from(["sine", "cosine", "triangle", "trapezoid", "paper"]),
    amplitude=st.floats(0.3, 1.4),
    omega_max=st.floats(1.0, 15.0),
    lam=st.floats(10.0, 150.0),
    ratio=st.floats(0.5, 4.0),
)
@example(controller="rc", reference="cosine", amplitude=1.3, omega_max=8.0, lam=65.0, ratio=1.0)
def test_velocity_and_position_barriers_hold_at_the_samples(controller, reference, amplitude, omega_max, lam, ratio):
    lam_w = min(ratio * lam, LAMBDA_W_EXACT)
    traj = rcbf.simulate(controller=controller, filter="cbf", reference=reference, amplitude_rad=amplitude,
                         duration_s=4.0, lambda_=lam, omega_max_rad_s=omega_max, lambda_omega=lam_w)
    assert int(np.count_nonzero(traj.qp_infeasible)) == 0
    assert float(np.max(np.abs(traj.omega))) <= omega_max * (1 + 1e-12) + 1e-9  # QP tolerance 1e-9 V x K
    assert float(np.max(np.abs(traj.theta))) - traj.theta_max_rad <= omega_max * TS + 1e-12


def test_slow_velocity_pole_can_conflict_with_the_position_barrier():
    # Hypothesis found this with lambda_w = 5 < lambda/2 = 10.5: near a limit at 2 rad/s the position barrier
    # needs more braking than the velocity barrier's slow pole allows; those steps are reported infeasible.
    traj = rcbf.simulate(controller="rc", filter="cbf", reference="sine", amplitude_rad=1.25, duration_s=4.0,
                         lambda_=21.0, omega_max_rad_s=3.0, lambda_omega=5.0)
    assert int(np.count_nonzero(traj.qp_infeasible)) > 0


def test_sampled_cbf_keeps_the_velocity_limit_between_samples():
    traj = rcbf.simulate(controller="rc", filter="sampled-cbf", reference="cosine", amplitude_rad=1.3,
                         duration_s=4.0, omega_max_rad_s=6.0)
    m = rcbf.compute_metrics(traj)
    assert m["max_omega_violation_rad_s"] <= 1e-9 and m["max_violation_rad"] <= 1e-9
    assert m["qp_infeasible"] == 0


def test_the_readme_scenario_example_is_valid_and_runs(tmp_path, capsys):
    from rcbf.robustness.scenarios import expand

    text = README.read_text()
    block = re.search(r"```toml\n(.*?)```", text[text.index("## Scenario files"):], re.S).group(1)
    path = tmp_path / "example.toml"
    path.write_text(block.replace('backend = "mujoco"', 'backend = "linear"').replace("backlash_rad = ", "_b = ")
                    .replace(', _b = ["default", 0.0087]', "")
                    .replace('physics_dt_s = "auto"', ""))  # a MuJoCo option
    cases = expand(path)
    # 2 controllers x 2 remedies, nominal + 2 delays; 3 lambdas x 2 filters x 2 remedies; 4 random x 2 x 2;
    # the first seed only for the nominal block
    assert len(cases) == 2 * 2 * 1 + 2 * 2 * 2 * 2 + 3 * 2 * 2 * 2 + 4 * 2 * 2 * 2
    assert all(c.get("params", {}).get("theta_max") == 1.1 for c in cases)
    out = tmp_path / "out.csv"
    small = tmp_path / "small.toml"
    small.write_text(path.read_text().replace("duration_s = 4.0", "duration_s = 0.2"))
    assert main(["sweep", str(small), "--workers", "2", "--out", str(out)]) == 0
    assert "cases run" in capsys.readouterr().out
