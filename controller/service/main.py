"""`motiond` (also `motion serve`): own the bus and the loop, serve the socket API, talk to systemd.

Start-up: take the bus lock, open the bus, bring the drives up (NMT, SDO, enable, holding
where they stand), listen on the socket, then READY=1. The watchdog is fed from the control
loop, and only while the event loop that serves clients is alive too. SIGTERM or SIGINT:
moving axes stop under control, drives are disabled, exit 0.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
import time
from collections.abc import Sequence

from controller import config as config_mod
from controller.axis import AxisState
from controller.config import Config, ConfigError
from controller.errors import CommunicationError, MotionError
from controller.service.server import Server
from controller.service.systemd import Notifier
from controller.session import Session

log = logging.getLogger("motiond")

START_TIMEOUT_S = 15.0
STOP_TIMEOUT_S = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socket", help="socket path (default: service.socket of the config)")
    parser.add_argument("--log-level", default="INFO",
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])  # fmt: skip


def status_line(session: Session, server: Server | None = None) -> str:
    """One line a person can read in `systemctl status motiond`."""
    parts = []
    for a in session.runtime.axes.values():
        pos = "?" if a.position is None else f"{a.position:.4f}"
        what = a.faults[-1].message if a.state == AxisState.FAULT and a.faults else a.state.value
        parts.append(f"{a.name}: {what} at {pos} {a.cfg.unit}")
    stats = session.loop.stats
    loop = (f"loop {session.cfg.loop.period_ms:g} ms, {stats.cycles} cycles, "
            f"{stats.missed} missed, lateness p99 {stats.lateness_us()['p99']} us")  # fmt: skip
    clients = f"; {server.clients} clients" if server is not None else ""
    return "; ".join(parts) + f"; {loop}{clients}"


def run(cfg: Config, socket_path: str, notifier: Notifier | None = None) -> int:
    notifier = notifier or Notifier()
    with Session(cfg, owner="motiond") as session:
        server_box: list[Server] = []

        def on_cycle(now_ns: int) -> None:
            # Feed the watchdog only while the client side is alive as well: a wedged event
            # loop must get the service restarted just like a stalled control loop.
            if server_box and now_ns - server_box[0].alive_ns > 2_000_000_000:
                return
            notifier.watchdog(now_ns)

        session.runtime.on_cycle = on_cycle
        notifier.status("starting: bringing up the drives")
        session.start()
        if not session.wait(session.ready, START_TIMEOUT_S):
            raise CommunicationError(f"the drives did not come up within {START_TIMEOUT_S:g} s")
        axes = list(session.runtime.axes.values())
        if all(a.faults and a.faults[-1].communication for a in axes):
            raise CommunicationError("no drive answers: " + "; ".join(
                f"{a.name}: {a.faults[-1].message}" for a in axes))  # fmt: skip
        return asyncio.run(_serve(session, socket_path, notifier, server_box))


async def _serve(session: Session, socket_path: str, notifier: Notifier,
                 server_box: list[Server]) -> int:  # fmt: skip
    server = Server(session, socket_path, notifier)
    server_box.append(server)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, server.stop)
    await server.start()
    notifier.ready(status_line(session, server))
    log.info("ready: %s", status_line(session, server))
    try:
        await server.serve_until_stopped(lambda: notifier.status(status_line(session, server)))
    finally:
        notifier.stopping("stopping: bringing the axes to a controlled stop")
        await server.close()
        await _stop_axes(session)
        log.info("stopped: %s", status_line(session))
    return 0


async def _stop_axes(session: Session) -> None:
    """Jerk-limited stop of whatever moves, then disable every drive (so none faults when
    the SYNCs stop)."""
    axes = list(session.runtime.axes.values())
    for axis in axes:
        if axis.moving and axis.state != AxisState.FAULT:
            axis.stop()
    end = time.monotonic() + STOP_TIMEOUT_S
    while any(a.moving for a in axes) and time.monotonic() < end and session.error is None:
        await asyncio.sleep(0.01)
    for axis in axes:
        axis.disable()
    end = time.monotonic() + 1.0
    while (
        time.monotonic() < end
        and session.error is None
        and any(a.view.state.value == "OPERATION_ENABLED" for a in axes)
    ):
        await asyncio.sleep(0.01)


def main(argv: Sequence[str] | None = None, config_path: str | None = None) -> int:
    parser = argparse.ArgumentParser(prog="motiond", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="config file (search order as for `motion`)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(args.config or config_path, args.socket, args.log_level)


def serve(config_path: str | None, socket_path: str | None, log_level: str = "INFO") -> int:
    logging.basicConfig(level=log_level, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    try:
        cfg = config_mod.load(config_path)
        return run(cfg, socket_path or cfg.service.socket)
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
