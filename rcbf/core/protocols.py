"""The protocols a run is made of: what a controller sees and returns, a safety filter, a plant backend.

A run joins four things through these small interfaces (:func:`rcbf.core.loop.run` is the one loop):

- a :class:`Backend` (the plant) is stepped one held control period at a time and reports the true state;
- a sensor turns the true state into what the controller measures (ideal unless an effect is on);
- a :class:`Controller` turns an :class:`Observation` into the nominal voltage;
- a :class:`SafetyFilter` turns the nominal voltage into the applied one, with a :class:`FilterResult`.

The paper's PD, RC-PD and CBF-QP are implementations of these protocols, built the same way as a user's.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

# FilterResult.status, per control step (the codes of Trajectory.qp_status).
STATUS_SOLVED = 0  # the filter's answer passed its check (for the CBF-QP: proxsuite solved and verified)
STATUS_FALLBACK = 1  # the QP's answer failed the status or constraint check; closed-form projection applied
STATUS_INFEASIBLE = 2  # the constraints could not all hold (e.g. barriers against input bounds); bounds won
STATUS_NONE = -1  # no safety filter


class Observation(NamedTuple):
    """What the controller sees at the control instant t_k = k Ts (SI units).

    Attributes
    ----------
    k : control step index, from 0.
    t : time k Ts in s.
    r : reference in rad.
    y : measured load angle in rad (after any sensor effect: encoder, noise, output disturbance).
    omega : measured or estimated load velocity in rad/s (what a velocity-based filter uses).
    e : tracking error r - y in rad.
    """

    k: int
    t: float
    r: float
    y: float
    omega: float
    e: float


@runtime_checkable
class Controller(Protocol):
    """A feedback controller: ``step(obs)`` returns the nominal voltage in V for the hold that starts now.

    Optional members the loop uses when present:

    - ``reset()``: called before the run (start from zero state);
    - ``signals``: a tuple of attribute names (floats) recorded every step into ``Trajectory.signals``
      (the paper's RC exposes ``("u_rc",)``, its correction in rad; it also fills the ``u_rc`` column);
    - ``after_filter(result)``: called with the :class:`FilterResult` of the step (e.g. to stop learning
      what the filter removed).
    """

    def step(self, obs: Observation) -> float: ...


class FilterResult(NamedTuple):
    """What a safety filter did at one step.

    Attributes
    ----------
    u : applied voltage in V.
    u_lower, u_upper : the interval of safe inputs at this state, in V (-inf/inf when unbounded).
    active_lower, active_upper : whether u sits on that bound because the nominal input was beyond it.
    status : STATUS_SOLVED, STATUS_FALLBACK or STATUS_INFEASIBLE.
    qp_time_s : wall time of the solver, in s (0 if none ran).
    """

    u: float
    u_lower: float = -math.inf
    u_upper: float = math.inf
    active_lower: bool = False
    active_upper: bool = False
    status: int = STATUS_SOLVED
    qp_time_s: float = 0.0


@runtime_checkable
class SafetyFilter(Protocol):
    """Certifies the nominal input: ``filter(u_nom, obs)`` returns a :class:`FilterResult` (or a float, V).

    Optional: ``reset()``, called before the run.
    """

    def filter(self, u_nom: float, obs: Observation) -> FilterResult: ...


class Measurement(NamedTuple):
    """What a backend reports at a control instant, and the extremes of the hold that just ended.

    Attributes
    ----------
    theta_rad : float
        True load-shaft angle in rad (sensor effects are applied outside the backend).
    omega_rad_s : float
        True load-shaft angular velocity in rad/s.
    theta_hold_min, theta_hold_max : float
        Extremes of the true angle over the hold that ended at this instant (rad), endpoints included: exact
        on the linear backend, from every physics step on MuJoCo. At reset, the angle itself.
    omega_hold_min, omega_hold_max : float
        The same for the velocity (rad/s).
    """

    theta_rad: float
    omega_rad_s: float
    theta_hold_min: float
    theta_hold_max: float
    omega_hold_min: float
    omega_hold_max: float


def at_rest(theta_rad: float = 0.0, omega_rad_s: float = 0.0) -> Measurement:
    """A measurement with no hold behind it (the extremes are the state itself)."""
    return Measurement(theta_rad, omega_rad_s, theta_rad, theta_rad, omega_rad_s, omega_rad_s)


class UnstableError(RuntimeError):
    """The physics could not be trusted (e.g. MuJoCo reported NaN/inf accelerations): the run stops here."""


@runtime_checkable
class Backend(Protocol):
    """A plant stepped one control period at a time under a zero-order hold.

    ``reset()`` puts the plant at rest at theta = 0 and returns the measurement at t = 0.
    ``step(voltage_V)`` holds ``voltage_V`` (the total armature voltage: control plus any input disturbance) for
    one control period ``ts`` and returns the measurement at the next control instant. It raises
    :class:`UnstableError` when its physics cannot be trusted.
    """

    name: str
    ts: float

    def reset(self) -> Measurement: ...

    def step(self, voltage_V: float) -> Measurement: ...
