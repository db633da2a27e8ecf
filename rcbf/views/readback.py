"""A .rrd read back: its scalar series by entity path, on the ``sim_time`` timeline."""

from __future__ import annotations

import os

import numpy as np

from rcbf.views.servo3d import TIMELINE


def read_back_series(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Scalar series of a .rrd by entity path, as (sim_time in s, values), sorted by time.

    Reads the first recording store with ``rerun.chunk.RrdReader(path).store()`` and keeps the chunks that
    carry ``Scalars:scalars`` on the ``sim_time`` timeline.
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
        out[entity] = (t_ns[order] * 1e-9, values[order])
    return out


def read_back(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Scalar values of a .rrd by entity path (e.g. ``"/rc-cbf/signals/output"``), sorted by ``sim_time``."""
    return {entity: values for entity, (_, values) in read_back_series(path).items()}
