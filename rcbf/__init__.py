"""rcbf: a servo test bench for safe periodic tracking, for the paper's controllers and yours.

The public surface (everything else may move):

- describe and run: :class:`RunSpec`, :func:`simulate`, :func:`build`, :class:`Scenario`, the parameter
  classes, :class:`Context` (what a controller or filter is built from);
- bring your own: the :class:`Controller` and :class:`SafetyFilter` protocols (see :class:`Observation`,
  :class:`FilterResult`), :class:`Backend`, and ``register_*`` to name yours;
- the built-ins: :class:`PDController`, :class:`RCController`, :class:`CBFFilter`, :class:`SampledCBFFilter`,
  :class:`ViableCBFFilter`, :class:`AffineBarrier`, :class:`LinearBackend`, :class:`MujocoBackend`;
- results and views: :class:`Trajectory`, :func:`compute_metrics`, :func:`save_recording`,
  :func:`read_recording` (a recording's signals back as arrays), :func:`write_trace_csv`.

Modules that import MuJoCo or Rerun are loaded on first use of their names.
"""

from __future__ import annotations

import importlib

__version__ = "0.2.0"

# name -> module that defines it (imported on first access, PEP 562).
_EXPORTS = {
    "RunSpec": "rcbf.builder",
    "Run": "rcbf.builder",
    "build": "rcbf.builder",
    "simulate": "rcbf.builder",
    "Scenario": "rcbf.core.config",
    "PlantParams": "rcbf.core.config",
    "ControllerParams": "rcbf.core.config",
    "CBFParams": "rcbf.core.config",
    "ConfigError": "rcbf.core.config",
    "Context": "rcbf.core.context",
    "Controller": "rcbf.core.protocols",
    "SafetyFilter": "rcbf.core.protocols",
    "Backend": "rcbf.core.protocols",
    "Observation": "rcbf.core.protocols",
    "FilterResult": "rcbf.core.protocols",
    "Measurement": "rcbf.core.protocols",
    "RunError": "rcbf.core.loop",
    "PDController": "rcbf.core.controllers",
    "RCController": "rcbf.core.controllers",
    "register_controller": "rcbf.core.controllers",
    "CBFFilter": "rcbf.core.cbf",
    "SampledCBFFilter": "rcbf.core.sampled_cbf",
    "ViableCBFFilter": "rcbf.core.viable_cbf",
    "register_filter": "rcbf.core.filters",
    "AffineBarrier": "rcbf.core.barriers",
    "EffectSpec": "rcbf.parts.effects",
    "register_effect": "rcbf.parts.effects",
    "Stepper": "rcbf.core.stepper",
    "LinearBackend": "rcbf.backends.linear",
    "MujocoBackend": "rcbf.backends.mujoco.backend",
    "MujocoConfig": "rcbf.backends.mujoco.config",
    "register_backend": "rcbf.backends",
    "Trajectory": "rcbf.core.trajectory",
    "compute_metrics": "rcbf.core.metrics",
    "save_recording": "rcbf.views.recording",
    "read_recording": "rcbf.views.readback",
    "write_trace_csv": "rcbf.views.trace",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rcbf' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
