"""``rcbf sweep``: a scenario file's cases on local workers or Dask, one CSV row per finished case."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator

from rcbf.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    UsageError,
    check_output_path,
    progress_bar,
    warn,
    whole_number,
)

LONG_SWEEP_S = 3600.0  # warn before a sweep estimated to take longer than this
PREPARE_QUIET_S = 1.0  # a preparation stage (expanding, checking the cases) that runs longer says how far it is
PREPARE_EVERY_S = 2.0  # ... at most this often
PREPARE_MANY = 1000  # a stage of this many cases says so when it starts (checking 1000 takes about a second)


def add_parser(sub) -> None:
    sweep = sub.add_parser("sweep", help="run a scenario file (robustness sweep)",
                           description="Run every case of a scenario TOML file (format: README, \"Scenario "
                           "files\"); each finished case is one row of --out, written at once.")
    sweep.add_argument("file", help="scenario FILE.toml")
    sweep.add_argument("--workers", type=whole_number("--workers", 1), default=2,
                       help="local worker processes (capped at the number of cases)")
    sweep.add_argument("--out", required=True, help="results FILE.csv (one row per finished case)")
    sweep.add_argument("--resume", action="store_true", help="run only the cases missing from --out")
    sweep.add_argument("--retry-crashed", action=argparse.BooleanOptionalAction, default=True,
                       help="with --resume, run again the cases whose process died (rows with an error "
                       "'crashed: ...'); --no-retry-crashed keeps those rows")
    sweep.add_argument("--dask", default="", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS instead")


class _Terminated(Exception):
    """SIGTERM arrived: stop like Ctrl-C, keep every row written."""


class _Preparing:
    """A progress(stage, done, total) callback for the preparation (expanding, checking the cases) on stderr.

    A stage of PREPARE_MANY cases or more says so when it starts; any stage that has run PREPARE_QUIET_S says
    how far it is, then every PREPARE_EVERY_S, and once more at its end. A small sweep's stages are quiet.
    """

    def __init__(self, name: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.name, self.clock, self.stage, self.start = name, clock, "", 0.0
        self.last: float | None = None  # when this stage last said how far it is (after its quiet start)
        self.said = False  # whether this stage printed a line

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = self.clock()
        if stage != self.stage:
            self.stage, self.start, self.last, self.said = stage, now, None, False
            if total >= PREPARE_MANY and done < total:
                self._say(done, total, now)
            return
        if now - self.start < PREPARE_QUIET_S:
            return
        if done >= total and not self.said:  # the stage ended before any line: nothing to close
            return
        if done < total and self.last is not None and now - self.last < PREPARE_EVERY_S:
            return
        self.last = now
        self._say(done, total, now)

    def _say(self, done: int, total: int, now: float) -> None:
        self.said = True
        print(f"rcbf: sweep {self.name}: {self.stage} cases: {done} of {total} ({now - self.start:.0f} s)",
              file=sys.stderr, flush=True)


class _Stops:
    """The sweep's SIGINT and SIGTERM handler: Ctrl-C or SIGTERM ends the loop, never inside a :meth:`whole` block.

    A signal that arrives inside the block (a row being written and counted) acts when the block ends, so the
    rows in the file and the summary's count agree, whichever thread the signal reached (Python runs handlers
    in the main thread, between bytecodes: a flag checked there is enough).
    """

    def __init__(self) -> None:
        self.inside = False
        self.pending: type[BaseException] | None = None

    def __call__(self, signum, frame) -> None:
        stop = KeyboardInterrupt if signum == signal.SIGINT else _Terminated
        if self.inside:
            self.pending = self.pending or stop
            return
        raise stop

    @contextlib.contextmanager
    def whole(self) -> Iterator[None]:
        self.inside = True
        try:
            yield
        finally:
            self.inside = False
        if self.pending is not None:
            raise self.pending


def _violated(row: dict) -> bool:
    try:
        return float(row.get("max_violation_rad")) > 0.0
    except (TypeError, ValueError):
        return False


def _estimate_s(cases: list[dict]) -> float:
    """Sequential wall time of ``cases`` in s from the measured speeds (an estimate, printed up front)."""
    from rcbf.robustness.cases import case_spec
    from rcbf.robustness.ensemble import is_non_smooth, member_specs
    from rcbf.robustness.spread import estimated_wall_s

    total = 0.0
    for c in cases:  # each case at its own physics step, with its half-step check, or as its ensemble
        spec = case_spec(c)
        checked = spec.finer(2) is not None and c.get("dt_check", True)
        if checked and is_non_smooth(spec.effects):  # the ensemble: its members (the run and its check among them)
            total += sum(estimated_wall_s(m, dt_check=False) for m in member_specs(spec))
        else:  # a smooth case that turns out not converged also runs its ensemble: not foreseeable here
            total += estimated_wall_s(spec, checked)
    return total


def _cores() -> int:
    """The cores this process may run on (its affinity where the OS says, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _workers(requested: int, n_cases: int) -> int:
    """The local pool size: at most one worker per case; a warning when more workers than cores are asked for."""
    n = max(1, min(requested, n_cases))
    cores = _cores()
    if requested > cores:
        warn(f"--workers {requested} is more than the {cores} cores here; {n} start (at most one per case)"
             + (", sharing the cores: more workers than cores run no faster" if n > cores else ""))
    return n


def _dask_threads(client) -> int:
    """The Dask cluster's worker threads (for the estimate; 1 when the scheduler does not say)."""
    try:
        return sum(client.nthreads().values())
    except Exception:  # only an estimate: a failing scheduler shows itself when the cases are submitted
        return 1


def _duration(seconds: float) -> str:
    """A wall time for people: s below a minute, min below two hours, else h."""
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _idle_remedies(cases: list[dict]) -> list[str]:
    """One line per remedy that has nothing to act on in some cases (as ``rcbf run`` says it for one run),
    with how many: a sweep may cross a remedy with cases it cannot help on purpose, so this is a note, not an
    error."""
    from collections import Counter

    from rcbf.cli.run import idle_remedies
    from rcbf.robustness.cases import case_spec

    counts: Counter[str] = Counter()
    for case in cases:
        if case.get("remedy"):
            counts.update(idle_remedies(case_spec(case)))
    return [f"{text} (in {n} of {len(cases)} cases)" for text, n in counts.items()]


def cmd_sweep(args: argparse.Namespace) -> int:
    """0 when every case ran, 1 when some case raised or crashed (its row holds the message) or --out could not
    be written, 130 on Ctrl-C, 143 on SIGTERM."""
    from rcbf.robustness.scenarios import expand_settings, fingerprint
    from rcbf.robustness.sweep import (
        ResultsFile,
        WriteError,
        connect_dask,
        is_crash,
        result_columns,
        run_dask,
        run_local,
    )

    t0 = time.monotonic()
    if not os.path.isfile(args.file):
        raise UsageError(f"sweep FILE {args.file}: no such file")
    check_output_path("--out", args.out)
    if os.path.exists(args.out) and not os.path.isfile(args.out):
        raise UsageError(f"--out {args.out}: a sweep's results must be a regular file (it is locked, and read "
                         "back by --resume); give a file name")
    if os.path.exists(args.out) and not os.access(args.out, os.W_OK):
        raise UsageError(f"--out {args.out}: not writable")
    # every case checked: a bad one stops here, nothing written
    settings, cases = expand_settings(args.file, progress=_Preparing(os.path.basename(args.file)))
    client = connect_dask(args.dask) if args.dask else None  # an unreachable scheduler: one line, no file
    try:
        results = ResultsFile(args.out, result_columns(), fingerprint(cases), args.resume,
                              retry_crashed=args.retry_crashed)
    except BaseException:
        if client is not None:
            client.close()
        raise
    todo = [c for c in cases if c["case_id"] not in results.done]
    workers = _workers(args.workers, len(todo)) if not args.dask else 0
    # cases run side by side on min(workers, cores) local processes, or on every thread of the Dask cluster
    parallel = min(workers, _cores()) if client is None else _dask_threads(client)
    estimate = _estimate_s(todo) / max(1, parallel)
    where = f"Dask at {args.dask}" if args.dask else f"{workers} worker(s)"
    retried = f" ({len(results.retried)} whose process died, run again)" if results.retried else ""
    print(f"rcbf sweep {settings['name']}: {len(cases)} cases, {len(todo)} to run{retried} on {where}, "
          f"estimated {_duration(estimate)}", file=sys.stderr, flush=True)
    if estimate > LONG_SWEEP_S:
        warn(f"this sweep is estimated at {_duration(estimate)}; Ctrl-C keeps every finished row "
             "(continue with --resume)")
    for text in _idle_remedies(cases):
        warn(text)
    stops = _Stops()
    previous = signal.signal(signal.SIGTERM, stops), signal.signal(signal.SIGINT, stops)
    n_err = n_crash = n_viol = 0
    stopped = failed = ""
    bar = None
    rows = iter(())
    try:
        _, bar = progress_bar(len(todo), settings["name"], enabled=True, unit="case")
        if client is not None and todo:
            rows = run_dask(todo, client)
        elif todo:
            rows = run_local(todo, workers)
        for row in rows:
            with stops.whole():  # written, made durable and counted, or not at all
                results.write(row)
                n_err += bool(row.get("error"))
                n_crash += is_crash(row.get("error") or "")
                n_viol += _violated(row)
                bar.update(1)
    except KeyboardInterrupt:
        stopped = "interrupted"
    except _Terminated:
        stopped = "terminated"
    except WriteError as ex:
        failed = str(ex)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the clean-up short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            close = getattr(rows, "close", None)
            if close is not None:
                close()
            if bar is not None:
                bar.close()
            results.close()
            if client is not None:
                client.close()
        finally:  # a handler not set from Python (None) is restored as the default
            signal.signal(signal.SIGTERM, previous[0] if previous[0] is not None else signal.SIG_DFL)
            signal.signal(signal.SIGINT, previous[1] if previous[1] is not None else signal.default_int_handler)
    n_run = results.n_written
    crashed = f" ({n_crash} crashed: their process died; --resume runs them again)" if n_crash else ""
    print(f"rcbf sweep {settings['name']}: {n_run} of {len(todo)} cases run on {where} in "
          f"{time.monotonic() - t0:.1f} s ({len(cases) - len(todo)} already in {args.out}); "
          f"{n_viol} with a safe-set violation, {n_err} raised{crashed}"
          + (f"; {stopped}: run again with --resume for the rest" if stopped else ""))
    if failed:
        print(f"rcbf: error: {failed}", file=sys.stderr)
        return 1
    if stopped == "interrupted":
        return EXIT_INTERRUPTED
    if stopped == "terminated":
        return EXIT_TERMINATED
    return 1 if n_err else 0
