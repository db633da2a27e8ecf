"""Design on the two-mass servo: the PD with deflection feedback, its closed loop Ps, L = 1/Ps as a two-sided FIR,
Q for a declared mismatch and the RC stability norm on a dense grid (pure functions).

The loop at step k (observer of :mod:`rcbf.flex.observer`, z^- its a priori estimate):

    z_hat = (I - Kf H) z^- + Kf y,   u = C(z)[r' - y] + k_phi phi_hat + k_dphi phi_hat',
    x+ = Ad x + Bd u,   z^-+ = F z_hat + G u,   r' = r + u_rc,

with the plant at any stiffness and the observer at the design's: a 10-state linear system from r' to y (plant 4,
observer 5, the PD's previous error 1). When plant and observer agree, the observer's modes cancel from r' to y
(separation), so Ps is that of the state-feedback loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcbf.core.config import PAPER_KD, PAPER_KP, PAPER_TS
from rcbf.flex.observer import TwoMassObserver
from rcbf.flex.two_mass import TwoMassParams, two_mass_zoh

# Deflection feedback u += K_PHI phi + K_DPHI phi' (V/rad, V s/rad): a stated choice (the gains of a prototype
# found by hand, not searched here); the tests check the property they are for (the PD + deflection loop stable
# from the design stiffness to rigid, with the observer at 5 N m/rad), not these numbers.
K_PHI = 200.0
K_DPHI = 1.2
# Grid of the stability norm: 2^14 points on [0, pi] (spacing 1.9e-4 rad/sample) resolve the mesh resonance, whose
# half-power width is 2 zeta omega Ts = 0.16 rad/sample at 5 N m/rad.
N_NORM_GRID = 16384
# FFT length of the L = 1/Ps inverse and the tap magnitude below which the two-sided FIR is cut (relative to its
# largest tap): rounding level, so the truncation adds < 1e-9 to the norm (reported, not assumed).
N_FFT = 8192
TAP_CUT = 1e-12


@dataclass(frozen=True)
class LoopGains:
    """PD gains (the paper's) and the deflection feedback."""

    kp: float = PAPER_KP
    kd: float = PAPER_KD
    k_phi: float = K_PHI
    k_dphi: float = K_DPHI


def closed_loop(plant: TwoMassParams, obs: TwoMassObserver, gains: LoopGains, ts: float = PAPER_TS,
                with_deflection: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the 10-state loop from r' = r + u_rc to y = theta_L (module docstring)."""
    Ad, Bd = two_mass_zoh(plant, ts)
    bd = Bd[:, 0]
    Cx = np.array([1.0, 0.0, 0.0, 0.0])
    a, b = gains.kp + gains.kd / ts, gains.kd / ts
    kvec = np.array([0.0, 0.0, gains.k_phi, gains.k_dphi, 0.0]) if with_deflection else np.zeros(5)
    IKH = np.eye(5) - np.outer(obs.Kf, obs.H)
    # u = ux x + uz z^- + up p + a r'
    ux = -a * Cx + (kvec @ obs.Kf) * Cx
    uz = kvec @ IKH
    up = -b
    A = np.zeros((10, 10))
    B = np.zeros(10)
    A[:4, :4] = Ad + np.outer(bd, ux)
    A[:4, 4:9] = np.outer(bd, uz)
    A[:4, 9] = bd * up
    B[:4] = bd * a
    zx = np.outer(obs.Kf, Cx)  # z_hat = IKH z^- + Kf Cx x
    A[4:9, :4] = obs.F @ zx + np.outer(obs.G, ux)
    A[4:9, 4:9] = obs.F @ IKH + np.outer(obs.G, uz)
    A[4:9, 9] = obs.G * up
    B[4:9] = obs.G * a
    A[9, :4] = -Cx
    B[9] = 1.0
    C = np.zeros(10)
    C[:4] = Cx
    return A, B, C


def spectral_radius(A: np.ndarray) -> float:
    """Largest |eigenvalue|: < 1 is a stable loop."""
    return float(max(abs(np.linalg.eigvals(A))))


def frequency_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray) -> np.ndarray:
    """C (zI - A)^-1 B at z = e^{jw} (w in rad/sample), by one eigendecomposition."""
    lam, V = np.linalg.eig(A)
    cb = (C @ V) * np.linalg.solve(V, B)
    z = np.exp(1j * np.asarray(w))
    return (cb[None, :] / (z[:, None] - lam[None, :])).sum(axis=1)


def inverse_fir(A: np.ndarray, B: np.ndarray, C: np.ndarray, n_fft: int = N_FFT,
                tap_cut: float = TAP_CUT, max_lag: int | None = None) -> tuple[np.ndarray, int]:
    """The stable (two-sided) inverse of Ps as FIR taps l_j, j = -m..m: returns (taps, m).

    L(e^{jw}) = 1/Ps(e^{jw}) sampled at n_fft points; its inverse FFT is the impulse response of the stable
    inverse (a zero of Ps outside the unit circle becomes an anticausal part), cut where the taps fall below
    ``tap_cut`` of the largest, and at ``max_lag`` either way when given (a stiff mesh puts Ps's zero near -1 and
    the taps decay slowly; the norm computed with the cut taps says what the cut costs).
    """
    w = 2 * np.pi * np.arange(n_fft) / n_fft
    h = np.fft.ifft(1.0 / frequency_response(A, B, C, w)).real
    h = np.concatenate([h[n_fft // 2:], h[: n_fft // 2]])  # index n_fft//2 is lag 0
    keep = np.nonzero(np.abs(h) > tap_cut * np.abs(h).max())[0]
    m = int(max(abs(keep[0] - n_fft // 2), abs(keep[-1] - n_fft // 2)))
    if max_lag is not None:
        m = min(m, max_lag)
    return h[n_fft // 2 - m: n_fft // 2 + m + 1].copy(), m


def q_power(n: int) -> np.ndarray:
    """Taps of Q^n for the paper's Q = (z^-1 + 2 + z)/4: the binomial row of 2n, over 4^n (zero phase, Q(1) = 1)."""
    taps = np.array([1.0])
    for _ in range(n):
        taps = np.convolve(taps, [0.25, 0.5, 0.25])
    return taps


def rc_norm(l_taps: np.ndarray, m: int, q_taps: np.ndarray, Ps_true: np.ndarray, w: np.ndarray) -> float:
    """||Q (1 - L Ps~)||_inf on the grid w, for the FIR L (lags -m..m) and zero-phase Q, Ps~ sampled on w."""
    L = fir_response(l_taps, m, w)
    Q = fir_response(q_taps, (len(q_taps) - 1) // 2, w).real
    return float(np.max(np.abs(Q * (1.0 - L * Ps_true))))


def fir_response(taps: np.ndarray, m: int, w: np.ndarray) -> np.ndarray:
    """sum_j taps[j + m] e^{-j w j}, j = -m..m (lag j: the sample j steps back; negative j look ahead)."""
    w = np.asarray(w)
    n = len(w)
    if n > 2 and np.allclose(w, np.linspace(0.0, math.pi, n)):  # the norm grid: one FFT of length 2 (n - 1)
        n_fft = 2 * (n - 1)
        buf = np.zeros(n_fft)
        for i, t in enumerate(taps):
            buf[(i - m) % n_fft] += t
        return np.fft.fft(buf)[:n]
    lags = np.arange(-m, m + 1)
    return (taps[None, :] * np.exp(-1j * np.outer(w, lags))).sum(axis=1)


def norm_grid(n: int = N_NORM_GRID) -> np.ndarray:
    """n frequencies on [0, pi] rad/sample."""
    return np.linspace(0.0, math.pi, n)


__all__ = ["K_DPHI", "K_PHI", "LoopGains", "closed_loop", "frequency_response", "inverse_fir", "norm_grid",
           "q_power", "rc_norm", "spectral_radius"]
