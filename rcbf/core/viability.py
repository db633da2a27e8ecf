"""Braking with a bounded held input: the travel of the sampled stop policy, the viability set and its input bound.

Notation as in :mod:`rcbf.core.hold` (SI: rad, rad/s, V, s): the plant K/(s(tau s+1)), state [theta, omega], the
input held over Ts, X = Ts/tau, g = 1 - e^{-X}, phi(X) = 1 - X/(e^X - 1).

Braking an upward motion with the effective input -a (a > 0 V: the amplifier's bound less the disturbance's):

- continuous braking from omega > 0 stops after S(omega) = tau (omega - K a log(1 + omega/(K a))), the curve
  the load follows under -a whatever the sample times (S is convex, S(0) = 0);
- with a zero-order hold the load cannot be stopped *at rest* by -a alone (it reverses inside a hold). The stop
  policy holds -a while omega > w_bar = K a (e^X - 1) and then, for one hold, the input -e^{-X} omega/(K g) that
  brings omega to exactly 0 at the end of the hold (it is within [-a, 0] when omega <= w_bar). That last hold
  travels tau phi(X) omega (linear in omega). The policy's whole travel from omega is

      B(omega) = tau (omega - w_n - K a n X) + tau phi(X) w_n,       B(omega) = 0 for omega <= 0,

  with n = max(0, ceil(log(1 + omega/(K a))/X - 1)) braking holds and w_n = K a (e^{log(1+omega/(Ka)) - nX} - 1)
  in (0, w_bar] the speed the last hold starts from (log(1 + w_n/(Ka)) = log(1 + omega/(Ka)) - nX exactly, which
  gives the braking holds' travel S(omega) - S(w_n) without cancellation).
- B is continuous (at a branch change tau phi(X) w_bar = S(w_bar)), strictly increasing, with slope
  B'(omega) = tau (1 - e^{-nX} (1 - phi(X))) in [tau phi(X), tau), and S <= B <= S + max (tau phi(X) w - S(w)).
  The slope is constant on each branch and grows with n, so B is convex and piecewise linear; F(end(v)) below is
  then convex in v, and Newton from above never passes the root.

The upper viability function is F(theta, omega) = theta + B(omega): the policy keeps theta(t) <= F for ever (the
braking holds follow S, below B; the last hold rises monotonically to F) and leaves the load at rest there. Under
one hold of the policy F is unchanged (the braking holds: B(omega) - B(omega') is the hold's travel), and under
any held input <= -a it does not increase (tested in tests/test_viable_cbf.py). The lower limit is the mirror
image, with its own braking magnitude b.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rcbf.core.hold import _phi

# q(r) = r - log(1 + r) is summed from its series below this r (the closed form cancels: relative error 2 eps/r).
_Q_SERIES = 0.05
# The root of F(end state) = limit is found to this many V relative to max(1, |u|): rounding in F is ~1e-16 rad,
# and F's slope in u is at least K tau h(X) (1e-4 rad/V on the SRV02 at 5 ms), so 1e-13 V is below what F resolves.
ROOT_TOL_REL = 1e-13
_ROOT_MAX_ITER = 100


def _q(r: float) -> float:
    """r - log(1 + r) for r >= 0, without cancellation at small r."""
    if r < _Q_SERIES:
        # r^2/2 - r^3/3 + ... - r^13/13 (Horner); truncation < r^14/14 < 1e-16 of the sum for r < 0.05.
        p = -1.0 / 13
        for k in range(12, 1, -1):
            p = (1.0 if k % 2 == 0 else -1.0) / k + r * p
        return r * r * p
    return r - math.log1p(r)


@dataclass(frozen=True, slots=True)
class Braking:
    """The stop policy of one side: travel B(omega) and its slope, for the effective braking magnitude ``brake_V``.

    Parameters
    ----------
    K, tau, ts : the plant K/(s(tau s+1)) (rad/(V s), s) and the hold length (s).
    brake_V : the magnitude a > 0 of the worst-case effective braking input, in V.
    """

    K: float
    tau: float
    ts: float
    brake_V: float
    _ka: float = field(init=False, repr=False, compare=False)  # K a, rad/s
    _x: float = field(init=False, repr=False, compare=False)  # X = ts/tau
    _c1: float = field(init=False, repr=False, compare=False)  # tau phi(X), s: the last hold's travel per omega
    w_bar: float = field(init=False, compare=False)  # K a (e^X - 1): fastest speed the last hold stops, rad/s

    def __post_init__(self) -> None:
        for name in ("K", "tau", "ts", "brake_V"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Braking: {name} must be a finite number > 0 (got {value!r})")
        x = self.ts / self.tau
        ka = self.K * self.brake_V
        object.__setattr__(self, "_ka", ka)
        object.__setattr__(self, "_x", x)
        object.__setattr__(self, "_c1", self.tau * _phi(x))
        object.__setattr__(self, "w_bar", ka * math.expm1(x))

    def stop_distance(self, omega: float) -> float:
        """S(omega): how far continuous braking with -a carries the load from speed omega (0 for omega <= 0)."""
        if omega <= 0.0:
            return 0.0
        return self.tau * self._ka * _q(omega / self._ka)

    def travel(self, omega: float) -> float:
        """B(omega): the stop policy's travel from speed omega until the load is at rest (0 for omega <= 0)."""
        return self.travel_slope(omega)[0]

    def travel_slope(self, omega: float) -> tuple[float, float]:
        """B(omega) in rad and its slope dB/domega in s (0, 0 for omega <= 0)."""
        if omega <= 0.0:
            return 0.0, 0.0
        if omega <= self.w_bar:  # one hold stops it: n = 0
            return self._c1 * omega, self._c1
        ka, x, tau = self._ka, self._x, self.tau
        ell = math.log1p(omega / ka)
        n = max(0, math.ceil(ell / x - 1.0))
        rest = ell - n * x  # in (0, X] up to rounding
        if rest > x:  # rounding put the ceiling one short
            n += 1
            rest -= x
        w_n = ka * math.expm1(rest) if rest > 0.0 else 0.0
        decay = math.exp(-n * x)
        value = tau * (omega - w_n - ka * n * x) + self._c1 * w_n
        slope = tau * (1.0 - decay) + self._c1 * decay
        return value, slope


@dataclass(frozen=True, slots=True)
class EndState:
    """The end of one hold, affine in the held input v: theta' = t0 + t1 v, omega' = w0 + w1 v (t1, w1 > 0)."""

    t0: float
    t1: float
    w0: float
    w1: float


def viability_upper_bound(end: EndState, braking: Braking, limit: float, lo: float, hi: float) -> tuple[float, bool]:
    """The largest v in [lo, hi] with F(end(v)) = theta'(v) + B(omega'(v)) <= limit.

    F is continuous and strictly increasing in v, so the inputs that keep the end state in the viability set are
    v <= V. Returns (V, found): V = hi when F(hi) <= limit; (lo, False) when even F(lo) > limit (no input in the
    range keeps it: the caller's best effort is lo); otherwise a V with F(V) <= limit checked by evaluation
    (sound), within ROOT_TOL_REL of the root. Newton steps inside the bracket, bisection when one leaves it.
    """

    def value_slope(v: float) -> tuple[float, float]:
        w = end.w0 + end.w1 * v
        b, db = braking.travel_slope(w)
        return end.t0 + end.t1 * v + b - limit, end.t1 + db * end.w1

    f_hi, _ = value_slope(hi)
    if f_hi <= 0.0:
        return hi, True
    f_lo, _ = value_slope(lo)
    if f_lo > 0.0:
        return lo, False
    a, b = lo, hi  # F(a) <= limit < F(b)
    # Start where the end state would stop within one hold (F linear there), else in the middle.
    c1 = braking._c1
    v = (-(end.t0 - limit) - c1 * end.w0) / (end.t1 + c1 * end.w1)
    if not a < v < b:
        v = 0.5 * (a + b)
    for _ in range(_ROOT_MAX_ITER):
        f, df = value_slope(v)
        if f == 0.0:
            return v, True
        if f < 0.0:
            a = v
        else:
            b = v
        tol = ROOT_TOL_REL * max(1.0, abs(v))
        if b - a <= tol:
            break
        new = v - f / df if df > 0.0 else math.nan
        if f > 0.0:
            new -= 0.5 * tol  # aim just inside, so that a converged step lands on the feasible side
            if new <= a:  # F is convex: a tangent from the infeasible side never passes the root, which is >= a
                break
        if not a < new < b:
            new = 0.5 * (a + b)
        v = new
    return a, True


def viability_lower_bound(end: EndState, braking: Braking, limit: float, lo: float, hi: float) -> tuple[float, bool]:
    """The smallest v in [lo, hi] with -theta'(v) + B(-omega'(v)) <= limit (mirror of viability_upper_bound)."""
    mirrored = EndState(-end.t0, end.t1, -end.w0, end.w1)
    v, found = viability_upper_bound(mirrored, braking, limit, -hi, -lo)
    return -v, found


__all__ = ["Braking", "EndState", "ROOT_TOL_REL", "viability_lower_bound", "viability_upper_bound"]
