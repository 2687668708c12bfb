"""The supervisor: the restart-policy core with explicit time, profile
validation, and `tracker up` as a real process tree (router + ingest on a
pty + a service with a broken config): kill -9 restarts, repeated crashes
mark a service failed, SIGTERM (or the supervisor's own death) leaves no
child behind."""

from __future__ import annotations

import os
import signal
import threading
import time
import uuid
from pathlib import Path

import pytest

from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.codec.beacon import encode_v1
from common.config import ConfigError
from common.procs import ChildProcess, free_tcp_port, wait_tcp_port
from services.supervisor.process import Supervisor
from services.supervisor.profile import Profile, RestartPolicy, load_profile, local_endpoint
from services.supervisor.restart import RestartTracker, describe_exit

ROOT = Path(__file__).resolve().parents[1]
POLICY = RestartPolicy(backoff_initial_s=0.5, backoff_factor=2.0, backoff_max_s=4.0,
                       stable_after_s=30.0, max_crashes=5, crash_window_s=60.0)


# ---- the restart policy core (explicit time) ---------------------------------------------
def test_backoff_doubles_up_to_the_cap_then_resets_after_a_stable_run():
    p = RestartPolicy(backoff_initial_s=0.5, backoff_factor=2.0, backoff_max_s=4.0,
                      stable_after_s=30.0, max_crashes=100, crash_window_s=60.0)
    t = RestartTracker("svc", p)
    assert t.state == "pending" and t.due(0.0)
    now = 0.0
    t.started(now)
    delays = []
    for _ in range(6):
        now += 1.0                       # crashes one second after each start
        d = t.exited(now, -9)
        assert d.action == "restart" and t.state == "backoff"
        assert not t.due(now + d.delay_s - 1e-6) and t.due(now + d.delay_s)
        delays.append(d.delay_s)
        now += d.delay_s
        t.started(now)
    assert delays == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    assert t.restarts == 6 and t.starts == 7
    now += 31.0                           # a stable run: the next crash starts over
    d = t.exited(now, 1)
    assert d.action == "restart" and d.delay_s == 0.5
    assert "exit 1" in d.reason


def test_too_many_crashes_within_the_window_marks_failed():
    t = RestartTracker("svc", POLICY)
    now = 100.0
    t.started(now)
    for i in range(4):
        d = t.exited(now + 0.1, 2)
        assert d.action == "restart", i
        now = t.next_start_s
        t.started(now)
    d = t.exited(now + 0.1, 2)
    assert d.action == "fail" and t.state == "failed"
    assert "5 crashes within 60 s" in d.reason and "configuration error" in d.reason
    assert not t.due(now + 1e6)                     # never restarted by itself
    t.request_restart(now + 10)                     # ... unless an operator asks
    assert t.due(now + 10) and t.recent_crashes(now + 10) == 0


def test_crashes_outside_the_window_do_not_count():
    p = RestartPolicy(backoff_initial_s=0.1, max_crashes=3, crash_window_s=10.0, stable_after_s=5.0)
    t = RestartTracker("svc", p)
    now = 0.0
    for _ in range(20):                              # one crash every 6 s: never 3 in 10 s
        t.started(now)
        now += 6.0
        assert t.exited(now, -11).action == "restart"
        assert t.recent_crashes(now) <= 2
    assert t.state == "backoff"


def test_restart_modes_and_stopping():
    t = RestartTracker("oneshot", POLICY, "on-failure")
    t.started(0.0)
    d = t.exited(1.0, 0)
    assert d.action == "done" and t.state == "exited" and not t.due(99.0)
    t2 = RestartTracker("oneshot", POLICY, "on-failure")
    t2.started(0.0)
    assert t2.exited(1.0, 3).action == "restart"
    t3 = RestartTracker("never", POLICY, "never")
    t3.started(0.0)
    assert t3.exited(1.0, -9).action == "done"
    t4 = RestartTracker("svc", POLICY)
    t4.started(0.0)
    t4.stopping()
    assert t4.exited(1.0, 0).action == "stopped" and not t4.due(5.0)
    with pytest.raises(ValueError, match="allowed always, on-failure, never"):
        RestartTracker("x", POLICY, "sometimes")


def test_describe_exit():
    assert describe_exit(-9) == "killed by SIGKILL"
    assert describe_exit(2) == "exit 2 (configuration error)"
    assert describe_exit(0) == "exit 0"


# ---- profiles ------------------------------------------------------------------------------
def _write(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, needle", [
    ('site = "s"\nbogus = 1\n', "bogus: unknown key; allowed:"),
    ('[router]\nlisten = ["tcp/127.0.0.1:1"]\nlisen = []\n', "router.lisen: unknown key"),
    ('[supervisor]\nmax_crashes = 0\n', "max_crashes=0: allowed 1..1000"),
    ('[supervisor]\nbackoff_factor = "x"\n', "supervisor.backoff_factor='x': expected a finite number"),
    ('[services.ingest]\nrestart = "sometimes"\n', "restart='sometimes': allowed always, on-failure, never"),
    ('[services.foo]\n', "services.foo.service='foo': allowed ingest, estimator"),
    ('[services.ingest]\nconfig = ["nope.toml"]\n', "services.ingest.config[0]='nope.toml': no such file"),
    ('[services.ingest]\nset = ["port"]\n', "set='port': expected key=value"),
    ('[services.ingest]\ncolor = 1\n', "services.ingest.color: unknown key"),
    ('[services.sim-beacon]\nset = ["x=1"]\n', "simulators take their options as args"),
    ('[secure]\ncerts_dir = "/c"\nrole = "boss"\n', "role='boss': allowed"),
    ('[secure]\ncerts_dir = "/c"\n[router]\nlisten = ["tcp/127.0.0.1:7447"]\n',
     "router.listen='tcp/127.0.0.1:7447': the secure profile uses tls/ endpoints"),
    ('[router]\nenabled = false\n', "with enabled=false give the endpoint"),
    ('[services.a]\nservice = "ingest"\ninstance = "x"\n[services.b]\nservice = "ingest"\ninstance = "x"\n',
     "instance 'x' is used twice"),
    ('site = "a/b"\n', "site='a/b'"),
])
def test_profile_errors_name_key_value_and_allowed(tmp_path, text, needle):
    with pytest.raises(ConfigError) as e:
        load_profile(_write(tmp_path, text))
    assert needle in str(e.value)
    assert str(tmp_path / "p.toml") in str(e.value)


def test_profile_defaults_paths_and_command_lines(tmp_path):
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "site.toml").write_text("[site]\nlat_deg = 1.0\n")
    (tmp_path / "cfg" / "mast.toml").write_text('[ingest]\nport = "/dev/ttyUSB0"\n')
    prof = load_profile(_write(tmp_path, """
site = "field"
host = "mast"
config = ["cfg/site.toml"]
[router]
listen = ["tcp/0.0.0.0:7500"]
connect = ["tcp/192.168.50.11:7447"]
[services.ingest]
config = ["cfg/mast.toml"]
set = ["baud=115200"]
[services.sim-beacon]
args = ["--link", "/tmp/x.pty"]
[services.spare]
service = "logger"
enabled = false
"""))
    assert isinstance(prof, Profile) and prof.host == "mast"
    assert [e.name for e in prof.enabled_services] == ["ingest", "sim-beacon"]
    sim = prof.services["sim-beacon"]
    assert (sim.kind, sim.service, sim.instance) == ("sim", "beacon", "")
    sup = Supervisor(prof)
    try:
        sup.prepare()
        assert sup.local == "tcp/127.0.0.1:7500"
        assert sup.router.argv == ["router", "--listen", "tcp/0.0.0.0:7500",
                                   "--connect", "tcp/192.168.50.11:7447"]
        argv = sup.children["ingest"].argv
        assert argv[:4] == ["run", "ingest", "--instance", "ingest"]
        cfgs = [argv[i + 1] for i, a in enumerate(argv) if a == "-c"]
        assert cfgs == [str(tmp_path / "cfg" / "site.toml"), str(tmp_path / "cfg" / "mast.toml")]
        assert argv[argv.index("--set") + 1] == "baud=115200"
        assert argv[-6:] == ["--site", "field", "--host", "mast", "--connect", "tcp/127.0.0.1:7500"]
        assert sup.children["sim-beacon"].argv == [
            "sim", "beacon", "--site", "field", "--host", "mast", "--connect", "tcp/127.0.0.1:7500",
            "--link", "/tmp/x.pty"]
        assert "spare:" in sup.plan() and "(disabled)" in sup.plan()
    finally:
        sup.shutdown()


def test_local_endpoint():
    assert local_endpoint(["tcp/0.0.0.0:7447"]) == "tcp/127.0.0.1:7447"
    assert local_endpoint(["tcp/192.168.50.10:7447", "tcp/127.0.0.1:7448"]) == "tcp/127.0.0.1:7448"
    assert local_endpoint(["tls/[::]:7447"]) == "tls/[::1]:7447"
    assert local_endpoint(["tcp/192.168.50.10:7447"]) == "tcp/192.168.50.10:7447"
    assert local_endpoint(["tcp/127.0.0.1:0", "udp/127.0.0.1:7447"]) == ""


@pytest.mark.parametrize("name", ["single", "mast", "tripod", "laptop"])
def test_deploy_profiles_and_their_service_configs_are_valid(name):
    """Each shipped profile loads, its router config is readable, and every
    service's config files + overrides build that service's typed config."""
    import argparse
    import importlib

    from common.runtime import add_service_arguments, load_service_config
    from services.cli import SERVICES
    prof = load_profile(ROOT / "deploy" / "profiles" / f"{name}.toml")
    assert prof.services and prof.site == "field", name
    sup = Supervisor(prof)
    try:
        sup.prepare()
        assert sup.local == "tcp/127.0.0.1:7447"
        for c in sup.children.values():
            try:
                spec = importlib.import_module(SERVICES[c.entry.service]).SPEC
            except ImportError:          # a service (or its extra, e.g. rerun) not installed
                continue
            ap = argparse.ArgumentParser()
            add_service_arguments(ap)
            _cfg, bus_cfg = load_service_config(spec, ap.parse_args(c.argv[2:]))
            assert (bus_cfg.site, bus_cfg.host) == ("field", prof.host)
    finally:
        sup.shutdown()


@pytest.mark.parametrize("name", ["mast", "tripod", "laptop"])
def test_deploy_secure_profiles_load_and_ask_for_their_certificates(name, tmp_path):
    prof = load_profile(ROOT / "deploy" / "profiles" / f"{name}-secure.toml")
    assert prof.secure is not None and prof.secure.certs_dir == "/etc/tracker/certs"
    assert {e.role for e in prof.enabled_services} == set(prof.services)
    plain = load_profile(ROOT / "deploy" / "profiles" / f"{name}.toml")
    assert set(prof.services) == set(plain.services)
    if not os.path.isdir("/etc/tracker/certs"):
        with pytest.raises(ConfigError, match="missing ca.pem"):
            Supervisor(prof).prepare()


# ---- `tracker up` as a process tree ---------------------------------------------------------
def _pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


def _procs_with(site: str) -> list[int]:
    """Live processes of one `tracker up` run: the site is in the supervisor's
    command line (the profile's name) and in every child's environment."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read()
            with open(f"/proc/{d}/environ", "rb") as f:
                env = f.read()
        except OSError:
            continue
        if (site.encode() in cmd or f"TRACKER_SITE={site}".encode() in env.split(b"\0")) \
                and _pid_alive(int(d)):
            out.append(int(d))
    return out


BACKOFF_MAX_S = 1.0     # the test profile's [supervisor]
STOP_TIMEOUT_S = 2.0


class Up:
    """A `tracker up` process for a generated profile, and a bus client of its router."""

    def __init__(self, tmp: Path, services: str, *, supervisor: str = "", top: str = ""):
        from common.serialport import make_pty_pair
        self.site = "up" + uuid.uuid4().hex[:8]
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.master, self.slave = make_pty_pair()
        self.profile = tmp / f"{self.site}.toml"
        self.profile.write_text(f"""
site = "{self.site}"
host = "testhost"
{top}
[router]
listen = ["{self.endpoint}"]
[supervisor]
max_crashes = 3
crash_window_s = 60.0
backoff_initial_s = 0.2
backoff_max_s = {BACKOFF_MAX_S}
stop_timeout_s = {STOP_TIMEOUT_S}
state_dir = "{tmp / 'state'}"
log_dir = "{tmp / 'logs'}"
runtime_dir = "{tmp / f'run-{self.site}'}"
{supervisor}
{services.format(slave=self.slave)}
""")
        self.proc = ChildProcess("up", ["up", str(self.profile)], log_path=tmp / "up.log")
        self.bus = None
        self.statuses: dict[str, object] = {}

    def connect(self) -> Bus:
        assert wait_tcp_port(self.port, 90), self.output()      # tracker up starts its router first
        cfg = BusConfig(site=self.site, host="tester", connect=[self.endpoint])
        self.bus = Bus(open_session(cfg, stop=threading.Event()), cfg, "tester")
        self.bus.subscribe(T.SVC_STATUS, lambda m, k: self.statuses.__setitem__(m.instance, m))
        return self.bus

    def output(self) -> str:
        return self.proc.output()

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus.session.close()
        self.proc.stop(15)
        try:
            os.close(self.master)
        except OSError:
            pass
        for pid in _procs_with(self.site):     # belt and braces: nothing of ours survives
            os.kill(pid, signal.SIGKILL)


SERVICES = """
[services.ingest]
set = ["port={slave}", "reopen_interval_s=0.2"]
[services.broken]
service = "ingest"
set = ["baud=12", "port=/dev/null"]
"""


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    u = Up(tmp_path_factory.mktemp("up"), SERVICES)
    u.connect()
    yield u
    u.close()


def test_up_starts_router_then_services_and_forwards_their_logs(up):
    assert up.bus.wait_for_alive(["ingest", "supervisor"], 30), up.output()
    # the --set overrides reached the service: it reads our pty
    fixes = []
    up.bus.subscribe(T.RADIO_FIX, lambda m, k: fixes.append(m))

    def feed_and_check():       # a frame each try until one comes back: the path is up
        i = len(fixes) + int(time.monotonic() * 10) % 60000
        os.write(up.master, encode_v1(frame_id=i, timestamp_ms=i * 100, lat_deg=47.0, lon_deg=8.0,
                                      alt_msl_m=400.0))
        return bool(fixes)
    assert wait_until(feed_and_check, 20, poll_s=0.1), up.output()
    out = up.output()
    assert "router accepts connections" in out
    assert out.index("router accepts connections") < out.index("ingest started")
    assert "ingest | " in out and "ingest: started on host testhost" in out


def test_kill9_restarts_the_service_and_its_token_returns(up):
    assert up.bus.wait_for_alive(["ingest"], 30)
    assert wait_until(lambda: "ingest" in up.statuses, 10)
    old_pid = up.statuses["ingest"].pid
    events = []
    up.bus.session.liveliness().declare_subscriber(
        T.alive_key(up.site, "testhost", "ingest"), lambda s: events.append(str(s.kind)), history=True)
    # the live token comes first (history): the subscriber is in place before the kill
    assert wait_until(lambda: any("PUT" in e for e in events), 10), events
    events.clear()
    os.kill(old_pid, signal.SIGKILL)
    assert wait_until(lambda: any("DELETE" in e for e in events), 10), events
    assert wait_until(lambda: any("PUT" in e for e in events), 30), (events, up.output())
    assert wait_until(lambda: up.statuses["ingest"].pid not in (0, old_pid), 10)
    assert not _pid_alive(old_pid)
    assert "ingest killed by SIGKILL" in up.output()
    # the supervisor's own status reports the restart (what `tracker status` shows)
    assert wait_until(lambda: up.statuses["supervisor"].counters.get("ingest.restarts", 0) >= 1, 10)
    sup = up.statuses["supervisor"]
    assert sup.info["ingest.state"] == "running" and sup.host == "testhost"


def test_a_service_that_keeps_crashing_is_marked_failed(up):
    assert wait_until(lambda: "supervisor" in up.statuses
                      and up.statuses["supervisor"].info.get("broken.state") == "failed", 30), up.output()
    sup = up.statuses["supervisor"]
    assert sup.state == "degraded"
    assert any(p.startswith("broken FAILED: 3 crashes within 60 s") for p in sup.problems), sup.problems
    assert sup.counters["broken.restarts"] == 2 and sup.counters["failed"] == 1
    out = up.output()
    assert "broken | " in out and "baud=12: allowed" in out
    n = out.count("broken restarted")
    # not restarted forever: statuses published later than the longest backoff
    # (backoff_max_s, the supervisor's own clock) after it failed say the same
    t_failed_ns = sup.t_pub_ns
    assert wait_until(lambda: up.statuses["supervisor"].t_pub_ns > t_failed_ns + 2 * BACKOFF_MAX_S * 1e9, 20)
    assert up.statuses["supervisor"].counters["broken.restarts"] == 2
    assert up.output().count("broken restarted") == n == 2
    assert "ingest" in {i for _, i in up.bus.alive()}            # the others keep running


def test_sigterm_stops_services_then_router_and_leaves_no_child(tmp_path):
    up = Up(tmp_path, """
[services.ingest]
set = ["port={slave}", "reopen_interval_s=0.2"]
""")
    try:
        up.connect()
        _sigterm_stops_services_then_router(up)
    finally:
        up.close()


def _sigterm_stops_services_then_router(up):
    assert wait_until(lambda: up.statuses.get("supervisor") is not None
                      and up.statuses["supervisor"].info.get("router.pid", 0) > 0
                      and up.statuses["supervisor"].info.get("ingest.pid", 0) > 0, 20)
    info = up.statuses["supervisor"].info
    pids = [info["router.pid"], info["ingest.pid"]]
    assert all(_pid_alive(p) for p in pids)
    assert _procs_with(up.site)
    # a service that cannot honour SIGINT (stopped) is SIGKILLed after stop_timeout_s
    os.kill(info["ingest.pid"], signal.SIGSTOP)
    t0 = time.monotonic()
    up.proc.p.send_signal(signal.SIGTERM)
    assert up.proc.p.wait(30) == 0, up.output()
    assert time.monotonic() - t0 >= STOP_TIMEOUT_S - 0.1     # it waited stop_timeout_s first
    assert not [p for p in pids if _pid_alive(p)]
    assert _procs_with(up.site) == []
    out = up.output()
    assert f"ingest did not stop within {STOP_TIMEOUT_S:g} s: SIGKILL" in out
    assert "ingest stopped (killed by SIGKILL)" in out
    assert out.index("stopping 1 service(s): ingest") < out.index("ingest stopped") \
        < out.index("router stopped") < out.index("all stopped")
    assert "router: received SIGINT" in out          # the router got SIGINT after the services


def test_a_killed_supervisor_takes_its_children_with_it(tmp_path):
    u = Up(tmp_path, """
[services.ingest]
set = ["port={slave}"]
""")
    try:
        u.connect()
        assert u.bus.wait_for_alive(["ingest", "supervisor"], 30), u.output()
        assert len(_procs_with(u.site)) >= 3            # supervisor, router, ingest
        u.proc.p.send_signal(signal.SIGKILL)
        u.proc.p.wait(10)
        assert wait_until(lambda: _procs_with(u.site) == [], 15), _procs_with(u.site)
    finally:
        u.close()


def test_up_refuses_to_start_over_another_router(router, tmp_path):
    """`router` (conftest) already listens: a second router there would
    not be ours, and its services would join the wrong network."""
    prof = _write(tmp_path, f'site = "x{uuid.uuid4().hex[:6]}"\n[router]\nlisten = ["{router}"]\n'
                            '[services.ingest]\nset = ["port=/dev/null"]\n')
    p = ChildProcess("up", ["up", str(prof)], log_path=tmp_path / "up.log")
    assert p.p.wait(30) == 1
    out = p.output()
    assert f"something already listens at {router}" in out and "ingest started" not in out
