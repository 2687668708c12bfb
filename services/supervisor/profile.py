"""The host profile of `tracker up` (see services/supervisor/service.py): its
sections, validation (every bad value named with the file, key and what is
allowed), and where the router listens.
"""

from __future__ import annotations

import logging
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

from common import config as C
from common import topics as T
from common.params import check_param, declared, param, param_like
from services.supervisor.secure import ROLES

log = logging.getLogger("up")

KINDS = ("run", "sim")
# the roles a service or the supervisor may hold (the router's is the router's own)
SERVICE_ROLES = tuple(r for r in ROLES if r != "router")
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


@declared
@dataclass
class SecureSection:
    certs_dir: str = ""
    role: str = param("supervisor", choices=SERVICE_ROLES, doc="the supervisor's own certificate role")
    site_only: bool = True

    def __post_init__(self) -> None:
        if not self.certs_dir:
            raise ValueError("certs_dir='': give the directory holding ca.pem and the role "
                             "certificates (deploy/secure/make-certs.sh)")


@declared
@dataclass
class ServiceEntry:
    kind: str = param("", choices=("", *KINDS),
                      doc="run: a service; sim: a simulator; '' = from the name (sim-* are simulators)")
    service: str = ""
    instance: str = ""
    config: list[str] = field(default_factory=list)
    set: list[str] = field(default_factory=list)
    args: list[str] = field(default_factory=list)
    env: dict = field(default_factory=dict)
    enabled: bool = True
    restart: str = param("always", choices=RESTART_MODES, doc="when the supervisor restarts it")
    role: str = param("", choices=("", *SERVICE_ROLES),
                      doc="its certificate role with [secure] ('' = the service's own; simulators name one)")
    name: str = ""          # the table name (filled by load_profile)

    def __post_init__(self) -> None:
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
            # the role (declared on ServiceEntry.role) defaults to the service's own,
            # which must be a role too; a simulator has none of its own
            role = e.role or (e.service if e.kind == "run" else "")
            try:
                check_param(f"{where}.role", role, kind="choice", choices=SERVICE_ROLES)
            except ValueError as ex:
                raise C.ConfigError(str(ex) + (" (simulators have no role of their own: name one)"
                                               if e.kind == "sim" and not e.role else "")) from None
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
    import json

    import zenoh
    try:
        eps = json.loads(zenoh.Config.from_file(path).get_json("listen/endpoints"))
    except Exception as e:  # noqa: BLE001 (reported with the file name)
        raise C.ConfigError(f"router.zenoh_config={path!r}: cannot read: {e}") from None
    if isinstance(eps, dict):
        eps = eps.get("router", [])
    return list(eps or [])
