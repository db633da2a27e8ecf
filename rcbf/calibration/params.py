"""The MJCF parameters a calibration can fit: name, unit, where it lives in the model, its start and bounds.

Each parameter is one record (:class:`CalibParam`): how to read its value from a model (the start of a fit),
how to write a value into a model spec, its box bounds and a typical scale (the unit the optimiser steps in).

========================  ==========  ==================================================================
name                      unit        in the MJCF
========================  ==========  ==================================================================
``J_load``                kg m^2      the load body's inertia about the shaft (its geoms' masses scaled)
``J_rotor``               kg m^2      the motor-side rotor inertia, the ``motor`` actuator's armature
                                      (reflected to the load by gear^2)
``damping``               N m s/rad   viscous friction Beq on the ``load_shaft`` hinge
``coulomb``               N m         Coulomb friction on ``load_shaft`` (``frictionloss``)
``K_scale``               1           the amplifier's gain relative to the start model: a voltage factor k
                                      written into the dcmotor exactly as motorconst km/k, resistance R/k^2
                                      (torque per volt x k, back-emf damping unchanged)
``backlash``              rad         total play of the ``gear_mesh`` hinge between gear train and load
``gear_stiffness``        N m/rad     stiffness of ``gear_mesh`` (the load on the gear's compliance)
``delay``                 s           pure input delay, the ``motor`` actuator's ``delay``
========================  ==========  ==================================================================

Starts: the start model's value. The shipped model has no Coulomb friction, play, compliance or delay; Coulomb
friction and delay start at its zero, while backlash and stiffness (zero play and a rigid mesh are a different
model structure, not a small value) start at rcbf's realistic defaults (``rcbf effects``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco

from rcbf.backends.mujoco import srv02
from rcbf.backends.mujoco.config import (
    MESH_CONTACT_TIMECONST_S,
    MESH_DAMPING_RATIO,
    MESH_JOINT,
)
from rcbf.backends.mujoco.lumped import load_inertia_about_shaft, lumped_of_model  # noqa: F401 - re-exported
from rcbf.core.config import PAPER_TS, ConfigError
from rcbf.parts.effects import EFFECTS

# Bounds, as multiples of the start value (inertias, damping, stiffness) or absolute (the rest). They are wide:
# the datasheet quotes +-10 % on the inertias and +-12 % on the motor constants; a bolted-on load can be many
# times the disc.
INERTIA_RANGE = (0.1, 10.0)
DAMPING_RANGE = (0.0, 10.0)
STIFFNESS_RANGE = (0.02, 50.0)
K_SCALE_RANGE = (0.5, 2.0)
MAX_DEADZONE_V = 2.0  # Coulomb friction up to the torque of a 2 V dead zone (public SRV02 data: 0.07-0.28 V)
MAX_BACKLASH_RAD = math.radians(5.0)
MAX_DELAY_SAMPLES = 4  # input delay up to 4 control periods
# Delay history kept by the written actuator: enough samples for the delay at a physics step this fine.
FINEST_PHYSICS_DT_S = 1e-5


@dataclass(frozen=True)
class CalibParam:
    """One fittable parameter of the MJCF.

    Attributes
    ----------
    name, unit, doc : what it is, for the report.
    read : the value in a compiled model and its spec (the start of a fit).
    bounds : (lower, upper) given the start value and the model's torque per volt (N m/V).
    scale : a typical magnitude given the start (the optimiser's unit; never 0).
    default : the start used when the model lacks the feature (None: the model's value).
    """

    name: str
    unit: str
    doc: str
    read: Callable[[mujoco.MjSpec, mujoco.MjModel], float]
    bounds: Callable[[float, float], tuple[float, float]]
    scale: Callable[[float], float]
    default: float | None = None


def _mesh(spec: mujoco.MjSpec):
    for j in spec.joints:
        if j.name == MESH_JOINT:
            return j
    return None


def _read_backlash(spec: mujoco.MjSpec, model: mujoco.MjModel) -> float:
    import mujoco

    mesh = _mesh(spec)
    if mesh is None or mesh.limited == mujoco.mjtLimited.mjLIMITED_FALSE or mesh.range[1] <= mesh.range[0]:
        return 0.0
    return float(mesh.range[1] - mesh.range[0])


def _read_stiffness(spec: mujoco.MjSpec, model: mujoco.MjModel) -> float:
    mesh = _mesh(spec)
    return float(mesh.stiffness[0]) if mesh is not None and mesh.stiffness[0] > 0 else math.inf


def _am_per_volt(model: mujoco.MjModel) -> float:
    """Torque per volt at the load shaft of the model's dcmotor: gear km / R."""
    act = model.actuator("motor")
    resistance, km = float(act.gainprm[0]), float(act.gainprm[1])
    return float(act.gear[0]) * km / resistance


def _rel(lo_hi: tuple[float, float]) -> Callable[[float, float], tuple[float, float]]:
    return lambda start, am: (lo_hi[0] * start, lo_hi[1] * start)


_COULOMB_TYPICAL_NM = float(EFFECTS["coulomb_Nm"].default)
_BACKLASH_DEFAULT = float(EFFECTS["backlash_rad"].default)
_STIFFNESS_DEFAULT = float(EFFECTS["gear_stiffness_Nm_per_rad"].default)

PARAMS: dict[str, CalibParam] = {
    p.name: p
    for p in (
        CalibParam("J_load", "kg m^2", "load inertia about the shaft",
                   lambda s, m: load_inertia_about_shaft(m), _rel(INERTIA_RANGE), lambda v: v),
        CalibParam("J_rotor", "kg m^2", "rotor inertia (motor side; x gear^2 at the load)",
                   lambda s, m: float(m.actuator_armature[m.actuator("motor").id]),
                   _rel(INERTIA_RANGE), lambda v: v),
        CalibParam("damping", "N m s/rad", "viscous friction on the load shaft",
                   lambda s, m: float(m.joint("load_shaft").damping[0]), _rel(DAMPING_RANGE), lambda v: v),
        CalibParam("coulomb", "N m", "Coulomb friction on the load shaft",
                   lambda s, m: float(m.joint("load_shaft").frictionloss[0]),
                   lambda v, am: (0.0, max(MAX_DEADZONE_V * am, 2 * v)),
                   lambda v: max(v, _COULOMB_TYPICAL_NM)),
        CalibParam("K_scale", "1", "amplifier gain (voltage factor) relative to the start model",
                   lambda s, m: 1.0, lambda v, am: K_SCALE_RANGE, lambda v: 1.0),
        CalibParam("backlash", "rad", "total gear play between gear train and load",
                   _read_backlash, lambda v, am: (0.0, max(MAX_BACKLASH_RAD, 2 * v)),
                   lambda v: max(v, _BACKLASH_DEFAULT), _BACKLASH_DEFAULT),
        CalibParam("gear_stiffness", "N m/rad", "stiffness of the gear mesh",
                   _read_stiffness, _rel(STIFFNESS_RANGE), lambda v: v, _STIFFNESS_DEFAULT),
        CalibParam("delay", "s", "pure input delay",
                   lambda s, m: float(m.actuator_delay[m.actuator("motor").id]),
                   lambda v, am: (0.0, max(MAX_DELAY_SAMPLES * PAPER_TS, 2 * v)), lambda v: max(v, PAPER_TS)),
    )
}


def check_names(names: list[str]) -> list[str]:
    """``--fit`` names, checked: each known, none twice."""
    out: list[str] = []
    for n in names:
        if n not in PARAMS:
            raise ConfigError(f"--fit: unknown parameter {n!r}; allowed: {', '.join(PARAMS)}")
        if n in out:
            raise ConfigError(f"--fit: {n} given twice; give it once")
        out.append(n)
    if not out:
        raise ConfigError(f"--fit needs at least one parameter of {', '.join(PARAMS)}")
    return out


def load_spec(path: str) -> mujoco.MjSpec:
    """The MJCF at ``path`` as a spec, with one-line errors."""

    from rcbf.backends.mujoco.backend import _load_spec  # the one home of the model's error messages

    return _load_spec(Path(path))


def read_start(spec: mujoco.MjSpec) -> dict[str, float]:
    """Every parameter's value in the model of ``spec`` (inf stiffness: rigid; 0 backlash: none)."""
    try:
        model = spec.compile()
        model.joint("load_shaft")
        model.actuator("motor")
        model.body("load")
    except KeyError:
        raise ConfigError("the model needs a joint 'load_shaft', an actuator 'motor' and a body 'load'") from None
    values = {name: p.read(spec, model) for name, p in PARAMS.items()}
    values["am_per_volt"] = _am_per_volt(model)  # torque per volt, N m/V: the scale of Coulomb friction's bound
    return values


def start_value(name: str, model_value: float) -> float:
    """Where a fit of ``name`` starts: the model's value, or the default when the model lacks the feature."""
    p = PARAMS[name]
    absent = (name == "backlash" and model_value == 0) or (name == "gear_stiffness" and math.isinf(model_value))
    return float(p.default) if absent and p.default is not None else model_value


def apply_values(spec: mujoco.MjSpec, values: Mapping[str, float], start: Mapping[str, float],
                 with_delay: bool = True) -> None:
    """Write ``values`` (by parameter name) into ``spec``, whose own values are ``start``.

    ``with_delay=False`` leaves the actuator without delay (the calibration's replay shifts the input itself).
    """
    if "J_load" in values and start["J_load"] > 0:
        factor = values["J_load"] / start["J_load"]
        body = spec.body("load")
        if body.explicitinertial:
            body.mass *= factor
            body.inertia = [x * factor for x in body.inertia]
        for geom in body.geoms:
            geom.mass = geom.mass * factor
    elif "J_load" in values and values["J_load"] != start["J_load"]:
        raise ConfigError("J_load: the model's load body has no mass to scale (load none?)")
    act = spec.actuator("motor")
    if "J_rotor" in values:
        act.armature = float(values["J_rotor"])
    joint = spec.joint("load_shaft")
    if "damping" in values:
        joint.damping = [float(values["damping"]), *list(joint.damping)[1:]]
    if "coulomb" in values:
        joint.frictionloss = float(values["coulomb"])
    if "K_scale" in values and values["K_scale"] != 1.0:
        # A voltage factor k in a dcmotor: torque gear km (k V - km gear w) / R = gear (km/k) (V - (km/k) gear w)
        # / (R/k^2): the torque per volt grows by k, the back-emf damping gear^2 km^2 / R is unchanged.
        k = float(values["K_scale"])
        gain = list(act.gainprm)
        gain[0], gain[1] = gain[0] / k**2, gain[1] / k
        act.gainprm = gain
    backlash = values.get("backlash", start["backlash"])
    stiffness = values.get("gear_stiffness", start["gear_stiffness"])
    if backlash > 0 or math.isfinite(stiffness):
        _set_mesh(spec, backlash, stiffness)
    if with_delay:
        delay = float(values.get("delay", start["delay"]))
        act.delay = delay
        if delay > 0:
            # rcbf's MuJoCo backend takes this delay out of the model and applies it as a pure delay of the
            # held voltage, as the calibration's replay fitted it (rcbf.backends.mujoco.backend.InputDelay).
            # For other tools: MuJoCo keeps nsample past controls, interpolated linearly (a continuous delay,
            # though MuJoCo reads it at each RK4 stage, so a held voltage's edges enter up to a step early).
            act.nsample = int(math.ceil(delay / FINEST_PHYSICS_DT_S)) + 2
            act.interp = 1
    else:
        act.delay = 0.0
        act.nsample = 0


def _set_mesh(spec: mujoco.MjSpec, backlash: float, stiffness: float) -> None:
    """Add (or update) the ``gear_mesh`` hinge as rcbf.backends.mujoco.edits does for the effects."""
    import mujoco

    mesh = _mesh(spec)
    if mesh is None:
        mesh = spec.body("load").add_joint()
        mesh.name, mesh.type, mesh.axis = MESH_JOINT, mujoco.mjtJoint.mjJNT_HINGE, [0.0, 0.0, 1.0]
    if math.isfinite(stiffness):
        mesh.stiffness = [stiffness, 0.0, 0.0]
        # Structural damping of the mesh as the backend's gear_stiffness effect writes it (edits.py): damping
        # ratio MESH_DAMPING_RATIO of the mode of the nominal disc on the spring, so that a calibrated stiffness
        # and --effect gear_stiffness_Nm_per_rad of the same value are the same mesh. (With the model's own
        # load instead, a 1.4x load fitted a 5 N m/rad mesh's data with damping 1.6 % high, outside its interval.)
        j_disc = srv02.load_inertia("disc")
        mesh.damping = [2 * MESH_DAMPING_RATIO * math.sqrt(stiffness * j_disc), 0.0, 0.0]
    else:
        mesh.stiffness = [0.0, 0.0, 0.0]
        mesh.damping = [0.0, 0.0, 0.0]
    if backlash > 0:
        mesh.limited, mesh.range = mujoco.mjtLimited.mjLIMITED_TRUE, [-backlash / 2, backlash / 2]
        mesh.solref_limit = [MESH_CONTACT_TIMECONST_S, 1.0]
    else:
        mesh.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        if not math.isfinite(stiffness):
            raise ConfigError("gear_stiffness must be finite, or backlash > 0")


__all__ = ["PARAMS", "CalibParam", "apply_values", "check_names", "full_precision_xml", "load_inertia_about_shaft",
           "lumped_plant", "read_start", "write_model",
           "start_value"]


def write_model(path: str | Path, model_path: str | Path, values: Mapping[str, float]) -> Path:
    """Write the MJCF at ``model_path`` with ``values`` (by parameter name) to ``path``, atomically."""
    from rcbf.views.files import atomic_path

    spec = load_spec(str(model_path))
    start = read_start(spec)
    apply_values(spec, values, start, with_delay=True)
    xml = full_precision_xml(spec)
    comment = "<!-- Calibrated by rcbf calibrate from " + Path(model_path).name + ": " + ", ".join(
        f"{k}={v:.6g}" for k, v in values.items()) + " -->\n"
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(comment + xml)
    return Path(path)


# The MJCF elements whose numbers full_precision_xml restores, by tag: how to find the spec's element of a name.
_FINDERS = {"body": "body", "joint": "joint", "geom": "geom", "site": "site",
            **{tag: "actuator" for tag in ("general", "motor", "position", "velocity", "damper", "dcmotor")}}


def full_precision_xml(spec: mujoco.MjSpec) -> str:
    """``spec.to_xml()`` with the numbers of its named elements written to full precision.

    MuJoCo's writer keeps 6 significant digits, so a twin written from a fit would be ~1e-6 relative off the
    values fitted, and off every number of the model it came from. For each named body, joint, geom, site and
    actuator (and a body's ``inertial``), each number of an attribute that the spec's element has under the same
    name is replaced by the spec's own value (the shortest repr that reads back exactly) where the two agree to
    the writer's digits; anything else is left as written.
    """
    import xml.etree.ElementTree as ET

    root = ET.fromstring(spec.to_xml())

    def restore(element, obj, attrs=None) -> None:
        for attr, text in element.attrib.items():
            name = (attrs or {}).get(attr, attr)
            try:
                raw = np.asarray(getattr(obj, name))
                tokens = text.split()
                numbers = [float(t) for t in tokens]
            except (AttributeError, TypeError, ValueError):
                continue
            if raw.dtype != np.float64:  # float32 (rgba) and integer fields are written as they are
                continue
            vector = np.atleast_1d(raw)
            for i, x in enumerate(numbers[: vector.size]):
                v = float(vector[i])
                if math.isfinite(v) and x != v and math.isclose(x, v, rel_tol=1e-5, abs_tol=0.0):
                    tokens[i] = repr(v)
            element.set(attr, " ".join(tokens))

    for element in root.iter():
        kind, name = _FINDERS.get(element.tag), element.get("name")
        if kind is None or not name:
            continue
        try:
            obj = getattr(spec, kind)(name)
        except (KeyError, ValueError):
            continue
        if obj is None:
            continue
        restore(element, obj)
        inertial = element.find("inertial") if kind == "body" else None
        if inertial is not None:
            restore(inertial, obj, {"diaginertia": "inertia", "pos": "ipos", "quat": "iquat"})
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def lumped_plant(model_path: str | Path):
    """K = Am/Bv and tau = Jeq/Bv of an MJCF's rigid drive (Coulomb friction, play and delay left out)."""
    from rcbf.core.config import PlantParams

    K, tau = lumped_of_model(load_spec(str(model_path)).compile())
    return PlantParams(K=K, tau=tau)
