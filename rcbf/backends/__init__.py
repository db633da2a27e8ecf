"""Plant backends: the exact linear ZOH model and the MuJoCo multibody SRV02, one registry of names.

A backend is registered as a :class:`BackendType`: its factory, the options it takes (the MuJoCo physics step,
integrator and model file; the linear backend takes none), how it checks them, and what it reports of them in a
run's settings. A run carries its backend's options as an opaque mapping (``RunSpec.backend_options``): only the
backend reads them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from rcbf.core.config import PAPER_TS, ConfigError, PlantParams
from rcbf.core.protocols import Backend, Measurement
from rcbf.core.registry import Registry


@dataclass(frozen=True)
class BackendRequest:
    """What a backend factory is given.

    Attributes
    ----------
    plant : the simulated plant K/(s(tau s+1)) (the linear backend's model; effects have scaled it).
    ts : control period in s.
    effects : the effects the backend's model is edited for, by name (the ``where="model"`` effects).
    options : the backend's own options by name (e.g. MuJoCo's ``physics_dt_s``), already checked.
    """

    plant: PlantParams = field(default_factory=PlantParams)
    ts: float = PAPER_TS
    effects: Mapping[str, object] = field(default_factory=dict)
    options: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class BackendOption:
    """One option of a backend: its name in ``backend_options``, its command-line flag, default and check.

    ``check(value)`` returns the typed value or raises :class:`ConfigError` naming ``flag`` and what is allowed.
    """

    name: str
    flag: str
    default: object
    check: Callable[[object], object]
    help: str = ""


@dataclass(frozen=True)
class BackendType:
    """A registered backend.

    Attributes
    ----------
    factory : ``factory(BackendRequest) -> Backend``.
    options : the options it takes (none for an exact model).
    settings : ``settings(request) -> dict``: what a run's settings report of its options (e.g. the physics step
        ``auto`` resolved to); default: the options as given.
    finer : ``finer(options, factor) -> options``: the same run at a numerical step ``factor`` times finer (the
        half-step check, ensembles); None for a backend without a numerical step (exact).
    effect_specs : the records of the effects it applies to its own model (``EffectSpec.where == "model"``, and
        the plant effects it applies as edits); their names are :attr:`effects`.
    wall_s_per_sim_s : about how many wall seconds one simulated second takes (for a long run's time estimate;
        measured in bench/speed_linear.py and bench/speed_mujoco.py), at the backend's reference settings;
        ``wall_factor(request)`` scales it for a request's own (MuJoCo: its physics step).
    facts : ``facts(request) -> {effect name: value}``: what the backend's own model has built in, in the words
        of the effects, for the designers (a calibrated twin's gear stiffness); None: nothing.
    check : ``check(request)``: raises a one-line ConfigError for a request it cannot be built for (checked
        before any run, without building the model); None: every request is fine.
    numerics_note : ``numerics_note(request) -> str``: why such a run may not converge in its numerical step,
        said beside the half-step check's warning ("" or None: nothing known).
    """

    factory: Callable[[BackendRequest], Backend]
    options: tuple[BackendOption, ...] = ()
    settings: Callable[[BackendRequest], dict] | None = None
    finer: Callable[[Mapping[str, object], int], Mapping[str, object]] | None = None
    effect_specs: tuple = ()
    check: Callable[[BackendRequest], None] | None = None
    wall_s_per_sim_s: float = 1 / 16
    facts: Callable[[BackendRequest], Mapping[str, object]] | None = None
    wall_factor: Callable[[BackendRequest], float] | None = None
    numerics_note: Callable[[BackendRequest], str] | None = None

    @property
    def effects(self) -> tuple[str, ...]:
        """The names of the effects this backend applies to its own model."""
        return tuple(s.name for s in self.effect_specs)

    def option(self, name: str) -> BackendOption | None:
        return next((o for o in self.options if o.name == name), None)

    def check_options(self, backend: str, options: Mapping[str, object]) -> Mapping[str, object]:
        """``options`` typed and checked, or a one-line ConfigError (an option this backend does not take)."""
        if not isinstance(options, Mapping):
            raise ConfigError(f"backend_options must be a mapping of option name to value (got {options!r})")
        typed = {}
        for name, value in options.items():
            opt = self.option(name)
            if opt is None:
                takers = [n for n in BACKENDS.names() if BACKENDS[n].option(name) is not None]
                flag = BACKENDS[takers[0]].option(name).flag if takers else name
                where = f"--backend {' or '.join(takers)}" if takers else "no backend"
                raise ConfigError(f"{flag} is an option of {where}, not of --backend {backend}")
            typed[name] = opt.check(value)
        return MappingProxyType(typed)

    def with_defaults(self, options: Mapping[str, object]) -> dict[str, object]:
        """Every option of this backend: those given, the defaults for the rest."""
        return {o.name: options.get(o.name, o.default) for o in self.options}

    def check_request(self, request: BackendRequest) -> None:
        """Raise a one-line ConfigError if this backend cannot be built for ``request`` (cheap: no model built)."""
        if self.check is not None:
            self.check(request)

    def wall_s(self, request: BackendRequest, duration_s: float) -> float:
        """About how many wall seconds a run of ``duration_s`` simulated seconds takes (an estimate)."""
        factor = self.wall_factor(request) if self.wall_factor is not None else 1.0
        return duration_s * self.wall_s_per_sim_s * factor

    def model_facts(self, request: BackendRequest) -> dict[str, object]:
        """The effect values the backend's model has built in (empty for the shipped model)."""
        return dict(self.facts(request)) if self.facts is not None else {}

    def note(self, request: BackendRequest) -> str:
        """Why a run of ``request`` may not converge in its numerical step ("" when nothing is known)."""
        return self.numerics_note(request) if self.numerics_note is not None else ""

    def describe(self, request: BackendRequest) -> dict:
        """The options as a run's settings report them."""
        if self.settings is not None:
            return self.settings(request)
        return self.with_defaults(request.options)


def _linear(req: BackendRequest) -> Backend:
    from rcbf.backends.linear import LinearBackend

    return LinearBackend(req.plant, req.ts)


BACKENDS: Registry[BackendType] = Registry("backend", "--backend")
BACKENDS.register("linear", BackendType(_linear, wall_s_per_sim_s=1 / 300),
                  "the ideal model K/(s(tau s+1)) stepped exactly under the zero-order hold")


def _register_mujoco() -> None:
    from rcbf.backends.mujoco.options import MUJOCO

    BACKENDS.register("mujoco", MUJOCO, "the MJCF SRV02 (DC motor, gearbox, load) stepped by MuJoCo")


_register_mujoco()


def backend_type(name: str) -> BackendType:
    """The backend registered as ``name`` (a one-line ConfigError naming the allowed ones otherwise)."""
    return BACKENDS.lookup(name)


def make_backend(name: str, request: BackendRequest | None = None) -> Backend:
    """The backend registered as ``name``, built for ``request``."""
    return BACKENDS.lookup(name).factory(request or BackendRequest())


def register_backend(name: str, factory: Callable[[BackendRequest], Backend] | BackendType, help: str = "") -> None:
    """Make a backend available by ``name``: a factory (called with a :class:`BackendRequest`; no options) or a
    :class:`BackendType` with its options."""
    BACKENDS.register(name, factory if isinstance(factory, BackendType) else BackendType(factory), help)


__all__ = ["BACKENDS", "Backend", "BackendOption", "BackendRequest", "BackendType", "Measurement", "backend_type",
           "make_backend", "register_backend"]
