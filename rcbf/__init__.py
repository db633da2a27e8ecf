"""rcbf: a servo test bench for repetitive control with a control-barrier-function safety filter."""

__version__ = "0.1.0"
