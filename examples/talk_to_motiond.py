"""Talk to a running motiond over its socket: a move, waited for, then status events.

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
    client.call("enable")
    given = client.call("move", target=12.5)  # the first axis; "axis": "y" names another
    print(f"move {given['seq']} planned {given['planned_duration_s']:.3f} s")
    done = client.call("wait", seq=given["seq"], timeout_s=30.0)
    print("outcome:", done["outcome"], "at", done["report"]["actual_position"])
    try:
        client.call("move", target=1e9)  # outside the soft limits: refused, nothing moves
    except MotionError as err:
        print(f"refused (exit code {err.exit_code}): {err}")
    for n, status in enumerate(client.events(interval_s=0.05)):
        print("position", status["axes"][0]["position"])
        if n == 2:
            break
