"""Atomic file output: write to a temporary name in the target's folder, rename onto the target when complete."""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator


class OutputError(OSError):
    """An output that could not be written, as one line naming its flag and file (``str`` has no errno prefix)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "an output could not be written"


def _default_mode() -> int:
    """0o666 less the process umask: the mode an ordinary open() would give (mkstemp gives 0o600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".part") -> Iterator[str]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``, on failure removed.

    The target therefore never holds a partial file, even when the writer is interrupted. A symbolic link is
    followed: its target is replaced and the link kept. A target that exists
    and is not a regular file (a character device such as ``/dev/null``, or a pipe) is yielded itself: it is
    written directly and never replaced by a file.
    """
    path = os.fspath(path)
    if os.path.islink(path):  # write where the link points, as open() would, and keep the link
        path = os.path.realpath(path)
    if os.path.exists(path) and not stat.S_ISREG(os.stat(path).st_mode):
        yield path
        return
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=suffix, dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
