"""The measured-run CSV: time, applied voltage and load angle (or encoder counts) of one experiment, checked.

Format (one file per experiment; a header line names the columns, in any order; extra columns are ignored):

``t``
    time in s, strictly increasing; uniform or not, at least as fast as the control rate (every step between
    samples at most the control period ``ts``, 5 ms by default), at least ``MIN_DURATION_S`` long.
``u``
    the voltage the amplifier applied to the motor, in V, held from this sample to the next (zero-order hold,
    as a sampled controller applies it; a log at 1 kHz of a 5 ms controller repeats each value five times).
``theta`` or ``counts``
    the load-shaft angle in rad, or the encoder reading in counts (``counts_per_rev`` counts a turn, 4096 for
    the SRV02's encoder in quadrature); one of them, not both.
``omega`` (optional)
    the load-shaft velocity in rad/s (a tachometer); used for the initial velocity of each fitted segment.

Sign conventions (Quanser SRV02, in our words): a positive voltage turns the load shaft counter-clockwise seen
from above (the shaft pointing at you), and the encoder counts up, so theta = 2 pi counts / counts_per_rev grows
with positive voltage; a log where positive volts make the angle fall has its motor leads or encoder channels
swapped (negate one column). rcbf's zero is where the run starts: the angle at t = 0 need not be zero, since
the fit removes each segment's mean offset.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rcbf.backends.mujoco.srv02 import ENCODER_CPR
from rcbf.core.config import PAPER_TS, ConfigError
from rcbf.views.files import atomic_path

MIN_DURATION_S = 1.0  # shorter runs cannot pin a time constant of ~27 ms and a friction level together
# A sampled angle that jumps by more than pi between two samples cannot be a shaft turning below the sample
# rate's Nyquist limit: it is almost surely degrees written as radians (or counts as theta).
MAX_JUMP_RAD = math.pi
# Relative slack on "at least as fast as the control rate" (timestamps from a real-time loop jitter).
RATE_SLACK = 1e-6
COLUMNS = ("t", "u", "theta", "counts", "omega")


@dataclass(frozen=True)
class MeasuredRun:
    """One measured experiment, checked: arrays of shape (n,) in SI units.

    Attributes
    ----------
    t : time in s (strictly increasing).
    u : applied voltage in V, held from t[i] to t[i+1].
    theta : load angle in rad.
    omega : load velocity in rad/s, or None when the file has none.
    source : the file (for messages).
    quantum_rad : the angle's resolution (2 pi / counts_per_rev for counts; 0 when given as theta).
    """

    t: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    omega: np.ndarray | None
    source: str
    quantum_rad: float = 0.0

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


def _fail(source: str, line: int | None, message: str) -> None:
    where = f"{source}:{line}" if line is not None else source
    raise ConfigError(f"measured run {where}: {message}")


def read_measured(path: str | Path, counts_per_rev: int = ENCODER_CPR, ts: float = PAPER_TS) -> MeasuredRun:
    """Read and check a measured-run CSV (see the module docstring).

    Parameters
    ----------
    path : the CSV file.
    counts_per_rev : encoder counts per turn, for a ``counts`` column.
    ts : the control period in s; the samples must be at least this frequent.

    Raises
    ------
    ConfigError
        One line naming the file (and line) and what to do: a missing column, a value that is not a finite
        number, time not increasing, a run under ``MIN_DURATION_S``, samples slower than the control rate,
        a constant voltage, an angle jumping more than pi per sample (degrees?).
    """
    source = str(path)
    p = Path(path)
    if not p.is_file():
        _fail(source, None, "file not found")
    try:
        with p.open(newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as ex:
        _fail(source, None, f"cannot read ({ex})")
    if not rows:
        _fail(source, None, "empty file; it needs a header line t,u,theta (or t,u,counts)")
    header = [h.strip() for h in rows[0]]
    col = {name: i for i, name in enumerate(header)}
    for needed in ("t", "u"):
        if needed not in col:
            _fail(source, 1, f"no column {needed!r} in the header {','.join(header)!r}; "
                  "it needs t (s), u (V) and theta (rad) or counts")
    if ("theta" in col) == ("counts" in col):
        _fail(source, 1, "give exactly one of the columns theta (rad) and counts (encoder counts)")
    angle = "theta" if "theta" in col else "counts"
    names = ["t", "u", angle] + (["omega"] if "omega" in col else [])
    data = np.empty((len(rows) - 1, len(names)))
    for i, row in enumerate(rows[1:]):
        line = i + 2
        for j, name in enumerate(names):
            try:
                value = float(row[col[name]])
            except (IndexError, ValueError):
                text = row[col[name]] if col[name] < len(row) else ""
                _fail(source, line, f"{name} is not a number ({text!r})")
            if not math.isfinite(value):
                _fail(source, line, f"{name} is {value} (NaN or inf); remove the line or fix the logger")
            data[i, j] = value
    if data.shape[0] < 2:
        _fail(source, None, "fewer than two samples")
    t, u, a = data[:, 0], data[:, 1], data[:, 2]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0])
        what = "repeated" if dt[k] == 0 else "going backwards"
        _fail(source, k + 3, f"time is {what} (t = {t[k + 1]:.9g} s after {t[k]:.9g} s); "
              "t must be strictly increasing")
    if t[-1] - t[0] < MIN_DURATION_S:
        _fail(source, None, f"the run lasts {t[-1] - t[0]:.3g} s; at least {MIN_DURATION_S:g} s is needed")
    slow = np.flatnonzero(dt > ts * (1 + RATE_SLACK))
    if slow.size:
        k = int(slow[0])
        _fail(source, k + 3, f"samples {dt[k]:.4g} s apart, slower than the control rate (one every {ts:g} s); "
              "log at least at the control rate")
    if np.ptp(u) == 0:
        _fail(source, None, f"u is constant ({u[0]:g} V): nothing excites the servo; "
              "record an experiment (rcbf experiment) with a varying voltage")
    quantum = 0.0
    if angle == "counts":
        if not (counts_per_rev > 0):
            raise ConfigError(f"--counts-per-rev must be a whole number > 0 (got {counts_per_rev!r})")
        quantum = 2 * math.pi / counts_per_rev
        theta = a * quantum
    else:
        theta = a
    jumps = np.flatnonzero(np.abs(np.diff(theta)) > MAX_JUMP_RAD)
    if jumps.size:
        k = int(jumps[0])
        hint = ("is --counts-per-rev right?" if angle == "counts"
                else "theta must be in radians: was it logged in degrees?")
        _fail(source, k + 3, f"the angle jumps by {theta[k + 1] - theta[k]:.4g} rad in one sample "
              f"(more than pi); {hint}")
    omega = data[:, 3].copy() if "omega" in col else None
    return MeasuredRun(t.copy(), u.copy(), theta.copy(), omega, source, quantum)


def write_measured(path: str | Path, t: Sequence[float], u: Sequence[float], theta: Sequence[float] | None = None,
                   counts: Sequence[int] | None = None, omega: Sequence[float] | None = None) -> Path:
    """Write a measured-run CSV atomically (give ``theta`` in rad or ``counts``; ``omega`` optional)."""
    if (theta is None) == (counts is None):
        raise ValueError("give exactly one of theta and counts")
    header = ["t", "u", "theta" if theta is not None else "counts"] + (["omega"] if omega is not None else [])
    cols = [np.asarray(t, float), np.asarray(u, float)]
    cols.append(np.asarray(theta, float) if theta is not None else np.asarray(counts, np.int64))
    if omega is not None:
        cols.append(np.asarray(omega, float))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in zip(*cols, strict=True):
            w.writerow([f"{v:.9g}" if isinstance(v, float) else str(int(v)) for v in row])
    return Path(path)


__all__ = ["MIN_DURATION_S", "MeasuredRun", "read_measured", "write_measured"]
