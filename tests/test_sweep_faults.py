"""Sweep faults with real processes: the parent killed alone, two sweeps on one file, a huge grid, too many
workers, a Dask worker killed mid-case.

Timeouts here only keep a hung sweep from stalling the suite (each is many times what the step needs on two
shared cores); no test asserts on speed.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sweep_files import read_rows, write

from rcbf.cli.main import main
from rcbf.robustness.scenarios import MAX_CASES, expand
from rcbf.robustness.sweep import result_columns

REPO = Path(__file__).resolve().parents[1]
HANG_GUARD_S = 180.0  # a sweep step that takes this long is hung (each needs seconds)
GONE_WITHIN_S = 10.0  # the workers poll their parent every 0.5 s; the kernel's PDEATHSIG acts at once


def n_rows(path: Path) -> int:
    """Complete data rows in a results file being written (a row is written whole, then flushed)."""
    try:
        return max(0, path.read_bytes().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


def stat_fields(pid: int) -> list[str] | None:
    """/proc/PID/stat after the command name (state, ppid, ...), or None when the process is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()


def children(pid: int) -> dict[int, str]:
    """The processes whose parent is ``pid``, with their command lines (psutil is not a dependency)."""
    kids = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (f := stat_fields(int(entry))) is not None and int(f[1]) == pid:
            try:
                kids[int(entry)] = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                pass
    return kids


def running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie has exited: it only waits to be reaped)."""
    f = stat_fields(pid)
    return f is not None and f[0] not in ("Z", "X")


def wait_until(condition, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(step)
    return condition()


def sweep_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "rcbf", "sweep", *args]


def start(cmd: list[str], tmp_path: Path, name: str) -> tuple[subprocess.Popen, Path, Path]:
    """A sweep in its own process (and session: killing it alone must not touch pytest), output to files."""
    out, err = tmp_path / f"{name}.stdout", tmp_path / f"{name}.stderr"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=fo, stderr=fe, start_new_session=True)
    return proc, out, err


def stop(proc: subprocess.Popen, pids=()) -> None:
    """Clean-up after a failed assertion: end the sweep and the workers this test started, by pid."""
    for pid in (proc.pid, *pids):
        if running(pid):
            os.kill(pid, signal.SIGKILL)
    proc.wait(timeout=30)


# Cases of a few seconds each on MuJoCo (20 s simulated at about 16x real time, slower on shared cores), more
# than two workers finish before the kill, so both are inside a case when the parent dies.
BUSY = """
[sweep]
backend = "mujoco"
duration_s = 20.0
controllers = ["rc-cbf"]
[[grid]]
effects = { noise_rad = [1e-4, 2e-4, 3e-4, 4e-4, 5e-4] }
"""
N_BUSY = 1 + 5  # the nominal case + the grid, one controller


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killing_the_sweep_alone_ends_its_workers(tmp_path, sig):
    scen, out = write(tmp_path, BUSY), tmp_path / "out.csv"
    expected = {c["case_id"] for c in expand(scen)}
    assert len(expected) == N_BUSY
    proc, stdout, _ = start(sweep_cmd(str(scen), "--workers", "2", "--out", str(out)), tmp_path, "sweep")
    kids: dict[int, str] = {}
    try:
        assert wait_until(lambda: n_rows(out) >= 1 or proc.poll() is not None, HANG_GUARD_S)
        kids = children(proc.pid)
        workers = [p for p, cmd in kids.items() if "spawn_main" in cmd]
        # preconditions: two workers exist and cases remain, so they hold cases when the parent dies
        assert proc.poll() is None and len(workers) == 2, kids
        assert any("resource_tracker" in cmd for cmd in kids.values()), kids
        assert n_rows(out) < N_BUSY
        os.kill(proc.pid, sig)  # the parent alone, not its process group
        proc.wait(timeout=HANG_GUARD_S)
        assert wait_until(lambda: not any(running(p) for p in kids), GONE_WITHIN_S), \
            {p: kids[p] for p in kids if running(p)}
    finally:
        stop(proc, kids)
    rows = read_rows(out)
    ids = [r["case_id"] for r in rows]
    assert len(ids) == len(set(ids)) and set(ids) <= expected
    assert out.read_bytes().endswith(b"\n")  # no row cut short
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
    else:  # like Ctrl-C: the rows written stay, a summary, exit status 128 + 15
        assert proc.returncode == 143
        summary = stdout.read_text().strip().splitlines()
        assert len(summary) == 1 and "terminated" in summary[0], summary
        assert f"{len(rows)} of {N_BUSY} cases" in summary[0]


LOCKED = """
[sweep]
backend = "mujoco"
duration_s = 10.0
controllers = ["pd"]
[[grid]]
effects = { noise_rad = [1e-4, 2e-4, 3e-4, 4e-4, 5e-4, 6e-4, 7e-4] }
"""
N_LOCKED = 1 + 7


@pytest.mark.slow  # 10-16 s of process start-ups: in CI's second command
def test_a_second_sweep_on_the_same_out_is_refused_while_the_first_runs(tmp_path):
    scen, out = write(tmp_path, LOCKED), tmp_path / "out.csv"
    expected = sorted(c["case_id"] for c in expand(scen))
    assert len(expected) == N_LOCKED
    first, stdout, _ = start(sweep_cmd(str(scen), "--workers", "1", "--out", str(out)), tmp_path, "first")
    try:
        assert wait_until(lambda: n_rows(out) >= 1 or first.poll() is not None, HANG_GUARD_S)
        # --resume is the dangerous one: without the lock it would run the missing cases a second time
        seconds = [start(sweep_cmd(str(scen), "--workers", "1", "--out", str(out), *extra), tmp_path, name)
                   for name, extra in (("resume", ["--resume"]), ("plain", []))]
        for proc, _, _ in seconds:
            proc.wait(timeout=HANG_GUARD_S)
        first_held_it = first.poll() is None
        for proc, so, se in seconds:
            err = se.read_text().strip().splitlines()
            assert proc.returncode == 2 and len(err) == 1 and "another sweep" in err[0], (first_held_it, err)
            assert so.read_text() == ""
        # precondition: the first held the file the whole time (else this test would prove nothing)
        assert first_held_it, "the first sweep ended before the second ones tried the file"
        assert first.wait(timeout=HANG_GUARD_S) == 0
    finally:
        stop(first)
    lines = out.read_text().splitlines()
    assert lines.count(",".join(result_columns())) == 1 and lines[0] == ",".join(result_columns())
    assert sorted(r["case_id"] for r in read_rows(out)) == expected  # each case exactly once
    assert f"{N_LOCKED} of {N_LOCKED} cases" in stdout.read_text()


# Four lists of 100, 100, 100 and 4 levels, or a random block of 4e6 draws: 4e6 cases. Expanded into case dicts
# they need a few GB (the code before the up-front count took 2.6 GB); the refusal needs about 150 MB of address
# space (measured), so a limit of 512 MB leaves it a margin of 3 and stops any expansion.
HUGE_LIMIT_BYTES = 512 * 2**20
HUGE_LEVELS = {
    "effects": {"noise_rad": [1e-5 * (i + 1) for i in range(100)], "delay_samples": list(range(100))},
    "params": {"lambda": [10.0 + i for i in range(100)], "kp": [30.0, 35.0, 40.0, 45.0]},
}
HUGE = {
    "grid": "[[grid]]\n" + "\n".join(f"{table} = {{ " + ", ".join(f"{k} = {v}" for k, v in axes.items()) + " }"
                                     for table, axes in HUGE_LEVELS.items()),
    "random": "[[random]]\nn = 4000000\neffects = { noise_rad = [0.0, 0.001] }",
}


@pytest.mark.parametrize("kind", sorted(HUGE))
def test_a_huge_sweep_is_refused_before_it_is_expanded(tmp_path, kind):
    assert 100 * 100 * 100 * 4 > MAX_CASES
    scen = write(tmp_path, f'[sweep]\ncontrollers = ["rc-cbf"]\n{HUGE[kind]}\n')
    out = tmp_path / "out.csv"
    # The limit makes an expansion fail (MemoryError: a traceback, exit 1) where the refusal must not need it.
    code = ("import resource, sys\n"
            f"resource.setrlimit(resource.RLIMIT_AS, ({HUGE_LIMIT_BYTES}, {HUGE_LIMIT_BYTES}))\n"
            "from rcbf.cli.main import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    res = subprocess.run([sys.executable, "-c", code, "sweep", str(scen), "--out", str(out)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)  # hang guard: the refusal takes < 1 s
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(err) == 1, res.stderr[-2000:]
    assert str(scen) in err[0] and f"{MAX_CASES}" in err[0] and "4e+06" in err[0]
    assert not out.exists()


@pytest.mark.slow  # 10-16 s of process start-ups: in CI's second command
def test_more_workers_than_cases_and_cores(tmp_path):
    scen = write(tmp_path, '[sweep]\nbackend = "linear"\nduration_s = 2.0\n')  # the nominal case of 4 controllers
    out = tmp_path / "out.csv"
    assert len(expand(scen)) == 4
    proc, stdout, stderr = start(sweep_cmd(str(scen), "--workers", "1000", "--out", str(out)), tmp_path, "sweep")
    seen: set[int] = set()
    try:
        while proc.poll() is None:  # every worker lives from its start to the end of the sweep (seconds)
            seen |= {p for p, cmd in children(proc.pid).items() if "spawn_main" in cmd}
            time.sleep(0.02)
        proc.wait(timeout=HANG_GUARD_S)
    finally:
        stop(proc, seen)
    assert proc.returncode == 0, stderr.read_text()
    assert 1 <= len(seen) <= 4
    err = stderr.read_text().strip().splitlines()
    warnings = [line for line in err if line.startswith("rcbf: warning:")]
    assert len(warnings) == 1 and "--workers 1000" in warnings[0] and "cores" in warnings[0], err
    upfront = [line for line in err if line.startswith("rcbf sweep ")]
    assert len(upfront) == 1 and "4 cases, 4 to run on 4 worker(s)" in upfront[0], err
    assert " estimated " in upfront[0] and upfront[0].rstrip().endswith((" s", " min", " h")), upfront
    assert sorted(r["controller"] for r in read_rows(out)) == ["pd", "pd-cbf", "rc", "rc-cbf"]
    assert "4 of 4 cases run on 4 worker(s)" in stdout.read_text()


# Cases of about a second each, so that a worker killed after the first row holds one.
DASK = """
[sweep]
backend = "mujoco"
duration_s = 6.0
controllers = ["pd"]
[[grid]]
effects = { noise_rad = [1e-4, 2e-4, 3e-4, 4e-4, 5e-4] }
"""
N_DASK = 1 + 5


# allowed-failures 3 is Dask's default: the scheduler reschedules the lost task. With 0 it marks the task failed
# (KilledWorker) at the first death, and the sweep must submit the case again itself.
@pytest.mark.slow  # 25-45 s each (a local Dask cluster): in CI's second command
@pytest.mark.parametrize("allowed_failures", [3, 0])
def test_dask_worker_killed_mid_sweep_loses_and_duplicates_nothing(tmp_path, allowed_failures):
    distributed = pytest.importorskip("distributed")
    import dask

    scen, out = write(tmp_path, DASK), tmp_path / "out.csv"
    expected = sorted(c["case_id"] for c in expand(scen))
    assert len(expected) == N_DASK
    killed: dict = {}

    def kill_a_busy_worker(address: str, stop_event: threading.Event) -> None:
        with distributed.Client(address, timeout="30s") as client:
            while not stop_event.is_set() and n_rows(out) < 1:
                time.sleep(0.05)
            while not stop_event.is_set():
                busy = {w: keys for w, keys in client.processing().items() if keys}
                if busy:
                    worker, keys = next(iter(busy.items()))
                    pid = client.run(os.getpid, workers=[worker])[worker]
                    os.kill(pid, signal.SIGKILL)
                    killed.update(pid=pid, keys=list(keys))
                    return
                time.sleep(0.05)

    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures}), \
            distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                     protocol="tcp", dashboard_address=None) as cluster:
        done = threading.Event()
        killer = threading.Thread(target=kill_a_busy_worker, args=(cluster.scheduler_address, done), daemon=True)
        killer.start()
        try:
            rc = main(["sweep", str(scen), "--out", str(out), "--dask", cluster.scheduler_address])
        finally:
            done.set()
            killer.join(timeout=60)
    # precondition: a worker died while it held a case (else nothing was tested)
    assert killed.get("keys"), "no worker was killed while running a case"
    rows = read_rows(out)
    assert rc == 0 and [r["error"] for r in rows] == [""] * len(rows), [r["error"] for r in rows]
    assert sorted(r["case_id"] for r in rows) == expected  # every case exactly once


# ------------------------------------------------------------------------------------ a case whose process dies

# A controller that dies at its tenth step in the case theta_max = 1.05 (HOW: a signal, an exit, ...) while a
# marker file exists, and is a plain P controller otherwise (so the healthy rows are not all alike).
DYING = """
import math
import os
import signal

MARKER = {marker!r}


class MaybeDies:
    def __init__(self, ctx):
        self.dies = abs(ctx.cbf.theta_max_rad - 1.05) < 1e-9 and os.path.exists(MARKER)
        self.k = 0

    def step(self, obs):
        self.k += 1
        if self.dies and self.k == 10:
            {how}
        return 5.0 * obs.e
"""
HOW = {"SIGKILL": "os.kill(os.getpid(), signal.SIGKILL)", "os._exit": "os._exit(5)"}
DIES_SAYS = {"SIGKILL": "was killed by SIGKILL", "os._exit": "exited with status 5"}
DYING_SWEEP = """
[sweep]
backend = "linear"
duration_s = 0.5
controllers = ["ctl.py:MaybeDies"]
[[grid]]
params = { theta_max = [1.0, 1.01, 1.02, 1.03, 1.04, 1.05, 1.06, 1.07, 1.08, 1.09, 1.1] }
"""
N_DYING = 1 + 11  # the nominal case and the grid


def _same_metrics(row: dict, alone: dict) -> bool:
    """A CSV row's metrics equal those of the same case run alone (the CSV holds repr(float): exact)."""
    from rcbf.robustness.cases import ROW_METRICS

    def value(v):
        return None if v in ("", None) else float(v)

    for key in (*ROW_METRICS, "steps_run"):
        a, b = value(row[key]), value(alone[key])
        if not (a == b or (a is not None and b is not None and math.isnan(a) and math.isnan(b))):
            return False
    return True


@pytest.mark.slow  # three sweeps, each spawning its workers (about 15 s on two shared cores)
@pytest.mark.parametrize("how", sorted(HOW))
def test_a_case_whose_process_dies_is_its_own_crash_row_and_resume_runs_it_again(tmp_path, capsys, how):
    # Before: one case dying at step 10 in a sweep of 12 on 2 workers made all 12 rows BrokenProcessPool, and
    # --resume then ran nothing ("0 to run").
    from rcbf.robustness.cases import run_case

    marker = tmp_path / "dies"
    marker.touch()
    write(tmp_path, DYING.format(marker=str(marker), how=HOW[how]), "ctl.py")
    scen, out = write(tmp_path, DYING_SWEEP), tmp_path / "out.csv"
    cases = {c["case_id"]: c for c in expand(scen)}
    assert len(cases) == N_DYING
    culprit = next(i for i, c in cases.items() if c.get("params", {}).get("theta_max") == 1.05)
    assert main(["sweep", str(scen), "--workers", "2", "--out", str(out)]) == 1
    summary = capsys.readouterr().out
    assert f"{N_DYING} of {N_DYING} cases" in summary and "1 crashed" in summary, summary
    rows = {r["case_id"]: r for r in read_rows(out)}
    assert sorted(rows) == sorted(cases)  # every case exactly once
    assert rows[culprit]["error"].startswith("crashed:") and DIES_SAYS[how] in rows[culprit]["error"]
    healthy = [i for i in cases if i != culprit]
    assert [rows[i]["error"] for i in healthy] == [""] * (N_DYING - 1)
    # each healthy row is what the same case gives when run alone, here, without any pool
    assert all(_same_metrics(rows[i], run_case(cases[i])) for i in healthy)

    before = out.read_bytes()
    assert main(["sweep", str(scen), "--out", str(out), "--resume", "--no-retry-crashed"]) == 0
    assert out.read_bytes() == before and "0 of 0 cases" in capsys.readouterr().out

    marker.unlink()  # whatever killed it (say the OOM killer) is gone: --resume runs that case again, alone
    assert main(["sweep", str(scen), "--workers", "2", "--out", str(out), "--resume"]) == 0
    assert "1 of 1 cases" in capsys.readouterr().out
    again = read_rows(out)
    assert sorted(r["case_id"] for r in again) == sorted(cases)  # the crash row replaced, not added to
    by_id = {r["case_id"]: r for r in again}
    assert by_id[culprit]["error"] == "" and _same_metrics(by_id[culprit], run_case(cases[culprit]))
    assert all(by_id[i] == rows[i] for i in healthy)  # the other rows kept as they were
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
