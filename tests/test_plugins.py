"""User code through the command line and the run builder: controllers and filters by FILE.py:NAME or module:NAME."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rcbf.builder import RunSpec, simulate
from rcbf.cli.main import main
from rcbf.core.config import ConfigError, Scenario
from rcbf.core.loop import RunError
from rcbf.views.trace import read_trace_csv

USER_CODE = '''
import math


class FeedForwardPID:
    """A PD with velocity feed-forward of the reference, built from the run's context."""

    signals = ("r_dot",)

    def __init__(self, ctx):
        self.ts, self.K = ctx.ts, ctx.plant.K
        self.kp, self.kd = 30.0, 0.8
        self.reset()

    def reset(self):
        self.e_prev, self.r_prev, self.r_dot = 0.0, None, 0.0

    def step(self, obs):
        self.r_dot = 0.0 if self.r_prev is None else (obs.r - self.r_prev) / self.ts
        self.r_prev = obs.r
        u = self.kp * obs.e + self.kd * (obs.e - self.e_prev) / self.ts + self.r_dot / self.K
        self.e_prev = obs.e
        return u


def make_zero():
    return Zero()


class Zero:
    def step(self, obs):
        return 0


class NoStep:
    pass


class Words:
    def step(self, obs):
        return "five volts"


class Breaks:
    def step(self, obs):
        if obs.k == 50:
            raise ZeroDivisionError("the user's bug")
        return 0.0


class Halve:
    """A user safety filter: half of the nominal voltage (returned as a plain float)."""

    def filter(self, u_nom, obs):
        return 0.5 * u_nom
'''


@pytest.fixture()
def user_file(tmp_path: Path) -> Path:
    path = tmp_path / "my_controllers.py"
    path.write_text(textwrap.dedent(USER_CODE))
    return path


def _run(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(["run", "--duration", "1", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_user_controller_by_file_with_context_runs_and_says_what_ran(user_file, tmp_path, capsys):
    trace = tmp_path / "t.csv"
    code, out, err = _run(["--controller", f"{user_file}:FeedForwardPID", "--filter", "cbf", "--reference", "sine",
                           "--trace", str(trace), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert result["settings"]["controller"] == f"{user_file}:FeedForwardPID"
    assert result["settings"]["filter"] == "cbf"
    # The controller's own computation, checked independently at one step from the trace: u_nom = kp e +
    # kd (e - e_prev)/Ts + r_dot/K with r_dot the backward difference of r.
    tr = read_trace_csv(trace)
    k = 100
    r_dot = (tr["r"][k] - tr["r"][k - 1]) / 0.005
    expected = 30.0 * tr["e"][k] + 0.8 * (tr["e"][k] - tr["e"][k - 1]) / 0.005 + r_dot / 1.74
    assert tr["u_nom"][k] == pytest.approx(expected, rel=1e-12)


def test_user_controller_as_factory_without_arguments(user_file, capsys):
    code, out, err = _run(["--controller", f"{user_file}:make_zero", "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["peak_u_V"] == 0.0  # an int 0 is a number of volts


def test_user_controller_by_module_name(user_file, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(user_file.parent))
    code, out, err = _run(["--controller", "my_controllers:Zero", "--json"], capsys)
    assert code == 0, err


def test_user_filter_by_file(user_file, tmp_path, capsys):
    trace = tmp_path / "t.csv"
    code, out, err = _run(["--controller", "pd", "--filter", f"{user_file}:Halve", "--trace", str(trace)], capsys)
    assert code == 0, err
    tr = read_trace_csv(trace)
    np.testing.assert_array_equal(tr["u"], 0.5 * tr["u_nom"])


@pytest.mark.parametrize("ref, fragment", [
    ("{dir}/nope.py:Zero", "not found"),
    ("{file}:Nothing", "has no Nothing"),
    ("{file}:NoStep", "step()"),
    ("no_such_module_xyz:Zero", "module no_such_module_xyz not found"),
    ("{file}:", "FILE.py:NAME"),
])
def test_bad_user_controller_is_one_line_exit_2_and_no_file(user_file, tmp_path, capsys, ref, fragment):
    ref = ref.format(dir=tmp_path, file=user_file)
    trace = tmp_path / "t.csv"
    code, out, err = _run(["--controller", ref, "--trace", str(trace)], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and fragment in lines[0] and "Traceback" not in err, err
    assert ref.split(":")[0] in lines[0] or "module" in lines[0]
    assert not trace.exists() and not out


def test_step_returning_words_is_bad_input(user_file, tmp_path, capsys):
    trace = tmp_path / "t.csv"
    code, out, err = _run(["--controller", f"{user_file}:Words", "--trace", str(trace)], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and f"{user_file}:Words" in lines[0] and "not a number" in lines[0]
    assert not trace.exists()


def test_exception_in_step_keeps_the_steps_before_it(user_file, tmp_path, capsys):
    trace = tmp_path / "t.csv"
    code, out, err = _run(["--controller", f"{user_file}:Breaks", "--trace", str(trace), "--json"], capsys)
    assert code == 1
    error = [line for line in err.strip().splitlines() if line.startswith("rcbf: error")]
    assert len(error) == 1 and "step 50" in error[0] and "ZeroDivisionError: the user's bug" in error[0]
    assert len(read_trace_csv(trace)["t"]) == 50
    assert json.loads(out)["steps_run"] == 50


def test_remedy_from_the_command_line(capsys):
    code, out, err = _run(["--controller", "rc-cbf", "--effect", "delay_samples=2", "--remedy", "predictive+margin",
                           "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["settings"]["remedy"] == "predictive+margin"
    code, _, err = _run(["--remedy", "magic"], capsys)
    assert code == 2 and "--remedy" in err


def test_alias_and_explicit_filter_conflict_is_refused(capsys):
    code, _, err = _run(["--controller", "rc-cbf", "--filter", "none"], capsys)
    assert code == 2 and "--controller rc-cbf already means --filter cbf" in err


def test_python_api_takes_an_instance_a_class_or_a_factory(user_file):
    import importlib.util

    spec = importlib.util.spec_from_file_location("user_mod", user_file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    scen = Scenario(duration_s=0.5)
    for ctrl in (mod.Zero(), mod.Zero, mod.make_zero, mod.FeedForwardPID):
        traj = simulate(RunSpec(controller=ctrl, scenario=scen))
        assert traj.n_steps == 100
    traj = simulate(RunSpec(controller=mod.FeedForwardPID, scenario=scen))
    assert "r_dot" in traj.signals and traj.signals["r_dot"].shape == (100,)
    with pytest.raises(RunError) as info:
        simulate(RunSpec(controller=mod.Breaks, scenario=scen))
    assert info.value.step == 50 and info.value.trajectory.n_steps == 50
    with pytest.raises(ConfigError, match="step"):
        simulate(RunSpec(controller=mod.NoStep, scenario=scen))


def test_console_script_runs_user_code(user_file, tmp_path):
    res = subprocess.run([sys.executable, "-m", "rcbf", "run", "--duration", "0.5", "--controller",
                          f"{user_file}:FeedForwardPID", "--json"], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert math.isfinite(json.loads(res.stdout)["max_error_deg"])
