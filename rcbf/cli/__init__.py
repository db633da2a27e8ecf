"""The command line: the only package that prints or exits; nothing else imports it."""

from __future__ import annotations

from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rcbf`` console script (imported lazily, so ``python -m rcbf.cli.recorder`` stays light)."""
    from rcbf.cli.main import main as _main

    return _main(argv)


__all__ = ["main"]
