"""Robustness sweeps: the cases of a scenario file run on processes or Dask, streamed to CSV.

The scenario file format, its validation and its expansion into cases with stable ``case_id`` values are in
:mod:`rcbf.robustness.scenarios`; its public names are importable from here too.

Results go to ``--out`` as CSV, one row per finished case, flushed and fsync'd at once, so a killed sweep
loses only the cases in flight. ``--resume`` drops a truncated last line, keeps every complete row and runs
only the missing case ids. A case that raises gets a row whose ``error`` column holds the message (the column
is always present and empty when the case ran); such a row counts as done on ``--resume`` (delete the row to
retry it). Ctrl-C stops the pool at once (cases in flight are dropped) and exits with status 130.
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from rcbf.core.config import ConfigError
from rcbf.robustness.effects import EFFECTS
from rcbf.robustness.scenarios import BACKENDS as BACKENDS
from rcbf.robustness.scenarios import BLOCK_OVERRIDES as BLOCK_OVERRIDES
from rcbf.robustness.scenarios import CASE_ID_DIGITS as CASE_ID_DIGITS
from rcbf.robustness.scenarios import GRID_KEYS as GRID_KEYS
from rcbf.robustness.scenarios import RANDOM_KEYS as RANDOM_KEYS
from rcbf.robustness.scenarios import SWEEP_KEYS as SWEEP_KEYS
from rcbf.robustness.scenarios import case_id as case_id
from rcbf.robustness.scenarios import expand as expand
from rcbf.robustness.scenarios import expand_settings
from rcbf.robustness.scenarios import load_scenario as load_scenario

EXIT_INTERRUPTED = 130
DASK_CONNECT_TIMEOUT = "10s"  # how long to wait for a --dask scheduler before a one-line error


def result_columns() -> list[str]:
    """The CSV header of a results file: identification, every effect, the metrics, ``error``."""
    from rcbf.robustness.cases import ROW_METRICS

    return ["case_id", "controller", "backend", "remedy", "seed", *EFFECTS, *ROW_METRICS, "rc_growth",
            "rc_diverged", "error"]


# --------------------------------------------------------------------------------------------- results file


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def error_row(case: dict, exc: BaseException) -> dict:
    """The result row of a case that raised: its identification and effects, the message in ``error``."""
    from rcbf.robustness.cases import effect_columns

    return {"case_id": case["case_id"], "controller": case["controller"],
            "backend": case.get("backend", "mujoco"), "remedy": case.get("remedy", "none"),
            "seed": case.get("seed", 0),
            **effect_columns(case.get("effects", {})),
            "error": _one_line(f"{type(exc).__name__}: {exc}") or type(exc).__name__}


def recover_results(path: str | os.PathLike, columns: list[str]) -> set[str]:
    """Make ``path`` a clean results file to append to and return the case ids it already holds.

    A last line without its newline (left by a hard kill mid-write) is cut off, so a file killed while writing
    its header becomes empty (the writer then writes the header again).

    Raises
    ------
    ConfigError
        When the file's header differs from ``columns`` (a results file of another layout).
    """
    path = Path(path)
    with open(path, "r+b") as f:
        data = f.read()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            f.truncate(end)
            data = data[:end]
    lines = data.decode().splitlines()
    if not lines:
        return set()
    header = next(csv.reader([lines[0]]))
    if header != columns:
        raise ConfigError(f"--out {path}: its columns differ from this version's results layout; "
                          "use a new --out file")
    done = set()
    for row in csv.reader(lines[1:]):
        if row:
            done.add(row[0])
    return done


class ResultWriter:
    """Appends result rows to a CSV, writing the header once and fsync-ing after every row."""

    def __init__(self, path: str | os.PathLike, columns: list[str]):
        self.columns = columns
        self._file = open(path, "a", newline="")
        self._csv = csv.DictWriter(self._file, fieldnames=columns, extrasaction="ignore")
        if self._file.tell() == 0:
            self._csv.writeheader()
            self._sync()

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def write(self, row: dict) -> None:
        """Write one row (missing columns empty, ``None`` empty) and make it durable."""
        self._csv.writerow({c: ("" if row.get(c) is None else row.get(c)) for c in self.columns})
        self._sync()

    def close(self) -> None:
        self._file.close()


# --------------------------------------------------------------------------------------------- executors


def _ignore_sigint() -> None:
    """Pool-worker initializer: Ctrl-C is the parent's to handle (it stops the pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _safe_run(case: dict) -> dict:
    """``run_case`` that returns an error row instead of raising (runs in the worker)."""
    from rcbf.robustness.cases import run_case

    try:
        row = run_case(case)
        row.setdefault("error", "")
        return row
    except Exception as ex:  # a sweep records failures instead of stopping
        return error_row(case, ex)


def run_local(cases: list[dict], workers: int) -> Iterator[dict]:
    """Run cases on a pool of ``workers`` spawned processes; yield rows as they finish.

    Closing the generator (or an exception in the consumer, e.g. Ctrl-C) cancels the cases not started and
    stops the worker processes.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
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
        raise ConfigError(f"--dask {address}: cannot connect to a Dask scheduler ({_one_line(ex)})") from None


def run_dask(cases: list[dict], client) -> Iterator[dict]:
    """Run cases on a Dask cluster through ``client``; yield rows as they finish; cancel the rest on close."""
    from distributed import as_completed

    futures = {client.submit(_safe_run, c, pure=False): c for c in cases}
    try:
        for fut in as_completed(list(futures)):
            try:
                yield fut.result()
            except Exception as ex:  # the task was lost (worker died) or could not be deserialised
                yield error_row(futures[fut], ex)
    finally:
        client.cancel([f for f in futures if not f.done()])


# --------------------------------------------------------------------------------------------- command


def _check_out(path: str) -> None:
    """``--out``: the CLI's output-file check, and an existing file (resumed, so appended to) must be writable."""
    from rcbf.cli.main import _check_output_path

    _check_output_path("--out", path)
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ConfigError(f"--out {path}: not writable")


def _violated(row: dict) -> bool:
    try:
        return float(row.get("max_violation_rad")) > 0.0
    except (TypeError, ValueError):
        return False


def cmd_sweep(args: argparse.Namespace) -> int:
    """``rcbf sweep FILE --workers N --out FILE.csv [--resume] [--dask ADDRESS]``.

    Returns
    -------
    int
        0 when every case ran, 1 when some case raised (its row holds the message), 130 on Ctrl-C.
    """
    from tqdm import tqdm

    t0 = time.monotonic()
    settings, cases = expand_settings(args.file)
    if not args.dask and not (isinstance(args.workers, int) and args.workers >= 1):
        raise ConfigError(f"--workers must be a whole number >= 1 (got {args.workers!r})")
    _check_out(args.out)
    columns = result_columns()
    exists = os.path.exists(args.out) and os.path.getsize(args.out) > 0
    if exists and not args.resume:
        raise ConfigError(f"--out {args.out} exists and is not empty; pass --resume to continue it "
                          "or choose another file")
    done = recover_results(args.out, columns) if exists else set()
    todo = [c for c in cases if c["case_id"] not in done]
    client = connect_dask(args.dask) if args.dask and todo else None
    writer = ResultWriter(args.out, columns)
    n_err = n_viol = n_run = 0
    interrupted = False
    bar = tqdm(total=len(todo), desc=settings["name"], unit="case", file=sys.stderr, disable=None,
               dynamic_ncols=True)
    if client is not None:
        rows = run_dask(todo, client)
    else:
        rows = run_local(todo, args.workers) if todo else iter(())
    try:
        for row in rows:
            writer.write(row)
            n_run += 1
            n_err += bool(row.get("error"))
            n_viol += _violated(row)
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        close = getattr(rows, "close", None)
        if close is not None:
            close()
        bar.close()
        writer.close()
        if client is not None:
            client.close()
    where = f"Dask at {args.dask}" if client is not None else f"{args.workers} worker(s)"
    print(f"rcbf sweep {settings['name']}: {n_run} of {len(todo)} cases run on {where} in "
          f"{time.monotonic() - t0:.1f} s ({len(cases) - len(todo)} already in {args.out}); "
          f"{n_viol} with a safe-set violation, {n_err} raised"
          + ("; interrupted: run again with --resume for the rest" if interrupted else ""))
    if interrupted:
        return EXIT_INTERRUPTED
    return 1 if n_err else 0
