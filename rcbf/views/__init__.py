"""Views of a trajectory: Rerun recordings, the servo drawn in 3D, static figures, atomic file output."""
