"""What every simulator shell shares: its serial port (a new pty pair or a
given device), joining the bus with a liveliness token and a status, and
the common command-line options."""

from __future__ import annotations

import argparse
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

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


WRITE_LATE_S = 0.1    # a radio chunk written this long after it was due counts as late
STALL_LOG_S = 0.5     # a lag this long is logged (at most once per 10 s)


def run_radio_stream(sim, write: Callable[[bytes], None], *, stop: threading.Event,
                     duration_s: float, pub_truth, truth_rate_hz: float, status,
                     generated_key: str, generated: Callable[[], int],
                     after_write: Callable[[], None] | None = None) -> int:
    """The real-time loop of a simulator that streams a radio's bytes (the
    beacon, the MAVLink vehicles): advance the model to the wall clock, write
    every chunk that is due (a write that fails — nobody reading a full pty,
    UDP refused — is dropped and counted: the radio talks to the air),
    publish sim/truth at its rate, sleep until the next event, report the
    counters (`generated_key`, bytes_dropped_no_reader, link_*, and how late
    this process wrote: writes_late, chunks written more than WRITE_LATE_S
    after they were due, and write_late_max_ms: a simulator starved of CPU
    stops the radio, which the receiving side must not be blamed for; a lag
    over STALL_LOG_S is also logged). `sim` has advance(t), due(t) ->
    [(t, bytes)], next_event_s(), truth(t) and link.stats. Returns the bytes
    dropped. Simulated time 0 is the instant this loop starts, on both
    clocks: `sim.t0_unix_ns` (the stamps of its frames and of sim/truth) is
    set here, since a model built under load may have been given its epoch
    long before (0.5 s was seen), and its truth would then be stamped that
    much behind the wall clock the gimbal simulator and the services keep."""
    sim.t0_unix_ns = time.time_ns()
    t0_mono = time.monotonic()
    truth_dt = 1.0 / truth_rate_hz
    t_truth = 0.0
    dropped = 0
    late, late_max_s, t_logged = 0, 0.0, -math.inf
    pending: list[tuple[float, bytes]] = []
    while not stop.is_set():
        t = time.monotonic() - t0_mono
        if t >= duration_s:
            break
        sim.advance(t)
        pending += sim.due(t)
        while pending and pending[0][0] <= t + 0.0005:
            t_due, b = pending.pop(0)
            lag = time.monotonic() - t0_mono - t_due
            if lag > WRITE_LATE_S:
                late += 1
                if lag > STALL_LOG_S and t - t_logged > 10.0:
                    log.warning("radio stream %.2f s behind real time: this process was not scheduled "
                                "(the machine is overloaded?)", lag)
                    t_logged = t
            late_max_s = max(late_max_s, lag)
            try:
                write(b)
            except OSError as e:
                if not isinstance(e, BlockingIOError):
                    log.debug("write failed: %s", e)
                dropped += len(b)
        if after_write is not None:
            after_write()
        while t_truth <= t:
            pub_truth.put(sim.truth(t_truth))
            t_truth += truth_dt
        nxt = min(sim.next_event_s(), t_truth, pending[0][0] if pending else math.inf)
        wait = nxt - (time.monotonic() - t0_mono)
        if wait > 0:
            stop.wait(min(wait, 0.05))
        st = sim.link.stats
        status.counters.update({generated_key: generated(), "bytes_dropped_no_reader": dropped,
                                "writes_late": late, "write_late_max_ms": round(late_max_s * 1e3)},
                               **{f"link_{k}": int(v) for k, v in vars(st).items()
                                  if isinstance(v, (int, np.integer))})
    return dropped
