"""The run builder: a typed description of a run (:class:`RunSpec`) turned into its parts and simulated.

Every caller (the CLI, sweeps, the paper's tables, identification, prediction, the Gymnasium env and the tests)
describes a run with a RunSpec and goes through :func:`build`, so the paper's controllers and a user's take the
same path:

1. the effects are parsed into sensor and actuator stages, the simulated plant and MuJoCo model edits;
2. a :class:`~rcbf.core.context.Context` is made (design model, timing, gains, safe set); remedies adjust the
   safe set and the design;
3. the controller and the filter are looked up in their registries (or loaded from user code) and built from
   the context; remedies wrap them;
4. the backend is built from its registry; the reference and the disturbance are sampled.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from types import MappingProxyType

import numpy as np

import rcbf.flex  # noqa: F401 - registers rc-flex and flex-cbf
from rcbf.backends import BACKENDS, BackendRequest, backend_type
from rcbf.core.barriers import AffineBarrier
from rcbf.core.config import CBFParams, ConfigError, ControllerParams, PlantParams, Scenario
from rcbf.core.context import Context
from rcbf.core.controllers import CONTROLLER_ALIASES, CONTROLLERS
from rcbf.core.filters import FILTERS
from rcbf.core.loop import Actuator, ChunkFn, ProgressFn, Sensor, run
from rcbf.core.protocols import Backend, Controller, SafetyFilter
from rcbf.core.references import make_disturbance, make_reference
from rcbf.core.trajectory import Trajectory
from rcbf.parts.effects import EffectSet, build_effects, parse_effects, plant_and_model
from rcbf.parts.remedies import parse_remedy
from rcbf.plugins import instantiate, is_reference, load_reference

# Runs longer than this many control steps are refused: their arrays would not fit in memory (about 250 bytes
# a step in lists and arrays; 5e7 steps, 69 hours at 5 ms, is about 12 GB).
MAX_STEPS = 50_000_000


def _plain(value: object) -> object:
    """A backend option as a JSON value (paths as text)."""
    return value if isinstance(value, (str, int, float, bool, type(None))) else str(value)


def _label(obj: object) -> str:
    """A name for a controller or filter given as an object (for settings and recordings)."""
    if isinstance(obj, str):
        return obj
    if obj is None:
        return "none"
    target = obj if isinstance(obj, type) or callable(obj) and not hasattr(obj, "step") else type(obj)
    return f"{getattr(target, '__module__', '?')}:{getattr(target, '__qualname__', type(obj).__name__)}"


@dataclass(frozen=True)
class RunSpec:
    """A typed description of one run. Everything has the paper's default.

    Parameters
    ----------
    controller : str or object
        A registered name (``pd``, ``rc``; ``pd-cbf``/``rc-cbf`` = that with ``filter="cbf"``), user code as
        ``"FILE.py:NAME"`` / ``"package.module:NAME"``, or a class, factory or instance with ``step(obs)``.
        Classes and factories are called with no argument, or with the :class:`Context` when they take one.
    filter : str or object or None
        ``none``, ``cbf`` (the paper's CBF-QP over every configured barrier) or ``sampled-cbf`` (safe between
        samples too), user code as above (``filter(u_nom, obs)``), or an instance. None: ``cbf`` for the
        ``-cbf`` controller names, else ``none``.
    backend : str
        A registered backend: ``linear`` or ``mujoco``.
    scenario : Scenario
        Reference, amplitude, period, disturbance, duration, control period.
    effects : mapping
        Unmodelled effects by name (see ``rcbf effects``); neutral values change nothing.
    remedy : str
        ``none`` or remedies joined by ``+`` (``predictive``, ``rc-freeze``, ``margin``, ``delay-rc``).
    seed : int
        Seed of random effects (noise).
    backend_options : mapping
        The backend's own options, checked by the backend (``rcbf.backends``): MuJoCo takes ``physics_dt_s`` (s,
        or ``auto``, the default: the largest step that divides Ts and resolves the model), ``integrator`` and
        ``model_path`` (an MJCF; None: the shipped SRV02); the linear backend takes none. :meth:`replace` and
        :func:`simulate` take them by name (``simulate(backend="mujoco", physics_dt_s=1e-4)``).
    plant : PlantParams
        The design model of the controllers and filters; the linear backend simulates it (scaled by the
        ``K_scale``/``tau_scale`` effects).
    gains : ControllerParams
        The paper's PD/RC gains.
    cbf : CBFParams
        The safe set (it defines every run's safety metrics) and the CBF settings.
    barriers : tuple of AffineBarrier
        Extra barriers for the CBF filters, beyond |theta| <= theta_max (and |omega| <= omega_max).
    """

    controller: object = "rc"
    filter: object = None
    backend: str = "linear"
    scenario: Scenario = field(default_factory=Scenario)
    effects: Mapping[str, object] = field(default_factory=dict)
    remedy: str = "none"
    seed: int = 0
    backend_options: Mapping[str, object] = field(default_factory=dict)
    plant: PlantParams = field(default_factory=PlantParams)
    gains: ControllerParams = field(default_factory=ControllerParams)
    cbf: CBFParams = field(default_factory=CBFParams)
    barriers: tuple[AffineBarrier, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "effects", MappingProxyType(dict(self.effects)))
        object.__setattr__(self, "barriers", tuple(self.barriers))
        name, flt = self.controller, self.filter
        if isinstance(flt, str) and not is_reference(flt):  # first: the advice below repeats the filter's name
            FILTERS.lookup(flt)
        if isinstance(name, str) and name in CONTROLLER_ALIASES:
            base, implied = CONTROLLER_ALIASES[name]
            if flt is not None and flt != implied:
                raise ConfigError(f"--controller {name} already means --filter {implied}; "
                                  f"use --controller {base} with --filter {flt}")
        elif isinstance(name, str) and not is_reference(name):
            CONTROLLERS.lookup(name)
        object.__setattr__(self, "backend_options",
                           backend_type(self.backend).check_options(self.backend, self.backend_options))
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise ConfigError(f"--seed must be a whole number >= 0 (got {self.seed!r})")
        if self.scenario.n_steps > MAX_STEPS:
            raise ConfigError(
                f"--duration {self.scenario.duration_s:g} s is {self.scenario.n_steps:.3g} control steps; at most "
                f"{MAX_STEPS:.0e} are allowed ({MAX_STEPS * self.scenario.ts:.3g} s at this --ts)"
            )
        idle = [r.name for r in parse_remedy(self.remedy) if r.acts_on_filter]
        if idle and self.filter_name == "none":
            raise ConfigError(f"--remedy {'+'.join(idle)} changes the safety filter, and this run has none "
                              "(--filter none): it would change nothing; give a --filter or drop the remedy")
        delay = parse_effects(self.effects).get("delay_samples", 0)
        if delay and delay >= self.scenario.n_steps:
            raise ConfigError(f"--effect delay_samples={delay} is not shorter than the run "
                              f"({self.scenario.n_steps} control steps): the plant would never receive a command")

    @property
    def controller_name(self) -> str:
        """The controller without a filter shorthand (``rc`` for ``rc-cbf``), or the user code's label."""
        name = self.controller
        if isinstance(name, str) and name in CONTROLLER_ALIASES:
            return CONTROLLER_ALIASES[name][0]
        return _label(name)

    @property
    def filter_name(self) -> str:
        """The filter this run uses (resolving the ``-cbf`` shorthands)."""
        if self.filter is None:
            name = self.controller
            return CONTROLLER_ALIASES[name][1] if isinstance(name, str) and name in CONTROLLER_ALIASES else "none"
        return _label(self.filter)

    @property
    def label(self) -> str:
        """A short name of the controller and filter, as the paper names them (``rc-cbf``) where it can."""
        c, f = self.controller_name, self.filter_name
        if f == "none":
            return c
        if f == "cbf" and f"{c}-cbf" in CONTROLLER_ALIASES:
            return f"{c}-cbf"
        return f"{c}+{f}"

    def settings(self) -> dict:
        """Every parameter of the run, as plain JSON-able values (what produced a result)."""
        from rcbf import __version__

        scen = asdict(self.scenario)
        return {
            "controller": self.controller_name,
            "filter": self.filter_name,
            "backend": self.backend,
            "effects": dict(self.effects),
            "remedy": self.remedy,
            "seed": self.seed,
            "scenario": scen,
            "plant": asdict(self.plant),
            "gains": {**asdict(self.gains), "q": list(self.gains.q)},
            "cbf": asdict(self.cbf),
            "barriers": [asdict(b) for b in self.barriers],
            "backend_options": {k: _plain(v) for k, v in self.backend_options.items()},
            **self.backend_settings(),
            "rcbf_version": __version__,
        }

    def backend_request(self, fx: EffectSet | None = None) -> BackendRequest:
        """What the backend is built from: the simulated plant, Ts, the model effects and the options (from the
        run's built effects ``fx`` when given; else from its effects' values, no loop stage built)."""
        if fx is not None:
            plant, model = fx.plant, fx.model
        else:
            plant, model = plant_and_model(parse_effects(self.effects), self.backend, self.plant)
        return BackendRequest(plant=plant, ts=self.scenario.ts, effects=model, options=self.backend_options)

    def backend_settings(self) -> dict:
        """What the backend reports of its options for this run (MuJoCo: the physics step ``auto`` resolved to,
        the rule, integrator, model file); empty for the linear backend."""
        return backend_type(self.backend).describe(self.backend_request())

    def backend_option(self, name: str) -> object:
        """The backend option ``name`` this run has (given, or the backend's default)."""
        return backend_type(self.backend).with_defaults(self.backend_options).get(name)

    def finer(self, factor: int) -> RunSpec | None:
        """The same run at a numerical step ``factor`` times finer (the half-step check), or None when the backend
        has no numerical step (the linear backend is exact)."""
        finer = backend_type(self.backend).finer
        return None if finer is None else replace(self, backend_options=finer(dict(self.backend_options), factor))

    def replace(self, **changes) -> RunSpec:
        """A copy with ``changes`` (``scenario``, ``cbf``, ``gains``, ... or their fields by name)."""
        groups = {"scenario": Scenario, "cbf": CBFParams, "gains": ControllerParams, "plant": PlantParams}
        direct = {k: v for k, v in changes.items() if k in {f for f in self.__dataclass_fields__}}
        rest = {k: v for k, v in changes.items() if k not in direct}
        backend = backend_type(direct.get("backend", self.backend))
        if "backend_options" not in direct and direct.get("backend", self.backend) != self.backend:
            # another backend: the options it takes carry over (MuJoCo's step to another model backend), not others
            direct["backend_options"] = {k: v for k, v in self.backend_options.items() if backend.option(k)}
        takes = {o.name for b in BACKENDS.names() for o in BACKENDS[b].options}  # another's: its one-line error
        options = {k: rest.pop(k) for k in list(rest) if k in takes}
        if options:
            direct["backend_options"] = {**direct.get("backend_options", self.backend_options), **options}
        spec = replace(self, **direct)
        for group, cls in groups.items():
            fields_ = {k: rest.pop(k) for k in list(rest) if k in cls.__dataclass_fields__}
            if fields_:
                spec = replace(spec, **{group: replace(getattr(spec, group), **fields_)})
        if rest:
            raise TypeError(f"RunSpec has no field {', '.join(rest)}")
        return spec


@dataclass
class Run:
    """A built run: every part, ready for :func:`rcbf.core.loop.run` (or for the Gymnasium env to step)."""

    spec: RunSpec
    context: Context
    effects: EffectSet
    backend: Backend
    controller: Controller | None
    filter: SafetyFilter | None
    sensor: Sensor | None
    actuator: Actuator | None
    r: np.ndarray
    d: np.ndarray

    def simulate(self, progress: ProgressFn | None = None, on_chunk: ChunkFn | None = None) -> Trajectory:
        """Run the loop once and return the trajectory (see :func:`rcbf.core.loop.run`)."""
        spec, scen = self.spec, self.spec.scenario
        if self.controller is None:
            raise ConfigError("this run was built without a controller (controller=None)")
        return run(
            self.backend, self.controller, self.filter, self.r, self.d,
            theta_max_rad=spec.cbf.theta_max_rad, omega_max_rad_s=spec.cbf.omega_max_rad_s,
            amplitude_rad=scen.amplitude_rad, period_s=scen.period_s, injection=scen.injection,
            sensor=self.sensor, actuator=self.actuator, progress=progress, meta=spec.settings(),
            on_chunk=on_chunk,
        )


def _controller(spec: RunSpec, ctx: Context) -> Controller | None:
    ref = spec.controller
    if ref is None:
        return None
    if isinstance(ref, str):
        if ref in CONTROLLER_ALIASES:
            ref = CONTROLLER_ALIASES[ref][0]
        if not is_reference(ref):
            return CONTROLLERS.lookup(ref)(ctx)
        obj = load_reference(ref, "--controller")
        return instantiate(obj, ctx, "--controller", ref, "step")
    return instantiate(ref, ctx, "--controller", _label(ref), "step")


def _filter(spec: RunSpec, ctx: Context) -> SafetyFilter | None:
    ref = spec.filter_name if spec.filter is None else spec.filter
    if isinstance(ref, str):
        if not is_reference(ref):
            return FILTERS.lookup(ref)(ctx)
        obj = load_reference(ref, "--filter")
        return instantiate(obj, ctx, "--filter", ref, "filter")
    return instantiate(ref, ctx, "--filter", _label(ref), "filter")


@dataclass
class Parts:
    """The parts of a run that do not depend on the backend: effects, context, controller, filter."""

    effects: EffectSet
    context: Context
    controller: Controller | None
    filter: SafetyFilter | None


def build_parts(spec: RunSpec) -> Parts:
    """Effects, context (with the remedies' changes), controller and filter of ``spec`` (steps 1-3)."""
    scen = spec.scenario
    fx = build_effects(spec.effects, spec.backend, seed=spec.seed, plant=spec.plant, ts=scen.ts)
    remedies = parse_remedy(spec.remedy)
    # What the designers know of the plant: the run's effects, over what the backend's own model has built in
    # (a calibrated twin's compliant gear).
    known = {**backend_type(spec.backend).model_facts(spec.backend_request(fx)), **fx.values}
    ctx = Context(ts=scen.ts, period_s=scen.period_s, plant=spec.plant, gains=spec.gains, cbf=spec.cbf,
                  barriers=spec.barriers, delay_samples=fx.delay_samples, effects=tuple(known.items()))
    for rem in remedies:
        ctx = replace(ctx, cbf=rem.cbf(ctx.cbf, ctx, fx))
    for rem in remedies:
        ctx = rem.context(ctx, fx)
    controller = _controller(spec, ctx)
    for rem in remedies:
        controller = rem.controller(controller, ctx, fx) if controller is not None else None
    flt = _filter(spec, ctx)
    for rem in remedies:
        flt = rem.filter(flt, ctx, fx)
    return Parts(fx, ctx, controller, flt)


def build(spec: RunSpec, samples: tuple[np.ndarray, np.ndarray] | None = None) -> Run:
    """Build every part of the run ``spec`` describes (see the module docstring for the order).

    ``samples``: the reference and disturbance already sampled for this scenario (r, d), reused instead of
    sampled again (the Gymnasium env rebuilds its run at every reset).
    """
    scen = spec.scenario
    parts = build_parts(spec)
    fx = parts.effects
    backend = backend_type(spec.backend).factory(spec.backend_request(fx))
    if abs(backend.ts - scen.ts) > 1e-15:
        raise ConfigError(f"backend control period {backend.ts} s differs from --ts {scen.ts} s")
    if samples is not None:
        return Run(spec, parts.context, fx, backend, parts.controller, parts.filter, fx.sensor, fx.actuator,
                   *samples)
    t = np.arange(scen.n_steps) * scen.ts
    with np.errstate(all="ignore"):
        r = make_reference(scen.reference, scen.amplitude_rad, scen.period_s, scen.ramp_fraction,
                           scen.csv_path)(t)
        d = make_disturbance(scen.disturbance)(t) * scen.disturbance_gain
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(d))):
        raise ConfigError("--reference/--amplitude/--period give a non-finite reference")
    return Run(spec, parts.context, fx, backend, parts.controller, parts.filter, fx.sensor, fx.actuator, r, d)


def simulate(spec: RunSpec | None = None, /, *, progress: ProgressFn | None = None, **fields) -> Trajectory:
    """Build and run one closed loop; return its :class:`~rcbf.core.trajectory.Trajectory`.

    Give a :class:`RunSpec`, or its fields as keywords (``simulate(controller="rc", filter="cbf",
    backend="mujoco")``); keywords also override fields of a given spec, and may name fields of its
    scenario, cbf, gains or plant directly (``duration_s=5``, ``theta_max_rad=1.0``).
    """
    spec = spec or RunSpec()
    if fields:
        spec = spec.replace(**fields)
    return build(spec).simulate(progress)


__all__ = ["MAX_STEPS", "Parts", "Run", "RunSpec", "build", "build_parts", "simulate"]
