"""The two-mass servo (compliant gear mesh) as a design model: its 4 states, parameters and exact ZOH.

The MJCF with a ``gear_mesh`` hinge (``gear_stiffness_Nm_per_rad``) is two coaxial rotors: the gear side
(motor rotor and tachometer reflected through Kg, the gears; joint ``load_shaft``, angle theta_g) and the
load (joint ``gear_mesh``, the deflection phi = theta_L - theta_g). With J1 the gear-side inertia, JL the
load's, B the viscous plus back-emf damping of the shaft, Am the torque per volt, k and c the mesh stiffness
and damping:

    J1 theta_g'' = Am V - B theta_g' + k phi + c phi'
    JL theta_L'' = -(k phi + c phi')

State x = [theta_L, omega_L, phi, phi'] (the encoder reads theta_L), input V (volts), so with
theta_g' = omega_L - phi' and phi'' = theta_L'' - theta_g'':

    theta_L' = omega_L
    omega_L' = -(k phi + c phi') / JL
    phi'     = phi'
    phi''    = B/J1 omega_L - k (1/JL + 1/J1) phi - (c (1/JL + 1/J1) + B/J1) phi' - Am/J1 V

The rigid limit (k -> inf) is K/(s(tau s + 1)) with K = Am/B and tau = (J1 + JL)/B; the lumped numbers come
from :func:`rcbf.backends.mujoco.srv02.derive_params` (Am, B = Am/K, Jeq = tau B), so J1 = Jeq - JL, and the
mesh damping from the MJCF edit: c = 2 zeta sqrt(k JL), zeta = MESH_DAMPING_RATIO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from rcbf.core.config import PAPER_K, PAPER_TAU, PAPER_TS, ConfigError


@dataclass(frozen=True)
class TwoMassParams:
    """The two-mass servo's physical parameters (SI units).

    Attributes
    ----------
    J_gear : gear-side inertia about the load shaft (rotor and tachometer reflected, gears), kg m^2.
    J_load : load inertia about the shaft, kg m^2.
    B : viscous plus back-emf damping of the shaft, N m s/rad.
    Am : torque per volt at the shaft, N m/V.
    k : mesh stiffness, N m/rad (finite, > 0).
    c : mesh damping, N m s/rad (>= 0).
    """

    J_gear: float
    J_load: float
    B: float
    Am: float
    k: float
    c: float

    def __post_init__(self) -> None:
        for name in ("J_gear", "J_load", "B", "Am", "k"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"two-mass {name} must be a finite number > 0 (got {value!r})")
        if not (math.isfinite(self.c) and self.c >= 0):
            raise ConfigError(f"two-mass c must be a finite number >= 0 (got {self.c!r})")

    @property
    def J_total(self) -> float:
        """J1 + JL, the rigid servo's Jeq, kg m^2."""
        return self.J_gear + self.J_load

    @property
    def resonance_hz(self) -> float:
        """Undamped frequency of the mesh mode, sqrt(k (1/J1 + 1/JL)) / 2 pi, in Hz."""
        return math.sqrt(self.k * (1 / self.J_gear + 1 / self.J_load)) / (2 * math.pi)

    def with_stiffness(self, k: float, damping_ratio: float | None = None) -> TwoMassParams:
        """The same servo with mesh stiffness ``k``; mesh damping c = 2 zeta sqrt(k JL) when a ratio is given,
        else the damping ratio of this model is kept."""
        zeta = self.damping_ratio if damping_ratio is None else damping_ratio
        return replace(self, k=k, c=2 * zeta * math.sqrt(k * self.J_load))

    @property
    def damping_ratio(self) -> float:
        """c / (2 sqrt(k JL)), the ratio the MJCF edit sets (MESH_DAMPING_RATIO)."""
        return self.c / (2 * math.sqrt(self.k * self.J_load))


def srv02_two_mass(stiffness_Nm_per_rad: float, load: str = "disc", K: float = PAPER_K, tau: float = PAPER_TAU,
                   damping_ratio: float | None = None) -> TwoMassParams:
    """The two-mass parameters of the MJCF (:mod:`rcbf.backends.mujoco.srv02`) with a mesh of this stiffness.

    Am = eta_g eta_m kt Kg / Rm; B = Am / K; Jeq = tau B; JL from the load geometry (disc: m r^2 / 2);
    J1 = Jeq - JL; c = 2 zeta sqrt(k JL) with zeta = MESH_DAMPING_RATIO (the MJCF edit's formula).
    """
    from rcbf.backends.mujoco import srv02
    from rcbf.backends.mujoco.config import MESH_DAMPING_RATIO

    if not (isinstance(stiffness_Nm_per_rad, (int, float)) and math.isfinite(stiffness_Nm_per_rad)
            and stiffness_Nm_per_rad > 0):
        raise ConfigError(f"design stiffness must be a finite number > 0 N m/rad (got {stiffness_Nm_per_rad!r})")
    p = srv02.derive_params(K, tau, "disc")  # the MJCF is tuned with the disc; other loads are swapped in
    j_load = srv02.load_inertia(load)
    zeta = MESH_DAMPING_RATIO if damping_ratio is None else damping_ratio
    b = p.Am / K
    j_gear = p.Jeq - srv02.load_inertia("disc")
    return TwoMassParams(J_gear=j_gear, J_load=j_load, B=b, Am=p.Am, k=float(stiffness_Nm_per_rad),
                         c=2 * zeta * math.sqrt(stiffness_Nm_per_rad * j_load))


def continuous_two_mass(p: TwoMassParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B V, x = [theta_L, omega_L, phi, phi'] (see the module docstring)."""
    s = 1 / p.J_load + 1 / p.J_gear
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -p.k / p.J_load, -p.c / p.J_load],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, p.B / p.J_gear, -p.k * s, -p.c * s - p.B / p.J_gear],
    ])
    Bm = np.array([[0.0], [0.0], [0.0], [-p.Am / p.J_gear]])
    return A, Bm


def discretize(A: np.ndarray, B: np.ndarray, ts: float = PAPER_TS) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH: expm([[A, B], [0, 0]] ts) = [[Ad, Bd], [0, I]]."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * ts)
    return E[:n, :n], E[:n, n:]


def two_mass_zoh(p: TwoMassParams, ts: float = PAPER_TS) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of the 4-state servo held over ``ts`` s."""
    return discretize(*continuous_two_mass(p), ts)


def rigid_coordinate(p: TwoMassParams) -> np.ndarray:
    """Row c with theta_c = c x: the inertia-weighted angle (J1 theta_g + JL theta_L)/(J1 + JL).

    theta_g = theta_L - phi, so theta_c = theta_L - (J1/(J1 + JL)) phi. The spring is internal to the pair, so
    J_total theta_c'' = Am V - B theta_g': theta_c has relative degree 2, free of the mesh mode's stiffness.
    """
    return np.array([1.0, 0.0, -p.J_gear / p.J_total, 0.0])


__all__ = ["TwoMassParams", "continuous_two_mass", "discretize", "rigid_coordinate", "srv02_two_mass",
           "two_mass_zoh"]
