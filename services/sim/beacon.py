"""The beacon radio on a serial port: v1/v2 telemetry frames from a scenario.

A thin real-time shell over the pure model cores (common/models/): the
scenario's trajectory, GPS error model and radio link model, all stepped
with scenario time = seconds since this process started. Frames follow the
scenario's [frames] (our firmware: one per 100 ms, or attitude frames at
~112 Hz with the first after each new fix fresh; the original firmware: its
two streams sharing one frame-id counter, attitude frames at ~112 Hz and
fresh frames every 100 ms, truncated as it truncates, HDOP from hAcc); v2
frames carry GPS time (iTOW from this host's clock).
The radio link model adds latency, jitter, random and burst loss,
duplicates, late frames and corrupted bytes; writes are paced to the baud
rate (a pty does not pace itself). Ground truth is published on sim/truth
at the scenario's truth rate (>= 100 Hz), with the GPS bias so benchmarks
can report the GPS floor.

Output: a pty pair; prints "beacon pty: <path>" (the path ingest opens), or
writes to --device. If nothing reads the pty the bytes are dropped, as a
radio with nobody listening would.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time


from common import topics as T
from common.models.beacon_frames import BeaconSim
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import install_stop_handlers, setup_logging
from services.sim.shell import add_sim_arguments, run_radio_stream, start_sim

log = logging.getLogger("sim-beacon")

BAUD_DEFAULT = 230400


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set frames.version=1")
    p.add_argument("--baud", type=int, default=BAUD_DEFAULT, help="pacing baud rate (default 230400)")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to run (default: the scenario's duration)")
    add_sim_arguments(p)


def main(args) -> int:
    setup_logging("sim-beacon", args.log_level)
    try:
        scenario = load_scenario(args.scenario, args.set)
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    duration = args.duration if args.duration is not None else scenario.duration_s
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        started = start_sim(args, "beacon", stop)
    except (OSError, ValueError) as e:
        log.error("%s", e)
        return 2
    if started is None:
        return 0
    fd, sb = started
    bus, status = sb.bus, sb.status
    sim = BeaconSim(scenario, time.time_ns(), args.baud)
    log.info("scenario %s: %s frames v%d %s, %.0f s", scenario.name, scenario.frames.pattern,
             scenario.frames.version, scenario.trajectory.kind, duration)
    try:
        run_radio_stream(sim, lambda b: os.write(fd, b), stop=stop, duration_s=duration,
                         pub_truth=bus.publisher(T.SIM_TRUTH), truth_rate_hz=scenario.truth_rate_hz,
                         status=status, generated_key="frames_generated",
                         generated=lambda: sim.frames_sent)
    finally:
        stop.set()
        sb.close()
        os.close(fd)
    log.info("done: %d frames generated", sim.frames_sent)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
