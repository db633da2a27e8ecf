"""What every command shares: one-line usage errors, number parsing, output-path checks, JSON, progress, warnings."""

from __future__ import annotations

import argparse
import math
import os
import stat
import sys
import tempfile
from collections.abc import Callable

from rcbf.cli.helpformat import DefaultsHelpFormatter

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143  # 128 + SIGTERM
DEFAULT_OUT_DIR = "out"  # default outputs go here; it is created on demand (and ignored by git)


class UsageError(Exception):
    """Bad input discovered after parsing; printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2, and defaults shown in every help."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def warn(message: str) -> None:
    """One ``rcbf: warning: ...`` line on stderr."""
    print(f"rcbf: warning: {message}", file=sys.stderr, flush=True)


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
    check_output_path("--rerun", path)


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


class DeferredInterrupt:
    """A context in which Ctrl-C (SIGINT) waits: it is raised as KeyboardInterrupt when the block ends.

    Outputs written inside (a trace chunk, the metrics) are therefore never cut in half. Only in the main thread;
    elsewhere it does nothing.
    """

    def __init__(self) -> None:
        self.pending = False
        self._previous = None

    def _handler(self, signum, frame) -> None:
        self.pending = True

    def __enter__(self) -> DeferredInterrupt:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, kind, value, tb) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        if self.pending and kind is None:
            raise KeyboardInterrupt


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
