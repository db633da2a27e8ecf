"""Report: markdown and plots from constructed results tables (never from a run): first-violation sizes named
correctly, controllers named with their filters, both violations shown, diverged runs never safe, plots that
draw only what was measured, swept parameters, older results layouts."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from rcbf.cli.main import main
from rcbf.robustness.cases import effect_columns
from rcbf.robustness.report import (
    CONTINUOUS,
    PRACTICAL_RAD,
    SAMPLED,
    STRICT_RAD,
    axis_figure,
    combined_cases,
    combined_figure,
    controller_label,
    effect_axis,
    first_violations,
    labels_of,
    load_results,
    make_report,
    parameter_axes,
    read_results,
    split_rows,
)
from rcbf.robustness.sweep import result_columns

CONTROLLERS = ("pd", "pd-cbf", "rc", "rc-cbf")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

# RC-CBF's worst violation at each size, constructed (not run): the expected first sizes follow by inspection.
# Every row's sampled violation is half its continuous one (see _row).
DELAY = {1: 0.0, 2: 5e-4, 3: 2e-3}  # > 0 from 2 steps, > 1e-3 rad from 3 steps; sampled never > 1e-3
STIFFNESS = {200.0: 0.0, 50.0: 3e-3, 5.0: 1e-2}  # smaller stiffness = larger effect: both from 50 N m/rad
VELOCITY = {"diff": 0.0, "filtered": 0.0, "observer": 4e-3}  # only the observer violates
K_SCALE = {0.8: 2e-3, 0.9: 0.0, 1.1: 0.0, 1.25: 5e-4}  # two-sided: below 1 from 0.8; above 1 only > 0 at 1.25

# The results layout before the filter, sampled-violation, outcome and parameter columns (its max_violation_rad
# was taken at the control instants).
OLD_COLUMNS = ["case_id", "controller", "backend", "remedy", "seed", *effect_columns({}), "max_violation_rad",
               "rms_ess_deg", "max_error_deg", "overshoot_pct", "qp_infeasible", "qp_fallback", "steps_outside",
               "peak_u_V", "cbf_active_fraction", "t_ss_s", "rc_growth", "rc_diverged", "error"]


def _row(i: int, controller: str, effects: dict, violation: float, remedy: str = "none", flt: str = "",
         sampled: float | None = None, **extra) -> dict:
    row = {"case_id": f"c{i:03d}", "controller": controller, "filter": flt, "backend": "mujoco", "remedy": remedy,
           "seed": 0, **effect_columns(effects), "max_violation_rad": violation,
           "max_violation_sampled_rad": violation / 2 if sampled is None else sampled,
           "rms_ess_deg": 0.1 + violation, "rms_ess_window_s": 10.0, "max_error_deg": 1.0,
           "rc_growth": 1.0 if controller.startswith("rc") else math.nan,
           "rc_diverged": controller.startswith("rc") and violation > 5e-3, "diverged": False, "steps_run": 4000,
           "stop_reason": "", "error": ""}
    row.update(extra)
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


def _write(path, rows: list[dict], columns: list[str] | None = None):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns or result_columns(), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def _cells(md: str, heading: str, first: str) -> dict[str, str]:
    """The cells, by column header, of the line starting with ``| first |`` in the first table after ``heading``."""
    lines = md.split(heading + "\n", 1)[1].splitlines()
    start = next(i for i, x in enumerate(lines) if x.startswith("|"))
    end = next((i for i, x in enumerate(lines[start:]) if not x.startswith("|")), len(lines) - start)
    table = lines[start:start + end]
    header = [c.strip() for c in table[0].strip("|").split(" | ")]
    line = next(x for x in table[2:] if x.startswith(f"| {first} |"))
    return dict(zip(header, (c.strip() for c in line.strip("|").split(" | ")), strict=True))


@pytest.fixture(autouse=True)
def no_prediction(monkeypatch):
    """The real predictor simulates stepped sines for every value (minutes); these tests check the table."""
    monkeypatch.setattr("rcbf.robustness.report._predictor", lambda: None)


@pytest.fixture
def results_csv(tmp_path):
    return _write(tmp_path / "results.csv", _table())


def _findings(path, metric: str = CONTINUOUS) -> dict:
    return {(f.effect, f.side, f.threshold_rad): f for f in first_violations(read_results(path), "rc-cbf", metric)}


# --------------------------------------------------------------------------------------------- findings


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
    # the same test at the samples: half the violation, so 3 steps (1e-3 rad) is not above 1e-3 rad
    s = _findings(results_csv, SAMPLED)
    assert s[("delay_samples", "", STRICT_RAD)].value == 2
    assert s[("delay_samples", "", PRACTICAL_RAD)].value is None
    assert s[("gear_stiffness_Nm_per_rad", "", PRACTICAL_RAD)].value == 50.0


def test_report_files_and_text(results_csv, tmp_path):
    out = tmp_path / "report"
    md_path = make_report(results_csv, out)
    md = md_path.read_text()
    for name in ("delay_samples", "gear_stiffness_Nm_per_rad", "velocity", "K_scale"):
        assert (out / f"{name}.png").stat().st_size > 0
        assert f"### {name}" in md
    # continuous > 0, continuous > 1e-3 rad, sampled > 1e-3 rad, nominal
    assert ("| delay_samples | 2 control steps | 3 control steps | none up to 3 control steps (largest size tried) "
            "| no |") in md
    assert ("| gear_stiffness_Nm_per_rad | 50 N m/rad and below | 50 N m/rad and below | 50 N m/rad and below "
            "| no |") in md
    assert "| velocity | observer | observer | observer | no |" in md
    assert "Judged on the continuous-time violation" in md
    assert "## Combined" in md and "noise_rad=" in md
    assert "constructed failure" in md


def test_prediction_column_when_a_predictor_exists(results_csv, tmp_path, monkeypatch):
    from rcbf.robustness.report import PREDICTED

    assert "|" not in PREDICTED  # a pipe would split its markdown cell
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
    path = _write(tmp_path / "diverged.csv", rows)
    out = tmp_path / "rep"
    make_report(path, out)
    assert (out / "gear_stiffness_Nm_per_rad.png").stat().st_size > 0


# --------------------------------------------------------------------------------------------- labels


def test_controller_labels_pair_controller_and_filter():
    assert controller_label("rc-cbf") == "rc-cbf"
    assert controller_label("rc", "cbf") == "rc-cbf"
    assert controller_label("rc-cbf", "cbf") == "rc-cbf"
    assert controller_label("rc") == "rc"
    assert controller_label("rc", "none") == "rc"
    assert controller_label("rc", "sampled-cbf") == "rc+sampled-cbf"
    assert controller_label("pd", "sampled-cbf") == "pd+sampled-cbf"
    assert controller_label("pd", "cbf") == "pd-cbf"
    assert controller_label("ctl.py:Mine", "flt.py:Guard") == "ctl.py:Mine+flt.py:Guard"
    assert controller_label("ctl.py:Mine", "cbf") == "ctl.py:Mine+cbf"


def test_sampled_cbf_rows_are_not_the_unfiltered_rc(tmp_path):
    # (rc, "") is unsafe everywhere; (rc, sampled-cbf) violates from 2 steps; (rc, cbf) and (rc-cbf, "") are one
    # controller, violating from 1 step.
    pairs = {("rc", ""): (0.9, {1: 1.0, 2: 1.0}), ("rc", "sampled-cbf"): (0.0, {1: 0.0, 2: 3e-3}),
             ("rc", "cbf"): (0.0, {1: 2e-3, 2: 5e-3}), ("rc-cbf", ""): (None, {})}
    rows = []
    for (c, flt), (nominal, sizes) in pairs.items():
        if nominal is not None:
            rows.append(_row(len(rows), c, {}, nominal, flt=flt))
        rows += [_row(len(rows), c, {"delay_samples": k}, v, flt=flt) for k, v in sizes.items()]
    rows.append(_row(len(rows), "rc-cbf", {"delay_samples": 3}, 8e-3))
    path = _write(tmp_path / "labels.csv", rows)
    typed = read_results(path)
    assert labels_of(typed) == ["rc", "rc-cbf", "rc+sampled-cbf"]
    assert {r["label"] for r in typed if r["filter"] == "sampled-cbf"} == {"rc+sampled-cbf"}

    def practical(label):
        return next(f for f in first_violations(typed, label) if f.threshold_rad == PRACTICAL_RAD)

    assert practical("rc+sampled-cbf").value == 2
    assert practical("rc-cbf").value == 1  # (rc, cbf) rows at 1 and 2 steps, (rc-cbf, "") at 3
    assert practical("rc-cbf").largest == 3
    assert practical("rc").nominal_violates

    md = make_report(path, tmp_path / "rep").read_text()
    one = _cells(md, "### delay_samples", "1 control steps")
    assert one["rc violation cont. / sampled, rad"] == "1.00e+00 / 5.00e-01"
    assert one["rc+sampled-cbf violation cont. / sampled, rad"] == "0 / 0"
    assert one["rc-cbf violation cont. / sampled, rad"] == "2.00e-03 / 1.00e-03"
    assert "## Where rc+sampled-cbf first leaves the safe set" in md
    assert "## Where rc-cbf first leaves the safe set" in md
    assert "## Where rc first leaves" not in md  # the unfiltered RC has no safety claim to test
    overview = _cells(md, "## Overview", "rc+sampled-cbf")
    assert overview["cases run"] == "3" and overview["> 0.001 rad continuous"] == "1"


def test_both_violations_with_the_csv_values(tmp_path):
    rows = [_row(0, "rc-cbf", {}, 0.0, sampled=0.0),
            _row(1, "rc-cbf", {"backlash_rad": 0.004}, 2.5e-3, sampled=4e-4),  # between samples only
            _row(2, "rc-cbf", {"backlash_rad": 0.008}, 7.25e-3, sampled=3.5e-3)]
    md = make_report(_write(tmp_path / "both.csv", rows), tmp_path / "rep").read_text()
    small = _cells(md, "### backlash_rad", "0.004 rad (0.229 deg)")
    assert small["rc-cbf violation cont. / sampled, rad"] == "2.50e-03 / 4.00e-04"
    large = _cells(md, "### backlash_rad", "0.008 rad (0.458 deg)")
    assert large["rc-cbf violation cont. / sampled, rad"] == "7.25e-03 / 3.50e-03"
    finding = _cells(md, "## Where rc-cbf first leaves the safe set", "backlash_rad")
    assert finding["smallest size with continuous violation > 0.001 rad"] == "0.004 rad (0.229 deg)"
    assert finding["smallest size with sampled violation > 0.001 rad"] == "0.008 rad (0.458 deg)"
    assert _cells(md, "## Overview", "rc-cbf")["worst violation cont. / sampled, rad"] == "7.25e-03 / 3.50e-03"


# --------------------------------------------------------------------------------------------- outcomes


def test_a_diverged_run_is_flagged_and_never_safe(tmp_path):
    # 2 steps: the run diverged, and its (partial) numbers show no violation; 3 steps: interrupted, no violation.
    rows = [_row(0, "rc-cbf", {}, 0.0), _row(1, "rc-cbf", {"delay_samples": 1}, 0.0),
            _row(2, "rc-cbf", {"delay_samples": 2}, 0.0, sampled=0.0, diverged=True, steps_run=321,
                 stop_reason="diverged", rc_growth=math.inf, rc_diverged=True),
            _row(3, "rc-cbf", {"delay_samples": 3}, 0.0, sampled=0.0, steps_run=100, stop_reason="interrupted"),
            _row(4, "rc-cbf", {"delay_samples": 1, "noise_rad": 1e-3}, 0.0, sampled=0.0, steps_run=50,
                 stop_reason="unstable: physics", diverged=""),  # an older writer: diverged only in stop_reason
            ]
    path = _write(tmp_path / "div.csv", rows)
    typed = {r["case_id"]: r for r in read_results(path)}
    assert typed["c002"]["diverged"] and typed["c004"]["diverged"] and not typed["c003"]["diverged"]
    assert typed["c003"]["early"]
    f = {x.threshold_rad: x for x in first_violations(list(typed.values()), "rc-cbf")}
    assert f[STRICT_RAD].value == 2 and f[PRACTICAL_RAD].value == 2  # counted as violating at both thresholds
    assert f[STRICT_RAD].diverged == (2,) and f[STRICT_RAD].stopped_early == (3,)

    md = make_report(path, tmp_path / "rep").read_text()
    cells = _cells(md, "### delay_samples", "2 control steps")
    assert cells["rc-cbf violation cont. / sampled, rad"] == "0 / 0 (diverged after 321 steps)"
    cells = _cells(md, "### delay_samples", "3 control steps")
    assert cells["rc-cbf violation cont. / sampled, rad"] == "0 / 0 (stopped early (interrupted) after 100 steps)"
    overview = _cells(md, "## Overview", "rc-cbf")
    assert overview["safe (continuous = 0, ran to the end)"] == "2"  # the nominal and 1 step only
    assert overview["diverged (not safe)"] == "2" and overview["stopped early otherwise"] == "1"
    assert "1 of 1 combined cases violate by more than 0.001 rad over continuous time (1 at the samples); 1 diverged" \
        in md
    finding = _cells(md, "## Where rc-cbf first leaves the safe set", "delay_samples")
    assert finding["smallest size with continuous violation > 0"] == (
        "2 control steps (not at every larger size) [diverged at 2 control steps; stopped early at 3 control steps: "
        "numbers over the steps run]")
    early = md.split("## Runs that stopped early", 1)[1]
    assert all(case in early for case in ("c002", "c003", "c004")) and "cover only the steps" in early


# --------------------------------------------------------------------------------------------- plots


def _split(path):
    rows = read_results(path)
    single, nominal, combined, _ = split_rows(rows)
    return rows, single, nominal, combined


def test_symlog_panel_draws_markers_and_no_line_between_sizes(results_csv):
    rows, single, nominal, _ = _split(results_csv)
    fig = axis_figure(effect_axis("delay_samples"), single["delay_samples"], nominal, labels_of(rows), ["none"])
    violation, rms = fig.axes[:2]
    assert violation.get_yscale() == "symlog"
    data = [line for line in violation.get_lines() if line.get_gid() != "threshold"]
    assert len(data) == 2 * len(CONTROLLERS)  # continuous and sampled per controller, no diverged run here
    assert all(line.get_linestyle() == "None" and line.get_marker() not in ("None", "", None) for line in data)
    assert sum(len(line.get_xdata()) for line in data) == 2 * len(CONTROLLERS) * 4  # nominal + 3 sizes
    rc_cbf = next(line for line in data if line.get_label() == "rc-cbf (continuous)")
    assert list(rc_cbf.get_xdata()) == [0.0, 1.0, 2.0, 3.0] and list(rc_cbf.get_ydata()) == [0.0, 0.0, 5e-4, 2e-3]
    sampled = next(line for line in data if line.get_label() == "rc-cbf (sampled)")
    assert sampled.get_markerfacecolor() == "none" and list(sampled.get_ydata()) == [0.0, 0.0, 2.5e-4, 1e-3]


def test_rms_panel_breaks_the_line_at_a_missing_size(tmp_path):
    rows = [_row(0, "pd-cbf", {}, 0.0)] + [_row(k, "pd-cbf", {"delay_samples": k}, 0.0) for k in (1, 2, 3)]
    rows[2]["rms_ess_deg"] = ""  # 2 steps: the window was shorter than a period
    _, single, nominal, _ = _split(_write(tmp_path / "gap.csv", rows))
    fig = axis_figure(effect_axis("delay_samples"), single["delay_samples"], nominal, ["pd-cbf"], ["none"])
    (line,) = fig.axes[1].get_lines()
    y = list(line.get_ydata())
    assert math.isnan(y[2]) and all(math.isfinite(v) for v in y[:2] + y[3:])  # no segment from 1 to 3 steps


def test_combined_plot_is_a_png_with_a_line_per_case(results_csv, tmp_path):
    out = tmp_path / "rep"
    md = make_report(results_csv, out).read_text()
    png = out / "combined.png"
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert "![combined](combined.png)" in md

    rows, _, _, combined = _split(results_csv)
    cases = combined_cases(combined)
    assert [text for text, _ in cases] == ["delay 1, noise 0.057deg"]
    fig = combined_figure(cases, labels_of(rows))
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    assert isinstance(fig.canvas, FigureCanvasAgg)  # headless
    (ax,) = fig.axes
    assert ax.get_xscale() == "symlog"
    assert [t.get_text() for t in ax.get_yticklabels()] == ["#1 delay 1, noise 0.057deg"]
    lines = [line for line in ax.get_lines() if line.get_gid() != "threshold"]
    sampled = [line for line in lines if line.get_label().endswith("(sampled)")]
    assert len(sampled) == len(CONTROLLERS) and all(line.get_markerfacecolor() == "none" for line in sampled)
    assert all(list(line.get_xdata()) == [0.25] for line in sampled)  # half of 0.5 rad
    assert all(line.get_linestyle() == "None" for line in lines)


# --------------------------------------------------------------------------------------------- parameters


def test_a_swept_parameter_gets_its_table_and_plot(tmp_path):
    rows = [_row(0, "rc-cbf", {}, 0.0, kd=1.0), _row(1, "rc-cbf", {"delay_samples": 1}, 0.0, kd=1.0),
            _row(2, "rc-cbf", {}, 0.0, **{"lambda": 30.0, "kd": 1.0}),
            _row(3, "rc-cbf", {}, 4e-3, sampled=1e-3, **{"lambda": 130.0, "kd": 1.0}),
            _row(4, "rc-cbf", {"delay_samples": 1}, 6e-3, **{"lambda": 130.0, "kd": 1.0})]
    path = _write(tmp_path / "params.csv", rows)
    typed = read_results(path)
    (axis,) = parameter_axes(typed)  # kd is the same everywhere: fixed, not an axis
    assert (axis.name, axis.baseline, axis.default) == ("lambda", None, 65.0)
    single, nominal, combined, _ = split_rows(typed)
    assert [r["case_id"] for r in nominal] == ["c000"]  # a lambda row is not a nominal one
    assert [r["case_id"] for r in single["lambda"]] == ["c002", "c003"]
    assert [r["case_id"] for r in combined] == ["c004"]

    out = tmp_path / "rep"
    md = make_report(path, out).read_text()
    assert "## One parameter at a time" in md and "### lambda (parameter)" in md
    assert _cells(md, "### lambda (parameter)", "130 1/s")["rc-cbf violation cont. / sampled, rad"] == \
        "4.00e-03 / 1.00e-03"
    assert _cells(md, "### lambda (parameter)", "nominal (default, 65 1/s)")[
        "rc-cbf violation cont. / sampled, rad"] == "0 / 0"
    assert _cells(md, "### delay_samples", "nominal")["rc-cbf violation cont. / sampled, rad"] == "0 / 0"
    assert "lambda=130 1/s" in md.split("## Combined", 1)[1]
    assert "Parameters set in every case: kd = 1 V s/rad." in md
    assert (out / "param-lambda.png").read_bytes()[:8] == PNG_SIGNATURE


def test_a_parameter_set_in_every_row_has_the_common_value_as_baseline(tmp_path):
    # [sweep].params = {lambda = 65} with a grid over lambda = [30, 130]: no row leaves lambda empty.
    rows = [_row(0, "rc-cbf", {}, 0.0, **{"lambda": 65.0}), _row(1, "rc-cbf", {"delay_samples": 1}, 0.0,
                                                                  **{"lambda": 65.0}),
            _row(2, "rc-cbf", {"delay_samples": 2}, 0.0, **{"lambda": 65.0}),
            _row(3, "rc-cbf", {}, 0.0, **{"lambda": 30.0}), _row(4, "rc-cbf", {}, 0.0, **{"lambda": 130.0})]
    typed = read_results(_write(tmp_path / "fixed.csv", rows))
    (axis,) = parameter_axes(typed)
    assert axis.baseline == 65.0
    single, nominal, _, _ = split_rows(typed)
    assert [r["case_id"] for r in nominal] == ["c000"] and len(single["lambda"]) == 2


# --------------------------------------------------------------------------------------------- older files


def test_an_older_results_layout_is_read_with_defaults(tmp_path, capsys):
    rows = [_row(0, "rc-cbf", {}, 0.0), _row(1, "rc-cbf", {"delay_samples": 2}, 3e-3),
            _row(2, "rc", {}, 0.9), _row(3, "rc", {"delay_samples": 2}, 1.0)]
    path = _write(tmp_path / "old.csv", rows, OLD_COLUMNS)
    typed, missing = load_results(path)
    assert {"filter", SAMPLED, "diverged", "stop_reason", "lambda"} <= set(missing)
    assert [r["label"] for r in typed] == ["rc-cbf", "rc-cbf", "rc", "rc"]
    # its max_violation_rad was taken at the samples: the continuous-time figure is unknown
    assert typed[1][SAMPLED] == 3e-3 and math.isnan(typed[1][CONTINUOUS])
    f = {x.threshold_rad: x for x in first_violations(typed, "rc-cbf", SAMPLED)}
    assert f[PRACTICAL_RAD].value == 2
    assert not first_violations(typed, "rc-cbf")  # nothing to judge over continuous time

    assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "older results layout" in err[0] and "max_violation_sampled_rad" in err[0]
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "This file has an older layout" in md and "`max_violation_sampled_rad`" in md
    assert _cells(md, "### delay_samples", "2 control steps")["rc-cbf violation cont. / sampled, rad"] == \
        "- / 3.00e-03"
    finding = _cells(md, "## Where rc-cbf first leaves the safe set", "delay_samples")
    assert finding["smallest size with sampled violation > 0.001 rad"] == "2 control steps"
    assert "Judged on the violation at the control instants" in md
    assert _cells(md, "## Overview", "rc-cbf")["> 0.001 rad continuous"] == "n/a"


# --------------------------------------------------------------------------------------------- damaged files


def test_a_last_row_cut_inside_a_number_is_dropped_with_a_warning(tmp_path, capsys):
    # Before: a sweep killed while writing its last row (0.1668 cut to "0.1") was read as 0.1, without a word.
    rows = _table()
    rows[-1] = _row(len(rows) - 1, "rc-cbf", {"delay_samples": 2}, 0.1668)
    path = _write(tmp_path / "results.csv", rows)
    text = path.read_bytes()
    last = text.rindex(b"\r\n", 0, len(text) - 2) + 2  # where the last row starts
    cut = text.index(b"0.1668", last) + len(b"0.1")
    path.write_bytes(text[:cut])
    assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and "last line" in err[0] and str(path) in err[0], err
    read = load_results(path)[0]
    assert [r["case_id"] for r in read] == [r["case_id"] for r in rows[:-1]]  # every complete row, no more
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.count(f"{len(rows) - 1} cases:") == 1 and "last line had no line end" in md


@pytest.mark.parametrize("column, value", [("max_violation_rad", "lots"), ("steps_run", "4000 steps"),
                                           ("delay_samples", "two"), ("diverged", "maybe")])
def test_text_in_a_numeric_column_is_refused_naming_row_and_column(tmp_path, capsys, column, value):
    # Before: "lots" became NaN silently and the overview's counts no longer added up.
    rows = _table()
    rows[5][column] = value
    path = _write(tmp_path / "results.csv", rows)
    assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0], err
    assert f"row 6 (line 7, case {rows[5]['case_id']}), column {column}: {value!r}" in err[0]
    assert not (tmp_path / "rep").exists()


@pytest.mark.parametrize("damage", ["nul_cell", "nul_line", "short_row"])
def test_a_damaged_results_file_is_one_line_exit_2(tmp_path, capsys, damage):
    # Before: a NUL byte in a row gave a TypeError traceback (the csv module reads NUL as text since 3.11).
    path = _write(tmp_path / "results.csv", _table())
    lines = path.read_bytes().split(b"\r\n")
    if damage == "nul_cell":
        lines[3] = lines[3].replace(b",", b",\0", 1)
    elif damage == "nul_line":
        lines[3] = b"abc\0def"
    else:
        lines[3] = lines[3].rsplit(b",", 3)[0]
    path.write_bytes(b"\r\n".join(lines))
    assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 2  # no exception: no traceback
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert str(path) in err[0] and ("NUL byte on line 4" in err[0] if damage != "short_row" else "row 3" in err[0])
    assert not (tmp_path / "rep").exists()


# --------------------------------------------------------------------------------------------- numerics


def _ensemble(n: int, outside: int, lo: float, med: float, hi: float, rms: tuple = (0.2, 0.25, 0.3)) -> dict:
    return {"ensemble_members": n, "ensemble_outside": outside, "max_violation_rad_min": lo,
            "max_violation_rad_median": med, "max_violation_rad_max": hi, "rms_ess_deg_min": rms[0],
            "rms_ess_deg_median": rms[1], "rms_ess_deg_max": rms[2], "physics_dt_s": 2e-4,
            "numerical_spread": 1e-2, "spread_tolerance": 1.1e-6, "converged": False}


def test_a_backlash_case_is_reported_as_an_ensemble(tmp_path):
    backlash = 0.004363323129985824  # 0.25 deg
    rows = []
    for c in CONTROLLERS:
        rows.append(_row(len(rows), c, {}, 0.0, numerical_spread=4.1e-8, spread_tolerance=1.1e-6, converged=True,
                         physics_dt_s=1.25e-3))
        # Member 0 (the row's own run) inside the safe set; the ensemble's worst member 2.6e-3 rad outside.
        ens = _ensemble(8, 8 if c == "rc-cbf" else 0, 7e-4 if c == "rc-cbf" else 0.0,
                        1.5e-3 if c == "rc-cbf" else 0.0, 2.6e-3 if c == "rc-cbf" else 0.0)
        rows.append(_row(len(rows), c, {"backlash_rad": backlash}, 0.0, **ens))
    path = _write(tmp_path / "r.csv", rows)
    md = make_report(path, tmp_path / "out").read_text()
    cells = _cells(md, "### backlash_rad", "0.004363 rad (0.25 deg)")
    assert cells["rc-cbf violation cont. / sampled, rad"] == "leaves the safe set in 8 of 8, 0.7-2.6 mrad, median 1.5"
    assert cells["rc-cbf rms_ess_deg"] == "0.25 (0.2-0.3)"
    assert cells["pd-cbf violation cont. / sampled, rad"] == "inside in all 8"
    # A smooth case: one value with its numerical spread.
    nominal = _cells(md, "### backlash_rad", "nominal")
    assert nominal["rc-cbf violation cont. / sampled, rad"] == "0 / 0 ± 4.1e-08"
    # Findings judge the ensemble's worst member (2.6e-3 rad > 1e-3), not member 0's 0.
    f = {(x.effect, x.threshold_rad): x for x in first_violations(read_results(path), "rc-cbf")}
    assert f[("backlash_rad", PRACTICAL_RAD)].value == pytest.approx(backlash)
    assert f[("backlash_rad", STRICT_RAD)].value == pytest.approx(backlash)
    assert first_violations(read_results(path), "pd-cbf")[0].value is None
    # The plot draws each ensemble's range (0.7-2.6 mrad for rc-cbf), beside member 0's marker.
    typed = read_results(path)
    fig = axis_figure(effect_axis("backlash_rad"), [r for r in typed if r["backlash_rad"] > 0],
                      [r for r in typed if r["backlash_rad"] == 0], labels_of(typed), ["none"])
    bars = [c for c in fig.axes[0].collections if c.get_gid() == "ensemble"]
    spans = sorted(tuple(round(y, 6) for y in seg[:, 1]) for b in bars for seg in b.get_segments())
    assert (0.0007, 0.0026) in spans and len(spans) == len(CONTROLLERS)


def test_several_seeds_of_an_ensemble_join_counts_and_ranges(tmp_path):
    from rcbf.robustness.tables import rms_cell, violation_cell

    a = {**_row(0, "rc-cbf", {"backlash_rad": 0.01}, 0.0), **_ensemble(8, 3, 0.0, 1e-3, 2e-3)}
    b = {**_row(1, "rc-cbf", {"backlash_rad": 0.01}, 0.0, seed=1), **_ensemble(8, 5, 0.0, 2e-3, 4e-3, (0.1, 0.2, 0.5))}
    path = _write(tmp_path / "r.csv", [a, b])
    rows = read_results(path)
    # 3 + 5 of 8 + 8; range 0-4 mrad; the union's median is not known from two medians: left out.
    assert violation_cell(rows) == "leaves the safe set in 8 of 16, 0-4 mrad"
    assert rms_cell(rows) == "(0.1-0.5)"


def test_a_not_converged_single_run_says_so(tmp_path):
    from rcbf.robustness.tables import violation_cell

    row = _row(0, "rc", {"gear_stiffness_Nm_per_rad": 5.0}, 1.0, numerical_spread=1e-2, spread_tolerance=1e-3,
               converged=False, diverged=True, stop_reason="diverged")
    cell = violation_cell(read_results(_write(tmp_path / "r.csv", [row])))
    assert "(not converged: spread 0.01 rad)" in cell and "diverged" in cell


def test_prediction_cell_names_the_peak_frequency(results_csv, tmp_path, monkeypatch):
    from rcbf.robustness.prediction import MarginResult
    from rcbf.robustness.report import PREDICTED

    res = MarginResult(np.array([45.25]), np.array([1j]), 11.59, 45.25)
    monkeypatch.setattr("rcbf.robustness.report._predictor", lambda: lambda name, value: res)
    md = make_report(results_csv, tmp_path / "p").read_text()
    assert PREDICTED in md
    line = next(x for x in md.splitlines() if x.startswith("| 5 N m/rad |"))
    assert line.rstrip(" |").endswith("11.6 at 45.2 Hz")


def test_results_read_every_numerics_column_a_sweep_writes():
    from rcbf.robustness.ensemble import NUMERICS_COLUMNS
    from rcbf.robustness.results import FLAGS, NUMERICS

    assert set(NUMERICS) | {"converged"} == set(NUMERICS_COLUMNS) and "converged" in FLAGS
    assert set(NUMERICS_COLUMNS) <= set(result_columns())


def test_prediction_cell_of_a_clipped_measurement(results_csv, tmp_path, monkeypatch):
    from rcbf.robustness.prediction import MarginResult

    res = MarginResult(np.array([1.75]), np.array([1j]), math.nan, math.nan, clipped=True)
    monkeypatch.setattr("rcbf.robustness.report._predictor", lambda: lambda name, value: res)
    md = make_report(results_csv, tmp_path / "c").read_text()
    line = next(x for x in md.splitlines() if x.startswith("| 5 N m/rad |"))
    assert line.rstrip(" |").endswith("n/a (the amplifier clips the excitation)")
