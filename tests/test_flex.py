"""Observer, inner loop, RC norm and load-angle CBF designed on the two-mass servo (compliant gear)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import rcbf
from rcbf.core.config import PAPER_TS
from rcbf.core.context import Context
from rcbf.core.references import paper_disturbance
from rcbf.flex.flex_design import LoopGains, closed_loop, frequency_response, norm_grid, rc_norm, spectral_radius
from rcbf.flex.flex_rc import MESH_NOISE_RAD_S, design_flex
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import srv02_two_mass, two_mass_zoh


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


@pytest.mark.slow
@pytest.mark.parametrize("k", [5.0, 10.0])
def test_rc_flex_cbf_safe_on_mujoco(k: float) -> None:
    tr = rcbf.simulate(controller="rc-flex", filter="flex-cbf", backend="mujoco", disturbance="paper",
                       duration_s=10.0, effects={"gear_stiffness_Nm_per_rad": k, "encoder_cpr": 4096})
    metrics = rcbf.compute_metrics(tr)
    assert metrics["max_violation_rad"] == 0.0
    assert not metrics["diverged"]
