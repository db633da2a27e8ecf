"""Remedies for the safety failures the robustness sweep finds (beyond the paper). See README "Robustness"."""

from __future__ import annotations

from collections.abc import Callable

from rcbf.config import CBFParams, ControllerParams, PlantParams
from rcbf.loop import Actuator, Sensor

REMEDIES = ("none",)

NominalHook = Callable[..., None] | None


def apply_remedy(
    name: str, fx, plant: PlantParams, ctrl: ControllerParams
) -> tuple[CBFParams, Sensor | None, Actuator | None, NominalHook]:
    """The CBF parameters, sensor, actuator and nominal-controller hook for a remedy."""
    if name == "none":
        return fx.cbf, fx.sensor, fx.actuator, None
    raise ValueError(f"remedy must be one of {', '.join(REMEDIES)} (got {name!r})")
