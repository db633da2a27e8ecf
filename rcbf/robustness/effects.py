"""Unmodeled effects of a real SRV02: names, units, neutral values, defaults with sources, and how they act."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control as ct
import numpy as np

from rcbf.backends.base import Backend, Measurement
from rcbf.backends.mujoco.srv02 import KT_NM_PER_A, LM_H, RM_OHM, load_inertia, torque_per_volt
from rcbf.core.config import CBFParams, ConfigError, PlantParams
from rcbf.core.loop import Actuator, Sensor
from rcbf.core.plant import continuous_model, discretize_zoh

# --- datasheet values used to size the defaults (SRV02 user manual, Tables 3.1 and 3.3; rcbf.backends.mujoco.srv02) ---
ENCODER_CPR_SRV02 = 4096  # counts/rev in quadrature (SRV02-E)
DAQ_LIMIT_V = 10.0  # +/-10 V analog output of the DAQ (DESIGN.md)
# Coulomb friction: public measurements of SRV02 dead zones are 0.07-0.28 V (DESIGN.md); we take the middle,
# 0.15 V, and convert to load-shaft torque with the actuator gain Am = eta_g eta_m kt Kg / Rm (datasheet).
DEADZONE_V = 0.15
AM_NM_PER_V = torque_per_volt()
# Cogging (estimate): 1 % of the motor's stall torque at the nominal 6 V, kt Vnom / Rm, at the motor shaft.
COGGING_FRACTION, V_NOMINAL = 0.01, 6.0
COGGING_NM = COGGING_FRACTION * KT_NM_PER_A * V_NOMINAL / RM_OHM
# Gear compliance (estimate): puts the load-on-gear resonance sqrt(k/J_disc) at 100 Hz, half the sample rate.
COMPLIANCE_RESONANCE_HZ = 100.0
STIFFNESS_NM_PER_RAD = load_inertia("disc") * (2 * math.pi * COMPLIANCE_RESONANCE_HZ) ** 2
VELOCITY_FILTER_S = 0.01  # time constant of the `filtered` velocity estimate, s (a stated choice)
OBSERVER_POLES = (0.6, 0.65)  # discrete observer poles for the `observer` velocity estimate (a stated choice)

VELOCITY_MODES = ("true", "diff", "filtered", "observer")
LOADS = ("nominal", "disc", "bar")


@dataclass(frozen=True)
class EffectSpec:
    """One effect: its unit, the value that leaves a run unchanged, a realistic default and where it acts."""

    name: str
    unit: str
    neutral: object
    default: object
    where: str  # "sensor", "actuator", "plant" (mismatch) or "mujoco" (multibody model)
    source: str
    kind: type = float


EFFECTS: dict[str, EffectSpec] = {
    s.name: s
    for s in (
        EffectSpec("inductance_H", "H", 0.0, LM_H, "mujoco", "SRV02 manual Table 3.1: Lm = 0.18 mH"),
        EffectSpec("coulomb_Nm", "N m", 0.0, DEADZONE_V * AM_NM_PER_V, "mujoco",
                   "estimate: 0.15 V dead zone (public SRV02 measurements 0.07-0.28 V) x Am"),
        EffectSpec("backlash_rad", "rad", 0.0, math.radians(0.25), "mujoco",
                   "estimate: not in the manual; a fraction of a degree of total play (DESIGN.md)"),
        EffectSpec("gear_stiffness_Nm_per_rad", "N m/rad", math.inf, STIFFNESS_NM_PER_RAD, "mujoco",
                   "estimate: puts the load-on-gear resonance at 100 Hz with the disc"),
        EffectSpec("cogging_Nm", "N m", 0.0, COGGING_NM, "mujoco", "estimate: 1 % of the motor's 6 V stall torque"),
        EffectSpec("encoder_cpr", "counts/rev", 0, ENCODER_CPR_SRV02, "sensor",
                   "SRV02 manual Table 3.3: 4096 counts/rev", int),
        EffectSpec("voltage_limit_V", "V", math.inf, DAQ_LIMIT_V, "actuator", "DAQ output +/-10 V"),
        EffectSpec("delay_samples", "control steps", 0, 1, "actuator",
                   "estimate: one sample of computation/actuation delay", int),
        EffectSpec("velocity", "-", "true", "diff", "sensor",
                   "what a real loop has without a tachometer: the encoder's backward difference", str),
        EffectSpec("noise_rad", "rad", 0.0, 2 * math.pi / ENCODER_CPR_SRV02 / math.sqrt(12), "sensor",
                   "estimate: the RMS of one encoder count's quantisation error"),
        EffectSpec("K_scale", "-", 1.0, 1.12, "plant", "SRV02 manual: kt, km, Rm vary +/-12 %"),
        EffectSpec("tau_scale", "-", 1.0, 1.10, "plant", "SRV02 manual: Jm varies +/-10 %"),
        EffectSpec("load", "-", "nominal", "bar", "mujoco", "SRV02 manual: disc or bar inertial load", str),
    )
}


def parse_effect(text: str) -> tuple[str, object]:
    """Parse ``NAME=VALUE`` into (name, typed value), with one-line errors naming what is allowed."""
    if "=" not in text:
        raise ConfigError(f"--effect must be NAME=VALUE (got {text!r}); names: {', '.join(EFFECTS)}")
    name, raw = (part.strip() for part in text.split("=", 1))
    spec = EFFECTS.get(name)
    if spec is None:
        raise ConfigError(f"--effect: unknown name {name!r}; allowed: {', '.join(EFFECTS)}")
    if spec.kind is str:
        allowed = VELOCITY_MODES if name == "velocity" else LOADS
        if raw not in allowed:
            raise ConfigError(f"--effect {name} must be one of {', '.join(allowed)} (got {raw!r})")
        return name, raw
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(f"--effect {name} must be a number in {spec.unit} (got {raw!r})") from None
    if math.isnan(value):
        raise ConfigError(f"--effect {name} must be a number in {spec.unit} (got {raw!r})")
    if spec.kind is int:
        if not math.isfinite(value) or value != int(value) or value < 0:
            raise ConfigError(f"--effect {name} must be a whole number >= 0 (got {raw!r})")
        return name, int(value)
    if name in ("K_scale", "tau_scale"):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"--effect {name} must be a finite number > 0 (got {raw!r})")
    elif name == "gear_stiffness_Nm_per_rad":
        if not value > 0:
            raise ConfigError(f"--effect {name} must be > 0 N m/rad (inf = rigid; got {raw!r})")
    elif name == "voltage_limit_V":
        if not value > 0:
            raise ConfigError(f"--effect {name} must be > 0 V (inf = none; got {raw!r})")
    elif not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"--effect {name} must be a finite number >= 0 {spec.unit} (got {raw!r})")
    return name, value


class EffectSensor(Sensor):
    """Encoder quantisation, seeded Gaussian noise, and the velocity estimate the CBF uses."""

    def __init__(self, cpr: int, noise_rad: float, velocity: str, seed: int, plant: PlantParams, ts: float):
        self.cpr, self.noise_rad, self.velocity, self.seed, self.ts = cpr, noise_rad, velocity, seed, ts
        self._alpha = math.exp(-ts / VELOCITY_FILTER_S)
        d = discretize_zoh(continuous_model(plant), ts)
        self._Ad, self._Bd, self._C = d.A, d.B[:, 0], d.C[0]
        # Observer gain by pole placement on the dual system (Ad^T, C^T).
        self._Lo = np.asarray(ct.place(d.A.T, d.C.T, list(OBSERVER_POLES))).T[:, 0]
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._y_prev: float | None = None
        self._w_f = 0.0
        self._xhat = np.zeros(2)
        self._u_prev = 0.0

    def record_input(self, voltage_V: float) -> None:
        self._u_prev = voltage_V

    def measure(self, m: Measurement, k: int) -> tuple[float, float]:
        y = m.theta_rad
        if self.cpr:
            step = 2.0 * math.pi / self.cpr
            y = math.floor(y / step + 0.5) * step
        if self.noise_rad:
            y += float(self._rng.normal(0.0, self.noise_rad))
        mode = self.velocity
        if mode == "true":
            omega = m.omega_rad_s
        elif mode in ("diff", "filtered"):
            diff = 0.0 if self._y_prev is None else (y - self._y_prev) / self.ts
            if mode == "filtered":
                self._w_f = self._alpha * self._w_f + (1.0 - self._alpha) * diff
                omega = self._w_f
            else:
                omega = diff
        else:  # observer: predict with the applied voltage, correct with the measured angle
            pred = self._Ad @ self._xhat + self._Bd * self._u_prev if k > 0 else self._xhat
            self._xhat = pred + self._Lo * (y - float(self._C @ pred))
            omega = float(self._xhat[1])
        self._y_prev = y
        return y, omega


class EffectActuator(Actuator):
    """Computation/actuation delay of whole control steps, then amplifier saturation."""

    def __init__(self, delay_samples: int, limit_V: float):
        self.delay_samples, self.limit_V = delay_samples, limit_V
        self.reset()

    def reset(self) -> None:
        self._queue = [0.0] * self.delay_samples

    def apply(self, u: float) -> float:
        if self.delay_samples:
            self._queue.append(u)
            u = self._queue.pop(0)
        if math.isfinite(self.limit_V):
            u = min(max(u, -self.limit_V), self.limit_V)
        return u


@dataclass
class Effects:
    """The effects of one run, split into where they act."""

    values: dict[str, object] = field(default_factory=dict)
    plant: PlantParams = field(default_factory=PlantParams)
    cbf: CBFParams = field(default_factory=CBFParams)
    sensor: Sensor | None = None
    actuator: Actuator | None = None
    mujoco: dict[str, object] = field(default_factory=dict)

    def describe(self) -> dict[str, object]:
        return dict(self.values)

    def backend(
        self, name: str, plant: PlantParams, ts: float, physics_dt_s: float, model_path: str | None = None
    ) -> str | Backend:
        """The backend for this run (``linear`` is the plant with any K/tau mismatch)."""
        if name == "linear":
            from rcbf.backends.linear import LinearBackend

            return LinearBackend(self.plant, ts)
        from rcbf.backends.mujoco.backend import MujocoBackend, MujocoConfig

        kw = {"model_path": model_path} if model_path else {}
        return MujocoBackend(MujocoConfig(ts=ts, physics_dt_s=physics_dt_s, effects=dict(self.mujoco), **kw))


def build_effects(
    specs: list[str] | dict[str, object],
    backend: str,
    seed: int,
    plant: PlantParams,
    ts: float,
    cbf: CBFParams,
) -> Effects:
    """Turn ``--effect`` strings (or a dict) into sensor, actuator, plant and MuJoCo settings.

    Effects left at their neutral value do nothing at all, so the run is bit-for-bit the nominal one.
    """
    values: dict[str, object] = {}
    items = specs.items() if isinstance(specs, dict) else (parse_effect(s) for s in specs)
    for name, value in items:
        if isinstance(specs, dict):
            name, value = parse_effect(f"{name}={value}")
        values[name] = value
    get = lambda n: values.get(n, EFFECTS[n].neutral)  # noqa: E731
    fx = Effects(values=values, cbf=cbf)
    fx.plant = PlantParams(K=plant.K * get("K_scale"), tau=plant.tau * get("tau_scale"))
    for name, value in values.items():
        spec = EFFECTS[name]
        if spec.where == "mujoco" and value != spec.neutral:
            if backend != "mujoco":
                raise ConfigError(f"--effect {name} acts on the multibody model; it needs --backend mujoco")
            fx.mujoco[name] = value
    if backend == "mujoco" and (get("K_scale") != 1.0 or get("tau_scale") != 1.0):
        fx.mujoco["K_scale"] = get("K_scale")
        fx.mujoco["tau_scale"] = get("tau_scale")
    if get("encoder_cpr") or get("noise_rad") or get("velocity") != "true":
        fx.sensor = EffectSensor(get("encoder_cpr"), get("noise_rad"), get("velocity"), seed, plant, ts)
    if get("delay_samples") or math.isfinite(get("voltage_limit_V")):
        fx.actuator = EffectActuator(get("delay_samples"), get("voltage_limit_V"))
    return fx


def describe_all() -> str:
    """A table of every effect for ``rcbf effects``."""
    rows = [f"{'name':<28}{'unit':<15}{'neutral':<10}{'default':<14}source"]
    for s in EFFECTS.values():
        default = f"{s.default:.4g}" if isinstance(s.default, float) else str(s.default)
        rows.append(f"{s.name:<28}{s.unit:<15}{s.neutral!s:<10}{default:<14}{s.source}")
    return "\n".join(rows)
