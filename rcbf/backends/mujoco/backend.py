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
        self._times = self._history_views(sensors, times=True)
        self._refine = self.config.refine_extremes
        self._start = (0.0, 0.0)
        self._sum = np.empty((2, max(self.n_substeps - 1, 0)))
        self._lo, self._hi = np.empty(2), np.empty(2)

    def _history_views(self, sensors: list[str], times: bool = False) -> np.ndarray | None:
        """Zero-copy view of the hold sensors' histories, shape (len(sensors), n_substeps - 1).

        Each sensor's block in ``data.history`` is [user, cursor, times(n), values(n)]; the blocks of sensors
        added one after another are adjacent, so one reshape views all of their values. The ring order does
        not matter for extremes; ``times`` gives the sample times instead (to order the ring).
        """
        if not sensors:
            return None
        n = self.n_substeps - 1
        block = 2 + 2 * n
        adr = [int(self.model.sensor_historyadr[self.model.sensor(name).id]) for name in sensors]
        if adr != [adr[0] + i * block for i in range(len(adr))]:
            raise RuntimeError("MuJoCo sensor histories are not laid out as expected")
        cols = slice(2, 2 + n) if times else slice(2 + n, None)
        return self.data.history[adr[0]: adr[0] + len(adr) * block].reshape(len(adr), block)[:, cols]

    def reset(self) -> Measurement:
        """Put the servo at rest at theta = 0 and return the measurement at t = 0."""
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        theta, omega = self._state()
        self._start = (theta, omega)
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
            t_lo, t_hi = self._refined(None, theta, omega, theta, theta) if self._refine else (theta, theta)
            self._start = (theta, omega)
            return Measurement(theta, omega, t_lo, t_hi, omega, omega)
        if self._mesh is not None:  # the load = shaft + mesh, sample by sample
            np.add(hist[:2], hist[2:], out=self._sum)
            hist = self._sum
        lo, hi = self._lo, self._hi
        hist.min(1, out=lo)
        hist.max(1, out=hi)
        t_lo, t_hi = min(float(lo[0]), theta), max(float(hi[0]), theta)
        w_lo, w_hi = min(float(lo[1]), omega), max(float(hi[1]), omega)
        if self._refine:
            w0 = self._start[1]
            if min(w_lo, w0) >= 0 or max(w_hi, w0) <= 0:  # omega keeps its sign: no peak between steps, as
                t_lo, t_hi = min(t_lo, self._start[0]), max(t_hi, self._start[0])  # _refined finds (bit-exact)
            else:
                t_lo, t_hi = self._refined(hist, theta, omega, t_lo, t_hi)
        self._start = (theta, omega)
        return Measurement(theta, omega, t_lo, t_hi, w_lo, w_hi)

    def _refined(self, hist: np.ndarray, theta: float, omega: float, t_lo: float, t_hi: float) -> tuple[float, float]:
        """The hold's angle extremes over [t_k, t_k + Ts], with the peaks between physics steps: a cubic Hermite
        through (theta, omega)
        at both ends of each physics step that omega changes sign over (its error is O(dt^4), as RK4's; the
        physics samples alone miss a peak by up to |theta''| dt^2 / 8)."""
        if hist is None:
            th, om = np.array([self._start[0], theta]), np.array([self._start[1], omega])
        else:
            order = np.argsort(self._times[0])
            th = np.concatenate(([self._start[0]], hist[0, order], [theta]))
            om = np.concatenate(([self._start[1]], hist[1, order], [omega]))
        # The hold is closed, [t_k, t_k + Ts]: its start (the state the last hold ended at) is one of its points.
        t_lo, t_hi = min(t_lo, self._start[0]), max(t_hi, self._start[0])
        turn, peak = hermite_peaks(th, om, self.config.physics_dt_s)
        if turn.size == 0:
            return t_lo, t_hi
        return min(t_lo, float(peak.min())), max(t_hi, float(peak.max()))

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


def hermite_peaks(th: np.ndarray, om: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The physics steps (indices into ``th``, ``om`` sampled every ``h`` s) over which omega changes sign, and the
    angle's extreme on each: the peak of the cubic Hermite through (theta, omega) at both ends of the step."""
    w0, w1 = om[:-1], om[1:]
    turn = np.flatnonzero(w0 * w1 < 0)
    if turn.size == 0:
        return turn, np.empty(0)
    a, b, w1 = th[turn], h * w0[turn], h * w1[turn]
    c = 3 * (th[turn + 1] - a) - 2 * b - w1
    d = 2 * (a - th[turn + 1]) + b + w1
    # theta'(s) h = b + 2 c s + 3 d s^2 changes sign on (0, 1): its one root there.
    disc = np.sqrt(np.maximum(c * c - 3 * d * b, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        s1, s2 = (-c + disc) / (3 * d), (-c - disc) / (3 * d)
        s_lin = -b / (2 * c)
    s = np.where((s1 >= 0) & (s1 <= 1), s1, s2)
    s = np.clip(np.where(np.abs(3 * d) <= 1e-12 * np.abs(c), s_lin, s), 0.0, 1.0)
    return turn, a + s * (b + s * (c + s * d))
