"""A servo rcbf does not know: the shipped MJCF perturbed by known factors, for tests and the benchmark.

The perturbations are written straight into the model spec (and through the backend's own effects), not
through :mod:`rcbf.calibration.params`, so a fit checked against them is checked against an independent truth.

The input delay is the drive's one-sample delay stage (the ``delay_samples`` effect): it holds the previous
command for a whole control period, an exact delay of one sample, and the measured voltage of such a servo is
the command given to the drive (:meth:`Truth.columns`), as a real log records it. (Before rcbf's MuJoCo
backend applied a model's actuator delay itself, as a pure delay (rcbf.backends.mujoco.backend.InputDelay),
MuJoCo integrated an MJCF actuator delay, reading the control's history at each RK4 stage: as the truth of
the 40 s benchmark it biased the fitted delay by +0.08 %. The two forms are now the same to the bit for a
whole sample, tests/test_mujoco_backend.py.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco

from rcbf.backends.mujoco.srv02 import MODEL_PATH
from rcbf.calibration.experiment import measured_columns
from rcbf.calibration.params import full_precision_xml
from rcbf.core.config import PAPER_TS

# The true servo of the tests: each parameter changed by 10-50 % from the shipped model, a one-sample delay.
J_LOAD_FACTOR = 1.4  # a heavier load (disc mass x 1.4)
DAMPING_FACTOR = 1.3
K_SCALE = 0.85  # the amplifier delivers 85 % of the command
COULOMB_NM = 0.025  # about a 0.19 V dead zone (x Am = 0.128 N m/V), inside the 0.07-0.28 V of public data
BACKLASH_RAD = math.radians(0.35)
DELAY_SAMPLES = 1  # one control sample of input delay (the drive's delay stage)
DELAY_S = DELAY_SAMPLES * PAPER_TS
# The physics step at which a servo with gear play is simulated as the truth: one that neither replay of the
# fit uses (0.2 ms, then 0.1 ms). Impacts do not converge in the step, so a truth at a replay's own step would
# be the one model that replay can follow exactly, which no real servo is.
PLAY_TRUTH_DT_S = 5e-5


@dataclass(frozen=True)
class Truth:
    """The perturbed servo: an MJCF file plus the backend effects that complete it, and the true values."""

    model_path: str
    effects: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)

    def columns(self, traj, counts_per_rev: int | None = None, true_angle: bool = False) -> dict:
        """A run of this servo as measured-run columns (t, u, and counts or theta), u the command the drive got.

        The trajectory's ``u`` is the voltage after the delay stage; the log of a real servo holds the voltage
        commanded, which reaches the motor DELAY_SAMPLES samples later: u[k] = traj.u[k + DELAY_SAMPLES] (the
        last samples, whose command is unknown, are left out). ``counts_per_rev``: the measured angle as encoder
        counts; ``true_angle``: the noise-free load angle as theta instead.
        """
        return measured_columns(traj, counts_per_rev, int(self.effects.get("delay_samples", 0)), true_angle)


def write_truth(folder: str | Path, backlash: bool = True, stiffness_Nm_per_rad: float | None = None) -> Truth:
    """Write the perturbed MJCF into ``folder`` and return it with its effects and true parameter values.

    ``backlash``: with BACKLASH_RAD of gear play; ``stiffness_Nm_per_rad``: with a compliant gear mesh of this
    stiffness (the backend's ``gear_stiffness_Nm_per_rad`` effect).
    """
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    joint = spec.joint("load_shaft")
    damping0 = float(joint.damping[0])
    joint.damping = [damping0 * DAMPING_FACTOR, 0.0, 0.0]
    disc = spec.body("load").geoms[0]
    m0, r0 = float(disc.mass), float(disc.size[0])
    disc.mass = m0 * J_LOAD_FACTOR
    path = Path(folder) / "true-srv02.xml"
    path.write_text(full_precision_xml(spec))  # the values below, not 6-digit roundings
    effects = {"coulomb_Nm": COULOMB_NM, "K_scale": K_SCALE, "delay_samples": DELAY_SAMPLES}
    values = {"J_load": 0.5 * m0 * J_LOAD_FACTOR * r0**2, "damping": damping0 * DAMPING_FACTOR,
              "coulomb": COULOMB_NM, "K_scale": K_SCALE, "delay": DELAY_S}
    if backlash:
        effects["backlash_rad"] = BACKLASH_RAD
        values["backlash"] = BACKLASH_RAD
    if stiffness_Nm_per_rad is not None:
        effects["gear_stiffness_Nm_per_rad"] = float(stiffness_Nm_per_rad)
        values["gear_stiffness"] = float(stiffness_Nm_per_rad)
    return Truth(str(path), effects, values)


# Stribeck friction of an out-of-family servo (StribeckMujoco): friction at low speed above the Coulomb level,
# falling to it over STRIBECK_SPEED (rad/s). The static level is twice the Coulomb one (public SRV02 data show
# break-away above the sliding friction); the experiment's dwell at 0.2 and 0.6 rad/s sits on the curve.
STRIBECK_EXCESS_NM, STRIBECK_SPEED, SIGN_SMOOTHING = 0.025, 0.3, 0.005


class StribeckMujoco:
    """The ``mujoco`` module as the MuJoCo backend sees it, with mj_step adding the Stribeck excess over Coulomb
    friction (frictionloss, in the model) on the load shaft, held over each physics step (0.1 ms: 1/270 of tau).

    Put in place of ``rcbf.backends.mujoco.backend.mujoco`` to simulate a servo whose friction no calibration
    parameter can express (tests and bench/calibration_bench.py).
    """

    def __init__(self, module) -> None:
        self._module = module

    def __getattr__(self, name):
        return getattr(self._module, name)

    def mj_step(self, model, data, nstep=1):
        dof = int(model.joint("load_shaft").dofadr[0])
        for _ in range(nstep):
            w = float(data.qvel[dof])
            data.qfrc_applied[dof] = -STRIBECK_EXCESS_NM * math.exp(-(w / STRIBECK_SPEED) ** 2) * math.tanh(
                w / SIGN_SMOOTHING)
            self._module.mj_step(model, data)


__all__ = ["PLAY_TRUTH_DT_S", "StribeckMujoco", "Truth", "write_truth"]
