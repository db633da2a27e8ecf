"""An effect is one record: its values, bounds, stage, label and direction in one EffectSpec, and a new effect is one
registration (README, "Extending rcbf")."""

from __future__ import annotations

import math

import numpy as np
import pytest

import rcbf
from rcbf.backends.mujoco.config import MujocoConfig
from rcbf.backends.mujoco.effects import EDITS, EFFECT_NEUTRAL
from rcbf.core.config import ConfigError, PlantParams
from rcbf.core.stepper import Actuator
from rcbf.parts.effects import EFFECTS, EffectSpec, build_effects, parse_effect, register_effect
from rcbf.robustness.axes import effect_size, smaller_is_larger, two_sided


class AmplifierGain(Actuator):
    """The amplifier's gain off by a factor: u -> gain u."""

    def __init__(self, gain: float) -> None:
        self.gain = gain

    def apply(self, u: float) -> float:
        return self.gain * u


def test_a_new_effect_is_one_record_and_one_registration():
    spec = EffectSpec("amp_gain_test", "-", 1.0, 0.9, "actuator", "example: a 10 % low amplifier gain",
                      low=0.1, high=10.0, high_reason="not an amplifier", label="gain", grows="both",
                      stage=lambda value, inputs: AmplifierGain(float(value)))
    try:
        register_effect(spec)
        assert parse_effect("amp_gain_test=0.5") == ("amp_gain_test", 0.5)
        with pytest.raises(ConfigError, match="amp_gain_test must be >= 0.1 and <= 10"):
            parse_effect("amp_gain_test=20")
        base = rcbf.simulate(controller="pd", duration_s=0.5)
        half = rcbf.simulate(controller="pd", duration_s=0.5, effects={"amp_gain_test": 0.5})
        # The plant received half the commanded voltage at every step (independent of the loop's response).
        assert np.array_equal(half.u, 0.5 * half.u_nom) and not np.array_equal(half.theta, base.theta)
        assert effect_size("amp_gain_test", 0.5) == pytest.approx(math.log(2)) and two_sided("amp_gain_test")
    finally:
        EFFECTS._entries.pop("amp_gain_test", None)
        EFFECTS._help.pop("amp_gain_test", None)


def test_an_actuator_effect_without_a_stage_is_refused():
    with pytest.raises(ValueError, match="stage factory"):
        register_effect(EffectSpec("no_stage_test", "-", 0.0, 1.0, "actuator", "x"))


def test_a_model_effect_is_one_record_shared_by_the_registry_and_the_backend():
    # The MuJoCo backend validates its effects with the records the registry holds (not a copy of their ranges):
    # the same object, and a value the record refuses is refused by the backend's configuration with its words.
    model = [s for s in EFFECTS.values() if s.where == "model"]
    assert {s.name for s in model} == {"inductance_H", "coulomb_Nm", "backlash_rad", "gear_stiffness_Nm_per_rad",
                                       "cogging_Nm", "load"}
    for spec in (*model, EFFECTS["K_scale"], EFFECTS["tau_scale"]):
        assert EDITS[spec.name] is spec
        assert EFFECT_NEUTRAL[spec.name] == spec.neutral
    too_much = EFFECTS["coulomb_Nm"].high * 1.01
    with pytest.raises(ConfigError) as from_record:
        EFFECTS["coulomb_Nm"].check(too_much)
    with pytest.raises(ConfigError) as from_backend:
        MujocoConfig(effects={"coulomb_Nm": too_much})
    assert str(from_backend.value) == str(from_record.value) and "stall torque" in str(from_record.value)


def test_a_model_effect_on_a_backend_without_that_edit_names_the_backends_that_have_it():
    with pytest.raises(ConfigError, match=r"--effect backlash_rad acts on the multibody model; it needs --backend "
                                          r"mujoco \(got --backend linear\)"):
        build_effects({"backlash_rad": 0.01}, "linear", 0, PlantParams(), 0.005)


def test_every_effect_takes_its_neutral_and_default_and_refuses_beyond_its_bounds():
    for spec in EFFECTS.values():
        assert spec.check(spec.neutral) == spec.neutral
        assert spec.check(spec.default) == spec.default
        if spec.kind is not str and math.isfinite(spec.high):
            with pytest.raises(ConfigError, match=spec.name):
                spec.check(spec.high * 2 + 1)
        assert spec.label, spec.name


def test_direction_comes_from_the_record():
    assert smaller_is_larger("encoder_cpr") and smaller_is_larger("gear_stiffness_Nm_per_rad")
    assert not smaller_is_larger("backlash_rad") and two_sided("K_scale")
    assert effect_size("encoder_cpr", 4096) == pytest.approx(1 / 4096)


def test_the_documented_effect_example_runs_as_written():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "extending.md").read_text()
    block = text.split("## An effect of your own", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    scope: dict = {}
    try:
        exec(block, scope)  # noqa: S102 - the README's own example
        assert scope["traj"].n_steps == scope["traj"].n_planned
        assert scope["traj"].meta["effects"] == {"amp_gain": 0.9}
        nominal = rcbf.simulate(controller="rc-cbf")
        assert not np.array_equal(scope["traj"].theta, nominal.theta)
    finally:
        EFFECTS._entries.pop("amp_gain", None)
        EFFECTS._help.pop("amp_gain", None)


def test_every_model_effect_of_the_mujoco_backend_has_its_edit():
    from rcbf.backends.mujoco.edits import APPLIED_WHILE_STEPPING, MODEL_EDITS

    assert set(MODEL_EDITS) | set(APPLIED_WHILE_STEPPING) == set(EDITS)
    assert not set(MODEL_EDITS) & set(APPLIED_WHILE_STEPPING)
