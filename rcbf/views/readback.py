"""A .rrd read back: its scalar series by entity path, on the ``sim_time`` timeline."""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from rcbf.views.servo3d import TIMELINE


class Series(NamedTuple):
    """One scalar signal of a recording: times and values, both of shape (n,), sorted by time."""

    t: np.ndarray
    """Simulated time ``sim_time`` in s."""
    values: np.ndarray
    """The signal's values, in its unit (rad, V, s, 0/1; see the entity's name)."""


def read_recording(path: str | os.PathLike) -> dict[str, Series]:
    """Every scalar signal of a recording made by rcbf (``rcbf run --rerun FILE.rrd``, :func:`save_recording`).

    Parameters
    ----------
    path : str or path-like
        The ``.rrd`` file.

    Returns
    -------
    dict of str to Series
        By entity path: ``/signals/reference``, ``/signals/output``, ``/signals/error``, ``/signals/u``,
        ``/signals/u_nom``, ``/signals/theta``, ``/cbf/u_lower``, ``/cbf/violation``, ... (prefixed by the run's
        name when a file holds several runs, e.g. ``/rc-cbf/signals/output``); each a :class:`Series` of
        ``sim_time`` (s) and values. A recording that keeps every ``stride``-th step holds those steps only.

    Notes
    -----
    rerun-sdk 0.41 (the pinned version) has no ``rerun.dataframe``; this reads the file with
    ``rerun.chunk.RrdReader(path).store()`` and keeps the chunks that carry ``Scalars:scalars`` on the
    ``sim_time`` timeline (the first recording store of the file).
    """
    from rerun.chunk import RrdReader

    store = RrdReader(os.fspath(path)).store()
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in store.stream().filter(components="Scalars:scalars", has_timeline=TIMELINE):
        batch = chunk.to_record_batch()
        t_ns = batch.column(TIMELINE).cast("int64").to_numpy(zero_copy_only=False)
        lists = batch.column("Scalars:scalars")
        values = lists.flatten().to_numpy(zero_copy_only=False).astype(float)
        if values.size != t_ns.size:
            raise ValueError(f"{chunk.entity_path}: expected one scalar per row")
        parts.setdefault(chunk.entity_path, []).append((t_ns, values))
    out = {}
    for entity, chunks in parts.items():
        t_ns = np.concatenate([c[0] for c in chunks])
        values = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t_ns, kind="stable")
        out[entity] = Series(t_ns[order] * 1e-9, values[order])
    return out


# The name the views and tests used before read_recording was public.
read_back_series = read_recording


def read_back(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Scalar values of a .rrd by entity path (e.g. ``"/rc-cbf/signals/output"``), sorted by ``sim_time``."""
    return {entity: series.values for entity, series in read_recording(path).items()}
