"""Files the sweep tests write and read: a scenario from a TOML string, a results CSV as rows of text.

The rows are read with the csv module, not with rcbf's own reader, so the tests see what a user's tools see.
"""

from __future__ import annotations

import csv
import textwrap
from pathlib import Path


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    """``text`` (dedented) written to ``tmp_path / name``."""
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def read_rows(path: Path) -> list[dict]:
    """The rows of the CSV at ``path``, each a dict of column name to text."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
