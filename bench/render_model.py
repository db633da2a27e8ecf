"""Render the MJCF servo headless (EGL) to a PNG, at theta = 0 and at +theta_max, for the README.

Run: .venv/bin/python bench/render_model.py [--out recordings/figures/srv02_model.png]
Needs an EGL-capable GL driver (present here); the interactive alternative is `python -m mujoco.viewer
--mjcf models/srv02.xml`.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402

from rcbf.backends.mujoco.srv02 import MODEL_PATH  # noqa: E402
from rcbf.core.config import PAPER_THETA_MAX  # noqa: E402


def render(theta: float, width: int = 640, height: int = 480):
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    d = mujoco.MjData(m)
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "load_shaft")
    d.qpos[m.jnt_qposadr[j]] = theta
    mujoco.mj_forward(m, d)
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(m, cam)
    cam.azimuth, cam.elevation, cam.distance = 135.0, -30.0, 0.32
    with mujoco.Renderer(m, height, width) as r:
        r.update_scene(d, camera=cam)
        return r.render()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="recordings/figures/srv02_model.png")
    args = ap.parse_args()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, theta, label in ((axes[0], 0.0, "theta = 0"), (axes[1], PAPER_THETA_MAX, "theta = +theta_max")):
        ax.imshow(render(theta))
        ax.set_title(f"models/srv02.xml, {label}")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(args.out)


if __name__ == "__main__":
    main()
