"""What every simulator shell shares: its serial port (a new pty pair or a
given device), joining the bus with a liveliness token and a status, and
the common command-line options."""

from __future__ import annotations

import argparse
import logging
import os
import threading
from dataclasses import dataclass

from common.bus import Bus, add_bus_arguments, bus_config_from_args, open_session
from common.runtime import Status
from common.serialport import make_pty_pair

log = logging.getLogger("sim")


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link", help="also make a symlink to the pty at this path")
    p.add_argument("--device", help="use this serial device instead of a new pty")
    p.add_argument("--log-level", default=None)
    add_bus_arguments(p)


def open_port(args, name: str) -> tuple[int, str]:
    """The simulator's end of the line, non-blocking: a new pty (its path
    printed as '<name> pty: <path>' for the service to open) or --device."""
    if args.device:
        fd = os.open(args.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        print(f"{name} device: {args.device}", flush=True)
        return fd, args.device
    fd, path = make_pty_pair(args.link)
    os.set_blocking(fd, False)
    print(f"{name} pty: {path}", flush=True)
    return fd, path


@dataclass
class SimBus:
    bus: Bus
    status: Status

    def close(self) -> None:
        self.bus.close()
        try:
            self.bus.session.close()
        except Exception:
            pass


def join_bus(args, instance: str, stop: threading.Event) -> SimBus | None:
    """Open the session (retrying until the router is up or `stop`), declare
    the liveliness token and start the 1 Hz status. None if stopped first.
    Raises ValueError for a bad bus configuration."""
    cfg = bus_config_from_args(args)
    session = open_session(cfg, stop=stop)
    if session is None:
        return None
    bus = Bus(session, cfg, instance)
    bus.declare_alive()
    status = Status(bus, instance)
    status.state = "running"
    status.run_publisher(stop)
    return SimBus(bus, status)


def start_sim(args, name: str, stop: threading.Event) -> tuple[int, SimBus] | None:
    """Open the port and join the bus as `sim-<name>`. None when stopped before
    the router answered (the port is closed again). OSError / ValueError for a
    bad device or bus configuration."""
    fd, _path = open_port(args, name)
    try:
        sb = join_bus(args, f"sim-{name}", stop)
    except Exception:
        os.close(fd)
        raise
    if sb is None:
        os.close(fd)
        return None
    return fd, sb
