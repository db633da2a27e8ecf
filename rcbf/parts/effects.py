"""Unmodeled effects of a real SRV02: names, units, neutral values, defaults with sources, and how they act."""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterable, Mapping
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
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import Measurement
from rcbf.core.registry import Registry
from rcbf.core.stepper import Actuator, Actuators, Sensor, Sensors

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


@dataclass(frozen=True)
class StageInputs:
    """What a sensor or actuator stage is built from: the design plant, the control period, the run's seed."""

    plant: PlantParams
    ts: float
    seed: int


StageFactory = Callable[[object, StageInputs], "Sensor | Actuator"]


@dataclass(frozen=True)
class EffectSpec:
    """One effect, whole: what it is, the values it takes, how it acts, how reports show it.

    Parameters
    ----------
    name, unit : its ``--effect`` name and unit (``-`` for none).
    neutral : the value that leaves a run unchanged (bit for bit).
    default : a realistic value, with ``source`` saying where it comes from.
    where : ``"sensor"`` or ``"actuator"`` (a loop stage built by ``stage``), ``"plant"`` (the simulated plant's K
        or tau) or ``"mujoco"`` (an edit of the multibody model, :mod:`rcbf.backends.mujoco.edits`).
    kind : ``float``, ``int`` or ``str``.
    low, low_inclusive, high, high_reason : the values taken, [low, high] (``high`` inf: no upper bound, an
        infinite value taken only where it is the neutral one); ``high_reason`` says why not beyond.
    choices : the values of a ``str`` effect.
    label : its short name in plot labels.
    grows : how its size grows with its value: ``"up"``, ``"down"`` (finer encoders, stiffer gears, higher limits
        are closer to the ideal plant) or ``"both"`` (a scale factor around 1).
    stage : for sensor and actuator effects, ``stage(value, StageInputs) -> Sensor | Actuator``.
    stage_order : where its stage sits in the chain (sensors: encoder, noise, then the velocity estimate;
        actuators: delay, then the amplifier's saturation); effects registered later default to the end.
    """

    name: str
    unit: str
    neutral: object
    default: object
    where: str
    source: str
    kind: type = float
    low: float = 0.0
    low_inclusive: bool = True
    high: float = math.inf
    high_reason: str = ""
    choices: tuple[str, ...] = ()
    label: str = ""
    grows: str = "up"
    stage: StageFactory | None = None
    stage_order: int = 100

    def check(self, raw: object) -> object:
        """``raw`` (text or a number) as this effect's typed value, or a one-line ConfigError naming what is allowed."""
        name, text = self.name, str(raw)
        if self.kind is str:
            if text not in self.choices:
                raise ConfigError(f"--effect {name} must be one of {', '.join(self.choices)} (got {text!r})")
            return text
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"--effect {name} must be a number in {self.unit} (got {text!r})") from None
        if math.isnan(value):
            raise ConfigError(f"--effect {name} must be a number in {self.unit} (got {text!r})")
        if self.kind is int:
            if not math.isfinite(value) or value != int(value) or value < 0:
                raise ConfigError(f"--effect {name} must be a whole number >= 0 (got {text!r})")
            value = int(value)
        above = value >= self.low if self.low_inclusive else value > self.low
        below = value <= self.high if math.isfinite(self.high) else (math.isfinite(value) or value == self.neutral)
        if not (above and below):
            unit = "" if self.unit == "-" else f" {self.unit}"
            lower = f">= {self.low:g}" if self.low_inclusive else f"> {self.low:g}"
            if math.isfinite(self.high):
                upper = f" and <= {self.high:.4g}{unit} ({self.high_reason})"
            elif math.isinf(self.neutral if isinstance(self.neutral, float) else 0.0):
                upper = f"{unit} (inf: {self.high_reason or 'none'})"
            else:
                upper = f"{unit}, finite"
            raise ConfigError(f"--effect {name} must be {lower}{upper} (got {text!r})")
        return value


def _encoder(cpr, s: StageInputs) -> Sensor:
    return Encoder(int(cpr))


def _noise(sigma, s: StageInputs) -> Sensor:
    return GaussianNoise(float(sigma), s.seed)


def _velocity(mode, s: StageInputs) -> Sensor:
    return VelocityEstimate(str(mode), s.plant, s.ts)


def _delay(samples, s: StageInputs) -> Actuator:
    return Delay(int(samples))


def _saturation(limit, s: StageInputs) -> Actuator:
    return Saturation(float(limit))


_ANGLE_REASON = "half a turn"
# The effect registry: every effect, whole (see EffectSpec). Sensor and actuator effects build their stages
# (build_effects); MuJoCo ones edit the model (rcbf.backends.mujoco.edits); K_scale and tau_scale change the
# simulated plant. An effect of your own is one EffectSpec and one register_effect call ("Extending rcbf").
EFFECTS: Registry[EffectSpec] = Registry("effect", "--effect")
for _spec in (
        EffectSpec("inductance_H", "H", 0.0, LM_H, "mujoco", "SRV02 manual Table 3.1: Lm = 0.18 mH",
                   high=MAX_INDUCTANCE_H, high_reason="L/Rm would be 14x the mechanical time constant", label="L"),
        EffectSpec("coulomb_Nm", "N m", 0.0, DEADZONE_V * AM_NM_PER_V, "mujoco",
                   "estimate: 0.15 V dead zone (public SRV02 measurements 0.07-0.28 V) x Am",
                   high=MAX_COULOMB_NM, high_reason=f"the motor's stall torque at its {MOTOR_PEAK_INPUT_V:g} V peak "
                   "rating, at the load shaft: beyond it the shaft never moves", label="coulomb"),
        EffectSpec("backlash_rad", "rad", 0.0, math.radians(0.25), "mujoco",
                   "estimate: not in the manual; a fraction of a degree of total play is typical of spur gearing",
                   high=MAX_ANGLE_EFFECT_RAD, high_reason=f"{_ANGLE_REASON} of play", label="backlash"),
        EffectSpec("gear_stiffness_Nm_per_rad", "N m/rad", math.inf, STIFFNESS_NM_PER_RAD, "mujoco",
                   "estimate: puts the load-on-gear resonance at 100 Hz with the disc", low_inclusive=False,
                   high_reason="rigid", label="k_gear", grows="down"),
        EffectSpec("cogging_Nm", "N m", 0.0, COGGING_NM, "mujoco", "estimate: 1 % of the motor's 6 V stall torque",
                   high=MAX_COGGING_NM, high_reason=f"the motor's stall torque at its {MOTOR_PEAK_INPUT_V:g} V peak "
                   "rating: beyond it the shaft never moves", label="cogging"),
        EffectSpec("encoder_cpr", "counts/rev", 0, ENCODER_CPR_SRV02, "sensor",
                   "SRV02 manual Table 3.3: 4096 counts/rev", int, high=MAX_ENCODER_CPR,
                   high_reason="finer than any encoder", label="enc", grows="down", stage=_encoder, stage_order=0),
        EffectSpec("voltage_limit_V", "V", math.inf, DAQ_LIMIT_V, "actuator",
                   "the DAQ's +-10 V command through the gain-1 amplifier (manual Section 5)", low_inclusive=False,
                   high_reason="none", label="Vlim", grows="down", stage=_saturation, stage_order=1),
        EffectSpec("delay_samples", "control steps", 0, 1, "actuator",
                   "estimate: one sample of computation/actuation delay", int,
                   label="delay", stage=_delay, stage_order=0),
        EffectSpec("velocity", "-", "true", "diff", "sensor",
                   "what a real loop has without a tachometer: the encoder's backward difference", str,
                   choices=VELOCITY_MODES, label="vel", stage=_velocity, stage_order=2),
        EffectSpec("noise_rad", "rad", 0.0, 2 * math.pi / ENCODER_CPR_SRV02 / math.sqrt(12), "sensor",
                   "estimate: the RMS of one encoder count's quantisation error", high=MAX_ANGLE_EFFECT_RAD,
                   high_reason=f"noise of {_ANGLE_REASON}", label="noise", stage=_noise, stage_order=1),
        EffectSpec("K_scale", "-", 1.0, 1.12, "plant", "SRV02 manual: kt, km, Rm vary +/-12 %", low=1 / MAX_SCALE,
                   high=MAX_SCALE, high_reason="another machine, not a tolerance", label="K", grows="both"),
        EffectSpec("tau_scale", "-", 1.0, 1.10, "plant", "SRV02 manual: Jm varies +/-10 %", low=1 / MAX_SCALE,
                   high=MAX_SCALE, high_reason="another machine, not a tolerance", label="tau", grows="both"),
        EffectSpec("load", "-", "nominal", "bar", "mujoco", "SRV02 manual: disc or bar inertial load", str,
                   choices=LOAD_CHOICES, label="load"),
):
    EFFECTS.register(_spec.name, _spec, _spec.source)


def register_effect(spec: EffectSpec) -> EffectSpec:
    """Add an effect of your own (one :class:`EffectSpec`); ``--effect``, scenario files and reports then know it.

    A sensor or actuator effect needs ``stage``; a ``mujoco`` effect needs an edit in the MuJoCo backend.
    """
    if spec.where in ("sensor", "actuator") and spec.stage is None:
        raise ValueError(f"effect {spec.name!r} acts at the {spec.where}: give it a stage factory")
    if spec.where not in ("sensor", "actuator"):
        raise ValueError(f"effect {spec.name!r}: only sensor and actuator effects can be registered from outside "
                         "(plant and MuJoCo effects are edits of the backends)")
    return EFFECTS.register(spec.name, spec, spec.source)


def parse_effect(text: str) -> tuple[str, object]:
    """Parse ``NAME=VALUE`` into (name, typed value), with one-line errors naming what is allowed."""
    if "=" not in text:
        raise ConfigError(f"--effect must be NAME=VALUE (got {text!r}); names: {', '.join(EFFECTS)}")
    name, raw = (part.strip() for part in text.split("=", 1))
    spec = EFFECTS.get(name)
    if spec is None:
        raise ConfigError(f"--effect: unknown name {name!r}; allowed: {', '.join(EFFECTS)}")
    return name, spec.check(raw)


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
    inputs = StageInputs(plant=plant, ts=ts, seed=seed)
    stages: dict[str, list] = {"sensor": [], "actuator": []}
    for spec in sorted((EFFECTS[n] for n in values), key=lambda e: e.stage_order):
        if spec.stage is not None and values[spec.name] != spec.neutral:
            stages[spec.where].append(spec.stage(values[spec.name], inputs))
    sensors, actuators = stages["sensor"], stages["actuator"]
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
