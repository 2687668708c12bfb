"""An autopilot's MAVLink telemetry radio: two vehicles from a scenario.

A thin real-time shell over the pure model cores, like the beacon
simulator: vehicle 1 (system id [source] system_id) flies the scenario's
trajectory with the scenario's GPS error model; vehicle 2 (system id + 1,
with [source] second_vehicle) flies the same trajectory turned 120 degrees
about the ground station, with its own GPS errors, on the same link. Each
sends, as ArduPilot or PX4 does over a telemetry radio (pymavlink encodes,
MAVLink 2):

    GLOBAL_POSITION_INT   at [source] rate_hz (5 Hz default): the fused
                          position (the GPS model's fix), time_boot_ms
    GPS_RAW_INT           2 Hz: the raw fix with time_usec in UNIX time,
                          h_acc / v_acc / vel_acc from the GPS model,
                          eph = HDOP x 100
    ATTITUDE_QUATERNION   10 Hz (vehicle 1); ATTITUDE (Euler) 10 Hz (vehicle 2)
    HEARTBEAT             1 Hz (vehicle 1 a fixed-wing ArduPilot, vehicle 2 a PX4 quadrotor)

Every message passes through the scenario's radio link model (latency,
jitter, loss, bursts, duplicates, corrupted bytes) and is paced to the
radio's baud rate ([source] baud, 57600). Ground truth of vehicle 1 (the
one to follow) is published on sim/truth.

Output: a pty pair ("mavlink pty: <path>", the path ingest opens with
source = "mavlink"), --device, or --udp HOST:PORT (datagrams to an ingest
listening with port = "udpin:HOST:PORT").
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys
import threading
import time


from common import topics as T
from common.links import parse_host_port
from common.models.mavlink_traffic import MavlinkSim
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import install_stop_handlers, setup_logging
from services.sim.shell import add_sim_arguments, join_bus, open_port, run_radio_stream

log = logging.getLogger("sim-mavlink")

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set source.rate_hz=10")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to run (default: the scenario's duration)")
    p.add_argument("--udp", metavar="HOST:PORT", help="send UDP datagrams here instead of a pty")
    add_sim_arguments(p)


def main(args) -> int:
    setup_logging("sim-mavlink", args.log_level)
    try:
        scenario = load_scenario(args.scenario, args.set)
        udp = parse_host_port(args.udp, "--udp") if args.udp else None
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    duration = args.duration if args.duration is not None else scenario.duration_s
    stop = threading.Event()
    install_stop_handlers(stop)
    fd = sock = None
    try:
        if udp is None:
            fd, _path = open_port(args, "mavlink")
        else:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            print(f"mavlink udp: {args.udp}", flush=True)
        sb = join_bus(args, "sim-mavlink", stop)
    except (OSError, ValueError) as e:
        log.error("%s", e)
        return 2
    if sb is None:
        return 0
    bus, status = sb.bus, sb.status
    sim = MavlinkSim(scenario, time.time_ns(), None if udp is None else 10_000_000)
    log.info("scenario %s: %d vehicle(s), GLOBAL_POSITION_INT at %g Hz, %.0f s", scenario.name,
             len(sim.vehicles), sim.rate_hz, duration)

    def write(b: bytes) -> None:
        if sock is not None:
            sock.sendto(b, udp)
        else:
            os.write(fd, b)

    def read_gcs() -> None:
        if fd is not None:
            try:
                os.read(fd, 4096)     # a GCS heartbeat from ingest: read and ignore
            except OSError:
                pass
    try:
        run_radio_stream(sim, write, stop=stop, duration_s=duration,
                         pub_truth=bus.publisher(T.SIM_TRUTH), truth_rate_hz=scenario.truth_rate_hz,
                         status=status, generated_key="messages_generated",
                         generated=lambda: sim.sent, after_write=read_gcs)
    finally:
        stop.set()
        sb.close()
        if fd is not None:
            os.close(fd)
        if sock is not None:
            sock.close()
    log.info("done: %d messages generated", sim.sent)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
