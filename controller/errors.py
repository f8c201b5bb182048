"""The controller's exception tree; each class carries the CLI exit code it maps to.

MotionError
 +-- InputError          2  invalid input or configuration: nothing was sent to the drive
 +-- DriveFault          3  the drive or the motion faulted (EMCY, following error, ...)
 +-- CommunicationError  4  the CAN bus or the drive stopped answering
"""

from __future__ import annotations


class MotionError(Exception):
    """Base of the controller's errors."""

    exit_code = 1


class InputError(MotionError):
    """Invalid input or configuration."""

    exit_code = 2


class DriveFault(MotionError):
    """A drive or motion fault."""

    exit_code = 3


class CommunicationError(MotionError):
    """CAN bus or communication failure."""

    exit_code = 4
