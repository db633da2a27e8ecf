"""``flex-cbf``: the load-angle CBF on the two-mass servo, at the observer's estimate, with its error bound as margin.

theta_L has relative degree 3 (4 without mesh damping) from the voltage, and its second derivative is the spring
torque (k phi + c phi')/JL, which the voltage reaches only through the lightly damped mode: a barrier on theta_L
with the rigid servo's velocity term (the paper's) feeds the load's velocity back through the mode, which
diverged at 5 N m/rad. Here the velocity and acceleration of the barrier are those of the rigid coordinate
theta_c = theta_L - (J1/Jt) phi (:func:`~rcbf.flex.two_mass.rigid_coordinate`), for which the spring is
internal: Jt theta_c'' = Am (V + d) - B (omega_L - phi'), relative degree 2, the paper's exponential CBF:

    h = theta_max - margin - theta_L_hat,   h' ~ -theta_c',   h'' = -theta_c'',
    h'' + 2 lambda h' + lambda^2 h >= 0
    ->   V <= (Jt/Am)(lambda^2 h - 2 lambda theta_c') - d_hat + B (omega_L - phi')/Am

(and the mirror row for h = theta_L + theta_max - margin). margin = the observer's worst-case error bound on
theta_L (quantisation and disturbance rate) plus the CBF's own ``margin_rad``. Inputs bounded by u_min/u_max.
"""

from __future__ import annotations

import math

import numpy as np

from rcbf.core.cbf import ScalarQP, _result
from rcbf.core.config import CBFParams
from rcbf.core.context import Context
from rcbf.core.protocols import FilterResult, Observation
from rcbf.flex.flex_rc import MESH_NOISE_RAD_S, declared_design_point
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import TwoMassParams, rigid_coordinate, srv02_two_mass


class FlexCBFFilter:
    """The two-mass load-angle CBF (module docstring), with its own observer driven by the voltage it applies."""

    def __init__(self, p: TwoMassParams, cbf: CBFParams, ts: float) -> None:
        self.params, self.cbf = p, cbf
        self.observer = TwoMassObserver(p, ts, mesh_noise_rad_s=MESH_NOISE_RAD_S)
        self.estimate_bound_rad = self.observer.error_bound(np.array([1.0, 0.0, 0.0, 0.0]))
        self.limit_rad = cbf.theta_max_rad - cbf.margin_rad - self.estimate_bound_rad
        self._dc = np.roll(rigid_coordinate(p), 1)  # the same row on the rates: [0, 1, 0, -J1/Jt]
        self._qp = ScalarQP([1.0, -1.0], cbf.u_min_V, cbf.u_max_V)
        self.reset()

    @classmethod
    def from_context(cls, ctx: Context, stiffness: float | None = None, load: str | None = None) -> FlexCBFFilter:
        """Designed at the run's declared stiffness and load (:func:`~rcbf.flex.flex_rc.declared_design_point`)
        unless given."""
        declared_k, declared_load = declared_design_point(ctx)
        p = srv02_two_mass(declared_k if stiffness is None else stiffness, declared_load if load is None else load,
                           K=ctx.plant.K, tau=ctx.plant.tau)
        return cls(p, ctx.cbf, ctx.ts)

    def reset(self) -> None:
        self.observer.reset()
        self._u_prev: float | None = None

    def bounds(self, z: np.ndarray) -> tuple[float, float]:
        """[lo, hi] of the voltage at the estimate z = [theta_L, omega_L, phi, phi', d]."""
        p, lam = self.params, self.cbf.lambda_
        dc = float(self._dc @ z[:4])  # theta_c' = omega_L - (J1/Jt) phi'
        drag = p.B * (z[1] - z[3]) / p.Am - z[4]  # B theta_g'/Am - d_hat: the voltage that holds theta_c'' at 0
        gain = p.J_total / p.Am
        hi = gain * (lam**2 * (self.limit_rad - z[0]) - 2 * lam * dc) + drag
        lo = gain * (-(lam**2) * (self.limit_rad + z[0]) - 2 * lam * dc) + drag
        return lo, hi

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        z = self.observer.update(obs.y, self._u_prev)
        lo, hi = self.bounds(z)
        u, status, dt = self._qp.solve(u_nom, [lo, -hi], lo, hi)
        if not math.isfinite(u):
            u = 0.0
        self._u_prev = u
        return _result(u, u_nom, lo, hi, status, dt)


__all__ = ["FlexCBFFilter"]
