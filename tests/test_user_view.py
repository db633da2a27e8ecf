"""What a user sees: warnings that explain a run, help with defaults, a README that stands alone, figures named
by their backend."""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

from rcbf.cli.main import build_parser, main
from rcbf.views import figures

README = Path(__file__).resolve().parents[1] / "README.md"


def test_voltage_beyond_the_amplifier_is_warned_and_within_it_is_not(capsys):
    assert main(["run", "--duration", "0.5", "--json"]) == 0  # the paper's unbounded RC-CBF: 148 V
    err = capsys.readouterr().err
    assert "rcbf: warning: the applied voltage peaks at" in err and "--u-min/--u-max" in err
    assert "voltage_limit_V" in err
    assert main(["run", "--duration", "0.5", "--effect", "voltage_limit_V=10", "--json"]) == 0
    assert "applied voltage" not in capsys.readouterr().err


def test_rms_ess_over_less_than_a_period_is_null_with_its_reason(capsys):
    assert main(["run", "--duration", "2", "--json"]) == 0  # settles 1.9 s before the end of a 2 s period
    out, err = capsys.readouterr()
    m = json.loads(out)
    assert m["rms_ess_deg"] is None and m["rms_ess_window_s"] < 2.0 and "less than one reference period" in \
        m["rms_ess_note"]
    assert "rms_ess_deg is null" in err
    assert main(["run", "--duration", "20", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["rms_ess_deg"] > 0 and m["rms_ess_window_s"] == pytest.approx(20.0 - m["t_ss_s"])


def test_help_shows_defaults_and_no_internal_docstring(capsys):
    parser = build_parser()
    text = parser.format_help()
    assert "only module" not in text and "rcbf: a test bench" in text
    for command in ("run", "paper", "compare", "identify", "figures", "recordings", "sweep", "report"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        sub = capsys.readouterr().out
        assert "(default:" in sub, command


def test_the_readme_and_the_effects_table_stand_alone(capsys):
    text = README.read_text()
    assert "../shared" not in text and "DESIGN.md" not in text
    assert main(["effects"]) == 0
    assert "DESIGN.md" not in capsys.readouterr().out
    # Every repository path the README names in code quotes exists.
    root = README.parent
    for path in re.findall(r"`((?:rcbf|bench|tests|recordings|models)/[\w/.\-]+\.\w+)`", text):
        assert (root / path).exists(), path


def test_figures_name_their_backend_in_every_title(tmp_path, monkeypatch):
    titles = []

    def spy(fig, path):  # the titles only: drawing the PNGs is test_figures' (and most of the time)
        titles.append(fig._suptitle.get_text() if fig._suptitle else "")
        plt.close(fig)
        return Path(path)

    monkeypatch.setattr(figures, "_save", spy)
    from rcbf.builder import simulate

    runs = {c: simulate(controller=c, duration_s=4.0) for c in ("pd", "pd-cbf", "rc", "rc-cbf")}
    figures.render_all(tmp_path, (0.5, 0.25), 0.005, runs, runs, backend="mujoco")
    paper_figures = [t for t in titles if t and not t.startswith("Q filter")]
    assert paper_figures and all("(mujoco backend)" in t for t in paper_figures), titles
