"""Sweeps: the cases of a scenario file run on local processes or a Dask cluster, streamed to a CSV.

The scenario file format, its validation and its expansion into cases with stable ``case_id`` values are in
:mod:`rcbf.robustness.scenarios`.

Results go to one CSV, one row per finished case, flushed and fsync'd at once, so a killed sweep loses only the
cases in flight. Every row carries the sweep's ``fingerprint`` (its cases, rcbf's version, the MJCF and the
contents of the user code the cases name): a file is resumed only by the same sweep, and only one sweep writes a
file at a time (an exclusive lock on it). Resuming drops a truncated last line, keeps every complete row and
runs only the missing case ids. A case that raises gets a row whose ``error`` column holds the message (the
column is always present and empty when the case ran); such a row counts as done on resume (delete the row to
retry it). A case whose process died (a signal, the out-of-memory killer, a segmentation fault, ``os._exit``)
gets a crash row (its ``error`` begins ``crashed:``) and the other cases run on; resuming runs such cases again
unless asked to keep their rows.

Local workers are spawned processes, each holding one case at a time (so a death names its case), that stop on
their own within about a second when the sweep's process dies, however it dies (they watch their parent).
"""

from __future__ import annotations

import contextlib
import csv
import io
import multiprocessing
import os
import signal
import stat
import tempfile
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterator
from pathlib import Path

from rcbf.core.config import ConfigError, describe, one_line
from rcbf.parts.effects import EFFECTS
from rcbf.robustness.cases import PARAMETERS, ROW_METRICS, case_row_head
from rcbf.robustness.ensemble import NUMERICS_COLUMNS

DASK_CONNECT_TIMEOUT = "10s"  # how long to wait for a Dask scheduler before a one-line error
PARENT_POLL_S = 0.5  # how often a local worker checks that the sweep's process is still there
DASK_RESUBMITS = 2  # times a case is submitted again after the cluster gave up on it (KilledWorker)
CRASHED = "crashed:"  # how the error of a case whose process died begins (never a Python exception's "Type: ...")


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
    retry_crashed : on resume, whether the rows of cases whose process died (:func:`is_crash`) are removed, so
        that those cases run again (the file is then rewritten beside the old one and renamed onto it).

    Attributes
    ----------
    done : the case ids the file holds rows for (those to skip).
    n_written : rows written through this object, each counted once it is durable.
    retried : the case ids whose crash rows were removed to run again.

    Raises
    ------
    ConfigError
        When another sweep holds the file, when it exists without ``resume``, or when its header or its rows'
        fingerprint differ from this sweep's (the file is then left unchanged).
    """

    def __init__(self, path: str | os.PathLike, columns: list[str], fingerprint: str, resume: bool,
                 retry_crashed: bool = True) -> None:
        self.path, self.columns, self.fingerprint = Path(path), columns, fingerprint
        self.n_written = 0
        self.retried: set[str] = set()
        self._file = open(self.path, "a+b")
        try:
            _lock(self._file, self.path)
            self.done = self._recover(resume, retry_crashed)
        except BaseException:
            self._file.close()
            raise
        self._text = open(self._file.fileno(), "a", newline="", encoding="utf-8", closefd=False)
        self._csv = csv.DictWriter(self._text, fieldnames=columns, extrasaction="ignore")
        if self._file.tell() == 0:
            self._guarded(self._csv.writeheader)

    def _recover(self, resume: bool, retry_crashed: bool) -> set[str]:
        """Check the existing content, cut a truncated last line, and return the case ids it holds.

        Nothing is changed unless the content is this sweep's: a file that is not a results CSV of this layout,
        or holds rows of another sweep, is refused as it is. The only cuts are a truncated last row and a
        truncated header (a sweep killed while writing them), and with ``retry_crashed`` the crash rows.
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
        done, crashed, foreign = set(), set(), 0
        where, error = self.columns.index("fingerprint"), self.columns.index("error")
        for row in rows[1:]:
            if not row:
                continue
            if len(row) != len(self.columns) or row[where] != self.fingerprint:
                foreign += 1
                continue
            (crashed if is_crash(row[error]) else done).add(row[0])
        if foreign:
            raise ConfigError(f"--out {self.path}: {foreign} of its rows come from another sweep (another scenario "
                              "file, rcbf version, model or user code); resume it with that sweep, or use a new "
                              "--out file")
        self.retried = crashed - done if retry_crashed else set()
        if self.retried:
            self._replace([row for row in rows if not (len(row) == len(self.columns) and row[0] in self.retried)])
            return done
        done |= crashed
        if end < len(data):
            self._guarded(lambda: f.truncate(end))
        f.seek(0, os.SEEK_END)
        return done

    def _replace(self, rows: list[list[str]]) -> None:
        """Make the file hold ``rows`` alone, atomically: written beside it, locked, fsync'd, renamed onto it.

        The new file is locked before it takes the name, so no other sweep can open it unlocked in between; a
        sweep killed here leaves the old file whole (and a hidden ``.part`` beside it).
        """
        target = os.path.realpath(self.path)
        folder = os.path.dirname(target)
        buf = io.StringIO(newline="")
        csv.writer(buf).writerows(rows)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(target)}.", suffix=".part", dir=folder)
        except OSError as ex:
            raise WriteError(f"--out {self.path}: cannot write beside it to drop its crash rows "
                             f"({ex.strerror})") from None
        new = os.fdopen(fd, "a+b")
        try:
            _lock(new, self.path)
            new.write(buf.getvalue().encode("utf-8"))
            new.flush()
            os.fsync(new.fileno())
            os.chmod(tmp, stat.S_IMODE(os.fstat(self._file.fileno()).st_mode))
            os.replace(tmp, target)
        except BaseException as ex:
            new.close()
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            if isinstance(ex, OSError) and not isinstance(ex, WriteError):
                raise WriteError(f"--out {self.path}: cannot write beside it to drop its crash rows "
                                 f"({ex.strerror or describe(ex)}); the file is unchanged") from None
            raise
        self._file.close()
        self._file = new
        with contextlib.suppress(OSError):  # the rename made durable (best effort: not every system allows it)
            dir_fd = os.open(folder, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)

    def _guarded(self, write) -> None:
        """Run ``write``, flush and fsync; a failure becomes a WriteError naming --out and what is kept."""
        try:
            write()
            if hasattr(self, "_text"):
                self._text.flush()
            os.fsync(self._file.fileno())
        except OSError as ex:
            raise WriteError(f"--out {self.path}: cannot write ({ex.strerror or describe(ex)}); the rows before "
                             "this one are kept (continue with --resume once there is room)") from None


    def write(self, row: dict) -> None:
        """Write one row (missing columns empty, ``None`` empty) with the fingerprint, make it durable, count it.

        Raises
        ------
        WriteError
            When the row cannot be written (a full disk): it names --out; the rows before are kept.
        """
        values = {c: ("" if row.get(c) is None else row.get(c)) for c in self.columns}
        values["fingerprint"] = self.fingerprint
        self._guarded(lambda: self._csv.writerow(values))
        self.n_written += 1

    def close(self) -> None:
        with contextlib.suppress(OSError):  # a row that could not be written: the error was raised by write()
            self._text.close()
        self._file.close()  # releases the lock


class WriteError(OSError):
    """A results row or header that could not be written; the message names --out (no errno prefix)."""

    def __str__(self) -> str:
        return str(self.args[0])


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


STARTED = "started"  # what a worker sends when it takes a case, before its row
UNSTARTED_DEATHS = 3  # a case whose worker died this many times before starting it gets a crash row


def _serve(conn, parent: int) -> None:
    """A local worker's life: receive a case, say it started, send back its row; until told to stop (``None``)
    or orphaned."""
    _init_worker(parent)
    while True:
        try:
            case = conn.recv()
        except (EOFError, OSError):  # the sweep's end of the pipe is gone
            return
        if case is None:
            return
        conn.send(STARTED)
        conn.send(_safe_run(case))


def how_it_died(exitcode: int | None) -> str:
    """The end of a worker process in words (its exit code as multiprocessing reports it)."""
    if exitcode is None:
        return "stopped answering"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"was killed by {name}"
    return f"exited with status {exitcode}"


def crash_row(case: dict, how: str) -> dict:
    """The row of a case whose process died while running it: an error that ``--resume`` runs again."""
    return {**case_row_head(case), "error": f"{CRASHED} the process running this case {how} (a signal, the "
            "out-of-memory killer, a crash in native code or os._exit in its code); the other cases are unaffected"}


def is_crash(error: str) -> bool:
    """Whether a row's ``error`` says that its process died (not an exception of the case's own)."""
    return error.startswith(CRASHED)


class _Worker:
    """One spawned worker process and the sweep's end of its pipe; it holds at most one case at a time."""

    def __init__(self, ctx) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child, os.getpid()), daemon=True)
        self.process.start()
        child.close()
        self.case: dict | None = None
        self.started = False  # whether the process said it took self.case

    def give(self, case: dict) -> None:
        self.case, self.started = case, False
        with contextlib.suppress(OSError):  # a process already dead: its sentinel tells
            self.conn.send(case)

    def receive(self) -> dict | None:
        """The row of its case once it is there; None while the case runs or when the process died."""
        try:
            while self.conn.poll():
                message = self.conn.recv()
                if message == STARTED:
                    self.started = True
                    continue
                return message
        except (EOFError, OSError):  # the process died (its end of the pipe closed)
            pass
        return None

    def stop(self) -> None:
        """Ask the process to end, then make sure it does (a worker in the middle of a case is terminated)."""
        if self.case is None:
            with contextlib.suppress(OSError):
                self.conn.send(None)
        else:
            self.process.terminate()

    def join(self) -> None:
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=5)
        self.conn.close()


def run_local(cases: list[dict], workers: int) -> Iterator[dict]:
    """Run cases on ``workers`` spawned processes; yield one row per case as they finish.

    Each worker holds one case at a time and says when it starts it, so a worker that dies (a signal, the
    out-of-memory killer, a segmentation fault, ``os._exit`` in user code) names its case exactly: that case's
    row is a crash row (:func:`crash_row`), a new worker takes the dead one's place, and the other cases run
    on. A case handed to a worker that died before starting it is handed to the next (up to UNSTARTED_DEATHS
    times). Closing the generator (or an exception in the consumer, e.g. Ctrl-C) stops the workers, those in
    the middle of a case at once.
    """
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")
    queue = deque(cases)
    unstarted: dict[str, int] = {}  # case id -> deaths of its worker before it started
    pool: list[_Worker] = []
    try:
        for _ in range(max(1, min(workers, len(cases)))):
            pool.append(_Worker(ctx))
        for w in pool:
            if queue:
                w.give(queue.popleft())
        while any(w.case is not None for w in pool):
            busy = [w for w in pool if w.case is not None]
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for i, w in enumerate(pool):
                if w.case is None or not ({w.conn, w.process.sentinel} & ready):
                    continue
                case, row = w.case, w.receive()
                if row is None and w.process.is_alive():  # it said it started: the row comes later
                    continue
                if row is None:  # dead: the case it held is the culprit, unless it never started it
                    w.process.join(timeout=5)
                    how = how_it_died(w.process.exitcode)
                    cid = str(case["case_id"])
                    unstarted[cid] = unstarted.get(cid, 0) + (not w.started)
                    if w.started or unstarted[cid] >= UNSTARTED_DEATHS:
                        row = crash_row(case, how if w.started else f"{how} before it started, "
                                        f"{unstarted[cid]} times")
                    else:
                        queue.appendleft(case)
                    w.case = None
                    w.join()
                    w = pool[i] = _Worker(ctx)
                w.case = None
                if queue:
                    w.give(queue.popleft())
                if row is not None:
                    yield row
    finally:
        for w in pool:
            w.stop()
        for w in pool:
            w.join()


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
                row = crash_row(case, f"died each time it was run on the cluster ({describe(ex)})")
            except Exception as ex:  # the task failed for good in the cluster (run_case's errors are rows)
                row = error_row(case, ex)
            yield row
    finally:
        client.cancel([f for f in futures if not f.done()])


__all__ = ["CRASHED", "ResultsFile", "WriteError", "connect_dask", "crash_row", "error_row", "how_it_died",
           "is_crash", "result_columns", "run_dask", "run_local"]
