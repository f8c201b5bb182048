"""The configuration reference, from the schema itself (``schema.py``): what the README's
"Configuration reference" holds, and what ``python -m controller.config_reference`` prints.
A test fails when the two disagree."""

from __future__ import annotations

from controller.config import (
    AxisConfig,
    BusConfig,
    HomingConfig,
    LoopConfig,
    ServiceConfig,
    SimulatorConfig,
)
from controller.drive.cia402_settings import Cia402Settings
from controller.schema import reference

SECTIONS = (
    ("[bus]", BusConfig, "The CAN bus: which one, and the controller's own node on it."),
    ("[loop]", LoopConfig, "The fixed-period control loop."),
    ("[service]", ServiceConfig, "motiond: its socket and who may use it."),
    (
        "[[axis]]",
        AxisConfig,
        "One table per axis: what every axis has, whatever its drive. "
        "Positions, speeds and limits are in the axis's own `unit`.",
    ),
    (
        "[axis.homing]",
        HomingConfig,
        "The drive's own homing (CiA 402 mode 6), in the axis's units.",
    ),
    (
        "[axis.cia402]",
        Cia402Settings,
        "What only a CiA 402 drive has, validated by that profile "
        "(these keys are also read directly in `[[axis]]`, as configs before profiles wrote "
        "them).",
    ),
    (
        "[simulator]",
        SimulatorConfig,
        "The embedded virtual drives (one per axis), in drive counts.",
    ),
)


def markdown() -> str:
    return reference(SECTIONS)


if __name__ == "__main__":
    print(markdown(), end="")
