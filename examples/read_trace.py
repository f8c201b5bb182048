"""Record a move's frames with python-can's logger, then read the trace back into numpy
arrays and check it against the configured limits.

    python examples/read_trace.py [config.toml]
"""

import sys
import tempfile
from pathlib import Path

import can

from controller import config
from controller.direct import DirectClient
from controller.trace.analysis import analyse

cfg = config.load(sys.argv[1] if len(sys.argv) > 1 else None)
path = Path(tempfile.mkdtemp()) / "move.blf"
with can.Logger(str(path)) as logger, DirectClient(cfg, trace=logger) as motion:
    motion.call("enable")
    motion.wait(motion.call("move", target=30.0, relative=True))

report = analyse(path, cfg)
axis = report.bus.axes[cfg.axes[0].name]
print(
    f"{len(report.table)} frames; {axis.setpoint_counts.size} setpoints, "
    f"{axis.actual_counts.size} feedback samples (numpy arrays, drive counts)"
)
print("within every limit:", report.summary["ok"])
stream = report.summary["axes"][0]["setpoint_stream"]
print(f"setpoint velocity max {stream['velocity']['max']:.3f} (vmax {stream['velocity']['limit']})")
