"""The ideal linear servo K/(s(tau s + 1)) stepped exactly under the zero-order hold (eq. 29-30)."""

from __future__ import annotations

from rcbf.backends.base import Measurement
from rcbf.core.config import PlantParams
from rcbf.core.plant import continuous_model, discretize_zoh


class LinearBackend:
    """Exact ZOH stepping: x[k+1] = Ad x[k] + Bd u[k], from rest at theta = 0.

    Parameters
    ----------
    plant : K and tau of the model.
    ts : control period in s (the hold length).
    """

    name = "linear"

    def __init__(self, plant: PlantParams, ts: float) -> None:
        self.plant = plant
        self.ts = ts
        d = discretize_zoh(continuous_model(plant), ts)
        # Scalars: a 2x2 update in plain floats is several times cheaper than numpy for one step.
        (self._a11, self._a12), (self._a21, self._a22) = d.A.tolist()
        self._b1, self._b2 = d.B[:, 0].tolist()
        self.reset()

    def reset(self) -> Measurement:
        self._theta = 0.0
        self._omega = 0.0
        return Measurement(0.0, 0.0)

    def step(self, voltage_V: float) -> Measurement:
        th, om = self._theta, self._omega
        self._theta = self._a11 * th + self._a12 * om + self._b1 * voltage_V
        self._omega = self._a21 * th + self._a22 * om + self._b2 * voltage_V
        return Measurement(self._theta, self._omega)
