"""The arrays of one closed-loop run (one row per control step) and its CSV trace."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields

import numpy as np

from rcbf.views.files import atomic_path

# Trajectory.qp_status, per control step (set by rcbf.core.cbf.SafetyFilter).
STATUS_SOLVED = 0  # proxsuite solved and the answer passed the check
STATUS_FALLBACK = 1  # proxsuite's answer failed the status or constraint check; closed-form projection applied
STATUS_INFEASIBLE = 2  # the CBF interval and the input bounds do not intersect; input bounds won
STATUS_NONE = -1  # no safety filter

# Columns written to the CSV trace, in order. The first six are the command-line contract (DESIGN.md).
TRACE_COLUMNS = (
    "t",
    "r",
    "y",
    "e",
    "u_nom",
    "u",
    "theta",
    "omega",
    "d",
    "u_rc",
    "u_lower",
    "u_upper",
    "h_upper",
    "h_lower",
    "active_upper",
    "active_lower",
    "qp_status",
    "qp_infeasible",
    "qp_time_s",
)


@dataclass(frozen=True)
class Trajectory:
    """One run, sampled at the control instants t_k = k Ts, k = 0 .. n-1.

    All arrays have shape (n,). Row k holds what the controller saw at t_k and what it applied over
    [t_k, t_k + Ts).

    Attributes
    ----------
    t : time in s.
    r : reference in rad.
    y : measured angle in rad (what the controller used).
    e : tracking error r - y in rad.
    u_nom : nominal (PD or RC-PD) voltage in V.
    u : voltage applied to the plant in V (after the safety filter and any saturation, before the disturbance).
    theta, omega : true load-shaft angle (rad) and velocity (rad/s) at t_k.
    d : disturbance at t_k (V for input injection, rad for output injection).
    u_rc : RC correction added to the error ahead of C(z), in rad (0 without RC).
    u_lower, u_upper : CBF bounds on u in V (-inf/inf without CBF).
    h_upper, h_lower : barrier values theta_max - theta and theta + theta_max (true angle) in rad.
    active_upper, active_lower : whether the filter moved u onto that bound.
    qp_status : STATUS_SOLVED (0), STATUS_FALLBACK (1), STATUS_INFEASIBLE (2) or STATUS_NONE (-1, no QP).
    qp_infeasible : the constraints could not all hold (input bounds won).
    qp_time_s : QP wall time per step in s (0 without CBF).
    meta : run description (controller, backend, reference, amplitude_rad, period_s, ts, theta_max_rad, ...).
    """

    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    e: np.ndarray
    u_nom: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    d: np.ndarray
    u_rc: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    h_upper: np.ndarray
    h_lower: np.ndarray
    active_upper: np.ndarray
    active_lower: np.ndarray
    qp_status: np.ndarray
    qp_infeasible: np.ndarray
    qp_time_s: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by column name."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "meta"}

    def truncated(self, n: int) -> Trajectory:
        """The first ``n`` steps (used to keep what was computed when a run is interrupted)."""
        kw = {k: v[:n] for k, v in self.arrays().items()}
        return Trajectory(**kw, meta=dict(self.meta))


def write_trace_csv(traj: Trajectory, path: str | os.PathLike) -> None:
    """Write the trace to ``path`` atomically (temporary file in the same folder, then rename).

    Raises
    ------
    OSError
        If the folder is not writable; nothing is left behind.
    """
    cols = traj.arrays()
    data = np.column_stack([np.asarray(cols[c], dtype=float) for c in TRACE_COLUMNS])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(TRACE_COLUMNS), comments="", fmt="%.17g")


def read_trace_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a trace written by :func:`write_trace_csv` into arrays by column name."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name]) for name in data.dtype.names}
