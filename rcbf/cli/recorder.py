"""A Rerun recording written by a child process that gets ready while the run simulates (``rcbf run --rerun``).

Most of what a recording costs does not need the run: importing the Rerun SDK (about 0.4 s in a fresh
process), reading the MJCF, opening the file and sending the blueprint. :class:`BackgroundRecording` starts
``python -m rcbf.cli.recorder PATH PREFIX...`` before the run, so those happen on another core while this process
imports python-control and simulates. When the run is done, the runs go to the child as one pickle on its
stdin; it logs the series and the 3D poses (:func:`rcbf.views.recording.open_recording`) and renames the file onto
PATH. This process waits for that and reports the child's error, if any, as one line.

The child runs in its own session, so a Ctrl-C at the terminal reaches only this process, which then sends
what was computed. If this process ends without sending anything (an error, or it was killed), the child reads
an empty stdin and removes its temporary file: PATH never holds a partial recording.

This module imports neither Rerun nor MuJoCo: the parent must not pay for them.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from collections.abc import Sequence
from types import TracebackType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rcbf.core.trajectory import Trajectory

# The child must not get the terminal's Ctrl-C: it would die before this process could send the partial run.
if os.name == "nt":
    _OWN_SESSION: dict = {"creationflags": subprocess.CREATE_NEW_PROCESS_GROUP}
else:
    _OWN_SESSION = {"start_new_session": True}
EXIT_CANCELLED = 3  # the child's status when its stdin closed before any run arrived


class RecordingError(RuntimeError):
    """The child could not write the recording; the message is its one-line error."""


class BackgroundRecording:
    """A .rrd at ``path`` for runs under ``prefixes``, prepared by a child process from construction on.

    Use as a context manager: leaving the block by an exception before :meth:`finish` cancels the recording.

    Parameters
    ----------
    path : str or path-like
        Target .rrd (its folder is checked by the caller; the child reports any error at :meth:`finish`).
    prefixes : sequence of str
        The entity-path prefixes the runs will be recorded under (distinct), e.g. ``[""]`` for one run at
        the root.
    """

    def __init__(self, path: str | os.PathLike, prefixes: Sequence[str]) -> None:
        self._proc: subprocess.Popen | None = subprocess.Popen(
            [sys.executable, "-m", "rcbf.cli.recorder", os.fspath(path), *prefixes],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            **_OWN_SESSION,
        )

    def finish(self, runs: Sequence[tuple[str, Trajectory]]) -> None:
        """Send ``runs`` as (prefix, Trajectory) pairs and wait until the file is complete at its path.

        The child's warnings are passed on to this process's stderr.

        Raises
        ------
        RecordingError
            With the child's one-line error; nothing is left at the path.
        """
        status, err = self._close(pickle.dumps(list(runs), protocol=pickle.HIGHEST_PROTOCOL))
        if status != 0:
            lines = err.decode(errors="replace").strip().splitlines()
            raise RecordingError(lines[-1] if lines else f"the recorder stopped with exit status {status}")
        if err:
            sys.stderr.write(err.decode(errors="replace"))

    def cancel(self) -> int:
        """Tell the child that no run is coming; it removes its temporary file and exits. Returns its status."""
        return self._close(b"")[0]

    def _close(self, payload: bytes) -> tuple[int, bytes]:
        """Send ``payload`` (empty: cancel), wait for the child; its (exit status, stderr)."""
        if self._proc is None:
            raise RuntimeError("this recording was already finished or cancelled")
        proc, self._proc = self._proc, None
        _, err = proc.communicate(payload)  # a child that already failed has closed its stdin: ignored here
        return proc.returncode, err

    def __enter__(self) -> BackgroundRecording:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._proc is not None:
            self.cancel()


def main(argv: Sequence[str] | None = None) -> int:
    """The child: ``python -m rcbf.cli.recorder PATH PREFIX...``; the runs arrive as one pickle on stdin."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print("usage: python -m rcbf.cli.recorder PATH [PREFIX...] < pickled [(prefix, Trajectory), ...]",
              file=sys.stderr)
        return 2
    path, prefixes = args[0], args[1:]
    _die_with_parent()
    try:
        from rcbf.views.recording import open_recording

        with open_recording(path, prefixes) as add:
            payload = sys.stdin.buffer.read()
            if not payload:
                raise _Cancelled
            for prefix, traj in pickle.loads(payload):
                add(prefix, traj)
    except _Cancelled:
        return EXIT_CANCELLED
    except Exception as ex:  # one line for the parent to print
        print(f"{type(ex).__name__}: {(str(ex).splitlines() or [''])[0]}", file=sys.stderr)
        return 1
    return 0


PARENT_POLL_S = 0.5  # how often the child checks that the run's process is still there


def _die_with_parent() -> None:
    """End this child (removing its temporary file) within about a second of its parent's death, however the
    parent died and wherever the child is (even blocked writing): SIGTERM unwinds it, a hard exit follows."""
    import signal
    import threading
    import time

    parent = os.getppid()

    def stop(signum, frame) -> None:
        raise SystemExit(1)

    signal.signal(signal.SIGTERM, stop)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(2.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


class _Cancelled(Exception):
    """The parent closed stdin without sending runs."""


if __name__ == "__main__":
    status = main()
    sys.stderr.flush()
    # The file is complete and renamed (or removed): skip the interpreter's tear-down, which unloads Rerun,
    # pyarrow and MuJoCo and would keep the parent waiting for 50-100 ms more.
    os._exit(status)
