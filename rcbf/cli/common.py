"""What every command shares: one-line usage errors, number parsing, output-path checks, JSON, progress, warnings."""

from __future__ import annotations

import argparse
import math
import os
import re
import stat
import sys
import tempfile
from collections.abc import Callable

from rcbf.cli.helpformat import DefaultsHelpFormatter

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT
EXIT_TERMINATED = 143  # 128 + SIGTERM
EXIT_HANGUP = 129  # 128 + SIGHUP
DEFAULT_OUT_DIR = "out"  # default outputs go here; it is created on demand (and ignored by git)


_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-inf(inity)?$", re.IGNORECASE)


class UsageError(Exception):
    """Bad input discovered after parsing; printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2, and defaults shown in every help."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)
        # argparse takes "-1e9" for a flag (its own pattern knows only "-1" and "-1.5"): every negative number,
        # exponent form and -inf included, is a value. No flag of rcbf starts with a digit, so none is shadowed.
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def warn(message: str) -> None:
    """One ``rcbf: warning: ...`` line on stderr."""
    print(f"rcbf: warning: {message}", file=sys.stderr, flush=True)


def warn_amplifier(peak_V: float | None, runs: str = "the applied voltage") -> None:
    """Warn when a voltage beyond the SRV02's +-10 V command range was applied (the hardware cannot)."""
    from rcbf.core.datasheet import AMPLIFIER_RANGE_V, MOTOR_PEAK_INPUT_V

    if peak_V is not None and math.isfinite(peak_V) and peak_V > AMPLIFIER_RANGE_V:
        warn(f"{runs} peaks at {peak_V:.4g} V, beyond the SRV02's +-{AMPLIFIER_RANGE_V:g} V command range "
             f"(gain-1 amplifier; the motor is rated {MOTOR_PEAK_INPUT_V:g} V peak); bound it with "
             "--u-min/--u-max (in the QP) or --effect voltage_limit_V=10 (the amplifier)")


def finite_float(name: str) -> Callable[[str], float]:
    """An argparse type: a number (inf allowed where the caller checks), never NaN."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number (got {text!r})") from None
        if math.isnan(value):
            raise argparse.ArgumentTypeError(f"{name} must be a number (got {text!r})")
        return value

    return parse


def whole_number(name: str, minimum: int = 0) -> Callable[[str], int]:
    """An argparse type: a whole number >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number >= {minimum} (got {text!r})")
        return value

    return parse


def _probe_writable(folder: str) -> None:
    """Create and remove a temporary file in ``folder`` (``os.access`` says yes to root everywhere)."""
    fd, probe = tempfile.mkstemp(prefix=".rcbf-probe.", dir=folder)
    os.close(fd)
    os.unlink(probe)


def check_output_path(flag: str, path: str | None) -> None:
    """Refuse an output file that cannot be written, before any work is done.

    The folder must exist and take a file. An existing regular file is replaced atomically when the output is
    complete; a character device or a pipe (``/dev/null``, ``/dev/stdout``, a FIFO) is written directly and
    never replaced; anything else (a block device, a socket, a broken link) is refused. An empty name is
    refused (it would silently write nothing).
    """
    if path is None:
        return
    if path == "":
        raise UsageError(f"{flag}: give a file name (an empty name writes nothing)")
    if os.path.isdir(path):
        raise UsageError(f"{flag} {path}: is a folder; give a file name")
    if os.path.lexists(path):
        mode = os.stat(path).st_mode if os.path.exists(path) else 0
        if stat.S_ISCHR(mode) or stat.S_ISFIFO(mode):
            return  # written directly (views.files.atomic_path)
        if not stat.S_ISREG(mode):
            raise UsageError(f"{flag} {path}: exists and is neither a regular file nor a device or pipe; "
                             "give a file name to write")
    folder = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(folder):
        raise UsageError(f"{flag} {path}: folder {folder} does not exist")
    try:
        _probe_writable(folder)
    except OSError:
        raise UsageError(f"{flag} {path}: folder {folder} is not writable") from None


def check_rerun_path(path: str | None) -> None:
    """``--rerun FILE.rrd``: the viewer opens a recording by its .rrd suffix, so no other name is taken."""
    if path is not None and not path.endswith(".rrd"):
        raise UsageError(f"--rerun {path}: give a FILE.rrd (the Rerun viewer opens recordings by that suffix)")
    if path and os.path.exists(path) and not stat.S_ISREG(os.stat(path).st_mode):
        raise UsageError(f"--rerun {path}: is a device or pipe; a recording is checked complete before it is put "
                         "in place, so it must go to a regular file")
    check_output_path("--rerun", path)


def _same_file(a: str, b: str) -> bool:
    """Whether two paths name one file: the same resolved path (links followed), or one inode (hard links)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_no_alias(outputs: dict[str, str | None], inputs: dict[str, str | None]) -> None:
    """Refuse an output that is one of the run's inputs or another output (paths resolved, links followed).

    ``outputs`` and ``inputs`` map a flag to its path (None: not given). Devices and pipes (``/dev/null``) may
    be shared by outputs: nothing is replaced there.
    """
    given_out = [(f, p) for f, p in outputs.items() if p]
    for flag, path in given_out:
        for in_flag, in_path in inputs.items():
            if in_path and os.path.exists(in_path) and _same_file(path, in_path):
                raise UsageError(f"{flag} {path}: is the file {in_flag} reads ({in_path}); writing it would "
                                 "destroy the input; give another name")
    for i, (flag, path) in enumerate(given_out):
        for other_flag, other in given_out[i + 1:]:
            device = os.path.exists(path) and not stat.S_ISREG(os.stat(path).st_mode)
            if not device and _same_file(path, other):
                raise UsageError(f"{flag} {path} and {other_flag} {other} name one file; give each its own")


def user_code_file(ref: object) -> str | None:
    """The file of a ``FILE.py:NAME`` reference (None for a registered name or a module reference)."""
    if not isinstance(ref, str) or ":" not in ref:
        return None
    where = ref.rpartition(":")[0]
    return where if where.endswith(".py") or "/" in where or os.sep in where else None


class stdout_to_stderr:
    """A context in which whatever is written to standard output (fd 1: user code's ``print``, a C library's
    output) goes to standard error, so rcbf's own output (``--json``, the metrics) stays parseable."""

    def __enter__(self) -> stdout_to_stderr:
        sys.stdout.flush()
        self._saved = os.dup(1)
        os.dup2(2, 1)
        self._stdout, sys.stdout = sys.stdout, sys.stderr  # Python's prints, wherever sys.stdout pointed
        return self

    def __exit__(self, *exc) -> None:
        sys.stdout = self._stdout
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self._saved, 1)
        os.close(self._saved)


def make_default_out(path: str) -> None:
    """Create ``out/`` when ``path`` lies directly in it: the default outputs' folder exists on demand."""
    if os.path.dirname(os.path.normpath(path)) == DEFAULT_OUT_DIR:
        os.makedirs(DEFAULT_OUT_DIR, exist_ok=True)


def check_output_folder(flag: str, path: str) -> None:
    """Refuse an output folder that could not be written, before any work is done; create nothing.

    An existing folder must take a file; a missing one must be creatable (its parent exists). Both are
    probed by creating and removing a temporary entry. The default output folder ``out/`` is the exception:
    it is created on demand, as for files.
    """
    if not path:
        raise UsageError(f"{flag}: give a folder name")
    make_default_out(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{flag} {path}: exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(path) and not os.path.isdir(parent):
        raise UsageError(f"{flag} {path}: folder {parent} does not exist")
    try:
        if os.path.isdir(path):
            _probe_writable(path)
        else:
            os.mkdir(path)
            os.rmdir(path)
    except OSError as ex:
        raise UsageError(f"{flag} {path}: cannot write there ({ex.strerror})") from None


def prepare_output(flag: str, path: str | None) -> None:
    """Create the default output folder, or refuse a user-given path that cannot be written."""
    if path is None:
        return
    if path:
        make_default_out(path)
    check_output_path(flag, path)


def jsonable(value):
    """Metrics to JSON: NaN and infinities become null."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def progress_bar(total: int, desc: str, enabled: bool, unit: str = "step"):
    """A tqdm bar on stderr (only on a terminal unless forced), returned as (progress(k, n), bar)."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=None if enabled else True, leave=False)

    def update(k: int, n: int) -> None:
        bar.update(k - bar.n)
        if k >= n:
            bar.close()

    return update, bar


def progress_lines(prefix: str) -> Callable[[int, int, str], None]:
    """A progress(done, total, label) callback that prints one line per finished run on stderr."""

    def report(done: int, total: int, label: str) -> None:
        print(f"rcbf: {prefix} [{done}/{total}] {label}", file=sys.stderr, flush=True)

    return report


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived: rcbf stops as on Ctrl-C (what was computed is kept), exit status 128 + signal.

    A KeyboardInterrupt, so every place that keeps a run's steps on Ctrl-C keeps them on these too.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


# The stopping signals rcbf handles like Ctrl-C, and the last one received (for the exit status).
_STOP_SIGNALS = ("SIGTERM", "SIGHUP")
_last_signal: list[int] = []


def _raise_terminated(signum, frame) -> None:
    _last_signal[:] = [signum]
    raise Terminated(signum)


def handle_stop_signals() -> None:
    """SIGTERM and SIGHUP raise :class:`Terminated` in the main thread (what ``timeout`` and a closed terminal send)."""
    import signal

    for name in _STOP_SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), _raise_terminated)


def exit_status_of(interrupt: BaseException | None = None) -> int:
    """130 for Ctrl-C, 128 + the signal for SIGTERM (143) and SIGHUP (129)."""
    signum = getattr(interrupt, "signum", None)
    if signum is None and interrupt is None and _last_signal:
        signum = _last_signal[0]
    return 128 + signum if signum else EXIT_INTERRUPTED


def stop_signal_received() -> bool:
    """Whether SIGTERM or SIGHUP has arrived in this process."""
    return bool(_last_signal)


def interrupted_by() -> str:
    """The name of the stopping signal received last (``SIGINT`` when none of the others came)."""
    import signal

    return signal.Signals(_last_signal[0]).name if _last_signal else "SIGINT"


class DeferredInterrupt:
    """A context in which Ctrl-C, SIGTERM and SIGHUP wait: they are raised when the block ends.

    Outputs written inside (a trace chunk, the metrics) are therefore never cut in half. Only in the main thread;
    elsewhere it does nothing.
    """

    def __init__(self) -> None:
        self.pending: int | None = None
        self._previous: dict = {}

    def _handler(self, signum, frame) -> None:
        self.pending = signum
        if signum != 2:  # SIGINT's number everywhere; the others are remembered for the exit status
            _last_signal[:] = [signum]

    def __enter__(self) -> DeferredInterrupt:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for name in ("SIGINT", *_STOP_SIGNALS):
                if hasattr(signal, name):
                    sig = getattr(signal, name)
                    self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, kind, value, tb) -> None:
        import signal

        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        if self.pending is not None and kind is None:
            if self.pending == signal.SIGINT:
                raise KeyboardInterrupt
            raise Terminated(self.pending)

    @property
    def status(self) -> int:
        """The exit status the pending signal asks for (0 when none came)."""
        if self.pending is None:
            return 0
        return EXIT_INTERRUPTED if self.pending == 2 else 128 + self.pending


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None
