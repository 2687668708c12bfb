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

from common.bus import DEFAULT_CONNECT, open_session, router_config
from common.runtime import install_stop_handlers, setup_logging

log = logging.getLogger("router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default: the --zenoh-config file's, "
                        f"else {DEFAULT_CONNECT})")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=[],
                   help="another host's router to connect to, repeatable (default: the --zenoh-config "
                        "file's, else none)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 router config (TLS, access control, ...); "
                        "--listen/--connect, when given, override its endpoints")
    p.add_argument("--log-level", default=None)


def main(args: argparse.Namespace) -> int:
    setup_logging("router", args.log_level)
    try:
        cfg = router_config(args.listen, args.connect, args.zenoh_config or "")
    except ValueError as e:
        log.error("configuration error: %s", e)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        session = open_session(cfg)
    except Exception as e:
        log.error("cannot start the router on %s: %s", ",".join(cfg.listen) or "(no endpoint)", e)
        return 1
    log.info("router %s listening on %s%s", session.info.zid(), ",".join(cfg.listen) or "(no endpoint)",
             f", connecting to {','.join(cfg.connect)}" if cfg.connect else "")
    try:
        stop.wait()
    finally:
        session.close()
        log.info("router stopped")
    return 0
