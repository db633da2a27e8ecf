"""The CSV trace of a run: one row per control step, columns ``t,r,y,e,u_nom,u`` first, then the rest."""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Mapping

import numpy as np

from rcbf.core.trajectory import ARRAY_FIELDS, Trajectory
from rcbf.views.files import atomic_path

# Columns written to the CSV trace, in order. The first six are the command-line contract.
TRACE_COLUMNS = ARRAY_FIELDS
_FORMAT = "%.17g"  # every float to its last bit: the trace reads back to the same arrays


def trace_table(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """Trace columns as one float array, shape (n, len(TRACE_COLUMNS))."""
    return np.column_stack([np.asarray(arrays[c], dtype=float) for c in TRACE_COLUMNS]).reshape(
        -1, len(TRACE_COLUMNS))


def write_trace_csv(traj: Trajectory, path: str | os.PathLike) -> None:
    """Write the trace to ``path`` atomically (temporary file in the same folder, then rename).

    Raises
    ------
    OSError
        If the folder is not writable; nothing is left behind.
    """
    with TraceWriter(path) as writer:
        writer.write(traj.arrays())


class TraceWriter:
    """A trace written while the run goes on: :meth:`write` appends steps, :meth:`close` puts the file in place.

    The rows go to a temporary file beside ``path`` (``rcbf.views.files.atomic_path``), renamed onto ``path``
    when closed after a success, removed after a failure: ``path`` never holds a partial trace. A device or pipe
    target is written directly.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_path(path))
        self._file = open(self._tmp, "w", newline="")  # noqa: SIM115 - closed in close()
        self._file.write(",".join(TRACE_COLUMNS) + "\n")
        self.rows = 0

    def write(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Append the steps of ``arrays`` (by trace column name, equal lengths)."""
        table = trace_table(arrays)
        if table.size:
            buf = io.StringIO()
            np.savetxt(buf, table, delimiter=",", fmt=_FORMAT)
            self._file.write(buf.getvalue())
            self.rows += table.shape[0]

    def close(self) -> None:
        """Finish the file and rename it onto the target (on an error, e.g. a full disk, remove it and raise)."""
        try:
            self._file.close()
        except BaseException as ex:
            self._stack.__exit__(type(ex), ex, ex.__traceback__)
            raise
        self._stack.close()

    def abort(self) -> None:
        """Remove the temporary file; the target is untouched."""
        self._file.close()
        self._stack.__exit__(RuntimeError, RuntimeError("trace aborted"), None)

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, kind, value, tb) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def read_trace_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a trace written by :func:`write_trace_csv` into arrays by column name."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(np.asarray(data[name])) for name in data.dtype.names}
