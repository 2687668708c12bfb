"""`tracker router`: host a Zenoh router in this Python process.

No zenohd binary exists on these machines, so the router is a Zenoh session
opened in router mode. Each host runs one; its services are clients of it
on loopback, and routers connect to each other over the field network
(deploy/). A single machine needs nothing but the defaults:
listen on tcp/127.0.0.1:7447.
"""

from __future__ import annotations

import argparse
import logging
import threading

from common.bus import DEFAULT_CONNECT, BusConfig, open_session
from common.runtime import install_stop_handlers, setup_logging

log = logging.getLogger("router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_CONNECT})")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=[],
                   help="another host's router to connect to, repeatable")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 router config (TLS, access control, ...); "
                        "--listen/--connect still override its endpoints")
    p.add_argument("--log-level", default=None)


def main(args: argparse.Namespace) -> int:
    setup_logging("router", args.log_level)
    listen = args.listen or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    try:
        cfg = BusConfig(mode="router", listen=listen, connect=args.connect or [],
                        zenoh_config=args.zenoh_config or "")
    except ValueError as e:
        log.error("configuration error: %s", e)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        session = open_session(cfg)
    except Exception as e:
        log.error("cannot start the router on %s: %s", ",".join(listen) or "(config file)", e)
        return 1
    log.info("router %s listening on %s%s", session.info.zid(), ",".join(listen) or "(config file)",
             f", connecting to {','.join(cfg.connect)}" if cfg.connect else "")
    try:
        stop.wait()
    finally:
        session.close()
        log.info("router stopped")
    return 0
