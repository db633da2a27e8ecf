"""Why an explicit --physics-dt 1e-4 run is "not converged" on its hold extremes: the integration converges, the
unrefined extremes (taken at the physics steps) do not, and that is a true statement, not a tolerance too tight."""

from __future__ import annotations

import numpy as np

from rcbf.backends.mujoco.timestep import NUMERICAL_TOLERANCE_RAD
from rcbf.builder import RunSpec, build
from rcbf.robustness.spread import compare

DT = 1e-4


def _run(spec: RunSpec, refine: bool):
    run = build(spec)
    run.backend._refine = refine  # what auto sets: the Hermite peaks between physics steps
    return run.simulate()


def test_explicit_step_hold_extremes_are_the_sampling_error_not_the_integration():
    spec = RunSpec(controller="rc-cbf", backend="mujoco").replace(physics_dt_s=DT, duration_s=4.0)
    a, b = _run(spec, False), _run(spec.replace(physics_dt_s=DT / 2), False)
    spread = compare(a, b, DT)
    # RK4 at 0.1 ms: the angle at the samples agrees far inside the tolerance ...
    assert spread["theta_rad"] < 1e-3 * NUMERICAL_TOLERANCE_RAD
    # ... but the hold extremes do not: a peak between two physics steps is missed by up to |theta''| h^2 / 8
    # (a parabola through the peak sampled h/2 off it), and the half step misses it by a quarter of that.
    assert spread["theta_hold_rad"] > NUMERICAL_TOLERANCE_RAD and not spread["within_tolerance"]
    acc = np.max(np.abs(np.diff(a.omega))) / a.ts  # |theta''| averaged over a control step
    assert spread["theta_hold_rad"] <= 2 * acc * DT**2 / 8  # 2: the peak acceleration above the step's mean
    # With the peaks refined (a cubic Hermite per physics step, O(h^4) like RK4) both agree to the integration.
    ra, rb = _run(spec, True), _run(spec.replace(physics_dt_s=DT / 2), True)
    refined = compare(ra, rb, DT)
    assert refined["theta_hold_rad"] < 1e-3 * NUMERICAL_TOLERANCE_RAD and refined["within_tolerance"]
    # The encoder (2 pi / 4096 = 1.5e-3 rad a count) cannot see either; the strict > 0 finding can: a hold
    # extreme within this spread of theta_max is on either side of it depending on the step.
    assert spread["theta_hold_rad"] < 1e-2 * 2 * np.pi / 4096
