"""The virtual CiA 402 drive: a CSP slave with servo dynamics on any python-can bus."""

from sim.drive import VirtualDrive
from sim.runner import SimRunner

__all__ = ["SimRunner", "VirtualDrive"]
