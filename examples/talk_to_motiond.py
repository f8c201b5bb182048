"""Talk to a running motiond over its socket: a move, waited for, then status events (typed).

motiond &                        # in the directory of its config.toml
python examples/talk_to_motiond.py [config.toml]
"""

import sys

from controller import config
from controller.errors import MotionError
from controller.service.client import Client

cfg = config.load(sys.argv[1] if len(sys.argv) > 1 else None)
client = Client.if_running(cfg.service.socket)
if client is None:
    sys.exit(f"no motiond on {cfg.service.socket}: start it first")
with client:
    client.call("enable")  # every request by name: call(op, **fields), dicts back
    done = client.move(12.5)  # or typed: move, jog, stop, status wait and say what became of it
    print(f"move {done.seq}: {done.outcome}, planned {done.report.planned_duration_s:.3f} s")
    print("outcome:", done.outcome, "at", done.report.actual_position, "reached:", done.ok)
    try:
        client.move(1e9)  # outside the soft limits: refused, nothing moves
    except MotionError as err:
        print(f"refused (exit code {err.exit_code}): {err}")
    for n, status in enumerate(client.status_events(interval_s=0.05)):
        x = status.axes[0]
        print("position", x.position, x.axis_state)
        if n == 2:
            break
