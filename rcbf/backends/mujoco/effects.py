"""The effects the MuJoCo backend edits its model for: one record each (:class:`~rcbf.core.effect_spec.EffectSpec`).

Their defaults and upper bounds are derived from the SRV02 datasheet (:mod:`rcbf.backends.mujoco.srv02`); how the
model is edited for each is in :mod:`rcbf.backends.mujoco.edits`. The plant effects ``K_scale`` and ``tau_scale``
(:data:`rcbf.core.effect_spec.PLANT_EFFECTS`) are edits of this model too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

from rcbf.core.datasheet import (
    KT_NM_PER_A,
    LM_H,
    LOADS,
    MOTOR_PEAK_INPUT_V,
    RM_OHM,
    load_inertia,
    torque_per_volt,
)
from rcbf.core.effect_spec import PLANT_EFFECTS, EffectSpec

LOAD_CHOICES = ("nominal", *LOADS)  # "nominal": the load the MJCF has
# Coulomb friction: public measurements of SRV02 dead zones are 0.07-0.28 V (not in the manual); we take the middle,
# 0.15 V, and convert to load-shaft torque with the actuator gain Am = eta_g eta_m kt Kg / Rm (datasheet).
DEADZONE_V = 0.15
AM_NM_PER_V = torque_per_volt()
# Cogging (estimate): 1 % of the motor's stall torque at the nominal 6 V, kt Vnom / Rm, at the motor shaft.
COGGING_FRACTION, V_NOMINAL = 0.01, 6.0
COGGING_NM = COGGING_FRACTION * KT_NM_PER_A * V_NOMINAL / RM_OHM
# Gear compliance (estimate): puts the load-on-gear resonance sqrt(k/J_disc) at 100 Hz, half the sample rate.
COMPLIANCE_RESONANCE_HZ = 100.0
STIFFNESS_NM_PER_RAD = load_inertia("disc") * (2 * math.pi * COMPLIANCE_RESONANCE_HZ) ** 2

# --- the largest value of each effect that still describes a servo that moves (beyond: refused) ---
# Friction the motor cannot overcome at its peak rating freezes the shaft: the stall torque at 15 V, at the load
# shaft Am V_peak (Coulomb) and at the motor shaft kt V_peak / Rm (cogging).
MAX_COULOMB_NM = AM_NM_PER_V * MOTOR_PEAK_INPUT_V
MAX_COGGING_NM = KT_NM_PER_A * MOTOR_PEAK_INPUT_V / RM_OHM
MAX_ANGLE_EFFECT_RAD = math.pi  # backlash (or angle noise) of half a turn is no gear's (or sensor's)
MAX_INDUCTANCE_H = 1.0  # L/Rm = 0.38 s, 14 times the mechanical time constant: no servo motor's
_STALL = f"the motor's stall torque at its {MOTOR_PEAK_INPUT_V:g} V peak rating"

MODEL_EFFECTS = (
    EffectSpec("inductance_H", "H", 0.0, LM_H, "model", "SRV02 manual Table 3.1: Lm = 0.18 mH",
               high=MAX_INDUCTANCE_H, high_reason="L/Rm would be 14x the mechanical time constant", label="L"),
    EffectSpec("coulomb_Nm", "N m", 0.0, DEADZONE_V * AM_NM_PER_V, "model",
               "estimate: 0.15 V dead zone (public SRV02 measurements 0.07-0.28 V) x Am",
               high=MAX_COULOMB_NM, high_reason=f"{_STALL}, at the load shaft: beyond it the shaft never moves",
               label="coulomb"),
    EffectSpec("backlash_rad", "rad", 0.0, math.radians(0.25), "model",
               "estimate: not in the manual; a fraction of a degree of total play is typical of spur gearing",
               high=MAX_ANGLE_EFFECT_RAD, high_reason="half a turn of play", label="backlash"),
    EffectSpec("gear_stiffness_Nm_per_rad", "N m/rad", math.inf, STIFFNESS_NM_PER_RAD, "model",
               "estimate: puts the load-on-gear resonance at 100 Hz with the disc", low_inclusive=False,
               high_reason="rigid", label="k_gear", grows="down"),
    EffectSpec("cogging_Nm", "N m", 0.0, COGGING_NM, "model", "estimate: 1 % of the motor's 6 V stall torque",
               high=MAX_COGGING_NM, high_reason=f"{_STALL}: beyond it the shaft never moves", label="cogging"),
    EffectSpec("load", "-", "nominal", "bar", "model", "SRV02 manual: disc or bar inertial load", str,
               choices=LOAD_CHOICES, label="load"),
)
# Every effect the backend edits its model for, by name (the model effects and the plant's K_scale, tau_scale).
EDITS: Mapping[str, EffectSpec] = MappingProxyType({s.name: s for s in (*MODEL_EFFECTS, *PLANT_EFFECTS)})
# Each one's neutral value: at it the model is left exactly as the XML has it (bit-for-bit identical runs).
EFFECT_NEUTRAL: Mapping[str, object] = MappingProxyType({name: s.neutral for name, s in EDITS.items()})

__all__ = ["EDITS", "EFFECT_NEUTRAL", "LOAD_CHOICES", "MODEL_EFFECTS"]
