"""`tracker`: the one command-line entry point.

    tracker run <service> [options]   run one service process (ingest, estimator, pointing,
                                      gimbal, zoom, logger, viz, optical)
    tracker router                    host this machine's Zenoh router
    tracker sim [beacon|gimbal|camera] the simulated system, or one hardware simulator
    tracker up <host profile>         supervise this host's router and services
    tracker status                    every live service on the network and its health
    tracker echo <topic>              print live messages of a topic, decoded
    tracker param get|set <instance>.<name> [value]   live parameters
    tracker targets                   every target the ingest services hear (beacon, MAVLink, ADS-B)
    tracker log info|replay|export    flight logs (MRSLOG03)
    tracker align ...                 field set-up: survey, sightings, alignment solve
    tracker point ...                 manual pointing
    tracker bench ...                 benchmarks (print figures)

Every subcommand has --help.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common.bus import add_bus_arguments

# service name -> module with SPEC (a common.runtime.ServiceSpec)
SERVICES = {
    "ingest": "services.ingest.service",
    "estimator": "services.estimator.service",
    "pointing": "services.pointing.service",
    "gimbal": "services.gimbal.service",
    "zoom": "services.zoom.service",
    "logger": "services.logger.service",
    "viz": "services.viz.service",
    "optical": "services.optical.service",
}

# subcommand -> (module, help); modules provide add_arguments(p) and main(args)
EXTRA_COMMANDS = {
    "sim": ("services.sim.cli", "the simulated system, or one hardware simulator on a pty"),
    "up": ("services.supervisor.service", "supervise this host's router and services from a profile"),
    "log": ("services.logtools.cli", "flight logs: info, replay, export"),
    "targets": ("services.targets", "every target the ingest services hear, with distance and bearing"),
    "align": ("services.align.cli", "field set-up: survey the site, sightings, alignment solve"),
    "point": ("services.manual.cli", "manual pointing: --az/--el, jog, release"),
    "bench": ("bench.cli", "benchmarks (print figures, never pass/fail)"),
}


def _service_spec(name: str):
    mod = SERVICES.get(name)
    if mod is None:
        raise SystemExit(f"unknown service {name!r}; services: {', '.join(SERVICES)}")
    try:
        return importlib.import_module(mod).SPEC
    except ModuleNotFoundError as e:
        raise SystemExit(f"service {name!r} is not available in this build ({e})") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tracker", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", metavar="<command>")

    r = sub.add_parser("run", help="run one service process",
                       description="Run one service. `tracker run <service> --help` lists its options.")
    r.add_argument("service", help=", ".join(SERVICES))
    r.add_argument("rest", nargs=argparse.REMAINDER, help="the service's options")

    from services import router
    rp = sub.add_parser("router", help="host this machine's Zenoh router", description=router.__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    router.add_arguments(rp)
    rp.set_defaults(func=router.main)

    from services import operator as op
    sp = sub.add_parser("status", help="list live services with their health",
                        description="Every live service at the site (liveliness) with its latest "
                                    "status: state, rates, errors, the clock offset seen, problems.")
    add_bus_arguments(sp)
    sp.add_argument("--wait", type=float, default=1.5, help="seconds to collect status (default 1.5)")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=op.cmd_status)

    ep = sub.add_parser("echo", help="print live messages of a topic, decoded",
                        description="Subscribe to a registry topic (e.g. track/state, radio/fix, "
                                    "status) and print each message decoded.")
    ep.add_argument("key", help="topic name from the registry, e.g. track/state")
    add_bus_arguments(ep)
    ep.add_argument("-n", "--count", type=int, default=0, help="stop after N messages")
    ep.add_argument("--timeout", type=float, default=0.0, help="give up after S seconds")
    ep.add_argument("--json", action="store_true", help="one JSON object per line")
    ep.set_defaults(func=op.cmd_echo)

    pp = sub.add_parser("param", help="get or set live parameters of a service",
                        description="tracker param get pointing           (all parameters)\n"
                                    "tracker param get pointing.latency_s\n"
                                    "tracker param set pointing.latency_s 0.5\n"
                                    "The owning service validates (out-of-range values are refused "
                                    "with the allowed range), applies at once, publishes, logs and "
                                    "keeps the value across restarts. <instance> may be "
                                    "<host>/<instance>.",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    pp.add_argument("op", choices=("get", "set"))
    pp.add_argument("name", help="<instance>[.<parameter>]")
    pp.add_argument("value", nargs="?")
    add_bus_arguments(pp)
    pp.set_defaults(func=op.cmd_param)

    for name, (mod, help_) in EXTRA_COMMANDS.items():
        try:
            m = importlib.import_module(mod)
            m.add_arguments(argparse.ArgumentParser())  # dry run: a broken module fails here
            xp = sub.add_parser(name, help=help_, description=m.__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
            m.add_arguments(xp)
            xp.set_defaults(func=m.main)
        except Exception as e:  # one broken command must not take the others down
            xp = sub.add_parser(name, help=f"{help_} (unavailable)", add_help=False)
            xp.set_defaults(unavailable=f"tracker {name} is unavailable in this build: "
                                        f"{type(e).__name__}: {e}")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "run":
        if len(argv) < 2 or argv[1].startswith("-"):
            print(f"usage: tracker run <service> [options]; services: {', '.join(SERVICES)}")
            return 2
        from common.runtime import run_service
        return run_service(_service_spec(argv[1]), argv[2:])
    p = build_parser()
    args, unknown = p.parse_known_args(argv)
    if getattr(args, "unavailable", None):
        print(args.unavailable, file=sys.stderr)
        return 1
    if unknown:
        p.error(f"unrecognized arguments: {' '.join(unknown)}")
    if not getattr(args, "func", None):
        p.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
