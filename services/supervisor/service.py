"""`tracker up <host profile>`: supervise this host's Zenoh router and services.

    tracker up /etc/tracker/mast.toml          run the host (Ctrl-C / SIGTERM stops it)
    tracker up deploy/profiles/single.toml --check   validate, print the plan, exit

Starts the host's Zenoh router (`tracker router`) and waits until it accepts
connections, then each service the profile names as its own process
(`tracker run <service>` or `tracker sim <simulator>`), with its config
file(s), --set overrides and the router's loopback endpoint. Every child's
output is forwarded line by line, prefixed with its name. A service that
exits is restarted with exponential backoff; one that keeps crashing
(`max_crashes` within `crash_window_s`) is marked failed and left stopped.
The supervisor publishes its own status (instance `supervisor`), so
`tracker status` shows restarts and failures, and serves a live parameter
`restart`: `tracker param set <host>/supervisor.restart <service>` restarts
a failed (or running) service after its problem is fixed. SIGINT/SIGTERM
stop everything: the services first (SIGINT, then SIGKILL after
`stop_timeout_s`), then the router. A second signal skips the wait.

Host profile (TOML; relative paths are relative to the profile file's
directory after symlinks are followed; every key is checked: an unknown key
or a bad value is refused naming the key, the value and what is allowed):

    site = "field"                 keys live under tracker/<site>/ (default "sim")
    host = "mast"                  this host's name in status keys (default: hostname)
    config = ["../config/site.toml"]   config files every `run` service gets first
    description = "..."            free text

    [router]
    enabled = true                 false: no router here; services use `local`
    listen = ["tcp/127.0.0.1:7447", "tcp/192.168.50.10:7447"]
    connect = ["tcp/192.168.50.11:7447"]   the other hosts' routers
    zenoh_config = "../zenoh/mast.json5"   a router config file (listen/connect
                                   above, when given, override its endpoints)
    local = "tcp/127.0.0.1:7447"   how services reach this router (default:
                                   derived from listen / the config file)
    ready_timeout_s = 20.0         how long to wait for the router to accept
    log_level = ""                 DEBUG | INFO | WARNING | ERROR ("" = INFO)

    [supervisor]
    backoff_initial_s = 0.5        first restart delay
    backoff_factor = 2.0           each further crash multiplies the delay
    backoff_max_s = 30.0           longest delay
    stable_after_s = 30.0          a run this long resets the backoff
    max_crashes = 5                this many crashes ...
    crash_window_s = 60.0          ... within this window: failed, not restarted
    stop_timeout_s = 10.0          SIGINT -> SIGKILL grace at shutdown
    status_period_s = 1.0          the supervisor's ServiceStatus period
    instance = "supervisor"        the supervisor's instance name on the bus
    log_dir = ""                   also append each child's output to <log_dir>/<name>.log
    state_dir = ""                 --state-dir for the services (live parameters)
    runtime_dir = ""               generated configs (default $RUNTIME_DIRECTORY or a temp dir)
    log_level = ""                 --log-level given to every service

    [secure]                       optional: mutual TLS + access control (docs/security.md)
    certs_dir = "/etc/tracker/certs"   ca.pem and <role>.pem/.key from make-certs.sh
    role = "supervisor"            the supervisor's own role
    site_only = true               the generated router ACL names this site only

    [services.<name>]              one table per process, started in file order
    kind = "run"                   run (`tracker run <service>`) | sim (`tracker sim <service>`);
                                   default "sim" for names starting "sim-", else "run"
    service = "ingest"             default: the table name (without "sim-" for sims)
    instance = ""                  --instance (default: the table name; run services only)
    config = ["../config/mast.toml"]   config files (after the top-level `config`)
    set = ["port=/dev/ttyUSB0"]    --set overrides
    args = []                      further command-line arguments
    env = {}                       extra environment variables
    enabled = true                 false: listed but not started
    restart = "always"             always | on-failure (not after exit 0) | never
    role = ""                      secure role (default: the service name)

The restart policy is a pure core (`RestartTracker`, explicit time) under
the process shell (`Supervisor`).

The parts: services/supervisor/profile.py (the profile and its validation),
restart.py (the restart policy, a pure core), process.py (the process shell);
this module is the command line.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys

from common import config as C
from services.supervisor.process import (
    Supervisor,
)
from services.supervisor.profile import (
    load_profile,
    log,
)


# ---- command line ---------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("profile", help="host profile (TOML), e.g. /etc/tracker/mast.toml")
    p.add_argument("--check", action="store_true",
                   help="validate the profile, print what would run, and exit")
    p.add_argument("--log-level", default=None, help="the supervisor's log level (default INFO)")


def _setup_logging(level: str | None) -> None:
    lvl = (level or os.environ.get("TRACKER_LOG", "INFO")).upper()
    logging.basicConfig(level=getattr(logging, lvl, logging.INFO), stream=sys.stdout,
                        format="%(asctime)s %(levelname)-7s up: %(message)s", datefmt="%H:%M:%S")


def main(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level)
    try:
        profile = load_profile(args.profile)
        sup = Supervisor(profile)
        if args.check:
            try:
                sup.prepare()
                print(sup.plan())
            finally:
                if sup._tmp_runtime:
                    shutil.rmtree(sup.runtime_dir, ignore_errors=True)
            return 0
        sup.install_signal_handlers()
        sup.prepare()
    except C.ConfigError as e:
        log.error("configuration error: %s", e)
        return 2
    log.info("host %s, site %s: router + %d service(s) (%s)", profile.host, profile.site,
             len(sup.children), ", ".join(sup.children) or "none")
    return sup.run()
