"""The Rerun viewer: where rerun-sdk installed it, and whether it can open a window here."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path


def viewer_executable() -> str:
    """The Rerun viewer that rerun-sdk installs: ``rerun`` on PATH, else beside this Python (a venv's bin).

    Rerun itself only searches PATH, which misses the viewer when ``.venv/bin/rcbf`` runs without the venv
    activated (as in the Quickstart).

    Raises
    ------
    FileNotFoundError
        If neither place has it.
    """
    name = "rerun.exe" if os.name == "nt" else "rerun"
    found = shutil.which(name)
    if found:
        return found
    beside = Path(sys.executable).parent / name  # not resolved: a venv's python is a symlink
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    raise FileNotFoundError(
        f"the Rerun viewer '{name}' is neither on PATH nor in {beside.parent} (rerun-sdk installs it)"
    )


def check_viewer() -> str:
    """The viewer executable, once it is clear that one can open here; raise before any run if not.

    Raises
    ------
    FileNotFoundError
        If the viewer is not installed (:func:`viewer_executable`).
    RuntimeError
        On Linux with neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` set: the viewer would fail to open a window,
        and the stream would wait several seconds for it before failing.
    """
    viewer = viewer_executable()
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset): save with --rerun FILE.rrd and open it"
            " with `rerun FILE.rrd` where there is a screen"
        )
    return viewer
