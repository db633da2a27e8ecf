"""Figures render headless to valid PNGs; the Q-filter bandwidth matches its closed form."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from rcbf.core.design import q_bandwidth_hz, q_response
from rcbf.core.trajectory import Trajectory
from rcbf.views import figures

TS = 0.005
THETA_MAX = 1.14
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    """A PNG signature and a nonzero-size IHDR."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert width > 100 and height > 100


def traj(key: str, seed: int, n: int = 1601, cbf: bool = False) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * TS
    r = 1.134 * np.sin(math.pi * t)
    theta = r + 0.02 * np.sin(7 * t + seed)
    u_nom = 4 * np.cos(math.pi * t) + 0.1 * rng.standard_normal(n)
    u = np.clip(u_nom, -3, 3) if cbf else u_nom
    inf = np.full(n, np.inf)
    return Trajectory.from_arrays(
        TS, THETA_MAX, r=r, y=theta, e=r - theta, u_nom=u_nom, u=u, theta=theta, omega=np.gradient(theta, TS),
        u_lower=np.full(n, -3.0) if cbf else -inf, u_upper=np.full(n, 3.0) if cbf else inf,
        active_upper=u < u_nom, active_lower=u > u_nom, qp_status=np.zeros(n, dtype=int),
        period_s=2.0, meta={"controller": key},
    )


def runs(seed: int = 0) -> dict[str, Trajectory]:
    return {
        k: traj(k, seed + i, cbf=k.endswith("cbf")) for i, k in enumerate(("pd", "pd-cbf", "rc", "rc-cbf"))
    }


def test_q_bandwidth_closed_form() -> None:
    # Q = 0.5 + 0.5 cos(w): |Q| = 1/sqrt(2) at cos(w) = sqrt(2) - 1, f = w / (2 pi Ts) (about 36.41 Hz).
    expected = math.acos(math.sqrt(2) - 1) / (2 * math.pi * TS)
    assert q_bandwidth_hz((0.5, 0.25), TS) == pytest.approx(expected, rel=1e-12)


def test_q_filter_figure_marks_closed_form(tmp_path: Path) -> None:
    expected = math.acos(math.sqrt(2) - 1) / (2 * math.pi * TS)
    path = tmp_path / "q.png"
    marked = figures.plot_q_filter((0.5, 0.25), TS, path)
    assert marked == pytest.approx(expected, rel=1e-12)
    assert_png(path)


@pytest.mark.parametrize("q", [(0.5, 0.25), (1.0,), (0.4, 0.2, 0.1)])
def test_q_response_unit_dc_gain(q: tuple[float, ...]) -> None:
    # Q(1) = q0 + 2 sum q_j, which eq. 10 makes 1 for these coefficient sets.
    assert q_response(q, np.array([0.0]))[0] == pytest.approx(1.0, abs=1e-15)


def test_q_without_cutoff_marks_nothing(tmp_path: Path) -> None:
    assert math.isnan(figures.plot_q_filter((1.0,), TS, tmp_path / "q1.png"))  # Q = 1 everywhere
    assert_png(tmp_path / "q1.png")


def test_individual_figures(tmp_path: Path) -> None:
    rs = runs()
    for fn, name in (
        (figures.plot_outputs, "out.png"),
        (figures.plot_controls, "ctl.png"),
        (figures.plot_errors, "err.png"),
    ):
        p = fn(rs, tmp_path / name, "title")
        assert p == tmp_path / name
        assert_png(p)
    # A subset of controllers (no PD pair) and an unknown key still render.
    p = figures.plot_outputs({"rc-cbf": rs["rc-cbf"], "custom": rs["pd"]}, tmp_path / "subset.png", "subset")
    assert_png(p)


def test_residual(tmp_path: Path) -> None:
    lin, muj = runs(0), runs(10)
    muj["rc"] = muj["rc"].truncated(800)  # different lengths compare over the common steps
    assert_png(figures.plot_residual(lin, muj, tmp_path / "res.png"))
    with pytest.raises(ValueError):
        figures.plot_residual({"pd": lin["pd"]}, {"rc": muj["rc"]}, tmp_path / "none.png")


def test_render_all(tmp_path: Path) -> None:
    out = tmp_path / "figs"
    written = figures.render_all(out, (0.5, 0.25), TS, runs(0), runs(1), mujoco=runs(2))
    names = sorted(p.name for p in written)
    assert names == sorted(
        [
            "fig08_q_filter.png",
            "fig09_outputs.png",
            "fig10_controls.png",
            "fig11_errors.png",
            "fig12_outputs_disturbance.png",
            "fig13_errors_disturbance.png",
            "periods_max_error.png",
            "residual_mujoco_linear.png",
        ]
    )
    assert sorted(p.name for p in out.iterdir()) == names
    for p in written:
        assert_png(p)
    # Without MuJoCo runs there is no residual figure.
    written = figures.render_all(tmp_path / "figs2", (0.5, 0.25), TS, runs(0), runs(1))
    assert "residual_mujoco_linear.png" not in {p.name for p in written}
