"""The small protocol every plant backend implements: reset, then step one held control period."""

from __future__ import annotations

from typing import NamedTuple, Protocol


class Measurement(NamedTuple):
    """What a backend reports at a control instant.

    Attributes
    ----------
    theta_rad : float
        Load-shaft angle in rad (the true angle; sensor effects are applied by the backend's `measure`).
    omega_rad_s : float
        Load-shaft angular velocity in rad/s.
    """

    theta_rad: float
    omega_rad_s: float


class Backend(Protocol):
    """A plant stepped one control period at a time under a zero-order hold.

    ``reset()`` puts the plant at rest at theta = 0 and returns the measurement at t = 0.
    ``step(voltage_V)`` holds ``voltage_V`` (the total armature voltage: control plus any input disturbance) for
    one control period ``ts`` and returns the measurement at the next control instant.
    """

    name: str
    ts: float

    def reset(self) -> Measurement: ...

    def step(self, voltage_V: float) -> Measurement: ...
