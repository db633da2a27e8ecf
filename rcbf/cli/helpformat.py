"""How ``--help`` shows defaults: once, only where there is one to show."""

from __future__ import annotations

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's "(default: X)" after each option's help, except where it would say nothing or say it twice.

    Left out: options whose help already speaks of its default (``(default: --lambda)``), required options,
    and defaults that are no value to show (None, an empty string or list, the False of a flag).
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        default = action.default
        if (
            "default" in help_text.lower()
            or action.required
            or default is None
            or default is argparse.SUPPRESS
            or isinstance(default, bool)
            or (isinstance(default, (str, list, tuple)) and len(default) == 0)
        ):
            return help_text
        return super()._get_help_string(action)
