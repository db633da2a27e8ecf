"""The order at which MuJoCo's RK4 integrates the SRV02 with each smooth model effect, measured open-loop.

Run: .venv/bin/python bench/dcmotor_order.py [--out bench/results/dcmotor_order.md]

Each effect's servo (the shipped MJCF through rcbf's edits) holds a sequence of voltages (a square wave of
+-5 V, 20 ms half-period: the current and the angle both move) for 0.2 s at physics steps dt, dt/2, dt/4, dt/8.
The observed order is log2 of the ratio of successive differences of the angle at the control instants: 4 for
RK4, 1 where something in the step is integrated at first order. The armature current of MuJoCo's dcmotor with
an inductance converges at first order: its runs cannot reach the numerical tolerance (1e-6 rad) at any step a
run can afford, which the half-step check then reports.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from rcbf.backends.mujoco.backend import MujocoBackend
from rcbf.backends.mujoco.config import MujocoConfig

ROOT = Path(__file__).resolve().parents[1]
TS = 0.005
DURATION_S = 0.2
CASES = (  # effects, the coarsest physics step tried (s)
    ({}, TS / 4),
    ({"gear_stiffness_Nm_per_rad": 20.0}, TS / 50),
    ({"cogging_Nm": 2e-4}, TS / 20),
    ({"inductance_H": 1.8e-4}, TS / 1250),
    ({"inductance_H": 5e-3}, TS / 50),
)


def angles(effects: dict, dt: float) -> np.ndarray:
    backend = MujocoBackend(MujocoConfig(physics_dt_s=dt, ts=TS, effects=effects))
    backend.reset()
    n = round(DURATION_S / TS)
    return np.array([backend.step(5.0 if (k // 4) % 2 == 0 else -5.0).theta_rad for k in range(n)])


def observed_orders(effects: dict, dt0: float, halvings: int = 3) -> tuple[list[float], list[float]]:
    """The differences between successive halvings (rad) and the orders they imply."""
    runs = [angles(effects, dt0 / 2**i) for i in range(halvings + 1)]
    diffs = [float(np.max(np.abs(a - b))) for a, b in zip(runs[:-1], runs[1:], strict=True)]
    orders = [math.log2(a / b) if a > 0 and b > 0 else math.nan for a, b in zip(diffs[:-1], diffs[1:], strict=True)]
    return diffs, orders


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "bench/results/dcmotor_order.md"))
    a = ap.parse_args()
    import mujoco

    lines = [f"# Observed integration order, MuJoCo {mujoco.__version__} RK4, open loop (bench/dcmotor_order.py)", "",
             "| effects | dt (s) | max angle difference per halving (rad) | observed order |", "|---|---|---|---|"]
    for effects, dt0 in CASES:
        diffs, orders = observed_orders(effects, dt0)
        lines.append(f"| {effects or 'rigid'} | {dt0:.3g} | {', '.join(f'{d:.2g}' for d in diffs)} | "
                     f"{', '.join(f'{o:.2f}' for o in orders)} |")
        print(lines[-1], flush=True)
    Path(a.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
