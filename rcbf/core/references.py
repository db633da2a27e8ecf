"""Periodic references and the paper's disturbance as pure functions of time (arrays in, arrays out)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np

from rcbf.core.config import ConfigError

RefFn = Callable[[np.ndarray], np.ndarray]


def sine(t: np.ndarray, A: float, T: float) -> np.ndarray:
    """A sin(2 pi t / T): 0 rising at t = 0."""
    return A * np.sin(2.0 * math.pi * np.asarray(t) / T)


def cosine(t: np.ndarray, A: float, T: float) -> np.ndarray:
    """-A cos(2 pi t / T): starts at -A, away from the resting plant."""
    return -A * np.cos(2.0 * math.pi * np.asarray(t) / T)


def _phase(t: np.ndarray, T: float) -> np.ndarray:
    """Fraction of the period in [0, 1), shifted so 0 is the sine's rising zero crossing."""
    return np.mod(np.asarray(t, dtype=float) / T, 1.0)


def triangle(t: np.ndarray, A: float, T: float) -> np.ndarray:
    """Triangle with the sine's phase: 0 rising at t = 0, +A at T/4, -A at 3T/4."""
    p = _phase(t, T)
    return A * np.where(p < 0.25, 4 * p, np.where(p < 0.75, 2 - 4 * p, 4 * p - 4))


def trapezoid(t: np.ndarray, A: float, T: float, ramp_fraction: float = 0.25) -> np.ndarray:
    """Trapezoid with the sine's phase: ramps through 0 at t = 0, flat tops at +/-A.

    ``ramp_fraction`` is the fraction of each half period spent ramping from -A to +A (1 gives the triangle).
    """
    tri = triangle(t, 1.0, T)  # in [-1, 1], slope 4/T
    # The triangle crosses -1..1 in T/2; a ramp of fraction f crosses it in f T/2: scale by 1/f and clip.
    return A * np.clip(tri / ramp_fraction, -1.0, 1.0)


def smooth_square(t: np.ndarray, A: float, T: float, sharpness: float = 5.0) -> np.ndarray:
    """A smoothed square wave A tanh(s sin(2 pi t/T)) / tanh(s), with the sine's phase."""
    return A * np.tanh(sharpness * np.sin(2.0 * math.pi * np.asarray(t) / T)) / math.tanh(sharpness)


def paper(t: np.ndarray, A: float, T: float) -> np.ndarray:
    """Our reconstruction of the paper's Fig. 6 (the figure is missing from the text).

    The choice and the search behind it are documented in README ("Reproduction") and
    bench/reproduction_search.py. Chosen: -A cos(2 pi t / T), which starts at -A, away from the resting plant.
    It reproduces the paper's RC row (overshoot 39.3 % against 39.4 %, and the 51 deg excursion just after
    t = 2 s when the RC first replays the start-up error) and the text's "pronounced overshoot around t = 2 s";
    no candidate shape reproduces every row.
    """
    return cosine(t, A, T)


def from_samples(samples: np.ndarray, A: float | None = None) -> Callable[[np.ndarray, float, float], np.ndarray]:
    """A periodic reference from one period of samples, linearly interpolated and repeated.

    Parameters
    ----------
    samples : one period of the reference in rad, equally spaced from t = 0 (exclusive of t = T).
    A : if given, the samples are rescaled so max |r| = A.
    """
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 1 or samples.size < 2 or not np.all(np.isfinite(samples)):
        raise ConfigError("--reference-file must hold at least 2 finite samples in one column")
    peak = float(np.max(np.abs(samples)))
    if A is not None:
        if peak == 0:
            raise ConfigError("--reference-file samples are all zero; cannot scale to --amplitude")
        samples = samples * (A / peak)

    def ref(t: np.ndarray, _A: float, T: float) -> np.ndarray:
        n = samples.size
        pos = _phase(t, T) * n
        i0 = np.floor(pos).astype(int) % n
        frac = pos - np.floor(pos)
        return samples[i0] * (1 - frac) + samples[(i0 + 1) % n] * frac

    return ref


def load_samples_csv(path: str) -> np.ndarray:
    """Read one period of reference samples from a CSV: one column, or a header with an ``r`` column."""
    with warnings.catch_warnings():  # numpy warns on an empty file; the one-line error below says it
        warnings.simplefilter("ignore")
        return _read_samples(path)


def _is_number(text: str) -> bool:
    """Whether a CSV field reads as a number (``1.000000000000000000e+00`` included: exponents are not a header)."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_samples(path: str) -> np.ndarray:
    try:
        with open(path) as fh:
            first = fh.readline()
        has_header = not all(_is_number(f) for f in first.replace(",", " ").split())
        if has_header:
            data = np.genfromtxt(path, delimiter=",", names=True)
            names = data.dtype.names or ()
            if "r" not in names:
                raise ConfigError(f"--reference-file {path}: header has no 'r' column (got {', '.join(names)})")
            return np.atleast_1d(np.asarray(data["r"], dtype=float))
        # headerless: numbers separated by commas, or by blanks as numpy's default savetxt writes them
        delimiter = "," if "," in first else None
        return np.atleast_1d(np.loadtxt(path, delimiter=delimiter, ndmin=1, usecols=0))
    except OSError as ex:
        raise ConfigError(f"--reference-file {path}: cannot read ({ex.strerror})") from None
    except ValueError as ex:
        raise ConfigError(f"--reference-file {path}: not a numeric CSV ({ex})") from None


def make_reference(kind: str, A: float, T: float, ramp_fraction: float = 0.25, csv_path: str = "") -> RefFn:
    """The reference r(t) for a kind named on the command line, as a function of a time array."""
    if kind == "sine":
        return lambda t: sine(t, A, T)
    if kind == "cosine":
        return lambda t: cosine(t, A, T)
    if kind == "triangle":
        return lambda t: triangle(t, A, T)
    if kind == "trapezoid":
        return lambda t: trapezoid(t, A, T, ramp_fraction)
    if kind == "smooth-square":
        return lambda t: smooth_square(t, A, T)
    if kind == "paper":
        return lambda t: paper(t, A, T)
    if kind == "csv":
        fn = from_samples(load_samples_csv(csv_path), A)
        return lambda t: fn(t, A, T)
    raise ConfigError(f"--reference: unknown kind {kind!r}")


def paper_disturbance(t: np.ndarray) -> np.ndarray:
    """d(t) = 0.25 sin(pi t) + 0.25 sin(2 pi t) (paper Section 3.1), in V at the plant input."""
    t = np.asarray(t, dtype=float)
    return 0.25 * np.sin(math.pi * t) + 0.25 * np.sin(2.0 * math.pi * t)


def make_disturbance(kind: str) -> RefFn:
    """The disturbance d(t) for a kind named on the command line."""
    if kind == "none":
        return lambda t: np.zeros_like(np.asarray(t, dtype=float))
    if kind == "paper":
        return paper_disturbance
    raise ConfigError(f"--disturbance: unknown kind {kind!r}")
