"""The CSV trace of a run: one row per control step, columns ``t,r,y,e,u_nom,u`` first, then the rest."""

from __future__ import annotations

import os

import numpy as np

from rcbf.core.trajectory import ARRAY_FIELDS, Trajectory
from rcbf.views.files import atomic_path

# Columns written to the CSV trace, in order. The first six are the command-line contract.
TRACE_COLUMNS = ARRAY_FIELDS


def trace_table(traj: Trajectory) -> np.ndarray:
    """The trace as one float array, shape (n, len(TRACE_COLUMNS))."""
    cols = traj.arrays()
    return np.column_stack([np.asarray(cols[c], dtype=float) for c in TRACE_COLUMNS]).reshape(-1, len(TRACE_COLUMNS))


def write_trace_csv(traj: Trajectory, path: str | os.PathLike) -> None:
    """Write the trace to ``path`` atomically (temporary file in the same folder, then rename).

    Raises
    ------
    OSError
        If the folder is not writable; nothing is left behind.
    """
    data = trace_table(traj)
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(TRACE_COLUMNS), comments="", fmt="%.17g")


def read_trace_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a trace written by :func:`write_trace_csv` into arrays by column name."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(np.asarray(data[name])) for name in data.dtype.names}
