"""References, disturbance and metrics against their definitions."""

import math

import numpy as np
import pytest

from rcbf.config import ConfigError
from rcbf.metrics import overshoot_pct, rms_ess, settling_index
from rcbf.references import (
    cosine,
    from_samples,
    load_samples_csv,
    make_reference,
    paper_disturbance,
    sine,
    smooth_square,
    trapezoid,
    triangle,
)

T, A = 2.0, 1.134


def test_phases():
    assert sine(np.array([0.0, 0.5]), A, T) == pytest.approx([0.0, A])
    assert cosine(np.array([0.0, 1.0]), A, T) == pytest.approx([-A, A])
    assert triangle(np.array([0.0, 0.5, 1.0, 1.5]), A, T) == pytest.approx([0.0, A, 0.0, -A])
    assert trapezoid(np.array([0.0, 0.5, 1.5]), A, T, 0.5) == pytest.approx([0.0, A, -A])
    assert smooth_square(np.array([0.0, 0.5]), A, T) == pytest.approx([0.0, A])


def test_trapezoid_full_ramp_is_triangle():
    t = np.linspace(0, 4, 801)
    np.testing.assert_allclose(trapezoid(t, A, T, 1.0), triangle(t, A, T), atol=1e-12)


def test_disturbance_formula():
    t = np.array([0.25, 0.5])
    expected = 0.25 * np.sin(np.pi * t) + 0.25 * np.sin(2 * np.pi * t)
    np.testing.assert_allclose(paper_disturbance(t), expected)


def test_csv_reference(tmp_path):
    path = tmp_path / "ref.csv"
    samples = np.sin(2 * np.pi * np.arange(400) / 400)
    path.write_text("r\n" + "\n".join(f"{s:.17g}" for s in samples))
    ref = make_reference("csv", A, T, csv_path=str(path))
    t = np.arange(800) * 0.005
    np.testing.assert_allclose(ref(t), sine(t, A, T), atol=1e-12)


def test_csv_reference_errors(tmp_path):
    with pytest.raises(ConfigError, match="--reference-file"):
        load_samples_csv(str(tmp_path / "missing.csv"))
    bad = tmp_path / "bad.csv"
    bad.write_text("x\n1\n2\n")
    with pytest.raises(ConfigError, match="no 'r' column"):
        load_samples_csv(str(bad))
    with pytest.raises(ConfigError):
        from_samples(np.array([1.0]))


def test_overshoot_eq49():
    y = np.array([0.0, 1.2, -1.0])
    assert overshoot_pct(y, 1.0) == pytest.approx((1.2 + 1.0 - 2.0) / 2.0 * 100)
    assert overshoot_pct(np.array([0.5, -0.5]), 1.0) == 0.0  # negative reported as 0


def test_settling_and_rms():
    e = np.array([1.0, 0.5, 0.01, 0.2, 0.01, -0.02])
    # 5 % of a peak of 1 is 0.05: the last sample above it is index 3, so t_ss is index 4.
    k = settling_index(e, 1.0)
    assert k == 4
    assert rms_ess(e, k) == pytest.approx(math.sqrt((0.01**2 + 0.02**2) / 2))
    assert settling_index(np.array([0.0, 1.0]), 1.0) is None
    assert math.isnan(rms_ess(e, None))
