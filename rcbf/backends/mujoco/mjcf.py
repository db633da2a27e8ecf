"""The MJCF of the SRV02 written from the derived parameters (:mod:`.srv02`), and checked against them."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from rcbf.backends.mujoco.srv02 import (
    DISC_HALF_THICKNESS_M,
    GEAR_HALF_THICKNESS_M,
    LOADS,
    MODEL_PATH,
    R24_M,
    R120_M,
    SRV02Params,
    derive_params,
)

# Static frame geometry is for looks only (static bodies do not enter the dynamics); sizes are estimates.
BASE_HALF_M = (0.075, 0.05, 0.004)  # base plate half-extents
FRAME_HEIGHT_M = 0.09  # top plate height above the base
MOTOR_HALF_LENGTH_M, MOTOR_RADIUS_M = 0.03, 0.0185  # motor can, hanging below the top plate
GEARBOX_HALF_LENGTH_M = 0.012  # internal planetary gearbox housing, same radius as the can
SHAFT_RADIUS_M, SHAFT_HALF_LENGTH_M = 0.003, 0.02  # output shaft; no datasheet mass, so massless (visual)


def _num(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def load_geoms(params: SRV02Params, load: str | None = None) -> list[dict[str, str]]:
    """MJCF attributes of the load body's geoms for `load` (default ``params.load``); empty for ``none``."""
    load = params.load if load is None else load
    if load == "disc":
        return [
            dict(
                name="disc",
                type="cylinder",
                size=_num(params.r_disc, DISC_HALF_THICKNESS_M),
                pos=_num(0, 0, DISC_HALF_THICKNESS_M),
                mass=_num(params.m_disc),
                rgba="0.2 0.2 0.2 1",
            )
        ]
    if load == "bar":
        return [
            dict(
                name="bar",
                type="box",
                size=_num(params.l_bar / 2, params.w_bar / 2, DISC_HALF_THICKNESS_M),
                pos=_num(params.bar_offset, 0, DISC_HALF_THICKNESS_M),
                mass=_num(params.m_bar),
                rgba="0.7 0.7 0.75 1",
            )
        ]
    if load == "none":
        return []
    raise ValueError(f"load must be one of {', '.join(LOADS)} (got {load!r})")


def model_xml(params: SRV02Params | None = None) -> str:
    """The SRV02 MJCF for `params` (default: :func:`derive_params`) as a string.

    Bodies: ``base`` (frame), ``motor`` (can and 24-tooth pinion, static), ``gearbox`` (housing, static),
    ``gear_output`` (hinge ``load_shaft`` about z, 120- and 72-tooth gears, output shaft) and ``load`` (welded
    to ``gear_output``, no joint: the nominal join is rigid and exact). Actuator ``motor``: dcmotor in V.
    """
    p = params or derive_params()
    root = ET.Element("mujoco", model="srv02")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    # The load shaft is vertical: gravity has no moment about z, so theta does not feel it.
    option = ET.SubElement(
        root, "option", timestep=_num(p.timestep_s), integrator=p.integrator, gravity="0 0 -9.81"
    )
    ET.SubElement(option, "flag", contact="disable")  # nothing touches: skip collision detection (speed)
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", contype="0", conaffinity="0")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="sun", pos="0 0 1", dir="0 0 -1")
    base = ET.SubElement(world, "body", name="base")
    ET.SubElement(
        base,
        "geom",
        name="base_plate",
        type="box",
        size=_num(*BASE_HALF_M),
        pos=_num(0, 0, BASE_HALF_M[2]),
        rgba="0.15 0.15 0.6 1",
    )
    ET.SubElement(
        base,
        "geom",
        name="top_plate",
        type="box",
        size=_num(*BASE_HALF_M),
        pos=_num(0, 0, FRAME_HEIGHT_M),
        rgba="0.15 0.15 0.6 1",
    )
    for side in (-1, 1):
        ET.SubElement(
            base,
            "geom",
            name=f"post_{'lr'[side > 0]}",
            type="cylinder",
            size=_num(BASE_HALF_M[2], FRAME_HEIGHT_M / 2),
            pos=_num(side * (BASE_HALF_M[0] - BASE_HALF_M[2]), 0, FRAME_HEIGHT_M / 2),
            rgba="0.7 0.7 0.7 1",
        )
    motor_x = -(
        R24_M + R120_M
    )  # motor shaft sits one pinion-to-load-gear centre distance from the load shaft
    top = FRAME_HEIGHT_M + BASE_HALF_M[2]
    motor = ET.SubElement(base, "body", name="motor", pos=_num(motor_x, 0, FRAME_HEIGHT_M - BASE_HALF_M[2]))
    ET.SubElement(
        motor,
        "geom",
        name="motor_can",
        type="cylinder",
        size=_num(MOTOR_RADIUS_M, MOTOR_HALF_LENGTH_M),
        pos=_num(0, 0, -2 * GEARBOX_HALF_LENGTH_M - MOTOR_HALF_LENGTH_M),
        rgba="0.6 0.6 0.6 1",
    )
    gearbox = ET.SubElement(motor, "body", name="gearbox")
    ET.SubElement(
        gearbox,
        "geom",
        name="gearbox_housing",
        type="cylinder",
        size=_num(MOTOR_RADIUS_M, GEARBOX_HALF_LENGTH_M),
        pos=_num(0, 0, -GEARBOX_HALF_LENGTH_M),
        rgba="0.5 0.5 0.5 1",
    )
    # The pinion turns at Kge x the load speed: its inertia is the load joint's armature, its geom massless.
    ET.SubElement(
        gearbox,
        "geom",
        name="gear24",
        type="cylinder",
        size=_num(R24_M, GEAR_HALF_THICKNESS_M),
        pos=_num(0, 0, BASE_HALF_M[2] + GEAR_HALF_THICKNESS_M),
        mass="0.0",
        rgba="0.8 0.7 0.3 1",
    )
    output = ET.SubElement(base, "body", name="gear_output", pos=_num(0, 0, top))
    ET.SubElement(
        output,
        "joint",
        name="load_shaft",
        type="hinge",
        axis="0 0 1",
        damping=_num(p.damping),
        armature=_num(p.joint_armature),
    )
    ET.SubElement(
        output,
        "geom",
        name="gear120",
        type="cylinder",
        size=_num(p.r120, GEAR_HALF_THICKNESS_M),
        pos=_num(0, 0, GEAR_HALF_THICKNESS_M),
        mass=_num(p.m120),
        rgba="0.8 0.7 0.3 1",
    )
    ET.SubElement(
        output,
        "geom",
        name="gear72",
        type="cylinder",
        size=_num(p.r72, GEAR_HALF_THICKNESS_M),
        pos=_num(0, 0, 3 * GEAR_HALF_THICKNESS_M),
        mass=_num(p.m72),
        rgba="0.8 0.7 0.3 1",
    )
    ET.SubElement(
        output,
        "geom",
        name="output_shaft",
        type="cylinder",
        size=_num(SHAFT_RADIUS_M, SHAFT_HALF_LENGTH_M),
        pos=_num(0, 0, SHAFT_HALF_LENGTH_M),
        mass="0.0",
        rgba="0.9 0.9 0.9 1",
    )
    load = ET.SubElement(output, "body", name="load", pos=_num(0, 0, 2 * SHAFT_HALF_LENGTH_M))
    for attrs in load_geoms(p):
        ET.SubElement(load, "geom", attrs)
    # A white tick on the load so its rotation shows in the viewer; a site has no mass, so no dynamics change.
    ET.SubElement(
        load, "site", name="load_marker", type="box", size=_num(0.012, 0.003, 0.001),
        pos=_num(0.03, 0, 2 * DISC_HALF_THICKNESS_M), rgba="1 1 1 1",
    )
    actuators = ET.SubElement(root, "actuator")
    ET.SubElement(
        actuators,
        "dcmotor",
        name="motor",
        joint="load_shaft",
        gear=_num(p.gear),
        motorconst=_num(p.motorconst, p.motorconst),
        resistance=_num(p.resistance_ohm),
        inductance=_num(0, p.inductance_timeconst_s),
        armature=_num(p.actuator_armature),
        ctrllimited="false",
    )
    sensors = ET.SubElement(root, "sensor")
    ET.SubElement(sensors, "jointpos", name="theta", joint="load_shaft")
    ET.SubElement(sensors, "jointvel", name="omega", joint="load_shaft")
    ET.indent(root)
    header = "<!-- Generated by rcbf.backends.mujoco.mjcf.write_model from SRV02 datasheet values; do not edit. -->\n"
    return header + ET.tostring(root, encoding="unicode") + "\n"


def write_model(path: str | Path = MODEL_PATH, params: SRV02Params | None = None) -> Path:
    """Write the MJCF derived from `params` (default: :func:`derive_params`) to `path` and return the path."""
    path = Path(path)
    path.write_text(model_xml(params or derive_params()))
    return path


def check_model(path: str | Path = MODEL_PATH, params: SRV02Params | None = None) -> list[str]:
    """Differences between the MJCF at `path` and the derivation, one line each; empty when they agree."""
    expected = ET.fromstring(model_xml(params or derive_params()))
    try:
        actual = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        return [f"{path}: cannot read ({exc})"]
    return _diff(expected, actual, expected.tag)


def _diff(expected: ET.Element, actual: ET.Element, where: str) -> list[str]:
    out: list[str] = []
    if expected.tag != actual.tag:
        return [f"{where}: element <{actual.tag}> where the derivation has <{expected.tag}>"]
    for key in sorted(set(expected.attrib) | set(actual.attrib)):
        e, a = expected.attrib.get(key), actual.attrib.get(key)
        if e != a and not _same_numbers(e, a):
            out.append(f"{where}@{key}: file has {a!r}, derivation gives {e!r}")
    if len(expected) != len(actual):
        out.append(f"{where}: {len(actual)} child elements, derivation has {len(expected)}")
    for i, (ce, ca) in enumerate(zip(expected, actual, strict=False)):
        out.extend(_diff(ce, ca, f"{where}/{ce.tag}[{ce.attrib.get('name', i)}]"))
    return out


def _same_numbers(e: str | None, a: str | None) -> bool:
    if e is None or a is None:
        return False
    try:
        ve, va = [float(x) for x in e.split()], [float(x) for x in a.split()]
    except ValueError:
        return False
    return len(ve) == len(va) and all(
        math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-15) for x, y in zip(ve, va, strict=True)
    )


__all__ = ["check_model", "load_geoms", "model_xml", "write_model"]
