"""The MuJoCo multibody SRV02 as a backend: the MJCF stepped at a fine timestep under the control ZOH."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from rcbf.backends.mujoco.config import MESH_JOINT, MujocoConfig
from rcbf.backends.mujoco.edits import apply_effects
from rcbf.core.config import ConfigError, one_line
from rcbf.core.protocols import Measurement, UnstableError, at_rest

# Sensors the backend adds to any model: the angle and velocity of the load shaft (and of the gear mesh when
# an effect adds one), each keeping a history of every physics step of a hold (MuJoCo's sensor history).
HOLD_SENSORS = (("rcbf_theta", "load_shaft", "pos"), ("rcbf_omega", "load_shaft", "vel"),
                ("rcbf_mesh_theta", MESH_JOINT, "pos"), ("rcbf_mesh_omega", MESH_JOINT, "vel"))
# MuJoCo's warning texts, newest last. By default MuJoCo prints each warning and appends it to MUJOCO_LOG.TXT in
# the working folder; the backend takes them instead (a warning ends the run as unstable, with its text).
_WARNINGS: list[str] = []


def _take_warning(message: str) -> None:
    del _WARNINGS[:-9]
    _WARNINGS.append(one_line(message))


def _capture_warnings() -> None:
    """Route MuJoCo's warnings to this module (process-wide; set once, kept if someone else set theirs)."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_take_warning)


def _one_line(exc: Exception) -> str:
    """MuJoCo's multi-line error text joined into one line (its type's name when it has no text)."""
    return one_line(exc) or type(exc).__name__


def _load_spec(path: Path) -> mujoco.MjSpec:
    if not path.is_file():
        raise ConfigError(f"MuJoCo model {path}: file not found")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with a multi-line message
        raise ConfigError(f"MuJoCo model {path}: cannot parse ({_one_line(exc)})") from None


def _add_hold_sensors(spec: mujoco.MjSpec, n_history: int) -> list[str]:
    """Add jointpos/jointvel sensors with an ``n_history``-sample history on the shaft (and mesh) joints."""
    joints = {j.name for j in spec.joints}
    added = []
    for name, joint, kind in HOLD_SENSORS:
        if joint not in joints:
            continue
        sensor = spec.add_sensor()
        sensor.name = name
        sensor.type = mujoco.mjtSensor.mjSENS_JOINTPOS if kind == "pos" else mujoco.mjtSensor.mjSENS_JOINTVEL
        sensor.objtype = mujoco.mjtObj.mjOBJ_JOINT
        sensor.objname = joint
        sensor.nsample = n_history
        added.append(name)
    return added


class MujocoBackend:
    """The SRV02 MJCF stepped ``n_substeps`` physics steps per held control period.

    Besides the state at each control instant, every step reports the extremes of the load angle and velocity
    over the hold, taken from every physics step (MuJoCo sensor histories of ``n_substeps - 1`` samples hold
    the intermediate steps; the end of the hold is the state itself). Any MuJoCo warning (NaN, inf or huge
    values, ...) raises :class:`UnstableError`: MuJoCo would otherwise reset the state and go on silently.

    Parameters
    ----------
    config : MujocoConfig
        Model file, physics timestep, control period, integrator and effects.
    """

    name = "mujoco"

    def __init__(self, config: MujocoConfig | None = None) -> None:
        _capture_warnings()
        self.config = config or MujocoConfig()
        self.ts = self.config.ts
        self.n_substeps = self.config.n_substeps
        spec = _load_spec(self.config.model_path)
        try:
            apply_effects(spec, self.config)
            sensors = _add_hold_sensors(spec, self.n_substeps - 1) if self.n_substeps > 1 else []
            self.model = spec.compile()
        except ConfigError:
            raise
        except Exception as exc:
            raise ConfigError(
                f"MuJoCo model {self.config.model_path}: cannot compile ({_one_line(exc)})"
            ) from None
        self.model.opt.timestep = self.config.physics_dt_s
        self.model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{self.config.integrator.upper()}")
        try:
            joint = self.model.joint("load_shaft")
            self._actuator = self.model.actuator("motor").id
        except KeyError:
            raise ConfigError(
                f"MuJoCo model {self.config.model_path}: needs a joint 'load_shaft' and an actuator 'motor'"
            ) from None
        self._qpos = int(joint.qposadr[0])
        self._qvel = int(joint.dofadr[0])
        # With a compliant or loose mesh, the measured angle is the load's: gear output + mesh deflection.
        mesh = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, MESH_JOINT)
        self._mesh = (int(self.model.jnt_qposadr[mesh]), int(self.model.jnt_dofadr[mesh])) if mesh >= 0 else None
        self.data = mujoco.MjData(self.model)
        self._K_scale = float(self.config.effect("K_scale"))
        self._warnings = [self.data.warning[i] for i in range(len(self.data.warning))]
        self._history = self._history_views(sensors)
        self._sum = np.empty((2, max(self.n_substeps - 1, 0)))
        self._lo, self._hi = np.empty(2), np.empty(2)

    def _history_views(self, sensors: list[str]) -> np.ndarray | None:
        """Zero-copy view of the hold sensors' histories, shape (len(sensors), n_substeps - 1).

        Each sensor's block in ``data.history`` is [user, cursor, times(n), values(n)]; the blocks of sensors
        added one after another are adjacent, so one reshape views all of their values. The ring order does
        not matter for extremes.
        """
        if not sensors:
            return None
        n = self.n_substeps - 1
        block = 2 + 2 * n
        adr = [int(self.model.sensor_historyadr[self.model.sensor(name).id]) for name in sensors]
        if adr != [adr[0] + i * block for i in range(len(adr))]:
            raise RuntimeError("MuJoCo sensor histories are not laid out as expected")
        return self.data.history[adr[0]: adr[0] + len(adr) * block].reshape(len(adr), block)[:, 2 + n:]

    def reset(self) -> Measurement:
        """Put the servo at rest at theta = 0 and return the measurement at t = 0."""
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        theta, omega = self._state()
        return at_rest(theta, omega)

    def step(self, voltage_V: float) -> Measurement:
        """Hold ``voltage_V`` (V) on the motor for one control period and return the next measurement.

        Raises
        ------
        UnstableError
            When MuJoCo issued any warning during the hold (e.g. NaN, inf or huge accelerations).
        """
        data = self.data
        # K_scale scales the voltage reaching the windings (a gain error, tau kept); 1.0 is bit-exact.
        data.ctrl[self._actuator] = voltage_V * self._K_scale
        mujoco.mj_step(self.model, data, nstep=self.n_substeps)
        for w in self._warnings:
            if w.number:
                raise UnstableError(self._warning_text())
        theta, omega = self._state()
        hist = self._history
        if hist is None:
            return Measurement(theta, omega, theta, theta, omega, omega)
        if self._mesh is not None:  # the load = shaft + mesh, sample by sample
            np.add(hist[:2], hist[2:], out=self._sum)
            hist = self._sum
        lo, hi = self._lo, self._hi
        hist.min(1, out=lo)
        hist.max(1, out=hi)
        return Measurement(theta, omega, min(float(lo[0]), theta), max(float(hi[0]), theta),
                           min(float(lo[1]), omega), max(float(hi[1]), omega))

    def _warning_text(self) -> str:
        names = [mujoco.mjtWarning(i).name for i, w in enumerate(self._warnings) if w.number]
        text = f" ({_WARNINGS[-1]})" if _WARNINGS else ""
        return f"MuJoCo warned {', '.join(names)}{text}: the physics state is not trustworthy"

    def _state(self) -> tuple[float, float]:
        theta, omega = float(self.data.qpos[self._qpos]), float(self.data.qvel[self._qvel])
        if self._mesh is not None:
            theta += float(self.data.qpos[self._mesh[0]])
            omega += float(self.data.qvel[self._mesh[1]])
        return theta, omega
