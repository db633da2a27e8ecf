"""Every command's ``--help``: each default shown once, none on a required option, none that says nothing."""

from __future__ import annotations

import argparse
import re

import pytest

from rcbf.cli.main import COMMANDS, build_parser


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"rcbf": parser, **sub.choices}


def test_every_command_has_a_help():
    assert set(_commands()) == {"rcbf", *COMMANDS}


@pytest.mark.parametrize("command", ["rcbf", *COMMANDS])
def test_each_option_shows_its_default_at_most_once_and_never_on_a_required_one(command):
    parser = _commands()[command]
    formatter = parser._get_formatter()
    for action in parser._actions:
        if not action.help or action.help is argparse.SUPPRESS:
            continue
        text = formatter._expand_help(action)
        where = f"rcbf {command} {'/'.join(action.option_strings) or action.dest}: {text!r}"
        assert len(re.findall(r"\(default", text, flags=re.IGNORECASE)) <= 1, where
        if action.required:
            assert "default" not in text.lower(), where
    page = " ".join(parser.format_help().split())
    assert "(default: None)" not in page and "(default: )" not in page and "(default: [])" not in page


def test_the_known_cases():
    commands = _commands()
    run = " ".join(commands["run"].format_help().split())
    assert "pole of the velocity barrier, 1/s (default: --lambda)" in run
    assert "(default: --lambda) (default" not in run
    assert "reference amplitude A, rad (default: 1.134)" in run  # an ordinary default is still shown
    sweep = " ".join(commands["sweep"].format_help().split())
    assert "--out OUT results FILE.csv (one row per finished case) --" in sweep  # required: no default
