"""The record of one unmodelled effect (:class:`EffectSpec`) and the plant effects every backend takes.

An effect is one record: its name and unit, neutral value, realistic default with its source, where it acts, the
values it takes (with the reason for the upper bound), its plot label and the direction in which it grows, and, for
a sensor or actuator effect, the factory of its loop stage. The records of the loop stages live in
:mod:`rcbf.parts.effects`, those of a backend's model edits with the backend (:mod:`rcbf.backends.mujoco.effects`);
every record is registered in one registry, ``rcbf.parts.effects.EFFECTS``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rcbf.core.config import ConfigError

MAX_SCALE = 1e3  # K_scale, tau_scale: a factor of 1000 is another machine, not a tolerance

# ``stage(value, StageInputs) -> Sensor | Actuator`` (rcbf.parts.effects.StageInputs)
StageFactory = Callable[[object, object], object]


@dataclass(frozen=True)
class EffectSpec:
    """One effect, whole: what it is, the values it takes, how it acts, how reports show it.

    Parameters
    ----------
    name, unit : its ``--effect`` name and unit (``-`` for none).
    neutral : the value that leaves a run unchanged (bit for bit).
    default : a realistic value, with ``source`` saying where it comes from.
    where : ``"sensor"`` or ``"actuator"`` (a loop stage built by ``stage``), ``"plant"`` (the simulated plant's K
        or tau; a backend with a model of its own applies them as edits) or ``"model"`` (an edit of a backend's
        model, e.g. :mod:`rcbf.backends.mujoco.edits`; the backend lists the edits it makes).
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



# The plant effects: the linear backend's K and tau scaled; a backend with a model of its own edits it for them.
PLANT_EFFECTS = (
    EffectSpec("K_scale", "-", 1.0, 1.12, "plant", "SRV02 manual: kt, km, Rm vary +/-12 %", low=1 / MAX_SCALE,
               high=MAX_SCALE, high_reason="another machine, not a tolerance", label="K", grows="both"),
    EffectSpec("tau_scale", "-", 1.0, 1.10, "plant", "SRV02 manual: Jm varies +/-10 %", low=1 / MAX_SCALE,
               high=MAX_SCALE, high_reason="another machine, not a tolerance", label="tau", grows="both"),
)

__all__ = ["MAX_SCALE", "PLANT_EFFECTS", "EffectSpec", "StageFactory"]
