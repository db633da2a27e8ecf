"""The servo model K/(s(tau s + 1)): continuous and ZOH state space and transfer functions (eq. 3-5, 29-31)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rcbf.core.config import PlantParams

if TYPE_CHECKING:  # python-control takes about a second to import: only the transfer functions need it
    import control as ct


@dataclass(frozen=True)
class StateSpace:
    """A state-space model x' = A x + B u (or x[k+1] = A x[k] + B u[k]), y = C x.

    Attributes
    ----------
    A : (n, n) array.
    B : (n, 1) array.
    C : (1, n) array.
    dt : float
        Sampling period in s, 0 for a continuous-time model.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float = 0.0


def continuous_model(plant: PlantParams) -> StateSpace:
    """State space of eq. 5: x = [theta, omega], u = armature voltage, y = theta.

    A = [[0, 1], [0, -1/tau]], B = [0, K/tau]^T, C = [1, 0].
    """
    A = np.array([[0.0, 1.0], [0.0, -1.0 / plant.tau]])
    B = np.array([[0.0], [plant.K / plant.tau]])
    C = np.array([[1.0, 0.0]])
    return StateSpace(A, B, C, 0.0)


def discretize_zoh(model: StateSpace, ts: float) -> StateSpace:
    """Exact zero-order-hold discretization via the block matrix exponential.

    expm([[A, B], [0, 0]] ts) = [[Ad, Bd], [0, I]].
    """
    n, m = model.B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = model.A
    block[:n, n:] = model.B
    from scipy.linalg import expm

    phi = expm(block * ts)
    return StateSpace(phi[:n, :n], phi[:n, n:], model.C.copy(), ts)


def plant_tf_continuous(plant: PlantParams) -> ct.TransferFunction:
    """P(s) = K / (s (tau s + 1)), eq. 3."""
    import control as ct

    return ct.tf([plant.K], [plant.tau, 1.0, 0.0])


def plant_tf_discrete(plant: PlantParams, ts: float) -> ct.TransferFunction:
    """P(z), the ZOH discretization of P(s) (eq. 31), via python-control."""
    import control as ct

    return ct.sample_system(plant_tf_continuous(plant), ts, method="zoh")
