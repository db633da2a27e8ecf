"""Sweep: scenario expansion, one-line errors, streaming CSV, resume after a hard kill, the Dask executor."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rcbf.cli.main import main
from rcbf.robustness.effects import EFFECTS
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


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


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
