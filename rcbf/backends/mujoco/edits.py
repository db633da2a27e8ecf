"""Edits of the SRV02 MJCF for the unmodelled effects (inductance, friction, cogging, backlash, compliance, ...)."""

from __future__ import annotations

import math

import mujoco

from rcbf.backends.mujoco import srv02 as P  # the load geometry, R' and Jeq come from the derivation
from rcbf.backends.mujoco.config import (
    EFFECT_NEUTRAL,
    MESH_CONTACT_TIMECONST_S,
    MESH_DAMPING_RATIO,
    MESH_JOINT,
    MujocoConfig,
)
from rcbf.backends.mujoco.mjcf import load_geoms
from rcbf.core.config import ConfigError


def _motor(spec: mujoco.MjSpec, config: MujocoConfig, params: P.SRV02Params) -> None:
    """inductance_H, cogging_Nm: the dcmotor block re-set.

    With the model's own R' and km (a calibrated MJCF's amplifier gain lives in them: rcbf calibrate writes
    K_scale as km/k, R'/k^2), its own inductance or cogging where the effect does not set one; inductance as a
    time constant keeps L/Rm physical. Both effects re-set the whole block, so applying it twice changes nothing.
    """
    motor = spec.actuator("motor")
    resistance, motorconst = _dcmotor_constants(motor, params)
    own_timeconst = float(motor.dynprm[0]) if motor.dyntype == mujoco.mjtDyn.mjDYN_DCMOTOR else 0.0
    own_cogging = list(motor.biasprm[:3]) if motor.biastype == mujoco.mjtBias.mjBIAS_DCMOTOR else [0.0] * 3
    inductance, cogging_nm = config.effect("inductance_H"), config.effect("cogging_Nm")
    timeconst = float(inductance) / P.RM_OHM if inductance != EFFECT_NEUTRAL["inductance_H"] else own_timeconst
    cogging = ([float(cogging_nm), float(config.effects.get("cogging_poles", 4)), 0.0]
               if cogging_nm != EFFECT_NEUTRAL["cogging_Nm"] else [float(x) for x in own_cogging])
    motor.set_to_dcmotor(motorconst=[motorconst, motorconst], resistance=resistance,
                         inductance=[0.0, timeconst], cogging=cogging)


def _coulomb(spec: mujoco.MjSpec, config: MujocoConfig, params: P.SRV02Params) -> None:
    """coulomb_Nm: MuJoCo's friction loss on the load shaft."""
    spec.joint("load_shaft").frictionloss = float(config.effect("coulomb_Nm"))


def _tau_scale(spec: mujoco.MjSpec, config: MujocoConfig, params: P.SRV02Params) -> None:
    """tau_scale: tau -> tau_scale tau at unchanged K; the rotor inertia takes the change (tau_scale - 1) Jeq."""
    scale = float(config.effect("tau_scale"))
    motor = spec.actuator("motor")
    motor.armature = motor.armature + (scale - 1) * params.Jeq / params.gear**2
    if motor.armature <= 0:
        least = 1 - params.actuator_armature * params.gear**2 / params.Jeq
        raise ConfigError(f"--effect tau_scale must be > {least:.3g} (got {scale!r})")


def _load(spec: mujoco.MjSpec, config: MujocoConfig, params: P.SRV02Params) -> None:
    """load: the load body's geoms replaced by the disc's, the bar's or none."""
    _replace_load(spec, load_geoms(params, str(config.effect("load"))))


def _mesh(spec: mujoco.MjSpec, config: MujocoConfig, params: P.SRV02Params) -> None:
    """backlash_rad, gear_stiffness_Nm_per_rad: a hinge between gear output and load, with the mesh spring and
    damping and the play as a stiff joint limit (added once for both effects)."""
    if any(j.name == MESH_JOINT for j in spec.joints):
        return
    mesh = spec.body("load").add_joint()
    mesh.name, mesh.type, mesh.axis = MESH_JOINT, mujoco.mjtJoint.mjJNT_HINGE, [0.0, 0.0, 1.0]
    stiffness = float(config.effect("gear_stiffness_Nm_per_rad"))
    mesh.stiffness = [stiffness, 0.0, 0.0] if math.isfinite(stiffness) else [0.0, 0.0, 0.0]
    if math.isfinite(stiffness):
        # Structural damping of the mesh (estimate): damping ratio MESH_DAMPING_RATIO of the load-on-spring
        # mode, c = 2 zeta sqrt(k J_load). An undamped spring rings forever at its resonance.
        load = str(config.effect("load"))
        j_load = P.load_inertia("disc" if load == "nominal" else load)
        damping = 2 * MESH_DAMPING_RATIO * math.sqrt(stiffness * j_load)
        mesh.damping = [damping, 0.0, 0.0]
    play = float(config.effect("backlash_rad"))
    if play > 0:  # total play, centred; the tooth contact is a stiff joint limit (MESH_CONTACT_TIMECONST_S)
        mesh.limited, mesh.range = mujoco.mjtLimited.mjLIMITED_TRUE, [-play / 2, play / 2]
        mesh.solref_limit = [MESH_CONTACT_TIMECONST_S, 1.0]
    elif not math.isfinite(stiffness):
        raise ConfigError("--effect gear_stiffness_Nm_per_rad must be finite, or give backlash_rad > 0")


# The edit each model effect makes, by its record's name (rcbf.backends.mujoco.effects), in the order applied.
# K_scale is not an edit of the model: the backend scales the voltage it applies (MujocoBackend.step).
MODEL_EDITS = {
    "inductance_H": _motor,
    "cogging_Nm": _motor,
    "coulomb_Nm": _coulomb,
    "tau_scale": _tau_scale,
    "load": _load,
    "backlash_rad": _mesh,
    "gear_stiffness_Nm_per_rad": _mesh,
}
APPLIED_WHILE_STEPPING = ("K_scale",)


def apply_effects(spec: mujoco.MjSpec, config: MujocoConfig) -> None:
    """Edit `spec` for each non-neutral effect of `config`; neutral effects leave it untouched."""
    params = P.derive_params()
    for name, edit in MODEL_EDITS.items():
        if config.effect(name) != EFFECT_NEUTRAL[name]:
            edit(spec, config, params)


def _dcmotor_constants(motor, params) -> tuple[float, float]:
    """(R', km) of the ``motor`` actuator when it is a dcmotor, else the datasheet's (srv02.derive_params)."""
    if motor.gaintype == mujoco.mjtGain.mjGAIN_DCMOTOR and motor.gainprm[0] > 0 and motor.gainprm[1] > 0:
        return float(motor.gainprm[0]), float(motor.gainprm[1])
    return float(params.resistance_ohm), float(params.motorconst)


def _replace_load(spec: mujoco.MjSpec, geoms: list[dict[str, str]]) -> None:
    body = spec.body("load")
    for geom in list(body.geoms):
        spec.delete(geom)
    for attrs in geoms:
        geom = body.add_geom()
        geom.name = attrs["name"]
        geom.type = getattr(mujoco.mjtGeom, f"mjGEOM_{attrs['type'].upper()}")
        size = [float(x) for x in attrs["size"].split()]
        geom.size = size + [0.0] * (3 - len(size))
        geom.pos = [float(x) for x in attrs["pos"].split()]
        geom.mass = float(attrs["mass"])
        geom.contype = 0
        geom.conaffinity = 0
