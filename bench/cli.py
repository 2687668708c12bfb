"""`tracker bench <name>`: benchmarks. They print figures (and write plots),
never pass or fail on timing. Each also runs as `python -m bench.<module>`.

    codec      beacon decoder throughput (bulk and into messages)
    sources    decode rate of every telemetry source (beacon, MAVLink, ADS-B) side by side
    latency    one-way latency through real processes (--mode ingest|chain|sources)
    ekf        estimator predict+update cost vs filterpy
    logfile    MRSLOG03 writer/reader throughput
    replay     a one-hour log through the estimator and pointing cores
    viz        the viz service's CPU at full message rates
    system     CPU of every process of a running system
    flightlog  a simulated system for a while (optionally beside a spinning process): CPU per
               service, logger/viewer messages a second, the flight log's sequence gaps
    bus        CPU per message sent and received (the floor under every service)
    subscribers  the control loop with 20 remote subscribers and a stalled one
    align      alignment solve accuracy, sun position, survey coverage
    tracking   pointing accuracy against truth on the scenario suite
    optical    the optical detector and lock on rendered sequences, OpenCV trackers beside it
    fuzz       the byte parsers under mutated input: crashes, hangs, wrong acceptances
    video      camera video: render/encode/decode cost, capture path vs decode floor, sim stream
    hotpath    the chain's per-sample work in each service, in-process (CPU us per hop)
"""

from __future__ import annotations

import argparse
import importlib

BENCHES = {
    "codec": "bench.bench_codec",
    "sources": "bench.bench_sources",
    "latency": "bench.bench_latency",
    "ekf": "bench.bench_ekf",
    "logfile": "bench.bench_logfile",
    "replay": "bench.bench_replay",
    "viz": "bench.bench_viz",
    "system": "bench.bench_system_cpu",
    "flightlog": "bench.bench_flightlog",
    "bus": "bench.bench_bus_cost",
    "subscribers": "bench.bench_subscribers",
    "align": "bench.bench_align",
    "tracking": "bench.tracking.cli",
    "optical": "bench.bench_optical",
    "fuzz": "bench.fuzz.cli",
    "video": "bench.bench_video",
    "hotpath": "bench.bench_hotpath",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", metavar="<benchmark>")
    for name, mod in BENCHES.items():
        try:
            m = importlib.import_module(mod)
        except Exception:
            continue
        if not hasattr(m, "main"):
            continue
        own_parser = not hasattr(m, "add_arguments")
        # a benchmark with its own argv parser gets every argument, options and --help
        # included: no prefix characters here, or argparse would take a leading option
        # (`tracker bench replay --hours 2`) as unknown instead of handing it on
        sp = sub.add_parser(name, help=(m.__doc__ or name).strip().splitlines()[0],
                            description=m.__doc__, add_help=not own_parser,
                            prefix_chars="\0" if own_parser else "-",
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        if hasattr(m, "add_arguments"):
            m.add_arguments(sp)
            sp.set_defaults(bench_main=m.main)
        else:  # a benchmark with its own argv parser: hand it the rest
            sp.add_argument("rest", nargs=argparse.REMAINDER)
            sp.set_defaults(bench_main=lambda a, m=m: m.main(a.rest))


def main(args) -> int:
    if not getattr(args, "bench_main", None):
        print(__doc__)
        return 2
    return int(args.bench_main(args) or 0)
