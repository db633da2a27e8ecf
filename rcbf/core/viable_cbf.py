"""``viable-cbf``: a sampled-data safety filter that is feasible by construction under input bounds.

For the design model K/(s(tau s+1)) under a zero-order hold, with u in [u_min, u_max] and an input disturbance
|d| <= D held over each hold, the filter keeps the *true* state in the viability set

    C = {theta + B_up(omega) <= L_v  and  -theta + B_lo(-omega) <= L_v},

where B_up is the travel of the sampled stop policy braking with a = -u_min - D and B_lo its mirror with
b = u_max - D (:mod:`rcbf.core.viability`), L = theta_max - margin and L_v = L - VIABLE_SLACK_RAD. One proxsuite
QP, min 1/2 (u - u_nom)^2 over one scalar u, has

- hard rows (they decide safety): the box, the exact hold rows theta(s) in [-L, L] over the hold (tightened by D,
  as in ``sampled-cbf``), and the viability rows: the end-of-hold state in C for every d. Each row bounds u from
  one side (the end state is affine and increasing in u, and F = theta + B(omega) is increasing), so the hard
  rows leave an interval; the viability ends are found by safeguarded Newton on the monotone scalar F, checked
  by evaluation (:func:`rcbf.core.viability.viability_upper_bound`);
- soft rows, relaxed lexicographically into the hard interval when they conflict with it (never a reason for
  an infeasible step): first the viability rows with room for the next measurement's error (L_v - mu), then the
  discrete-time exponential barrier of ``sampled-cbf`` (h1 shrinks by at most e^{-lambda Ts} per step), the
  velocity limit and any extra affine barriers.

The state the rows are written at is a box, not a point (measurement robustness): the measured angle +- the
declared angle error, the velocity +- its error (or reconstructed by the filter from two angles and the applied
input, with a rigorous bound), intersected with the previous box propagated through the hold (a set-membership
estimate: it contains the true state whenever the assumptions hold, and it is nested in the previous prediction),
then propagated through the d commands already queued in the loop's delay with d = +-D. Every coefficient of the
hold map is >= 0, so the upper corner of the box is the worst case of every upper row and the lower corner of
every lower row. The guarantee, its assumptions and the proof sketch are in docs/safety.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from rcbf.core.barriers import AffineBarrier
from rcbf.core.cbf import CBFFilter, ScalarQP, _result
from rcbf.core.config import CBFParams, ConfigError, PlantParams
from rcbf.core.hold import HoldModel
from rcbf.core.plant import continuous_model
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, FilterResult, Observation
from rcbf.core.viability import Braking, EndState, viability_lower_bound, viability_upper_bound

# The viability rows aim this far inside the limit (rad): a state braked along the boundary of C stays on it
# (F is constant under the stop policy), and rounding of the state (1e-16 rad) must not put it outside.
VIABLE_SLACK_RAD = 1e-10
# The stop policy that defines C assumes this fraction less braking than the amplifier has. Full braking then
# lowers F strictly (by > 1e-9 rad a hold over the tested range, e.g. 1.4e-8 rad at +-10 V, 5 ms) instead of
# keeping it constant, so a state braked along the boundary of C does not leave it by rounding (1e-16 rad).
BRAKE_RESERVE = 1e-6
# Every answer is checked against the exact hold extremes and the viability function, to this many rad.
VERIFY_TOL_RAD = 1e-10
# A run that declares no input bound gets this stand-in amplifier (a stated design choice, not a datasheet
# value): far above what the paper's loop asks (its RC peaks at 148 V, so the filter then changes nothing the
# bound would), small enough for the rows' arithmetic (F is resolved to ~1e-16 rad over +-1e4 V).
UNBOUNDED_INPUT_V = 1e4
VELOCITY_SOURCES = ("measured", "model")
# An interval of admissible inputs narrower than this (relative to max(1, |u|) V) is one input: no QP is solved.
POINT_TOL_V = 1e-12


@dataclass(frozen=True)
class MeasurementBounds:
    """What the filter knows of the measurement: declared error bounds and the loop's delay.

    Parameters
    ----------
    theta_error_rad : bound on |y - theta| (encoder quantisation: half a count; plus any noise bound), rad.
    omega_error_rad_s : bound on |obs.omega - omega| when ``velocity="measured"``, rad/s.
    velocity : ``"measured"``: use obs.omega +- omega_error_rad_s; ``"model"``: reconstruct omega from the last
        two angles and the input applied in between (exact on the design model; the bound follows from
        theta_error_rad and D). The loop starts at rest (omega = 0 at k = 0).
    delay_samples : the loop's actuation delay d in control steps (the command takes effect d holds later).
    """

    theta_error_rad: float = 0.0
    omega_error_rad_s: float = 0.0
    velocity: str = "measured"
    delay_samples: int = 0

    def __post_init__(self) -> None:
        for name in ("theta_error_rad", "omega_error_rad_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"viable-cbf: {name} must be a finite number >= 0 (got {value!r})")
        if self.velocity not in VELOCITY_SOURCES:
            raise ConfigError(f"viable-cbf: velocity must be one of {', '.join(VELOCITY_SOURCES)} "
                              f"(got {self.velocity!r})")
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ConfigError(f"viable-cbf: delay_samples must be a whole number >= 0 (got {d!r})")


def _relax(lo: float, hi: float, s_lo: float, s_hi: float) -> tuple[float, float, bool]:
    """Soft rows s_lo <= u <= s_hi inside the hard interval [lo, hi] (lo <= hi): as far as they fit.

    A soft bound beyond the hard interval moves to its nearest end; soft rows that conflict with each other
    leave the point between them (clipped). Returns (lo, hi, relaxed).
    """
    new_lo = max(lo, min(s_lo, hi))
    new_hi = min(hi, max(s_hi, lo))
    relaxed = new_lo != max(lo, s_lo) or new_hi != min(hi, s_hi)
    if new_lo > new_hi:
        mid = min(max(0.5 * (s_lo + s_hi), lo), hi)
        return mid, mid, True
    return new_lo, new_hi, relaxed


class ViableCBFFilter:
    """Exact hold rows and viability rows (hard), the discrete barrier (soft), at a set-valued state estimate.

    Parameters
    ----------
    plant : the design model K/(s(tau s+1)).
    ts : the hold length (control period) in s.
    cbf : limits, the pole lambda, input bounds, margin and the disturbance bound D.
    extra : further affine barriers (soft rows at the sample, the paper's exponential-CBF form).
    measurement : declared measurement error bounds and the loop's delay (exact and undelayed by default).
    u_limit_V : the amplifier's symmetric limit (the ``voltage_limit_V`` effect), intersected with the cbf bounds.

    Raises
    ------
    ConfigError
        When the input bounds do not straddle 0, D leaves no braking (D >= |u_min| or D >= u_max), or the safe
        set is too narrow for the declared uncertainty (the width condition of docs/safety.md).
    """

    def __init__(self, plant: PlantParams, ts: float, cbf: CBFParams | None = None,
                 extra: Sequence[AffineBarrier] = (), measurement: MeasurementBounds | None = None,
                 u_limit_V: float = math.inf) -> None:
        self.cbf = cbf = cbf or CBFParams()
        self.measurement = meas = measurement or MeasurementBounds()
        if not (isinstance(u_limit_V, (int, float)) and u_limit_V > 0):
            raise ConfigError(f"viable-cbf: the voltage limit must be > 0 V (got {u_limit_V!r})")
        u_min, u_max = max(cbf.u_min_V, -u_limit_V), min(cbf.u_max_V, u_limit_V)
        self.declared_bounds = math.isfinite(u_min) and math.isfinite(u_max)
        u_min = u_min if math.isfinite(u_min) else -UNBOUNDED_INPUT_V
        u_max = u_max if math.isfinite(u_max) else UNBOUNDED_INPUT_V
        if not u_min < 0.0 < u_max:
            raise ConfigError(f"viable-cbf needs input bounds with u_min < 0 < u_max to brake either way "
                              f"(got --u-min {u_min:g}, --u-max {u_max:g})")
        D = cbf.disturbance_bound_V
        if not D < min(-u_min, u_max):
            raise ConfigError(f"--disturbance-bound must be below the input bounds' magnitude "
                              f"{min(-u_min, u_max):g} V for viable-cbf (got {D:g})")
        self.u_min, self.u_max, self._D = u_min, u_max, D
        self.limit_rad = L = cbf.theta_max_rad - cbf.margin_rad
        self._L_v = L - VIABLE_SLACK_RAD
        self.hold = hold = HoldModel(plant.K, plant.tau, ts)
        K, tau = plant.K, plant.tau
        self.brake_upper = Braking(K, tau, ts, (-u_min - D) * (1.0 - BRAKE_RESERVE))
        self.brake_lower = Braking(K, tau, ts, (u_max - D) * (1.0 - BRAKE_RESERVE))
        self._e = hold._a  # e^{-X}
        self._c_tw, self._c_tu, self._c_wu = hold._c_tw, hold._c_tu, hold._c_wu
        # Model-based velocity: omega_k = p (theta_k - theta_{k-1}) + q v (v the input applied in between), from
        # theta_k - theta_{k-1} = tau g omega_{k-1} + K tau h v and omega_k = e omega_{k-1} + K g v.
        self._p = self._e / self._c_tw
        self._q = self._c_wu - self._e * self._c_tu / self._c_tw
        e_theta = meas.theta_error_rad
        e_omega = 2.0 * self._p * e_theta + self._q * D if meas.velocity == "model" else meas.omega_error_rad_s
        self._e_theta, self._e_omega = e_theta, e_omega
        self._exact = e_theta == 0.0 and e_omega == 0.0
        self.delay = meas.delay_samples
        self._check_width(L)
        # Soft margin for the next measurement: a fresh box may sit up to its width above the true state, which
        # moves F by at most 2 (e_theta_d + tau e_omega_d) (F's slope in omega is below tau), with the widths
        # propagated through the delay.
        wt, ww = e_theta, e_omega
        for _ in range(self.delay):
            wt, ww = wt + self._c_tw * ww, self._e * ww
        self.soft_margin_rad = 2.0 * (wt + tau * ww)
        self._L_soft = self._L_v - self.soft_margin_rad
        # Soft: the sampled-cbf step rows (g u <= lambda L - m . x - a h1(x), tightened by D), velocity, extras.
        lam = cbf.poles[0]
        a00, a01, a10, a11 = 1.0, self._c_tw, 0.0, self._e
        b0, b1 = self._c_tu, self._c_wu
        self._lam, self._decay = lam, math.exp(-lam * ts)
        self._step = (lam * a00 + a10, lam * a01 + a11, lam * b0 + b1, lam * L)
        self._omega_limit = cbf.omega_max_rad_s
        self._ecbf = CBFFilter(continuous_model(plant), cbf, barriers=tuple(extra)) if extra else None
        self.barriers = tuple(extra)
        self._qp = ScalarQP([-1.0, 1.0], u_min, u_max)
        self._rows = [0.0, 0.0]
        self.reset()

    def _check_width(self, L: float) -> None:
        """The width condition under which the hard rows are feasible for ever (docs/safety.md, proof step 3)."""
        D, c_tw, c_tu, c_wu, e = self._D, self._c_tw, self._c_tu, self._c_wu, self._e
        dt, dw = 2.0 * self._e_theta, 2.0 * self._e_omega
        for _ in range(self.delay):
            dt, dw = dt + c_tw * dw + 2.0 * D * c_tu, e * dw + 2.0 * D * c_wu
        spread_t, spread_w = dt + c_tw * dw + 2.0 * D * c_tu, e * dw + 2.0 * D * c_wu
        self.spread = (spread_t, spread_w)
        if spread_t == 0.0 and spread_w == 0.0:
            self.width_needed_rad = 0.0
            return
        K, tau, ts = self.hold.K, self.hold.tau, self.hold.ts
        up, lo = self.brake_upper, self.brake_lower
        # 2 L_v >= R_up + R_lo + tau phi(X) (w_bar of the strongest input - w_bar of the braking one), with
        # R = spread_theta + B(spread_omega) on each side and w_bar(A) - w_bar(a) = 2 D K (e^X - 1).
        need = (2.0 * spread_t + up.travel(spread_w) + lo.travel(spread_w)
                + up._c1 * 2.0 * D * K * math.expm1(ts / tau))
        self.width_needed_rad = need
        if need > 2.0 * self._L_v:
            raise ConfigError(
                f"--theta-max {self.cbf.theta_max_rad:g} rad is too narrow for viable-cbf with this uncertainty "
                f"(disturbance bound {D:g} V, measurement errors, delay {self.delay}): the safe set must be at "
                f"least {need:.4g} rad wide (2 theta_max = {2 * L:.4g}); lower --disturbance-bound or --ts"
            )

    def reset(self) -> None:
        """Forget the past: the queue of sent commands is zeros (as the loop's delay starts), no prediction."""
        self._sent = [0.0] * (self.delay + 1)  # commands of steps k-d-1 .. k-1
        self._y_prev: float | None = None
        self._pred: tuple[float, float, float, float] | None = None
        self.n_relaxed = 0
        self.n_best_effort = 0
        self.n_tube_resets = 0

    # ------------------------------------------------------------------------------------------ the state box

    def _box(self, obs: Observation) -> tuple[float, float, float, float]:
        """(theta_lo, theta_hi, omega_lo, omega_hi) at the sample: the measurement, intersected with the prediction."""
        y, et = obs.y, self._e_theta
        if self.measurement.velocity == "model":
            if self._y_prev is None:
                w, ew = 0.0, 0.0  # the loop starts at rest
            else:
                w, ew = self._p * (y - self._y_prev) + self._q * self._sent[0], self._e_omega
        else:
            w, ew = obs.omega, self._e_omega
        self._y_prev = y
        box = (y - et, y + et, w - ew, w + ew)
        pred = self._pred
        if pred is None or self._exact:
            return box
        t_lo, t_hi = max(box[0], pred[0]), min(box[1], pred[1])
        w_lo, w_hi = max(box[2], pred[2]), min(box[3], pred[3])
        if t_lo > t_hi or w_lo > w_hi:  # the assumptions failed (unmodelled effect): trust the measurement alone
            self.n_tube_resets += 1
            return box
        return t_lo, t_hi, w_lo, w_hi

    def _propagate(self, box: tuple[float, float, float, float], v: float) -> tuple[float, float, float, float]:
        """The box after one hold of input v +- D (interval hull; every coefficient is >= 0)."""
        c_tw, c_tu, c_wu, e, D = self._c_tw, self._c_tu, self._c_wu, self._e, self._D
        t_lo, t_hi, w_lo, w_hi = box
        return (t_lo + c_tw * w_lo + c_tu * (v - D), t_hi + c_tw * w_hi + c_tu * (v + D),
                e * w_lo + c_wu * (v - D), e * w_hi + c_wu * (v + D))

    # ------------------------------------------------------------------------------------------ the rows

    def _hard(self, tu: float, wu: float, tl: float, wl: float) -> tuple[float, float, bool]:
        """The hard interval (box, hold rows, viability rows) at the corners; best effort where a side fails."""
        D, L, hold = self._D, self.limit_rad, self.hold
        u_min, u_max = self.u_min, self.u_max
        ok = True
        hi = hold.upper_input_bound(tu, wu, L) - D
        if not hi >= u_min:  # no input keeps this hold inside (or -inf): brake as hard as the amplifier can
            hi, ok = u_min, False
        lo = hold.lower_input_bound(tl, wl, L) + D
        if not lo <= u_max:
            lo, ok = u_max, False
        v_hi, found = viability_upper_bound(self._end(tu, wu), self.brake_upper, self._L_v, u_min + D, u_max + D)
        ok &= found
        v_lo, found = viability_lower_bound(self._end(tl, wl), self.brake_lower, self._L_v, u_min - D, u_max - D)
        ok &= found
        return max(u_min, lo, v_lo + D), min(u_max, hi, v_hi - D), ok

    def _end(self, theta: float, omega: float) -> EndState:
        return EndState(theta + self._c_tw * omega, self._c_tu, self._e * omega, self._c_wu)

    def _soft(self, theta: float, omega: float) -> tuple[float, float]:
        """The soft rows' interval at the box centre: the discrete barrier, the velocity limit, extra barriers."""
        D, lam, a = self._D, self._lam, self._decay
        m0, m1, g, c = self._step
        s = m0 * theta + m1 * omega
        h1_upper = lam * (self.limit_rad - theta) - omega
        h1_lower = lam * (self.limit_rad + theta) + omega
        hi = (c - s - a * h1_upper) / g - D
        lo = (-c - s + a * h1_lower) / g + D
        if math.isfinite(self._omega_limit):
            sw = self._e * omega
            hi = min(hi, (self._omega_limit - sw) / self._c_wu - D)
            lo = max(lo, (-self._omega_limit - sw) / self._c_wu + D)
        if self._ecbf is not None:  # the extra barriers' rows, evaluated where the paper's filter evaluates them
            e_lo, e_hi = self._ecbf.bounds(theta, omega)
            lo, hi = max(lo, e_lo), min(hi, e_hi)
        return lo, hi

    def _viable_at(self, tu: float, wu: float, tl: float, wl: float, u_hi: float, u_lo: float) -> bool:
        """Whether u_hi keeps the upper corner's end state in C and u_lo the lower corner's (one evaluation each)."""
        D, c_tw, c_tu, c_wu, e = self._D, self._c_tw, self._c_tu, self._c_wu, self._e
        v = u_hi + D
        if tu + c_tw * wu + c_tu * v + self.brake_upper.travel(e * wu + c_wu * v) > self._L_v:
            return False
        v = u_lo - D
        return -(tl + c_tw * wl + c_tu * v) + self.brake_lower.travel(-(e * wl + c_wu * v)) <= self._L_v

    def bounds(self, box: tuple[float, float, float, float]) -> tuple[float, float, float, float, bool]:
        """For a state box at the decision time: (hard lo, hard hi, final lo, final hi, hard rows met).

        When the soft rows lie inside the box and hold rows and both viability rows admit the soft interval's
        ends (one evaluation of F each), the viability rows cannot change the answer: the soft interval is final
        and is returned as the (certified part of the) hard interval, without root-finding.
        """
        tl, tu, wl, wu = box
        s_lo, s_hi = self._soft(0.5 * (tl + tu), 0.5 * (wl + wu))
        if self.soft_margin_rad == 0.0 and self.u_min <= s_lo <= s_hi <= self.u_max:
            D, L, hold = self._D, self.limit_rad, self.hold
            if (s_hi <= hold.upper_input_bound(tu, wu, L) - D and s_lo >= hold.lower_input_bound(tl, wl, L) + D
                    and self._viable_at(tu, wu, tl, wl, s_hi, s_lo)):
                return s_lo, s_hi, s_lo, s_hi, True
        h_lo, h_hi, ok = self._hard(tu, wu, tl, wl)
        if h_lo > h_hi:
            return h_lo, h_hi, h_lo, h_hi, False
        lo, hi, relaxed = h_lo, h_hi, False
        if self.soft_margin_rad > 0.0:
            D = self._D
            v_hi, _ = viability_upper_bound(self._end(tu, wu), self.brake_upper, self._L_soft, h_lo + D, h_hi + D)
            v_lo, _ = viability_lower_bound(self._end(tl, wl), self.brake_lower, self._L_soft, h_lo - D, h_hi - D)
            lo, hi, r = _relax(lo, hi, v_lo + D, v_hi - D)
            relaxed |= r
        lo, hi, r = _relax(lo, hi, s_lo, s_hi)
        relaxed |= r
        if relaxed:
            self.n_relaxed += 1
        return h_lo, h_hi, lo, hi, ok

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        """Certify u_nom (V) at the measured obs.y (and obs.omega, unless the velocity is reconstructed)."""
        box = self._box(obs)
        sent = self._sent
        at_decision = box
        for v in sent[1:]:  # the holds already committed in the delay line
            at_decision = self._propagate(at_decision, v)
        h_lo, h_hi, lo, hi, ok = self.bounds(at_decision)
        if 0.0 <= hi - lo <= POINT_TOL_V * max(1.0, abs(lo)):
            # One admissible input (a state braked along the boundary of C, or soft rows relaxed to a point): the
            # QP's answer is known, and proxsuite was seen to stall on such equal bounds.
            u, status, dt = min(max(lo, self.u_min), self.u_max), STATUS_SOLVED, 0.0
        else:
            rows = self._rows
            rows[0], rows[1] = -hi, lo
            u, status, dt = self._qp.solve(u_nom, rows, lo, hi)
        if not ok:
            self.n_best_effort += 1
            status = STATUS_INFEASIBLE
        elif status == STATUS_SOLVED and not self._verified(u, at_decision):
            status = STATUS_FALLBACK
        # The box at the next sample: this one through the hold that is running now (the oldest queued command).
        self._pred = self._propagate(box, sent[1] if self.delay else u)
        sent.pop(0)
        sent.append(u)
        return _result(u, u_nom, lo, hi, status, dt)

    def _verified(self, u: float, box: tuple[float, float, float, float]) -> bool:
        """Independent check of the answer: exact hold extremes and the end states' viability, worst corners."""
        tl, tu, wl, wu = box
        D, L, tol, hold = self._D, self.limit_rad, VERIFY_TOL_RAD, self.hold
        if hold.theta_extremes(tu, wu, u + D)[1] > L + tol or hold.theta_extremes(tl, wl, u - D)[0] < -L - tol:
            return False
        t1, w1 = hold.end_state(tu, wu, u + D)
        t2, w2 = hold.end_state(tl, wl, u - D)
        return (t1 + self.brake_upper.travel(w1) <= self._L_v + tol
                and -t2 + self.brake_lower.travel(-w2) <= self._L_v + tol)


# Noise is Gaussian, so it has no hard bound: the tube takes this many standard deviations (a stated choice; a
# sample beyond it has probability 2e-9).
NOISE_SIGMAS = 6.0


def measurement_from_effects(effects: dict[str, object], delay_samples: int = 0) -> MeasurementBounds:
    """The bounds a run's effects declare: half an encoder count plus NOISE_SIGMAS noise deviations on the angle;
    an estimated velocity (``velocity`` other than ``true``) is reconstructed by the filter from the angles."""
    cpr = int(effects.get("encoder_cpr", 0) or 0)
    e_theta = (math.pi / cpr if cpr else 0.0) + NOISE_SIGMAS * float(effects.get("noise_rad", 0.0) or 0.0)
    velocity = "model" if effects.get("velocity", "true") != "true" else "measured"
    return MeasurementBounds(theta_error_rad=e_theta, velocity=velocity, delay_samples=int(delay_samples))


__all__ = ["BRAKE_RESERVE", "MeasurementBounds", "NOISE_SIGMAS", "UNBOUNDED_INPUT_V", "VIABLE_SLACK_RAD",
           "ViableCBFFilter", "measurement_from_effects"]
