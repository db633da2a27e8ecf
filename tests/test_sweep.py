"""Sweep: scenario expansion, one-line errors, streaming CSV, resume after a hard kill (and only by the same
sweep), settings checked before the first case, parameter axes and user controllers, the Dask executor.

Faults with several real processes (parent killed alone, two sweeps on one file, size guards, a Dask worker
killed) are in test_sweep_faults.py."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sweep_files import read_rows, write

from rcbf.cli.main import main
from rcbf.parts.effects import EFFECTS
from rcbf.robustness.scenarios import case_id, expand
from rcbf.robustness.sweep import ResultsFile, _safe_run, result_columns

REPO = Path(__file__).resolve().parents[1]

LINEAR = """
[sweep]
backend = "linear"
duration_s = 0.5
controllers = ["pd", "rc-cbf"]
[[grid]]
effects = { delay_samples = [1, 2, 3] }
[[grid]]
effects = { encoder_cpr = [1024, "default"], velocity = ["diff", "filtered"] }
[[grid]]
effects = { velocity = ["true"] }     # neutral: the nominal case again, removed as a duplicate
[[random]]
n = 3
seed = 7
[random.effects]                      # the same as an inline table, a sub-table of this block
noise_rad = [0.0, 0.002]
K_scale = [0.8, 1.2]
delay_samples = [0, 2]
velocity = ["diff", "observer"]
"""
# nominal + 3 delays + 2 x 2 sensor combinations + 3 random sets, each for 2 controllers
N_LINEAR = 2 * (1 + 3 + 4 + 3)


def test_expansion_count_ids_and_random_draws(tmp_path):
    cases = expand(write(tmp_path, LINEAR))
    assert len(cases) == N_LINEAR
    ids = [c["case_id"] for c in cases]
    assert len(set(ids)) == len(ids)
    assert ids == [c["case_id"] for c in expand(write(tmp_path, LINEAR, "again.toml"))]
    assert all(case_id(c) == c["case_id"] for c in cases)
    nominal = [c for c in cases if not c["effects"]]
    assert sorted(c["controller"] for c in nominal) == ["pd", "rc-cbf"]
    # "default" is the registry's default
    assert any(c["effects"].get("encoder_cpr") == EFFECTS["encoder_cpr"].default for c in cases)
    rand = [c["effects"] for c in cases if "noise_rad" in c["effects"] or "K_scale" in c["effects"]]
    assert len(rand) == 2 * 3
    for fx in rand:
        assert 0.0 <= fx.get("noise_rad", 0.0) <= 0.002 and 0.8 <= fx.get("K_scale", 1.0) <= 1.2
        assert isinstance(fx.get("delay_samples", 0), int) and 0 <= fx.get("delay_samples", 0) <= 2
        assert fx.get("velocity", "diff") in ("diff", "observer")


def test_case_id_follows_content(tmp_path):
    a = expand(write(tmp_path, LINEAR))
    b = expand(write(tmp_path, LINEAR.replace("duration_s = 0.5", "duration_s = 0.6"), "b.toml"))
    assert not {c["case_id"] for c in a} & {c["case_id"] for c in b}


BAD = {
    "syntax": "[sweep\nbackend = 'linear'\n",
    "top_key": "[sweeps]\n",
    "sweep_key": "[sweep]\nworkers = 2\n",
    "controller": "[sweep]\ncontrollers = ['pid']\n",
    "remedy": "[sweep]\nremedies = ['magic']\n",
    "backend": "[sweep]\nbackend = 'hardware'\n",
    "duration": "[sweep]\nduration_s = -1.0\n",
    "effect_name": "[[grid]]\neffects = { friction = [0.1] }\n",
    "effect_value": "[[grid]]\neffects = { delay_samples = [-1] }\n",
    "velocity_mode": "[[grid]]\neffects = { velocity = ['psychic'] }\n",
    "empty_values": "[[grid]]\neffects = { delay_samples = [] }\n",
    "empty_effects": "[[grid]]\neffects = {}\n",
    "grid_key": "[[grid]]\neffect = { delay_samples = [1] }\n",
    "random_n": "[[random]]\nn = 0\neffects = { noise_rad = [0.0, 0.001] }\n",
    "random_range": "[[random]]\nn = 2\neffects = { noise_rad = [0.0, 0.001, 0.002] }\n",
    "random_n_text": "[[random]]\nn = 'ten'\neffects = { noise_rad = [0.0, 0.001] }\n",
    "random_n_list": "[[random]]\nn = [10]\neffects = { noise_rad = [0.0, 0.001] }\n",
    "mujoco_only": "[sweep]\nbackend = 'linear'\n[[grid]]\neffects = { backlash_rad = [0.01] }\n",
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_scenario_is_one_line_exit_2_and_no_file(tmp_path, capsys, kind):
    bad = write(tmp_path, BAD[kind], f"bad_{kind}.toml")
    out = tmp_path / "out.csv"
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0], err
    assert not out.exists()


def test_missing_scenario_file_and_bad_out(tmp_path, capsys):
    good = write(tmp_path, LINEAR)
    assert main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o.csv")]) == 2
    assert main(["sweep", str(good), "--out", str(tmp_path / "no" / "o.csv")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2
    assert not (tmp_path / "o.csv").exists()


def test_refuses_to_overwrite_without_resume(tmp_path, capsys):
    out = tmp_path / "out.csv"
    out.write_text("something\n")
    assert main(["sweep", str(write(tmp_path, LINEAR)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0]
    assert out.read_text() == "something\n"


def test_failing_case_becomes_an_error_row():
    # backlash needs the multibody model: run_case raises, the sweep records the message instead
    case = {"case_id": "x", "controller": "pd", "effects": {"backlash_rad": 0.01}, "backend": "linear"}
    row = _safe_run(case)
    assert row["case_id"] == "x" and "backlash_rad" in row["error"] and "\n" not in row["error"]
    assert row["backlash_rad"] == 0.01 and row["delay_samples"] == 0


def test_user_code_that_exits_becomes_an_error_row(tmp_path):
    # a controller calling sys.exit() mid-run must not end the sweep (or its worker): the case gets a row
    (tmp_path / "quits.py").write_text("import sys\n\nclass Quits:\n    def step(self, obs):\n        sys.exit(3)\n")
    case = {"case_id": "q", "controller": f"{tmp_path / 'quits.py'}:Quits", "backend": "linear", "duration_s": 0.1}
    row = _safe_run(case)
    assert row["case_id"] == "q" and "SystemExit: 3" in row["error"] and "at step 0" in row["error"]


def test_in_process_sweep_then_resume_is_a_no_op(tmp_path, capsys):
    scen, out = write(tmp_path, LINEAR), tmp_path / "out.csv"
    assert main(["sweep", str(scen), "--workers", "2", "--out", str(out)]) == 0
    rows = read_rows(out)
    assert sorted(r["case_id"] for r in rows) == sorted(c["case_id"] for c in expand(scen))
    assert list(rows[0]) == result_columns()
    assert all(r["error"] == "" for r in rows)
    assert all(math.isfinite(float(r["max_violation_rad"])) for r in rows)
    before = out.read_bytes()
    assert main(["sweep", str(scen), "--workers", "2", "--out", str(out), "--resume"]) == 0
    assert out.read_bytes() == before
    assert "0 of 0 cases" in capsys.readouterr().out


def _recover(path, cols, fp="f" * 12):
    results = ResultsFile(path, cols, fp, resume=True)
    done = results.done
    results.close()
    return done


def test_recover_cuts_a_truncated_last_line(tmp_path):
    cols = result_columns()
    out = tmp_path / "out.csv"
    row = "abc," + ",".join("1" for _ in cols[1:-1]) + "," + "f" * 12
    out.write_text(",".join(cols) + "\n" + row + "\n" + "def,pd,mujo")
    assert _recover(out, cols) == {"abc"}
    assert out.read_text().splitlines() == [",".join(cols), row]  # the partial line cut, nothing appended
    out.write_text(",".join(cols[:3]))  # killed while writing the header
    assert _recover(out, cols) == set() and out.read_text() == ",".join(cols) + "\n"


KILL = """
[sweep]
backend = "mujoco"
duration_s = 1.0
[[grid]]
effects = { delay_samples = [1, 2, 3, 4] }
[[grid]]
effects = { noise_rad = [1e-4, 2e-4, 4e-4] }
"""


@pytest.mark.slow  # 11 s: in CI's second command
def test_resume_after_hard_kill(tmp_path):
    scen, out = write(tmp_path, KILL), tmp_path / "out.csv"
    expected = sorted(c["case_id"] for c in expand(scen))
    assert len(expected) == 4 * (1 + 4 + 3)
    cmd = [sys.executable, "-m", "rcbf", "sweep", str(scen), "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        while proc.poll() is None and not (out.exists() and out.read_text().count("\n") >= 3):
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the whole group: the pool workers die too
        proc.wait()
    n_before = len(read_rows(out))
    assert n_before >= 2
    # timeout only so that a hung sweep fails the test instead of stalling it; nothing is timed
    res = subprocess.run([*cmd, "--resume"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ids = [r["case_id"] for r in read_rows(out)]
    assert sorted(ids) == expected  # every case exactly once
    assert f"{len(expected) - n_before} of {len(expected) - n_before} cases" in res.stdout


@pytest.mark.parametrize("processes", [False, True])
def test_dask_executor(tmp_path, processes):
    distributed = pytest.importorskip("distributed")
    scen, out = write(tmp_path, LINEAR), tmp_path / "out.csv"
    # tcp even in-process, so the client talks to the scheduler the way it does to a remote one
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=processes, host="127.0.0.1",
                                  protocol="tcp", dashboard_address=None) as cluster:
        assert main(["sweep", str(scen), "--out", str(out), "--dask", cluster.scheduler_address]) == 0
    ids = [r["case_id"] for r in read_rows(out)]
    assert sorted(ids) == sorted(c["case_id"] for c in expand(scen))


def test_dask_unreachable_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("rcbf.robustness.sweep.DASK_CONNECT_TIMEOUT", "0.5s")  # nothing listens on port 9: fail fast
    out = tmp_path / "out.csv"
    scen = write(tmp_path, LINEAR)
    assert main(["sweep", str(scen), "--out", str(out), "--dask", "tcp://127.0.0.1:9"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not out.exists()


def test_bench_scenarios_expand():
    assert len(expand(REPO / "bench" / "smoke.toml")) == 8


# ------------------------------------------------------------------------------ resume only by the same sweep

SWEEP_A = """
[sweep]
backend = "linear"
duration_s = 0.5
controllers = ["pd", "rc-cbf"]
[[grid]]
effects = { delay_samples = [1, 2] }
"""


@pytest.fixture(scope="module")
def results_a(tmp_path_factory):
    """Sweep A run to completion once: its scenario file and its results."""
    folder = tmp_path_factory.mktemp("sweep_a")
    scen, out = write(folder, SWEEP_A, "a.toml"), folder / "a.csv"
    assert main(["sweep", str(scen), "--workers", "1", "--out", str(out)]) == 0
    assert len(read_rows(out)) == 2 * (1 + 2)
    return scen, out.read_bytes()


OTHER_SWEEPS = {
    "other_scenario": SWEEP_A.replace('["pd", "rc-cbf"]', '["rc"]'),
    "more_cases": SWEEP_A.replace("[1, 2]", "[1, 2, 3]"),  # A's cases and more: a different sweep all the same
    "other_duration": SWEEP_A.replace("0.5", "0.6"),
}


@pytest.mark.parametrize("kind", sorted(OTHER_SWEEPS))
def test_resume_refuses_results_of_another_scenario(tmp_path, capsys, results_a, kind):
    out = tmp_path / "out.csv"
    out.write_bytes(results_a[1])
    scen_b = write(tmp_path, OTHER_SWEEPS[kind], "b.toml")
    capsys.readouterr()
    assert main(["sweep", str(scen_b), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another sweep" in err[0] and str(out) in err[0], err
    assert out.read_bytes() == results_a[1]


@pytest.mark.parametrize("change", ["rcbf_version", "mjcf"])
def test_resume_refuses_results_of_another_version_or_model(tmp_path, capsys, monkeypatch, results_a, change):
    out = tmp_path / "out.csv"
    out.write_bytes(results_a[1])
    if change == "rcbf_version":
        import rcbf

        monkeypatch.setattr(rcbf, "__version__", rcbf.__version__ + "+other")
    else:
        from rcbf.backends.mujoco import srv02

        edited = tmp_path / "srv02.xml"
        edited.write_bytes(srv02.MODEL_PATH.read_bytes() + b"\n<!-- edited -->\n")
        monkeypatch.setattr(srv02, "MODEL_PATH", edited)
    capsys.readouterr()
    assert main(["sweep", str(results_a[0]), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another sweep" in err[0], err
    assert out.read_bytes() == results_a[1]


def test_resume_accepts_the_same_sweep_from_another_file(tmp_path, capsys, results_a):
    # the control for the refusals above: the same cases under another file name and layout are the same sweep
    out = tmp_path / "out.csv"
    out.write_bytes(results_a[1])
    same = write(tmp_path, "# A again, reordered\n" + SWEEP_A.replace("[1, 2]", "[2, 1]"), "renamed.toml")
    assert main(["sweep", str(same), "--out", str(out), "--resume"]) == 0
    assert "0 of 0 cases" in capsys.readouterr().out
    assert out.read_bytes() == results_a[1]


# ------------------------------------------------------------------------------ settings checked up front

BAD_SETTINGS = {  # scenario, what the one line must name
    "duration_1e300": ('[sweep]\nbackend = "linear"\nduration_s = 1e300\n', "--duration"),
    "physics_dt_not_dividing_5ms": ('[sweep]\nphysics_dt_s = 3e-4\ncontrollers = ["pd"]\n', "--physics-dt"),
    "lambda_1e200_fixed": ('[sweep]\nbackend = "linear"\ncontrollers = ["pd-cbf"]\nparams = { lambda = 1e200 }\n',
                           "lambda=1e+200"),
    "lambda_1e200_in_a_grid": ('[sweep]\nbackend = "linear"\ncontrollers = ["rc-cbf"]\n'
                               '[[grid]]\nparams = { lambda = [65.0, 1e200] }\n', "lambda=1e+200"),
}


@pytest.mark.parametrize("kind", sorted(BAD_SETTINGS))
def test_bad_case_settings_are_refused_before_the_first_case(tmp_path, capsys, kind):
    text, named = BAD_SETTINGS[kind]
    scen, out = write(tmp_path, text, f"{kind}.toml"), tmp_path / "out.csv"
    assert main(["sweep", str(scen), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(scen) in err[0] and named in err[0], err
    assert re.search(r"case [0-9a-f]{12} ", err[0]), err  # the case, by its id
    assert not out.exists()


@pytest.mark.parametrize("content", [b"", b"\n\n", b"# only a comment\n"], ids=["empty", "blank", "comment"])
def test_empty_scenario_is_refused(tmp_path, capsys, content):
    scen, out = tmp_path / "empty.toml", tmp_path / "out.csv"
    scen.write_bytes(content)
    assert main(["sweep", str(scen), "--out", str(out)]) == 2  # not the 4 nominal cases of the defaults
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(scen) in err[0] and "empty" in err[0], err
    assert not out.exists()


def test_non_utf8_scenario_is_one_line(tmp_path, capsys):
    scen, out = tmp_path / "latin1.toml", tmp_path / "out.csv"
    scen.write_bytes('[sweep]\nname = "réglage"\n'.encode("latin-1"))
    assert main(["sweep", str(scen), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(scen) in err[0] and "UTF-8" in err[0], err
    assert not out.exists()


NOT_RESULTS = {
    "binary": bytes(range(256)) * 4,  # invalid UTF-8, with line ends
    "binary_one_line": b"\xff\xfe" * 50,  # no line end: not to be taken for a header cut short
    "nul_bytes": b"\0" * 64 + b"\n" + b"\0" * 8,  # valid UTF-8, not a CSV of ours
    "png_header": b"\x89PNG\r\n\x1a\n" + bytes(range(64)),
    "other_csv": b"a,b,c\n1,2,3\n",
}


@pytest.mark.parametrize("kind", sorted(NOT_RESULTS))
def test_resume_on_a_file_that_is_not_results_is_one_line_and_leaves_it(tmp_path, capsys, kind):
    out = tmp_path / "out.csv"
    out.write_bytes(NOT_RESULTS[kind])
    assert main(["sweep", str(write(tmp_path, LINEAR)), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0], err
    assert out.read_bytes() == NOT_RESULTS[kind]


@pytest.mark.parametrize("special", ["/dev/null", "fifo"])
def test_out_must_be_a_regular_file(tmp_path, capsys, special):
    out = special
    if special == "fifo":
        out = str(tmp_path / "fifo")
        os.mkfifo(out)
    assert main(["sweep", str(write(tmp_path, LINEAR)), "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "regular file" in err[0], err


# ------------------------------------------------------------------------------ parameter axes, user code

ZERO_CONTROLLER = '''
class Zero:
    """Applies no voltage: the servo stays at rest at 0, so the error is the reference itself."""

    def step(self, obs):
        return 0.0
'''

USER_SWEEP = """
[sweep]
backend = "linear"
disturbance = "none"
duration_s = 1.0
controllers = ["ctrl/zero.py:Zero", "pd-cbf"]    # relative to this file
[[grid]]
params = { amplitude = [0.5, 1.0] }
[[grid]]
params = { lambda = [30.0, 130.0], theta_max = [0.8] }   # theta_max below the reference: the filter acts
controllers = ["pd-cbf"]
"""
PAPER_AMPLITUDE_RAD = 1.134


def test_parameter_axes_and_user_controllers_expand_run_and_are_columns(tmp_path, monkeypatch):
    folder = tmp_path / "scenarios"
    (folder / "ctrl").mkdir(parents=True)
    (folder / "ctrl" / "zero.py").write_text(ZERO_CONTROLLER)
    scen = write(folder, USER_SWEEP)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the controller's path must be read relative to the scenario file
    zero = f"{(folder / 'ctrl' / 'zero.py').resolve()}:Zero"

    cases = expand(scen)
    # nominal x 2 controllers + 2 amplitudes x 2 controllers + 2 lambdas x pd-cbf
    assert len(cases) == 2 + 2 * 2 + 2
    assert {c["controller"] for c in cases} == {zero, "pd-cbf"}
    assert sorted(c["params"]["lambda"] for c in cases if "lambda" in c.get("params", {})) == [30.0, 130.0]

    out = tmp_path / "out.csv"
    assert main(["sweep", str(scen), "--workers", "1", "--out", str(out)]) == 0
    rows = read_rows(out)
    assert {"controller", "lambda", "amplitude", "theta_max"} <= set(rows[0])
    assert sorted(r["case_id"] for r in rows) == sorted(c["case_id"] for c in cases)
    assert all(r["error"] == "" for r in rows)
    assert {r["controller"] for r in rows} == {zero, "pd-cbf"}
    # Zero leaves the plant at rest, so max|e| = max|r| = A, reached at t = 0 where the paper's -A cos starts;
    # the only rounding is the degree conversion (relative 1e-12 covers it).
    zero_rows = [r for r in rows if r["controller"] == zero]
    assert sorted(r["amplitude"] for r in zero_rows) == ["", "0.5", "1.0"]
    for r in zero_rows:
        amplitude = float(r["amplitude"]) if r["amplitude"] else PAPER_AMPLITUDE_RAD
        assert float(r["max_error_deg"]) == pytest.approx(math.degrees(amplitude), rel=1e-12)
    by_lambda = {r["lambda"]: r for r in rows if r["lambda"]}
    assert sorted(by_lambda) == ["130.0", "30.0"] and {r["theta_max"] for r in by_lambda.values()} == {"0.8"}
    # the filter acts (theta_max 0.8 < A), so its rate lambda changes the run: the rows differ
    metrics = [tuple(by_lambda[k][m] for m in ("max_error_deg", "rms_ess_deg", "cbf_active_fraction"))
               for k in ("30.0", "130.0")]
    assert all(float(by_lambda[k]["cbf_active_fraction"]) > 0 for k in by_lambda)
    assert metrics[0] != metrics[1]


def test_a_missing_user_controller_is_refused_up_front(tmp_path, capsys):
    scen = write(tmp_path, '[sweep]\nbackend = "linear"\ncontrollers = ["pd", "ctrl/missing.py:Mine"]\n')
    out = tmp_path / "out.csv"
    assert main(["sweep", str(scen), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.py" in err[0] and "not found" in err[0], err
    assert not out.exists()


def _row(cols, case_id, error="", fp="f" * 12):
    values = {c: "1" for c in cols} | {"case_id": case_id, "error": error, "fingerprint": fp}
    return ",".join(values[c] for c in cols)


def test_resume_drops_crash_rows_to_run_them_again_unless_told_to_keep_them(tmp_path):
    cols = result_columns()
    out = tmp_path / "out.csv"
    lines = [",".join(cols), _row(cols, "ok1"), _row(cols, "dead", "crashed: the process running this case was "
             "killed by SIGKILL"), _row(cols, "raised", "ValueError: crashed: no"), _row(cols, "ok2")]
    out.write_text("\r\n".join(lines) + "\r\n")
    before = out.read_bytes()
    kept = ResultsFile(out, cols, "f" * 12, resume=True, retry_crashed=False)
    kept.close()
    assert kept.done == {"ok1", "dead", "raised", "ok2"} and not kept.retried and out.read_bytes() == before
    results = ResultsFile(out, cols, "f" * 12, resume=True)
    # a case's own exception is done (whatever its message says); only the crash row is dropped, to run again
    assert results.done == {"ok1", "raised", "ok2"} and results.retried == {"dead"}
    results.write({"case_id": "dead", "error": ""})
    results.close()
    text = out.read_text().splitlines()
    assert len(text) == 5 and text[:4] == [lines[0], lines[1], lines[3], lines[4]]  # the others kept as written
    assert [r["case_id"] for r in read_rows(out)] == ["ok1", "raised", "ok2", "dead"]
    assert not [p for p in tmp_path.iterdir() if p.name != "out.csv"]  # no .part left


def test_a_signal_between_a_row_and_its_count_changes_neither(tmp_path, capsys, monkeypatch):
    # Issue 17: SIGTERM arriving right after a row was made durable, before it was counted, ended the sweep
    # with "0 of 6 cases run" beside a CSV of 1 row. The signal is sent here at exactly that point.
    scen, out = write(tmp_path, '[sweep]\nbackend = "linear"\nduration_s = 0.2\ncontrollers = ["pd", "rc"]\n'), \
        tmp_path / "out.csv"
    real_write = ResultsFile.write

    def write_then_signal(self, row):
        real_write(self, row)
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(ResultsFile, "write", write_then_signal)
    assert main(["sweep", str(scen), "--workers", "1", "--out", str(out)]) == 143
    summary = capsys.readouterr().out
    assert len(read_rows(out)) == 1 and "1 of 2 cases" in summary and "terminated" in summary, summary


GAIN_CONTROLLER = "class Gain:\n    def step(self, obs):\n        return {gain} * obs.e\n"


def test_resume_after_editing_the_user_controller_is_refused(tmp_path, capsys):
    # Before: the fingerprint covered the controller's path only; an edited ctl.py resumed into the same CSV
    # (two controllers under one name).
    ctl = tmp_path / "ctl.py"
    ctl.write_text(GAIN_CONTROLLER.format(gain=5.0))
    scen = write(tmp_path, '[sweep]\nbackend = "linear"\nduration_s = 0.2\ncontrollers = ["ctl.py:Gain"]\n'
                 '[[grid]]\nparams = { theta_max = [1.0, 1.1] }\n')
    out = tmp_path / "out.csv"
    assert main(["sweep", str(scen), "--workers", "1", "--out", str(out)]) == 0
    capsys.readouterr()
    before = out.read_bytes()
    ctl.write_text(GAIN_CONTROLLER.format(gain=7.0))  # same path, same class name, another controller
    assert main(["sweep", str(scen), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "user code" in err[0], err
    assert out.read_bytes() == before
    ctl.write_text(GAIN_CONTROLLER.format(gain=5.0))  # the same contents again: the same sweep
    assert main(["sweep", str(scen), "--out", str(out), "--resume"]) == 0
    assert "0 of 0 cases" in capsys.readouterr().out and out.read_bytes() == before


def test_fingerprint_follows_the_source_of_a_module_controller(tmp_path, monkeypatch):
    from rcbf.robustness.scenarios import fingerprint, user_files

    (tmp_path / "mypkg").mkdir()
    (tmp_path / "mypkg" / "__init__.py").write_text("")
    source = tmp_path / "mypkg" / "ctl.py"
    source.write_text(GAIN_CONTROLLER.format(gain=5.0))
    monkeypatch.syspath_prepend(str(tmp_path))
    cases = [{"case_id": "a", "controller": "mypkg.ctl:Gain"}, {"case_id": "b", "controller": "pd",
                                                                  "filter": "mypkg.ctl:Gain"}]
    assert user_files(cases) == [str(source)]
    first = fingerprint(cases)
    source.write_text(GAIN_CONTROLLER.format(gain=7.0))
    assert fingerprint(cases) != first
    source.write_text(GAIN_CONTROLLER.format(gain=5.0))
    assert fingerprint(cases) == first


def _grid_of(n_lambda: int, n_theta: int) -> str:
    lambdas = ", ".join(f"{30.0 + i}" for i in range(n_lambda))
    thetas = ", ".join(f"{1.0 + 0.001 * i}" for i in range(n_theta))
    return (f'[sweep]\nbackend = "linear"\nduration_s = 0.5\ncontrollers = ["rc-cbf"]\n'
            f"[[grid]]\nparams = {{ lambda = [{lambdas}], theta_max = [{thetas}] }}\n")


@pytest.mark.parametrize("n", [10, pytest.param(100, marks=pytest.mark.slow)])
def test_checking_a_filter_grid_designs_the_rc_once_and_reports_progress(tmp_path, monkeypatch, n):
    # Before: each case of an n x n grid of (lambda, theta_max) redid the RC design (about 30 ms), though
    # neither value enters it: 100 x 100 sat silent for 153 s before its first line.
    import rcbf.core.context as context
    import rcbf.core.design as design

    context._design.cache_clear()
    calls = []
    real = design.design_rc
    monkeypatch.setattr(design, "design_rc", lambda *a, **k: calls.append(1) or real(*a, **k))
    seen = []
    settings, cases = __import__("rcbf.robustness.scenarios", fromlist=["x"]).expand_settings(
        write(tmp_path, _grid_of(n, n)), progress=lambda *a: seen.append(a))
    assert len(cases) == 1 + n * n
    assert len(calls) == 1  # one plant, one set of gains, one period: one design
    for stage in ("expanding", "checking"):
        counts = [done for s, done, total in seen if s == stage]
        totals = {total for s, _, total in seen if s == stage}
        assert counts == sorted(counts) and counts[-1] == totals.pop() and not totals
    assert [done for s, done, _ in seen if s == "checking"][-1] == 1 + n * n


def test_preparation_progress_is_quiet_for_a_second_then_a_line_every_two(capsys):
    from rcbf.cli.sweep import _Preparing

    now = [0.0]
    prep = _Preparing("big.toml", clock=lambda: now[0])
    for t, done in ((0.0, 0), (0.5, 500), (1.2, 1000), (1.5, 1500), (3.3, 2000), (3.4, 2500)):
        now[0] = t
        prep("checking", done, 2500)
    now[0] = 0.0
    quick = _Preparing("small.toml", clock=lambda: now[0])
    quick("checking", 0, 4)
    now[0] = 0.1
    quick("checking", 4, 4)
    err = capsys.readouterr().err.splitlines()
    assert err == ["rcbf: sweep big.toml: checking cases: 0 of 2500 (0 s)",  # 1000 cases or more: at once
                   "rcbf: sweep big.toml: checking cases: 1000 of 2500 (1 s)",
                   "rcbf: sweep big.toml: checking cases: 2000 of 2500 (3 s)",
                   "rcbf: sweep big.toml: checking cases: 2500 of 2500 (3 s)"]


def test_a_unicode_sweep_name_on_an_ascii_terminal_is_escaped_not_a_traceback(tmp_path, monkeypatch):
    # Before: PYTHONIOENCODING=ascii rcbf sweep with name "wärme ✓" ended in UnicodeEncodeError at the summary.
    import io

    from rcbf.robustness.scenarios import fingerprint

    scen = write(tmp_path, '[sweep]\nname = "wärme ✓"\nbackend = "linear"\ncontrollers = ["pd"]\n')
    out = tmp_path / "out.csv"
    cases = expand(scen)
    results = ResultsFile(out, result_columns(), fingerprint(cases), resume=False)
    for c in cases:  # a finished sweep: resuming it runs nothing, and prints the name
        results.write({"case_id": c["case_id"], "controller": c["controller"]})
    results.close()
    streams = {name: io.TextIOWrapper(io.BytesIO(), encoding="ascii") for name in ("stdout", "stderr")}
    for name, stream in streams.items():
        monkeypatch.setattr(sys, name, stream)
    assert main(["sweep", str(scen), "--out", str(out), "--resume"]) == 0
    for stream in streams.values():
        stream.flush()
    text = {name: s.buffer.getvalue().decode("ascii") for name, s in streams.items()}
    assert text["stdout"].startswith("rcbf sweep w\\xe4rme \\u2713: 0 of 0 cases"), text
    assert "w\\xe4rme \\u2713: 1 cases" in text["stderr"], text


def test_results_written_by_the_committed_sweep_keep_this_versions_columns():
    # The column order comes from the registries (effects, parameters, metrics): a change of registration order
    # would make every results file written before refuse --resume. The committed robustness results are one.
    from pathlib import Path

    from rcbf.robustness.sweep import result_columns

    committed = Path(__file__).resolve().parents[1] / "bench" / "results" / "robustness.csv"
    with open(committed, newline="") as f:
        header = f.readline().strip().split(",")
    assert header == result_columns()


def test_the_sweeps_time_estimate_follows_each_cases_physics_step_and_check():
    # A case at a tenth of the reference step costs its physics part ten times over; the half-step check triples.
    from rcbf.backends.mujoco.options import PHYSICS_SHARE
    from rcbf.cli.sweep import _estimate_s

    base = {"case_id": "x", "controller": "pd", "backend": "mujoco", "duration_s": 2.0, "dt_check": False}
    coarse = _estimate_s([{**base, "physics_dt_s": 1e-4}])
    fine = _estimate_s([{**base, "physics_dt_s": 1e-5}])
    assert fine / coarse == pytest.approx((1 - PHYSICS_SHARE) + 10 * PHYSICS_SHARE, rel=1e-9)
    assert _estimate_s([{**base, "physics_dt_s": 1e-4, "dt_check": True}]) == pytest.approx(3 * coarse, rel=1e-12)
    linear = _estimate_s([{**base, "backend": "linear"}])
    assert linear < coarse / 10
    # A case with gear play runs as an ensemble (rcbf.robustness.ensemble): every member is counted, 4 at the
    # case's step and 4 at half of it, against the run and its check for a smooth case.
    from rcbf.robustness.ensemble import ENSEMBLE_PERTURBATIONS

    play = {**base, "physics_dt_s": 1e-4, "dt_check": True, "effects": {"backlash_rad": 0.004}}
    one = _estimate_s([{**play, "dt_check": False}])
    half = _estimate_s([{**play, "physics_dt_s": 5e-5, "dt_check": False}])
    assert _estimate_s([play]) == pytest.approx(ENSEMBLE_PERTURBATIONS * (one + half), rel=1e-12)
