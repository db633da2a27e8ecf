"""Loop-level effects (neutral = bit-for-bit, nonzero = their physical signature), remedies and prediction."""

import math

import control as ct
import numpy as np
import pytest

from rcbf.builder import RunSpec, simulate
from rcbf.core.config import PAPER_TS, CBFParams, ConfigError, ControllerParams, PlantParams, Scenario
from rcbf.core.design import design_rc, plant_with_delay, q_response
from rcbf.parts.effects import EFFECTS, parse_effect
from rcbf.robustness.cases import run_case
from rcbf.robustness.prediction import rc_margin

PLANT, CTRL, TS = PlantParams(), ControllerParams(), PAPER_TS
SPEC = RunSpec(controller="rc-cbf", scenario=Scenario(disturbance="paper", duration_s=4.0))
SCEN = SPEC


def _run(effects, scenario=SPEC, seed=0):
    return simulate(scenario.replace(effects=effects, seed=seed))


LOOP_EFFECTS = [n for n, s in EFFECTS.items() if s.where != "mujoco"]


@pytest.mark.parametrize("name", LOOP_EFFECTS)
def test_neutral_value_is_bit_for_bit(name):
    base = simulate(SCEN)
    neutral = _run({name: EFFECTS[name].neutral})
    for col, arr in base.arrays().items():
        if col != "qp_time_s":
            np.testing.assert_array_equal(arr, getattr(neutral, col), err_msg=f"{name}: {col}")


def test_encoder_quantises_measurement():
    traj = _run({"encoder_cpr": 4096})
    step = 2 * math.pi / 4096
    counts = traj.y / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.max(np.abs(traj.y - traj.theta)) <= step / 2 + 1e-12  # round to nearest count


def test_voltage_limit_bounds_applied_input():
    traj = _run({"voltage_limit_V": 10.0})
    assert np.max(np.abs(traj.u)) == pytest.approx(10.0)  # the -A cos start saturates the amplifier
    assert np.all(np.abs(traj.u) <= 10.0)


def test_delay_shifts_the_applied_command():
    scen = RunSpec(controller="pd", scenario=Scenario(duration_s=1.0))
    traj = _run({"delay_samples": 2}, scen)
    # Without a filter, the command is u_nom; the plant receives it two steps later (zeros before).
    np.testing.assert_array_equal(traj.u[2:], traj.u_nom[:-2])
    assert traj.u[0] == 0.0 and traj.u[1] == 0.0


def test_noise_is_seeded_and_gaussian():
    a = _run({"noise_rad": 1e-3}, seed=7)
    b = _run({"noise_rad": 1e-3}, seed=7)
    c = _run({"noise_rad": 1e-3}, seed=8)
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    resid = a.y - a.theta
    assert np.std(resid) == pytest.approx(1e-3, rel=0.1)  # 800 samples: std within ~5 % (2.5 sigma)


def test_velocity_diff_is_backward_difference():
    traj = _run({"velocity": "diff", "encoder_cpr": 4096})
    # The CBF bounds use the estimate: rebuild them from the quantised y and its backward difference.
    from rcbf.core.cbf import CBFFilter
    from rcbf.core.plant import continuous_model

    f = CBFFilter(continuous_model(PLANT), CBFParams())
    w = np.concatenate([[0.0], np.diff(traj.y) / TS])
    for k in (5, 100, 700):
        lo, hi = f.bounds(traj.y[k], w[k])
        assert traj.u_lower[k] == pytest.approx(lo, abs=1e-9) and traj.u_upper[k] == pytest.approx(hi, abs=1e-9)


def test_model_mismatch_changes_the_plant_not_the_design():
    traj = _run({"K_scale": 1.2})
    assert traj.meta["plant"]["K"] == pytest.approx(1.74)  # the design model is the paper's
    assert traj.meta["effects"] == {"K_scale": 1.2}
    base = simulate(SCEN)
    assert np.max(np.abs(traj.theta - base.theta)) > 1e-3


@pytest.mark.parametrize("text, fragment", [
    ("delay_samples=-1", "whole number"), ("velocity=psychic", "one of"), ("K_scale=0", ">= 0.001"),
    ("nonsense", "NAME=VALUE"), ("load=anvil", "one of"), ("noise_rad=nan", "number"),
])
def test_bad_effect_values(text, fragment):
    with pytest.raises(ConfigError, match=fragment):
        parse_effect(text)


def test_predictive_remedy_restores_safety_under_delay():
    # 10 ms delay: the paper's filter checks each command against a state two samples stale.
    for backend in ("linear",):
        bad = run_case({"case_id": "a", "controller": "rc-cbf", "effects": {"delay_samples": 2},
                        "backend": backend, "duration_s": 10.0})
        fixed = run_case({"case_id": "b", "controller": "rc-cbf", "effects": {"delay_samples": 2},
                          "backend": backend, "duration_s": 10.0, "remedy": "predictive"})
        assert bad["max_violation_rad"] > 0.1
        assert fixed["max_violation_rad"] == 0.0


def test_rc_margin_nominal_and_pure_delay_against_transfer_functions():
    # Nominal: L = 1/Ps exactly, so the norm is 0 (up to rounding of the measurement).
    assert rc_margin({}, backend="linear").norm < 1e-6
    # A pure delay of d samples: Ps~ = C P z^-d / (1 + C P z^-d), computed independently from python-control.
    d = 2
    res = rc_margin({"delay_samples": d}, backend="linear")
    design = design_rc(PLANT, CTRL)
    Pd = design.P * ct.tf([1], [1] + [0] * d, TS)
    Ps_true = ct.feedback(design.C * Pd, 1)
    z = np.exp(1j * 2 * math.pi * res.freq_hz * TS)
    np.testing.assert_allclose(res.Ps_measured, Ps_true(z), rtol=1e-6, atol=1e-9)
    expected = np.max(np.abs((1 - design.L(z) * Ps_true(z)) * q_response(design.q, 2 * math.pi * res.freq_hz
                                                                         * TS)))
    assert res.norm == pytest.approx(expected, rel=1e-6)
    assert res.norm > 1  # predicts divergence, which the unfiltered RC shows (see README)


def test_delay_aware_rc_design_cancels_the_delayed_plant():
    # Designing L on P z^-d makes L Ps~ = 1 for the delayed loop: the RC norm is 0 again (closed form).
    from rcbf.core.design import rc_stability_norm
    d = 2
    Pd = plant_with_delay(PLANT, TS, d)
    design = design_rc(PLANT, CTRL, P=Pd)
    assert design.n_L == 1 + d
    Ps_true = ct.feedback(design.C * Pd, 1)
    assert rc_stability_norm(design, Ps_true) < 1e-9
    paper = design_rc(PLANT, CTRL)
    assert rc_stability_norm(paper, Ps_true) > 1  # the paper's L against the same delayed loop


def test_predictive_and_delay_rc_keep_safety_and_stop_rc_growth():
    row = run_case({"case_id": "c", "controller": "rc-cbf", "effects": {"delay_samples": 2}, "backend": "linear",
                    "duration_s": 12.0, "remedy": "predictive+delay-rc"})
    assert row["max_violation_rad"] == 0.0
    assert row["rc_growth"] < 1.0 and not row["rc_diverged"]
