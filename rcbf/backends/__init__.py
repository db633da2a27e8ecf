"""Plant backends: the exact linear ZOH model and the MuJoCo multibody SRV02, one registry of names."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from rcbf.backends.mujoco.srv02 import INTEGRATOR, PHYSICS_DT_S
from rcbf.core.config import PAPER_TS, PlantParams
from rcbf.core.protocols import Backend, Measurement
from rcbf.core.registry import Registry


@dataclass(frozen=True)
class BackendRequest:
    """What a backend factory is given.

    Attributes
    ----------
    plant : the simulated plant K/(s(tau s+1)) (the linear backend's model; effects have scaled it).
    ts : control period in s.
    physics_dt_s, integrator, model_path : the MuJoCo physics timestep, integrator and MJCF (None: shipped).
    effects : the effects the MuJoCo model is edited for, by name.
    """

    plant: PlantParams = field(default_factory=PlantParams)
    ts: float = PAPER_TS
    physics_dt_s: float | str = PHYSICS_DT_S
    integrator: str = INTEGRATOR
    model_path: str | None = None
    effects: Mapping[str, object] = field(default_factory=dict)


def _linear(req: BackendRequest) -> Backend:
    from rcbf.backends.linear import LinearBackend

    return LinearBackend(req.plant, req.ts)


def _mujoco(req: BackendRequest) -> Backend:
    from rcbf.backends.mujoco.backend import MujocoBackend, MujocoConfig

    kw = {"model_path": req.model_path} if req.model_path else {}
    return MujocoBackend(MujocoConfig(ts=req.ts, physics_dt_s=req.physics_dt_s, integrator=req.integrator,
                                      effects=dict(req.effects), **kw))


BACKENDS: Registry[Callable[[BackendRequest], Backend]] = Registry("backend", "--backend")
BACKENDS.register("linear", _linear, "the ideal model K/(s(tau s+1)) stepped exactly under the zero-order hold")
BACKENDS.register("mujoco", _mujoco, "the MJCF SRV02 (DC motor, gearbox, load) stepped by MuJoCo")


def make_backend(name: str, request: BackendRequest | None = None) -> Backend:
    """The backend registered as ``name``, built for ``request``."""
    return BACKENDS.lookup(name)(request or BackendRequest())


def register_backend(name: str, factory: Callable[[BackendRequest], Backend], help: str = "") -> None:
    """Make a backend factory (called with a :class:`BackendRequest`) available by ``name``."""
    BACKENDS.register(name, factory, help)


__all__ = ["BACKENDS", "Backend", "BackendRequest", "Measurement", "make_backend", "register_backend"]
