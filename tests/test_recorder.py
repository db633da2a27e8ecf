"""The recording child of ``rcbf run --rerun`` (rcbf.cli.recorder): same file, no partial file, one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from rcbf.builder import simulate
from rcbf.cli.recorder import EXIT_CANCELLED, BackgroundRecording, RecordingError
from rcbf.views.recording import read_back_series, save_recording
from rcbf.views.trace import read_trace_csv


@pytest.fixture(scope="module")
def run():
    return simulate(controller="rc-cbf", disturbance="paper", duration_s=2.0)


def _entities(path: Path) -> set[str]:
    return {line.split()[0] for line in RrdReader(str(path)).store().summary().splitlines()}


def test_child_writes_what_save_recording_writes(tmp_path: Path, run) -> None:
    ours, reference = tmp_path / "bg.rrd", tmp_path / "ref.rrd"
    with BackgroundRecording(ours, ["/rc-cbf"]) as bg:
        bg.finish([("/rc-cbf", run)])
    save_recording(reference, [("/rc-cbf", run)])
    got, expected = read_back_series(ours), read_back_series(reference)
    assert got.keys() == expected.keys()
    for entity, (t, v) in expected.items():
        np.testing.assert_array_equal(got[entity][0], t)
        np.testing.assert_array_equal(got[entity][1], v)
    np.testing.assert_array_equal(got["/rc-cbf/signals/u"][1], run.u)  # and they are the run's own values
    assert _entities(ours) == _entities(reference) and "/rc-cbf/servo/safe_set" in _entities(ours)
    assert RrdReader(str(ours)).blueprints()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bg.rrd", "ref.rrd"]  # no temporary left


def test_cancel_leaves_nothing(tmp_path: Path) -> None:
    bg = BackgroundRecording(tmp_path / "never.rrd", [""])
    assert bg.cancel() == EXIT_CANCELLED
    assert list(tmp_path.iterdir()) == []


def test_leaving_the_block_by_an_error_cancels(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="bad input found after the recorder started"):
        with BackgroundRecording(tmp_path / "never.rrd", [""]):
            raise ValueError("bad input found after the recorder started")
    assert list(tmp_path.iterdir()) == []


def test_child_error_is_one_line_and_leaves_nothing(tmp_path: Path, run) -> None:
    bg = BackgroundRecording(tmp_path / "bad.rrd", ["/a"])
    with pytest.raises(RecordingError) as info:
        bg.finish([("/b", run)])  # a prefix the file was not opened for
    assert str(info.value) == "ValueError: prefix '/b' was not opened (opened: ['/a'])"
    assert list(tmp_path.iterdir()) == []


def test_child_that_failed_before_reading_its_input_still_reports(tmp_path: Path, run) -> None:
    # The child cannot open its temporary file and exits before reading stdin: sending the run to a closed
    # pipe must not hide its error.
    bg = BackgroundRecording(tmp_path / "gone" / "run.rrd", [""])
    with pytest.raises(RecordingError, match=r"^FileNotFoundError: .*gone"):
        bg.finish([("", run)])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_parent_killed_the_child_removes_its_temporary(tmp_path: Path) -> None:
    # The parent dies (SIGKILL: no clean-up of its own) before sending a run; the child then reads an empty
    # stdin and must remove the temporary file it opened.
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        from rcbf.cli.recorder import BackgroundRecording
        bg = BackgroundRecording({str(tmp_path / "orphan.rrd")!r}, [""])
        print(bg._proc.pid, flush=True)
        folder = {str(tmp_path)!r}
        while not os.listdir(folder):  # the child has opened its temporary file
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9
    child = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # gone, or a zombie nobody reaps (a container's PID 1 may not)
        try:
            state = Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            break
        if state == "Z":
            break
        time.sleep(0.05)
    else:
        pytest.fail("the recorder child outlived its parent by 60 s")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.name != "posix", reason="process groups and SIGINT")
def test_ctrl_c_keeps_the_partial_run_in_the_recording(tmp_path: Path) -> None:
    # A terminal's Ctrl-C sends SIGINT to the whole foreground process group. Here the run sends it to its own
    # group at the 101st plant step; the recorder child, in its own session, must survive it and record the
    # 100 steps computed.
    rrd, trace = tmp_path / "run.rrd", tmp_path / "t.csv"
    script = textwrap.dedent(f"""
        import os, signal, sys
        from rcbf.backends.linear import LinearBackend
        from rcbf.cli.main import main
        original, calls = LinearBackend.step, [0]
        def step(self, voltage_V):
            calls[0] += 1
            if calls[0] == 101:
                os.killpg(os.getpgid(0), signal.SIGINT)
            return original(self, voltage_V)
        LinearBackend.step = step
        sys.exit(main(["run", "--duration", "10", "--json", "--trace", {str(trace)!r}, "--rerun", {str(rrd)!r}]))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          start_new_session=True)  # its own group, so that the SIGINT does not reach pytest
    assert proc.returncode == 130, proc.stderr
    assert json.loads(proc.stdout)["interrupted"] is True
    cols = read_trace_csv(trace)
    assert 0 < cols["t"].shape[0] < 2000
    t, y = read_back_series(rrd)["/signals/output"]
    np.testing.assert_array_equal(y, cols["y"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd", "t.csv"]


def test_bad_input_found_after_the_recorder_started_leaves_nothing(tmp_path: Path, capsys) -> None:
    from rcbf.cli.main import main

    # --effect is checked by build_effects, after the recorder has started (it needs python-control).
    args = ["run", "--duration", "1", "--effect", "backlash_rad=-1", "--rerun", str(tmp_path / "run.rrd")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "backlash_rad" in err
    assert list(tmp_path.iterdir()) == []
