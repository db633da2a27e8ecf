"""The Quanser SRV02's datasheet: every number the manual gives (and the few it does not, named as such).

Quanser SRV02 User Manual v1.0 (Tables 3.1-3.3, Sections 2.2.1 and 5) and the lab workbook, high-gear
configuration. These are the servo's data, not a model's: the MuJoCo model derives its numbers from them
(:mod:`rcbf.backends.mujoco.srv02`), the effects size their defaults and bounds by them, the command line warns
at the amplifier's range.
"""

from __future__ import annotations

# --- Quanser SRV02 User Manual v1.0, Table 3.1 (main specifications) ---------------------------------------
RM_OHM = 2.6  # motor armature resistance, +-12 %
LM_H = 0.18e-3  # motor armature inductance
KT_NM_PER_A = 7.68e-3  # current-torque constant, +-12 %
KM_V_S_PER_RAD = 7.68e-3  # back-emf constant, +-12 %
ETA_M = 0.69  # motor efficiency, +-5 %
ETA_G = 0.90  # gearbox efficiency, +-10 %
J_ROTOR_KG_M2 = 3.90e-7  # rotor moment of inertia, +-10 %
J_TACH_KG_M2 = 7.06e-8  # tachometer moment of inertia, +-10 %
INERTIA_TOLERANCE = 0.10  # the +-10 % quoted on J_ROTOR and J_TACH
BEQ_MEASURED_NM_S_PER_RAD = 0.015  # high-gear equivalent viscous damping, "measured" (no tolerance given)
M_BAR_KG = 0.038  # bar load mass
L_BAR_M = 0.1525  # bar load length
M_DISC_KG = 0.04  # disc load mass
R_DISC_M = 0.05  # disc load radius
# --- Table 3.2 (gearhead) -----------------------------------------------------------------------------------
KGI = 14  # internal gearbox ratio
KGE_HIGH = 5  # external gear ratio, high gear (120/24)
KG = KGI * KGE_HIGH  # total gear ratio, 70
M24_KG, R24_M = 0.005, 6.35e-3  # 24-tooth motor pinion
M72_KG, R72_M = 0.030, 0.019  # 72-tooth gear (on the load shaft in high gear, meshes with the pot gear)
M120_KG, R120_M = 0.083, 0.032  # 120-tooth load gear
# --- Section 2.2.1 (DC motor) and Section 5 (wiring) --------------------------------------------------------
MOTOR_PEAK_INPUT_V = 15.0  # "Input 15 V, 3 A peak, 1 A continuous" (Section 2.2.1)
# Section 5 has the amplifier's gain set to 1, so the motor gets the command of the data-acquisition board; the
# boards it lists (Q8-USB, Q2-USB, QPID) output +-10 V (their own specifications, not this manual's).
AMPLIFIER_RANGE_V = 10.0
ENCODER_CPR = 4096  # Table 3.3: encoder resolution in quadrature, counts per revolution
# --- The lab workbook's bar data (not in this manual's Table 3.1) --------------------------------------------
BAR_PIVOT_OFFSET_M = 0.0575  # bar pivot distance from the bar's centre
# --- Not in the manual: geometry for looks only, or an assumption named as such -------------------------
BAR_WIDTH_M = 0.0254  # assumption (1 inch wide); enters the bar inertia m (L^2 + w^2) / 12
DISC_HALF_THICKNESS_M = 0.003  # a cylinder's inertia about its axis does not depend on its thickness
GEAR_HALF_THICKNESS_M = 0.003
LOADS = ("disc", "bar", "none")


def disc_inertia(mass_kg: float, radius_m: float) -> float:
    """Moment of inertia of a solid cylinder about its axis, m r^2 / 2, in kg m^2."""
    return 0.5 * mass_kg * radius_m**2


def load_inertia(load: str) -> float:
    """Load inertia about the shaft in kg m^2: ``disc``, ``bar`` (box on an off-centre pivot) or ``none``."""
    if load == "disc":
        return disc_inertia(M_DISC_KG, R_DISC_M)
    if load == "bar":
        return M_BAR_KG * (L_BAR_M**2 + BAR_WIDTH_M**2) / 12 + M_BAR_KG * BAR_PIVOT_OFFSET_M**2
    if load == "none":
        return 0.0
    raise ValueError(f"load must be one of {', '.join(LOADS)} (got {load!r})")


def torque_per_volt() -> float:
    """Am = eta_g eta_m kt Kg / Rm in N m / V."""
    return ETA_G * ETA_M * KT_NM_PER_A * KG / RM_OHM


def emf_damping() -> float:
    """B_emf = eta_g eta_m kt km Kg^2 / Rm in N m s / rad."""
    return ETA_G * ETA_M * KT_NM_PER_A * KM_V_S_PER_RAD * KG**2 / RM_OHM


def gear_inertia() -> float:
    """Gear-train inertia about the load shaft: J120 + J72 + Kge^2 J24, in kg m^2."""
    return (
        disc_inertia(M120_KG, R120_M)
        + disc_inertia(M72_KG, R72_M)
        + KGE_HIGH**2 * disc_inertia(M24_KG, R24_M)
    )


def datasheet_nominal(load: str = "disc") -> tuple[float, float]:
    """K in rad/(V s) and tau in s from the datasheet values alone (Beq = 0.015, datasheet inertias)."""
    bv = BEQ_MEASURED_NM_S_PER_RAD + emf_damping()
    jeq = ETA_G * KG**2 * (J_ROTOR_KG_M2 + J_TACH_KG_M2) + gear_inertia() + load_inertia(load)
    return torque_per_volt() / bv, jeq / bv


__all__ = [
    "AMPLIFIER_RANGE_V", "BAR_PIVOT_OFFSET_M", "BAR_WIDTH_M", "BEQ_MEASURED_NM_S_PER_RAD", "DISC_HALF_THICKNESS_M",
    "ENCODER_CPR", "ETA_G", "ETA_M", "GEAR_HALF_THICKNESS_M", "INERTIA_TOLERANCE", "J_ROTOR_KG_M2", "J_TACH_KG_M2",
    "KG", "KGE_HIGH", "KGI", "KM_V_S_PER_RAD", "KT_NM_PER_A", "LM_H", "LOADS", "L_BAR_M", "M120_KG", "M24_KG",
    "M72_KG", "MOTOR_PEAK_INPUT_V", "M_BAR_KG", "M_DISC_KG", "R120_M", "R24_M", "R72_M", "RM_OHM", "R_DISC_M",
    "datasheet_nominal", "disc_inertia", "emf_damping", "gear_inertia", "load_inertia", "torque_per_volt",
]
