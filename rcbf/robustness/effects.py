"""Unmodeled effects of a real SRV02: names, units, neutral values, defaults with sources, and how they act."""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from rcbf.backends.mujoco.config import LOAD_CHOICES
from rcbf.backends.mujoco.srv02 import (
    AMPLIFIER_RANGE_V,
    ENCODER_CPR,
    KT_NM_PER_A,
    LM_H,
    MOTOR_PEAK_INPUT_V,
    RM_OHM,
    load_inertia,
    torque_per_volt,
)
from rcbf.core.config import ConfigError, PlantParams
from rcbf.core.loop import Actuator, Actuators, Sensor, Sensors
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import Measurement
from rcbf.core.registry import Registry

# --- datasheet values used to size the defaults (SRV02 user manual, Tables 3.1 and 3.3; rcbf.backends.mujoco.srv02) ---
ENCODER_CPR_SRV02 = ENCODER_CPR  # counts/rev in quadrature (manual Table 3.3)
DAQ_LIMIT_V = AMPLIFIER_RANGE_V  # +-10 V: the DAQ's command through the gain-1 amplifier (manual Section 5)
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
VELOCITY_FILTER_S = 0.01  # time constant of the `filtered` velocity estimate, s (a stated choice)
OBSERVER_POLES = (0.6, 0.65)  # discrete observer poles for the `observer` velocity estimate (a stated choice)

VELOCITY_MODES = ("true", "diff", "filtered", "observer")

# --- the largest value of each effect that still describes a servo that moves (beyond: refused) ---
# Friction the motor cannot overcome at its peak rating freezes the shaft: the stall torque at 15 V, at the load
# shaft Am V_peak (Coulomb) and at the motor shaft kt V_peak / Rm (cogging).
MAX_COULOMB_NM = AM_NM_PER_V * MOTOR_PEAK_INPUT_V
MAX_COGGING_NM = KT_NM_PER_A * MOTOR_PEAK_INPUT_V / RM_OHM
MAX_ANGLE_EFFECT_RAD = math.pi  # backlash or angle noise of half a turn is no gear's or sensor's
MAX_ENCODER_CPR = 2**32  # no encoder counts finer (and 2 pi / cpr stays far from underflow)
MAX_SCALE = 1e3  # K_scale, tau_scale: a factor of 1000 is another machine, not a tolerance
MAX_INDUCTANCE_H = 1.0  # L/Rm = 0.38 s, 14 times the mechanical time constant: no servo motor's
# Bounds per effect: (lowest, lowest allowed itself?, highest (inclusive), why the highest).
EFFECT_BOUNDS: dict[str, tuple[float, bool, float, str]] = {
    "inductance_H": (0.0, True, MAX_INDUCTANCE_H, "L/Rm would be 14x the mechanical time constant"),
    "coulomb_Nm": (0.0, True, MAX_COULOMB_NM, f"the motor's stall torque at its {MOTOR_PEAK_INPUT_V:g} V peak "
                   "rating, at the load shaft: beyond it the shaft never moves"),
    "cogging_Nm": (0.0, True, MAX_COGGING_NM, f"the motor's stall torque at its {MOTOR_PEAK_INPUT_V:g} V peak "
                   "rating: beyond it the shaft never moves"),
    "backlash_rad": (0.0, True, MAX_ANGLE_EFFECT_RAD, "half a turn of play"),
    "noise_rad": (0.0, True, MAX_ANGLE_EFFECT_RAD, "noise of half a turn"),
    "gear_stiffness_Nm_per_rad": (0.0, False, math.inf, ""),
    "voltage_limit_V": (0.0, False, math.inf, ""),
    "K_scale": (1 / MAX_SCALE, True, MAX_SCALE, "another machine, not a tolerance"),
    "tau_scale": (1 / MAX_SCALE, True, MAX_SCALE, "another machine, not a tolerance"),
    "encoder_cpr": (0, True, MAX_ENCODER_CPR, "finer than any encoder"),
}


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


# The effect registry: every effect's name, unit, neutral and default value, and where it acts. Sensor and
# actuator effects are built into stages below (build_effects); MuJoCo ones edit the model
# (rcbf.backends.mujoco.edits); K_scale and tau_scale change the simulated plant.
EFFECTS: Registry[EffectSpec] = Registry("effect", "--effect")
for _spec in (
        EffectSpec("inductance_H", "H", 0.0, LM_H, "mujoco", "SRV02 manual Table 3.1: Lm = 0.18 mH"),
        EffectSpec("coulomb_Nm", "N m", 0.0, DEADZONE_V * AM_NM_PER_V, "mujoco",
                   "estimate: 0.15 V dead zone (public SRV02 measurements 0.07-0.28 V) x Am"),
        EffectSpec("backlash_rad", "rad", 0.0, math.radians(0.25), "mujoco",
                   "estimate: not in the manual; a fraction of a degree of total play is typical of spur gearing"),
        EffectSpec("gear_stiffness_Nm_per_rad", "N m/rad", math.inf, STIFFNESS_NM_PER_RAD, "mujoco",
                   "estimate: puts the load-on-gear resonance at 100 Hz with the disc"),
        EffectSpec("cogging_Nm", "N m", 0.0, COGGING_NM, "mujoco", "estimate: 1 % of the motor's 6 V stall torque"),
        EffectSpec("encoder_cpr", "counts/rev", 0, ENCODER_CPR_SRV02, "sensor",
                   "SRV02 manual Table 3.3: 4096 counts/rev", int),
        EffectSpec("voltage_limit_V", "V", math.inf, DAQ_LIMIT_V, "actuator",
                   "the DAQ's +-10 V command through the gain-1 amplifier (manual Section 5)"),
        EffectSpec("delay_samples", "control steps", 0, 1, "actuator",
                   "estimate: one sample of computation/actuation delay", int),
        EffectSpec("velocity", "-", "true", "diff", "sensor",
                   "what a real loop has without a tachometer: the encoder's backward difference", str),
        EffectSpec("noise_rad", "rad", 0.0, 2 * math.pi / ENCODER_CPR_SRV02 / math.sqrt(12), "sensor",
                   "estimate: the RMS of one encoder count's quantisation error"),
        EffectSpec("K_scale", "-", 1.0, 1.12, "plant", "SRV02 manual: kt, km, Rm vary +/-12 %"),
        EffectSpec("tau_scale", "-", 1.0, 1.10, "plant", "SRV02 manual: Jm varies +/-10 %"),
        EffectSpec("load", "-", "nominal", "bar", "mujoco", "SRV02 manual: disc or bar inertial load", str),
):
    EFFECTS.register(_spec.name, _spec, _spec.source)


def parse_effect(text: str) -> tuple[str, object]:
    """Parse ``NAME=VALUE`` into (name, typed value), with one-line errors naming what is allowed."""
    if "=" not in text:
        raise ConfigError(f"--effect must be NAME=VALUE (got {text!r}); names: {', '.join(EFFECTS)}")
    name, raw = (part.strip() for part in text.split("=", 1))
    spec = EFFECTS.get(name)
    if spec is None:
        raise ConfigError(f"--effect: unknown name {name!r}; allowed: {', '.join(EFFECTS)}")
    if spec.kind is str:
        allowed = VELOCITY_MODES if name == "velocity" else LOAD_CHOICES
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
        value = int(value)
    low, low_ok, high, why = EFFECT_BOUNDS.get(name, (0.0, True, math.inf, ""))
    inside = (value >= low if low_ok else value > low) and (value <= high if math.isinf(high) else
                                                             math.isfinite(value) and value <= high)
    if not inside:
        lower = f">= {low:g}" if low_ok else f"> {low:g}"
        unit = "" if spec.unit == "-" else f" {spec.unit}"
        upper = f" and <={f' {high:.4g}'}{unit} ({why})" if math.isfinite(high) else \
            (f"{unit} (inf: {'rigid' if name.startswith('gear') else 'none'})" if name in (
                "gear_stiffness_Nm_per_rad", "voltage_limit_V") else f"{unit}, finite")
        raise ConfigError(f"--effect {name} must be {lower}{upper} (got {raw!r})")
    return name, value


# --------------------------------------------------------------------------------------------- sensor stages


class Encoder(Sensor):
    """Quantise the angle to the nearest count of a ``cpr``-count encoder."""

    def __init__(self, cpr: int) -> None:
        self.cpr = cpr
        self._step = 2.0 * math.pi / cpr

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        step = self._step
        return math.floor(y / step + 0.5) * step, omega


class GaussianNoise(Sensor):
    """Seeded Gaussian noise of standard deviation ``noise_rad`` on the angle (the same seed, the same run)."""

    def __init__(self, noise_rad: float, seed: int) -> None:
        self.noise_rad, self.seed = noise_rad, seed
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        return y + float(self._rng.normal(0.0, self.noise_rad)), omega


class VelocityEstimate(Sensor):
    """The velocity the controller and filter use, estimated from the measured angle.

    ``diff``: the backward difference (y[k] - y[k-1])/Ts; ``filtered``: that through a first-order filter of
    time constant VELOCITY_FILTER_S; ``observer``: a Luenberger observer on the design model, driven by the
    voltage the plant received.
    """

    def __init__(self, mode: str, plant: PlantParams, ts: float) -> None:
        self.mode, self.ts = mode, ts
        self._alpha = math.exp(-ts / VELOCITY_FILTER_S)
        d = discretize_zoh(continuous_model(plant), ts)
        self._Ad, self._Bd, self._C = d.A, d.B[:, 0], d.C[0]
        import control as ct  # imported here: it takes about a second

        # Observer gain by pole placement on the dual system (Ad^T, C^T).
        self._Lo = np.asarray(ct.place(d.A.T, d.C.T, list(OBSERVER_POLES))).T[:, 0]
        self.reset()

    def reset(self) -> None:
        self._y_prev: float | None = None
        self._w_f = 0.0
        self._xhat = np.zeros(2)
        self._u_prev = 0.0

    def record_input(self, voltage_V: float) -> None:
        self._u_prev = voltage_V

    def measure(self, m: Measurement, y: float, omega: float, k: int) -> tuple[float, float]:
        mode = self.mode
        if mode in ("diff", "filtered"):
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


# --------------------------------------------------------------------------------------------- actuator stages


class Delay(Actuator):
    """A computation/actuation delay of ``delay_samples`` whole control steps (zeros before the first command)."""

    def __init__(self, delay_samples: int) -> None:
        self.delay_samples = delay_samples
        self.reset()

    def reset(self) -> None:
        self.queue = collections.deque([0.0] * self.delay_samples)

    def apply(self, u: float) -> float:
        self.queue.append(u)
        return self.queue.popleft()


class Saturation(Actuator):
    """The amplifier's output range: u clipped to [-limit_V, limit_V]."""

    def __init__(self, limit_V: float) -> None:
        self.limit_V = limit_V

    def apply(self, u: float) -> float:
        return min(max(u, -self.limit_V), self.limit_V)


# --------------------------------------------------------------------------------------------- effect sets


@dataclass(frozen=True)
class EffectSet:
    """The effects of one run, split into where they act.

    Attributes
    ----------
    values : every effect given, by name (typed).
    plant : the simulated plant of the linear backend (K and tau scaled by K_scale, tau_scale).
    sensor, actuator : the measurement and actuation stages (None when ideal).
    mujoco : the effects the MuJoCo model is edited for.
    delay_samples : the loop's actuation delay in control steps (known to the controller's designer).
    """

    values: dict[str, object] = field(default_factory=dict)
    plant: PlantParams = field(default_factory=PlantParams)
    sensor: Sensors | None = None
    actuator: Actuators | None = None
    mujoco: dict[str, object] = field(default_factory=dict)
    delay_samples: int = 0

    def get(self, name: str) -> object:
        """The value of effect ``name`` in this set, its neutral value when not given."""
        return self.values.get(name, EFFECTS[name].neutral)


def parse_effects(specs: Iterable[str] | Mapping[str, object]) -> dict[str, object]:
    """``--effect NAME=VALUE`` strings (or a mapping) into typed values; an effect given twice is refused."""
    values: dict[str, object] = {}
    if isinstance(specs, Mapping):
        items = (parse_effect(f"{name}={value}") for name, value in specs.items())
    else:
        items = (parse_effect(s) for s in specs)
    for name, value in items:
        if name in values:
            raise ConfigError(f"--effect {name} given twice ({values[name]!r} and {value!r}); give it once")
        values[name] = value
    return values


def build_effects(
    specs: Iterable[str] | Mapping[str, object], backend: str, seed: int, plant: PlantParams, ts: float
) -> EffectSet:
    """Turn ``--effect`` strings (or a mapping) into sensor and actuator stages, plant and MuJoCo settings.

    Effects left at their neutral value do nothing at all, so the run is bit-for-bit the nominal one.
    ``plant`` is the nominal plant (the observer's design model; the linear backend simulates it scaled).
    """
    values = parse_effects(specs)
    get = lambda n: values.get(n, EFFECTS[n].neutral)  # noqa: E731
    sim_plant = PlantParams(K=plant.K * get("K_scale"), tau=plant.tau * get("tau_scale"))
    mujoco: dict[str, object] = {}
    for name, value in values.items():
        spec = EFFECTS[name]
        if spec.where == "mujoco" and value != spec.neutral:
            if backend != "mujoco":
                raise ConfigError(f"--effect {name} acts on the multibody model; it needs --backend mujoco")
            mujoco[name] = value
    if backend == "mujoco" and (get("K_scale") != 1.0 or get("tau_scale") != 1.0):
        mujoco["K_scale"] = get("K_scale")
        mujoco["tau_scale"] = get("tau_scale")
    sensors: list[Sensor] = []
    if get("encoder_cpr"):
        sensors.append(Encoder(get("encoder_cpr")))
    if get("noise_rad"):
        sensors.append(GaussianNoise(get("noise_rad"), seed))
    if get("velocity") != "true":
        sensors.append(VelocityEstimate(get("velocity"), plant, ts))
    actuators: list[Actuator] = []
    if get("delay_samples"):
        actuators.append(Delay(get("delay_samples")))
    if math.isfinite(get("voltage_limit_V")):
        actuators.append(Saturation(get("voltage_limit_V")))
    return EffectSet(
        values=values,
        plant=sim_plant,
        sensor=Sensors(sensors) if sensors else None,
        actuator=Actuators(actuators) if actuators else None,
        mujoco=mujoco,
        delay_samples=int(get("delay_samples")),
    )


def describe_all() -> str:
    """A table of every effect for ``rcbf effects``."""
    rows = [f"{'name':<28}{'unit':<15}{'neutral':<10}{'default':<14}source"]
    for s in EFFECTS.values():
        default = f"{s.default:.4g}" if isinstance(s.default, float) else str(s.default)
        rows.append(f"{s.name:<28}{s.unit:<15}{s.neutral!s:<10}{default:<14}{s.source}")
    return "\n".join(rows)
