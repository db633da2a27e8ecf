"""References, disturbance and metrics against their definitions."""

import math

import numpy as np
import pytest

from rcbf.core.config import ConfigError
from rcbf.core.metrics import overshoot_pct, rms_ess, settling_index
from rcbf.core.references import (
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


def _trajectory(e, u_rc, theta, period_s, ts, theta_max):
    from rcbf.core.trajectory import Trajectory

    return Trajectory.from_arrays(ts, theta_max, e=np.asarray(e, float), u_rc=np.asarray(u_rc, float),
                                  theta=np.asarray(theta, float), period_s=period_s)


def test_per_period_closed_form():
    from rcbf.core.metrics import per_period

    # Periods of 4 samples (T = 0.02 s at Ts = 5 ms); 2 complete periods and 3 samples of a third (dropped).
    e = [1, -3, 2, 0, 0.5, 0.5, -0.5, 0.5, 9, 9, 9]
    u_rc = [0, 0, 0.1, 0, -2, 1, 0, 0, 7, 7, 7]
    theta = [0, 1.3, 0, -1.0, 0, 0, -1.25, 0, 5, 5, 5]
    t_end, v = per_period(_trajectory(e, u_rc, theta, 0.02, 0.005, theta_max=1.2))
    np.testing.assert_allclose(t_end, [0.02, 0.04])
    np.testing.assert_allclose(v["max_abs_error"], [3, 0.5])
    np.testing.assert_allclose(v["rms_error"], [math.sqrt((1 + 9 + 4 + 0) / 4), 0.5])
    np.testing.assert_allclose(v["max_abs_u_rc"], [0.1, 2])
    np.testing.assert_allclose(v["max_violation"], [0.1, 0.05], atol=1e-15)


def test_per_period_short_or_unknown_period_is_empty():
    from rcbf.core.metrics import per_period

    short = _trajectory([1, 2, 3], [0] * 3, [0] * 3, 0.02, 0.005, 1.0)
    assert per_period(short)[0].size == 0 and all(x.size == 0 for x in per_period(short)[1].values())
    unknown = _trajectory([1] * 8, [0] * 8, [0] * 8, None, 0.005, 1.0)
    assert per_period(unknown)[0].size == 0
