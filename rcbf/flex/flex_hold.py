"""The load angle over one zero-order hold of the two-mass servo: grid rows affine in the held input, tightened by the
observer's error bound on each row and by a bound on the angle between grid instants (pure design, no memory).

With the observer's state z = [theta_L, omega_L, phi, phi', d] (:mod:`rcbf.flex.observer`) and the voltage u held
over [0, Ts] (the disturbance d held too, as the loop applies it), z(s) = Phi(s) z0 + Gamma(s) u exactly for the
design model, so at the grid instants s_i = i Ts / n (i = 1..n)

    theta_L(s_i) = r_i . z0 + gamma_i u,    gamma_i = e_1 . Gamma(s_i) > 0 (checked: the load's step response rises),

and with the true z0 = z_hat + eps, |r_i . eps| <= beta_i (the observer's worst-case bound of that row). Between two
grid instants the angle exceeds the chord by at most (delta^2 / 8) sup |theta_L''| (delta = Ts/n), and

    |theta_L''(s)| = |a(s) . z0 + a_u(s) u| <= sum_j A_j (|z_hat_j| + b_j) + G |u|,

with A_j = sup_s |a(s)_j|, G = sup_s |a_u(s)| over the hold (a the load-acceleration row of the model), b_j the
observer's bound on component j. The sups are taken on a fine grid of N_FINE instants and inflated by FINE_INFLATE
(the functions are sums of exponentials and of the mesh mode, whose period is >= 175 times the fine spacing up to
1e4 N m/rad with the disc).
So theta_L(s) <= limit for every s in [0, Ts] when every grid row holds with beta_i + eps_between subtracted,
and theta_L(0) <= limit.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from rcbf.core.config import ConfigError
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import TwoMassParams, continuous_two_mass

# Grid of the hold rows: 100 instants per 5 ms hold, 0.05 ms apart; the angle between them is covered by
# eps_between. Measured at 2 N m/rad (MuJoCo, 20 s, before the step rows had the swing term): with 50 instants
# eps_between (4x larger) divided by the tiny input gain of the early instants braked the load hard enough to
# excite the mode (violation 5.5e-3 rad); with 100, no violation and no infeasible step.
N_HOLD_GRID = 100
# Fine grid for the sups A_j, G: 2000 instants per hold, 2.5 us apart. The functions are sums of decaying
# exponentials and of the mesh mode, whose period is 20 ms at 5 N m/rad with the disc and 0.44 ms at 1e4; a sinusoid
# sampled at spacing h misses its peak by at most 1 - cos(pi h / T) of it: < 2e-4 at 1e4 N m/rad, so the 1 %
# inflation covers the grid with room.
N_FINE = 2000
FINE_INFLATE = 1.01


def _hold_maps(p: TwoMassParams, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Phi(s) (n, 5, 5) and Gamma(s) (n, 5) of z' = Az z + Bz u, z = [x, d], at the given instants (exact)."""
    A, B = continuous_two_mass(p)
    M = np.zeros((6, 6))
    M[:4, :4], M[:4, 4], M[:4, 5] = A, B[:, 0], B[:, 0]
    maps = np.array([expm(M * s) for s in times])
    return maps[:, :5, :5], maps[:, :5, 5]


class TwoMassHold:
    """The hold rows of the module docstring for one design model, observer and hold length.

    Parameters
    ----------
    p : the two-mass design model.
    observer : the observer whose estimate the rows are evaluated at (its error bounds tighten them).
    ts : hold length, s.
    n_grid : grid instants per hold.
    """

    def __init__(self, p: TwoMassParams, observer: TwoMassObserver, ts: float, n_grid: int = N_HOLD_GRID) -> None:
        if not (isinstance(n_grid, int) and n_grid >= 1):
            raise ConfigError(f"hold grid must be a whole number >= 1 (got {n_grid!r})")
        self.ts, self.n_grid = ts, n_grid
        self.times = ts * np.arange(1, n_grid + 1) / n_grid
        Phi, Gam = _hold_maps(p, self.times)
        self.rows = Phi[:, 0, :].copy()  # (n, 5): theta_L(s_i) = rows_i . z0 + gamma_i u
        self.gamma = Gam[:, 0].copy()
        if not np.all(self.gamma > 0):
            raise ConfigError("flex-cbf: the load's step response is not positive over the hold; no one-sided rows")
        self.beta = observer.error_bounds(self.rows)
        self.beta0 = observer.error_bound(np.eye(5)[0])  # theta_L at s = 0
        self.b_state = observer.state_bounds()
        A, _ = continuous_two_mass(p)
        fine = ts * np.arange(0, N_FINE + 1) / N_FINE
        Phi_f, Gam_f = _hold_maps(p, fine)
        acc = np.concatenate([A[1], [0.0]])  # omega_L' = A[1] . x (the voltage enters through the mesh only)
        self.A_sup = FINE_INFLATE * np.abs(np.einsum("j,njk->nk", acc, Phi_f)).max(axis=0)
        self.G_sup = FINE_INFLATE * float(np.abs(Gam_f @ acc).max())
        self.chord = (ts / n_grid) ** 2 / 8

    def between_bound(self, z: np.ndarray, u_abs_max: float) -> float:
        """eps_between: how far theta_L can exceed the chord of two grid instants, for |u| <= u_abs_max (rad)."""
        return self.chord * (float(self.A_sup @ (np.abs(z) + self.b_state)) + self.G_sup * u_abs_max)

    def input_bounds(self, z: np.ndarray, limit: float, eps: float) -> tuple[float, float, bool]:
        """(lo, hi, start_inside) for |theta_L(s)| <= limit on the grid, rows tightened by beta_i + eps.

        ``start_inside``: the true angle at s = 0 is within limit - eps whatever the estimate's error; when not, no
        input keeps the hold inside and the step is reported infeasible.
        """
        pred = self.rows @ z
        room = limit - self.beta - eps
        hi = float(np.min((room - pred) / self.gamma))
        lo = float(np.max((-room - pred) / self.gamma))
        start_inside = abs(float(z[0])) + self.beta0 <= limit - eps
        return lo, hi, start_inside

    def peak(self, z: np.ndarray, u: float) -> float:
        """Largest |theta_L| the rows allow over the hold for the input u: max_i |r_i z + gamma_i u| + beta_i,
        plus eps_between (rad); <= limit means the hold is inside."""
        pred = self.rows @ z + self.gamma * u
        grid = float(np.max(np.abs(pred) + self.beta))
        return max(grid, abs(float(z[0])) + self.beta0) + self.between_bound(z, abs(u))


__all__ = ["N_HOLD_GRID", "TwoMassHold"]
