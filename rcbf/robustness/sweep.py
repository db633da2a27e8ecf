"""Sweeps: the cases of a scenario file run on local processes or a Dask cluster, streamed to a CSV.

The scenario file format, its validation and its expansion into cases with stable ``case_id`` values are in
:mod:`rcbf.robustness.scenarios`.

Results go to one CSV, one row per finished case, flushed and fsync'd at once, so a killed sweep loses only the
cases in flight. Every row carries the sweep's ``fingerprint`` (its cases, rcbf's version and the MJCF): a file
is resumed only by the same sweep, and only one sweep writes a file at a time (an exclusive lock on it).
Resuming drops a truncated last line, keeps every complete row and runs only the missing case ids. A case that
raises gets a row whose ``error`` column holds the message (the column is always present and empty when the
case ran); such a row counts as done on resume (delete the row to retry it).

Local workers are spawned processes that stop on their own within about a second when the sweep's process
dies, however it dies (they watch their parent).
"""

from __future__ import annotations

import contextlib
import csv
import io
import multiprocessing
import os
import signal
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

from rcbf.core.config import ConfigError, describe, one_line
from rcbf.robustness.cases import PARAMETERS, ROW_METRICS, case_row_head
from rcbf.robustness.effects import EFFECTS
from rcbf.robustness.ensemble import NUMERICS_COLUMNS

DASK_CONNECT_TIMEOUT = "10s"  # how long to wait for a Dask scheduler before a one-line error
PARENT_POLL_S = 0.5  # how often a local worker checks that the sweep's process is still there
DASK_RESUBMITS = 2  # times a case is submitted again after the cluster gave up on it (KilledWorker)


def result_columns() -> list[str]:
    """The CSV header of a results file: identification, every effect and parameter, the metrics, outcome."""
    return ["case_id", "controller", "filter", "backend", "remedy", "seed", *EFFECTS, *PARAMETERS, *ROW_METRICS,
            "rc_growth", "rc_diverged", "diverged", "steps_run", "n_planned", "stop_reason", *NUMERICS_COLUMNS,
            "error", "fingerprint"]


# --------------------------------------------------------------------------------------------- results file


def error_row(case: dict, exc: BaseException) -> dict:
    """The result row of a case that raised: its identification, effects and parameters, the message."""
    return {**case_row_head(case), "error": describe(exc)}


class ResultsFile:
    """The results CSV of one sweep, held with an exclusive lock from opening to :meth:`close`.

    Parameters
    ----------
    path : the CSV.
    columns : its header.
    fingerprint : this sweep's fingerprint; existing rows must carry it.
    resume : whether an existing, non-empty file may be continued.

    Raises
    ------
    ConfigError
        When another sweep holds the file, when it exists without ``resume``, or when its header or its rows'
        fingerprint differ from this sweep's (the file is then left unchanged).
    """

    def __init__(self, path: str | os.PathLike, columns: list[str], fingerprint: str, resume: bool) -> None:
        self.path, self.columns, self.fingerprint = Path(path), columns, fingerprint
        self._file = open(self.path, "a+b")
        try:
            _lock(self._file, self.path)
            self.done = self._recover(resume)
        except BaseException:
            self._file.close()
            raise
        self._text = open(self._file.fileno(), "a", newline="", encoding="utf-8", closefd=False)
        self._csv = csv.DictWriter(self._text, fieldnames=columns, extrasaction="ignore")
        if self._file.tell() == 0:
            self._csv.writeheader()
            self._sync()

    def _recover(self, resume: bool) -> set[str]:
        """Check the existing content, cut a truncated last line, and return the case ids it holds.

        Nothing is changed unless the content is this sweep's: a file that is not a results CSV of this layout,
        or holds rows of another sweep, is refused as it is. The only cuts are a truncated last row and a
        truncated header (a sweep killed while writing them).
        """
        f = self._file
        f.seek(0)
        data = f.read()
        if not data:
            return set()
        if not resume:
            raise ConfigError(f"--out {self.path} exists and is not empty; pass --resume to continue it "
                              "or choose another file")
        header_line = (",".join(self.columns) + "\r\n").encode()  # the csv module ends lines with \r\n
        end = data.find(b"\n") + 1
        if not end:  # no complete line: only a header cut short may be replaced, anything else is not ours
            if not (header_line.startswith(data) or header_line.replace(b"\r", b"").startswith(data)):
                raise ConfigError(f"--out {self.path}: not a results CSV (its first line is not this sweep's "
                                  "header); use a new --out file")
            f.truncate(0)
            return set()
        end = data.rfind(b"\n") + 1
        try:
            text = data[:end].decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError(f"--out {self.path}: not a results CSV (it is not UTF-8 text)") from None
        try:
            rows = list(csv.reader(io.StringIO(text, newline="")))
        except csv.Error as ex:
            raise ConfigError(f"--out {self.path}: not a results CSV ({one_line(ex)})") from None
        if not rows or rows[0] != self.columns:
            raise ConfigError(f"--out {self.path}: its columns differ from this version's results layout; "
                              "use a new --out file")
        done, foreign = set(), 0
        where = self.columns.index("fingerprint")
        for row in rows[1:]:
            if not row:
                continue
            if len(row) != len(self.columns) or row[where] != self.fingerprint:
                foreign += 1
                continue
            done.add(row[0])
        if foreign:
            raise ConfigError(f"--out {self.path}: {foreign} of its rows come from another sweep (another scenario "
                              "file, rcbf version or model); resume it with that sweep, or use a new --out file")
        if end < len(data):
            f.truncate(end)
        f.seek(0, os.SEEK_END)
        return done

    def _sync(self) -> None:
        self._text.flush()
        os.fsync(self._file.fileno())

    def write(self, row: dict) -> None:
        """Write one row (missing columns empty, ``None`` empty) with the fingerprint, and make it durable."""
        values = {c: ("" if row.get(c) is None else row.get(c)) for c in self.columns}
        values["fingerprint"] = self.fingerprint
        self._csv.writerow(values)
        self._sync()

    def close(self) -> None:
        self._text.close()
        self._file.close()  # releases the lock


def _lock(f, path: Path) -> None:
    """An exclusive, non-blocking lock on the open file (released when it closes or the process dies)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise ConfigError(f"--out {path}: another sweep is writing this file; wait for it or use another "
                          "--out") from None


# --------------------------------------------------------------------------------------------- executors


def _watch_parent(parent: int) -> None:
    """End this worker when the sweep's process is gone (it is then re-parented), checked every PARENT_POLL_S."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _init_worker(parent: int) -> None:
    """Pool-worker initializer: Ctrl-C and SIGTERM are the parent's to handle; die with the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(Exception):  # Linux: the kernel kills us with the parent; elsewhere the watcher does
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _safe_run(case: dict) -> dict:
    """``run_case`` that returns an error row instead of raising (runs in the worker)."""
    from rcbf.robustness.cases import run_case

    try:
        row = run_case(case)
        row.setdefault("error", "")
        return row
    except (Exception, SystemExit) as ex:  # a sweep records failures (user code calling exit too), not stop
        return error_row(case, ex)


def run_local(cases: list[dict], workers: int) -> Iterator[dict]:
    """Run cases on a pool of ``workers`` spawned processes; yield rows as they finish.

    Closing the generator (or an exception in the consumer, e.g. Ctrl-C) cancels the cases not started and
    stops the worker processes.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(os.getpid(),))
    try:
        pending = {pool.submit(_safe_run, c): c for c in cases}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                case = pending.pop(fut)
                try:
                    yield fut.result()
                except Exception as ex:  # the worker died (e.g. a crash in native code)
                    yield error_row(case, ex)
    finally:
        procs = list(getattr(pool, "_processes", {}).values())  # to stop cases in flight at once
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)


def connect_dask(address: str):
    """A :class:`distributed.Client` for ``address``, or a one-line ConfigError."""
    from distributed import Client

    try:
        return Client(address, timeout=DASK_CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as ex:
        raise ConfigError(f"--dask {address}: cannot connect to a Dask scheduler ({one_line(ex)})") from None


def run_dask(cases: list[dict], client) -> Iterator[dict]:
    """Run cases on a Dask cluster through ``client``; yield one row per case as they finish; cancel on close.

    A worker lost mid-case has its case rescheduled by the scheduler on another worker. When the scheduler
    gives up on a task instead (``KilledWorker``: the workers running it died more than its
    ``distributed.scheduler.allowed-failures`` times; task ``retries`` do not apply to that), the case is
    submitted again, up to DASK_RESUBMITS times, before its row records the failure. Each case yields exactly
    one row, so a case is neither lost nor written twice (tested by killing a worker).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    def submit(case: dict):
        return client.submit(_safe_run, case, pure=False, key=f"rcbf-case-{case['case_id']}-{uuid.uuid4().hex}")

    futures = {submit(c): (c, 0) for c in cases}
    running = as_completed(list(futures))
    try:
        for fut in running:
            case, resubmits = futures.pop(fut)
            try:
                row = fut.result()
            except KilledWorker as ex:  # the cluster lost the workers running it, not the case's own failure
                if resubmits < DASK_RESUBMITS:
                    again = submit(case)
                    futures[again] = (case, resubmits + 1)
                    running.add(again)
                    continue
                row = error_row(case, ex)
            except Exception as ex:  # the task failed for good in the cluster (run_case's errors are rows)
                row = error_row(case, ex)
            yield row
    finally:
        client.cancel([f for f in futures if not f.done()])


__all__ = ["ResultsFile", "connect_dask", "error_row", "result_columns", "run_dask", "run_local"]
