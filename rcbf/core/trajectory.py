"""The result of one closed-loop run: its arrays (one row per control step) and what they are judged against."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

# The per-step arrays of a Trajectory, in the order of the CSV trace. The first six are the command-line
# contract (t, r, y, e, u_nom, u).
ARRAY_FIELDS = (
    "t",
    "r",
    "y",
    "e",
    "u_nom",
    "u",
    "theta",
    "omega",
    "omega_meas",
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
    "theta_hold_min",
    "theta_hold_max",
    "omega_hold_min",
    "omega_hold_max",
)


@dataclass(frozen=True)
class Trajectory:
    """One run, sampled at the control instants t_k = k Ts, k = 0 .. n-1, with the extremes between them.

    All arrays have shape (n,). Row k holds what the controller saw at t_k, what it applied over the hold
    [t_k, t_k + Ts), and the extremes of the true state over that hold.

    Attributes
    ----------
    t : time in s.
    r : reference in rad.
    y : measured angle in rad (what the controller used).
    e : tracking error r - y in rad.
    u_nom : nominal (controller) voltage in V.
    u : voltage applied to the plant in V (after the safety filter and any actuator effect, before the
        disturbance).
    theta, omega : true load-shaft angle (rad) and velocity (rad/s) at t_k.
    omega_meas : the velocity the controller and filter used (rad/s; measured or estimated).
    d : disturbance at t_k (V for input injection, rad for output injection).
    u_rc : the paper's RC correction added to the error ahead of C(z), in rad (0 without an RC).
    u_lower, u_upper : the filter's safe-input interval in V (-inf/inf without a filter).
    h_upper, h_lower : theta_max - theta and theta + theta_max at t_k (true angle) in rad.
    active_upper, active_lower : whether the filter moved u onto that bound.
    qp_status : STATUS_SOLVED (0), STATUS_FALLBACK (1), STATUS_INFEASIBLE (2) or STATUS_NONE (-1, no filter).
    qp_infeasible : the constraints could not all hold (input bounds won).
    qp_time_s : solver wall time per step in s (0 without a QP).
    theta_hold_min, theta_hold_max : extremes of the true angle over the hold that starts at t_k (rad).
    omega_hold_min, omega_hold_max : the same for the velocity (rad/s).
    signals : the controller's own per-step signals (its ``signals`` attribute), by name.
    ts : control period in s.
    theta_max_rad, omega_max_rad_s : the safe set the run is judged against (omega: inf when unlimited).
    amplitude_rad : the reference amplitude A (eq. 49's).
    period_s : the reference period (None when not periodic).
    n_planned : the steps the run was asked for; ``n_steps`` is fewer when it stopped early.
    stop_reason : "" for a complete run, else ``diverged``, ``interrupted``, ``unstable: ...`` or ``error``.
    meta : description of what ran (settings), for views.
    """

    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    e: np.ndarray
    u_nom: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    omega_meas: np.ndarray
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
    theta_hold_min: np.ndarray
    theta_hold_max: np.ndarray
    omega_hold_min: np.ndarray
    omega_hold_max: np.ndarray
    ts: float
    theta_max_rad: float
    omega_max_rad_s: float = math.inf
    amplitude_rad: float = 0.0
    period_s: float | None = None
    n_planned: int = 0
    stop_reason: str = ""
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    @property
    def complete(self) -> bool:
        """Every planned step ran."""
        return not self.stop_reason and self.n_steps >= self.n_planned

    @property
    def diverged(self) -> bool:
        return self.stop_reason == "diverged" or self.stop_reason.startswith(("unstable", "non-finite"))

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by column name (ARRAY_FIELDS order)."""
        return {name: getattr(self, name) for name in ARRAY_FIELDS}

    @classmethod
    def from_arrays(cls, ts: float, theta_max_rad: float, **arrays) -> Trajectory:
        """A trajectory from some of its arrays (e.g. a log from hardware), for the metrics and the views.

        An array not given is derived from those given, as a log without a filter or a model means:

        - ``theta`` and ``y`` stand for each other (the measured angle is the angle);
        - ``e`` is ``r - y``; ``r`` is ``y + e`` when only ``e`` is given;
        - ``u`` and ``u_nom`` stand for each other (no filter: the nominal voltage was applied);
        - ``omega`` is the backward difference of ``theta`` over ``t`` (0 at the first sample, the plant at rest),
          ``omega_meas`` is ``omega``;
        - the hold extremes are the sampled ``theta``/``omega`` (no knowledge between samples), ``h_upper``/
          ``h_lower`` follow from ``theta``; ``u_lower``/``u_upper`` are -inf/inf (no filter), ``qp_status`` -1;
        - ``t`` is k Ts; anything else (``d``, ``u_rc``, ``qp_time_s``, flags) is zero or False.

        Other keywords (``amplitude_rad``, ``period_s``, ``meta``, ...) set those fields.
        """
        fields_ = {k: arrays.pop(k) for k in list(arrays) if k not in ARRAY_FIELDS}
        given = {k: np.asarray(v) for k, v in arrays.items()}
        n = len(next(iter(given.values()))) if given else 0
        if any(len(v) != n for v in given.values()):
            raise ValueError("every array must have the same length")
        out: dict[str, np.ndarray] = dict(given)
        out.setdefault("t", np.arange(n) * ts)

        def pick(name: str, *sources: str) -> None:
            """``name`` from the first of ``sources`` present, when not given."""
            for source in sources:
                if name not in out and source in out:
                    out[name] = np.asarray(out[source], dtype=float)

        pick("theta", "y")
        pick("y", "theta")
        if "r" not in out and "e" in out and "y" in out:
            out["r"] = np.asarray(out["y"], dtype=float) + out["e"]
        for name in ("r", "y", "theta"):
            out.setdefault(name, np.zeros(n))
        if "e" not in out:
            out["e"] = np.asarray(out["r"], dtype=float) - out["y"]
        pick("u", "u_nom")
        pick("u_nom", "u")
        if "omega" not in out:
            omega = np.zeros(n)
            if n > 1:
                omega[1:] = np.diff(np.asarray(out["theta"], dtype=float)) / np.diff(np.asarray(out["t"], float))
            out["omega"] = omega
        pick("omega_meas", "omega")
        pick("theta_hold_min", "theta")
        pick("theta_hold_max", "theta")
        pick("omega_hold_min", "omega")
        pick("omega_hold_max", "omega")
        if "h_upper" not in out:
            out["h_upper"] = theta_max_rad - out["theta"]
        if "h_lower" not in out:
            out["h_lower"] = out["theta"] + theta_max_rad
        for name in ARRAY_FIELDS:
            if name in out:
                continue
            if name in ("active_upper", "active_lower", "qp_infeasible"):
                out[name] = np.zeros(n, dtype=bool)
            elif name == "qp_status":
                out[name] = np.full(n, -1, dtype=np.int8)
            elif name in ("u_lower", "u_upper"):
                out[name] = np.full(n, -math.inf if name == "u_lower" else math.inf)
            else:
                out[name] = np.zeros(n)
        fields_.setdefault("n_planned", n)
        if "amplitude_rad" not in fields_:
            fields_["amplitude_rad"] = float(np.max(np.abs(out["r"]), initial=0.0))
        return cls(**{k: out[k] for k in ARRAY_FIELDS}, ts=ts, theta_max_rad=theta_max_rad, **fields_)

    def truncated(self, n: int) -> Trajectory:
        """The first ``n`` steps."""
        kw = {k: v[:n] for k, v in self.arrays().items()}
        return replace(self, **kw, signals={k: v[:n] for k, v in self.signals.items()}, meta=dict(self.meta))


