"""Small things from issue 18: negative numbers in exponent form are values, not flags; numpy's savetxt CSV reads."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rcbf.cli.main import main
from rcbf.core.references import load_samples_csv


@pytest.mark.parametrize("text", ["-1e5", "-1E+3", "-2.5e-1", "-inf", "-10", "-.5"])
def test_negative_numbers_in_any_form_are_values(text, capsys):
    assert main(["run", "--duration", "0.05", "--u-min", text, "--json"]) == 0
    settings = json.loads(capsys.readouterr().out)["settings"]
    expected = float(text)
    assert settings["cbf"]["u_min_V"] == (None if expected == -np.inf else expected)  # JSON has no -inf: null


def test_a_negative_exponent_beyond_the_range_is_a_number_refused_by_range(capsys):
    # -1e9 was "expected one argument" (taken as a flag); it is a number, outside the allowed +-1e6 V.
    assert main(["run", "--duration", "0.05", "--u-min", "-1e9"]) == 2
    err = capsys.readouterr().err
    assert "--u-min must be a number in [-1e+06, 1e+06] V" in err and "expected one argument" not in err


def test_a_flag_is_still_a_flag(capsys):
    assert main(["run", "--duration", "0.05", "--u-min", "--json"]) == 2
    assert "--u-min" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["column", "row-blanks", "commas"])
def test_headerless_numeric_csv_is_read(tmp_path, kind):
    samples = np.sin(np.linspace(0.0, 2 * np.pi, 50, endpoint=False))
    path = tmp_path / "ref.csv"
    if kind == "column":
        np.savetxt(path, samples)  # numpy's default: 1.000000000000000000e+00, no header
    elif kind == "row-blanks":
        np.savetxt(path, np.column_stack([samples, 2 * samples]))  # two columns, blank-separated: the first is r
    else:
        np.savetxt(path, samples, delimiter=",", fmt="%.17g")
    assert "e+" in path.read_text() or kind == "commas"
    np.testing.assert_array_equal(load_samples_csv(str(path)), samples)


def test_a_header_without_r_is_still_refused(tmp_path):
    from rcbf.core.config import ConfigError

    path = tmp_path / "ref.csv"
    path.write_text("t,x\n0,1\n1,2\n")
    with pytest.raises(ConfigError, match="header has no 'r' column"):
        load_samples_csv(str(path))
