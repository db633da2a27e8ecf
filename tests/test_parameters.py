"""The SRV02 parameter derivation: datasheet nominal, retuned closed forms, and the committed MJCF."""

from __future__ import annotations

import math

import mujoco
import pytest

from rcbf.backends.mujoco import mjcf
from rcbf.backends.mujoco import srv02 as P

# The manual's rounded table values (DESIGN.md): K ~ 1.53, tau ~ 0.0254, so compare to their last digit.
ROUNDED = 0.5e-2


def test_datasheet_nominal_reproduces_the_manuals_rounded_values() -> None:
    K, tau = P.datasheet_nominal("disc")
    assert K == pytest.approx(1.53, abs=ROUNDED)
    assert tau == pytest.approx(0.0254, abs=ROUNDED * 0.01)


def test_dcmotor_folding_gives_torque_per_volt_and_emf_damping() -> None:
    # Closed forms of the dcmotor torque G Km (V - Km G qdot) / R' against Quanser's Am and B_emf.
    p = P.derive_params()
    assert p.gear * p.motorconst / p.resistance_ohm == pytest.approx(
        P.ETA_G * P.ETA_M * P.KT_NM_PER_A * P.KG / P.RM_OHM, rel=1e-14
    )
    assert p.gear**2 * p.motorconst**2 / p.resistance_ohm == pytest.approx(
        P.ETA_G * P.ETA_M * P.KT_NM_PER_A * P.KM_V_S_PER_RAD * P.KG**2 / P.RM_OHM, rel=1e-14
    )


@pytest.mark.parametrize(("K", "tau"), [(1.74, 0.0268), (1.6, 0.026)])
def test_retuned_parameters_give_K_and_tau_in_closed_form(K: float, tau: float) -> None:
    p = P.derive_params(K, tau)
    bv = p.damping + p.gear**2 * p.motorconst**2 / p.resistance_ohm
    j = p.gear**2 * p.actuator_armature + p.joint_armature + 0.5 * p.m120 * p.r120**2
    j += 0.5 * p.m72 * p.r72**2 + 0.5 * p.m_disc * p.r_disc**2
    # Relative 1e-12: a handful of float operations on O(1) ratios.
    assert (p.gear * p.motorconst / p.resistance_ohm) / bv == pytest.approx(K, rel=1e-12)
    assert j / bv == pytest.approx(tau, rel=1e-12)
    assert p.within_datasheet_tolerance


def test_paper_retune_stays_inside_datasheet_tolerances() -> None:
    p = P.derive_params()
    assert 0 < p.damping < P.BEQ_MEASURED_NM_S_PER_RAD
    assert abs(p.rotor_inertia_scale - 1) <= P.INERTIA_TOLERANCE
    # DESIGN.md's rounded Beq ~ 4.79e-3 and Jeq ~ 1.98e-3 (the gear inertia there is rounded differently).
    assert p.damping == pytest.approx(4.79e-3, rel=0.01)
    assert p.Jeq == pytest.approx(1.98e-3, rel=0.01)


def test_committed_xml_matches_the_derivation() -> None:
    assert mjcf.check_model(P.MODEL_PATH) == []


def test_check_model_reports_a_drifted_value(tmp_path) -> None:
    text = P.MODEL_PATH.read_text()
    damping = repr(P.derive_params().damping)
    drifted = tmp_path / "srv02.xml"
    drifted.write_text(text.replace(f'damping="{damping}"', 'damping="0.015"'))
    problems = mjcf.check_model(drifted)
    assert len(problems) == 1 and "damping" in problems[0]


def test_compiled_model_has_the_lumped_inertia_and_gains() -> None:
    p = P.derive_params()
    m = mujoco.MjModel.from_xml_path(str(P.MODEL_PATH))
    d = mujoco.MjData(m)
    d.ctrl[0] = 1.0
    mujoco.mj_forward(m, d)
    # MuJoCo's mass matrix and the 1 V acceleration K/tau, to float rounding.
    assert d.M[0] == pytest.approx(p.Jeq, rel=1e-12)
    assert d.qacc[0] == pytest.approx(p.K / p.tau, rel=1e-12)
    assert math.isclose(m.dof_damping[0], p.damping)
    assert not m.actuator_ctrllimited[0]
