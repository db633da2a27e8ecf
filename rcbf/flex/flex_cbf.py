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
These step rows are the rigid servo's exponential CBF at (theta, theta_c'), evaluated by the one barrier-row
evaluator (:meth:`rcbf.core.cbf.CBFFilter.bounds` on K/(s(tau s+1)), whose drag term is theta_c'/K), shifted by the
voltage B (theta_g' - theta_c')/Am - d_hat = -(JL/Jt) phi'/K - d_hat. With ``mode_swing`` (the default) theta is
theta_c +- (J1/Jt) sqrt(phi^2 + (phi'/omega_m)^2) for the upper and lower rows: theta_L = theta_c + (J1/Jt) phi, and
the square root is the amplitude of the mesh mode's free swing (omega_m its undamped frequency), so the barrier
keeps the load's swing about theta_c inside, which the rows on theta_L_hat alone did not (measured with a PD nominal
pressing past the limits, bench/flex_results.py: without the swing term steps with no input meeting the hold rows
occur; with it, none were seen).

Hold rows (:mod:`rcbf.flex.flex_hold`), as ``sampled-cbf`` has for the rigid servo: |theta_L(s)| <= theta_max -
margin_rad at 100 instants of the hold, each tightened by the observer's bound on that row, plus the bound between
grid instants. Guarantee (design model exact, d held over each hold with |d[k+1] - d[k]| <= the observer's w_max,
encoder error <= half a count, servo starting at rest at 0): at every step whose answer is STATUS_SOLVED, the true
|theta_L(t)| <= theta_max - margin_rad for every t of that hold. Feasibility of the next step is not proved (the
load has relative degree 3: no input acts on it within the first instants of a hold); a step without an input
that meets every row is reported STATUS_INFEASIBLE, one whose answer fails the check STATUS_FALLBACK.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from rcbf.core.cbf import CBFFilter, ScalarQP, _result
from rcbf.core.config import CBFParams, PlantParams
from rcbf.core.context import Context
from rcbf.core.plant import continuous_model
from rcbf.core.protocols import STATUS_FALLBACK, STATUS_INFEASIBLE, STATUS_SOLVED, FilterResult, Observation
from rcbf.core.sampled_cbf import HOLD_VERIFY_TOL_RAD
from rcbf.flex.flex_hold import N_HOLD_GRID, TwoMassHold
from rcbf.flex.flex_rc import MESH_NOISE_RAD_S, declared_design_point
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import TwoMassParams, rigid_coordinate, srv02_two_mass


class FlexCBFFilter:
    """The two-mass load-angle CBF (module docstring), with its own observer driven by the voltage it applies.

    Parameters
    ----------
    p : the two-mass design model.
    cbf : limits, poles, input bounds, margin.
    ts : control period (the hold), s.
    hold : whether to add the hold rows (the continuous-time guarantee); without them the angle is kept inside
        at the samples only by the exponential CBF.
    n_grid : grid instants per hold of the hold rows.
    mode_swing : whether the step rows take the mesh mode's swing as margin (module docstring).
    """

    def __init__(self, p: TwoMassParams, cbf: CBFParams, ts: float, hold: bool = True,
                 n_grid: int = N_HOLD_GRID, mode_swing: bool = True) -> None:
        self.params, self.cbf = p, cbf
        self.observer = TwoMassObserver(p, ts, mesh_noise_rad_s=MESH_NOISE_RAD_S)
        self.hold = TwoMassHold(p, self.observer, ts, n_grid) if hold else None
        # The step rows keep the estimate inside by the observer's bound on theta_L, or, with hold rows, by the
        # largest of the rows' bounds (the angle later in the hold is known less well): the exponential CBF then
        # keeps the state where the hold rows are met, instead of leaving them to brake the load at once.
        self.estimate_bound_rad = self.observer.error_bound(np.array([1.0, 0.0, 0.0, 0.0]))
        if self.hold is not None:
            self.estimate_bound_rad = max(self.estimate_bound_rad, float(self.hold.beta.max()))
        self.limit_rad = cbf.theta_max_rad - cbf.margin_rad - self.estimate_bound_rad
        self.hold_limit_rad = cbf.theta_max_rad - cbf.margin_rad
        rigid = PlantParams(K=p.Am / p.B, tau=p.J_total / p.B)
        step_cbf = replace(cbf, margin_rad=cbf.margin_rad + self.estimate_bound_rad,
                           omega_max_rad_s=math.inf, u_min_V=-math.inf, u_max_V=math.inf)
        self._step = CBFFilter(continuous_model(rigid), step_cbf)
        self._dc = np.roll(rigid_coordinate(p), 1)  # the same row on the rates: [0, 1, 0, -J1/Jt]
        self._shift_phi = -(p.J_load / p.J_total) / rigid.K  # V per rad/s of phi'
        self.mode_swing = mode_swing
        self._omega_mode = 2 * math.pi * p.resonance_hz
        self._swing_gain = p.J_gear / p.J_total
        self._qp = ScalarQP([1.0, -1.0], cbf.u_min_V, cbf.u_max_V)
        self.reset()

    @classmethod
    def from_context(cls, ctx: Context, stiffness: float | None = None, load: str | None = None,
                     hold: bool = True) -> FlexCBFFilter:
        """Designed at the run's declared stiffness and load (:func:`~rcbf.flex.flex_rc.declared_design_point`)
        unless given."""
        declared_k, declared_load = declared_design_point(ctx)
        p = srv02_two_mass(declared_k if stiffness is None else stiffness, declared_load if load is None else load,
                           K=ctx.plant.K, tau=ctx.plant.tau)
        return cls(p, ctx.cbf, ctx.ts, hold=hold)

    def reset(self) -> None:
        self.observer.reset()
        self._u_prev: float | None = None

    def bounds(self, z: np.ndarray) -> tuple[float, float]:
        """[lo, hi] of the voltage the exponential CBF (step rows) admits at the estimate z."""
        dc = float(self._dc @ z[:4])
        if self.mode_swing:
            # theta_L = theta_c + (J1/Jt) phi: the barrier on theta_c with the mode's free swing amplitude as margin
            theta_c = float(z[0]) - self._swing_gain * float(z[2])
            swing = self._swing_gain * math.hypot(float(z[2]), float(z[3]) / self._omega_mode)
            lo = self._step.bounds(theta_c - swing, dc)[0]
            hi = self._step.bounds(theta_c + swing, dc)[1]
        else:
            lo, hi = self._step.bounds(float(z[0]), dc)
        shift = self._shift_phi * float(z[3]) - float(z[4])
        return lo + shift, hi + shift

    def filter(self, u_nom: float, obs: Observation) -> FilterResult:
        z = self.observer.update(obs.y, self._u_prev)
        lo, hi = self.bounds(z)
        inside = True
        hold = self.hold
        if hold is not None:
            # Two passes: the rows without the between-grid term bound |u| (the answer lies in a tighter interval
            # or is u_nom), which then bounds the between-grid term.
            h_lo, h_hi, _ = hold.input_bounds(z, self.hold_limit_rad, 0.0)
            u_abs = max(abs(u_nom), *(abs(b) for b in (lo, hi, h_lo, h_hi) if math.isfinite(b)))
            eps = hold.between_bound(z, u_abs)
            h_lo, h_hi, inside = hold.input_bounds(z, self.hold_limit_rad, eps)
            lo, hi = max(lo, h_lo), min(hi, h_hi)
        u, status, dt = self._qp.solve(u_nom, [lo, -hi], lo, hi)
        if not math.isfinite(u):
            u = 0.0
        if hold is not None and status == STATUS_SOLVED:
            if not inside:
                status = STATUS_INFEASIBLE
            elif hold.peak(z, u) > self.hold_limit_rad + HOLD_VERIFY_TOL_RAD:  # independent check of the answer
                status = STATUS_FALLBACK
        self._u_prev = u
        return _result(u, u_nom, lo, hi, status, dt)


__all__ = ["FlexCBFFilter"]
