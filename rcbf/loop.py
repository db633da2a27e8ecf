"""The one closed-loop simulation: joins a backend, the nominal controller and the safety filter. No I/O."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rcbf.backends.base import Backend, Measurement
from rcbf.cbf import STATUS_INFEASIBLE, STATUS_NONE, SafetyFilter
from rcbf.controllers import Nominal
from rcbf.trajectory import Trajectory


class Sensor:
    """Turns the true state into what the controller measures: (y, omega used by the CBF). Ideal by default."""

    def reset(self) -> None:
        pass

    def measure(self, m: Measurement, k: int) -> tuple[float, float]:
        return m.theta_rad, m.omega_rad_s

    def record_input(self, voltage_V: float) -> None:
        """The voltage the plant received this step (for observers); ignored by the ideal sensor."""


class Actuator:
    """Turns the filtered command into the voltage the plant receives. Ideal by default."""

    def reset(self) -> None:
        pass

    def apply(self, u: float) -> float:
        return u


ProgressFn = Callable[[int, int], None]


def run(
    backend: Backend,
    nominal: Nominal,
    safety: SafetyFilter | None,
    r: np.ndarray,
    d: np.ndarray,
    theta_max_rad: float,
    injection: str = "input",
    sensor: Sensor | None = None,
    actuator: Actuator | None = None,
    progress: ProgressFn | None = None,
    meta: dict | None = None,
) -> Trajectory:
    """Simulate len(r) control steps and return the trajectory.

    Parameters
    ----------
    backend : the plant, reset here to rest at theta = 0.
    nominal : PD or RC-PD; reset here.
    safety : the CBF filter, or None for the unfiltered controllers.
    r : reference at t_k = k Ts, rad, shape (n,).
    d : disturbance at t_k, shape (n,): V added to the plant input (``injection="input"``, held with the
        control for the step) or rad added to the measured angle (``injection="output"``).
    theta_max_rad : limit used for the barrier values h_upper, h_lower in the trajectory.
    sensor, actuator : measurement and actuation effects (ideal when None).
    progress : called as progress(k, n) every 1 % of the run.
    meta : run description stored in the trajectory.

    A KeyboardInterrupt stops the run and returns the steps computed so far, with ``meta["interrupted"]``.
    """
    n = int(r.shape[0])
    ts = backend.ts
    sensor = sensor or Sensor()
    actuator = actuator or Actuator()
    cols = {
        name: np.zeros(n)
        for name in ("y", "e", "u_nom", "u", "theta", "omega", "u_rc", "u_lower", "u_upper", "qp_time_s")
    }
    active_upper = np.zeros(n, dtype=bool)
    active_lower = np.zeros(n, dtype=bool)
    qp_status = np.full(n, STATUS_NONE, dtype=np.int8)
    qp_infeasible = np.zeros(n, dtype=bool)
    y_a, e_a, un_a, u_a = cols["y"], cols["e"], cols["u_nom"], cols["u"]
    th_a, om_a, rc_a = cols["theta"], cols["omega"], cols["u_rc"]
    lo_a, hi_a, qt_a = cols["u_lower"], cols["u_upper"], cols["qp_time_s"]
    if safety is None:
        lo_a.fill(-math.inf)
        hi_a.fill(math.inf)
    r_list, d_list = r.tolist(), d.tolist()
    out_inject = injection == "output"
    every = max(1, n // 100)

    meas = backend.reset()
    nominal.reset()
    sensor.reset()
    actuator.reset()
    done = 0
    try:
        for k in range(n):
            y, omega_used = sensor.measure(meas, k)
            dk = d_list[k]
            if out_inject:
                y += dk
            e = r_list[k] - y
            u_nom, u_rc = nominal.step(e)
            if safety is not None:
                res = safety.filter(u_nom, y, omega_used)
                u_cmd = res.u
                lo_a[k], hi_a[k] = res.u_lower, res.u_upper
                active_upper[k], active_lower[k] = res.active_upper, res.active_lower
                qp_status[k] = res.status
                qp_infeasible[k] = res.status == STATUS_INFEASIBLE
                qt_a[k] = res.qp_time_s
            else:
                u_cmd = u_nom
            u = actuator.apply(u_cmd)
            sensor.record_input(u)
            y_a[k], e_a[k], un_a[k], u_a[k], rc_a[k] = y, e, u_nom, u, u_rc
            th_a[k], om_a[k] = meas.theta_rad, meas.omega_rad_s
            meas = backend.step(u + (0.0 if out_inject else dk))
            done = k + 1
            if progress is not None and done % every == 0:
                progress(done, n)
    except KeyboardInterrupt:
        meta = dict(meta or {}, interrupted=True)
    traj = Trajectory(
        t=np.arange(n) * ts,
        r=np.asarray(r, dtype=float),
        d=np.asarray(d, dtype=float),
        h_upper=theta_max_rad - cols["theta"],
        h_lower=cols["theta"] + theta_max_rad,
        active_upper=active_upper,
        active_lower=active_lower,
        qp_status=qp_status,
        qp_infeasible=qp_infeasible,
        meta=dict(meta or {}),
        **cols,
    )
    return traj if done == n else traj.truncated(done)
