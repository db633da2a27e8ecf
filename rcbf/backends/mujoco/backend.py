"""The MuJoCo multibody SRV02 as a backend: the MJCF stepped at a fine timestep under the control ZOH."""

from __future__ import annotations

import collections
import math
from pathlib import Path

import mujoco
import numpy as np

from rcbf.backends.mujoco.config import MESH_JOINT, MujocoConfig
from rcbf.backends.mujoco.edits import apply_effects
from rcbf.backends.mujoco.timestep import delay_switch, on_step_edge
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


# A model's own input delay is held as a queue of that many control periods: a servo's is milliseconds (the
# calibration fits at most 4 periods); a second is 200 periods, and a typo's 1e9 s would not fit in memory.
MAX_MODEL_DELAY_S = 1.0


def _take_motor_delay(spec: mujoco.MjSpec) -> float:
    """The ``motor`` actuator's input delay in s, taken out of ``spec`` (the backend applies it: see
    :class:`InputDelay`); 0 when it has none."""
    act = spec.actuator("motor")
    if act is None or not act.delay:
        return 0.0
    delay = float(act.delay)
    if not (math.isfinite(delay) and 0 < delay <= MAX_MODEL_DELAY_S):
        raise ConfigError(f"actuator 'motor': delay must be a number from 0 to {MAX_MODEL_DELAY_S:g} s (got {delay!r})")
    act.delay, act.nsample = 0.0, 0
    return delay


class InputDelay:
    """A pure input delay of ``delay_s`` (any real number >= 0) in front of the motor, for a held voltage.

    The command held over [k Ts, (k+1) Ts) reaches the motor over [k Ts + d, (k+1) Ts + d). With d = m Ts + f
    (0 <= f < Ts), a hold sees the command of m + 1 periods ago (``old``) until k Ts + f, then the one of m
    periods ago (``new``). When f falls on a physics step's edge, that is what is stepped. Otherwise the two
    physics steps around the switch get voltages whose impulse and first moment in time equal the switched
    voltage's over them (:meth:`weights`): the state after them is then exact for the load's inertia alone (a
    double integrator) and off by O(dt^3) with damping and back-emf, where a plain average over the one step
    that f splits is off by up to (Am/J) |dV| dt^2 / 8 in angle.

    An MJCF actuator delay, as MuJoCo integrates it, is not a pure delay of a held voltage (MuJoCo interpolates
    the control's history at each RK4 stage, and an edge enters up to a physics step early), so the backend
    takes the ``motor`` actuator's delay out of the model and applies it here; the file keeps it, so that other
    tools read it as MuJoCo's own.
    """

    def __init__(self, delay_s: float, ts: float, physics_dt_s: float, n_substeps: int) -> None:
        self.delay_s = delay_s
        self._m, switch = delay_switch(delay_s, ts, physics_dt_s)
        self.weight = self.weights(switch, n_substeps)
        # the hold as runs of equal weight, each one call of mj_step: [(weight, steps), ...]
        edges = [0, *(1 + np.flatnonzero(np.diff(self.weight))), n_substeps]
        self._runs = [(float(self.weight[i]), j - i) for i, j in zip(edges[:-1], edges[1:], strict=True)]
        self.reset()

    @staticmethod
    def weights(switch: float, n: int) -> np.ndarray:
        """The weight of the old command in each of a hold's ``n`` physics steps, the switch ``switch`` steps in.

        On a step's edge: 1 before it, 0 after. Else, on the two steps p, p + 1 around it (p the step it splits,
        or the one before when that is the hold's last), with s = switch - p in (0, 2): weights a + b = s (the
        impulse of the old command) and a + 3 b = s^2 (its first moment, in units of dt^2 / 2). One step per hold
        has only the impulse to match: the average.
        """
        w = np.zeros(n)
        if on_step_edge(switch):
            w[: round(switch)] = 1.0
            return w
        p = min(int(math.floor(switch)), n - 2)
        if p < 0:  # one physics step per hold
            w[0] = switch
            return w
        s = switch - p
        b = (s * s - s) / 2
        w[:p], w[p], w[p + 1] = 1.0, s - b, b
        return w

    def reset(self) -> None:
        """Zeros before the first command (the servo at rest)."""
        self.queue = collections.deque([0.0] * (self._m + 1))

    def hold(self, model: mujoco.MjModel, data: mujoco.MjData, actuator: int, voltage_V: float) -> None:
        """Step the physics over one hold with ``voltage_V`` commanded now."""
        self.queue.append(voltage_V)
        old, new = self.queue[0], self.queue[1]
        self.queue.popleft()
        for w, steps in self._runs:
            data.ctrl[actuator] = new + w * (old - new) if w != 1.0 else old
            mujoco.mj_step(model, data, nstep=steps)

    def per_step(self, volts: np.ndarray) -> np.ndarray:
        """The voltage over every physics step of the holds of ``volts`` (commanded from rest), as :meth:`hold`
        applies it: shape (len(volts) * n_substeps,), for open-loop replays (``mujoco.rollout``)."""
        n = len(volts)
        past = np.concatenate([np.zeros(self._m + 1), np.asarray(volts, float)])
        old, new = past[:n, None], past[1: n + 1, None]
        w = self.weight[None, :]
        return np.where(w == 1.0, old, new + w * (old - new)).reshape(-1)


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
            delay_s = _take_motor_delay(spec)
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
        # The model's own input delay (e.g. a calibrated twin's), applied exactly (InputDelay); None: none.
        self.input_delay = InputDelay(delay_s, self.ts, self.config.physics_dt_s, self.n_substeps) \
            if delay_s > 0 else None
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
        if self.input_delay is not None:
            self.input_delay.reset()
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
        if self.input_delay is None:
            data.ctrl[self._actuator] = voltage_V * self._K_scale
            mujoco.mj_step(self.model, data, nstep=self.n_substeps)
        else:
            self.input_delay.hold(self.model, data, self._actuator, voltage_V * self._K_scale)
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
