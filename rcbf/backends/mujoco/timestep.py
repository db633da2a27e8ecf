"""The physics step ``auto``: the largest step dividing Ts that resolves the model's fastest dynamics.

Each bound is a closed form of the SRV02 derivation (:mod:`rcbf.backends.mujoco.srv02`) and the effects:

* **accuracy** of every mode the load angle follows (the mechanical time constant tau, the compliant mesh's
  mode, the armature current's L/Rm, the cogging torque's forcing): RK4's one-step error on x' = lambda x is
  e^z - R(z) ~ z^5/120 (z = lambda dt), so over the 1/|lambda| a mode takes to move by one radian of phase (or
  one time constant) the relative error is about (1/(|lambda| dt)) z^5/120 = z^4/120. Requiring it
  <= RK4_RELATIVE_ERROR gives |lambda| dt <= Z_ACCURACY = (120 RK4_RELATIVE_ERROR)^(1/4) (0.059: a mode's
  period is then >= 107 steps);
* **stability**: with an explicit integrator dt <= EXPLICIT_STABILITY[integrator] L/Rm (implied by the accuracy
  bound for RK4, kept for Euler);
* **MuJoCo's constraint rule** for the tooth contact (and the friction constraint): a solref time constant
  must be at least 2 dt, else MuJoCo silently stiffens it to 2 dt (another gear): dt <= timeconst / 2;
* **cogging**: its torque c sin(p theta_m) forces the load at p Kg omega, fastest at omega_max =
  K x AMPLIFIER_RANGE_V: dt <= Z_ACCURACY / (p Kg omega_max).

Measured against these (bench/results/physics_dt_speed.md): with RK4_RELATIVE_ERROR = NUMERICAL_TOLERANCE_RAD the
closed loops drifted 1.2e-6 (PD) to 2.9e-6 rad (unfiltered RC) between the step and half of it on the rigid
servo, because a closed loop (the RC above all, which learns its own error period after period) accumulates the
error of many time constants; RK4_RELATIVE_ERROR is therefore a tenth of the tolerance (the error scales as
dt^4: a tenth is 1.8x finer). An armature current resolved only to the stability bound (L/Rm x 1.39) left the
angle 0.3-2.7 mrad apart at 0.18 mH, and the cogging ripple's amplitude argument 0.1-37 mrad: both now take
the accuracy bound.

**The armature current is the exception**: MuJoCo's dcmotor integrates its current at first order whatever the
integrator (it updates the activation once per step, ``actearly`` forced on; MuJoCo 4.0.1, measured open-loop by
``bench/dcmotor_order.py``: order 1.00 with an inductance, 4.0 rigid, with a compliant mesh or with cogging;
pinned by ``tests/test_physics_dt.py``). Halving the step halves its error, so no affordable step brings a run
with an inductance within the tolerance: at 0.18 mH and this bound's 4 us a closed-loop PD is 7.3e-5 rad from
its half step (3.7e-5 at 2 us). The bound is kept (a coarser step is proportionally worse: 1-3 mrad at the
stability bound); the check reports such a run not converged, with its spread, and a sweep runs it as an
ensemble.

The step chosen is Ts / ceil(Ts / min(bounds)) and never above Ts. A step given as a number is used as it is.
Whether the step was fine enough is then checked by running again at half of it (:mod:`rcbf.robustness.spread`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from rcbf.backends.mujoco import srv02 as P
from rcbf.backends.mujoco.lumped import Drive

AUTO = "auto"
# Largest difference of theta (and of the safety metrics in rad) between the step used and half of it that a
# run may show and still be called converged: about 1/1500 of an encoder count (1.53e-3 rad), far below
# anything the controller can see.
NUMERICAL_TOLERANCE_RAD = 1e-6
# RK4's relative error over one time constant (or one radian of an oscillation) of a mode the angle follows: a
# tenth of the tolerance, as the closed loop accumulates it over many time constants (module docstring).
RK4_RELATIVE_ERROR = NUMERICAL_TOLERANCE_RAD / 10
Z_ACCURACY = (120 * RK4_RELATIVE_ERROR) ** 0.25
# MuJoCo's default solref time constant of a joint's friction loss (solreffriction = "0.02 1").
MUJOCO_FRICTION_TIMECONST_S = 0.02


@dataclass(frozen=True)
class Bound:
    """One bound on the physics step: what it resolves, its value in s and its formula."""

    name: str
    dt_s: float
    formula: str


def datasheet_drive() -> Drive:
    """The shipped model's drive from the datasheet derivation (:func:`rcbf.backends.mujoco.srv02.derive_params`)."""
    params = P.derive_params()
    return Drive(Jeq=params.Jeq, J_load=P.load_inertia("disc"), Bv=params.Am / params.K, Am=params.Am,
                 electrical_s=0.0)


def _load_inertia(effects: Mapping[str, object], drive: Drive) -> float:
    load = str(effects.get("load", "nominal"))
    return drive.J_load if load == "nominal" else P.load_inertia(load)


def _rigid_inertia(effects: Mapping[str, object], drive: Drive) -> float:
    """Jeq with tau_scale (the rotor takes (tau_scale - 1) Jeq of the datasheet, rcbf.backends.mujoco.edits)."""
    scale = float(effects.get("tau_scale", 1.0))
    return drive.Jeq + (scale - 1) * P.derive_params().Jeq if scale != 1.0 else drive.Jeq


def mechanical_tau(effects: Mapping[str, object], drive: Drive | None = None) -> float:
    """The rigid servo's time constant tau = Jeq / Bv in s, with the load and tau_scale effects; ``drive``: the
    model's (None: the shipped model's, from the datasheet)."""
    drive = drive or datasheet_drive()
    return (_rigid_inertia(effects, drive) - drive.J_load + _load_inertia(effects, drive)) / drive.Bv


def mesh_omega(effects: Mapping[str, object], drive: Drive | None = None) -> float:
    """Undamped angular frequency (rad/s) of the load on the compliant mesh: sqrt(k (1/J_load + 1/J_rest)).

    J_rest is what the mesh spring sees on the gear side: Jeq without the load (reflected rotor, gears).
    """
    drive = drive or datasheet_drive()
    k = float(effects.get("gear_stiffness_Nm_per_rad", math.inf))
    if not math.isfinite(k):
        return 0.0
    j_load = _load_inertia(effects, drive)
    j_rest = _rigid_inertia(effects, drive) - drive.J_load
    return math.sqrt(k * (1 / j_load + 1 / j_rest))


def electrical_tau(effects: Mapping[str, object], drive: Drive | None = None) -> float:
    """The armature's electrical time constant L/Rm in s: the inductance effect's, else the model's own dcmotor's
    (0: no inductance)."""
    drive = drive or datasheet_drive()
    inductance = float(effects.get("inductance_H", 0.0))
    return inductance / P.RM_OHM if inductance > 0 else drive.electrical_s


def dt_bounds(effects: Mapping[str, object], integrator: str = "RK4", drive: Drive | None = None) -> list[Bound]:
    """Every bound on the physics step for a model with ``effects`` (MuJoCo effects by name); ``drive``: the
    model's lumped drive (None: the shipped model's)."""
    from rcbf.backends.mujoco.config import EXPLICIT_STABILITY, MESH_CONTACT_TIMECONST_S

    drive = drive or datasheet_drive()
    bounds = []
    tau = mechanical_tau(effects, drive)
    bounds.append(Bound("mechanical time constant", Z_ACCURACY * tau,
                        f"Z_ACCURACY tau = {Z_ACCURACY:.3g} x {tau:.4g} s"))
    w = mesh_omega(effects, drive)
    if w > 0:
        bounds.append(Bound("gear mesh mode", Z_ACCURACY / w,
                            f"Z_ACCURACY / sqrt(k (1/J_load + 1/J_rest)) = {Z_ACCURACY:.3g} / {w:.4g} rad/s "
                            f"({w / 2 / math.pi:.3g} Hz; {2 * math.pi / Z_ACCURACY:.0f} steps a period)"))
    limit = EXPLICIT_STABILITY.get(integrator)
    te = electrical_tau(effects, drive)
    if te > 0:
        bounds.append(Bound("electrical time constant", Z_ACCURACY * te,
                            f"Z_ACCURACY L/Rm = {Z_ACCURACY:.3g} x {te:.3g} s"))
        if limit is not None:
            bounds.append(Bound("explicit stability", limit * te,
                                f"EXPLICIT_STABILITY[{integrator}] L/Rm = {limit} x {te:.3g} s"))
    if float(effects.get("backlash_rad", 0.0)) > 0:
        bounds.append(Bound("tooth contact", MESH_CONTACT_TIMECONST_S / 2,
                            f"MESH_CONTACT_TIMECONST_S / 2 = {MESH_CONTACT_TIMECONST_S:g} s / 2"))
    if float(effects.get("coulomb_Nm", 0.0)) > 0:
        bounds.append(Bound("friction constraint", MUJOCO_FRICTION_TIMECONST_S / 2,
                            f"solreffriction time constant / 2 = {MUJOCO_FRICTION_TIMECONST_S:g} s / 2"))
    cogging = float(effects.get("cogging_Nm", 0.0))
    if cogging > 0:
        poles = float(effects.get("cogging_poles", 4))
        omega_max = drive.K * P.AMPLIFIER_RANGE_V
        forcing = poles * P.KG * omega_max
        bounds.append(Bound("cogging forcing", Z_ACCURACY / forcing,
                            f"Z_ACCURACY / (p Kg K V_max) = {Z_ACCURACY:.3g} / {forcing:.4g} rad/s"))
    return bounds


# A model's own input delay whose switch falls inside a physics step (rcbf.backends.mujoco.backend.InputDelay,
# its impulse and first moment kept over the two steps around it) leaves, on +-10 V random holds against the
# closed form (measured as in tests/test_mujoco_backend.py): 1.3e-6 rad at 1.25 ms (the rigid servo's step,
# above the tolerance: a calibrated twin's runs were reported not converged), 1.8e-7 at 0.5 ms, 1.7e-9 at
# 0.1 ms. The angle between the two steps is off at second order, and with it a hold's extremes: measured, an
# RC-CBF behind the +-10 V amplifier on a 5.3 ms twin at 0.5 ms was 3.2e-6 rad from its half step in the hold
# extremes; at 0.25 ms, six twins (5.0023-6.1 ms, RC-CBF and PD-CBF) were within 1e-7.
DELAY_SPLIT_DT_S = 2.5e-4


def delay_switch(delay_s: float, ts: float, physics_dt_s: float) -> tuple[int, float]:
    """An input delay d = m ts + f as (m, f / physics_dt_s): the whole control periods, and where within a hold
    the delayed command switches, in physics steps (rcbf.backends.mujoco.backend.InputDelay)."""
    m = int(math.floor(delay_s / ts + 1e-9))
    return m, max(delay_s - m * ts, 0.0) / physics_dt_s


def on_step_edge(switch: float) -> bool:
    """Whether a switch ``switch`` physics steps into a hold falls on a step's edge (to rounding)."""
    return abs(switch - round(switch)) <= 1e-9 * max(1.0, switch)


def choose_physics_dt(effects: Mapping[str, object], ts: float, integrator: str = "RK4",
                      drive: Drive | None = None) -> float:
    """The largest step that divides ``ts`` into whole steps and meets every bound of :func:`dt_bounds`; with a
    model input delay (``drive.input_delay_s``) whose switch falls inside a step, also DELAY_SPLIT_DT_S."""
    def dividing(bound: float) -> float:  # the largest ts / n at most ``bound``
        return ts / max(1, math.ceil(ts / bound * (1 - 1e-12)))

    dt = dividing(min(b.dt_s for b in dt_bounds(effects, integrator, drive)))
    delay = drive.input_delay_s if drive is not None else 0.0
    if delay > 0 and dt > DELAY_SPLIT_DT_S and not on_step_edge(delay_switch(delay, ts, dt)[1]):
        dt = dividing(DELAY_SPLIT_DT_S)
    return dt


def parse_physics_dt(value: object) -> tuple[str | float, int]:
    """``auto``, ``auto/N`` (the auto step divided by N, for the half-step check) or a number: (base, divisor)."""
    if isinstance(value, str):
        head, _, tail = value.partition("/")
        if head == AUTO and (not tail or tail.isdigit() and int(tail) >= 1):
            return AUTO, int(tail or 1)
        raise ValueError(f"--physics-dt must be auto or a finite number > 0 s (got {value!r})")
    return float(value), 1


def resolve_physics_dt(value: object, effects: Mapping[str, object], ts: float, integrator: str = "RK4",
                       drive: Drive | None = None) -> float:
    """The step in s that ``value`` (``auto``, ``auto/N`` or a number) stands for, for this model (``drive``:
    a model file's lumped drive, :func:`rcbf.backends.mujoco.lumped.drive_of_file`; None: the shipped one)."""
    base, divisor = parse_physics_dt(value)
    if base == AUTO:
        return choose_physics_dt(effects, ts, integrator, drive) / divisor
    return float(base)


__all__ = ["AUTO", "NUMERICAL_TOLERANCE_RAD", "Bound", "choose_physics_dt", "datasheet_drive", "delay_switch",
           "dt_bounds", "electrical_tau", "mechanical_tau", "mesh_omega", "on_step_edge", "parse_physics_dt",
           "resolve_physics_dt"]
