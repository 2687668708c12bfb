"""Operator-side commands: `tracker status`, `tracker echo`, `tracker param`.

Portable Python (no serial ports, no Linux-only calls), so they run on a
Windows or macOS laptop too. Each is a short-lived Zenoh client.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

import zenoh

from common import topics as T
from common.bus import Bus, bus_config_from_args, open_session
from common.messages import ServiceStatus
from common.param_client import param_query

CLOCK_WARN_MS = 5.0


def _open(args) -> Bus:
    try:
        cfg = bus_config_from_args(args)
    except ValueError as e:
        print(f"configuration error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"tracker {getattr(args, 'cmd', '') or ''}: {cfg.describe()}", file=sys.stderr)
    try:
        session = open_session(cfg)
    except zenoh.ZError as e:
        print(f"cannot reach Zenoh at {','.join(cfg.connect) or '(no endpoint)'} "
              f"({cfg.origin.get('connect', '?')}): {e}", file=sys.stderr)
        raise SystemExit(1) from None
    return Bus(session, cfg, "")


def _fmt(v):
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.6g}"
    if isinstance(v, tuple):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    if isinstance(v, bytes):
        return v.hex()
    if isinstance(v, list) and len(v) > 8:
        return "[" + ", ".join(_fmt(x) for x in v[:8]) + f", ... {len(v)} items]"
    return repr(v)


def cmd_echo(args) -> int:
    """Print live messages of a registry topic (or a key expression) decoded."""
    topic = T.BY_NAME.get(args.key)
    if topic is None:
        for t in T.TOPICS:
            if t.name.split("/{")[0] == args.key or t.name.endswith("/" + args.key):
                topic = t
                break
    if topic is None:
        print(f"unknown topic {args.key!r}; topics: {', '.join(t.name for t in T.TOPICS)}",
              file=sys.stderr)
        return 2
    bus = _open(args)
    n = [0]
    done = threading.Event()

    def on_msg(msg, key):
        if args.count and n[0] >= args.count:
            return
        n[0] += 1
        if args.json:
            d = {k: (None if isinstance(v, float) and math.isnan(v) else
                     v.hex() if isinstance(v, bytes) else v) for k, v in msg.to_dict().items()}
            print(json.dumps({"key": key, **d}), flush=True)
        else:
            fields = " ".join(f"{k}={_fmt(v)}" for k, v in msg.to_dict().items() if k != "_v")
            print(f"{key} {fields}", flush=True)
        if args.count and n[0] >= args.count:
            done.set()

    bus.subscribe(topic, on_msg)
    try:
        done.wait(args.timeout if args.timeout else None)
    except KeyboardInterrupt:
        pass
    bus.close()
    bus.session.close()
    return 0 if (not args.count or n[0] >= args.count) else 1


def collect_status(bus: Bus, wait_s: float) -> tuple[list, dict]:
    """Live services (liveliness) and their latest ServiceStatus, with the
    clock offset seen (their t_pub_ns minus our receive time)."""
    latest: dict[tuple[str, str], tuple[ServiceStatus, float]] = {}

    def on_status(msg: ServiceStatus, key):
        offset_ms = (msg.t_pub_ns - time.time_ns()) / 1e6
        latest[(msg.host, msg.instance)] = (msg, offset_ms)

    sub = bus.subscribe(T.SVC_STATUS, on_status)
    alive = bus.alive(timeout_s=min(wait_s, 1.0))
    time.sleep(wait_s)
    alive = sorted(set(alive) | set(bus.alive(timeout_s=0.5)))
    sub.undeclare()
    return alive, latest


def optical_line(s: ServiceStatus) -> str:
    """One line of an optical service's lock, rates and drops (its status)."""
    i, c = s.info, s.counters
    drops = c.get("video_dropped_queue_full", 0) + c.get("stale", 0) + c.get("out_of_order", 0)
    return (f"optical {s.host}/{s.instance}: lock {i.get('lock_state', '?')}, "
            f"{i.get('frame_rate_hz', 0):.1f} frames/s, found {i.get('found_rate_hz', 0):.1f}/s, "
            f"video {i.get('video_state', '?')}, dropped {drops} (queue {c.get('video_dropped_queue_full', 0)}, "
            f"stale {c.get('stale', 0)}, out of order {c.get('out_of_order', 0)}), "
            f"undecodable {c.get('video_undecodable', 0)}, "
            f"locks {c.get('lock_acquired', 0)} acquired / {c.get('lock_lost', 0)} lost, "
            f"process p50 {i.get('process_ms_p50', float('nan'))} ms, "
            f"capture->publish p50 {i.get('latency_ms_p50', float('nan'))} ms")


def cmd_status(args) -> int:
    bus = _open(args)
    alive, latest = collect_status(bus, args.wait)
    bus.close()
    bus.session.close()
    if args.json:
        out = []
        for host, inst in alive:
            st = latest.get((host, inst))
            out.append({"host": host, "instance": inst, "alive": True,
                        **({"status": st[0].to_dict(), "clock_offset_ms": st[1]} if st else {})})
        print(json.dumps(out, default=str))
        return 0
    if not alive:
        print(f"no live services at site {bus.site!r} (is a router reachable at "
              f"{','.join(bus.cfg.connect)}?)")
        return 1
    print(f"site {bus.site}: {len(alive)} live service(s)")
    print(f"{'host':<12} {'instance':<12} {'state':<9} {'up_s':>7} {'in/s':>7} {'out/s':>7} "
          f"{'errors':>6} {'clock_ms':>8}  problems")
    offsets = []
    for host, inst in alive:
        st = latest.get((host, inst))
        if st is None:
            print(f"{host:<12} {inst:<12} {'(no status yet)':<9}")
            continue
        s, off = st
        offsets.append(off)
        c = s.counters
        errors = c.get("decode_errors", 0) + c.get("crc_errors", 0) + c.get("loop_overruns", 0)
        rate_in = s.info.get("msgs_in_rate", c.get("msgs_in", 0) / max(s.uptime_s, 1e-3))
        rate_out = s.info.get("msgs_out_rate", c.get("msgs_out", 0) / max(s.uptime_s, 1e-3))
        notes = list(s.problems)
        if s.info.get("unwinding"):  # pointing: an azimuth unwind is under way (off target meanwhile)
            notes.append(str(s.info["unwinding"]))
        print(f"{host:<12} {inst:<12} {s.state:<9} {s.uptime_s:7.0f} {rate_in:7.1f} {rate_out:7.1f} "
              f"{errors:6d} {off:8.1f}  {'; '.join(notes)}")
    for host, inst in alive:
        st = latest.get((host, inst))
        if st is not None and st[0].service == "optical":
            print(optical_line(st[0]))
    worst = max((abs(o) for o in offsets), default=0.0)
    if worst > CLOCK_WARN_MS:
        print(f"WARNING: a host clock differs from this one by {worst:.1f} ms "
              f"(> {CLOCK_WARN_MS:g} ms; includes network delay): check chrony/NTP on the hosts")
    return 0


def cmd_param(args) -> int:
    target, _, name = args.name.partition(".")
    if args.op == "set" and (not name or args.value is None):
        print("usage: tracker param set <instance>.<name> <value>", file=sys.stderr)
        return 2
    bus = _open(args)
    try:
        replies = param_query(bus, target, args.op, name if args.op == "set" else "",
                              args.value or "")
    finally:
        bus.close()
        bus.session.close()
    if not replies:
        print(f"no service instance {target!r} answered at site {bus.site!r}", file=sys.stderr)
        return 1
    rc = 0
    for r in replies:
        if not r.get("ok"):
            print(f"{r['key']}: refused: {r.get('error')}", file=sys.stderr)
            rc = 1
            continue
        params = r.get("params", {})
        declared = r.get("declared") if isinstance(r.get("declared"), dict) else {}

        def _decl(k: str) -> str:
            d = declared.get(k)
            return f"    # {d}" if isinstance(d, str) and d else ""

        if args.op == "get" and name:
            if name not in params:
                print(f"{r['key']}: no parameter {name!r}; known: {', '.join(sorted(params))}",
                      file=sys.stderr)
                rc = 1
            else:
                print(f"{target}.{name} = {params[name]}{_decl(name)}")
        elif args.op == "get":
            for k in sorted(params):
                print(f"{target}.{k} = {params[k]}{_decl(k)}")
        else:
            print(f"{target}.{name} = {params.get(name)}  (applied)")
    return rc
