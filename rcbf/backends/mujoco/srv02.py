"""SRV02 datasheet constants -> the numbers of the MuJoCo model `models/srv02.xml`, every formula in view.

Lumped model (Quanser SRV02 user manual, Table 3.1), high-gear configuration, referred to the load shaft:

    Am    = eta_g eta_m kt Kg / Rm              torque per volt            N m / V
    B_emf = eta_g eta_m kt km Kg^2 / Rm         back-emf damping           N m s / rad
    Bv    = Beq + B_emf                         total viscous damping      N m s / rad
    Jeq   = eta_g Kg^2 Jm + Jgears + Jload      inertia                    kg m^2
    K     = Am / Bv,  tau = Jeq / Bv

With the datasheet values this gives K ~ 1.53 rad/(V s), tau ~ 0.0254 s (:func:`datasheet_nominal`). The
paper's frequency-response identification gave K = 1.74, tau = 0.0268; :func:`derive_params` retunes to those:

* Motor and gear constants (Rm, kt, km, eta_m, eta_g, Kg) keep their datasheet values, so Am and B_emf do too.
* Beq is retuned: Beq = Am/K - B_emf (about 4.8e-3 against the 0.015 "measured on one unit" of the manual;
  the manual gives no tolerance for it, and it is the least certain number of the table).
* Jeq = tau Bv (about 1.98e-3 kg m^2). The reflected rotor + tachometer inertia alone, eta_g Kg^2 (Jrotor +
  Jtach), is about 2.03e-3 and already exceeds it, so the load and gear geometry (masses and radii in the
  manual) are kept and the motor-side inertias Jrotor and Jtach are scaled by one common factor
  `rotor_inertia_scale` (about 0.92 with the disc) so that rotor-reflected + gears + load = Jeq. The manual
  quotes +-10 % on both.

Gears in the high-gear train: the 24-tooth pinion sits on the internal gearbox's output (motor side of the 5:1
external stage) and turns at Kge times the load speed, so it enters as reflected inertia Kge^2 J24 (the load
joint's `armature`); the 120- and 72-tooth gears sit on the load shaft and are bodies of geometry with mass.
Each gear and the disc are solid cylinders, J = m r^2 / 2 about their axis.

MuJoCo's `dcmotor` has one motor constant K_m and one resistance R. Its torque on the joint through gear G is
G K_m (V - K_m G qdot) / R. Choosing K_m = km, G = Kg and the effective resistance

    R' = Rm km / (eta_g eta_m kt)

gives G K_m / R' = eta_g eta_m kt Kg / Rm = Am (torque per volt) and G^2 K_m^2 / R' = Am km Kg = B_emf
(back-emf damping), so the efficiencies fold exactly into R'. The rotor inertia is the actuator's `armature`,
which MuJoCo reflects by G^2; the gearbox efficiency that Quanser's Jeq applies to it is folded in as
eta_g Jm. An inductance L keeps its electrical time constant L/Rm when given to MuJoCo as `timeconst`
(L' = R' L / Rm).
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from pathlib import Path

from rcbf.core.config import PAPER_K, PAPER_TAU

# The manual's numbers (rcbf.core.datasheet), imported by name for the derivation below and its readers.
from rcbf.core.datasheet import (  # noqa: F401 - re-exported
    AMPLIFIER_RANGE_V,
    BAR_PIVOT_OFFSET_M,
    BAR_WIDTH_M,
    BEQ_MEASURED_NM_S_PER_RAD,
    DISC_HALF_THICKNESS_M,
    ENCODER_CPR,
    ETA_G,
    ETA_M,
    GEAR_HALF_THICKNESS_M,
    INERTIA_TOLERANCE,
    J_ROTOR_KG_M2,
    J_TACH_KG_M2,
    KG,
    KGE_HIGH,
    KGI,
    KM_V_S_PER_RAD,
    KT_NM_PER_A,
    L_BAR_M,
    LM_H,
    LOADS,
    M24_KG,
    M72_KG,
    M120_KG,
    M_BAR_KG,
    M_DISC_KG,
    MOTOR_PEAK_INPUT_V,
    R24_M,
    R72_M,
    R120_M,
    R_DISC_M,
    RM_OHM,
    datasheet_nominal,
    disc_inertia,
    emf_damping,
    gear_inertia,
    load_inertia,
    torque_per_volt,
)

# The MJCF ships inside the package (a link to the repository's models/srv02.xml, copied by `pip install`).
MODEL_PATH = Path(str(importlib.resources.files("rcbf.backends.mujoco").joinpath("srv02.xml")))


PHYSICS_DT_S = 1e-4  # RK4 at 0.1 ms matches the exact ZOH model to 1e-11 rad (README, "The MuJoCo servo")
INTEGRATOR = "RK4"
@dataclass(frozen=True)
class SRV02Params:
    """Every number of the MJCF, and the plant it should identify as.

    Attributes
    ----------
    K, tau : float
        Velocity gain in rad/(V s) and time constant in s the model is tuned to.
    load : str
        Load on the shaft: ``disc``, ``bar`` or ``none``.
    gear : float
        Actuator gear ratio Kg (motor turns per load turn).
    motorconst : float
        dcmotor motor constant km in V s/rad (= N m/A).
    resistance_ohm : float
        dcmotor effective resistance R' = Rm km / (eta_g eta_m kt) in ohm.
    inductance_timeconst_s : float
        dcmotor electrical time constant in s; 0 in the nominal model (algebraic current).
    actuator_armature : float
        Motor-side inertia eta_g s (Jrotor + Jtach) in kg m^2 (MuJoCo multiplies it by gear^2).
    joint_armature : float
        Pinion inertia reflected to the load shaft, Kge^2 J24, in kg m^2.
    damping : float
        Retuned viscous friction Beq on `load_shaft` in N m s / rad.
    rotor_inertia_scale : float
        Factor applied to Jrotor and Jtach; within 1 +- INERTIA_TOLERANCE for a physically admissible model.
    m120, r120, m72, r72, m_disc, r_disc, m_bar, l_bar, w_bar, bar_offset : float
        Geometry with mass of the load-shaft gears and loads, kg and m.
    Am, B_emf, Jeq : float
        Lumped torque per volt (N m/V), back-emf damping (N m s/rad) and inertia (kg m^2), for checks.
    timestep_s : float
        Physics timestep in s; `integrator` the MuJoCo integrator.
    """

    K: float
    tau: float
    load: str
    gear: float
    motorconst: float
    resistance_ohm: float
    inductance_timeconst_s: float
    actuator_armature: float
    joint_armature: float
    damping: float
    rotor_inertia_scale: float
    m120: float
    r120: float
    m72: float
    r72: float
    m_disc: float
    r_disc: float
    m_bar: float
    l_bar: float
    w_bar: float
    bar_offset: float
    Am: float
    B_emf: float
    Jeq: float
    timestep_s: float
    integrator: str

    @property
    def within_datasheet_tolerance(self) -> bool:
        """Whether the retuned rotor inertia is inside the datasheet's +-10 % and Beq is positive."""
        return abs(self.rotor_inertia_scale - 1) <= INERTIA_TOLERANCE and self.damping > 0


def derive_params(K: float = PAPER_K, tau: float = PAPER_TAU, load: str = "disc") -> SRV02Params:
    """Derive the MJCF numbers that make the model identify as K/(s(tau s + 1)).

    Parameters
    ----------
    K : float
        Target velocity gain in rad/(V s).
    tau : float
        Target mechanical time constant in s.
    load : str
        Load present during identification: ``disc`` (default), ``bar`` or ``none``.

    Returns
    -------
    SRV02Params
        Motor constants at datasheet values; Beq and the rotor inertia scale retuned (see module docstring).
    """
    am, b_emf = torque_per_volt(), emf_damping()
    bv = am / K
    jeq = tau * bv
    j_motor_side = jeq - gear_inertia() - load_inertia(load)  # what the rotor + tach must reflect
    scale = j_motor_side / (ETA_G * KG**2 * (J_ROTOR_KG_M2 + J_TACH_KG_M2))
    return SRV02Params(
        K=K,
        tau=tau,
        load=load,
        gear=float(KG),
        motorconst=KM_V_S_PER_RAD,
        resistance_ohm=RM_OHM * KM_V_S_PER_RAD / (ETA_G * ETA_M * KT_NM_PER_A),
        inductance_timeconst_s=0.0,
        actuator_armature=ETA_G * scale * (J_ROTOR_KG_M2 + J_TACH_KG_M2),
        joint_armature=KGE_HIGH**2 * disc_inertia(M24_KG, R24_M),
        damping=bv - b_emf,
        rotor_inertia_scale=scale,
        m120=M120_KG,
        r120=R120_M,
        m72=M72_KG,
        r72=R72_M,
        m_disc=M_DISC_KG,
        r_disc=R_DISC_M,
        m_bar=M_BAR_KG,
        l_bar=L_BAR_M,
        w_bar=BAR_WIDTH_M,
        bar_offset=BAR_PIVOT_OFFSET_M,
        Am=am,
        B_emf=b_emf,
        Jeq=jeq,
        timestep_s=PHYSICS_DT_S,
        integrator=INTEGRATOR,
    )

__all__ = ["MODEL_PATH", "SRV02Params", "datasheet_nominal", "derive_params"]
