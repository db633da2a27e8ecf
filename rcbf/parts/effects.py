"""Unmodeled effects of a real SRV02: names, units, neutral values, defaults with sources, and how they act."""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from rcbf.backends import BACKENDS, backend_type
from rcbf.core.config import ConfigError, PlantParams
from rcbf.core.datasheet import AMPLIFIER_RANGE_V, ENCODER_CPR
from rcbf.core.effect_spec import PLANT_EFFECTS, EffectSpec
from rcbf.core.plant import continuous_model, discretize_zoh
from rcbf.core.protocols import Measurement
from rcbf.core.registry import EFFECT_GROUP, Registry
from rcbf.core.stepper import Actuator, Actuators, Sensor, Sensors

# --- datasheet values used to size the defaults (SRV02 user manual, Tables 3.1 and 3.3; rcbf.backends.mujoco.srv02) ---
ENCODER_CPR_SRV02 = ENCODER_CPR  # counts/rev in quadrature (manual Table 3.3)
DAQ_LIMIT_V = AMPLIFIER_RANGE_V  # +-10 V: the DAQ's command through the gain-1 amplifier (manual Section 5)
VELOCITY_FILTER_S = 0.01  # time constant of the `filtered` velocity estimate, s (a stated choice)
OBSERVER_POLES = (0.6, 0.65)  # discrete observer poles for the `observer` velocity estimate (a stated choice)

VELOCITY_MODES = ("true", "diff", "filtered", "observer")

# --- the largest value of each effect that still describes a sensor (beyond: refused) ---
MAX_ANGLE_EFFECT_RAD = math.pi  # angle noise of half a turn is no sensor's
MAX_ENCODER_CPR = 2**32  # no encoder counts finer (and 2 pi / cpr stays far from underflow)


@dataclass(frozen=True)
class StageInputs:
    """What a sensor or actuator stage is built from: the design plant, the control period, the run's seed."""

    plant: PlantParams
    ts: float
    seed: int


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


def _checked_stage_effect(spec: object) -> EffectSpec:
    """``spec`` as a record that may be added from outside: an EffectSpec of a sensor or actuator, with a stage."""
    if not isinstance(spec, EffectSpec):
        raise ValueError(f"an effect must be an EffectSpec (got {type(spec).__name__})")
    if spec.where in ("sensor", "actuator") and spec.stage is None:
        raise ValueError(f"effect {spec.name!r} acts at the {spec.where}: give it a stage factory")
    if spec.where not in ("sensor", "actuator"):
        raise ValueError(f"effect {spec.name!r}: only sensor and actuator effects can be added from outside "
                         "(plant and model effects are edits of the backends)")
    return spec


def _from_entry_point(name: str, obj: object) -> EffectSpec:
    spec = _checked_stage_effect(obj)
    if spec.name != name:
        raise ValueError(f"the entry point names the effect {name!r}, its record {spec.name!r}")
    return spec


# The effect registry: every effect, whole (see EffectSpec). Sensor and actuator effects build their stages
# (build_effects); model effects are edits a backend makes to its own model, their records live with it
# (rcbf.backends.mujoco.effects); K_scale and tau_scale scale the simulated plant. An effect of your own is one
# EffectSpec and one register_effect call, or an entry point in the ``rcbf.effects`` group ("Extending rcbf").
EFFECTS: Registry[EffectSpec] = Registry("effect", "--effect", group=EFFECT_GROUP, adapt=_from_entry_point)
_model_effects = {s.name: s for b in BACKENDS.names() for s in BACKENDS[b].effect_specs if s.where == "model"}
# Registration order is the order of results files' columns and of `rcbf effects`: kept as it was when every record
# lived here (the model effects, the loop stages, the plant's scale factors, the load last), so that results
# written before still resume.
_load_effect = _model_effects.pop("load", None)
for _spec in (
        *_model_effects.values(),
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
                   high_reason="noise of half a turn", label="noise", stage=_noise, stage_order=1),
        *PLANT_EFFECTS,
        *((_load_effect,) if _load_effect is not None else ()),
):
    EFFECTS.register(_spec.name, _spec, _spec.source)


def register_effect(spec: EffectSpec) -> EffectSpec:
    """Add an effect of your own (one :class:`EffectSpec`); ``--effect``, scenario files and reports then know it.

    Only sensor and actuator effects (a loop stage, ``stage``) can be added; model effects are the backends' edits.
    """
    spec = _checked_stage_effect(spec)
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
    model : the effects the backend edits its own model for (MuJoCo's; empty on the linear backend).
    delay_samples : the loop's actuation delay in control steps (known to the controller's designer).
    """

    values: dict[str, object] = field(default_factory=dict)
    plant: PlantParams = field(default_factory=PlantParams)
    sensor: Sensors | None = None
    actuator: Actuators | None = None
    model: dict[str, object] = field(default_factory=dict)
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


def plant_and_model(values: Mapping[str, object], backend: str,
                    plant: PlantParams) -> tuple[PlantParams, dict[str, object]]:
    """What the backend is built for from typed effect ``values`` (:func:`parse_effects`): the simulated plant (K
    and tau scaled) and the effects the backend applies to its own model (no loop stage is built)."""
    get = lambda n: values.get(n, EFFECTS[n].neutral)  # noqa: E731
    sim_plant = PlantParams(K=plant.K * get("K_scale"), tau=plant.tau * get("tau_scale"))
    edits = backend_type(backend).effects  # the effects this backend applies to its own model
    model: dict[str, object] = {}
    for name, value in values.items():
        spec = EFFECTS[name]
        if spec.where == "model" and value != spec.neutral:
            if name not in edits:
                takers = [b for b in BACKENDS.names() if name in BACKENDS[b].effects]
                raise ConfigError(f"--effect {name} acts on the multibody model; it needs --backend "
                                  f"{' or '.join(takers) or '(none registered)'} (got --backend {backend})")
            model[name] = value
    for name in ("K_scale", "tau_scale"):  # plant effects: the linear model is scaled; a model backend edits
        if name in edits and (get("K_scale") != 1.0 or get("tau_scale") != 1.0):
            model[name] = get(name)
    return sim_plant, model


def build_effects(
    specs: Iterable[str] | Mapping[str, object], backend: str, seed: int, plant: PlantParams, ts: float
) -> EffectSet:
    """Turn ``--effect`` strings (or a mapping) into sensor and actuator stages, plant and MuJoCo settings.

    Effects left at their neutral value do nothing at all, so the run is bit-for-bit the nominal one.
    ``plant`` is the nominal plant (the observer's design model; the linear backend simulates it scaled).
    """
    values = parse_effects(specs)
    get = lambda n: values.get(n, EFFECTS[n].neutral)  # noqa: E731
    sim_plant, model = plant_and_model(values, backend, plant)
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
        model=model,
        delay_samples=int(get("delay_samples")),
    )


def describe_all() -> str:
    """A table of every effect for ``rcbf effects``."""
    rows = [f"{'name':<28}{'unit':<15}{'neutral':<10}{'default':<14}source"]
    for name in EFFECTS.names():
        try:
            s = EFFECTS[name]
        except ConfigError as ex:  # an installed package's broken entry point: listed with why, the rest shown
            rows.append(f"{name:<28}(not loaded: {ex})")
            continue
        default = f"{s.default:.4g}" if isinstance(s.default, float) else str(s.default)
        rows.append(f"{s.name:<28}{s.unit:<15}{s.neutral!s:<10}{default:<14}{s.source}")
    return "\n".join(rows)
