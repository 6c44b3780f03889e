"""AMPS: attention-modified policy shaping for interactive reinforcement learning."""

__version__ = "0.1.0"
