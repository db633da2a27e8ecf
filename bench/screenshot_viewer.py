"""Screenshot of the real Rerun viewer on a recording, headless, without a hover tooltip (README's picture).

Run: .venv/bin/python bench/screenshot_viewer.py RECORDING.rrd OUT.png [--window-size 1600x1000] [--full-size]

The viewer (rerun-sdk's ``rerun``, found beside this Python) runs under Xvfb and renders with Mesa's software
Vulkan (Debian's ``xvfb`` and ``mesa-vulkan-drivers``; ``xdotool`` parks the pointer). ``--screenshot-to`` writes
the window at twice its size in points; the picture is halved to the window size unless ``--full-size``.

The viewer shows a hover tooltip wherever the pointer rests. Xvfb starts it in the middle of the screen, which
lies over the window, so the screen here is made larger than the window and the pointer is parked in the
corner outside it, after a server started with ``-noreset`` (otherwise the server resets the pointer each time
its last client leaves).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

from rcbf.views.recording import viewer_executable


def _need(tool: str) -> str:
    found = shutil.which(tool)
    if not found:
        sys.exit(f"screenshot_viewer: {tool} not found (apt-get install xvfb mesa-vulkan-drivers xdotool)")
    return found


def _start_xvfb(width: int, height: int) -> tuple[subprocess.Popen, str]:
    """An Xvfb server larger than the window, on a free display; (process, DISPLAY)."""
    read, write = os.pipe()
    proc = subprocess.Popen(
        [_need("Xvfb"), "-displayfd", str(write), "-noreset", "-screen", "0", f"{width}x{height}x24"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    if not number:
        proc.kill()
        sys.exit("screenshot_viewer: Xvfb did not start")
    return proc, f":{number}"


def screenshot(recording: Path, out: Path, window: tuple[int, int], full_size: bool = False) -> Path:
    """Open ``recording`` in the viewer, let it render, write ``out`` (PNG) and close the viewer."""
    w, h = window
    xvfb, display = _start_xvfb(2 * w + 200, 2 * h + 200)
    env = {**os.environ, "DISPLAY": display}
    env.pop("WAYLAND_DISPLAY", None)
    try:
        subprocess.run([_need("xdotool"), "mousemove", str(2 * w + 199), str(2 * h + 199)], env=env, check=True)
        with tempfile.TemporaryDirectory() as tmp:
            shot = Path(tmp) / "shot.png"
            started = time.perf_counter()
            subprocess.run(
                [viewer_executable(), str(recording), "--screenshot-to", str(shot), "--window-size", f"{w}x{h}"],
                env=env, check=True, timeout=300, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
            image = Image.open(shot)
            print(f"screenshot_viewer: {image.size[0]}x{image.size[1]} after {time.perf_counter() - started:.1f} s",
                  file=sys.stderr)
            if not full_size:
                image = image.resize((w, h), Image.LANCZOS)
            out.parent.mkdir(parents=True, exist_ok=True)
            image.save(out, optimize=True)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--window-size", default="1600x1000", help="the viewer window in points, WxH")
    parser.add_argument("--full-size", action="store_true", help="keep the 2x picture the viewer writes")
    args = parser.parse_args(argv)
    w, h = (int(v) for v in args.window_size.lower().split("x"))
    print(screenshot(args.recording, args.out, (w, h), args.full_size))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
