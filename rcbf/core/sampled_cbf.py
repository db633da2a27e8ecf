"""``sampled-cbf``: a discrete-time exponential barrier and the exact zero-order-hold prediction, in one QP.

The paper's filter enforces the continuous-time barrier condition at the sample instants only; with the input
held for Ts the angle can cross theta_max between samples (README, "Safety between samples"). For the design
model K/(s(tau s+1)) the state inside a hold is exact and affine in the held input u. For each position limit
(h = L - theta >= 0 and h = theta + L >= 0, L = theta_max - margin) this filter puts two rows in one proxsuite
QP, min 1/2 (u - u_nom)^2:

- the hold row: theta(s) <= L for every s in [0, Ts]. The inputs that satisfy it are a half-line u <= U(x),
  with U in closed form (:meth:`rcbf.core.hold.HoldModel.upper_input_bound`);
- the step row, the paper's barrier in discrete time: its first layer h1 = lambda h + h' (for the upper limit
  h1 = lambda (L - theta) - omega) must decay no faster than exp(-lambda Ts) per step,
  h1(x[k+1]) >= exp(-lambda Ts) h1(x[k]), which is affine in u through x[k+1] = Ad x[k] + Bd u.

With |omega| <= omega_max set, the velocity (monotone over a hold) gets the row omega(Ts) <= omega_max.

Guarantee (design model exact, measured state exact, no input bounds): from a state with |theta| <= L and
h1 >= 0 on both sides (the servo at rest inside the limits, for instance) every step's QP is feasible and
|theta(t)| <= L for every t, between samples included. The rows of one limit all bound u from one side, so they
never conflict among themselves; the two limits' step rows add up to an identity, so they never conflict either;
h1 >= 0 at a sample means a sample on a limit is not moving out, so the hold row is feasible. With an input
disturbance d held over each hold and |d| <= D = ``disturbance_bound_V``, every row is tightened by D volts and
the guarantee holds for every such d. The two step rows then leave an interval of inputs 2 (lambda L (1 - a)/g - D)
wide (g = lambda Bd[0] + Bd[1]); the decay a = min(exp(-lambda Ts), 1 - 2 g D/(lambda L)) keeps it at least 2 D
wide, and D > lambda L/(2 g) leaves no room and is refused. A step where a hold row cannot be met (the state
already on or past a limit and moving out, after an unmodelled effect) or the rows conflict is reported as
STATUS_INFEASIBLE.
Extra affine barriers are enforced at the sample with the paper's exponential-CBF rows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rcbf.core.barriers import AffineBarrier
from rcbf.core.cbf import VERIFY_TOL_V, CBFFilter, ScalarQP, _result
from rcbf.core.config import CBFParams, ConfigError, PlantParams
from rcbf.core.hold import HoldModel
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, FilterResult, Observation

# The answer is checked against the exact hold extremes to this many rad (the QP's 1e-9 V check moves the
# angle by at most 1e-9 V x K (Ts - tau (1 - exp(-Ts/tau))) < 1e-12 rad on the SRV02).
HOLD_VERIFY_TOL_RAD = 1e-10
# The step rows aim this far inside the limit: a servo braked onto a limit parks there, and rounding (1e-16 rad)
# would otherwise put a sample just past it, where no input keeps the next hold inside.
STEP_SLACK_RAD = 1e-10
_NO_BOUND = 1e20


class SampledCBFFilter:
    """The exact hold rows and the discrete-time exponential rows of both limits (and any extra barriers' rows).

    Parameters
    ----------
    plant : the design model K/(s(tau s+1)).
    ts : the hold length (control period) in s.
    cbf : limits, the pole lambda, input bounds, margin and the disturbance bound D.
    extra : further affine barriers (enforced at the sample with the paper's exponential-CBF rows).
    """

    def __init__(self, plant: PlantParams, ts: float, cbf: CBFParams | None = None,
                 extra: Sequence[AffineBarrier] = ()) -> None:
        self.cbf = cbf = cbf or CBFParams()
        # The extra barriers' rows are the paper's; the position and velocity limits get this filter's rows.
        self._ecbf = CBFFilter(continuous_model(plant), cbf, barriers=tuple(extra)) if extra else None
        self.barriers = tuple(extra)
        self.hold = HoldModel(plant.K, plant.tau, ts)
        self.limit_rad = cbf.theta_max_rad - cbf.margin_rad
        self.omega_limit = cbf.omega_max_rad_s
        self._D = cbf.disturbance_bound_V
        # Step rows: h1 = lambda (L - theta) - omega at x[k+1] = Ad x + Bd u must be >= a h1(x[k]), a =
        # exp(-lambda Ts), i.e. g u <= lambda L - m . x - a h1(x) with g = lambda Bd0 + Bd1 > 0 and
        # m = lambda Ad[0] + Ad[1] (the lower side mirrored).
        d = discretize_zoh(continuous_model(plant), ts)
        lam = cbf.poles[0]
        (a00, a01), (a10, a11) = d.A.tolist()
        b0, b1 = d.B[:, 0].tolist()
        g = lam * b0 + b1
        room = 1.0 - 2.0 * g * cbf.disturbance_bound_V / (lam * self.limit_rad)
        if room <= 0:
            raise ConfigError(
                f"--disturbance-bound {cbf.disturbance_bound_V:g} V is more than sampled-cbf can absorb at "
                f"--lambda {lam:g}: it must be below lambda L/(2 g) = {lam * self.limit_rad / (2 * g):.3g} V "
                "(raise --lambda)"
            )
        self._decay = min(math.exp(-lam * ts), room)
        self._lam = lam
        self._step_limit = self.limit_rad - STEP_SLACK_RAD
        self._step = (lam * a00 + a10, lam * a01 + a11, g, lam * self._step_limit)
        self._omega_step = (a10, a11, b1)
        # Every row bounds u from one side, so the QP gets the tightest of each side: row 0 u <= hi (sign -1),
        # row 1 u >= lo (sign +1). The feasible set is the same; near-ties between redundant rows of one side
        # (a servo parked on a limit) made proxsuite take 10^4 iterations or not converge at all.
        self._qp = ScalarQP([-1.0, 1.0], cbf.u_min_V, cbf.u_max_V)
        self._rows = [0.0, 0.0]

    def reset(self) -> None:
        """Nothing to forget: the filter is memoryless."""

    def _bounds(self, theta: float, omega: float) -> list[float]:
        """[hold hi, hold lo, step hi, step lo, (omega hi, omega lo)] in V, tightened by D; +-inf: no input works."""
        hold, limit, D = self.hold, self.limit_rad, self._D
        m0, m1, g, c = self._step
        s = m0 * theta + m1 * omega
        lam, a = self._lam, self._decay
        h1_upper = lam * (self._step_limit - theta) - omega
        h1_lower = lam * (self._step_limit + theta) + omega
        out = [hold.upper_input_bound(theta, omega, limit) - D, hold.lower_input_bound(theta, omega, limit) + D,
               (c - s - a * h1_upper) / g - D, (-c - s + a * h1_lower) / g + D]
        if math.isfinite(self.omega_limit):
            w0, w1, wb = self._omega_step
            sw = w0 * theta + w1 * omega
            out += [(self.omega_limit - sw) / wb - D, (-self.omega_limit - sw) / wb + D]
        return out

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        """Solve the QP at the measured state (obs.y, obs.omega) for the nominal input u_nom (V)."""
        theta, omega = obs.y, obs.omega
        lo, hi = self._ecbf.bounds(theta, omega) if self._ecbf else (-math.inf, math.inf)
        reachable = True
        for k, b in enumerate(self._bounds(theta, omega)):
            if not math.isfinite(b):  # no input keeps this side inside over the hold: drop the row, say so
                reachable = False
            elif k % 2 == 0:  # an upper bound on u
                hi = min(hi, b)
            else:
                lo = max(lo, b)
        rows = self._rows
        rows[0] = -hi if math.isfinite(hi) else -_NO_BOUND
        rows[1] = lo if math.isfinite(lo) else -_NO_BOUND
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
