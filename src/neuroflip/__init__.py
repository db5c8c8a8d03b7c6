"""neuroflip: FLIP liquid simulation with a learned per-cell pressure solver."""

__version__ = "0.1.0"
