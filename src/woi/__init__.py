"""woi — Walking on Ice: friction-aware locomotion for the Unitree G1."""

__version__ = "0.1.0"
