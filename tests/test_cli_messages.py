"""What a mistyped ``--controller`` or ``--filter`` tells the user: every name and form allowed, and the fix."""

from __future__ import annotations

import pytest

from rcbf.builder import RunSpec
from rcbf.cli.main import main
from rcbf.core.config import ConfigError

EVERY_CONTROLLER = ("pd", "rc", "pd-cbf", "rc-cbf", "FILE.py:NAME", "package.module:NAME")


def _error(args: list[str], capsys) -> str:
    code = main(["run", "--duration", "0.1", *args])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and not out and "Traceback" not in err, err
    return lines[0]


def test_a_file_without_name_lists_every_form_and_suggests_the_name(capsys):
    line = _error(["--controller", "my_ctrl.py"], capsys)
    assert all(name in line for name in EVERY_CONTROLLER), line
    assert "my_ctrl.py:NAME" in line


@pytest.mark.parametrize("typed, meant", [("PD", "pd"), ("rc_cbf", "rc-cbf"), ("RC-CBF", "rc-cbf")])
def test_a_mistyped_controller_lists_every_name_and_the_nearest(capsys, typed, meant):
    line = _error(["--controller", typed], capsys)
    assert all(name in line for name in EVERY_CONTROLLER), line
    assert line.endswith(f"did you mean {meant}?")


def test_a_mistyped_filter_with_a_cbf_shorthand_suggests_the_filter_not_the_typo(capsys):
    line = _error(["--controller", "rc-cbf", "--filter", "sampledcbf"], capsys)
    assert "--filter" in line and "sampled-cbf" in line and line.endswith("did you mean sampled-cbf?")
    assert "--filter sampledcbf" not in line  # the typo is never recommended


def test_a_valid_filter_with_a_cbf_shorthand_gives_the_explicit_form():
    with pytest.raises(ConfigError, match="use --controller rc with --filter sampled-cbf"):
        RunSpec(controller="rc-cbf", filter="sampled-cbf")


def test_a_name_far_from_every_name_gets_no_guess():
    with pytest.raises(ConfigError) as info:
        RunSpec(controller="zzzzzz")
    assert "did you mean" not in str(info.value) and all(n in str(info.value) for n in EVERY_CONTROLLER)
