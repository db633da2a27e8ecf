"""Property tests: safety over continuous time (between samples included) for the paper's filter and sampled-cbf.

The paper's filter (``cbf``) enforces the continuous-time exponential-CBF condition at the samples only; the
claim for it (README, "Safety between samples") is a bound: with an input disturbance of peak D volts (D = 0
included) the violation over continuous time is at most K D/(tau lambda^2) + max|omega| Ts (the barrier
dynamics' floor plus one hold of travel).

``sampled-cbf`` claims exact safety on its design model: with no disturbance, or with |d| <= D held over each
hold and the filter told D, |theta(t)| <= theta_max at every instant. On the linear plant (exact) that is
checked to 1e-9 rad (the filter's QP tolerance moves theta by < 1e-12 rad); on MuJoCo at 0.1 ms, to 1e-6 rad
(the MJCF follows the linear model to about 1e-11 rad, README "The MuJoCo servo").

Hypothesis runs the profile of tests/conftest.py (derandomized: the same examples every run); wider random
searches are bench/sampled_data_search.py.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rcbf.builder import simulate
from rcbf.core.config import PlantParams
from rcbf.core.metrics import compute_metrics
from rcbf.core.references import paper_disturbance

THETA_MAX = 1.14
TS = 0.005
LINEAR_TOL_RAD = 1e-9
MUJOCO_TOL_RAD = 1e-6


def _run(controller, reference, amplitude, period, lam, D=0.0, flt="cbf", backend="linear", duration=6.0,
         bound=None):
    t = np.arange(round(duration / TS)) * TS
    gain = D / float(np.max(np.abs(paper_disturbance(t))))  # the paper's d(t) scaled to peak D volts
    return simulate(controller=controller, filter=flt, backend=backend, reference=reference,
                    amplitude_rad=amplitude, period_s=period, duration_s=duration, disturbance="paper",
                    disturbance_gain=gain, lambda_=lam, disturbance_bound_V=D if bound is None else bound)


def _violation(traj):
    m = compute_metrics(traj)
    return m["max_violation_rad"], m["qp_infeasible"], m["qp_fallback"]


def _is_the_qp_optimum(traj):
    # The scalar QP's optimum is the clip of u_nom to the rows' interval (closed form), an independent check of
    # proxsuite's answer at every step (within its 1e-11 V tolerance and the filter's 1e-9 V check).
    clip = np.clip(traj.u_nom, traj.u_lower, traj.u_upper)
    return np.allclose(traj.u, clip, rtol=0, atol=1e-9)


common = dict(
    controller=st.sampled_from(["rc", "pd"]),
    reference=st.sampled_from(["sine", "cosine", "triangle", "trapezoid", "smooth-square", "paper"]),
    amplitude=st.floats(0.2, 1.4),  # theta_max = 1.14: references beyond the safe set included
    period=st.sampled_from([1.0, 2.0, 4.0]),
    lam=st.floats(5.0, 400.0),
)

# The counterexample hypothesis found to the withdrawn claim "the paper's filter never leaves the safe set
# without a disturbance when lambda Ts <= 0.5" (39 urad).
FALSIFIED = dict(controller="rc", reference="trapezoid", amplitude=1.25, period=4.0, lam=6.0)
# The case: the paper's filter leaves by 1.81e-3 rad at the samples and 4.23e-3 rad between them.
BETWEEN = dict(controller="rc", reference="cosine", amplitude=1.16, period=2.0, lam=264.0)


def test_the_paper_filter_leaves_the_safe_set_between_samples():
    # The check can fail: at lambda = 264 the held input carries the shaft past theta_max between samples,
    # more than at the samples themselves.
    traj = _run(**BETWEEN, duration=6.0)
    m = compute_metrics(traj)
    assert m["max_violation_sampled_rad"] > 1e-3
    assert m["max_violation_rad"] > 2 * m["max_violation_sampled_rad"]
    # The pinned counterexample still leaves too (it is why the stronger claim was withdrawn).
    assert _violation(_run(**FALSIFIED))[0] > 1e-9


# Each property: a check, run over its pinned cases in the default run and by a hypothesis search marked slow.
SEARCH = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def check_paper_filter_within_disturbance_and_hold_bound(controller, reference, amplitude, period, lam, D):
    traj = _run(controller, reference, amplitude, period, lam, D, flt="cbf", bound=0.0)
    violation = _violation(traj)[0]
    p = PlantParams()
    bound = p.K * D / (p.tau * lam**2) + float(np.max(np.abs(traj.omega))) * TS
    assert math.isfinite(violation)
    assert violation <= bound + 1e-12


@pytest.mark.parametrize("case", [dict(FALSIFIED, D=0.0), dict(BETWEEN, D=0.0), dict(BETWEEN, D=1.5)])
def test_paper_filter_within_disturbance_and_hold_bound(case):
    check_paper_filter_within_disturbance_and_hold_bound(**case)


@pytest.mark.slow
@settings(max_examples=30, **SEARCH)
@given(D=st.floats(0.0, 2.0), **common)
def test_paper_filter_within_disturbance_and_hold_bound_search(controller, reference, amplitude, period, lam, D):
    check_paper_filter_within_disturbance_and_hold_bound(controller, reference, amplitude, period, lam, D)


def check_sampled_cbf_is_safe_between_samples_on_the_linear_plant(controller, reference, amplitude, period, lam):
    traj = _run(controller, reference, amplitude, period, lam, flt="sampled-cbf")
    violation, infeasible, fallback = _violation(traj)
    assert infeasible == 0 and fallback == 0
    assert violation <= LINEAR_TOL_RAD
    assert traj.complete and _is_the_qp_optimum(traj)


@pytest.mark.parametrize("case", [FALSIFIED, BETWEEN])
def test_sampled_cbf_is_safe_between_samples_on_the_linear_plant(case):
    check_sampled_cbf_is_safe_between_samples_on_the_linear_plant(**case)


@pytest.mark.slow
@settings(max_examples=40, **SEARCH)
@given(**common)
def test_sampled_cbf_is_safe_between_samples_on_the_linear_plant_search(controller, reference, amplitude, period,
                                                                        lam):
    check_sampled_cbf_is_safe_between_samples_on_the_linear_plant(controller, reference, amplitude, period, lam)


def check_sampled_cbf_told_the_disturbance_bound_is_safe_with_it(controller, reference, amplitude, period, lam, D):
    traj = _run(controller, reference, amplitude, period, lam, D, flt="sampled-cbf")
    violation, infeasible, fallback = _violation(traj)
    assert infeasible == 0 and fallback == 0
    assert violation <= LINEAR_TOL_RAD
    assert _is_the_qp_optimum(traj)


@pytest.mark.parametrize("case", [
    dict(controller="rc", reference="sine", amplitude=1.0, period=1.0, lam=5.0, D=1.0),  # needs the adapted decay
    dict(BETWEEN, D=0.44),
])
def test_sampled_cbf_told_the_disturbance_bound_is_safe_with_it(case):
    check_sampled_cbf_told_the_disturbance_bound_is_safe_with_it(**case)


@pytest.mark.slow
@settings(max_examples=25, **SEARCH)
@given(D=st.floats(0.05, 2.0), **common)
def test_sampled_cbf_told_the_disturbance_bound_is_safe_with_it_search(controller, reference, amplitude, period,
                                                                       lam, D):
    check_sampled_cbf_told_the_disturbance_bound_is_safe_with_it(controller, reference, amplitude, period, lam, D)


def check_sampled_cbf_is_safe_between_samples_on_mujoco(controller, reference, amplitude, period, lam):
    traj = _run(controller, reference, amplitude, period, lam, flt="sampled-cbf", backend="mujoco", duration=3.0)
    violation, infeasible, fallback = _violation(traj)
    assert infeasible == 0 and fallback == 0
    assert violation <= MUJOCO_TOL_RAD


def test_sampled_cbf_is_safe_between_samples_on_mujoco():
    check_sampled_cbf_is_safe_between_samples_on_mujoco(**BETWEEN)


@pytest.mark.slow
@settings(max_examples=6, **SEARCH)
@given(**common)
def test_sampled_cbf_is_safe_between_samples_on_mujoco_search(controller, reference, amplitude, period, lam):
    check_sampled_cbf_is_safe_between_samples_on_mujoco(controller, reference, amplitude, period, lam)
