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
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from common.params import declared, param, param_like
from common import config as C
from common import topics as T

log = logging.getLogger("up")

KINDS = ("run", "sim")
SIMULATORS = ("beacon", "gimbal", "camera")
RESTART_MODES = ("always", "on-failure", "never")
LOG_LEVELS = ("", "DEBUG", "INFO", "WARNING", "ERROR")
DEFAULT_PORT = 7447


def _run_services() -> tuple[str, ...]:
    from services.cli import SERVICES
    return tuple(SERVICES)


def _check_endpoints(key: str, eps: list[str]) -> None:
    for ep in eps:
        if not isinstance(ep, str) or "/" not in ep:
            raise ValueError(f"{key}={ep!r}: expected <proto>/<address>, e.g. tcp/127.0.0.1:7447")


# ---- the profile ------------------------------------------------------------------
@declared
@dataclass
class RouterSection:
    enabled: bool = True
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    zenoh_config: str = ""
    local: str = ""
    ready_timeout_s: float = param(20.0, 0.5, 600.0, "s", "how long to wait for the router to listen")
    log_level: str = param("", choices=LOG_LEVELS, doc="the router's log level ('' = the default)")

    def __post_init__(self) -> None:
        _check_endpoints("listen", self.listen)
        _check_endpoints("connect", self.connect)
        if self.local:
            _check_endpoints("local", [self.local])
        if not self.enabled and not self.local:
            raise ValueError("local='': with enabled=false give the endpoint of the router "
                             "the services use, e.g. local = \"tcp/192.168.50.10:7447\"")


# ---- the restart policy (pure core) ----------------------------------------------
@declared
@dataclass(frozen=True)
class RestartPolicy:
    """Restart back-off; the [supervisor] table's fields of the same names
    are these declarations (`param_like`), so each is declared once."""

    backoff_initial_s: float = param(0.5, 0.0, 3600.0, "s", "delay before the first restart of a crash series")
    backoff_factor: float = param(2.0, 1.0, 10.0, "", "each further restart waits this many times longer")
    backoff_max_s: float = param(30.0, 0.0, 3600.0, "s",
                                 "longest delay between restarts (>= backoff_initial_s)")
    stable_after_s: float = param(30.0, 0.0, 86400.0, "s", "a run this long ends the crash series")
    max_crashes: int = param(5, 1, 1000, "", "crashes within crash_window_s after which the service is failed")
    crash_window_s: float = param(60.0, 0.1, 86400.0, "s", "window over which crashes are counted")

    def __post_init__(self) -> None:
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError(f"backoff_max_s={self.backoff_max_s!r}: allowed "
                             f"{self.backoff_initial_s}..3600.0 (at least backoff_initial_s)")

    def delay_s(self, consecutive: int) -> float:
        """Delay before restart number `consecutive` (1, 2, ...) of a crash series."""
        d = self.backoff_initial_s * self.backoff_factor ** max(consecutive - 1, 0)
        return min(d, self.backoff_max_s)


@declared
@dataclass
class SupervisorSection:
    backoff_initial_s: float = param_like(RestartPolicy, "backoff_initial_s")
    backoff_factor: float = param_like(RestartPolicy, "backoff_factor")
    backoff_max_s: float = param_like(RestartPolicy, "backoff_max_s")
    stable_after_s: float = param_like(RestartPolicy, "stable_after_s")
    max_crashes: int = param_like(RestartPolicy, "max_crashes")
    crash_window_s: float = param_like(RestartPolicy, "crash_window_s")
    stop_timeout_s: float = param(10.0, 0.1, 600.0, "s", "how long a stopping service gets before it is killed")
    status_period_s: float = param(1.0, 0.1, 60.0, "s", "supervisor status period")
    instance: str = "supervisor"
    log_dir: str = ""
    state_dir: str = ""
    runtime_dir: str = ""
    log_level: str = param("", choices=LOG_LEVELS, doc="the services' log level ('' = the default)")

    def __post_init__(self) -> None:
        self.policy()  # the cross-field check (backoff_max_s >= backoff_initial_s)
        T.check_name("instance", self.instance)

    def policy(self) -> "RestartPolicy":
        return RestartPolicy(**{f: getattr(self, f) for f in RestartPolicy.FIELD_RANGES})


@dataclass
class SecureSection:
    certs_dir: str = ""
    role: str = "supervisor"
    site_only: bool = True

    def __post_init__(self) -> None:
        from services.supervisor.secure import ROLES
        if not self.certs_dir:
            raise ValueError("certs_dir='': give the directory holding ca.pem and the role "
                             "certificates (deploy/secure/make-certs.sh)")
        roles = [r for r in ROLES if r != "router"]
        C.check_choice("role", self.role, roles)


@declared
@dataclass
class ServiceEntry:
    kind: str = ""
    service: str = ""
    instance: str = ""
    config: list[str] = field(default_factory=list)
    set: list[str] = field(default_factory=list)
    args: list[str] = field(default_factory=list)
    env: dict = field(default_factory=dict)
    enabled: bool = True
    restart: str = param("always", choices=RESTART_MODES, doc="when the supervisor restarts it")
    role: str = ""
    name: str = ""          # the table name (filled by load_profile)

    def __post_init__(self) -> None:
        if self.kind:
            C.check_choice("kind", self.kind, KINDS)
        for ov in self.set:
            if "=" not in ov:
                raise ValueError(f"set={ov!r}: expected key=value, e.g. \"port=/dev/ttyUSB0\"")
        if not isinstance(self.env, dict):
            raise ValueError(f"env={self.env!r}: expected a table, e.g. env = {{ TRACKER_LOG = \"DEBUG\" }}")
        for k, v in self.env.items():
            if not isinstance(v, str):
                raise ValueError(f"env.{k}={v!r}: expected a string")
        if self.instance:
            T.check_name("instance", self.instance)


@dataclass
class _ProfileFile:
    site: str = "sim"
    host: str = ""
    config: list[str] = field(default_factory=list)
    description: str = ""
    router: RouterSection = field(default_factory=RouterSection)
    supervisor: SupervisorSection = field(default_factory=SupervisorSection)
    secure: SecureSection | None = None

    def __post_init__(self) -> None:
        T.check_name("site", self.site)
        if self.host:
            T.check_name("host", self.host)


@dataclass
class Profile:
    path: Path
    site: str
    host: str
    description: str
    router: RouterSection
    supervisor: SupervisorSection
    secure: SecureSection | None
    services: dict[str, ServiceEntry]

    @property
    def enabled_services(self) -> list[ServiceEntry]:
        return [s for s in self.services.values() if s.enabled]


def _resolve(base: Path, p: str) -> str:
    if not p:
        return p
    q = Path(os.path.expanduser(p))
    return str(q if q.is_absolute() else (base / q).resolve())


def _resolve_file(base: Path, key: str, p: str) -> str:
    r = _resolve(base, p)
    if not os.path.isfile(r):
        raise C.ConfigError(f"{key}={p!r}: no such file ({r})")
    return r


def load_profile(path: str | Path) -> Profile:
    """Read and validate a host profile; ConfigError names the key, value, allowed."""
    path = Path(path)
    try:
        table = C.load_toml(path)
        return _build_profile(path, table)
    except C.ConfigError as e:
        raise C.ConfigError(f"profile {str(path)!r}: {e}") from None


def _build_profile(path: Path, table: dict) -> Profile:
    base = path.resolve().parent
    table = dict(table)
    raw_services = table.pop("services", {})
    if not isinstance(raw_services, dict):
        raise C.ConfigError(f"services={raw_services!r}: expected [services.<name>] tables")
    raw_secure = table.pop("secure", None)
    if raw_secure is not None and not isinstance(raw_secure, dict):
        raise C.ConfigError(f"secure={raw_secure!r}: expected a table")
    pf = C.build(_ProfileFile, table)
    if raw_secure is not None:
        pf.secure = C.build(SecureSection, raw_secure, "secure")
    host = pf.host or (socket.gethostname().split(".")[0] or "host").replace("_", "-")
    try:
        T.check_name("host", host)
    except ValueError as e:
        raise C.ConfigError(f"{e} (the hostname: set host = \"...\" in the profile)") from None
    common_cfg = [_resolve_file(base, f"config[{i}]", c) for i, c in enumerate(pf.config)]

    r = pf.router
    if r.zenoh_config:
        r.zenoh_config = _resolve_file(base, "router.zenoh_config", r.zenoh_config)
    sup = pf.supervisor
    for k in ("log_dir", "state_dir", "runtime_dir"):
        setattr(sup, k, _resolve(base, getattr(sup, k)))
    sec = pf.secure
    if sec is not None:
        sec.certs_dir = _resolve(base, sec.certs_dir)
        for key, eps in (("router.listen", r.listen), ("router.connect", r.connect),
                         ("router.local", [r.local] if r.local else [])):
            for ep in eps:
                if not ep.startswith("tls/") and not r.zenoh_config:
                    raise C.ConfigError(f"{key}={ep!r}: the secure profile uses tls/ endpoints "
                                        f"only (mutual TLS on every link)")

    run_services = _run_services()
    services: dict[str, ServiceEntry] = {}
    for name, t in raw_services.items():
        where = f"services.{name}"
        try:
            T.check_name(where, name)
        except ValueError as e:
            raise C.ConfigError(str(e)) from None
        if not isinstance(t, dict):
            raise C.ConfigError(f"{where}={t!r}: expected a table")
        if "name" in t:
            raise C.ConfigError(f"{where}.name: unknown key; the table name is the name")
        e = C.build(ServiceEntry, t, where)
        e.name = name
        if not e.kind:
            e.kind = "sim" if name.startswith("sim-") else "run"
        if not e.service:
            e.service = name[4:] if (e.kind == "sim" and name.startswith("sim-")) else name
        allowed = run_services if e.kind == "run" else SIMULATORS
        if e.service not in allowed:
            raise C.ConfigError(f"{where}.service={e.service!r}: allowed {', '.join(allowed)} "
                                f"(kind={e.kind!r})")
        if e.kind == "sim" and e.instance:
            raise C.ConfigError(f"{where}.instance={e.instance!r}: simulators name their own "
                                f"instance; leave it out")
        if e.kind == "sim" and (e.config or e.set):
            key = "config" if e.config else "set"
            raise C.ConfigError(f"{where}.{key}={getattr(e, key)!r}: simulators take their "
                                f"options as args, e.g. args = [\"--link\", \"/run/tracker/beacon.pty\"]")
        if e.kind == "run":
            e.instance = e.instance or name
            e.config = common_cfg + [_resolve_file(base, f"{where}.config[{i}]", c)
                                     for i, c in enumerate(e.config)]
        if sec is not None:
            from services.supervisor.secure import ROLES
            role = e.role or (e.service if e.kind == "run" else "")
            roles = [x for x in ROLES if x != "router"]
            if role not in roles:
                raise C.ConfigError(f"{where}.role={role!r}: allowed {', '.join(roles)}"
                                    + (" (simulators have no role of their own: name one)"
                                       if e.kind == "sim" and not e.role else ""))
            e.role = role
        services[name] = e
    instances = [e.instance for e in services.values() if e.instance] + [sup.instance]
    dup = {i for i in instances if instances.count(i) > 1}
    if dup:
        raise C.ConfigError(f"instance {sorted(dup)[0]!r} is used twice (services.<name>.instance "
                            f"or supervisor.instance must be unique on a host)")
    return Profile(path=path.resolve(), site=pf.site, host=host, description=pf.description,
                   router=r, supervisor=sup, secure=sec, services=services)


def local_endpoint(listen: list[str]) -> str:
    """The endpoint a process on this host uses to reach a router listening
    on `listen`: loopback for wildcard or loopback listeners, else the first
    tcp/tls endpoint as is. '' when none has a fixed port."""
    best = ""
    for ep in listen:
        proto, _, addr = ep.partition("/")
        addr = addr.split("#")[0]
        if proto not in ("tcp", "tls") or ":" not in addr:
            continue
        hostpart, _, port = addr.rpartition(":")
        if not port.isdigit() or port == "0":
            continue
        h = hostpart.strip("[]")
        if h in ("0.0.0.0", "", "localhost") or h.startswith("127."):
            return f"{proto}/{'127.0.0.1' if h != 'localhost' and not h.startswith('127.') else h}:{port}"
        if h in ("::", "::1"):
            return f"{proto}/[::1]:{port}"
        best = best or f"{proto}/{addr}"
    return best


def _config_listen(path: str) -> list[str]:
    import zenoh
    import json
    try:
        eps = json.loads(zenoh.Config.from_file(path).get_json("listen/endpoints"))
    except Exception as e:  # noqa: BLE001 (reported with the file name)
        raise C.ConfigError(f"router.zenoh_config={path!r}: cannot read: {e}") from None
    if isinstance(eps, dict):
        eps = eps.get("router", [])
    return list(eps or [])


@dataclass(frozen=True)
class Decision:
    action: str         # "restart" | "fail" | "done" | "stopped"
    delay_s: float = 0.0
    reason: str = ""


def describe_exit(rc: int | None) -> str:
    if rc is None:
        return "still running"
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    if rc == 2:
        return "exit 2 (configuration error)"
    return f"exit {rc}"


class RestartTracker:
    """One supervised process's lifecycle and restart decisions, given
    explicit times (seconds on any monotonic clock).

    states: pending (never started) -> running -> backoff (restart at
    `next_start_s`) -> running ...; failed (too many crashes within the
    window: not restarted); exited (restart mode allows no restart);
    stopped (the supervisor is shutting down).
    """

    def __init__(self, name: str, policy: RestartPolicy, restart: str = "always"):
        if restart not in RESTART_MODES:
            raise ValueError(f"restart={restart!r}: allowed {', '.join(RESTART_MODES)}")
        self.name = name
        self.policy = policy
        self.restart = restart
        self.state = "pending"
        self.starts = 0
        self.consecutive = 0
        self.crash_times: deque[float] = deque()
        self.last_exit: int | None = None
        self.started_at_s: float | None = None
        self.next_start_s: float | None = None
        self.reason = ""

    @property
    def restarts(self) -> int:
        return max(self.starts - 1, 0)

    def started(self, t_s: float) -> None:
        self.state = "running"
        self.starts += 1
        self.started_at_s = t_s
        self.next_start_s = None

    def recent_crashes(self, t_s: float) -> int:
        w = self.policy.crash_window_s
        while self.crash_times and self.crash_times[0] <= t_s - w:
            self.crash_times.popleft()
        return len(self.crash_times)

    def exited(self, t_s: float, rc: int | None) -> Decision:
        """The process ended with return code `rc` at `t_s`: what next."""
        self.last_exit = rc
        ran_s = t_s - (self.started_at_s if self.started_at_s is not None else t_s)
        if self.state == "stopped":
            return Decision("stopped", reason=f"{describe_exit(rc)} while stopping")
        if self.restart == "never" or (self.restart == "on-failure" and rc == 0):
            self.state = "exited"
            self.reason = f"{describe_exit(rc)}; restart={self.restart}: not restarted"
            return Decision("done", reason=self.reason)
        if ran_s >= self.policy.stable_after_s:
            self.consecutive = 0
        self.consecutive += 1
        self.crash_times.append(t_s)
        n = self.recent_crashes(t_s)
        if n >= self.policy.max_crashes:
            self.state = "failed"
            self.next_start_s = None
            self.reason = (f"{n} crashes within {self.policy.crash_window_s:g} s, last "
                           f"{describe_exit(rc)}: marked failed, not restarted")
            return Decision("fail", reason=self.reason)
        delay = self.policy.delay_s(self.consecutive)
        self.state = "backoff"
        self.next_start_s = t_s + delay
        self.reason = (f"{describe_exit(rc)} after {ran_s:.1f} s; restart in {delay:.2f} s "
                       f"(crash {n} of {self.policy.max_crashes} allowed in "
                       f"{self.policy.crash_window_s:g} s)")
        return Decision("restart", delay, self.reason)

    def due(self, t_s: float) -> bool:
        """True when a start is due: first start, or a backoff that has run out."""
        if self.state == "pending":
            return True
        return self.state == "backoff" and self.next_start_s is not None and t_s >= self.next_start_s

    def request_restart(self, t_s: float) -> None:
        """An operator asked for a restart (e.g. after fixing a failed service's
        config): the crash history is forgotten and a start is due now."""
        self.crash_times.clear()
        self.consecutive = 0
        if self.state in ("failed", "exited", "backoff", "pending"):
            self.state = "backoff"
            self.next_start_s = t_s

    def stopping(self) -> None:
        self.state = "stopped"
        self.next_start_s = None


# ---- the process shell -----------------------------------------------------------------
class _Out:
    """Line-by-line output shared by the supervisor's log and the children's."""

    def __init__(self, stream, width: int, log_dir: str = ""):
        self.stream = stream
        self.width = width
        self.lock = threading.Lock()
        self.log_dir = log_dir
        self._files: dict[str, object] = {}

    def child_line(self, name: str, line: str) -> None:
        with self.lock:
            try:
                self.stream.write(f"{name:<{self.width}} | {line}\n")
                self.stream.flush()
            except (OSError, ValueError):
                pass
            if self.log_dir:
                f = self._files.get(name)
                if f is None:
                    try:
                        os.makedirs(self.log_dir, exist_ok=True)
                        f = open(os.path.join(self.log_dir, f"{name}.log"), "a", buffering=1)
                    except OSError:
                        f = False
                    self._files[name] = f
                if f:
                    f.write(line + "\n")

    def close(self) -> None:
        with self.lock:
            for f in self._files.values():
                if f:
                    f.close()
            self._files.clear()


@dataclass
class _Child:
    entry: ServiceEntry | None        # None: the router
    name: str
    tracker: RestartTracker
    argv: list[str]
    env: dict
    proc: object = None               # ChildProcess


class Supervisor:
    """Runs a profile: router, services, restarts, status, clean stop."""

    def __init__(self, profile: Profile, *, out=None):
        self.profile = profile
        self.sup = profile.supervisor
        self.policy = self.sup.policy()
        self.stop = threading.Event()
        self.hurry = threading.Event()
        width = max([len(n) for n in profile.services] + [6])
        self.out = _Out(out or sys.stdout, width, self.sup.log_dir)
        self.router: _Child | None = None
        self.children: dict[str, _Child] = {}
        self.local = ""
        self.runtime_dir = ""
        self._tmp_runtime = False
        self.client_configs: dict[str, str] = {}
        self.router_config_path = ""
        self._restart_requests: deque[str] = deque()
        self.bus = None
        self.status = None
        self.params = None
        self._session = None
        self._bus_thread: threading.Thread | None = None

    # -- preparation (no processes) -------------------------------------------------
    def prepare(self) -> None:
        """Work out endpoints, write generated configs, build every command line."""
        try:
            self._prepare()
        except BaseException:
            if self._tmp_runtime:
                shutil.rmtree(self.runtime_dir, ignore_errors=True)
            raise

    def _prepare(self) -> None:
        p = self.profile
        r = p.router
        sec = p.secure
        self.runtime_dir = self.sup.runtime_dir or os.environ.get("RUNTIME_DIRECTORY", "").split(":")[0]
        if not self.runtime_dir:
            self.runtime_dir = tempfile.mkdtemp(prefix=f"tracker-up-{p.host}-")
            self._tmp_runtime = True
        os.makedirs(self.runtime_dir, exist_ok=True)
        default_proto = "tls" if sec else "tcp"
        listen = list(r.listen)
        if not listen and not r.zenoh_config:
            listen = [f"{default_proto}/127.0.0.1:{DEFAULT_PORT}"]
        if r.local:
            self.local = r.local
        else:
            self.local = local_endpoint(listen or (_config_listen(r.zenoh_config) if r.zenoh_config else []))
            if not self.local:
                raise C.ConfigError("router.local='': cannot tell how services reach the router "
                                    f"from listen={listen!r}; set router.local")
        if sec is not None:
            from services.supervisor import secure as S
            roles = sorted({e.role for e in p.enabled_services} | {sec.role})
            try:
                S.check_certs(sec.certs_dir, roles + (["router"] if r.enabled and not r.zenoh_config else []))
            except ValueError as e:
                raise C.ConfigError(str(e)) from None
            for role in roles:
                path = os.path.join(self.runtime_dir, f"client-{role}.json5")
                S.write_json5(path, S.client_config(role, sec.certs_dir, [self.local]),
                              f"generated by tracker up {p.path} for role {role}")
                self.client_configs[role] = path
            if r.enabled and not r.zenoh_config:
                self.router_config_path = os.path.join(self.runtime_dir, "router.json5")
                S.write_json5(self.router_config_path,
                              S.router_config(sec.certs_dir, listen, r.connect,
                                              site=p.site if sec.site_only else "*"),
                              f"generated by tracker up {p.path}")
        if r.enabled:
            argv = ["router"]
            if self.router_config_path:
                argv += ["--zenoh-config", self.router_config_path]
            else:
                for ep in listen:
                    argv += ["--listen", ep]
                for ep in r.connect:
                    argv += ["--connect", ep]
                if r.zenoh_config:
                    argv += ["--zenoh-config", r.zenoh_config]
            if r.log_level:
                argv += ["--log-level", r.log_level]
            self.router = _Child(None, "router", RestartTracker("router", self.policy, "always"),
                                 argv, {})
        for e in p.enabled_services:
            self.children[e.name] = _Child(e, e.name, RestartTracker(e.name, self.policy, e.restart),
                                           self.service_argv(e), dict(e.env))

    def service_argv(self, e: ServiceEntry) -> list[str]:
        p = self.profile
        if e.kind == "run":
            argv = ["run", e.service, "--instance", e.instance]
            for c in e.config:
                argv += ["-c", c]
            for s in e.set:
                argv += ["--set", s]
            if self.sup.state_dir:
                argv += ["--state-dir", self.sup.state_dir]
            if self.sup.log_level:
                argv += ["--log-level", self.sup.log_level]
        else:
            argv = ["sim", e.service]
        argv += ["--site", p.site, "--host", p.host, "--connect", self.local]
        if p.secure is not None:
            argv += ["--zenoh-config", self.client_configs[e.role]]
        return argv + list(e.args)

    def plan(self) -> str:
        """What `--check` prints."""
        p = self.profile
        lines = [f"profile {p.path}: site {p.site}, host {p.host}"
                 + (f" ({p.description})" if p.description else ""),
                 f"services reach the router at {self.local}"
                 + (" (mutual TLS, certificates in " + p.secure.certs_dir + ")" if p.secure else "")]
        if self.router:
            lines.append("router:    tracker " + " ".join(self.router.argv))
        else:
            lines.append("router:    none on this host")
        for c in self.children.values():
            lines.append(f"{c.name + ':':<10} tracker " + " ".join(c.argv)
                         + (f"   (env {c.env})" if c.env else ""))
        for name, e in p.services.items():
            if not e.enabled:
                lines.append(f"{name + ':':<10} (disabled)")
        pol = self.policy
        lines.append(f"restart: backoff {pol.backoff_initial_s:g} s x{pol.backoff_factor:g} up to "
                     f"{pol.backoff_max_s:g} s; failed after {pol.max_crashes} crashes within "
                     f"{pol.crash_window_s:g} s")
        return "\n".join(lines)

    # -- processes ----------------------------------------------------------------------
    def _spawn(self, c: _Child, now: float) -> None:
        from common.procs import ChildProcess
        env = dict(c.env)
        if self.sup.state_dir:
            env.setdefault("TRACKER_STATE_DIR", self.sup.state_dir)
        env.setdefault("TRACKER_SITE", self.profile.site)
        try:
            c.proc = ChildProcess(c.name, c.argv, env=env, on_line=self.out.child_line,
                                  die_with_parent=True)
        except OSError as e:
            log.error("%s: cannot start: %s", c.name, e)
            c.proc = None
            c.tracker.started(now)
            self._on_exit(c, now, 127)
            return
        c.tracker.started(now)
        what = "started" if c.tracker.starts == 1 else f"restarted (restart {c.tracker.restarts})"
        log.info("%s %s, pid %d", c.name, what, c.proc.pid)

    def _on_exit(self, c: _Child, now: float, rc: int | None) -> None:
        d = c.tracker.exited(now, rc)
        if d.action == "restart":
            log.warning("%s %s", c.name, d.reason)
        elif d.action == "fail":
            log.error("%s %s", c.name, d.reason)
        elif d.action == "done":
            (log.info if rc == 0 else log.warning)("%s %s", c.name, d.reason)

    def _start_router(self) -> bool:
        c = self.router
        if c is None:
            log.info("no router on this host; services use %s", self.local)
            return True
        from common.procs import wait_tcp_port
        port, host = self._local_port()
        if port is not None and wait_tcp_port(port, 0.05, host):
            log.error("something already listens at %s: another router (a second `tracker up` "
                      "or `tracker sim`?) is running on this host", self.local)
            return False
        self._spawn(c, time.monotonic())
        deadline = time.monotonic() + self.profile.router.ready_timeout_s
        while time.monotonic() < deadline and not self.stop.is_set():
            if not c.proc.alive():
                log.error("the router exited (%s) before accepting connections",
                          describe_exit(c.proc.p.returncode))
                return False
            if port is None or wait_tcp_port(port, 0.2, host):
                log.info("router accepts connections at %s", self.local)
                return True
        if self.stop.is_set():
            return False
        log.error("the router did not accept connections at %s within %g s", self.local,
                  self.profile.router.ready_timeout_s)
        return False

    def _local_port(self) -> tuple[int | None, str]:
        addr = self.local.partition("/")[2].split("#")[0]
        h, _, port = addr.rpartition(":")
        return (int(port) if port.isdigit() else None), (h.strip("[]") or "127.0.0.1")

    # -- the supervisor's own bus presence ------------------------------------------------
    def _open_bus(self) -> None:
        """Our status and `restart` parameter, on a background thread so a
        slow bus never holds up supervising."""
        from common.bus import Bus, BusConfig, open_session
        from common.runtime import LiveParams, Status
        p = self.profile
        zc = self.client_configs.get(p.secure.role, "") if p.secure else ""
        cfg = BusConfig(site=p.site, host=p.host, connect=[self.local], zenoh_config=zc)

        def opener():
            session = open_session(cfg, stop=self.stop)
            if session is None:
                return
            self._session = session
            bus = Bus(session, cfg, self.sup.instance)
            status = Status(bus, "supervisor")
            status.state = "running"
            params = None
            try:
                bus.declare_alive()
            except Exception as e:  # noqa: BLE001
                log.warning("cannot declare the supervisor on the bus: %s", e)
            try:
                from common.params import ParamRange
                params = LiveParams(bus, "supervisor", state_dir=self.runtime_dir)
                params.add("restart", lambda: "", self._request_restart,
                           ParamRange(0, 0, "", "restart a service (e.g. after it failed)",
                                      kind="choice", choices=tuple(self.children) or ("",)))
                params.serve()
            except Exception as e:  # noqa: BLE001 (status still works without it)
                log.warning("no live `restart` parameter: %s", e)
                params = None
            self.bus, self.status, self.params = bus, status, params
            status.run_publisher(self.stop, self.sup.status_period_s)

        self._bus_thread = threading.Thread(target=opener, name="up-bus", daemon=True)
        self._bus_thread.start()

    def _request_restart(self, name: str) -> None:
        self._restart_requests.append(name)

    def _update_status(self, now: float) -> None:
        st = self.status
        if st is None:
            return
        total = 0
        problems: dict[str, str] = {}
        counters: dict[str, int] = {}
        info: dict = {"profile": str(self.profile.path), "router_endpoint": self.local}
        for c in ([self.router] if self.router else []) + list(self.children.values()):
            t = c.tracker
            total += t.restarts
            counters[f"{c.name}.restarts"] = t.restarts
            info[f"{c.name}.state"] = t.state
            info[f"{c.name}.pid"] = c.proc.pid if (c.proc is not None and t.state == "running") else 0
            if t.last_exit is not None:
                info[f"{c.name}.last_exit"] = describe_exit(t.last_exit)
            recent = t.recent_crashes(now)
            if t.state == "failed":
                problems[c.name] = f"{c.name} FAILED: {t.reason}"
            elif t.state == "exited" and t.last_exit not in (0, None):
                problems[c.name] = f"{c.name} exited: {t.reason}"
            elif t.state == "backoff":
                problems[c.name] = f"{c.name} down, restarting ({describe_exit(t.last_exit)})"
            elif recent:
                problems[c.name] = (f"{c.name} restarted {recent}x within "
                                    f"{self.policy.crash_window_s:g} s (last "
                                    f"{describe_exit(t.last_exit)})")
        counters["restarts"] = total
        counters["failed"] = sum(1 for c in self.children.values() if c.tracker.state == "failed")
        st.counters = counters
        st.info = info
        st.problems = problems

    # -- the loop -----------------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        def handler(signum, _frame):
            if self.stop.is_set():
                log.warning("second %s: killing without waiting", signal.Signals(signum).name)
                self.hurry.set()
            else:
                log.info("received %s: stopping the services, then the router",
                         signal.Signals(signum).name)
            self.stop.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def run(self) -> int:
        rc = 0
        try:
            if not self._start_router():
                return 1
            self._open_bus()
            now = time.monotonic()
            for c in self.children.values():
                if self.stop.is_set():
                    break
                self._spawn(c, now)
            while not self.stop.is_set():
                rc = self.tick(time.monotonic())
                if rc:
                    break
                self.stop.wait(0.05)
        finally:
            self.shutdown()
        return rc

    def tick(self, now: float) -> int:
        """One pass: reap exits, decide, restart what is due. Returns non-zero
        when the supervisor must give up (the router failed)."""
        while self._restart_requests:
            name = self._restart_requests.popleft()
            c = self.children.get(name)
            if c is None:
                continue
            log.info("%s: restart requested", name)
            if c.proc is not None and c.proc.alive():
                c.proc.stop(self.sup.stop_timeout_s)
                c.tracker.state = "backoff"
            c.tracker.request_restart(now)
        for c in ([self.router] if self.router else []) + list(self.children.values()):
            if c.tracker.state == "running" and c.proc is not None and not c.proc.alive():
                self._on_exit(c, now, c.proc.p.returncode)
                if c is self.router and c.tracker.state == "failed":
                    log.error("the router keeps failing: giving up (the host's services "
                              "cannot work without it)")
                    return 1
            if c.tracker.due(now) and not self.stop.is_set():
                self._spawn(c, now)
        self._update_status(now)
        return 0

    def shutdown(self) -> None:
        live = [c for c in self.children.values() if c.proc is not None and c.proc.alive()]
        for c in self.children.values():
            c.tracker.stopping()
        if live:
            log.info("stopping %d service(s): %s", len(live), ", ".join(c.name for c in live))
        for c in live:
            c.proc.signal(signal.SIGINT)
        self._wait_or_kill(live)
        if self.status is not None:
            try:
                self.status.state = "stopping"
                self._update_status(time.monotonic())
                self.status.publish()
            except Exception:  # noqa: BLE001 (the session may be gone)
                pass
        if self.params is not None:
            self.params.close()
        if self.bus is not None:
            self.bus.close()
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # noqa: BLE001
                pass
        if self.router is not None and self.router.proc is not None:
            self.router.tracker.stopping()
            if self.router.proc.alive():
                self.router.proc.signal(signal.SIGINT)
                self._wait_or_kill([self.router])
            log.info("router stopped (%s)", describe_exit(self.router.proc.p.returncode))
        for c in self.children.values():
            if c.proc is not None and c.proc._log:
                c.proc.stop(0.1)
        self.out.close()
        if self._tmp_runtime:
            shutil.rmtree(self.runtime_dir, ignore_errors=True)
        log.info("all stopped")

    def _wait_or_kill(self, children: list[_Child]) -> None:
        deadline = time.monotonic() + self.sup.stop_timeout_s
        pending = list(children)
        while pending and time.monotonic() < deadline and not self.hurry.is_set():
            pending = [c for c in pending if c.proc.alive()]
            time.sleep(0.02)
        for c in pending:
            if c.proc.alive():
                log.warning("%s did not stop within %g s: SIGKILL", c.name, self.sup.stop_timeout_s)
                c.proc.kill9()
        for c in children:
            try:
                c.proc.p.wait(5)
            except Exception:  # noqa: BLE001
                pass
            if c is not self.router:
                log.info("%s stopped (%s)", c.name, describe_exit(c.proc.p.returncode))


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

