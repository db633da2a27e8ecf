"""The MuJoCo backend as registered: its options (physics step, integrator, model file), checked and reported."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from rcbf.backends import BackendOption, BackendRequest, BackendType
from rcbf.backends.mujoco.config import INTEGRATORS, MujocoConfig, model_drive
from rcbf.backends.mujoco.effects import EDITS
from rcbf.backends.mujoco.srv02 import INTEGRATOR, PHYSICS_DT_S
from rcbf.backends.mujoco.timestep import AUTO, electrical_tau, parse_physics_dt, resolve_physics_dt
from rcbf.core.config import ConfigError


def _physics_dt(value: object) -> object:
    """``auto``, ``auto/N`` or a finite step > 0 in s."""
    if isinstance(value, str) and not value.startswith(AUTO):
        try:
            value = float(value)  # a number given as text (the command line, a scenario file)
        except ValueError:
            pass
    try:
        base, _ = parse_physics_dt(value)
    except (TypeError, ValueError):
        raise ConfigError(f"--physics-dt must be auto or a finite number > 0 s (got {value!r})") from None
    if base == AUTO:
        return value
    if isinstance(value, bool) or not (math.isfinite(base) and base > 0):
        raise ConfigError(f"--physics-dt must be auto or a finite number > 0 s (got {value!r})")
    return float(base)


def _integrator(value: object) -> str:
    if value not in INTEGRATORS:
        raise ConfigError(f"--integrator must be one of {', '.join(INTEGRATORS)} (got {value!r})")
    return str(value)


def _model(value: object) -> str | None:
    if value is None:
        return None
    if not isinstance(value, (str, Path)) or not str(value):
        raise ConfigError(f"--model must be the path of an MJCF file (got {value!r})")
    return str(value)


OPTIONS = (
    BackendOption("physics_dt_s", "--physics-dt", AUTO, _physics_dt,
                  "physics timestep in s, or auto: the largest that divides Ts and resolves the model"),
    BackendOption("integrator", "--integrator", INTEGRATOR, _integrator,
                  f"MuJoCo integrator: {', '.join(INTEGRATORS)}"),
    BackendOption("model_path", "--model", None, _model, "an MJCF file (when not given: the shipped SRV02)"),
)


def _config(req: BackendRequest) -> MujocoConfig:
    """The backend's configuration for ``req`` (checked: physics step against Ts and the effects, integrator)."""
    opts = MUJOCO.with_defaults(req.options)
    kw = {"model_path": opts["model_path"]} if opts["model_path"] else {}
    return MujocoConfig(ts=req.ts, physics_dt_s=opts["physics_dt_s"], integrator=opts["integrator"],
                        effects=dict(req.effects), **kw)


def _factory(req: BackendRequest):
    from rcbf.backends.mujoco.backend import MujocoBackend

    return MujocoBackend(_config(req))


def _drive(req: BackendRequest):
    """The lumped drive of the request's model file (None for the shipped model: its datasheet values)."""
    return model_drive(MUJOCO.with_defaults(req.options)["model_path"])


def _settings(req: BackendRequest) -> dict:
    """The step the run takes (``auto`` resolved for its model effects), the rule that chose it, integrator, model."""
    opts = MUJOCO.with_defaults(req.options)
    rule = opts["physics_dt_s"]
    dt = float(rule) if not isinstance(rule, str) else resolve_physics_dt(rule, req.effects, req.ts,
                                                                           opts["integrator"], _drive(req))
    return {"physics_dt_s": dt, "physics_dt_rule": str(rule), "integrator": opts["integrator"],
            "model_path": opts["model_path"]}


def _facts(req: BackendRequest) -> dict[str, object]:
    """A model file's own compliant gear, as the stiffness effect a designer would declare (rc-flex reads it)."""
    drive = _drive(req)
    if drive is None or not math.isfinite(drive.mesh_stiffness):
        return {}
    return {"gear_stiffness_Nm_per_rad": drive.mesh_stiffness}


# Of the closed loop's wall time per simulated second at the 0.1 ms reference step, the share that scales with the
# number of physics steps (bench/speed_mujoco.py: bare mj_step 79.3 of 89.9 ms, 2026-12-17); the rest is the
# controller, filter and loop of each control step.
PHYSICS_SHARE = 79.3 / 89.9


def _wall_factor(req: BackendRequest) -> float:
    """The run's cost against one at the reference step: the physics part scales as PHYSICS_DT_S / its step."""
    dt = _settings(req)["physics_dt_s"]
    return (1 - PHYSICS_SHARE) + PHYSICS_SHARE * PHYSICS_DT_S / dt


def _finer(options: Mapping[str, object], factor: int) -> dict[str, object]:
    """The options of the same run at a physics step ``factor`` times finer (``auto/N`` -> ``auto/(N factor)``)."""
    rule = options.get("physics_dt_s", AUTO)
    base, divisor = parse_physics_dt(rule)
    finer = f"{AUTO}/{divisor * factor}" if base == AUTO else float(base) / factor
    return {**options, "physics_dt_s": finer}


def _numerics_note(req: BackendRequest) -> str:
    """With an armature inductance (the effect's or the model's own): MuJoCo's dcmotor integrates the current at
    first order (rcbf.backends.mujoco.timestep), so the half-step spread halves with the step and stays over it."""
    if electrical_tau(req.effects, _drive(req)) <= 0:
        return ""
    return ("with an armature inductance MuJoCo's dcmotor integrates the current at first order, so the spread "
            "halves with the step and no affordable step is within the tolerance (docs/mujoco-servo.md)")


MUJOCO = BackendType(_factory, OPTIONS, settings=_settings, finer=_finer, effect_specs=tuple(EDITS.values()),
                    check=_config, wall_s_per_sim_s=1 / 11, facts=_facts, wall_factor=_wall_factor,
                    numerics_note=_numerics_note)
