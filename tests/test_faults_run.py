"""Faults, round two, on the run path: signals keep the run, NaN never reads as safe, inputs are range-checked in
one place, outputs never alias inputs, user code's failures and prints are named and kept off stdout.

Each test is a regression test for an item of the fault hunt (README, "Reliability"); each failed on the code
before it. (Sweeps and reports: tests/test_sweep_faults.py.)
"""

from __future__ import annotations

import glob
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rcbf.cli.main import main
from rcbf.core.metrics import compute_metrics
from rcbf.core.trajectory import Trajectory
from rcbf.views.trace import read_trace_csv

USER_CODE = '''
import sys
import numpy as np
from rcbf import FilterResult

print("hello at import")

class PD:
    def step(self, obs):
        return 39.125 * obs.e

class Printer:
    def step(self, obs):
        print("hello from step")
        return 39.125 * obs.e

class Exit3:
    def step(self, obs):
        if obs.k == 10:
            sys.exit(3)
        return 1.0

class PushThenNaN:
    """10 V for 300 steps (the shaft leaves the safe set), then NaN."""
    def __init__(self, value=float("nan")):
        self.value = value
    def step(self, obs):
        return self.value if obs.k >= 300 else 10.0

class Float32NaN:
    def step(self, obs):
        return np.float32("nan") if obs.k >= 5 else np.float32(0.0)

class Inf:
    def step(self, obs):
        return float("inf")

class ResetRaises:
    def reset(self):
        raise RuntimeError("reset broke")
    def step(self, obs):
        return 0.0

class MissingSignal:
    signals = ("nope",)
    def step(self, obs):
        return 0.0

class StringSignals:
    signals = "u_rc"
    u_rc = 0.0
    def step(self, obs):
        return 0.0

class NumberSignals:
    signals = 5
    def step(self, obs):
        return 0.0

class StrSignalValue:
    signals = ("s",)
    s = "text"
    def step(self, obs):
        return 0.0

class TupleOfStr:
    def filter(self, u, obs):
        return ("abc",)

class ResultOfStr:
    def filter(self, u, obs):
        return FilterResult("abc")

class ResultOfNone:
    def filter(self, u, obs):
        return FilterResult(None)

class BadStatus:
    def filter(self, u, obs):
        return FilterResult(u, status="solved") if obs.k == 3 else FilterResult(u)

class NaNFilter:
    def filter(self, u, obs):
        return float("nan") if obs.k == 7 else u
'''


@pytest.fixture
def user(tmp_path: Path) -> Path:
    path = tmp_path / "ctl.py"
    path.write_text(USER_CODE)
    return path


def _cli(*args: str, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rcbf", *args], capture_output=True, text=True, cwd=cwd, **kw)


def _no_part_files(folder: Path) -> bool:
    return not glob.glob(str(folder / ".*.part")) and not glob.glob(str(folder / "*.part"))


# ------------------------------------------------------------------------------------------------ signals


@pytest.mark.parametrize("signame, status", [("SIGTERM", 143), ("SIGHUP", 129)])
def test_sigterm_and_sighup_keep_the_run_like_ctrl_c(tmp_path, signame, status):
    # Before: SIGTERM (what `timeout` sends) ended with -15, no metrics, a hidden .part trace left behind.
    trace = tmp_path / "t.csv"
    proc = subprocess.Popen([sys.executable, "-m", "rcbf", "run", "--duration", "3000", "--trace", str(trace),
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    deadline = time.monotonic() + 60
    while not glob.glob(str(tmp_path / ".t.csv.*.part")) and time.monotonic() < deadline:
        time.sleep(0.05)  # the run has started once its trace exists
    time.sleep(0.5)
    proc.send_signal(getattr(signal, signame))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    metrics = json.loads(out)
    assert metrics["interrupted"] is True and metrics["interrupted_by"] == signame
    assert 0 < metrics["steps_run"] < metrics["n_planned"] == 600000
    rows = read_trace_csv(trace)
    assert rows["t"].size == metrics["steps_run"]
    assert f"({signame})" in err and "Traceback" not in err
    assert _no_part_files(tmp_path)


def test_sigterm_before_the_run_starts_exits_143_with_nothing_left(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "rcbf", "run", "--duration", "10", "--trace",
                             str(tmp_path / "t.csv")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.3)  # still importing
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    # -15 only if it came before Python set its handlers; 143 wherever it lands (also inside MuJoCo's import,
    # where a signal surfaces as "ImportError: initialization failed")
    assert proc.returncode in (143, -15), (proc.returncode, err)
    assert "Traceback" not in err
    assert _no_part_files(tmp_path)


# ------------------------------------------------------------------------------------------------ full disk


def _small_disk() -> None:
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (16 * 1024, 16 * 1024))


def test_a_full_disk_at_the_traces_last_write_keeps_the_metrics_and_names_the_flag(tmp_path):
    # Before: "[Errno 27/28] ..." with no flag, exit 1, metrics not printed.
    trace = tmp_path / "t.csv"
    res = _cli("run", "--duration", "2", "--trace", str(trace), "--json", preexec_fn=_small_disk)
    assert res.returncode == 1
    metrics = json.loads(res.stdout)
    assert metrics["steps_run"] == 400
    err = res.stderr.strip().splitlines()
    assert any(line.startswith(f"rcbf: error: --trace {trace}") for line in err), res.stderr
    assert not trace.exists() and _no_part_files(tmp_path)


# ------------------------------------------------------------------------------------------------ user code


def test_sys_exit_in_a_step_is_named_and_keeps_the_trace(user, tmp_path, capsys):
    # Before: exit 3, nothing on stdout or stderr, the trace discarded.
    trace = tmp_path / "t.csv"
    code = main(["run", "--duration", "1", "--controller", f"{user}:Exit3", "--trace", str(trace), "--json"])
    out, err = capsys.readouterr()
    assert code == 1
    assert json.loads(out)["steps_run"] == 10
    assert "at step 10" in err and "SystemExit: 3" in err and "Traceback" not in err
    assert read_trace_csv(trace)["t"].size == 10


@pytest.mark.parametrize("name, message", [
    ("ResetRaises", "reset() raised RuntimeError: reset broke"),
    ("MissingSignal", "its signals name nope"),
    ("StringSignals", "must be a tuple of attribute names"),
    ("NumberSignals", "must be a tuple of attribute names"),
    ("StrSignalValue", "its signal s is str"),
])
def test_a_broken_controller_is_one_line(user, capsys, name, message):
    code = main(["run", "--duration", "0.5", "--controller", f"{user}:{name}"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("rcbf: error")]
    assert code in (1, 2) and len(lines) == 1 and message in lines[0] and "Traceback" not in err, err


@pytest.mark.parametrize("name", ["TupleOfStr", "ResultOfStr", "ResultOfNone", "BadStatus"])
def test_a_filter_returning_no_voltage_is_one_line(user, capsys, name):
    code = main(["run", "--duration", "0.5", "--controller", "pd", "--filter", f"{user}:{name}"])
    err = capsys.readouterr().err
    assert code in (1, 2) and "--filter" in err and "Traceback" not in err, err
    assert "not a number of volts" in err or "not an integer" in err


def test_prints_in_user_code_stay_off_json(user, tmp_path):
    # Before: "hello at import" and "hello from step" went to stdout, corrupting --json.
    res = _cli("run", "--duration", "0.5", "--controller", f"{user}:Printer", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["steps_run"] == 100
    assert "hello at import" in res.stderr and res.stderr.count("hello from step") == 100


# ------------------------------------------------------------------------------------------------ NaN and inf


@pytest.mark.parametrize("filter_", ["none", "cbf"])
def test_a_nan_command_is_named_and_never_reads_as_safe(user, capsys, filter_):
    # Before: max_violation_rad 0.0 (max(0.0, nan)) while 282 steps were outside; with --filter cbf the NaN
    # became 0 V behind "QP failed its check".
    code = main(["run", "--duration", "2", "--controller", f"{user}:PushThenNaN", "--filter", filter_, "--json"])
    out, err = capsys.readouterr()
    metrics = json.loads(out)
    assert code == 1
    assert metrics["stop_reason"].startswith("non-finite: the controller returned a non-finite voltage (nan)")
    assert "at step 300" in metrics["stop_reason"] and metrics["steps_run"] == 300 and metrics["diverged"] is True
    if filter_ == "none":  # 10 V for 1.5 s takes the shaft far outside: both violations say so
        assert metrics["max_violation_rad"] > 1 and metrics["max_violation_sampled_rad"] > 1
    assert metrics["qp_fallback"] in (0, None)
    assert "cannot be trusted" in err


@pytest.mark.parametrize("name", ["Float32NaN", "Inf"])
def test_nan_and_inf_of_any_type_end_the_run(user, capsys, name):
    code = main(["run", "--duration", "0.5", "--controller", f"{user}:{name}", "--json"])
    metrics = json.loads(capsys.readouterr().out)
    assert code == 1 and metrics["stop_reason"].startswith("non-finite: the controller")


def test_a_nan_from_a_filter_names_the_filter(user, capsys):
    code = main(["run", "--duration", "0.5", "--controller", "pd", "--filter", f"{user}:NaNFilter", "--json"])
    metrics = json.loads(capsys.readouterr().out)
    assert code == 1
    assert metrics["stop_reason"] == "non-finite: the filter returned a non-finite voltage (nan) at step 7"


@pytest.mark.parametrize("backend", ["linear", "mujoco"])
def test_a_non_finite_state_counts_outside(backend):
    # 1e308 V for one hold: the plant's state leaves double precision; the hold that did it is outside.
    import rcbf

    traj = rcbf.simulate(controller=_Constant(1e308), duration_s=0.5, backend=backend)
    metrics = compute_metrics(traj)
    assert traj.stop_reason.startswith(("non-finite", "unstable", "diverged")) and traj.diverged, traj.stop_reason
    if traj.n_steps:
        assert metrics["max_violation_rad"] > 0 and metrics["steps_outside"] >= 1
    else:
        assert metrics["max_violation_rad"] is None  # nothing simulated: nothing claimed safe


class _Constant:
    def __init__(self, volts: float) -> None:
        self.volts = volts

    def step(self, obs) -> float:
        return self.volts


def _trajectory(theta: np.ndarray, theta_max: float = 1.0) -> Trajectory:
    n = theta.size
    zeros = np.zeros(n)
    return Trajectory(t=np.arange(n) * 0.005, r=zeros, y=zeros, e=zeros, u_nom=zeros, u=zeros, theta=theta,
                      omega=zeros, omega_meas=zeros, d=zeros, u_rc=zeros, u_lower=zeros - np.inf,
                      u_upper=zeros + np.inf, h_upper=theta_max - theta, h_lower=theta + theta_max,
                      active_upper=zeros.astype(bool), active_lower=zeros.astype(bool),
                      qp_status=np.full(n, -1, dtype=np.int8), qp_infeasible=zeros.astype(bool), qp_time_s=zeros,
                      theta_hold_min=theta.copy(), theta_hold_max=theta.copy(), omega_hold_min=zeros,
                      omega_hold_max=zeros, signals={}, ts=0.005, theta_max_rad=theta_max,
                      omega_max_rad_s=1.0, amplitude_rad=0.5, period_s=None, n_planned=n)


@given(n=st.integers(1, 60), data=st.data())
def test_non_finite_values_count_outside_in_every_safety_metric(n, data):
    theta = np.asarray(data.draw(st.lists(st.floats(-0.9, 0.9), min_size=n, max_size=n)))
    where = data.draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=n, unique=True))
    bad = data.draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    field = data.draw(st.sampled_from(["theta", "theta_hold_min", "theta_hold_max", "omega_hold_max"]))
    traj = _trajectory(theta)
    getattr(traj, field)[where] = bad  # the arrays are the trajectory's own
    m = compute_metrics(traj)
    if field == "omega_hold_max":  # the velocity limit (omega_max 1 rad/s) is broken, the angle is inside
        assert m["max_omega_violation_rad_s"] == math.inf
        assert m["max_violation_rad"] == 0.0
        return
    # Every finite angle is inside (|theta| <= 0.9 < 1): the outside steps are exactly the non-finite ones.
    assert m["max_violation_rad"] == math.inf
    assert m["steps_outside"] == len(where)
    assert m["min_h_rad"] == -math.inf
    if field == "theta":
        assert m["max_violation_sampled_rad"] == math.inf and m["steps_outside_sampled"] == len(where)


def test_the_envs_cost_of_a_non_finite_state_is_inf():
    import gymnasium as gym

    import rcbf.gym  # noqa: F401

    class Huge:
        def filter(self, u_nom, obs):
            return 1e308

    env = gym.make("rcbf/SRV02-v0", safety_filter=Huge(), duration_s=0.5)
    env.reset(seed=0)
    info = {}
    for _ in range(5):
        _, _, terminated, _, info = env.step(np.array([0.0], dtype=np.float32))
        if terminated:
            break
    # The state leaves the safe set by far (finite: diverged) or leaves double precision (non-finite: inf).
    assert terminated and info["cost"] > 1e3 and info["stop_reason"].startswith(("non-finite", "diverged"))


# ------------------------------------------------------------------------------------------------ ranges


@pytest.mark.parametrize("args, flag", [
    (["--controller", "rc", "--filter", "sampled-cbf", "--lambda", "1e200"], "--lambda"),
    (["--controller", "rc-cbf", "--lambda-omega", "1e200", "--omega-max", "10"], "--lambda-omega"),
    (["--u-min", "1e300"], "--u-min"),
    (["--u-min=-1e40", "--controller", "rc-cbf"], "--u-min"),
    (["--theta-max", "1e300"], "--theta-max"),
    (["--backend", "mujoco", "--effect", "coulomb_Nm=1e300"], "coulomb_Nm"),
    (["--backend", "mujoco", "--effect", "cogging_Nm=1e300"], "cogging_Nm"),
    (["--effect", "delay_samples=100000"], "delay_samples"),
    (["--effect", "delay_samples=1000000000"], "delay_samples"),
    (["--effect", "encoder_cpr=1e300"], "encoder_cpr"),
    (["--effect", "K_scale=1e300"], "K_scale"),
])
def test_every_number_is_range_checked_before_any_work(args, flag, capsys):
    # Before: sampled-cbf took --lambda 1e200 (17 rad outside, exit 0); --u-min 1e300 hung in the QP for
    # minutes; a frozen shaft or a delay longer than the run were reported safe.
    t0 = time.monotonic()
    code = main(["run", "--duration", "2", *args])
    err = capsys.readouterr().err
    assert code == 2 and flag in err and len(err.strip().splitlines()) == 1, err
    assert time.monotonic() - t0 < 20  # refused, not run


@pytest.mark.parametrize("command", [["compare", "--duration", "0.5"], ["identify", "--backend", "mujoco"]])
def test_compare_and_identify_refuse_absurd_effects_in_one_line(command):
    res = _cli(*command, "--effect", "cogging_Nm=1e300")
    assert res.returncode == 2 and "cogging_Nm" in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_the_largest_input_bound_taken_solves_promptly(capsys):
    t0 = time.monotonic()
    assert main(["run", "--duration", "0.5", "--controller", "rc-cbf", "--u-min", "1e6", "--json"]) == 0
    assert time.monotonic() - t0 < 30
    assert json.loads(capsys.readouterr().out)["qp_infeasible"] > 0  # u >= 1 MV cannot keep the shaft inside


def test_a_long_delay_is_a_queue_not_a_list():
    from rcbf.parts.effects import Delay

    d = Delay(3)
    out = [d.apply(float(u)) for u in range(1, 8)]
    assert out == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0]
    big = Delay(2_000_000)
    t0 = time.process_time()
    for u in range(20000):
        big.apply(u)
    assert time.process_time() - t0 < 5  # list.pop(0) on 2e6 items took minutes for this


# ------------------------------------------------------------------------------------------------ aliasing


def test_an_output_never_overwrites_an_input(user, tmp_path, capsys):
    source = user.read_text()
    ref = tmp_path / "ref.csv"
    ref.write_text("r\n" + "\n".join(str(0.1 * math.sin(2 * math.pi * k / 400)) for k in range(400)) + "\n")
    ref_text = ref.read_text()
    cases = [
        (["--controller", f"{user}:PD", "--trace", str(user)], "--controller"),
        (["--reference", "csv", "--reference-file", str(ref), "--trace", str(ref)], "--reference-file"),
        (["--trace", str(tmp_path / "x.rrd"), "--rerun", str(tmp_path / "x.rrd")], "name one file"),
    ]
    link = tmp_path / "link-to-ctl.py"
    link.symlink_to(user)
    cases.append((["--controller", f"{user}:PD", "--trace", str(link)], "--controller"))
    for args, words in cases:
        assert main(["run", "--duration", "0.5", *args]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err
    assert user.read_text() == source and ref.read_text() == ref_text
    assert not (tmp_path / "x.rrd").exists()


def test_a_trace_through_a_symlink_keeps_the_link(tmp_path, capsys):
    target = tmp_path / "real.csv"
    target.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    assert main(["run", "--duration", "0.5", "--trace", str(link)]) == 0
    assert link.is_symlink() and read_trace_csv(target)["t"].size == 100


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_rerun_to_a_pipe_or_device_is_refused(tmp_path, capsys, kind):
    # Before: a FIFO hung the run and left the recorder child orphaned; /dev/null said "is the disk full?".
    if kind == "fifo":
        path = tmp_path / "x.rrd"
        os.mkfifo(path)
    else:
        path = tmp_path / "null.rrd"
        os.symlink("/dev/null", path)
    assert main(["run", "--duration", "0.5", "--rerun", str(path)]) == 2
    err = capsys.readouterr().err
    assert "--rerun" in err and "device or pipe" in err


def test_the_recorder_child_never_outlives_its_parent(tmp_path):
    rrd = tmp_path / "r.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "rcbf", "run", "--duration", "3000", "--rerun", str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    child = None
    while child is None and time.monotonic() < deadline:
        time.sleep(0.1)
        out = subprocess.run(["pgrep", "-f", f"rcbf.cli.recorder {rrd}"], capture_output=True, text=True).stdout
        child = int(out.split()[0]) if out.split() else None
    assert child is not None
    time.sleep(1.0)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail("the recorder child outlived its parent by 10 s")
    assert not rrd.exists() and _no_part_files(tmp_path)
