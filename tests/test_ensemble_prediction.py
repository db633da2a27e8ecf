"""Non-smooth cases as ensembles; the stability prediction on a dense grid against the linearised model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcbf.builder import RunSpec
from rcbf.core.config import PAPER_PERIOD, PAPER_TS, ControllerParams, PlantParams
from rcbf.core.design import design_rc, q_response
from rcbf.robustness.cases import run_case
from rcbf.robustness.ensemble import (
    ENCODER_COUNT_RAD,
    ENSEMBLE_PERTURBATIONS,
    ENSEMBLE_STEPS,
    describe,
    is_non_smooth,
    member_specs,
    summarize,
)
from rcbf.robustness.multisine import (
    N_PERIOD,
    linearised_stabilized_plant,
    lines,
    measure_stabilized_plant_dense,
    measure_with_peak_voltage,
    schroeder_multisine,
)
from rcbf.robustness.prediction import HARMONICS, WINDOW_S, rc_margin

BACKLASH = math.radians(0.5)


def test_summary_of_an_ensemble():
    ms = [{"max_violation_rad": v, "rms_ess_deg": r} for v, r in ((0.0, 0.1), (2e-3, 0.3), (1e-3, None), (4e-3, 0.2))]
    row = summarize(ms)
    assert row["ensemble_members"] == 4 and row["ensemble_outside"] == 3
    assert row["max_violation_rad_median"] == pytest.approx(1.5e-3)  # median of 0, 1e-3, 2e-3, 4e-3
    assert (row["max_violation_rad_min"], row["max_violation_rad_max"]) == (0.0, 4e-3)
    assert row["rms_ess_deg_median"] == pytest.approx(0.2)  # the unsettled member is left out
    assert describe(row) == "leaves the safe set in 3 of 4, 0-4 mrad, median 1.5"
    # Above 0.1 rad (a diverging RC) in rad, to three figures.
    big = summarize([{"max_violation_rad": v, "rms_ess_deg": None} for v in (0.941, 0.9435, 0.945)])
    assert describe(big) == "leaves the safe set in 3 of 3, 0.941-0.945 rad, median 0.944"


def test_members_differ_by_step_and_far_below_a_count():
    spec = RunSpec(controller="rc-cbf", backend="mujoco", effects={"backlash_rad": BACKLASH})
    members = member_specs(spec)
    assert len(members) == len(ENSEMBLE_STEPS) * ENSEMBLE_PERTURBATIONS
    assert members[0] == spec  # member 0 is the case itself
    steps = {m.backend_settings()["physics_dt_s"] for m in members}
    assert steps == {spec.backend_settings()["physics_dt_s"] / d for d in ENSEMBLE_STEPS}
    amp = spec.scenario.amplitude_rad
    shifts = [abs(m.scenario.amplitude_rad - amp) for m in members]
    assert len(set(shifts)) > len(ENSEMBLE_STEPS)  # seeded perturbations, distinct
    assert 0 < max(shifts) < 1e-5 * ENCODER_COUNT_RAD
    assert is_non_smooth({"backlash_rad": BACKLASH}) and is_non_smooth({"coulomb_Nm": 0.01})
    assert not is_non_smooth({"gear_stiffness_Nm_per_rad": 5.0, "delay_samples": 2})


@pytest.mark.slow
def test_a_backlash_case_is_reported_as_an_ensemble():
    row = run_case({"case_id": "b", "controller": "rc-cbf", "effects": {"backlash_rad": BACKLASH},
                    "duration_s": 2.0})
    assert row["ensemble_members"] == len(ENSEMBLE_STEPS) * ENSEMBLE_PERTURBATIONS
    assert 0 <= row["ensemble_outside"] <= row["ensemble_members"]
    lo, med, hi = (row[f"max_violation_rad_{s}"] for s in ("min", "median", "max"))
    assert lo <= row["max_violation_rad"] <= hi and lo <= med <= hi  # member 0 is the row's own run
    assert row["physics_dt_s"] == pytest.approx(2e-4)  # half the tooth contact's 0.4 ms
    # A smooth case is a single run with its spread, no ensemble.
    smooth = run_case({"case_id": "s", "controller": "pd-cbf", "duration_s": 1.0})
    assert smooth["converged"] is True and smooth.get("ensemble_members") is None
    assert smooth["numerical_spread"] <= smooth["spread_tolerance"]


# ------------------------------------------------------------------------------------------ dense grid


def test_multisine_lines_and_whole_periods():
    bins = lines()
    f = bins / (N_PERIOD * PAPER_TS)
    assert bins.size >= 200 and f[0] == pytest.approx(0.5) and f[-1] < 0.5 / PAPER_TS
    x = schroeder_multisine(N_PERIOD, bins, 0.2)
    assert np.max(np.abs(x)) == pytest.approx(0.2)
    spectrum = np.abs(np.fft.rfft(x))
    excited = np.zeros(spectrum.size, bool)
    excited[bins] = True
    assert np.max(spectrum[~excited]) < 1e-9 * np.max(spectrum)  # every line on a bin: no leakage
    assert np.ptp(spectrum[bins]) < 1e-9 * np.max(spectrum)  # equal lines


def _norm(Ps, f):
    design = design_rc(PlantParams(), ControllerParams(), PAPER_TS, PAPER_PERIOD)
    w = 2 * math.pi * np.asarray(f) * PAPER_TS
    return np.abs((1 - design.L(np.exp(1j * w)) * Ps) * q_response(design.q, w))


@pytest.mark.slow
def test_dense_grid_finds_the_compliant_gears_resonance():
    effects = {"gear_stiffness_Nm_per_rad": 5.0}
    f, Ps = measure_stabilized_plant_dense(effects)
    # The multisine measurement of the closed loop the controller code runs, against the MuJoCo hold map in
    # closed form (both linear: equal to rounding; 1e-8 leaves room for the 1e-4 central differences).
    np.testing.assert_allclose(Ps, linearised_stabilized_plant(effects, f), rtol=1e-8)
    res = rc_margin(effects)
    # Independent peak: the closed form on a 20000-point grid.
    fine = np.linspace(0.5, 0.5 / PAPER_TS - 0.01, 20000)
    v = _norm(linearised_stabilized_plant(effects, fine), fine)
    assert res.norm == pytest.approx(v.max(), rel=2e-3)  # the 0.25 Hz lines near a 5 %-damped peak
    assert abs(res.freq_at_max_hz - fine[np.argmax(v)]) <= 0.25
    assert 40 < res.freq_at_max_hz < 50 and res.norm > 10
    # The 18 stepped-sine frequencies step over it (the closed form there, the old grid's figure).
    f18 = np.array(HARMONICS) / WINDOW_S
    assert _norm(linearised_stabilized_plant(effects, f18), f18).max() < 0.5 * res.norm


def test_a_clipping_amplifier_gives_no_norm_instead_of_a_false_alarm():
    # The multisine's 0.2 rad over 398 lines asks the PD loop for more than 10 V (measured here, not assumed) ...
    f, Ps, peak_u = measure_with_peak_voltage({})
    assert peak_u > 10.0
    # ... so with the DAQ's 10 V the amplifier clips it, and Y/R of a clipping loop is no frequency response.
    res = rc_margin({"voltage_limit_V": 10.0})
    assert res.clipped and math.isnan(res.norm)
    # A limit above the peak never clips: the norm is the nominal one's (2.7e-7 at 44 Hz, the model's match).
    far = rc_margin({"voltage_limit_V": 2 * peak_u})
    assert not far.clipped and far.norm < 1e-3
