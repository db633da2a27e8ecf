"""Outputs of the sweep, the report and the paper tables on a full disk: one line naming the flag and the file,
exit status 1, no traceback, nothing half-written left in place, nothing computed lost.

A full disk is a file-size limit here (RLIMIT_FSIZE, with SIGXFSZ ignored, so a write past it fails with EFBIG
as a full disk fails with ENOSPC), set in the child process only.
"""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sweep_files import read_rows, write

from rcbf.robustness.cases import effect_columns
from rcbf.robustness.scenarios import expand
from rcbf.robustness.sweep import result_columns

REPO = Path(__file__).resolve().parents[1]
HANG_GUARD_S = 300  # only so that a hung command fails the test instead of stalling it; nothing is timed


def _limit(n_bytes: int):
    def apply() -> None:
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, n_bytes))

    return apply


def _rcbf(args: list[str], cwd: Path, limit: int | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rcbf", *args], cwd=cwd, capture_output=True, text=True,
                          preexec_fn=_limit(limit) if limit else None, timeout=HANG_GUARD_S)


def _errors(res: subprocess.CompletedProcess) -> list[str]:
    assert "Traceback" not in res.stderr, res.stderr
    return [line for line in res.stderr.splitlines() if line.startswith("rcbf: error:")]


SWEEP = """
[sweep]
backend = "linear"
duration_s = 0.2
[[grid]]
effects = { delay_samples = [1, 2, 3, 4] }
"""
N_SWEEP = 4 * (1 + 4)  # the four paper controllers, nominal and four delays
SWEEP_LIMIT = 2 * 1024  # the header (about 550 bytes) and a few rows (about 200 each), far from all twenty


@pytest.mark.slow  # two sweeps in their own processes (about 15 s on two shared cores)
def test_a_full_disk_under_the_sweep_names_out_keeps_the_rows_and_resumes(tmp_path):
    # Before: "rcbf: error: [Errno 28] No space left on device", without the file or the flag.
    scen, out = write(tmp_path, SWEEP), tmp_path / "out.csv"
    expected = sorted(c["case_id"] for c in expand(scen))
    assert len(expected) == N_SWEEP
    res = _rcbf(["sweep", str(scen), "--workers", "1", "--out", str(out)], tmp_path, SWEEP_LIMIT)
    errors = _errors(res)
    assert res.returncode == 1 and len(errors) == 1, res.stderr
    assert f"--out {out}" in errors[0] and "cannot write" in errors[0] and "--resume" in errors[0]
    kept = read_rows(out)[:-1] if not out.read_bytes().endswith(b"\n") else read_rows(out)
    assert 0 < len(kept) < N_SWEEP  # precondition: the limit stopped the sweep part way
    assert f"{len(kept)} of {N_SWEEP} cases" in res.stdout  # the summary counts the rows made durable
    res = _rcbf(["sweep", str(scen), "--workers", "1", "--out", str(out), "--resume"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert sorted(r["case_id"] for r in read_rows(out)) == expected  # every case exactly once


def _results(path: Path) -> Path:
    """A small results table with one swept parameter (lambda) and no effect (the report plots it)."""
    cols = result_columns()
    rows = []
    for i, lam in enumerate((None, 30.0, 130.0)):
        rows.append({"case_id": f"c{i}", "controller": "rc-cbf", "backend": "linear", "remedy": "none", "seed": 0,
                     **effect_columns({}), "lambda": lam, "max_violation_rad": 1e-3 * i,
                     "max_violation_sampled_rad": 0.0, "rms_ess_deg": 0.1, "steps_run": 400, "error": ""})
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


@pytest.mark.slow  # two reports in their own processes (matplotlib's import: about 15 s on two shared cores)
def test_a_full_disk_under_the_report_names_out_and_the_file(tmp_path):
    # Before: "[Errno 28] No space left on device" (no path) and a PNG cut short in place.
    results, rep = _results(tmp_path / "results.csv"), tmp_path / "rep"
    res = _rcbf(["report", str(results), "--out", str(rep)], tmp_path, 8 * 1024)  # a PNG is tens of KB
    errors = _errors(res)
    assert res.returncode == 1 and len(errors) == 1, res.stderr
    assert f"--out {rep}: cannot write {rep / 'param-lambda.png'}" in errors[0], errors
    assert [p.name for p in rep.iterdir()] == []  # nothing half-written: no PNG, no .part
    res = _rcbf(["report", str(results), "--out", str(rep)], tmp_path)
    assert res.returncode == 0 and (rep / "param-lambda.png").exists(), res.stderr


@pytest.mark.slow  # the paper's eight runs (about 10 s on two shared cores)
def test_a_full_disk_under_paper_markdown_names_it_and_still_prints_the_tables(tmp_path):
    # Before: "[Errno 28] No space left on device" (no path, no flag) and no tables on stdout.
    md = tmp_path / "tables.md"
    res = _rcbf(["paper", "--duration", "0.5", "--markdown", str(md)], tmp_path, 512)
    errors = _errors(res)
    assert res.returncode == 1 and len(errors) == 1, res.stderr
    assert f"--markdown {md}: cannot write" in errors[0], errors
    assert "Table 2" in res.stdout  # the tables computed are still shown
    assert list(tmp_path.iterdir()) == []  # no tables.md, no .part


# ------------------------------------------------------------------- the same messages, in-process (fast)

ENOSPC = OSError(28, "No space left on device")


def test_a_results_row_that_cannot_be_written_names_out(tmp_path, monkeypatch):
    from rcbf.robustness.sweep import ResultsFile, WriteError

    out = tmp_path / "out.csv"
    results = ResultsFile(out, result_columns(), "f" * 12, resume=False)
    results.write({"case_id": "a"})

    def full(fd):
        raise ENOSPC

    monkeypatch.setattr("rcbf.robustness.sweep.os.fsync", full)
    with pytest.raises(WriteError) as info:
        results.write({"case_id": "b"})
    monkeypatch.undo()
    results.close()
    assert str(info.value).startswith(f"--out {out}: cannot write (No space left on device)")
    assert results.n_written == 1  # the row that failed is not counted


def test_a_report_file_that_cannot_be_written_names_out_and_the_file(tmp_path, capsys, monkeypatch):
    from rcbf.cli.main import main

    monkeypatch.setattr("rcbf.robustness.report._predictor", lambda: None)

    def full(fig, path, **kw):
        raise ENOSPC

    monkeypatch.setattr("matplotlib.figure.Figure.savefig", full)
    results, rep = _results(tmp_path / "results.csv"), tmp_path / "rep"
    assert main(["report", str(results), "--out", str(rep)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rcbf: error: --out {rep}: cannot write {rep / 'param-lambda.png'} (No space left on device)"]
    assert [p.name for p in rep.iterdir()] == []
