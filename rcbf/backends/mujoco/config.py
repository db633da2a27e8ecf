"""How the MuJoCo SRV02 is built and stepped: model file, physics timestep, integrator, effects (validated)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from rcbf.backends.mujoco.effects import EDITS, EFFECT_NEUTRAL, LOAD_CHOICES  # noqa: F401 - re-exported
from rcbf.backends.mujoco.srv02 import INTEGRATOR, MODEL_PATH, PHYSICS_DT_S, RM_OHM
from rcbf.core.config import PAPER_TS, ConfigError

DEFAULT_MODEL_PATH = MODEL_PATH
INTEGRATORS = ("RK4", "Euler", "implicit", "implicitfast")
EFFECT_OPTIONS = ("cogging_poles",)  # settings of an effect, not effects themselves
# Largest dt/T for which an integrator is stable on x' = -x/T (real-axis limit of its stability region).
EXPLICIT_STABILITY = {"RK4": 2.785, "Euler": 2.0}
# Damping ratio of the compliant gear mesh's mode (estimate: lightly damped steel gearing is 0.02-0.1).
MESH_DAMPING_RATIO = 0.05
# Time constant of the tooth contact at the ends of the backlash (the joint limit's solref), in s: a physical
# property of the model, the same at every physics step (it was 4 physics steps at 0.1 ms before; tying it to the
# step made the contact stiffer as the step shrank, so a finer step simulated another gear, not the same gear
# better). MuJoCo needs the step at most half of it.
MESH_CONTACT_TIMECONST_S = 4e-4
# Physics steps per control period at most: 1e5 (50 ns at Ts = 5 ms) is already 1000 times finer than RK4 needs
# to hold the linear model to 1e-11 rad, and each costs about 5 us.
MAX_SUBSTEPS = 100_000
MESH_JOINT = "gear_mesh"  # the compliance/backlash hinge between gear_output and load, when added


@dataclass(frozen=True)
class MujocoConfig:
    """How to build and step the MuJoCo SRV02.

    Parameters
    ----------
    model_path : Path
        The MJCF file; default the SRV02 shipped inside the package (``rcbf/backends/mujoco/srv02.xml``, a link to
        the repository's ``models/srv02.xml``).
    physics_dt_s : float or str
        Physics timestep in s; overrides the XML's. The control period must be a whole number of them.
        ``auto`` (``auto/N``: that divided by N): the largest step that divides ``ts`` and resolves the model's
        fastest dynamics (:mod:`rcbf.backends.mujoco.timestep`); it is resolved to a number here, and the hold
        extremes are then refined between physics steps (``refine_extremes``).
    ts : float
        Control period in s (the ZOH hold time of one `step`).
    integrator : str
        MuJoCo integrator: ``RK4`` (default; matches the exact ZOH model), ``Euler``, ``implicit``,
        ``implicitfast``.
    effects : Mapping[str, object]
        Unmodelled-dynamics hooks, each neutral by default (see `EFFECT_NEUTRAL`):
        ``inductance_H`` armature inductance in H (electrical time constant L/Rm kept);
        ``coulomb_Nm`` Coulomb friction on the load shaft in N m (MuJoCo `frictionloss`);
        ``cogging_Nm`` cogging torque amplitude at the motor shaft in N m, ``cogging_poles`` cycles per motor
        turn (default 4);
        ``backlash_rad`` total play in rad and ``gear_stiffness_Nm_per_rad`` mesh stiffness in N m/rad of a
        hinge ``gear_mesh`` added between ``gear_output`` and ``load``; theta is then the load's angle
        (load_shaft + gear_mesh), as the SRV02's encoder sits after the gear train, so the play and the spring
        are inside the loop;
        ``K_scale`` factor on the voltage reaching the motor (K scaled, tau kept);
        ``tau_scale`` factor on tau at unchanged K (the rotor inertia absorbs the change);
        ``load`` ``nominal`` (as in the XML), ``disc``, ``bar`` or ``none``.
    """

    model_path: Path = DEFAULT_MODEL_PATH
    physics_dt_s: float = PHYSICS_DT_S
    ts: float = PAPER_TS
    integrator: str = INTEGRATOR
    effects: Mapping[str, object] = field(default_factory=dict)
    refine_extremes: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "model_path", Path(self.model_path))
        object.__setattr__(self, "effects", MappingProxyType(dict(self.effects)))
        if isinstance(self.physics_dt_s, str):
            self._resolve_auto()
        if not (math.isfinite(self.physics_dt_s) and self.physics_dt_s > 0):
            raise ConfigError(f"--physics-dt must be a finite number > 0 s (got {self.physics_dt_s!r})")
        if not (math.isfinite(self.ts) and self.ts > 0):
            raise ConfigError(f"--ts must be a finite number > 0 s (got {self.ts!r})")
        ratio = self.ts / self.physics_dt_s
        if ratio > MAX_SUBSTEPS:
            raise ConfigError(f"--physics-dt {self.physics_dt_s:g} s is {ratio:.3g} physics steps per control "
                              f"period; at most {MAX_SUBSTEPS:.0e} (--physics-dt >= {self.ts / MAX_SUBSTEPS:.3g} s)")
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(
                f"--physics-dt must divide the control period --ts {self.ts:g} s into whole steps "
                f"(ts/dt = {ratio:.6g})"
            )
        if self.integrator not in INTEGRATORS:
            raise ConfigError(
                f"--integrator must be one of {', '.join(INTEGRATORS)} (got {self.integrator!r})"
            )
        allowed = (*EDITS, *EFFECT_OPTIONS)
        for name, value in self.effects.items():
            if name in EDITS:  # its record (rcbf.backends.mujoco.effects) says what values it takes
                EDITS[name].check(value)
            elif name in EFFECT_OPTIONS:
                if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                    raise ConfigError(f"--effect {name} must be a finite number > 0 (got {value!r})")
            else:
                raise ConfigError(f"--effect must be one of {', '.join(allowed)} (got {name!r})")
        inductance = self.effect("inductance_H")
        bound = EXPLICIT_STABILITY.get(self.integrator)
        if inductance > 0 and bound is not None and self.physics_dt_s > bound * inductance / RM_OHM:
            # The armature current is integrated explicitly: dt must stay within the integrator's stability
            # bound for the electrical time constant L/Rm (RK4: dt/T <= 2.785; Euler: dt/T <= 2).
            raise ConfigError(
                f"--effect inductance_H={inductance:g} needs --physics-dt <= {bound * inductance / RM_OHM:.3g} s "
                f"with {self.integrator} (electrical time constant L/Rm = {inductance / RM_OHM:.3g} s)"
            )
        if self.effect("backlash_rad") > 0 and self.physics_dt_s > MESH_CONTACT_TIMECONST_S / 2:
            raise ConfigError(f"--effect backlash_rad needs --physics-dt <= {MESH_CONTACT_TIMECONST_S / 2:g} s "
                              f"(half the tooth contact's time constant, {MESH_CONTACT_TIMECONST_S:g} s)")
        compliant = self.effect("backlash_rad") > 0 or math.isfinite(self.effect("gear_stiffness_Nm_per_rad"))
        if compliant and self.effect("load") == "none":
            raise ConfigError("--effect backlash_rad / gear_stiffness_Nm_per_rad need a load (not load=none)")

    def _resolve_auto(self) -> None:
        """Replace ``auto`` (or ``auto/N``) by the step it stands for; bad effect values are reported below."""
        from rcbf.backends.mujoco.timestep import parse_physics_dt, resolve_physics_dt

        try:
            parse_physics_dt(self.physics_dt_s)
        except ValueError as ex:
            raise ConfigError(str(ex)) from None
        try:
            dt = resolve_physics_dt(self.physics_dt_s, self.effects, self.ts, self.integrator, self.drive())
        except (TypeError, ValueError, ZeroDivisionError):  # a bad effect value or ts: the checks below name it
            dt = PHYSICS_DT_S
        object.__setattr__(self, "physics_dt_s", dt)
        object.__setattr__(self, "refine_extremes", True)

    def drive(self):
        """The lumped drive ``auto`` resolves the step for: None for the shipped model (its datasheet values),
        else read from the model file (:mod:`rcbf.backends.mujoco.lumped`)."""
        return model_drive(self.model_path)

    def effect(self, name: str) -> object:
        """The value of effect `name`, its neutral value when not given."""
        return self.effects.get(name, EFFECT_NEUTRAL[name])

    @property
    def n_substeps(self) -> int:
        """Physics steps per control period, ts / physics_dt_s."""
        return round(self.ts / self.physics_dt_s)


def model_drive(model_path: object):
    """None for the shipped model (``auto`` uses its datasheet values), else the model file's lumped drive."""
    if model_path is None or Path(model_path).resolve() == Path(DEFAULT_MODEL_PATH).resolve():
        return None
    from rcbf.backends.mujoco.lumped import drive_of_file

    try:
        return drive_of_file(model_path)
    except OSError:  # no such file: building the backend says so, in one line
        return None
