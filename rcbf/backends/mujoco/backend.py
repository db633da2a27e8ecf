"""The MuJoCo multibody SRV02 as a backend: the MJCF stepped at a fine timestep under the control ZOH."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import mujoco

from rcbf.backends.base import Measurement
from rcbf.backends.mujoco.mjcf import load_geoms
from rcbf.backends.mujoco.srv02 import MODEL_PATH
from rcbf.core.config import PAPER_TS, ConfigError

DEFAULT_MODEL_PATH = MODEL_PATH
INTEGRATORS = ("RK4", "Euler", "implicit", "implicitfast")
LOADS = ("nominal", "disc", "bar", "none")
# Each effect's neutral value: at it the model is left exactly as the XML has it (bit-for-bit identical runs).
EFFECT_NEUTRAL: Mapping[str, object] = MappingProxyType(
    {
        "inductance_H": 0.0,
        "coulomb_Nm": 0.0,
        "cogging_Nm": 0.0,
        "backlash_rad": 0.0,
        "gear_stiffness_Nm_per_rad": math.inf,
        "K_scale": 1.0,
        "tau_scale": 1.0,
        "load": "nominal",
    }
)
EFFECT_OPTIONS = ("cogging_poles",)  # settings of an effect, not effects themselves
# Largest dt/T for which an integrator is stable on x' = -x/T (real-axis limit of its stability region).
EXPLICIT_STABILITY = {"RK4": 2.785, "Euler": 2.0}
# Damping ratio of the compliant gear mesh's mode (estimate: lightly damped steel gearing is 0.02-0.1).
MESH_DAMPING_RATIO = 0.05
MESH_JOINT = "gear_mesh"  # the compliance/backlash hinge between gear_output and load, when added


@dataclass(frozen=True)
class MujocoConfig:
    """How to build and step the MuJoCo SRV02.

    Parameters
    ----------
    model_path : Path
        The MJCF file; default the repository's ``models/srv02.xml``.
    physics_dt_s : float
        Physics timestep in s; overrides the XML's. The control period must be a whole number of them.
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
    physics_dt_s: float = 1e-4
    ts: float = PAPER_TS
    integrator: str = "RK4"
    effects: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "model_path", Path(self.model_path))
        object.__setattr__(self, "effects", MappingProxyType(dict(self.effects)))
        if not (math.isfinite(self.physics_dt_s) and self.physics_dt_s > 0):
            raise ConfigError(f"--physics-dt must be a finite number > 0 s (got {self.physics_dt_s!r})")
        if not (math.isfinite(self.ts) and self.ts > 0):
            raise ConfigError(f"--ts must be a finite number > 0 s (got {self.ts!r})")
        ratio = self.ts / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(
                f"--physics-dt must divide the control period --ts {self.ts:g} s into whole steps "
                f"(ts/dt = {ratio:.6g})"
            )
        if self.integrator not in INTEGRATORS:
            raise ConfigError(
                f"--integrator must be one of {', '.join(INTEGRATORS)} (got {self.integrator!r})"
            )
        allowed = (*EFFECT_NEUTRAL, *EFFECT_OPTIONS)
        for name, value in self.effects.items():
            if name not in allowed:
                raise ConfigError(f"--effect must be one of {', '.join(allowed)} (got {name!r})")
            if name == "load":
                if value not in LOADS:
                    raise ConfigError(f"--effect load must be one of {', '.join(LOADS)} (got {value!r})")
                continue
            ok = isinstance(value, (int, float)) and not math.isnan(value)
            if name == "gear_stiffness_Nm_per_rad":
                ok, allowed_range = ok and value > 0, "> 0 (inf: rigid)"
            elif name in ("K_scale", "tau_scale", "cogging_poles"):
                ok, allowed_range = ok and math.isfinite(value) and value > 0, "a finite number > 0"
            else:
                ok, allowed_range = ok and math.isfinite(value) and value >= 0, "a finite number >= 0"
            if not ok:
                raise ConfigError(f"--effect {name} must be {allowed_range} (got {value!r})")
        from rcbf.backends.mujoco.srv02 import RM_OHM

        inductance = self.effect("inductance_H")
        bound = EXPLICIT_STABILITY.get(self.integrator)
        if inductance > 0 and bound is not None and self.physics_dt_s > bound * inductance / RM_OHM:
            # The armature current is integrated explicitly: dt must stay within the integrator's stability
            # bound for the electrical time constant L/Rm (RK4: dt/T <= 2.785; Euler: dt/T <= 2).
            raise ConfigError(
                f"--effect inductance_H={inductance:g} needs --physics-dt <= {bound * inductance / RM_OHM:.3g} s "
                f"with {self.integrator} (electrical time constant L/Rm = {inductance / RM_OHM:.3g} s)"
            )
        compliant = self.effect("backlash_rad") > 0 or math.isfinite(self.effect("gear_stiffness_Nm_per_rad"))
        if compliant and self.effect("load") == "none":
            raise ConfigError("--effect backlash_rad / gear_stiffness_Nm_per_rad need a load (not load=none)")

    def effect(self, name: str) -> object:
        """The value of effect `name`, its neutral value when not given."""
        return self.effects.get(name, EFFECT_NEUTRAL[name])

    @property
    def n_substeps(self) -> int:
        """Physics steps per control period, ts / physics_dt_s."""
        return round(self.ts / self.physics_dt_s)


def _one_line(exc: Exception) -> str:
    """MuJoCo's multi-line error text joined into one line."""
    text = " ".join(part.strip() for part in str(exc).splitlines() if part.strip())
    return text or type(exc).__name__


def _load_spec(path: Path) -> mujoco.MjSpec:
    if not path.is_file():
        raise ConfigError(f"MuJoCo model {path}: file not found")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with a multi-line message
        raise ConfigError(f"MuJoCo model {path}: cannot parse ({_one_line(exc)})") from None


def _apply_effects(spec: mujoco.MjSpec, config: MujocoConfig) -> None:
    """Edit `spec` for each non-neutral effect of `config`; neutral effects leave it untouched."""
    from rcbf.backends.mujoco import srv02 as P  # the load geometry, R' and Jeq come from the derivation

    params = P.derive_params()
    active = {k: v for k, v in config.effects.items() if k in EFFECT_NEUTRAL and v != EFFECT_NEUTRAL[k]}
    if "inductance_H" in active or "cogging_Nm" in active:
        # Re-set the dcmotor block with the same R' and km; inductance as a time constant keeps L/Rm physical.
        spec.actuator("motor").set_to_dcmotor(
            motorconst=[params.motorconst, params.motorconst],
            resistance=params.resistance_ohm,
            inductance=[0.0, float(active.get("inductance_H", 0.0)) / P.RM_OHM],
            cogging=[
                float(active.get("cogging_Nm", 0.0)),
                float(config.effects.get("cogging_poles", 4)),
                0.0,
            ],
        )
    if "coulomb_Nm" in active:
        spec.joint("load_shaft").frictionloss = float(active["coulomb_Nm"])
    if "tau_scale" in active:
        # tau -> tau_scale tau at unchanged K: the rotor inertia takes the change (tau_scale - 1) Jeq.
        motor = spec.actuator("motor")
        motor.armature = motor.armature + (float(active["tau_scale"]) - 1) * params.Jeq / params.gear**2
        if motor.armature <= 0:
            least = 1 - params.actuator_armature * params.gear**2 / params.Jeq
            raise ConfigError(f"--effect tau_scale must be > {least:.3g} (got {active['tau_scale']!r})")
    if "load" in active:
        _replace_load(spec, load_geoms(params, str(active["load"])))
    if "backlash_rad" in active or "gear_stiffness_Nm_per_rad" in active:
        mesh = spec.body("load").add_joint()
        mesh.name, mesh.type, mesh.axis = MESH_JOINT, mujoco.mjtJoint.mjJNT_HINGE, [0.0, 0.0, 1.0]
        stiffness = float(config.effect("gear_stiffness_Nm_per_rad"))
        mesh.stiffness = [stiffness, 0.0, 0.0] if math.isfinite(stiffness) else [0.0, 0.0, 0.0]
        if math.isfinite(stiffness):
            # Structural damping of the mesh (estimate): damping ratio MESH_DAMPING_RATIO of the load-on-spring
            # mode, c = 2 zeta sqrt(k J_load). An undamped spring rings forever at its resonance.
            load = str(active.get("load", "disc"))
            j_load = P.load_inertia("disc" if load == "nominal" else load)
            damping = 2 * MESH_DAMPING_RATIO * math.sqrt(stiffness * j_load)
            mesh.damping = [damping, 0.0, 0.0]
        play = float(config.effect("backlash_rad"))
        if play > 0:  # total play, centred; the tooth contact is a stiff joint limit (time constant 4 dt)
            mesh.limited, mesh.range = mujoco.mjtLimited.mjLIMITED_TRUE, [-play / 2, play / 2]
            mesh.solref_limit = [4 * config.physics_dt_s, 1.0]
        elif not math.isfinite(stiffness):
            raise ConfigError("--effect gear_stiffness_Nm_per_rad must be finite, or give backlash_rad > 0")


def _replace_load(spec: mujoco.MjSpec, geoms: list[dict[str, str]]) -> None:
    body = spec.body("load")
    for geom in list(body.geoms):
        spec.delete(geom)
    for attrs in geoms:
        geom = body.add_geom()
        geom.name = attrs["name"]
        geom.type = getattr(mujoco.mjtGeom, f"mjGEOM_{attrs['type'].upper()}")
        size = [float(x) for x in attrs["size"].split()]
        geom.size = size + [0.0] * (3 - len(size))
        geom.pos = [float(x) for x in attrs["pos"].split()]
        geom.mass = float(attrs["mass"])
        geom.contype = 0
        geom.conaffinity = 0


class MujocoBackend:
    """The SRV02 MJCF stepped `n_substeps` physics steps per held control period.

    Parameters
    ----------
    config : MujocoConfig
        Model file, physics timestep, control period, integrator and effects.
    """

    name = "mujoco"

    def __init__(self, config: MujocoConfig | None = None) -> None:
        self.config = config or MujocoConfig()
        self.ts = self.config.ts
        spec = _load_spec(self.config.model_path)
        try:
            _apply_effects(spec, self.config)
            self.model = spec.compile()
        except ConfigError:
            raise
        except Exception as exc:
            raise ConfigError(
                f"MuJoCo model {self.config.model_path}: cannot compile ({_one_line(exc)})"
            ) from None
        self.model.opt.timestep = self.config.physics_dt_s
        self.model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{self.config.integrator.upper()}")
        try:
            joint = self.model.joint("load_shaft")
            self._actuator = self.model.actuator("motor").id
        except KeyError:
            raise ConfigError(
                f"MuJoCo model {self.config.model_path}: needs a joint 'load_shaft' and an actuator 'motor'"
            ) from None
        self._qpos = int(joint.qposadr[0])
        self._qvel = int(joint.dofadr[0])
        # With a compliant or loose mesh, the measured angle is the load's: gear output + mesh deflection.
        mesh = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, MESH_JOINT)
        self._mesh = (int(self.model.jnt_qposadr[mesh]), int(self.model.jnt_dofadr[mesh])) if mesh >= 0 else None
        self.data = mujoco.MjData(self.model)
        self.n_substeps = self.config.n_substeps
        self._K_scale = float(self.config.effect("K_scale"))

    def reset(self) -> Measurement:
        """Put the servo at rest at theta = 0 and return the measurement at t = 0."""
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        return self._measure()

    def step(self, voltage_V: float) -> Measurement:
        """Hold `voltage_V` (V) on the motor for one control period and return the next measurement."""
        # K_scale scales the voltage reaching the windings (a gain error, tau kept); 1.0 is bit-exact.
        self.data.ctrl[self._actuator] = voltage_V * self._K_scale
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        if self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
            # MuJoCo found NaN/inf/huge accelerations and silently reset the state; report it as NaN so the
            # loop stops and flags the run as diverged instead of continuing from the reset state.
            return Measurement(math.nan, math.nan)
        return self._measure()

    def _measure(self) -> Measurement:
        theta, omega = float(self.data.qpos[self._qpos]), float(self.data.qvel[self._qvel])
        if self._mesh is not None:
            theta += float(self.data.qpos[self._mesh[0]])
            omega += float(self.data.qvel[self._mesh[1]])
        return Measurement(theta, omega)
