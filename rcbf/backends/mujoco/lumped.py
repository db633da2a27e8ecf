"""The rigid drive of an MJCF, lumped: inertia, damping, actuator gain and electrical time constant.

What the physics step ``auto`` (:mod:`rcbf.backends.mujoco.timestep`) and the design on a calibrated model need
from a model file other than the shipped one, read from the compiled model instead of the datasheet.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rcbf.backends.mujoco.config import MESH_JOINT


@dataclass(frozen=True)
class Drive:
    """The drive of a compiled MJCF turning as one body.

    Attributes
    ----------
    Jeq : the inertia of the whole drive at the load shaft (the mass matrix summed), kg m^2.
    J_load : the ``load`` body's inertia about the shaft, kg m^2.
    Bv : the shaft's viscous damping plus the back-EMF's Kg^2 km^2 / R', N m s/rad.
    Am : the actuator's torque per volt at the load shaft, Kg km / R', N m/V.
    electrical_s : the dcmotor's own inductance time constant L/R (0 without one), s.
    mesh_stiffness : the spring of the model's own gear-mesh hinge (a calibrated compliant gear), N m/rad; inf
        without one.
    input_delay_s : the ``motor`` actuator's own input delay (a calibrated twin's), s; 0 without one.
    """

    Jeq: float
    J_load: float
    Bv: float
    Am: float
    electrical_s: float
    mesh_stiffness: float = math.inf
    input_delay_s: float = 0.0

    @property
    def K(self) -> float:
        return self.Am / self.Bv

    @property
    def tau(self) -> float:
        return self.Jeq / self.Bv


def load_inertia_about_shaft(model) -> float:
    """The ``load`` body's moment of inertia about the shaft axis (the body frame's z through its origin)."""
    import mujoco

    b = model.body("load")
    mass = float(b.mass[0])
    if mass == 0:
        return 0.0
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, b.iquat)
    rot = rot.reshape(3, 3)
    inertia = rot @ np.diag(b.inertia) @ rot.T
    x, y = b.ipos[0], b.ipos[1]
    return float(inertia[2, 2] + mass * (x * x + y * y))


def drive_of_model(model) -> Drive:
    """The lumped drive of a compiled model (its ``motor`` actuator a dcmotor or a gain, ``load_shaft``, ``load``)."""
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    act = model.actuator("motor")
    resistance, km, gear = float(act.gainprm[0]), float(act.gainprm[1]), float(act.gear[0])
    b_v = float(model.joint("load_shaft").damping[0]) + gear**2 * km**2 / resistance
    dcmotor = int(act.dyntype[0]) == int(mujoco.mjtDyn.mjDYN_DCMOTOR)
    try:
        k = float(model.joint(MESH_JOINT).stiffness[0])
    except KeyError:  # no mesh hinge: a rigid gear
        k = 0.0
    return Drive(Jeq=float(full.sum()), J_load=load_inertia_about_shaft(model), Bv=b_v, Am=gear * km / resistance,
                 electrical_s=float(act.dynprm[0]) if dcmotor else 0.0, mesh_stiffness=k if k > 0 else math.inf,
                 input_delay_s=float(model.actuator_delay[act.id]))


def lumped_of_model(model) -> tuple[float, float]:
    """(K, tau) = (Am/Bv, Jeq/Bv) of a compiled MJCF's rigid drive."""
    d = drive_of_model(model)
    return d.K, d.tau


@functools.lru_cache(maxsize=32)
def _drive_of_file(path: str, mtime_ns: int, size: int) -> Drive:
    from rcbf.backends.mujoco.backend import _load_spec  # the one home of the model's error messages

    return drive_of_model(_load_spec(Path(path)).compile())


def drive_of_file(path: str | os.PathLike) -> Drive:
    """The lumped drive of the MJCF at ``path`` (read once per version of the file)."""
    st = os.stat(path)
    return _drive_of_file(str(Path(path).resolve()), st.st_mtime_ns, st.st_size)


__all__ = ["Drive", "drive_of_file", "drive_of_model", "load_inertia_about_shaft", "lumped_of_model"]
