"""`motiond` (also `motion serve`): own the bus and the loop, serve the socket API, talk to systemd.

Two processes: the control loop (bus lock, bus, drives, loop: worker.py) and this one, which
serves the clients and speaks to systemd. Start-up: the loop process brings the drives up
(identified, position read; enabled only when asked, or with service.enable_at_start), then
the socket listens, then READY=1. The watchdog is fed by the loop's progress. SIGTERM or
SIGINT: moving axes stop under control, drives are disabled, exit 0. If the loop process
dies, the service exits non-zero (systemd restarts it) and the drives' own watchdogs stop
the axes.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from controller import config as config_mod
from controller.command import Snapshot
from controller.config import Config, ConfigError
from controller.errors import CommunicationError, MotionError
from controller.service.link import LoopLink
from controller.service.server import Server, claim_socket_path
from controller.service.systemd import Notifier

log = logging.getLogger("motiond")

START_TIMEOUT_S = 20.0  # the loop process's own start-up timeout comes first


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socket", help="socket path (default: service.socket of the config)")
    parser.add_argument(
        "--trace",
        metavar="FILE",
        help="record every frame on the bus via can.Logger (.asc, .blf, .log, ...)",
    )
    parser.add_argument("--log-level", default="INFO",
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])  # fmt: skip


def status_line(status: dict, clients: int | None = None) -> str:
    """One line a person can read in `systemctl status motiond`."""
    parts = []
    for a in status["axes"]:
        pos = "?" if a["position"] is None else f"{a['position']:.4f}"
        faults = a["faults"]
        what = faults[-1]["message"] if a["axis_state"] == "FAULT" and faults else a["axis_state"]
        parts.append(f"{a['name']}: {what} at {pos} {a['unit']}")
    loop = status["loop"]
    text = (
        f"loop {loop['period_ms']:g} ms, {loop['cycles']} cycles, "
        f"{loop['missed_deadlines']} missed, lateness p99 {loop['lateness_us']['p99']} us"
    )
    clients_text = "" if clients is None else f"; {clients} clients"
    return "; ".join(parts) + f"; {text}{clients_text}"  # fmt: skip


def run(cfg: Config, socket_path: str, notifier: Notifier | None = None,
        log_level: str = "INFO", trace_path: str | None = None) -> int:  # fmt: skip
    notifier = notifier or Notifier()
    notifier.status("starting: bringing up the drives")
    return asyncio.run(_serve(cfg, socket_path, notifier, log_level, trace_path))


async def _serve(cfg: Config, socket_path: str, notifier: Notifier, log_level: str,
                 trace_path: str | None) -> int:  # fmt: skip
    claim_socket_path(Path(socket_path))  # before the drives are touched
    link = LoopLink(cfg, log_level, trace_path)
    last_cycles = [-1]

    def on_snapshot(snapshot: Snapshot) -> None:
        # The watchdog is fed by the control loop's progress: a snapshot whose cycle count
        # moved on. A stalled loop, a stuck loop process or a wedged event loop here all
        # stop the pings, and systemd restarts the service.
        if snapshot.cycles != last_cycles[0]:
            last_cycles[0] = snapshot.cycles
            notifier.watchdog(time.monotonic_ns())

    link.on_snapshot = on_snapshot
    link.attach()
    server = Server(cfg, link, socket_path)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, server.stop)
    try:
        await link.wait_ready(START_TIMEOUT_S)
        await link.next_snapshot()
        axes = link.snapshot.axes if link.snapshot else {}
        if axes and all(a.fault and a.fault["communication"] for a in axes.values()):
            raise CommunicationError("no drive answers: " + "; ".join(
                f"{n}: {a.fault['message']}" for n, a in axes.items() if a.fault))  # fmt: skip
        await server.start()
        status = link.snapshot.status if link.snapshot else None
        notifier.ready(status_line(status, 0) if status else "ready")
        log.info("ready on %s", socket_path)
        await server.serve_until_stopped(
            lambda: notifier.status(status_line(link.snapshot.status, server.clients))
            if link.snapshot else None
        )  # fmt: skip
    finally:
        notifier.stopping("stopping: bringing the axes to a controlled stop")
        await server.close()
        result = await link.shutdown()
        if result is not None:
            log.info("stopped: %s", ", ".join(f"{n} {a['state']} at {a['position']:.4f}"
                                              for n, a in result["axes"].items()))  # fmt: skip
    if result is not None and result.get("unconfirmed"):
        log.error("%s", result["unconfirmed"])
        return CommunicationError.exit_code
    return 0


def main(argv: Sequence[str] | None = None, config_path: str | None = None) -> int:
    parser = argparse.ArgumentParser(prog="motiond", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="config file (search order as for `motion`)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(args.config or config_path, args.socket, args.log_level, args.trace)


def serve(config_path: str | None, socket_path: str | None, log_level: str = "INFO",
          trace_path: str | None = None) -> int:  # fmt: skip
    logging.basicConfig(level=log_level, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    try:
        cfg = config_mod.load(config_path)
        return run(
            cfg, socket_path or cfg.service.socket, log_level=log_level, trace_path=trace_path
        )
    except ConfigError as err:
        log.error("%s", err)
        return 2
    except MotionError as err:
        log.error("%s", err)
        return err.exit_code
    except Exception:
        log.exception("motiond failed")
        return 1


if __name__ == "__main__":
    sys.exit(main())
