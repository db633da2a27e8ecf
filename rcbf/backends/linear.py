"""The ideal linear servo K/(s(tau s + 1)) stepped exactly under the zero-order hold (eq. 29-30)."""

from __future__ import annotations

from rcbf.core.config import PlantParams
from rcbf.core.hold import HoldModel
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import Measurement, at_rest


class LinearBackend:
    """Exact ZOH stepping: x[k+1] = Ad x[k] + Bd u[k], from rest at theta = 0.

    The extremes of the angle within each hold are exact too: the velocity is monotone over a hold, so the
    angle has an interior extremum only where the velocity changes sign, found in closed form
    (:mod:`rcbf.core.hold`).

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
        self._hold = HoldModel(plant.K, plant.tau, ts)
        self.reset()

    def reset(self) -> Measurement:
        self._theta = 0.0
        self._omega = 0.0
        return at_rest()

    def step(self, voltage_V: float) -> Measurement:
        th, om = self._theta, self._omega
        th1 = self._a11 * th + self._a12 * om + self._b1 * voltage_V
        om1 = self._a21 * th + self._a22 * om + self._b2 * voltage_V
        self._theta, self._omega = th1, om1
        if th1 < th:
            t_lo, t_hi = th1, th
        else:
            t_lo, t_hi = th, th1
        if (om > 0.0 and om1 < 0.0) or (om < 0.0 and om1 > 0.0):
            # The velocity changes sign inside the hold: the angle peaks (or dips) there.
            h_lo, h_hi = self._hold.theta_extremes(th, om, voltage_V)
            t_lo, t_hi = min(t_lo, h_lo), max(t_hi, h_hi)
        w_lo, w_hi = (om1, om) if om1 < om else (om, om1)
        return Measurement(th1, om1, t_lo, t_hi, w_lo, w_hi)
