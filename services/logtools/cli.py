"""`tracker log`: MRSLOG03 flight logs (format: docs/wire/mrslog03.md; docs/logging.md).

    tracker log info FILE|DIR...             duration, topics, counts, rates, sequence
                                             gaps per publisher, damage skipped
    tracker log replay FILE|DIR... [--speed N | --fast] [--mode topics|raw]
                       [--serial PATH] [--site S] [--force] [--retime]
                                             republish onto the bus (a separate replay
                                             site by default; refuses a site with a live
                                             gimbal unless --force)
    tracker log export FILE|DIR... (--csv DIR | --mcap FILE | --rrd FILE) [--topics a,b]

Several files (or a directory) are read in order as one log: a rotated
session. A torn tail (power cut mid-record) and corrupt records are
skipped with a warning; every intact record before and after is read.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from common import topics as T
from common.bus import add_bus_arguments
from common.logfile import LogFormatError
from services.logtools import export as export_mod
from services.logtools import replay as replay_mod


def _topic_list(s: str) -> list[str]:
    names = [x.strip() for x in s.split(",") if x.strip()]
    bad = [n for n in names if n not in T.BY_NAME]
    if bad:
        raise argparse.ArgumentTypeError(
            f"not registry topics: {', '.join(bad)}; known: {', '.join(T.BY_NAME)}")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_cmd", metavar="info|replay|export")

    i = sub.add_parser("info", help="summary of one log (or a rotated set)",
                       description="Duration, topics with counts, rates, bytes, publishers and "
                                   "sequence gaps (decoded from each payload's seq), and the "
                                   "damage the reader skipped.")
    i.add_argument("files", nargs="+", metavar="FILE|DIR")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.set_defaults(log_func=cmd_info)

    r = sub.add_parser("replay", help="republish a log onto the bus",
                       description=replay_mod.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("files", nargs="+", metavar="FILE|DIR")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, help="N times the logged pace (default 1)")
    g.add_argument("--fast", action="store_true", help="as fast as possible")
    r.add_argument("--mode", choices=("topics", "raw"), default="topics",
                   help="topics: the logged messages; raw: the radio frames through the ingest path")
    r.add_argument("--topics", type=_topic_list, default=None,
                   help="topics mode: only these registry topics (comma-separated; default every "
                        "logged topic except svc/...)")
    r.add_argument("--serial", metavar="PATH", help="raw mode: write the frames into this serial port")
    r.add_argument("--baud", type=int, default=230400, help="--serial baud rate (default 230400)")
    r.add_argument("--force", action="store_true", help="replay even where a gimbal service is alive")
    r.add_argument("--retime", action="store_true",
                   help="raw mode: shift times to now (after resolving the GPS week from the log)")
    r.add_argument("--wait-subscribers", type=float, default=1.0, metavar="S",
                   help="wait up to S seconds for a subscriber before starting (default 1)")
    r.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="give up reaching Zenoh after S seconds (default 10)")
    _add_replay_bus_arguments(r)
    r.set_defaults(log_func=cmd_replay)

    e = sub.add_parser("export", help="CSV, MCAP (Foxglove) or Rerun recording",
                       description=export_mod.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("files", nargs="+", metavar="FILE|DIR")
    out = e.add_mutually_exclusive_group(required=True)
    out.add_argument("--csv", metavar="DIR", help="one CSV file per topic into DIR")
    out.add_argument("--mcap", metavar="FILE", help="an MCAP file (JSON messages and schemas)")
    out.add_argument("--rrd", metavar="FILE", help="a Rerun recording (the viz scene)")
    e.add_argument("--topics", type=_topic_list, default=None, help="only these registry topics")
    e.add_argument("-c", "--config", action="append", metavar="FILE",
                   help="--rrd: TOML config with the [site] (and [mount]) tables the services use")
    e.add_argument("--site-lat", type=float, help="--rrd: site latitude, deg")
    e.add_argument("--site-lon", type=float, help="--rrd: site longitude, deg")
    e.add_argument("--site-height", type=float, help="--rrd: site height above the ellipsoid, m")
    e.add_argument("--max-rate", type=float, default=30.0,
                   help="--rrd: fast topics drawn at most this often per second of log (default 30)")
    e.set_defaults(log_func=cmd_export)


def _add_replay_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The shared bus options (common.bus.add_bus_arguments) with Zenoh's
    --mode spelled --zenoh-mode: --mode is the replay mode here."""
    tmp = argparse.ArgumentParser(add_help=False)
    add_bus_arguments(tmp)
    g = p.add_argument_group("bus (Zenoh)")
    for a in tmp._actions:
        if not a.option_strings:
            continue
        opts = ["--zenoh-mode"] if a.dest == "mode" else list(a.option_strings)
        kw = dict(dest="zenoh_mode" if a.dest == "mode" else a.dest, help=a.help,
                  metavar=a.metavar, default=a.default)
        if a.choices:
            kw["choices"] = a.choices
        if isinstance(a, argparse._AppendAction):
            kw["action"] = "append"
        if a.dest == "site":
            kw["help"] = "the site to replay into (default: <the log's site>-replay)"
        g.add_argument(*opts, **kw)


def _setup_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")


def cmd_info(args) -> int:
    from common.logfile import info
    from common.log_recorder import seq_of
    from services.logtools.records import expand_paths

    paths = expand_paths(args.files)
    li = info(paths, seq_of=seq_of)
    if args.json:
        d = {k: v for k, v in li.__dict__.items() if k != "topics"}
        d["topics"] = {k: v.__dict__ for k, v in li.topics.items()}
        print(json.dumps(d, indent=1, default=str))
        return 0
    print(li.format())
    gaps = sum(t.gaps for t in li.topics.values())
    print(f"gaps       {gaps} messages missing by sequence number"
          + (": " + ", ".join(f"{k} {t.gaps} ({t.gap_events} places)"
                              for k, t in sorted(li.topics.items()) if t.gaps) if gaps else ""))
    for w in li.warnings[:20]:
        print(f"warning: {w}")
    if len(li.warnings) > 20:
        print(f"warning: ... {len(li.warnings) - 20} more")
    return 0


def cmd_replay(args) -> int:
    return replay_mod.main(args)


def cmd_export(args) -> int:
    from services.logtools.records import LogSet

    X = export_mod

    logs = LogSet(args.files)
    names = set(args.topics) if args.topics else None
    if args.csv:
        rows = X.export_csv(logs, args.csv, names)
        for fn, n in sorted(rows.items()):
            print(f"{args.csv}/{fn}: {n} rows")
    elif args.mcap:
        counts = X.export_mcap(logs, args.mcap, names)
        print(f"{args.mcap}: {sum(counts.values())} messages on {len(counts)} channels")
    else:
        site, mount = X.site_and_mount(args.config, args.site_lat, args.site_lon, args.site_height, logs)
        try:
            counts = X.export_rrd(logs, args.rrd, names, site, mount, max_rate_hz=args.max_rate)
        except RuntimeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"{args.rrd}: drew {sum(counts.values())} messages: "
              + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    print(logs.summary.format())
    for w in logs.summary.warnings[:20]:
        print(f"warning: {w}")
    return 0


def main(args) -> int:
    _setup_logging()
    func = getattr(args, "log_func", None)
    if func is None:
        print("usage: tracker log info|replay|export ... (see tracker log --help)", file=sys.stderr)
        return 2
    try:
        return int(func(args) or 0)
    except (FileNotFoundError, LogFormatError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
