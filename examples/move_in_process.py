"""Run moves in this process: the control loop in a thread, on the embedded simulator (or
a real bus, by the config alone). The same requests and replies as motiond's.

    python examples/move_in_process.py [config.toml]
"""

import sys

from controller import config
from controller.direct import DirectClient

cfg = config.load(sys.argv[1] if len(sys.argv) > 1 else None)
axis = cfg.axes[0].name
with DirectClient(cfg) as motion:  # brings the drives up; on the way out, switches them off
    motion.call("enable")  # holds where the motor stands: enabling never moves it
    for target in (25.0, -10.0):
        done = motion.wait(motion.call("move", axis=axis, target=target))
        report = done["report"]
        print(
            f"{axis}: {done['outcome']}, drive at {report['actual_position']:.4f} "
            f"(reached: {report['reached']}), max following error "
            f"{report['max_following_error']:.4f}"
        )
    status = motion.call("status")
    print("state:", status["axes"][0]["state"])
