"""Property test: how far sampled-data effects and an unmodeled input disturbance push the CBF's plant out.

The claim (stated in README "Safety of the sampled-data filter"): with an input disturbance of peak D volts
(D = 0 included), the continuous-time barrier dynamics h'' + 2 lambda h' + lambda^2 h >= -(K/tau) D settle no
lower than h = -K D / (tau lambda^2); adding one hold of travel at the largest speed, the violation is at most
K D / (tau lambda^2) + max|omega| Ts.

A stronger claim stood here until 2026-12-12: with no disturbance and lambda Ts <= 0.5, no violation at all.
Hypothesis falsified it (the example below: 39 urad at lambda = 6 on a trapezoid beyond theta_max);
bench/sampled_data_grid.py maps where it fails. The held input, not the barrier, lets the shaft past the limit.
"""

import math

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rcbf.core.config import CBFParams, ControllerParams, PlantParams, Scenario
from rcbf.runner import simulate

THETA_MAX = 1.14
TS = 0.005


def _violation(controller, reference, amplitude, period, lam, D, duration=6.0):
    from rcbf.core.references import paper_disturbance

    t = np.arange(round(duration / TS)) * TS
    gain = D / float(np.max(np.abs(paper_disturbance(t))))  # the paper's d(t) scaled to peak D volts
    scen = Scenario(controller=controller, reference=reference, amplitude_rad=amplitude, duration_s=duration,
                    disturbance="paper", disturbance_gain=gain)
    traj = simulate(scen, controller=ControllerParams(period_s=period), cbf=CBFParams(lambda_=lam))
    return max(0.0, float(np.max(np.abs(traj.theta))) - THETA_MAX), float(np.max(np.abs(traj.omega)))


common = dict(
    controller=st.sampled_from(["rc-cbf", "pd-cbf"]),
    reference=st.sampled_from(["sine", "cosine", "triangle", "trapezoid", "smooth-square"]),
    amplitude=st.floats(0.2, 1.3),
    period=st.sampled_from([1.0, 2.0, 4.0]),
)


# The counterexample hypothesis found to "no violation without a disturbance when lambda Ts <= 0.5".
FALSIFIED = dict(controller="rc-cbf", reference="trapezoid", amplitude=1.25, period=4.0, lam=6.0)


def test_slow_barrier_without_disturbance_can_leave_the_safe_set():
    # Documents why the stronger claim was withdrawn; if a change to the filter closes this gap, the README's
    # section on the sampled-data filter should say so.
    violation, _ = _violation(**FALSIFIED, D=0.0)
    assert violation > 1e-9


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lam=st.floats(5.0, 300.0), D=st.floats(0.0, 2.0), **common)
@example(**FALSIFIED, D=0.0)
def test_violation_within_disturbance_and_hold_bound(controller, reference, amplitude, period, lam, D):
    violation, omega_max = _violation(controller, reference, amplitude, period, lam, D)
    p = PlantParams()
    bound = p.K * D / (p.tau * lam**2) + omega_max * TS
    assert violation <= bound + 1e-12
    assert math.isfinite(violation)
