"""What `rcbf paper` shows: like compared with like, labelled differences, residual causes, variants, safety.

The format tests read the command's own output (terminal and markdown) from an 8 s run: short enough to be fast,
long enough that every row has an RMS-ESS window of a full period (the numbers differ from the 20 s defaults,
which does not matter for the format). Expected values come from the paper's printed numbers
(rcbf/paper/paper_tables.json), from closed forms, or from numpy applied directly to trajectories simulated here,
never from the table code or an earlier run.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from rcbf.builder import simulate
from rcbf.cli import args as cli_args
from rcbf.cli.main import build_parser, main
from rcbf.paper.tables import difference

DURATION = "8"
ORDER = ("rc", "rc-cbf", "pd", "pd-cbf")
CASES = {"no_disturbance": ("Table 2", "none"), "disturbance": ("Table 3", "paper")}
PAPER = json.loads((Path(__file__).parents[1] / "rcbf" / "paper" / "paper_tables.json").read_text())
A_RAD, THETA_MAX_RAD = 1.134, 1.14  # the paper's reference amplitude and safe-set bound (the CLI defaults)
RESIDUAL_STARTS = ("Max Error: signed max(e) vs max |e|", "PD overshoot", "RMS-ESS", "CBF overshoot")
DIFF_CELL = re.compile(r"^[+-]\d+\.\d+ (%|abs)$")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """main(argv) with stdout and stderr captured (usable from module-scoped fixtures)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> tuple[str, str]:
    """(terminal text, markdown) of `rcbf paper --duration 8`."""
    md = tmp_path_factory.mktemp("paper") / "tables.md"
    code, out, _ = run_cli(["paper", "--duration", DURATION, "--markdown", str(md)])
    assert code == 0
    return out, md.read_text()


@pytest.fixture(scope="module")
def trajectories() -> dict:
    """The same eight runs, simulated here from the command's default flags, keyed (case, controller)."""
    base = cli_args.spec_from_args(build_parser().parse_args(["paper", "--duration", DURATION]), controller="rc")
    return {(case, c): simulate(base.replace(controller=c, filter=None, backend="linear", disturbance=dist))
            for case, (_, dist) in CASES.items() for c in ORDER}


# --- parsing the two renderings ------------------------------------------------------------------------------


def md_sections(md: str) -> dict[str, list[str]]:
    """Markdown sections by heading ("### ..."), each as its lines."""
    parts = re.split(r"^### ", md, flags=re.M)[1:]
    return {p.splitlines()[0]: p.splitlines()[1:] for p in parts}


def md_cells(line: str) -> list[str]:
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]


def md_table(lines: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(header cells, {method: row cells}) of the first table in ``lines``."""
    rows = [md_cells(ln) for ln in lines if ln.startswith("|")]
    return rows[0], {r[0]: r for r in rows[2:]}


def text_sections(text: str) -> dict[str, list[str]]:
    """Terminal sections by their heading line ("Table 2 ..." / "Table 3 ...")."""
    sections: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        if line.startswith("Table "):
            current = line
            sections[current] = []
        elif current is not None:
            sections[current].append(line)
    return sections


def text_table(lines: list[str]) -> tuple[list[str], list[str], dict[str, list[str]]]:
    """(heading row, sub-heading row, {method: cells}) of an aligned terminal table (cells split at 2+ spaces)."""
    rule = next(i for i, ln in enumerate(lines) if ln.startswith("------"))
    split = [re.split(r"\s{2,}", ln.strip()) for ln in lines[rule - 2: rule + 5]]
    return split[0], split[1], {r[0]: r for r in split[3:]}


def section_for(sections: dict[str, list[str]], table: str) -> list[str]:
    (lines,) = [v for k, v in sections.items() if k.startswith(table)]
    return lines


def residual_lines(lines: list[str]) -> list[str]:
    start = lines.index("Residuals and their likely causes:")
    return [ln[2:] for ln in lines[start + 1:] if ln.startswith("- ")]


def signed_max_first(traj) -> tuple[float, float]:
    """(max e in deg, first time e is within 5e-5 deg of it): numpy on the trajectory."""
    e = np.degrees(traj.e)
    return float(e.max()), float(traj.t[np.flatnonzero(e >= e.max() - 5e-5)[0]])


# --- the tests -----------------------------------------------------------------------------------------------


def test_signed_max_is_printed_beside_the_papers_max_error(outputs, trajectories) -> None:
    text, md = outputs
    for case, (table, _) in CASES.items():
        header, rows = md_table(section_for(md_sections(md), table))
        assert header[1] == "signed max(e) (deg) ours / paper"
        names, _, text_rows = text_table(section_for(text_sections(text), table))
        assert names[1] == "signed max(e) (deg)"
        for c in ORDER:
            ours = float(np.degrees(np.max(trajectories[(case, c)].e)))
            expected = f"{ours:.4f} / {PAPER[case][c]['max_error_deg']:.4f}"
            assert rows[c.upper()][1] == expected and text_rows[c.upper()][1] == expected, (case, c)


def test_max_abs_error_has_its_own_column_with_no_paper_value(outputs) -> None:
    text, md = outputs
    expected = f"{math.degrees(A_RAD):.4f}"  # e(0) = r(0) - y(0) = -A: the -A cos start from rest
    for table, _ in CASES.values():
        header, rows = md_table(section_for(md_sections(md), table))
        col = next(i for i, h in enumerate(header) if h.startswith("max |e| (deg)"))
        assert "paper" not in header[col].replace("no paper", "")
        names, _, text_rows = text_table(section_for(text_sections(text), table))
        assert names[col] == "max |e| (deg)"
        for c in ORDER:
            assert rows[c.upper()][col] == expected and text_rows[c.upper()][col] == expected


def test_every_difference_is_labelled_and_computed_from_the_shown_numbers(outputs) -> None:
    text, md = outputs
    for table, _ in CASES.values():
        header, rows = md_table(section_for(md_sections(md), table))
        names, _, text_rows = text_table(section_for(text_sections(text), table))
        diff_cols = [i for i, h in enumerate(header) if h == "diff"]
        assert len(diff_cols) == 3 and [i for i, h in enumerate(names) if h == "diff"] == diff_cols
        assert all(cell != "=" for row in rows.values() for cell in row)
        for c in ORDER:
            for i in diff_cols:
                cell = rows[c.upper()][i]
                assert DIFF_CELL.match(cell), cell
                assert text_rows[c.upper()][i] == cell
                shown = rows[c.upper()][i - 1].split(" / ")
                ours, paper = (float(x) for x in shown)
                if paper != 0:
                    # Relative, printed to 0.1 %; ours is shown rounded to its last decimal (half a unit of error).
                    half_unit = 0.5 * 10.0 ** -len(shown[0].split(".")[1])
                    assert cell.endswith(" %")
                    assert float(cell[:-2]) == pytest.approx((ours - paper) / paper * 100,
                                                             abs=0.05 + half_unit / paper * 100 + 1e-9)
                else:
                    assert cell.endswith(" abs") and float(cell[:-4]) == pytest.approx(ours, abs=1e-9)


def test_difference_cells() -> None:
    assert difference(39.2902, 39.40, 2) == "-0.3 %"
    assert difference(0.2273, 0.0, 2) == "+0.23 abs"
    assert difference(0.0, 0.0, 2) == "+0.00 abs"
    assert difference(-1e-4, 0.0, 2) == "+0.00 abs"  # never "-0.00"
    assert difference(0.0, 5.37, 2) == "-100.0 %"
    assert difference(None, 0.02, 4) == difference(math.nan, 0.02, 4) == "n/a"


def test_one_line_per_residual_under_each_table(outputs) -> None:
    text, md = outputs
    bound = f"{(THETA_MAX_RAD - A_RAD) / A_RAD * 100:.2f} %"  # eq. 49's score of an output at theta_max
    for sections in (md_sections(md), text_sections(text)):
        assert len(sections) == 2
        for table, _ in CASES.values():
            lines = residual_lines(section_for(sections, table))
            assert [next((s for s in RESIDUAL_STARTS if ln.startswith(s)), ln) for ln in lines] == list(RESIDUAL_STARTS)
            max_error, pd, rms, cbf = lines
            assert "MATLAB" in max_error and "e(0)" in max_error
            assert "derivative filter" in pd and "--variant simulink-pd" in pd
            assert "t_ss" in rms and "window" in rms and f"this run is {DURATION} s" in rms
            assert bound in cbf and "theta_max" in cbf


def test_shared_maxima_say_when_they_occur(outputs, trajectories) -> None:
    text, md = outputs
    for case, (table, _) in CASES.items():
        found = {c: signed_max_first(trajectories[(case, c)]) for c in ORDER}
        _, rows = md_table(section_for(md_sections(md), table))
        for c in ORDER:
            assert rows[c.upper()][3] == f"{found[c][1]:.3f}"  # the t of max(e) column
        groups: dict[str, list[str]] = {}
        for c in ORDER:
            groups.setdefault(f"{found[c][0]:.4f}", []).append(c)
        shared = [g for g in groups.values() if len(g) > 1]
        # The paper's three smaller rows share one value here: RC-CBF is the bare PD loop in its first period.
        assert shared == [["rc-cbf", "pd", "pd-cbf"]]
        value, t = found["pd"][0], found["rc-cbf"][1]
        assert {found[c][1] for c in shared[0]} == {t} and t > 0
        note = (f"Shared signed max(e) {value:.4f} deg (RC-CBF, PD and PD-CBF): first reached at t = {t:.3f} s "
                "for all three")
        periods = int(float(DURATION) / 2)
        for sections in (md_sections(md), text_sections(text)):
            lines = [ln for ln in section_for(sections, table) if ln.startswith(note)]
            assert len(lines) == 1, table
            assert f"PD in {periods} of {periods} periods" in lines[0]  # the PD's steady state repeats it


def test_safety_shows_continuous_and_sampled_violation(outputs, trajectories) -> None:
    _, md = outputs
    for case, (table, _) in CASES.items():
        header, rows = md_table(section_for(md_sections(md), table))
        assert header[-1] == "max violation (rad) continuous / sampled"
        for c in ORDER:
            tr = trajectories[(case, c)]
            peak = np.maximum.reduce([np.abs(tr.theta_hold_min), np.abs(tr.theta_hold_max), np.abs(tr.theta)])
            continuous = max(0.0, float(peak.max()) - THETA_MAX_RAD)
            sampled = max(0.0, float(np.abs(tr.theta).max()) - THETA_MAX_RAD)
            assert rows[c.upper()][-1] == f"{continuous:.3g} / {sampled:.3g}", (case, c)
        # The RC leaves the safe set, and further between samples than at them: the two columns differ.
        ours_c, ours_s = (float(x) for x in rows["RC"][-1].split(" / "))
        assert ours_c > ours_s > 0.5


@pytest.mark.parametrize(("variant", "name"), [("stated", "paper-tables.md"),
                                               ("simulink-pd", "paper-tables-simulink-pd.md")])
def test_variant_named_in_headings_and_file_name(tmp_path, monkeypatch, variant, name) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["paper", "--duration", "4"] + ([] if variant == "stated" else ["--variant", variant])
    code, text, _ = run_cli(args)
    assert code == 0
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert written == [name]
    md = (tmp_path / "out" / name).read_text()
    headings = [ln for ln in md.splitlines() if ln.startswith("#")]
    assert len(headings) == 3 and all(f"variant {variant}" in h for h in headings)
    text_headings = [ln for ln in text.splitlines() if ln.startswith(("Table ", "The paper's Tables"))]
    assert len(text_headings) == 3 and all(f"variant {variant}" in h for h in text_headings)


def test_both_backends_get_their_own_tables(tmp_path) -> None:
    code, text, _ = run_cli(["paper", "--backend", "both", "--duration", "2", "--markdown", str(tmp_path / "t.md")])
    assert code == 0
    heads = list(md_sections((tmp_path / "t.md").read_text()))
    found = [(h[:7], next(be for be in ("linear", "mujoco") if f"{be} backend" in h)) for h in heads]
    assert found == [("Table 2", "linear"), ("Table 3", "linear"), ("Table 2", "mujoco"), ("Table 3", "mujoco")]
    assert len(text_sections(text)) == 4


def test_json_keeps_its_structure(tmp_path) -> None:
    code, out, _ = run_cli(["paper", "--json", "--duration", "4", "--markdown", ""])
    assert code == 0
    d = json.loads(out)
    assert d["variant"] == "stated"
    for case in CASES:
        for c in ORDER:
            m = d["linear"][case][c]
            assert {"overshoot_pct", "max_error_deg", "max_error_signed_deg", "t_max_error_signed_s",
                    "max_violation_rad", "max_violation_sampled_rad"} <= m.keys()
    assert d["linear"]["no_disturbance"]["rc"]["t_max_error_s"] == 0.0  # |e| is largest at the start
