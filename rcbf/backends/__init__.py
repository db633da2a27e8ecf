"""Plant backends: the exact linear ZOH model and the MuJoCo multibody SRV02."""

from rcbf.backends.base import Backend, Measurement

__all__ = ["Backend", "Measurement"]
