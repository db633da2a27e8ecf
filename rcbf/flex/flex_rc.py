"""``rc-flex``: the PD with deflection feedback and a plug-in RC designed on the two-mass servo, on an observer.

u = C(z)[e + u_rc] + k_phi phi_hat + k_dphi phi_hat' + u_ff; phi_hat from :class:`~rcbf.flex.observer.TwoMassObserver`
(the load encoder and the applied voltage). The RC is eq. 14 with L = 1/Ps of that loop (:mod:`.flex_design`):
a two-sided FIR whose look-ahead comes out of the N-sample memory, so

    w[k] = sum_j q_j w[k - N - j] + sum_s g_s e_l[k - N - s],   g = Q * L (lags -(m + nq) .. m + nq),

causal while N > m + nq. e_l is the error once learning has started (``learn_start_s``), zero before: the
start-up transient is not periodic and would only be relearned. Q is the smallest power of the paper's Q whose
norm ||Q (1 - L Ps~)|| is below 1 over the declared mismatch (stiffness factors, damping factors).

u_ff = (J_total r'' + B r')/Am is the voltage that moves the rigid servo along the reference (backward differences
of the references seen, so causal). It is outside the loop (r' -> y, and so Ps and L, are unchanged) and removes
most of the PD's velocity error before the RC has learned anything: the first period's error, which the RMS-ESS
window takes in when the error settles at once, fell from about 2.7 deg to 0.6 deg (measured, 5 N m/rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcbf.core.config import ConfigError
from rcbf.core.context import Context
from rcbf.core.protocols import FilterResult, Observation
from rcbf.flex.flex_design import (
    LoopGains,
    closed_loop,
    frequency_response,
    inverse_fir,
    norm_grid,
    q_power,
    rc_norm,
    spectral_radius,
)
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import TwoMassParams, srv02_two_mass

DESIGN_STIFFNESS_NM_PER_RAD = 5.0  # the design point (disc resonance near 51 Hz), when a run declares none
# Observer robustness: noise of phi' per step (rad/s) standing for the stiffness error (a stated choice). Measured
# on the 10-state loop (plant at k, observer at 5 N m/rad): with it, stable from 3 to 1e4 N m/rad (unstable at 1
# and 2); without it the loop was unstable at 6 and 7 N m/rad.
MESH_NOISE_RAD_S = 0.1
# The declared mismatch the Q is chosen for: stiffness x 0.8 .. 1.2 (the issue's +-20 %), mesh damping x 0.5 .. 1.
STIFFNESS_FACTORS = (0.8, 0.9, 1.0, 1.1, 1.2)
DAMPING_FACTORS = (0.5, 1.0)
# Q^n = cos(w/2)^(2n): a softer mesh puts its mode lower, where the paper's Q passes more, and needs a higher power
# (measured: 3 at 5 N m/rad with the disc; the bar load, 4x the disc's inertia, and stiffness below 3 N m/rad need
# more). The look-ahead grows by n; its phase stays zero, its gain at the reference's harmonics near 1.
MAX_Q_POWER = 32
# Learning starts after the start-up transient (its first 0.2 s: the reference starts at -A with the servo at 0).
# Chosen by measurement (bench/flex_results.py, table "Learning start" in docs/compliant-gear.md: MuJoCo, 5 N m/rad,
# rc-flex-cbf, paper reference and disturbance, encoder, 20 s, starts 0 .. 1 s): from 0 the transient is learned and
# the error per period grows (0.14 deg in the third period, 0.45 in the last), though RMS-ESS is then the lowest
# (0.111 deg, because t_ss moves to 2 s); of the starts whose error converges, 0.2 s has the lowest RMS-ESS (0.160).
LEARN_START_S = 0.2


def declared_design_point(ctx: Context) -> tuple[float, str]:
    """(stiffness in N m/rad, load) a run declares through its effects ``gear_stiffness_Nm_per_rad`` and ``load``.

    A finite declared stiffness is the design's; none (or a rigid mesh, inf) gives DESIGN_STIFFNESS_NM_PER_RAD.
    The load is the declared one, the MJCF's disc for ``nominal`` or none declared.
    """
    effects = dict(ctx.effects)
    k = float(effects.get("gear_stiffness_Nm_per_rad", math.inf))
    load = str(effects.get("load", "nominal"))
    return (k if math.isfinite(k) else DESIGN_STIFFNESS_NM_PER_RAD), ("disc" if load == "nominal" else load)


@dataclass(frozen=True)
class FlexDesign:
    """The two-mass RC design: model, observer, gains, L taps, Q, and the norms it was chosen by."""

    params: TwoMassParams
    observer: TwoMassObserver
    gains: LoopGains
    l_taps: np.ndarray
    m: int
    q_taps: np.ndarray
    q_power: int
    norm_nominal: float
    norm_worst: float
    largest_pole: float


def design_flex(ctx: Context, stiffness: float = DESIGN_STIFFNESS_NM_PER_RAD, load: str = "disc",
                gains: LoopGains | None = None, mesh_noise_rad_s: float = MESH_NOISE_RAD_S,
                stiffness_factors: tuple[float, ...] = STIFFNESS_FACTORS,
                damping_factors: tuple[float, ...] = DAMPING_FACTORS) -> FlexDesign:
    """Observer, inner loop, L = 1/Ps (FIR) and Q for the two-mass servo at ``stiffness`` (module docstring)."""
    gains = gains or LoopGains(kp=ctx.gains.kp, kd=ctx.gains.kd)
    p = srv02_two_mass(stiffness, load, K=ctx.plant.K, tau=ctx.plant.tau)
    obs = TwoMassObserver(p, ctx.ts, mesh_noise_rad_s=mesh_noise_rad_s)
    A, B, C = closed_loop(p, obs, gains, ctx.ts)
    pole = spectral_radius(A)
    if pole >= 1:
        raise ConfigError(f"rc-flex: the inner loop is unstable at {stiffness:g} N m/rad (pole {pole:.4g})")
    n_period = round(ctx.period_s / ctx.ts)
    l_taps, m = inverse_fir(A, B, C, max_lag=n_period - MAX_Q_POWER - 1)
    w = norm_grid()
    plants = [p.with_stiffness(stiffness * fk, p.damping_ratio * fc)
              for fk in stiffness_factors for fc in damping_factors]
    responses = [frequency_response(*closed_loop(pt, obs, gains, ctx.ts), w) for pt in plants]
    nominal = frequency_response(A, B, C, w)
    for n in range(1, MAX_Q_POWER + 1):
        q = q_power(n)
        worst = max(rc_norm(l_taps, m, q, r, w) for r in responses)
        if worst < 1:
            break
    else:
        raise ConfigError(f"rc-flex: no Q^n (n <= {MAX_Q_POWER}) gives ||Q(1 - L Ps~)|| < 1 over the mismatch")
    nq = (len(q) - 1) // 2
    if n_period <= m + nq:
        raise ConfigError(f"rc-flex: N = {n_period} must exceed the FIR look-ahead plus Q order ({m} + {nq})")
    return FlexDesign(p, obs, gains, l_taps, m, q, n, rc_norm(l_taps, m, q, nominal, w), worst, pole)


class FlexRC:
    """The RC memory of the module docstring (two delay lines, each stored twice for contiguous windows)."""

    def __init__(self, design: FlexDesign, n_period: int, learn_start: int) -> None:
        self.N, self.learn_start = n_period, learn_start
        self.q = design.q_taps
        self.nq = (len(self.q) - 1) // 2
        self.g = np.convolve(self.q, design.l_taps)  # lags -(m + nq) .. m + nq
        self.ng = (len(self.g) - 1) // 2
        self.size = n_period + self.ng + 2
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self._e = np.zeros(2 * self.size)
        self._w = np.zeros(2 * self.size)

    def _window(self, buf: np.ndarray, newest: int, oldest: int) -> np.ndarray:
        """buf[newest], buf[newest - 1], ..., buf[oldest] (indices >= 0 < k)."""
        size = self.size
        lo = oldest % size
        return buf[lo: lo + newest - oldest + 1][::-1]

    def step(self, e: float) -> float:
        k, N, size = self.k, self.N, self.size
        e_l = e if k >= self.learn_start else 0.0
        self._e[k % size] = self._e[k % size + size] = e_l
        w = 0.0
        # sum_s g_s e[k - N - s], s = -ng..ng: indices k - N + ng (newest) down to k - N - ng.
        newest, oldest = k - N + self.ng, k - N - self.ng
        if newest >= 0:
            s0 = max(oldest, 0)
            w += float(self._window(self._e, newest, s0) @ self.g[: newest - s0 + 1])
        newest, oldest = k - N + self.nq, k - N - self.nq
        if newest >= 0:
            s0 = max(oldest, 0)
            w += float(self._window(self._w, newest, s0) @ self.q[: newest - s0 + 1])
        self._w[k % size] = self._w[k % size + size] = w
        self.k = k + 1
        return w


class FlexRCController:
    """PD + deflection feedback (observer) + the two-mass RC; records u_rc, phi_hat, dphi_hat."""

    signals: tuple[str, ...] = ("u_rc", "phi_hat", "dphi_hat", "u_ff")

    def __init__(self, ctx: Context, stiffness: float | None = None, load: str | None = None,
                 learn_start_s: float = LEARN_START_S, rc: bool = True, feedforward: bool = True,
                 stiffness_factors: tuple[float, ...] = STIFFNESS_FACTORS,
                 damping_factors: tuple[float, ...] = DAMPING_FACTORS) -> None:
        """``stiffness_factors``, ``damping_factors``: the mismatch the user declares (the real mesh's stiffness and
        damping ratio as factors on the design's); Q is chosen so that the RC's norm is below 1 over all of it."""
        if not (math.isfinite(learn_start_s) and learn_start_s >= 0):
            raise ConfigError(f"rc-flex learn start must be a finite number >= 0 s (got {learn_start_s!r})")
        for name, factors in (("stiffness_factors", stiffness_factors), ("damping_factors", damping_factors)):
            if not factors or not all(isinstance(f, (int, float)) and math.isfinite(f) and f > 0 for f in factors):
                raise ConfigError(f"rc-flex {name} must be finite numbers > 0 (got {factors!r})")
        declared_k, declared_load = declared_design_point(ctx)
        self.design = design_flex(ctx, declared_k if stiffness is None else stiffness,
                                  declared_load if load is None else load,
                                  stiffness_factors=tuple(stiffness_factors), damping_factors=tuple(damping_factors))
        self.ts = ctx.ts
        self._a = self.design.gains.kp + self.design.gains.kd / ctx.ts
        self._b = self.design.gains.kd / ctx.ts
        self.observer = TwoMassObserver(self.design.params, ctx.ts, mesh_noise_rad_s=MESH_NOISE_RAD_S)
        self.rc = FlexRC(self.design, round(ctx.period_s / ctx.ts), round(learn_start_s / ctx.ts)) if rc else None
        self.feedforward = feedforward
        self.reset()

    @classmethod
    def from_context(cls, ctx: Context) -> FlexRCController:
        return cls(ctx)

    def reset(self) -> None:
        self.observer.reset()
        if self.rc is not None:
            self.rc.reset()
        self._x_prev = 0.0
        self._u_prev: float | None = None
        self.u_rc = self.phi_hat = self.dphi_hat = self.u_ff = 0.0
        self._r_prev: float | None = None
        self._v_prev: float | None = None

    def step(self, obs: Observation) -> float:
        z = self.observer.update(obs.y, self._u_prev)
        self.phi_hat, self.dphi_hat = float(z[2]), float(z[3])
        self.u_rc = self.rc.step(obs.e) if self.rc is not None else 0.0
        x = obs.e + self.u_rc
        g = self.design.gains
        u = self._a * x - self._b * self._x_prev + g.k_phi * self.phi_hat + g.k_dphi * self.dphi_hat
        if self.feedforward:
            self.u_ff = self._reference_feedforward(obs.r)
            u += self.u_ff
        self._x_prev = x
        self._u_prev = u
        return u

    def _reference_feedforward(self, r: float) -> float:
        """(J_total r'' + B r')/Am: the voltage that moves the rigid servo along r, from backward differences of
        the references seen (none before the second sample, no acceleration before the third)."""
        p, ts = self.design.params, self.ts
        v = acc = 0.0
        if self._r_prev is not None:
            v = (r - self._r_prev) / ts
            if self._v_prev is not None:
                acc = (v - self._v_prev) / ts
                v += 0.5 * ts * acc  # the backward difference is r' half a step back
            self._v_prev = (r - self._r_prev) / ts
        self._r_prev = r
        return (p.J_total * acc + p.B * v) / p.Am

    def after_filter(self, result: FilterResult) -> None:
        """The observer is driven by the voltage applied, not the nominal one."""
        self._u_prev = result.u


__all__ = ["FlexDesign", "FlexRC", "FlexRCController", "declared_design_point", "design_flex"]
