"""The command-line contract: flags, trace columns, JSON keys, one-line errors with exit status 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rcbf.cli.main import main
from rcbf.views.trace import read_trace_csv

CONTRACT = ["--controller", "rc-cbf", "--backend", "linear", "--reference", "cosine", "--amplitude", "1.134",
            "--period", "2", "--disturbance", "paper", "--duration", "2", "--lambda", "65", "--theta-max", "1.14"]
JSON_KEYS = {"max_error_deg", "rms_ess_deg", "overshoot_pct", "t_ss_s", "max_violation_rad", "qp_infeasible"}


def test_run_trace_and_json(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    assert main(["run", *CONTRACT, "--trace", str(trace), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert JSON_KEYS <= out.keys()
    cols = read_trace_csv(trace)
    assert {"t", "r", "y", "e", "u_nom", "u"} <= cols.keys()
    assert cols["t"].shape == (400,)
    np.testing.assert_allclose(cols["e"], cols["r"] - cols["y"], atol=1e-15)


@pytest.mark.parametrize(
    "argv, names",
    [
        (["run", "--tau", "-1"], "--tau"),
        (["run", "--K", "0"], "--K"),
        (["run", "--controller", "lqr"], "--controller"),
        (["run", "--backend", "gazebo"], "--backend"),
        (["run", "--reference", "chirp"], "--reference"),
        (["run", "--disturbance", "wind"], "--disturbance"),
        (["run", "--amplitude", "abc"], "--amplitude"),
        (["run", "--duration", "0"], "--duration"),
        (["run", "--lambda", "-3"], "--lambda"),
        (["run", "--theta-max", "0"], "--theta-max"),
        (["run", "--period", "2.0025"], "--period"),
        (["run", "--ts", "nan"], "--ts"),
        (["run", "--kp", "-1"], "--kp"),
        (["run", "--injection", "torque"], "--injection"),
        (["run", "--reference", "csv"], "--reference-file"),
        (["run", "--reference", "csv", "--reference-file", "/nonexistent.csv"], "--reference-file"),
        (["run", "--effect", "warp=3"], "--effect"),
        (["run", "--effect", "encoder_cpr=1.5"], "encoder_cpr"),
        (["run", "--effect", "backlash_rad=0.01"], "backlash_rad"),
        (["run", "--physics-dt", "0.0003", "--backend", "mujoco"], "--physics-dt"),
        (["run", "--seed", "-1", "--effect", "noise_rad=0.001"], "--seed"),  # numpy refuses negative seeds
        (["paper", "--backend", "gazebo"], "--backend"),
        (["run", "--bogus"], "--bogus"),
    ],
)
def test_bad_input_one_line_exit_2_no_file(tmp_path, capsys, argv, names):
    trace = tmp_path / "bad.csv"
    code = main([*argv, "--trace", str(trace)] if argv[0] == "run" else argv)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert names in err
    assert "Traceback" not in err
    assert not trace.exists()


def test_unwritable_trace_path(tmp_path, capsys):
    target = tmp_path / "no-such-dir" / "t.csv"
    assert main(["run", "--duration", "1", "--trace", str(target)]) == 2
    assert "--trace" in capsys.readouterr().err
    assert not target.exists()


def test_console_script_subprocess(tmp_path):
    trace = tmp_path / "t.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "rcbf", "run", *CONTRACT, "--trace", str(trace), "--json"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert JSON_KEYS <= json.loads(proc.stdout).keys()
    bad = subprocess.run([sys.executable, "-m", "rcbf", "run", "--tau", "-1"], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "--tau" in bad.stderr


def test_paper_json_shape(tmp_path, capsys):
    md = tmp_path / "tables.md"
    assert main(["paper", "--json", "--markdown", str(md)]) == 0
    data = json.loads(capsys.readouterr().out)
    for case in ("no_disturbance", "disturbance"):
        for c in ("rc", "rc-cbf", "pd", "pd-cbf"):
            assert JSON_KEYS <= data["linear"][case][c].keys()
    text = md.read_text()
    assert "Table 2" in text and "Table 3" in text and "51.1365" in text  # the paper's printed value beside ours


def test_run_rerun_records_at_the_root_and_reads_back(tmp_path, capsys):
    from rcbf.views.recording import read_back

    rrd = tmp_path / "run.rrd"
    trace = tmp_path / "t.csv"
    assert main(["run", *CONTRACT, "--trace", str(trace), "--rerun", str(rrd), "--json"]) == 0
    capsys.readouterr()
    series = read_back(rrd)
    cols = read_trace_csv(trace)
    for path, col in (("/signals/reference", "r"), ("/signals/output", "y"), ("/signals/u", "u"),
                      ("/cbf/h_upper", "h_upper")):
        np.testing.assert_array_equal(series[path], cols[col])


@pytest.mark.parametrize("where", ["missing-dir", "is-a-dir", "not-rrd"])
def test_run_rerun_unwritable_one_line_exit_2_nothing_written(tmp_path, capsys, where):
    rrd = {"missing-dir": tmp_path / "nope" / "run.rrd", "is-a-dir": tmp_path, "not-rrd": tmp_path / "run.txt"}[where]
    trace = tmp_path / "t.csv"
    assert main(["run", "--duration", "1", "--rerun", str(rrd), "--trace", str(trace)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--rerun" in err
    assert not trace.exists()
    assert not list(tmp_path.glob("**/*.rrd*")) and not (tmp_path / "run.txt").exists()


def test_interrupted_run_keeps_what_was_computed(tmp_path, capsys, monkeypatch):
    # Ctrl-C arrives as KeyboardInterrupt inside the loop; simulate it at the 101st plant step.
    from rcbf.backends.linear import LinearBackend

    original = LinearBackend.step
    calls = {"n": 0}

    def step(self, voltage_V):
        calls["n"] += 1
        if calls["n"] > 100:
            raise KeyboardInterrupt
        return original(self, voltage_V)

    monkeypatch.setattr(LinearBackend, "step", step)
    trace = tmp_path / "t.csv"
    assert main(["run", "--duration", "10", "--trace", str(trace), "--json"]) == 130
    captured = capsys.readouterr()
    assert "interrupted after 100 of 2000 steps" in captured.err
    assert json.loads(captured.out)["interrupted"] is True
    assert read_trace_csv(trace)["t"].shape == (100,)


@pytest.mark.parametrize("command", ["figures", "recordings"])
@pytest.mark.parametrize("where", ["missing-parent", "is-a-file", "cannot-create"])
def test_output_folder_refused_before_any_work(tmp_path, capsys, monkeypatch, command, where):
    import rcbf.cli.figures

    def no_work(*a, **k):
        raise AssertionError("simulated before the output folder was checked")

    monkeypatch.setattr(rcbf.cli.figures, "_runs", no_work)
    (tmp_path / "afile").write_text("x")
    out = {"missing-parent": tmp_path / "no" / "figs", "is-a-file": tmp_path / "afile",
           "cannot-create": "/proc/rcbf-test"}[where]  # /proc takes no new folder, even for root
    before = sorted(tmp_path.rglob("*"))
    assert main([command, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--out" in err
    assert sorted(tmp_path.rglob("*")) == before


def test_output_folder_check_creates_nothing(tmp_path, monkeypatch):
    from rcbf.cli.common import check_output_folder

    check_output_folder("--out", str(tmp_path / "new"))  # creatable: probed, then removed
    check_output_folder("--out", str(tmp_path))  # existing and writable
    assert list(tmp_path.iterdir()) == []
    monkeypatch.chdir(tmp_path)
    check_output_folder("--out", "out/figures")  # the default folder out/ is made on demand, not its child
    assert [p.name for p in tmp_path.iterdir()] == ["out"] and not (tmp_path / "out" / "figures").exists()


def test_spawn_without_a_display_refused_before_the_run(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    trace = tmp_path / "t.csv"
    assert main(["run", "--duration", "1", "--spawn", "--trace", str(trace)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--spawn" in err and "display" in err
    assert not trace.exists()


def test_viewer_found_beside_python_without_path(tmp_path, monkeypatch):
    # `.venv/bin/rcbf --spawn` run without activating the venv: rerun-sdk's viewer is beside the venv's python.
    from pathlib import Path

    from rcbf.views.recording import viewer_executable

    monkeypatch.setenv("PATH", str(tmp_path))  # an empty folder: nothing on PATH
    found = Path(viewer_executable())
    assert found.parent == Path(sys.executable).parent and found.name.startswith("rerun")
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))
    with pytest.raises(FileNotFoundError, match="rerun"):
        viewer_executable()


def test_spawn_failure_after_the_run_keeps_outputs(tmp_path, capsys, monkeypatch):
    from rcbf.views import recording

    def viewer_gone(runs):
        raise RuntimeError("gRPC has been unable to connect for 6s\nmore detail")

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(recording, "spawn_viewer", viewer_gone)
    rrd, trace = tmp_path / "run.rrd", tmp_path / "t.csv"
    assert main(["run", "--duration", "1", "--spawn", "--rerun", str(rrd), "--trace", str(trace), "--json"]) == 1
    out, err = capsys.readouterr()
    assert json.loads(out)["max_error_deg"] >= 0  # the metrics were printed before the viewer was asked
    assert err.strip().splitlines()[-1] == ("rcbf: error: --spawn: the Rerun viewer did not take the run: "
                                            "gRPC has been unable to connect for 6s")
    assert rrd.exists() and trace.exists()


def test_a_reader_that_leaves_early_ends_rcbf_quietly():
    # `rcbf run --json | head -c 10`: the pipe closes before rcbf has written everything; no error line, and the
    # status a shell gives a process ended by SIGPIPE.
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "rcbf", "run", "--duration", "0.2", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first byte
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141 and err == "", err
