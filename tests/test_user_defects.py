"""Defects a new user met (issue: one stepper and the API/README defects), each pinned by a test that failed before."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rcbf
import rcbf.gym  # noqa: F401
from rcbf.cli.main import main
from rcbf.core.config import ConfigError
from rcbf.core.metrics import SETTLE_FRACTION, compute_metrics


def test_rms_ess_note_blames_the_error_not_the_window_when_the_run_was_long_enough():
    # A PD whose error leaves the 5 % band at the start of every period (a 3 V kick for 0.1 s): it never
    # settles, and the run (4 periods) was long enough to tell. Before, the note blamed the window ("settled
    # only ... s before the end").
    class KickedPD:
        def step(self, obs):
            kick = 3.0 if (obs.t % 2.0) < 0.1 else 0.0
            return 39.125 * obs.e + kick

    traj = rcbf.simulate(controller=KickedPD(), duration_s=8.0)
    band = SETTLE_FRACTION * float(np.max(np.abs(traj.r)))
    last_out = int(np.nonzero(np.abs(traj.e) > band)[0][-1])
    n_period = round(traj.period_s / traj.ts)
    # Independent check: the error leaves the band within the last period, and is inside at the end.
    assert traj.n_steps - n_period <= last_out < traj.n_steps - 1
    m = compute_metrics(traj)
    assert m["rms_ess_deg"] is None
    assert "in each of the last three reference periods" in m["rms_ess_note"]
    assert "does not settle into the band" in m["rms_ess_note"]
    assert f"{last_out * traj.ts:.4g} s" in m["rms_ess_note"]


def test_rms_ess_note_of_a_short_run_says_the_run_is_short():
    m = compute_metrics(rcbf.simulate(controller="rc", duration_s=1.0))
    assert m["rms_ess_deg"] is None and "is too short to tell" in m["rms_ess_note"]


def test_paper_warns_of_voltages_beyond_the_amplifier(capsys):
    # Before: `rcbf paper` printed RC peaks of 148-458 V with no warning (`rcbf run` gave one).
    assert main(["paper", "--duration", "2", "--markdown", ""]) == 0
    err = capsys.readouterr().err
    assert "beyond the SRV02's +-10 V command range" in err


def test_the_env_refuses_rc_freeze_which_would_do_nothing():
    with pytest.raises(ValueError, match="rc-freeze"):
        gym.make("rcbf/SRV02-v0", remedy="rc-freeze")


def test_the_env_reads_a_csv_reference_once(tmp_path, monkeypatch):
    ref = tmp_path / "ref.csv"
    ref.write_text("r\n" + "\n".join(f"{0.5 * math.sin(2 * math.pi * k / 400):.17g}" for k in range(400)) + "\n")
    env = gym.make("rcbf/SRV02-v0", reference="csv", amplitude_rad=0.5, duration_s=0.5,
                   run_spec=rcbf.RunSpec(controller=None).replace(csv_path=str(ref), reference="csv"))
    env.reset(seed=1)
    ref.unlink()  # a reset must not read it again
    obs, _ = env.reset(seed=2)
    assert obs[2] == np.float32(0.0)  # r(0) of the sine
    for _ in range(3):
        obs, *_ = env.step(np.array([0.0], dtype=np.float32))
    assert obs[2] == pytest.approx(0.5 * math.sin(2 * math.pi * 3 / 400), abs=1e-6)


@pytest.mark.parametrize("remedy", ["margin", "predictive", "predictive+margin"])
def test_a_remedy_of_the_filter_without_a_filter_is_refused(remedy, capsys):
    # Before: `--remedy margin --filter none` ran as if no remedy had been asked for.
    assert main(["run", "--duration", "0.1", "--controller", "rc", "--remedy", remedy]) == 2
    err = capsys.readouterr().err
    assert f"--remedy {remedy.replace('predictive+margin', 'predictive+margin')}" in err and "--filter" in err


def test_a_remedy_of_the_controller_needs_no_filter():
    traj = rcbf.simulate(controller="rc", remedy="delay-rc", duration_s=0.1, effects={"delay_samples": 1})
    assert traj.n_steps == 20


def test_report_labels_user_code_by_file_name_not_path():
    from rcbf.robustness.results import controller_label

    assert controller_label("/home/me/work/ctl.py:MyPD", "cbf") == "ctl.py:MyPD+cbf"
    assert controller_label("/home/me/work/ctl.py:MyPD", "") == "ctl.py:MyPD"
    assert controller_label("rc", "") == "rc" and controller_label("rc", "sampled-cbf") == "rc+sampled-cbf"
    assert controller_label("mypkg.ctl:MyPD", "") == "mypkg.ctl:MyPD"


def test_the_sweep_csv_has_the_signed_max_error():
    from rcbf.robustness.sweep import result_columns

    assert "max_error_signed_deg" in result_columns()


USER_CONTROLLERS = '''
class FixedPD:
    """A PD with its own gains: made with no argument, it never sees the context."""

    def step(self, obs):
        return 10.0 * obs.e


class ContextPD:
    """A PD with the run's gains (ctx.gains)."""

    def __init__(self, ctx):
        self.kp = ctx.gains.kp

    def step(self, obs):
        return self.kp * obs.e
'''


def _sweep_file(tmp_path, controller: str, axis: str = "kp = [20.0, 30.0]", filters: str = "") -> Path:
    (tmp_path / "my_ctrl.py").write_text(USER_CONTROLLERS)
    path = tmp_path / "s.toml"
    path.write_text(f'[sweep]\nbackend = "linear"\nduration_s = 0.5\ncontrollers = ["{controller}"]\n{filters}'
                    f'\n[[grid]]\nparams = {{ {axis} }}\n')
    return path


def test_a_gain_axis_over_user_code_without_the_context_is_refused(tmp_path):
    from rcbf.robustness.scenarios import expand

    with pytest.raises(ConfigError, match=r"FixedPD, kp=20.0\): params kp would not reach the controller: it is "
                                          r"made without the context"):
        expand(_sweep_file(tmp_path, "my_ctrl.py:FixedPD"))


def test_a_gain_axis_reaches_user_code_that_takes_the_context(tmp_path):
    from rcbf.robustness.cases import run_case
    from rcbf.robustness.scenarios import expand

    cases = expand(_sweep_file(tmp_path, "my_ctrl.py:ContextPD"))
    rows = {c.get("params", {}).get("kp"): run_case(c) for c in cases}
    assert set(rows) == {None, 20.0, 30.0}
    # u = kp e: the larger gain commands the larger peak voltage (were kp lost, the rows would be identical).
    assert rows[30.0]["peak_u_V"] > rows[20.0]["peak_u_V"] > 0


def test_a_barrier_axis_without_a_filter_is_refused(tmp_path):
    from rcbf.robustness.scenarios import expand

    with pytest.raises(ConfigError, match=r"params lambda set the safety filter, and this case has none"):
        expand(_sweep_file(tmp_path, "pd", axis="lambda = [30.0, 60.0]", filters='filters = ["none"]\n'))


def test_a_remedy_with_no_delay_to_act_on_says_it_changed_nothing(tmp_path, capsys):
    # Before: --remedy predictive on a loop without a delay stage ran as the paper's filter, silently; a
    # calibrated twin's delay sits in its MJCF, inside the backend, where the remedy cannot see it.
    from rcbf.backends.mujoco.config import DEFAULT_MODEL_PATH

    twin = tmp_path / "twin.xml"
    twin.write_text(DEFAULT_MODEL_PATH.read_text().replace('<dcmotor name="motor"',
                                                          '<dcmotor name="motor" delay="0.005" nsample="60"'))
    assert main(["run", "--duration", "0.1", "--backend", "mujoco", "--model", str(twin),
                 "--remedy", "predictive+delay-rc"]) == 0
    err = capsys.readouterr().err
    assert "--remedy predictive changed nothing" in err and "--remedy delay-rc changed nothing" in err
    assert "5 ms, its motor's MJCF delay" in err and "--effect delay_samples=N" in err
    assert main(["run", "--duration", "0.1", "--remedy", "predictive", "--effect", "delay_samples=1"]) == 0
    assert "changed nothing" not in capsys.readouterr().err


def test_a_sweep_counts_the_cases_where_a_remedy_changed_nothing(tmp_path, capsys):
    # The sweep's counterpart of the test above: one note per idle remedy, with how many cases it covers (the
    # delayed cases are left out of the count; a sweep may cross a remedy with cases it cannot help).
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nbackend = "linear"\nduration_s = 0.05\ncontrollers = ["pd-cbf"]\n'
                    'remedies = ["predictive"]\n[[grid]]\neffects = { delay_samples = [1, 2] }\n')
    assert main(["sweep", str(path), "--workers", "1", "--out", str(tmp_path / "s.csv")]) == 0
    err = capsys.readouterr().err
    assert "--remedy predictive changed nothing" in err and "(in 1 of 3 cases)" in err
