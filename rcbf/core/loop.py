"""The one closed-loop simulation: joins a backend, the nominal controller and the safety filter. No I/O."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rcbf.backends.base import Backend, Measurement
from rcbf.core.cbf import SafetyFilter
from rcbf.core.controllers import Nominal
from rcbf.core.trajectory import STATUS_INFEASIBLE, STATUS_NONE, Trajectory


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

# A run whose shaft angle passes this (or goes non-finite) has diverged: it stops there, keeps the steps
# computed, and says so in meta["diverged"] (a diverging RC would otherwise overflow to inf and NaN).
DIVERGED_RAD = 1e3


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
    nominal_hook=None,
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
    nominal_hook : called as nominal_hook(nominal, u_nom, u_filtered, res) after the safety filter (remedies).

    A KeyboardInterrupt stops the run and returns the steps computed so far, with ``meta["interrupted"]``.
    """
    n = int(r.shape[0])
    ts = backend.ts
    sensor = sensor or Sensor()
    actuator = actuator or Actuator()
    # Per-step values go to plain lists (cheaper than numpy element writes) and become arrays at the end.
    names = ("y", "e", "u_nom", "u", "theta", "omega", "u_rc", "u_lower", "u_upper", "qp_time_s",
             "active_upper", "active_lower", "qp_status")
    rows: dict[str, list] = {name: [] for name in names}
    y_l, e_l, un_l, u_l = rows["y"], rows["e"], rows["u_nom"], rows["u"]
    th_l, om_l, rc_l = rows["theta"], rows["omega"], rows["u_rc"]
    lo_l, hi_l, qt_l = rows["u_lower"], rows["u_upper"], rows["qp_time_s"]
    au_l, al_l, st_l = rows["active_upper"], rows["active_lower"], rows["qp_status"]
    r_list, d_list = r.tolist(), d.tolist()
    out_inject = injection == "output"
    every = max(1, n // 100)
    inf = math.inf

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
                lo_l.append(res.u_lower)
                hi_l.append(res.u_upper)
                au_l.append(res.active_upper)
                al_l.append(res.active_lower)
                st_l.append(res.status)
                qt_l.append(res.qp_time_s)
                if nominal_hook is not None:
                    nominal_hook(nominal, u_nom, u_cmd, res)
            else:
                u_cmd = u_nom
                lo_l.append(-inf)
                hi_l.append(inf)
                au_l.append(False)
                al_l.append(False)
                st_l.append(STATUS_NONE)
                qt_l.append(0.0)
            u = actuator.apply(u_cmd)
            sensor.record_input(u)
            y_l.append(y)
            e_l.append(e)
            un_l.append(u_nom)
            u_l.append(u)
            rc_l.append(u_rc)
            th_l.append(meas.theta_rad)
            om_l.append(meas.omega_rad_s)
            meas = backend.step(u + (0.0 if out_inject else dk))
            done = k + 1
            if not abs(meas.theta_rad) < DIVERGED_RAD:
                meta = dict(meta or {}, diverged=True)
                break
            if progress is not None and done % every == 0:
                progress(done, n)
    except KeyboardInterrupt:
        meta = dict(meta or {}, interrupted=True)
    # A step interrupted half-way may have appended to some lists only: keep the `done` complete rows.
    cols = {name: np.asarray(rows[name][:done], dtype=float) for name in names[:10]}
    status = np.asarray(st_l[:done], dtype=np.int8)
    theta = cols["theta"]
    traj = Trajectory(
        t=np.arange(done) * ts,
        r=np.asarray(r[:done], dtype=float),
        d=np.asarray(d[:done], dtype=float),
        h_upper=theta_max_rad - theta,
        h_lower=theta + theta_max_rad,
        active_upper=np.asarray(au_l[:done], dtype=bool),
        active_lower=np.asarray(al_l[:done], dtype=bool),
        qp_status=status,
        qp_infeasible=status == STATUS_INFEASIBLE,
        meta=dict(meta or {}),
        **cols,
    )
    return traj
