"""A 1090 MHz ADS-B receiver (dump1090 / readsb) on loopback TCP: several aircraft.

A thin real-time shell over the pure models: aircraft 1 (the one to follow,
ICAO 4ca001, flight TRK001) flies the scenario's trajectory with the
scenario's GPS error model; [source] other_aircraft more fly the same
trajectory turned about the ground station, farther out and higher, with
their own GPS errors. Each "transmits" extended squitters (encoded here,
common/codec/adsb.py; CRC = the Mode S parity):

    airborne position   TC 11, barometric altitude, CPR even/odd alternating,
                        at [source] rate_hz (1 Hz default)
    airborne velocity   TC 19 subtype 1: ground speed, GNSS vertical rate and
                        the GNSS - baro difference, at rate_hz (half a period later)
    identification      TC 4: the flight number, every 5 s
    operational status  TC 31: NACp 9 (EPU < 30 m), every 2.5 s

Barometric altitude is the ISA pressure altitude of the true MSL height at
QNH 1013.25 hPa (25 ft steps). Every squitter passes through the
scenario's [link] model (its loss is the receiver's missed squitters, its
corruption a bad parity). The receiver serves the same traffic as Beast
binary (12 MHz timestamps from this process's start) and as SBS/BaseStation
text (positions decoded, as dump1090 does) on two loopback TCP ports, to
every client connected. Truth of aircraft 1 is published on sim/truth.

Prints "adsb beast: tcp:127.0.0.1:P" and "adsb sbs: tcp:127.0.0.1:Q"; with
--link FILE writes both lines to FILE (what `tracker sim` reads).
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
from common.models.adsb_traffic import FOLLOWED_ICAO, AdsbSim
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import install_stop_handlers, setup_logging
from services.sim.shell import join_bus

log = logging.getLogger("sim-adsb")

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set source.other_aircraft=5")
    p.add_argument("--duration", type=float, default=None, help="seconds to run")
    p.add_argument("--beast", default="127.0.0.1:0", metavar="HOST:PORT",
                   help="Beast server address (default a free loopback port)")
    p.add_argument("--sbs", default="127.0.0.1:0", metavar="HOST:PORT",
                   help="SBS server address (default a free loopback port)")
    p.add_argument("--link", help="write the two endpoints to this file")
    p.add_argument("--log-level", default=None)
    from common.bus import add_bus_arguments
    add_bus_arguments(p)


class _Server:
    """A loopback TCP server that sends the same bytes to every client."""

    def __init__(self, addr: tuple[str, int], name: str):
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(addr)
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.clients: list[socket.socket] = []
        self.endpoint = "tcp:%s:%d" % self.sock.getsockname()

    def accept(self) -> None:
        while True:
            try:
                c, peer = self.sock.accept()
            except (BlockingIOError, OSError):
                return
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients.append(c)
            log.info("%s client %s:%d connected", self.name, *peer[:2])

    def send(self, data: bytes) -> None:
        for c in list(self.clients):
            try:
                c.sendall(data)
            except (BlockingIOError, OSError):    # a slow or gone client is dropped
                self.clients.remove(c)
                c.close()

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.sock.close()


def sim_ingest_estimator_tables(scenario, link_text: str, fmt: str = "beast") -> str:
    """The [ingest] and [estimator] tables `tracker sim --source adsb` writes."""
    from common.estimation.adsb_tuning import ADSB_ESTIMATOR, estimator_filter_toml
    ends = dict(line.split(": ", 1) for line in link_text.splitlines() if ": " in line)
    port = ends.get(f"adsb {fmt}", "")
    return (f'[ingest]\nsource = "adsb"\nport = "{port}"\n[ingest.adsb]\nformat = "{fmt}"\n\n'
            f'[estimator]\ntarget_source = "adsb"\ntarget_id = "{FOLLOWED_ICAO}"\n'
            + estimator_filter_toml(ADSB_ESTIMATOR) + "\n")


def main(args) -> int:
    setup_logging("sim-adsb", args.log_level)
    try:
        scenario = load_scenario(args.scenario, args.set)
        if not any(s.startswith("source.rate_hz") for s in args.set) and scenario.source.kind != "adsb":
            from dataclasses import replace
            scenario = replace(scenario, source=replace(scenario.source, kind="adsb", rate_hz=1.0))
        addrs = (parse_host_port(args.beast, "--beast", True), parse_host_port(args.sbs, "--sbs", True))
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    duration = args.duration if args.duration is not None else scenario.duration_s
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        beast, sbs = _Server(addrs[0], "beast"), _Server(addrs[1], "sbs")
    except OSError as e:
        log.error("cannot listen: %s", e)
        return 2
    text = f"adsb beast: {beast.endpoint}\nadsb sbs: {sbs.endpoint}\n"
    print(text, end="", flush=True)
    if args.link:           # the servers listen from now on (clients wait until traffic starts)
        with open(args.link + ".tmp", "w") as f:
            f.write(text)
        os.replace(args.link + ".tmp", args.link)
    try:
        sb = join_bus(args, "sim-adsb", stop)
    except ValueError as e:
        log.error("%s", e)
        beast.close()
        sbs.close()
        return 2
    if sb is None:
        beast.close()
        sbs.close()
        return 0
    pub_truth = sb.bus.publisher(T.SIM_TRUTH)
    sim = AdsbSim(scenario, time.time_ns())
    # simulated time 0 is now, on both clocks (building the model takes a while under load)
    sim.t0_unix_ns, t0 = time.time_ns(), time.monotonic()
    log.info("scenario %s: %d aircraft, positions at %g Hz, %.0f s", scenario.name, len(sim.aircraft),
             sim.rate_hz, duration)
    truth_dt = 1.0 / scenario.truth_rate_hz
    t_truth = 0.0
    try:
        while not stop.is_set():
            t = time.monotonic() - t0
            if t >= duration:
                break
            beast.accept()
            sbs.accept()
            sim.advance(t)
            for _, b, line in sim.due(t):
                beast.send(b)
                if line:
                    sbs.send(line)
            while t_truth <= t:
                pub_truth.put(sim.truth(t_truth))
                t_truth += truth_dt
            wait = min(sim.next_event_s(), t_truth) - (time.monotonic() - t0)
            if wait > 0:
                stop.wait(min(wait, 0.05))
            sb.status.counters.update(squitters=sim.sent, beast_clients=len(beast.clients),
                                      sbs_clients=len(sbs.clients))
    finally:
        stop.set()
        sb.close()
        beast.close()
        sbs.close()
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
