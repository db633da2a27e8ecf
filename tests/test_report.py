"""Report: markdown and plots from a constructed results table; first-violation sizes named correctly."""

from __future__ import annotations

import csv
import math

import pytest

from rcbf.cli.main import main
from rcbf.robustness.cases import effect_columns
from rcbf.robustness.report import PRACTICAL_RAD, STRICT_RAD, first_violations, make_report
from rcbf.robustness.sweep import result_columns

CONTROLLERS = ("pd", "pd-cbf", "rc", "rc-cbf")

# RC-CBF's worst violation at each size, constructed (not run): the expected first sizes follow by inspection.
DELAY = {1: 0.0, 2: 5e-4, 3: 2e-3}  # > 0 from 2 steps, > 1e-3 rad from 3 steps
STIFFNESS = {200.0: 0.0, 50.0: 3e-3, 5.0: 1e-2}  # smaller stiffness = larger effect: both from 50 N m/rad
VELOCITY = {"diff": 0.0, "filtered": 0.0, "observer": 4e-3}  # only the observer violates
K_SCALE = {0.8: 2e-3, 0.9: 0.0, 1.1: 0.0, 1.25: 5e-4}  # two-sided: below 1 from 0.8; above 1 only > 0 at 1.25


def _row(i: int, controller: str, effects: dict, violation: float, remedy: str = "none") -> dict:
    row = {"case_id": f"c{i:03d}", "controller": controller, "backend": "mujoco", "remedy": remedy, "seed": 0,
           **effect_columns(effects), "max_violation_rad": violation, "rms_ess_deg": 0.1 + violation,
           "max_error_deg": 1.0, "rc_growth": 1.0 if controller.startswith("rc") else math.nan,
           "rc_diverged": controller.startswith("rc") and violation > 5e-3, "error": ""}
    return row


def _table() -> list[dict]:
    rows = []
    for c in CONTROLLERS:
        rows.append(_row(len(rows), c, {}, 0.0))
        for name, sizes in (("delay_samples", DELAY), ("gear_stiffness_Nm_per_rad", STIFFNESS),
                            ("velocity", VELOCITY), ("K_scale", K_SCALE)):
            for value, viol in sizes.items():
                # other controllers get a flat 1 rad so that they cannot be mistaken for RC-CBF
                rows.append(_row(len(rows), c, {name: value}, viol if c == "rc-cbf" else 1.0))
        rows.append(_row(len(rows), c, {"delay_samples": 1, "noise_rad": 1e-3}, 0.5))
    bad = _row(len(rows), "rc-cbf", {"delay_samples": 9}, math.nan)
    bad["error"] = "RuntimeError: constructed failure"
    rows.append(bad)
    return rows


@pytest.fixture(autouse=True)
def no_prediction(monkeypatch):
    """The real predictor simulates stepped sines for every value (minutes); these tests check the table."""
    monkeypatch.setattr("rcbf.robustness.report._predictor", lambda: None)


@pytest.fixture
def results_csv(tmp_path):
    path = tmp_path / "results.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=result_columns(), extrasaction="ignore")
        w.writeheader()
        w.writerows(_table())
    return path


def _findings(path) -> dict:
    from rcbf.robustness.report import read_results

    return {(f.effect, f.side, f.threshold_rad): f for f in first_violations(read_results(path), "rc-cbf")}


def test_first_violating_sizes(results_csv):
    f = _findings(results_csv)
    assert f[("delay_samples", "", STRICT_RAD)].value == 2
    assert f[("delay_samples", "", PRACTICAL_RAD)].value == 3
    assert f[("gear_stiffness_Nm_per_rad", "", STRICT_RAD)].value == 50.0
    assert f[("gear_stiffness_Nm_per_rad", "", PRACTICAL_RAD)].value == 50.0
    assert f[("velocity", "", STRICT_RAD)].value == "observer"
    assert f[("K_scale", "below 1", PRACTICAL_RAD)].value == 0.8
    assert f[("K_scale", "above 1", STRICT_RAD)].value == 1.25
    assert f[("K_scale", "above 1", PRACTICAL_RAD)].value is None
    assert all(not x.nominal_violates for x in f.values())


def test_report_files_and_text(results_csv, tmp_path):
    out = tmp_path / "report"
    md_path = make_report(results_csv, out)
    md = md_path.read_text()
    for name in ("delay_samples", "gear_stiffness_Nm_per_rad", "velocity", "K_scale"):
        assert (out / f"{name}.png").stat().st_size > 0
        assert f"### {name}" in md
    assert "| delay_samples | 2 control steps | 3 control steps | no |" in md
    assert "| gear_stiffness_Nm_per_rad | 50 N m/rad and below | 50 N m/rad and below | no |" in md
    assert "| velocity | observer | observer | no |" in md
    assert "## Combined" in md and "noise_rad=" in md
    assert "constructed failure" in md


def test_prediction_column_when_a_predictor_exists(results_csv, tmp_path, monkeypatch):
    from rcbf.robustness.report import PREDICTED

    assert PREDICTED not in make_report(results_csv, tmp_path / "a").read_text()
    fake = {("delay_samples", 3): 1.5}
    monkeypatch.setattr("rcbf.robustness.report._predictor", lambda: lambda name, value: fake.get((name, value), 0.25))
    md = make_report(results_csv, tmp_path / "b").read_text()
    assert PREDICTED in md
    line = next(x for x in md.splitlines() if x.startswith("| 3 control steps |"))
    assert line.rstrip(" |").endswith("1.5")


def test_cli_report_and_bad_input(results_csv, tmp_path, capsys):
    assert main(["report", str(results_csv), "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "report.md").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["report", str(bad), "--out", str(tmp_path / "r2")]) == 2
    assert main(["report", str(tmp_path / "none.csv"), "--out", str(tmp_path / "r3")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r3").exists()


def test_report_when_no_run_of_an_effect_settled(tmp_path):
    # Every run of an effect diverged (RMS-ESS undefined): the plot must still render, without a log axis.
    rows = [_row(i, c, {}, 0.0) for i, c in enumerate(CONTROLLERS)]
    for c in CONTROLLERS:
        row = _row(len(rows), c, {"gear_stiffness_Nm_per_rad": 5.0}, 900.0)
        row["rms_ess_deg"] = math.nan
        rows.append(row)
    path = tmp_path / "diverged.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=result_columns(), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    out = tmp_path / "rep"
    make_report(path, out)
    assert (out / "gear_stiffness_Nm_per_rad.png").stat().st_size > 0
