"""Core maths of rcbf: configuration, plant, design, controllers, barriers, the loop, trajectories, metrics (no I/O)."""
