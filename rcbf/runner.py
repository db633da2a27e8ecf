"""Builds a run from configuration: design the controllers, make the backend, sample the signals, simulate."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from rcbf.backends.base import Backend
from rcbf.backends.linear import LinearBackend
from rcbf.core.cbf import SafetyFilter
from rcbf.core.config import CBFParams, ConfigError, ControllerParams, PlantParams, Scenario
from rcbf.core.controllers import Nominal
from rcbf.core.design import design_rc
from rcbf.core.loop import Actuator, ProgressFn, Sensor, run
from rcbf.core.plant import continuous_model
from rcbf.core.references import make_disturbance, make_reference
from rcbf.core.trajectory import Trajectory

BACKENDS = ("linear", "mujoco")


def make_backend(name: str, plant: PlantParams, ts: float, **mujoco_kwargs) -> Backend:
    """The named backend: ``linear`` (exact ZOH of K/(s(tau s+1))) or ``mujoco`` (the MJCF SRV02)."""
    if name == "linear":
        return LinearBackend(plant, ts)
    if name == "mujoco":
        from rcbf.backends.mujoco.backend import MujocoBackend, MujocoConfig

        return MujocoBackend(MujocoConfig(ts=ts, **mujoco_kwargs))
    raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)} (got {name!r})")


def n_steps_for(duration_s: float, ts: float) -> int:
    """Control steps in a run: round(duration / Ts), at least 1."""
    n = round(duration_s / ts)
    if n < 1:
        raise ConfigError(f"--duration must be at least one control period ({ts} s)")
    return n


def simulate(
    scenario: Scenario,
    plant: PlantParams | None = None,
    controller: ControllerParams | None = None,
    cbf: CBFParams | None = None,
    backend: str | Backend = "linear",
    sensor: Sensor | None = None,
    actuator: Actuator | None = None,
    design_plant: PlantParams | None = None,
    progress: ProgressFn | None = None,
    mujoco_kwargs: dict | None = None,
    nominal_hook=None,
    wrap_filter=None,
    design_P=None,
) -> Trajectory:
    """Run one scenario and return its trajectory.

    Parameters
    ----------
    scenario : controller, reference, disturbance, duration.
    plant : the plant simulated by the linear backend (paper values by default).
    controller, cbf : PD/RC and CBF parameters (paper values by default).
    backend : ``linear``, ``mujoco`` or a ready Backend instance.
    design_plant : the model the controllers are designed on, if it differs from ``plant`` (model mismatch).
    nominal_hook, wrap_filter, design_P : remedy hooks (see :mod:`rcbf.robustness.remedies`); ``design_P`` replaces the
        discrete plant the RC is designed on.
    """
    plant = plant or PlantParams()
    controller = controller or ControllerParams()
    cbf = cbf or CBFParams()
    design_plant = design_plant or plant
    design = design_rc(design_plant, controller, P=design_P)
    be = backend if not isinstance(backend, str) else make_backend(
        backend, plant, controller.ts, **(mujoco_kwargs or {})
    )
    if abs(be.ts - controller.ts) > 1e-15:
        raise ConfigError(f"backend control period {be.ts} s differs from --ts {controller.ts} s")
    nominal = Nominal(design, use_rc=scenario.uses_rc)
    safety = SafetyFilter(continuous_model(design_plant), cbf) if scenario.uses_cbf else None
    if safety is not None and wrap_filter is not None:
        safety = wrap_filter(safety)
    n = n_steps_for(scenario.duration_s, controller.ts)
    t = np.arange(n) * controller.ts
    r = make_reference(
        scenario.reference, scenario.amplitude_rad, controller.period_s, scenario.ramp_fraction,
        scenario.csv_path,
    )(t)
    d = make_disturbance(scenario.disturbance)(t) * scenario.disturbance_gain
    meta = {
        **asdict(scenario),
        "backend": be.name,
        "period_s": controller.period_s,
        "ts": controller.ts,
        "theta_max_rad": cbf.theta_max_rad,
        "lambda": cbf.lambda_,
        "K": plant.K,
        "tau": plant.tau,
    }
    return run(
        be, nominal, safety, r, d, cbf.theta_max_rad, scenario.injection, sensor, actuator, progress, meta,
        nominal_hook,
    )
