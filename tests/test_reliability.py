"""Faults and hostile inputs on `rcbf run`: nothing lost, nothing replaced that is not a file, no untrustworthy run
reported as a normal one, one line for bad input. (Sweeps: tests/test_sweep_faults.py.)"""

from __future__ import annotations

import errno
import glob
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rcbf.cli import run as cli_run
from rcbf.cli.main import main
from rcbf.views import trace as trace_module
from rcbf.views.trace import read_trace_csv


def _one_line_exit_2(args: list[str], capsys, tmp_path: Path) -> str:
    trace = tmp_path / "t.csv"
    code = main(["run", *args, "--trace", str(trace)])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err and "Warning" not in err, err
    assert not trace.exists() and not out
    return lines[0]


@pytest.mark.parametrize("args, names", [
    (["--lambda", "1e200"], "--lambda"),
    (["--period", "1e300"], "--period"),
    (["--tau", "1e300"], "--tau"),
    (["--duration", "1e12"], "--duration"),
    (["--backend", "mujoco", "--physics-dt", "1e-12"], "--physics-dt"),
    (["--amplitude", "1e300"], "--amplitude"),
    (["--effect", "delay_samples=1", "--effect", "delay_samples=2"], "given twice"),
    (["--controller", "rc-cbf", "--filter", "sampled-cbf"], "--filter"),
    (["--omega-max", "-1"], "--omega-max"),
    (["--disturbance-bound", "1000", "--filter", "sampled-cbf", "--controller", "rc"], "--disturbance-bound"),
])
def test_bad_numbers_are_one_line_exit_2(args, names, capsys, tmp_path):
    assert names in _one_line_exit_2(args, capsys, tmp_path)


def test_empty_reference_file_is_one_line_without_numpy_warnings(capsys, tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert "--reference-file" in _one_line_exit_2(["--reference", "csv", "--reference-file", str(empty)], capsys,
                                                  tmp_path)


def test_empty_trace_name_is_refused(capsys):
    assert main(["run", "--duration", "0.1", "--trace", ""]) == 2
    assert "--trace" in capsys.readouterr().err


def test_a_device_target_is_written_not_replaced(capsys):
    # Before: the trace went to a temporary file renamed over /dev/null, which became a regular file.
    assert main(["run", "--duration", "0.2", "--trace", "/dev/null"]) == 0
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert main(["paper", "--duration", "0.5", "--markdown", "/dev/null"]) == 0
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    capsys.readouterr()


def test_a_filter_bypassed_by_its_fallback_says_so(tmp_path, capsys):
    ctrl = tmp_path / "huge.py"
    ctrl.write_text("class Huge:\n    def step(self, obs):\n        return 1e12\n")  # beyond the QP's input range
    assert main(["run", "--duration", "0.2", "--controller", f"{ctrl}:Huge", "--filter", "cbf", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["qp_fallback"] == 40
    assert "QP failed its check at 40 of 40 steps" in err


def test_a_run_that_diverges_says_so_in_json_and_on_stderr(capsys):
    # One sample of delay more than the RC tolerates: it diverges long before the planned 40 s.
    assert main(["run", "--controller", "rc", "--effect", "delay_samples=3", "--duration", "40", "--json"]) == 0
    out, err = capsys.readouterr()
    result = json.loads(out)
    assert result["diverged"] is True and result["stop_reason"] == "diverged"
    assert 0 < result["steps_run"] < result["n_planned"] == 8000
    assert f"stopped early (diverged) at step {result['steps_run']} of 8000" in err


def test_unstable_mujoco_is_flagged_and_leaves_no_log_in_the_working_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    # A fixed step far too long for the mesh (auto would pick 13 ns and refuse it as too many substeps).
    code = main(["run", "--backend", "mujoco", "--physics-dt", "1e-4", "--effect", "gear_stiffness_Nm_per_rad=1e9",
                 "--duration", "0.5", "--json"])
    out, err = capsys.readouterr()
    result = json.loads(out)
    assert code == 1 and result["diverged"] is True and result["stop_reason"].startswith("unstable: MuJoCo warned")
    assert result["max_violation_rad"] is None  # no step was simulated: nothing is claimed safe
    assert "cannot be trusted" in err
    assert os.listdir(tmp_path) == []  # no MUJOCO_LOG.TXT


def test_a_full_disk_drops_the_trace_keeps_the_run_and_says_so(tmp_path, monkeypatch, capsys):
    def no_space(self, arrays):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(trace_module.TraceWriter, "write", no_space)
    trace = tmp_path / "t.csv"
    code = main(["run", "--duration", "0.5", "--trace", str(trace), "--json"])
    out, err = capsys.readouterr()
    assert code == 1 and json.loads(out)["steps_run"] == 100  # the metrics are out
    assert f"--trace {trace}: could not be written (No space left on device)" in err
    assert os.listdir(tmp_path) == []  # neither the target nor a temporary file


def test_a_run_too_large_for_memory_is_refused(monkeypatch, capsys):
    monkeypatch.setattr("rcbf.cli.common.available_memory_bytes", lambda: 2**30)  # 1 GiB available
    n = int(2**30 * cli_run.MEMORY_SHARE / cli_run.BYTES_PER_STEP) + 1000
    assert main(["run", "--duration", str(n * 0.005)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "GiB in memory" in err[0]


def test_ctrl_c_while_the_trace_is_written_keeps_the_steps_and_the_metrics(tmp_path):
    # Before: SIGINT once the trace's .part file existed lost the trace and the metrics (exit 130, nothing).
    trace = tmp_path / "t.csv"
    proc = subprocess.Popen([sys.executable, "-m", "rcbf", "run", "--duration", "3000", "--trace", str(trace),
                             "--json"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 60  # a guard against a hung test, nothing is timed
    while not glob.glob(str(tmp_path / ".t.csv.*.part")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # let it write a few chunks
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    result = json.loads(out)
    assert result["interrupted"] is True and 0 < result["steps_run"] < 600000
    assert len(read_trace_csv(trace)["t"]) == result["steps_run"]  # every step computed is in the trace
    assert not glob.glob(str(tmp_path / ".t.csv.*.part"))


def _small_disk():
    """A 64 KiB file-size limit, as a nearly full disk leaves (the write fails with EFBIG instead of a signal)."""
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))


@pytest.mark.parametrize("command", ["run", "paper"])
def test_a_recording_cut_short_is_an_error_and_leaves_no_file(tmp_path, command):
    # Before: Rerun logged its write errors and the run exited 0 with a truncated .rrd ("Missing RRD footer").
    if command == "run":
        args, target = ["run", "--duration", "20", "--rerun", str(tmp_path / "r.rrd"), "--json"], tmp_path / "r.rrd"
    else:
        args, target = ["paper", "--duration", "2", "--rerun", str(tmp_path), "--markdown", ""], tmp_path
    res = subprocess.run([sys.executable, "-m", "rcbf", *args], preexec_fn=_small_disk, capture_output=True,
                         text=True, cwd=tmp_path, timeout=300)  # the timeout guards against a hang only
    errors = [line for line in res.stderr.splitlines() if "error" in line.lower()]
    assert res.returncode == 1 and len(errors) == 1 and "not written in full" in errors[0], res.stderr
    assert "Traceback" not in res.stderr
    if command == "run":
        assert json.loads(res.stdout)["steps_run"] == 4000  # the metrics are out before the recording
        assert os.listdir(tmp_path) == []
    else:
        assert not any(p.suffix in (".rrd", ".part") for p in target.iterdir())
