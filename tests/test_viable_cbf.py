"""viable-cbf: the braking maths against an independent hold-by-hold simulation, recursive feasibility of the hard
rows (the theorem of docs/safety.md, checked state by state), and closed loops with adversarial nominal inputs.

Expected values come from rcbf.core.hold.HoldModel (the exact ZOH solution, itself tested against expm), from
bisection on dense evaluations, or from the loop's own continuous-time extremes; never from an earlier run.
Tolerances: 1e-9 rad on the linear plant (the filter's rows are exact to ~1e-12 rad; VERIFY_TOL_RAD is 1e-10).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from viable_helpers import ADVERSARIES, adversary, disturbance, make_filter, run_viable, safe_state

from rcbf.builder import simulate
from rcbf.core.config import CBFParams, ConfigError, PlantParams
from rcbf.core.hold import HoldModel
from rcbf.core.viability import Braking, EndState, viability_lower_bound, viability_upper_bound
from rcbf.core.viable_cbf import BRAKE_RESERVE, MeasurementBounds, ViableCBFFilter

P = PlantParams()
LINEAR_TOL_RAD = 1e-9


def _policy_travel(hold: HoldModel, a: float, omega: float) -> tuple[float, float, float]:
    """The stop policy simulated hold by hold: (peak angle over all holds, final angle, final omega) from (0, omega).

    Holds -a while one hold of -a would not stop the load by its end, then the one input that ends at rest.
    """
    theta, peak = 0.0, 0.0
    for _ in range(100000):
        # the input that brings omega to 0 exactly at the end of a hold: e^{-X} omega + K g u = 0
        u_stop = -hold._a * omega / hold._c_wu
        u = u_stop if u_stop >= -a else -a
        peak = max(peak, hold.theta_extremes(theta, omega, u)[1])
        theta, omega = hold.end_state(theta, omega, u)
        if u == u_stop:
            return peak, theta, omega
    raise AssertionError("the policy did not stop")


@settings(max_examples=200, deadline=None)
@given(omega=st.floats(1e-6, 300.0), a=st.floats(0.5, 30.0), ts=st.floats(0.001, 0.02))
@example(omega=3.4118079155076297, a=9.56, ts=0.005)  # at the first branch change
def test_travel_is_the_stop_policys_travel(omega, a, ts):
    hold = HoldModel(P.K, P.tau, ts)
    brake = Braking(P.K, P.tau, ts, a)
    peak, final, w_end = _policy_travel(hold, a, omega)
    assert abs(w_end) < 1e-9 * max(1.0, omega)
    B = brake.travel(omega)
    assert math.isclose(B, final, rel_tol=1e-9, abs_tol=1e-13)
    assert peak <= B + 1e-12  # the policy never goes past where it stops
    # continuous braking is a lower bound, and B is increasing with slope in [tau phi(X), tau)
    assert brake.stop_distance(omega) <= B + 1e-15
    _, slope = brake.travel_slope(omega)
    assert brake._c1 - 1e-15 <= slope < P.tau
    assert brake.travel(omega * (1 + 1e-6)) > B


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-1, 1), omega=st.floats(-50, 50), a=st.floats(0.5, 30.0), ts=st.floats(0.001, 0.02),
       extra=st.floats(0.0, 50.0))
def test_viability_function_does_not_grow_under_braking(theta, omega, a, ts, extra):
    # F = theta + B(omega) is not increased by one hold of any input <= -a (the lemma behind the proof).
    hold = HoldModel(P.K, P.tau, ts)
    brake = Braking(P.K, P.tau, ts, a)
    u = -a - extra
    t1, w1 = hold.end_state(theta, omega, u)
    F0, F1 = theta + brake.travel(omega), t1 + brake.travel(w1)
    assert F1 <= F0 + 1e-12 * max(1.0, abs(F0))
    assert hold.theta_extremes(theta, omega, u)[1] <= F0 + 1e-12


@settings(max_examples=150, deadline=None)
@given(theta=st.floats(-1.2, 1.2), omega=st.floats(-80, 80), a=st.floats(0.5, 30.0), ts=st.floats(0.001, 0.02),
       limit=st.floats(0.05, 1.2))
def test_viability_bound_is_the_root_checked_by_bisection(theta, omega, a, ts, limit):
    hold = HoldModel(P.K, P.tau, ts)
    brake = Braking(P.K, P.tau, ts, a)
    end = EndState(theta + hold._c_tw * omega, hold._c_tu, hold._a * omega, hold._c_wu)

    def F(v):
        return end.t0 + end.t1 * v + brake.travel(end.w0 + end.w1 * v)

    lo, hi = -30.0, 30.0
    V, found = viability_upper_bound(end, brake, limit, lo, hi)
    if F(hi) <= limit:
        assert V == hi and found
    elif F(lo) > limit:
        assert not found and V == lo
    else:
        assert found and F(V) <= limit  # sound
        a_, b_ = lo, hi  # independent bisection
        for _ in range(200):
            m = 0.5 * (a_ + b_)
            a_, b_ = (m, b_) if F(m) <= limit else (a_, m)
        assert abs(V - a_) <= 1e-9 * max(1.0, abs(a_))
    # the lower side mirrors it: -theta'(v) + B(-omega'(v)) <= limit for v >= the bound
    Vl, found_l = viability_lower_bound(end, brake, limit, lo, hi)
    if found_l:
        assert -(end.t0 + end.t1 * Vl) + brake.travel(-(end.w0 + end.w1 * Vl)) <= limit


# ---------------------------------------------------------------------------------------------- the theorem

@settings(max_examples=400, deadline=None)
@given(bound=st.floats(2.0, 24.0), asym=st.floats(0.5, 2.0), dfrac=st.floats(0.0, 0.5),
       ts=st.floats(0.001, 0.02), theta_max=st.floats(0.04, 1.5), lam=st.floats(1.0, 1e4),
       wf=st.floats(-1.0, 1.0), tf=st.floats(0.0, 1.0))
@example(bound=10.0, asym=1.0, dfrac=0.0, ts=0.005, theta_max=1.14, lam=900.0, wf=-0.6, tf=0.0)
def test_hard_rows_are_feasible_at_every_state_of_the_safe_set(bound, asym, dfrac, ts, theta_max, lam, wf, tf):
    # Recursive feasibility, one step: from every state in C the hard interval is non-empty (exact measurement).
    D = dfrac * min(bound, bound * asym)
    try:
        flt = ViableCBFFilter(P, ts, CBFParams(lambda_=lam, theta_max_rad=theta_max, u_min_V=-bound,
                                               u_max_V=bound * asym, disturbance_bound_V=D))
    except ConfigError:
        assume(False)  # the width condition refuses it (tested below)
    state = safe_state(flt, wf, tf)
    assume(state is not None)
    theta, omega = state
    h_lo, h_hi, lo, hi, ok = flt.bounds((theta, theta, omega, omega))
    assert ok and h_lo <= h_hi
    assert h_lo <= lo <= hi <= h_hi  # the soft rows stay inside the hard interval


def test_width_condition_refuses_a_set_too_narrow_for_the_disturbance():
    with pytest.raises(ConfigError, match="--theta-max .* too narrow"):
        make_filter(theta_max=0.01, ts=0.02, bound=24.0, D=12.0)
    make_filter(theta_max=0.01, ts=0.02, bound=24.0, D=0.0)  # without a disturbance there is no condition


@pytest.mark.parametrize(("kw", "message"), [
    (dict(bound=10.0, D=10.0), "--disturbance-bound must be below"),
    (dict(bound=10.0, D=12.0), "--disturbance-bound must be below"),
])
def test_bad_parameters_are_one_line_errors(kw, message):
    with pytest.raises(ConfigError, match=message):
        make_filter(**kw)
    with pytest.raises(ConfigError, match="u_min < 0 < u_max"):
        ViableCBFFilter(P, 0.005, CBFParams(u_min_V=1.0, u_max_V=5.0))
    with pytest.raises(ConfigError, match="theta_error_rad"):
        MeasurementBounds(theta_error_rad=-1.0)


def test_cli_bad_disturbance_bound_is_exit_2_one_line(capsys):
    from rcbf.cli.main import main

    code = main(["run", "--controller", "rc", "--filter", "viable-cbf", "--u-min", "-10", "--u-max", "10",
                 "--disturbance-bound", "10",
                 "--duration", "0.1", "--json"])
    err = capsys.readouterr().err
    assert code == 2 and "--disturbance-bound" in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


# ---------------------------------------------------------------------------------------------- closed loops

loops = dict(
    kind=st.sampled_from(ADVERSARIES),
    bound=st.floats(2.0, 24.0),
    dfrac=st.floats(0.0, 0.5),
    dkind=st.sampled_from(["uniform", "sign", "plus", "minus"]),
    ts=st.sampled_from([0.001, 0.002, 0.005, 0.01, 0.02]),
    lam=st.floats(0.0, 4.0).map(lambda e: 10.0**e),  # 1 .. 1e4
    wf=st.floats(-1.0, 1.0),
    tf=st.floats(0.0, 1.0),
)


def _closed_loop(kind, bound, dfrac, dkind, ts, lam, wf, tf, theta_max=1.14, n=200):
    D = dfrac * bound
    try:
        flt = make_filter(theta_max=theta_max, lam=lam, ts=ts, bound=bound, D=D)
    except ConfigError:
        return None
    state = safe_state(flt, wf, tf)
    if state is None:
        return None
    traj, m = run_viable(flt, adversary(kind, theta_max), *state, n, disturbance(dkind, D, n))
    return flt, traj, m


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(**loops)
@example(kind="random", bound=10.0, dfrac=0.0, dkind="plus", ts=0.005, lam=900.0, wf=0.0, tf=0.5)
@example(kind="nearest", bound=24.0, dfrac=0.5, dkind="plus", ts=0.02, lam=1e4, wf=1.0, tf=0.0)
@example(kind="far", bound=2.0, dfrac=0.5, dkind="sign", ts=0.001, lam=1.0, wf=-1.0, tf=1.0)
def test_adversaries_never_leave_the_safe_set_on_the_linear_plant(kind, bound, dfrac, dkind, ts, lam, wf, tf):
    out = _closed_loop(kind, bound, dfrac, dkind, ts, lam, wf, tf)
    assume(out is not None)
    flt, traj, m = out
    assert m["qp_infeasible"] == 0 and m["qp_fallback"] == 0
    assert m["max_violation_rad"] <= LINEAR_TOL_RAD
    assert traj.complete
    # the QP's answer is the closed-form clip of u_nom to the reported interval, and inside the amplifier
    assert np.allclose(traj.u, np.clip(traj.u_nom, traj.u_lower, traj.u_upper), rtol=0, atol=1e-9)
    assert np.all(traj.u >= -bound - 1e-9) and np.all(traj.u <= bound + 1e-9)


def test_the_adversary_does_leave_without_the_filter():
    # The check above can fail: the same adversary with the paper's filter under +-10 V leaves the safe set.
    from viable_helpers import StartedLinear

    from rcbf.core.cbf import CBFFilter
    from rcbf.core.loop import run
    from rcbf.core.metrics import compute_metrics
    from rcbf.core.plant import continuous_model

    cbf = CBFParams(lambda_=300.0, u_min_V=-10.0, u_max_V=10.0)
    traj = run(StartedLinear(P, 0.005, 0.0, 0.0), adversary("random", 1.14), CBFFilter(continuous_model(P), cbf),
               np.zeros(800), np.zeros(800), theta_max_rad=1.14, amplitude_rad=1.14)
    assert compute_metrics(traj)["max_violation_rad"] > 1e-3


# The issue's three commands: today's sampled-cbf goes infeasible and leaves; viable-cbf does neither.
ISSUE_CASES = [
    dict(controller="rc", reference="trapezoid", amplitude_rad=1.7, period_s=1.275, lambda_=960.0,
         theta_max_rad=0.048, duration_s=4.0),
    dict(controller="adv", lambda_=300.0, u_min_V=-10.0, u_max_V=10.0, duration_s=4.0),
    dict(controller="adv", lambda_=900.0, u_min_V=-10.0, u_max_V=10.0, duration_s=4.0),
]


@pytest.mark.parametrize("case", ISSUE_CASES, ids=["trapezoid-960", "adversary-300", "adversary-900"])
def test_the_issues_failing_commands(case):
    from viable_helpers import RandomSign

    from rcbf.core.metrics import compute_metrics

    kw = dict(case)
    if kw["controller"] == "adv":
        kw["controller"] = RandomSign(1e4, seed=0)
    old = compute_metrics(simulate(filter="sampled-cbf", **kw))
    assert old["qp_infeasible"] > 0 and old["max_violation_rad"] > 1e-2  # the regression is real
    new = compute_metrics(simulate(filter="viable-cbf", **kw))
    assert new["qp_infeasible"] == 0 and new["qp_fallback"] == 0
    assert new["max_violation_rad"] <= LINEAR_TOL_RAD


def test_without_bounds_or_disturbance_it_is_sampled_cbf_where_that_is_feasible():
    # With no amplifier bound (the stand-in 1e4 V makes the viability rows inactive) and the step rows feasible,
    # the two filters apply the same input (the paper's case: RC, lambda = 65).
    a = simulate(filter="sampled-cbf", duration_s=4.0)
    b = simulate(filter="viable-cbf", duration_s=4.0)
    assert np.allclose(a.u, b.u, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------------------------- measurement

REALISTIC = {"encoder_cpr": 4096, "velocity": "diff", "delay_samples": 1, "voltage_limit_V": 10.0}


def test_effects_reach_the_filter():
    from rcbf.builder import RunSpec, build

    run = build(RunSpec(filter="viable-cbf", effects=REALISTIC, cbf=CBFParams(disturbance_bound_V=0.44)))
    f = run.filter
    assert math.isclose(f.measurement.theta_error_rad, math.pi / 4096)  # half a count: 0.77 mrad
    assert f.measurement.velocity == "model" and f.delay == 1
    assert f.u_min == -10.0 and f.u_max == 10.0
    assert math.isclose(f.brake_upper.brake_V, (10.0 - 0.44) * (1 - BRAKE_RESERVE))


def test_realistic_loop_on_the_linear_plant_stays_inside():
    from rcbf.core.metrics import compute_metrics

    for controller in ("rc", "pd"):
        m = compute_metrics(simulate(controller=controller, filter="viable-cbf", effects=REALISTIC,
                                     disturbance="paper", disturbance_bound_V=0.44, duration_s=8.0))
        assert m["max_violation_rad"] == 0.0 and m["qp_infeasible"] == 0


def test_model_velocity_is_exact_on_the_design_model():
    # With an ideal encoder (theta exact) the reconstructed velocity box has zero width and holds the true omega.
    f = ViableCBFFilter(P, 0.005, CBFParams(u_min_V=-10, u_max_V=10),
                        measurement=MeasurementBounds(velocity="model"))
    hold = HoldModel(P.K, P.tau, 0.005)
    from rcbf.core.protocols import Observation

    theta, omega = 0.0, 0.0
    for k, u in enumerate([3.0, -2.0, 5.0, 1.0]):
        box = f._box(Observation(k, k * 0.005, 0.0, theta, 123.0, 0.0))  # obs.omega is ignored
        assert box[0] == box[1] == theta and math.isclose(box[2], omega, abs_tol=1e-12) and box[2] == box[3]
        f._sent = [u]  # the input applied over the next hold
        theta, omega = hold.end_state(theta, omega, u)


# ---------------------------------------------------------------------------------------------- MuJoCo, API, env

MUJOCO_TOL_RAD = 1e-6  # the MJCF follows the linear model to ~1e-11 rad at 0.1 ms (README "The MuJoCo servo")


@pytest.mark.slow
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(ADVERSARIES), bound=st.floats(2.0, 24.0), dfrac=st.floats(0.0, 0.5),
       lam=st.floats(0.0, 4.0).map(lambda e: 10.0**e))
@example(kind="random", bound=10.0, dfrac=0.0, lam=900.0)
def test_adversaries_on_mujoco_at_the_physics_step(kind, bound, dfrac, lam):
    from rcbf.core.metrics import compute_metrics

    D = dfrac * bound
    t = np.arange(400) * 0.005
    from rcbf.parts.remedies import paper_disturbance_peak_V

    gain = D / paper_disturbance_peak_V()  # the paper's d(t) scaled to peak D; the filter is told D
    m = compute_metrics(simulate(controller=adversary(kind, 1.14), filter="viable-cbf", backend="mujoco",
                                 duration_s=float(t[-1] + 0.005), disturbance="paper", disturbance_gain=gain,
                                 lambda_=lam, u_min_V=-bound, u_max_V=bound, disturbance_bound_V=D))
    assert m["qp_infeasible"] == 0 and m["qp_fallback"] == 0
    assert m["max_violation_rad"] <= MUJOCO_TOL_RAD


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["rc", "pd"])
def test_realistic_loop_on_mujoco_stays_inside(controller):
    # 4096 counts, backward-difference velocity, one sample of delay, +-10 V, the paper's disturbance: RC-CBF leaves
    # by 2.1 mrad here (README "Robustness"); viable-cbf, told D = 0.44 V, not at all.
    from rcbf.core.metrics import compute_metrics

    m = compute_metrics(simulate(controller=controller, filter="viable-cbf", backend="mujoco", effects=REALISTIC,
                                 disturbance="paper", disturbance_bound_V=0.44, duration_s=20.0))
    assert m["max_violation_rad"] == 0.0 and m["qp_infeasible"] == 0
    paper = compute_metrics(simulate(controller="rc-cbf", backend="mujoco", effects=REALISTIC, disturbance="paper",
                                     duration_s=20.0))
    assert controller == "pd" or paper["max_violation_rad"] > 1e-3  # the case is one the paper's filter fails


def test_reachable_from_the_api_the_env_and_a_scenario_file(tmp_path):
    import gymnasium

    import rcbf
    import rcbf.gym  # noqa: F401  (registers the env)
    from rcbf.robustness.cases import run_case
    from rcbf.robustness.scenarios import expand

    assert rcbf.ViableCBFFilter is ViableCBFFilter and "ViableCBFFilter" in rcbf.__all__
    env = gymnasium.make(rcbf.gym.ENV_ID, safety_filter="viable-cbf", duration_s=0.05).unwrapped
    env.reset(seed=0)
    assert isinstance(env.run.filter, ViableCBFFilter)
    _, _, _, _, info = env.step(np.array([10.0], dtype=np.float32))
    assert info["u_cmd"] <= 10.0
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nname = "v"\nbackend = "linear"\nduration_s = 0.5\ncontrollers = ["rc"]\n'
                    'filters = ["viable-cbf"]\nparams = { u_min = -10.0, u_max = 10.0 }\n')
    cases = expand(path)
    assert len(cases) == 1 and cases[0]["filter"] == "viable-cbf"
    row = run_case(cases[0])
    assert row["qp_infeasible"] == 0 and row["max_violation_rad"] == 0.0
