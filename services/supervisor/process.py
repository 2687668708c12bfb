"""The process shell of `tracker up`: the router and the services as child
processes, their output forwarded, restarts applied, the status published
and the stop in order (services first, then the router).
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass

from common import config as C
from services.supervisor.profile import (
    DEFAULT_PORT,
    Profile,
    ServiceEntry,
    _config_listen,
    local_endpoint,
    log,
)
from services.supervisor.restart import (
    RestartTracker,
    describe_exit,
)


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
