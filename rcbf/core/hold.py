"""Exact state of the servo over one zero-order hold: the end state, the extremes of the angle, and the input bounds."""

# Notation (SI throughout: rad, rad/s, V, s). The plant is K/(s (tau s + 1)), state [theta, omega], with the input u
# held over one period Ts. With x = s/tau, g(x) = 1 - e^{-x} and h(x) = x - g(x) = e^{-x} - 1 + x (both >= 0):
#
#     omega(s) = omega0 e^{-x} + K u g(x)
#     theta(s) = theta0 + tau omega0 g(x) + K tau h(x) u
#
# omega is monotone in s, so theta has at most one interior extremum, where omega(s*) = 0; that needs omega0 and
# K u of opposite signs. With r = -omega0 / (K u) > 0, sigma = s*/tau = log(1 + r) and
#
#     theta(s*) = theta0 + tau omega0 phi(sigma),    phi(sigma) = 1 - sigma / (e^sigma - 1),
#
# phi rising (and concave) from phi(0) = 0 to 1.
#
# Upper input bound U = sup {u : theta(s) <= limit for all s in [0, Ts]}. The coefficient of u in theta(s) is >= 0,
# so the feasible inputs are the half-line u <= U.
# - s = 0 needs theta0 <= limit; on the limit with omega0 > 0, theta leaves it at once whatever u: U = -inf.
# - s = Ts gives u <= U_end = (limit - theta0 - tau g(X) omega0) / (K tau h(X)), X = Ts/tau.
# - An interior maximum needs omega0 > 0 and u < 0. Decreasing u moves it earlier (sigma(u) = log(1 + omega0/(-K u))
#   falls) and lower; it stays <= limit iff phi(sigma(u)) <= rho = (limit - theta0)/(tau omega0), i.e. iff
#   sigma(u) <= sigma*, phi(sigma*) = rho, i.e. iff u <= U_peak = -omega0 / (K (e^{sigma*} - 1)).
# - If rho >= phi(X) (which covers rho >= 1), a peak inside the hold has phi(sigma) < phi(X) <= rho: U = U_end.
# - Else sigma* < X. The input u_X that puts the peak exactly at Ts ends at theta0 + tau omega0 phi(X) > limit, and
#   every input with no interior peak is >= u_X, so ends even higher: infeasible. The feasible inputs are thus those
#   with u <= U_peak and u <= U_end; at U_peak theta falls strictly after its peak at s* < Ts, so theta(Ts) < limit:
#   U_peak < U_end, and U = U_peak. (The code still returns the smaller of the two, against rounding.) At rho = phi(X)
#   the two coincide (U_peak = U_end = u_X), so U is continuous in the state.

import math
from dataclasses import dataclass, field

_EPS = 2.220446049250313e-16

# Below these arguments the functions are summed from their Taylor series, where the closed forms cancel.
_H_SERIES = 0.25  # h(x) = x^2/2 - x^3/6 + ..., truncated after x^13: relative error < 2e-18 for x < 0.25
_PHI_SERIES = 0.2  # phi(sigma) by Bernoulli numbers through sigma^10: relative error < 1e-16 for sigma < 0.2
_BIG = 350.0  # above this (e^sigma)^2 overflows; phi = 1 - sigma e^{-sigma}, phi' = (sigma - 1) e^{-sigma} exactly


def _h(x: float) -> float:
    """h(x) = e^{-x} - 1 + x for x >= 0, without cancellation at small x."""
    if x < _H_SERIES:
        p = 1 / 479001600 - x / 6227020800  # Horner, from the x^13 term down: (-1)^n x^n / n!
        p = 1 / 39916800 - x * p
        p = 1 / 3628800 - x * p
        p = 1 / 362880 - x * p
        p = 1 / 40320 - x * p
        p = 1 / 5040 - x * p
        p = 1 / 720 - x * p
        p = 1 / 120 - x * p
        p = 1 / 24 - x * p
        p = 1 / 6 - x * p
        return x * x * (0.5 - x * p)
    return x + math.expm1(-x)


def _phi(sigma: float) -> float:
    """phi(sigma) = 1 - sigma/(e^sigma - 1) for sigma >= 0, relative accuracy ~1e-15."""
    if sigma < _PHI_SERIES:
        s2 = sigma * sigma
        return sigma * 0.5 - s2 * (1 / 12 - s2 * (1 / 720 - s2 * (1 / 30240 - s2 * (1 / 1209600 - s2 / 47900160))))
    if sigma < _BIG:
        return 1.0 - sigma / math.expm1(sigma)
    return 1.0 - sigma * math.exp(-sigma)


def _phi_dphi(sigma: float) -> tuple[float, float]:
    """phi(sigma) and its derivative phi'(sigma) = (sigma e^sigma - e^sigma + 1)/(e^sigma - 1)^2, sigma >= 0."""
    if sigma < _PHI_SERIES:
        s2 = sigma * sigma
        value = sigma * 0.5 - s2 * (1 / 12 - s2 * (1 / 720 - s2 * (1 / 30240 - s2 * (1 / 1209600 - s2 / 47900160))))
        slope = 0.5 - sigma * (1 / 6 - s2 * (1 / 180 - s2 * (1 / 5040 - s2 * (1 / 151200 - s2 / 4790016))))
        return value, slope
    if sigma < _BIG:
        em1 = math.expm1(sigma)
        return 1.0 - sigma / em1, (sigma + (sigma - 1.0) * em1) / (em1 * em1)
    e = math.exp(-sigma)
    return 1.0 - sigma * e, (sigma - 1.0) * e


def _peak_phi(r: float) -> float:
    """phi(log(1 + r)) for r > 0: the interior extremum of theta in units of tau omega0 (one log1p)."""
    sigma = math.log1p(r)
    if sigma < _PHI_SERIES:
        return _phi(sigma)
    return 1.0 - sigma / r


def _log_b(sigma: float) -> tuple[float, float]:
    """log(1 - phi(sigma)) = log(sigma/(e^sigma - 1)) and its derivative 1/sigma - e^sigma/(e^sigma - 1), sigma > 0."""
    if sigma < _PHI_SERIES:
        value, slope = _phi_dphi(sigma)
        return math.log1p(-value), -slope / (1.0 - value)
    if sigma < 30.0:
        em1 = math.expm1(sigma)
        return math.log(sigma / em1), 1.0 / sigma - 1.0 - 1.0 / em1
    e = math.exp(-sigma)
    return math.log(sigma) - sigma - math.log1p(-e), 1.0 / sigma - 1.0 - e / (1.0 - e)


def _solve_phi(rho: float, hi: float) -> float:
    """The root sigma* of phi(sigma*) = rho, given 0 < rho < phi(hi).

    Newton's method on an increasing residual r(sigma), kept inside the bracket [lo, hi] (a step past an end that is
    only a bound goes to that end, else a bisection):

    - rho < 1/2 (sigma* < 1.26): r = phi(sigma) - rho, concave, so Newton approaches the root monotonically from
      below. Start: the inverse series sigma = 2 rho (1 + rho/3 + 2 rho^2/9 + 22 rho^3/135 + ...) through rho^8,
      whose terms are all positive (so it starts below, up to rounding) and whose error is < 1e-9 relative for
      rho < 0.1, which covers the paper's plant (rho < phi(Ts/tau) = 0.09): one step.
    - otherwise: r = log(1 - rho) - log(sigma/(e^sigma - 1)), convex (from above), near-linear as phi flattens
      towards 1. Start: the asymptote sigma ~ L + log(L + log L), L = -log(1 - rho).

    Stop after a Newton step below 1e-8 sigma: the error after it is at most |r''| / (2 r') step^2 < 1e-16 sigma.
    """
    lo = 2.0 * rho  # phi(sigma) <= sigma/2 (phi concave, phi'(0) = 1/2), so sigma* >= 2 rho
    if lo >= hi:
        lo = 0.0
    lo_seen = hi_seen = False  # whether an end of the bracket is an evaluated point (else only a known bound)
    small = rho < 0.5
    if small:
        target = 0.0
        sigma = 2.0 * rho * (1.0 + rho * (1 / 3 + rho * (2 / 9 + rho * (22 / 135 + rho * (
            52 / 405 + rho * (20 / 189 + rho * (3824 / 42525 + rho * (1424 / 18225))))))))
    else:
        target = math.log1p(-rho)
        sigma = -target + math.log(-target + math.log(-target)) if rho > 1.0 - 1.0 / math.e else 1.0 - target
    if not lo <= sigma <= hi:
        sigma = 0.5 * (lo + hi)
    for _ in range(200):
        if small:
            value, slope = _phi_dphi(sigma)
            r = value - rho
        else:
            value, slope = _log_b(sigma)
            r, slope = target - value, -slope
        if r > 0.0:
            hi, hi_seen = sigma, True
        elif r < 0.0:
            lo, lo_seen = sigma, True
        else:
            return sigma
        step = r / slope if slope > 0.0 else math.inf
        new = sigma - step
        if lo <= new <= hi:
            if abs(step) <= 1e-8 * sigma:
                return new
        elif new > hi and not hi_seen:  # an overshoot past the unevaluated bound: continue from the bound itself
            new = hi
        elif new < lo and not lo_seen:
            new = lo
        else:  # bisect
            new = 0.5 * (lo + hi)
            if hi - lo <= 4.0 * _EPS * hi:
                return new
        sigma = new
    return sigma


def _check(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"HoldModel: {name} must be a finite number > 0 (got {value!r})")


@dataclass(frozen=True, slots=True)
class HoldModel:
    """The servo K/(s(tau s + 1)) over one zero-order hold of length ts, in closed form.

    Every method takes and returns plain floats (math only, no numpy): they are meant to run once per control step.
    States are theta in rad and omega in rad/s; inputs u in V; times in s.

    Parameters
    ----------
    K : float
        Steady-state velocity gain in rad/(V s), finite and > 0.
    tau : float
        Mechanical time constant in s, finite and > 0.
    ts : float
        Hold (sampling) period Ts in s, finite and > 0.

    Raises
    ------
    ValueError
        If K, tau or ts is not a finite number > 0.
    """

    K: float
    tau: float
    ts: float
    # Precomputed in __post_init__; X = ts/tau.
    _a: float = field(init=False, repr=False, compare=False)  # e^{-X}: omega(Ts) per omega0
    _c_tw: float = field(init=False, repr=False, compare=False)  # tau (1 - e^{-X}) in s: theta(Ts) per omega0
    _c_tu: float = field(init=False, repr=False, compare=False)  # K tau h(X) in rad/V: theta(Ts) per u
    _c_wu: float = field(init=False, repr=False, compare=False)  # K (1 - e^{-X}) in rad/(V s): omega(Ts) per u
    _x: float = field(init=False, repr=False, compare=False)  # X = ts/tau
    _phi_x: float = field(init=False, repr=False, compare=False)  # phi(X)

    def __post_init__(self) -> None:
        _check("K", self.K)
        _check("tau", self.tau)
        _check("ts", self.ts)
        x = self.ts / self.tau
        g = -math.expm1(-x)
        object.__setattr__(self, "_a", math.exp(-x))
        object.__setattr__(self, "_c_tw", self.tau * g)
        object.__setattr__(self, "_c_tu", self.K * self.tau * _h(x))
        object.__setattr__(self, "_c_wu", self.K * g)
        object.__setattr__(self, "_x", x)
        object.__setattr__(self, "_phi_x", _phi(x))

    def end_state(self, theta0: float, omega0: float, u: float) -> tuple[float, float]:
        """State at the end of the hold (s = ts): the exact ZOH step x[k+1] = Ad x[k] + Bd u[k].

        Ad = [[1, tau (1 - e^{-ts/tau})], [0, e^{-ts/tau}]], Bd = [K (ts - tau (1 - e^{-ts/tau})), K (1 - e^{-ts/tau})].

        Parameters
        ----------
        theta0 : float
            Angle at the start of the hold in rad.
        omega0 : float
            Angular velocity at the start of the hold in rad/s.
        u : float
            Held input in V.

        Returns
        -------
        theta : float
            Angle at the end of the hold in rad.
        omega : float
            Angular velocity at the end of the hold in rad/s.
        """
        return theta0 + self._c_tw * omega0 + self._c_tu * u, self._a * omega0 + self._c_wu * u

    def theta_extremes(self, theta0: float, omega0: float, u: float) -> tuple[float, float]:
        """Exact smallest and largest angle over the hold, s in [0, ts].

        The endpoints, plus the one interior extremum when omega changes sign inside the hold (one log1p then;
        no transcendental call otherwise).

        Parameters
        ----------
        theta0 : float
            Angle at the start of the hold in rad.
        omega0 : float
            Angular velocity at the start of the hold in rad/s.
        u : float
            Held input in V.

        Returns
        -------
        theta_min : float
            Minimum of theta(s) over the hold in rad.
        theta_max : float
            Maximum of theta(s) over the hold in rad.
        """
        theta1 = theta0 + self._c_tw * omega0 + self._c_tu * u
        omega1 = self._a * omega0 + self._c_wu * u
        if theta1 > theta0:
            lo, hi = theta0, theta1
        else:
            lo, hi = theta1, theta0
        if (omega0 > 0.0 > omega1) or (omega0 < 0.0 < omega1):  # omega changes sign: an interior extremum
            extremum = theta0 + self.tau * omega0 * _peak_phi(-omega0 / (self.K * u))
            if omega0 > 0.0:  # rises, then falls: a maximum
                if extremum > hi:
                    hi = extremum
            elif extremum < lo:  # falls, then rises: a minimum
                lo = extremum
        return lo, hi

    def upper_input_bound(self, theta0: float, omega0: float, limit: float) -> float:
        """Supremum U of the held inputs that keep theta(s) <= limit for all s in [0, ts].

        The feasible inputs are the half-line u <= U (theta(s) is affine in u with a coefficient >= 0). U is the
        end-of-hold bound, or, when omega0 > 0 and the state is close enough to the limit that the peak of a braking
        input would come inside the hold, the (smaller) input whose interior peak just touches the limit.

        Parameters
        ----------
        theta0 : float
            Angle at the start of the hold in rad.
        omega0 : float
            Angular velocity at the start of the hold in rad/s.
        limit : float
            Upper angle limit in rad.

        Returns
        -------
        float
            U in V, finite when some input is feasible; -inf when none is (theta0 > limit, or theta0 == limit with
            omega0 > 0); +inf only for limit = +inf.
        """
        gap = limit - theta0
        if gap < 0.0 or (gap == 0.0 and omega0 > 0.0):
            return -math.inf
        u_end = (gap - self._c_tw * omega0) / self._c_tu
        if omega0 <= 0.0:  # no interior maximum: theta0 and theta(ts) are the only candidates
            return u_end
        tw = self.tau * omega0
        if gap >= tw * self._phi_x:  # rho >= phi(X): a peak inside the hold cannot reach the limit
            return u_end
        sigma = _solve_phi(gap / tw, self._x)
        if sigma < _BIG:
            u_peak = -omega0 / (self.K * math.expm1(sigma))
        else:
            u_peak = -omega0 * math.exp(-sigma) / self.K
        return u_peak if u_peak < u_end else u_end

    def lower_input_bound(self, theta0: float, omega0: float, limit: float) -> float:
        """Infimum L of the held inputs that keep theta(s) >= -limit for all s in [0, ts].

        By symmetry L = -upper_input_bound(-theta0, -omega0, limit); the feasible inputs are u >= L.

        Parameters
        ----------
        theta0 : float
            Angle at the start of the hold in rad.
        omega0 : float
            Angular velocity at the start of the hold in rad/s.
        limit : float
            Magnitude of the lower angle limit in rad (the bound is theta >= -limit).

        Returns
        -------
        float
            L in V; +inf when no input is feasible (theta0 < -limit, or theta0 == -limit with omega0 < 0).
        """
        return -self.upper_input_bound(-theta0, -omega0, limit)
