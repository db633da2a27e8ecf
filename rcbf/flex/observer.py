"""A steady-state Kalman filter of the two-mass servo from the load encoder, with a worst-case error bound.

The design model is the 4-state servo of :mod:`rcbf.flex.two_mass` plus an input disturbance d (volts,
added to the applied voltage, a random walk): z = [theta_L, omega_L, phi, phi', d],

    z[k+1] = F z[k] + G u[k] + E w[k],   y[k] = H z[k] + v[k],

with F = [[Ad, Bd], [0, 1]], G = [Bd; 0], E = e_5, H = e_1. The encoder of ``cpr`` counts rounds the angle to
the nearest count q = 2 pi / cpr, so |v| <= q/2 (variance q^2/12, the noise of the design); w = d[k+1] - d[k]
is bounded by the declared disturbance rate times Ts (variance that squared).

The filtered estimate (with the measurement of the same instant) has the error eps = z - z_hat with

    eps[k+1] = Phi eps[k] + (I - Kf H) E w[k] - Kf v[k+1],   Phi = (I - Kf H) F,

so for any row c, |c eps[k]| <= sum_j |c Phi^j (I - Kf H) E| w_max + sum_j |c Phi^j Kf| v_max (from a start
with a known state: the servo starts at rest at 0, d(0) = 0). :meth:`TwoMassObserver.error_bound` returns it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from rcbf.core.config import PAPER_TS, ConfigError
from rcbf.flex.two_mass import TwoMassParams, two_mass_zoh

DEFAULT_CPR = 4096  # SRV02 encoder, counts per revolution in quadrature (srv02.ENCODER_CPR)
# Peak rate of the paper's d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t): 0.25 pi + 0.25 (2 pi) V/s (both cosines are
# 1 at t = 0), the disturbance rate the observer is designed for unless told another.
PAPER_DISTURBANCE_RATE_V_S = 0.25 * math.pi + 0.25 * 2 * math.pi
# Terms of the l1 sums: Phi's spectral radius is well below 1 (checked), so 20000 terms leave a tail of
# rho^20000 of the sum, far below rounding.
N_BOUND_TERMS = 20000


class TwoMassObserver:
    """Kalman filter of [theta_L, omega_L, phi, phi', d] from the (quantised) load angle and the applied voltage.

    Use: ``reset()``, then each control step ``update(y, u_prev)`` (u_prev: the voltage applied over the hold that
    just ended; None at k = 0) returns the estimate at this instant; :attr:`z` holds it.

    Parameters
    ----------
    p : the two-mass design model.
    ts : control period, s.
    cpr : encoder counts per revolution (quantisation q = 2 pi / cpr, the measurement noise).
    disturbance_rate_V_s : the largest |d'| the design declares, V/s.
    """

    def __init__(self, p: TwoMassParams, ts: float = PAPER_TS, cpr: int = DEFAULT_CPR,
                 disturbance_rate_V_s: float = PAPER_DISTURBANCE_RATE_V_S,
                 mesh_noise_rad_s: float = 0.0) -> None:
        if not (isinstance(cpr, int) and cpr > 0):
            raise ConfigError(f"observer cpr must be a whole number > 0 (got {cpr!r})")
        if not (math.isfinite(disturbance_rate_V_s) and disturbance_rate_V_s > 0):
            raise ConfigError(f"observer disturbance rate must be a finite number > 0 V/s "
                              f"(got {disturbance_rate_V_s!r})")
        self.params, self.ts = p, ts
        Ad, Bd = two_mass_zoh(p, ts)
        F = np.zeros((5, 5))
        F[:4, :4], F[:4, 4], F[4, 4] = Ad, Bd[:, 0], 1.0
        self.F, self.G = F, np.concatenate([Bd[:, 0], [0.0]])
        self.H = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        self.v_max = math.pi / cpr  # q / 2
        self.w_max = disturbance_rate_V_s * ts
        R = np.array([[(2 * self.v_max) ** 2 / 12]])
        Qn = np.zeros((5, 5))
        Qn[4, 4] = self.w_max**2
        Qn[3, 3] = mesh_noise_rad_s**2  # model error on the mesh mode, as noise on phi' per step (robustness)
        P = solve_discrete_are(F.T, self.H[:, None], Qn, R)  # a priori covariance
        S = float(self.H @ P @ self.H) + R[0, 0]
        self.Kf = P @ self.H / S
        self.P_prior = P
        self.P_post = P - np.outer(self.Kf, self.H @ P)
        self._IKH = np.eye(5) - np.outer(self.Kf, self.H)
        self.Phi = self._IKH @ F
        rho = max(abs(np.linalg.eigvals(self.Phi)))
        if rho >= 1:
            raise ConfigError(f"observer is not stable (spectral radius {rho:.6g})")
        self.spectral_radius = float(rho)
        self._bound_cache: dict[tuple[float, ...], float] = {}
        self.reset()

    def reset(self) -> None:
        """Start from the servo at rest at 0, no disturbance (the known initial state)."""
        self.z = np.zeros(5)
        self._started = False

    def update(self, y: float, u_prev: float | None) -> np.ndarray:
        """Time update with the voltage held over the last hold (skipped at the first call), then the
        measurement update with ``y`` (rad). Returns the estimate z_hat (a view; copy to keep)."""
        z = self.z
        if self._started:
            z = self.F @ z + self.G * (0.0 if u_prev is None else u_prev)
        self._started = True
        z = z + self.Kf * (y - z[0])
        self.z = z
        return z

    def error_bound(self, row: np.ndarray) -> float:
        """Worst-case |row . (z - z_hat)| for |v| <= q/2 and |d[k+1] - d[k]| <= w_max (module docstring)."""
        row = np.asarray(row, dtype=float)
        if row.shape == (4,):
            row = np.concatenate([row, [0.0]])
        key = tuple(row)
        if key not in self._bound_cache:
            self._bound_cache[key] = float(self.error_bounds(row[None, :])[0])
        return self._bound_cache[key]

    def error_bounds(self, rows: np.ndarray) -> np.ndarray:
        """:meth:`error_bound` of every row of ``rows`` (shape (n, 5)) at once, shape (n,)."""
        rows = np.asarray(rows, dtype=float)
        gw, gv = self._IKH[:, 4].copy(), self.Kf.copy()
        total = np.zeros(rows.shape[0])
        scale = np.abs(rows).sum(axis=1)
        for j in range(N_BOUND_TERMS):
            total += np.abs(rows @ gw) * self.w_max + np.abs(rows @ gv) * self.v_max
            gw, gv = self.Phi @ gw, self.Phi @ gv
            # Stop once every later term is below rounding: |row . g_j| <= |row|_1 |g_j|_inf, and the tail of a
            # geometric series of ratio rho from term j is its first term over (1 - rho).
            if j % 100 == 99:
                tail = scale * (np.abs(gw).max() * self.w_max + np.abs(gv).max() * self.v_max)
                # (a heuristic for a non-normal Phi: measured bit-identical to all 20000 terms at 2, 5 and 50 N m/rad)
                if np.all(tail <= 1e-17 * (1 - self.spectral_radius) * np.maximum(total, 1e-300)):
                    break
        return total

    def state_bounds(self) -> np.ndarray:
        """Worst-case |z_i - z_hat_i| of each of the 5 components (shape (5,))."""
        return self.error_bounds(np.eye(5))

    def error_std(self, row: np.ndarray) -> float:
        """Steady-state standard deviation of row . (z - z_hat) from the a posteriori covariance."""
        row = np.asarray(row, dtype=float)
        if row.shape == (4,):
            row = np.concatenate([row, [0.0]])
        return float(math.sqrt(row @ self.P_post @ row))


__all__ = ["DEFAULT_CPR", "PAPER_DISTURBANCE_RATE_V_S", "TwoMassObserver"]
