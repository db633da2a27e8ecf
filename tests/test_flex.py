"""Observer, inner loop, RC norm and load-angle CBF designed on the two-mass servo (compliant gear)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import rcbf
from rcbf.backends.mujoco import srv02
from rcbf.core.config import PAPER_TS, CBFParams, ConfigError
from rcbf.core.context import Context
from rcbf.core.protocols import STATUS_SOLVED, Observation
from rcbf.core.references import paper_disturbance
from rcbf.flex.flex_cbf import FlexCBFFilter
from rcbf.flex.flex_design import LoopGains, closed_loop, frequency_response, norm_grid, rc_norm, spectral_radius
from rcbf.flex.flex_rc import DESIGN_STIFFNESS_NM_PER_RAD, MESH_NOISE_RAD_S, FlexRCController, design_flex
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import continuous_two_mass, discretize, srv02_two_mass, two_mass_zoh


def test_observer_error_within_its_worst_case_bound() -> None:
    # The 4-state model driven by a rich voltage plus the paper's disturbance, the encoder's rounding as the only
    # measurement error: the filtered estimate's error stays inside the l1 bound, row by row.
    p = srv02_two_mass(5.0)
    obs = TwoMassObserver(p, mesh_noise_rad_s=MESH_NOISE_RAD_S)
    Ad, Bd = two_mass_zoh(p, PAPER_TS)
    q = 2 * math.pi / 4096
    rng = np.random.default_rng(3)
    x, u_prev, worst = np.zeros(4), None, np.zeros(4)
    for k in range(3000):
        y = math.floor(x[0] / q + 0.5) * q
        z = obs.update(y, u_prev)
        worst = np.maximum(worst, np.abs(z[:4] - x))
        u = float(3 * np.sin(0.02 * k) + rng.uniform(-1, 1))
        d = float(paper_disturbance(np.array([k * PAPER_TS]))[0])
        x = Ad @ x + Bd[:, 0] * (u + d)
        u_prev = u
    for i in range(4):
        bound = obs.error_bound(np.eye(4)[i])
        assert worst[i] <= bound
        assert bound < 1e3 * worst[i]  # the bound is not vacuous (within three decades of what is seen)
    assert obs.error_bound(np.eye(4)[0]) < 0.006  # fits inside theta_max - A = 1.14 - 1.134 rad


def test_inner_loop_stable_from_design_to_rigid() -> None:
    # Designed at 5 N m/rad (observer too), the 10-state loop (plant at k, observer at 5) is stable for
    # k in 3 .. 1e4 N m/rad; the paper's PD alone loses stability below about 4.5 (the independent model).
    obs = TwoMassObserver(srv02_two_mass(5.0), mesh_noise_rad_s=MESH_NOISE_RAD_S)
    for k in (3.0, 4.0, 5.0, 6.0, 7.0, 10.0, 20.0, 100.0, 1e3, 1e4):
        assert spectral_radius(closed_loop(srv02_two_mass(k), obs, LoopGains())[0]) < 1, k
    pd_only = LoopGains(k_phi=0.0, k_dphi=0.0)
    assert spectral_radius(closed_loop(srv02_two_mass(4.0), obs, pd_only)[0]) > 1
    assert spectral_radius(closed_loop(srv02_two_mass(5.0), obs, pd_only)[0]) < 1


@pytest.mark.parametrize("k", [1.0, 2.0, 4.0])
def test_damping_inner_loop_below_pd_limit(k: float) -> None:
    # Below 4.5 N m/rad the PD alone is unstable; the deflection feedback on an observer designed at k is not.
    obs = TwoMassObserver(srv02_two_mass(k), mesh_noise_rad_s=MESH_NOISE_RAD_S)
    assert spectral_radius(closed_loop(srv02_two_mass(k), obs, LoopGains(k_phi=0.0, k_dphi=0.0))[0]) > 1
    assert spectral_radius(closed_loop(srv02_two_mass(k), obs, LoopGains())[0]) < 1


def test_rc_norm_nominal_zero_and_declared_mismatch_below_one() -> None:
    design = design_flex(Context())
    assert design.norm_nominal < 1e-8  # L is the inverse of this Ps (FIR cut at 1e-12 of its largest tap)
    assert design.norm_worst < 1
    assert design.m + (len(design.q_taps) - 1) // 2 < 400  # look-ahead inside the N-sample memory
    # Independent check: 1 - L Ps on a grid offset from the design's (a resonance between its points would show).
    A, B, C = closed_loop(design.params, design.observer, design.gains)
    w = norm_grid(10007)
    assert rc_norm(design.l_taps, design.m, design.q_taps, frequency_response(A, B, C, w), w) < 1e-8


def _ctx(k: float | None = None, load: str | None = None) -> Context:
    effects = ([("gear_stiffness_Nm_per_rad", k)] if k is not None else []) + ([("load", load)] if load else [])
    return Context(effects=tuple(effects))


def test_reference_feedforward_is_the_rigid_inverse() -> None:
    # For r = a t^2 / 2 the voltage that moves K/(s(tau s + 1)) along r is (tau r'' + r')/K = a (tau + t)/K; the
    # backward differences are exact on a parabola once two earlier samples are seen.
    ctrl = FlexRCController(Context(), rc=False)
    K, tau, a = Context().plant.K, Context().plant.tau, 0.7
    out = [ctrl._reference_feedforward(a * (k * PAPER_TS) ** 2 / 2) for k in range(6)]
    assert out[0] == 0.0  # nothing is known of r' at the first sample
    for k in range(2, 6):
        assert out[k] == pytest.approx(a * (tau + k * PAPER_TS) / K, rel=1e-9)


@pytest.mark.parametrize("k,load", [(2.0, "bar"), (4.0, "nominal"), (10.0, "disc"), (None, None), (math.inf, None)])
def test_design_at_the_declared_stiffness_and_load(k: float | None, load: str | None) -> None:
    ctrl = FlexRCController(_ctx(k, load))
    filt = FlexCBFFilter.from_context(_ctx(k, load), hold=False)
    expect_k = k if k is not None and math.isfinite(k) else DESIGN_STIFFNESS_NM_PER_RAD
    expect_j = srv02.load_inertia("bar" if load == "bar" else "disc")
    for p in (ctrl.design.params, filt.params):
        assert p.k == expect_k
        assert p.J_load == pytest.approx(expect_j, rel=1e-15)


@pytest.mark.parametrize("k", [2.0, 4.0])
def test_design_point_below_the_pd_limit(k: float) -> None:
    # Below 4.5 N m/rad the PD alone is unstable (test above); with the deflection loop there is an RC design whose
    # norm is below 1 over the declared +-20 % stiffness and x0.5 damping, its look-ahead inside the memory.
    design = design_flex(Context(), k)
    assert design.largest_pole < 1
    assert design.norm_worst < 1
    assert design.m + (len(design.q_taps) - 1) // 2 < 400


def test_hold_rows_are_the_exact_hold() -> None:
    # Row i of the hold is theta_L at s_i of the exact ZOH of the 4-state model plus the held disturbance, computed
    # here independently with discretize() at that hold length.
    filt = FlexCBFFilter.from_context(_ctx(5.0))
    hold, p = filt.hold, filt.params
    A, B = continuous_two_mass(p)
    z, u = np.array([0.3, -2.0, 4e-3, 0.5, 0.2]), 3.0
    for i in (0, 9, 49, 99):
        Ad, Bd = discretize(A, B, float(hold.times[i]))
        exact = (Ad @ z[:4] + Bd[:, 0] * (u + z[4]))[0]
        assert hold.rows[i] @ z + hold.gamma[i] * u == pytest.approx(exact, abs=1e-12)


def _stress(k: float, load: str, hold: bool, seed: int, n_steps: int = 800, n_sub: int = 173,
            mode_swing: bool = True) -> tuple[float, int, float]:
    """The design model at k (exact, n_sub instants per hold, none on the filter's grid), encoder rounding, a
    disturbance random walk at the observer's largest rate, and an aggressive nominal input pushed beyond the
    limits. Returns (largest excess of |theta_L| over theta_max - margin on the holds the filter reports solved,
    number of such holds, the largest observer bound of the hold rows)."""
    rng = np.random.default_rng(seed)
    p = srv02_two_mass(k, load)
    filt = FlexCBFFilter(p, CBFParams(), PAPER_TS, hold=hold, mode_swing=mode_swing)
    A, B = continuous_two_mass(p)
    sub = [discretize(A, B, PAPER_TS * (j + 0.5) / n_sub) for j in range(n_sub)] + [discretize(A, B, PAPER_TS)]
    q = 2 * math.pi / 4096
    w_max = filt.observer.w_max
    x, d, target, worst, n_solved = np.zeros(4), 0.0, 1.5, -math.inf, 0
    gain, noise = rng.uniform(20, 100), rng.uniform(0, 20)
    for k_step in range(n_steps):
        if k_step % 200 == 0:
            target = -target
        y = math.floor(x[0] / q + 0.5) * q
        res = filt.filter(gain * (target - y) + noise * rng.uniform(-1, 1),
                          Observation(k_step, k_step * PAPER_TS, target, y, 0.0, target - y))
        states = np.array([Ad @ x + Bd[:, 0] * (res.u + d) for Ad, Bd in sub])
        if res.status == STATUS_SOLVED:
            n_solved += 1
            worst = max(worst, float(np.abs(states[:, 0]).max()) - filt.hold_limit_rad)
        x = states[-1]
        d += w_max * rng.uniform(-1, 1)
    return worst, n_solved, float(filt.hold.beta.max()) if hold else math.nan


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hold_rows_guarantee_on_every_solved_step(seed: int) -> None:
    # The guarantee of flex-cbf's docstring, tried with a random stiffness and load: every hold the filter reports
    # solved stays inside at every instant. Not vacuous: the nominal input presses the limits, so the holds come
    # within twice the rows' largest observer bound (their tightening, plus the step rows' own) of the limit.
    rng = np.random.default_rng(100 + seed)
    k, load = float(np.exp(rng.uniform(math.log(2.0), math.log(50.0)))), ("disc", "bar")[seed % 2]
    worst, n_solved, beta_max = _stress(k, load, True, seed)
    assert n_solved == 800  # measured, not guaranteed: the step rows with the mode's swing kept every step solvable
    assert worst <= 1e-10  # HOLD_VERIFY_TOL_RAD: the filter's own check of its answer
    assert worst > -2 * beta_max


def test_mode_swing_keeps_the_hold_rows_feasible() -> None:
    # A soft mesh (3.35 N m/rad) and the same pressing nominal: with the step rows on theta_L alone some steps have
    # no input that meets the hold rows; with the mode's swing as margin every step is solved.
    _, solved_without, _ = _stress(3.35, "disc", True, 2, mode_swing=False)
    _, solved_with, _ = _stress(3.35, "disc", True, 2)
    assert solved_without < 800
    assert solved_with == 800


def _rms_ess(controller: str, **effects: object) -> dict:
    tr = rcbf.simulate(controller=controller, backend="mujoco", disturbance="paper", duration_s=20.0,
                       effects=dict(effects))
    return rcbf.compute_metrics(tr)


@pytest.mark.slow
def test_rc_flex_cbf_within_twice_the_rigid_servo_on_mujoco() -> None:
    # The target: RMS-ESS within 2x of the rigid servo's RC-CBF (same reference, disturbance, 20 s; rigid
    # with an ideal sensor, as the issue measured it), with zero continuous violation, from the observer only.
    rigid = _rms_ess("rc-cbf")["rms_ess_deg"]
    for k, load in ((5.0, "disc"), (10.0, "disc"), (5.0, "bar"), (10.0, "bar")):
        m = _rms_ess("rc-flex-cbf", gear_stiffness_Nm_per_rad=k, encoder_cpr=4096, load=load)
        assert m["max_violation_rad"] == 0.0, (k, load)
        assert m["qp_infeasible"] == 0 and m["qp_fallback"] == 0
        assert m["rms_ess_deg"] <= 2 * rigid, (k, load, m["rms_ess_deg"], rigid)


@pytest.mark.slow
@pytest.mark.parametrize("k", [2.0, 4.0])
def test_rc_flex_cbf_below_the_pd_limit_on_mujoco(k: float) -> None:
    m = _rms_ess("rc-flex-cbf", gear_stiffness_Nm_per_rad=k, encoder_cpr=4096)
    assert m["max_violation_rad"] == 0.0
    assert not m["diverged"]
    assert m["rms_ess_deg"] <= 2 * _rms_ess("rc-cbf")["rms_ess_deg"]


def test_rc_flex_chooses_q_for_the_mismatch_the_user_declares():
    # A wider declared stiffness mismatch (x 0.6 .. 1.6) needs at least the Q power of the default (x 0.8 .. 1.2),
    # and the design's worst norm is below 1 over exactly the declared set: recomputed here over that set.
    from rcbf.core.context import Context
    from rcbf.flex.flex_design import closed_loop, frequency_response, norm_grid, rc_norm
    from rcbf.flex.flex_rc import FlexRCController

    ctx = Context(effects=(("gear_stiffness_Nm_per_rad", 5.0),))
    default = FlexRCController(ctx).design
    wide = FlexRCController(ctx, stiffness_factors=(0.6, 1.0, 1.6), damping_factors=(0.5, 1.0)).design
    assert wide.q_power >= default.q_power
    w = norm_grid()
    norms = [rc_norm(wide.l_taps, wide.m, wide.q_taps,
                     frequency_response(*closed_loop(wide.params.with_stiffness(5.0 * fk, wide.params.damping_ratio
                                                                                * fc), wide.observer, wide.gains,
                                                     ctx.ts), w), w)
             for fk in (0.6, 1.0, 1.6) for fc in (0.5, 1.0)]
    assert max(norms) == pytest.approx(wide.norm_worst, rel=1e-12) and wide.norm_worst < 1
    with pytest.raises(ConfigError, match="rc-flex stiffness_factors must be finite numbers > 0"):
        FlexRCController(ctx, stiffness_factors=(0.0, 1.0))
