"""`tracker sim`: the simulated system on one machine, or one hardware simulator.

    tracker sim [--scenario NAME|FILE] [--duration S] [--headless]
        router + every service + the three simulators with a scenario, and a
        live one-screen summary; opens the Rerun viewer when there is a
        display, else saves a recording and says where.
    tracker sim beacon  --scenario NAME   the beacon radio on a pty (v1/v2 frames)
    tracker sim gimbal                    the gimbal controller on a pty
    tracker sim camera                    the VISCA zoom camera on a pty
    tracker sim mavlink --scenario NAME   an autopilot's MAVLink telemetry (two vehicles) on a pty
    tracker sim --source mavlink          the whole system following a MAVLink vehicle
    tracker sim adsb --scenario NAME      an ADS-B receiver (Beast + SBS on loopback TCP), several aircraft
    tracker sim --source adsb             the whole system following an aircraft by its ADS-B

Each simulator creates a pty pair and prints the path the real service
should open (or writes to a device given with --device), and publishes its
ground truth on the sim/* topics of the registry.
"""

from __future__ import annotations

import argparse
import importlib

SIMULATORS = {
    "beacon": "services.sim.beacon",
    "gimbal": "services.sim.gimbal",
    "camera": "services.sim.camera",
    "mavlink": "services.sim.mavlink",
    "adsb": "services.sim.adsb",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="simulator", metavar="[beacon|gimbal|camera|mavlink|adsb]")
    for name, mod in SIMULATORS.items():
        m = importlib.import_module(mod)
        sp = sub.add_parser(name, help=(m.__doc__ or "").strip().splitlines()[0],
                            description=m.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        m.add_arguments(sp)
        sp.set_defaults(sim_main=m.main)
    from services.sim import system
    system.add_arguments(p)


def main(args) -> int:
    if getattr(args, "sim_main", None):
        return int(args.sim_main(args) or 0)
    from services.sim import system
    return int(system.main(args) or 0)
