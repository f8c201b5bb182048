"""A CAN-bus servo motion controller: S-curve trajectories streamed to CiA 402 drives."""

__version__ = "0.1.0"
