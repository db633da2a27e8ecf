"""``sampled-cbf``: the CBF-QP plus the exact zero-order-hold prediction, so the servo stays safe between samples.

The paper's filter enforces the continuous-time barrier condition at the sample instants only; with the input
held for Ts the angle can cross theta_max between samples (README, "Safety between samples"). For the design
model K/(s(tau s+1)) the state inside a hold is exact and affine in the held input u. This filter adds, for each
position limit (h = L - theta >= 0 and h = theta + L >= 0, L = theta_max - margin), two rows to the same
proxsuite QP as the paper's exponential-CBF rows:

- the hold row: theta(s) <= L for every s in [0, Ts]. The inputs that satisfy it are a half-line u <= U(x),
  with U in closed form (:meth:`rcbf.core.hold.HoldModel.upper_input_bound`);
- the end row: h1 = lambda h + h' >= 0 at the end of the hold (the first layer of the paper's barrier,
  h1 = lambda (L - theta) - omega), affine in u. It keeps the next hold feasible with a bounded input: with
  h1 >= 0 a sample on the limit cannot be moving out.

With |omega| <= omega_max set, the velocity (monotone over a hold) gets its end row omega(Ts) <= omega_max.

Guarantee (design model exact, measured state exact, no input bounds): from a state with |theta| <= L and
h1 >= 0 on both sides (the servo at rest inside the limits, for instance), every step's QP is feasible (every
row bounds u from the same side as its partner rows), so |theta(t)| <= L for every t, between samples included.
With an input disturbance d held over each hold and |d| <= D = ``disturbance_bound_V``, the hold and end rows
are tightened by D volts and the same holds for every such d. A step where a hold row cannot be met (the state
already on or past a limit and moving out, after an unmodelled effect) is reported as STATUS_INFEASIBLE; its
paper's and end rows still apply. Extra affine barriers are enforced at the sample only, as by the paper's filter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rcbf.core.barriers import AffineBarrier
from rcbf.core.cbf import VERIFY_TOL_V, CBFFilter, ScalarQP, _result
from rcbf.core.config import CBFParams, PlantParams
from rcbf.core.hold import HoldModel
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, FilterResult, Observation

# The answer is checked against the exact hold extremes to this many rad (the QP's 1e-9 V check moves the
# angle by at most 1e-9 V x K (Ts - tau (1 - exp(-Ts/tau))) < 1e-12 rad on the SRV02).
HOLD_VERIFY_TOL_RAD = 1e-10
_NO_BOUND = 1e20


class SampledCBFFilter:
    """The paper's exponential-CBF rows at the sample, the exact hold rows and the end rows, in one proxsuite QP.

    Parameters
    ----------
    plant : the design model K/(s(tau s+1)).
    ts : the hold length (control period) in s.
    cbf : limits, poles (lambda is also the end rows' pole), input bounds, margin and the disturbance bound D.
    extra : further affine barriers (enforced at the sample, as by the paper's filter).
    """

    def __init__(self, plant: PlantParams, ts: float, cbf: CBFParams | None = None,
                 extra: Sequence[AffineBarrier] = ()) -> None:
        self.cbf = cbf = cbf or CBFParams()
        self._ecbf = CBFFilter(continuous_model(plant), cbf, extra=extra)
        self.barriers = self._ecbf.barriers
        self.hold = HoldModel(plant.K, plant.tau, ts)
        self.limit_rad = cbf.theta_max_rad - cbf.margin_rad
        self.omega_limit = cbf.omega_max_rad_s
        self._D = cbf.disturbance_bound_V
        # End rows: h1 = lambda (L -+ theta) -+ omega at x(Ts) = Ad x + Bd u, i.e. g u <= lambda L - m . x with
        # g = lambda Bd0 + Bd1 > 0 and m = lambda Ad[0] + Ad[1] (the lower side mirrored).
        d = discretize_zoh(continuous_model(plant), ts)
        lam = cbf.poles[0]
        (a00, a01), (a10, a11) = d.A.tolist()
        b0, b1 = d.B[:, 0].tolist()
        self._end = (lam * a00 + a10, lam * a01 + a11, lam * b0 + b1, lam * self.limit_rad)
        self._omega_end = (a10, a11, b1)
        ecbf_signs = [1.0 if lower else -1.0 for *_, lower in self._ecbf._coef]
        # Hold and end rows: upper sides bound u from above (sign -1), lower sides from below (+1).
        extra_signs = [-1.0, 1.0, -1.0, 1.0] + ([-1.0, 1.0] if math.isfinite(self.omega_limit) else [])
        self._n_ecbf = len(ecbf_signs)
        self._qp = ScalarQP(ecbf_signs + extra_signs, cbf.u_min_V, cbf.u_max_V)
        self._rows = [0.0] * (len(ecbf_signs) + len(extra_signs))

    def reset(self) -> None:
        """Nothing to forget: the filter is memoryless."""

    def _bounds(self, theta: float, omega: float) -> list[float]:
        """[hold hi, hold lo, end hi, end lo, (omega hi, omega lo)] in V, tightened by D; +-inf: no input works."""
        hold, limit, D = self.hold, self.limit_rad, self._D
        m0, m1, g, c = self._end
        s = m0 * theta + m1 * omega
        out = [hold.upper_input_bound(theta, omega, limit) - D, hold.lower_input_bound(theta, omega, limit) + D,
               (c - s) / g - D, (-c - s) / g + D]
        if math.isfinite(self.omega_limit):
            w0, w1, wb = self._omega_end
            sw = w0 * theta + w1 * omega
            out += [(self.omega_limit - sw) / wb - D, (-self.omega_limit - sw) / wb + D]
        return out

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        """Solve the QP at the measured state (obs.y, obs.omega) for the nominal input u_nom (V)."""
        theta, omega = obs.y, obs.omega
        rows = self._rows
        lo, hi = -math.inf, math.inf
        for i, (m0, m1, c, g_abs, lower) in enumerate(self._ecbf._coef):
            v = -(m0 * theta + m1 * omega + c) / g_abs
            rows[i] = v
            if lower:
                lo = max(lo, v)
            else:
                hi = min(hi, -v)
        reachable = True
        j = self._n_ecbf
        for k, b in enumerate(self._bounds(theta, omega)):
            if not math.isfinite(b):  # no input keeps this side inside over the hold: drop the row, say so
                reachable = False
                rows[j + k] = -_NO_BOUND
            elif k % 2 == 0:  # an upper bound on u
                rows[j + k] = -b
                hi = min(hi, b)
            else:
                rows[j + k] = b
                lo = max(lo, b)
        u, status, dt = self._qp.solve(u_nom, rows, lo, hi)
        if status == STATUS_SOLVED:
            if not reachable:
                status = STATUS_INFEASIBLE
            else:
                # Independent check: the exact extremes of the hold with the chosen input, and the worst
                # disturbance on each side, stay inside the limits.
                hold, limit, D = self.hold, self.limit_rad, self._D
                top = hold.theta_extremes(theta, omega, u + D)[1]
                bottom = hold.theta_extremes(theta, omega, u - D)[0]
                if top > limit + HOLD_VERIFY_TOL_RAD or bottom < -limit - HOLD_VERIFY_TOL_RAD:
                    status = STATUS_FALLBACK
        return _result(u, u_nom, lo, hi, status, dt)


__all__ = ["HOLD_VERIFY_TOL_RAD", "SampledCBFFilter", "VERIFY_TOL_V"]
