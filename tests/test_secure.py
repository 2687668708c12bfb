"""The secure profile against a real router: certificates made by
deploy/secure/make-certs.sh, a router (`tracker router --zenoh-config`)
with mutual TLS and the role-based access control of
services/supervisor/secure.py on a free loopback port, and in-process
clients holding one role's certificate each.

What is checked: no certificate, a certificate from another CA, or plain
tcp cannot connect; only the pointing role's setpoints reach a gimbal-role
subscriber; an operator changes a parameter through the owning service's
queryable (which validates) and a viewer cannot; a read-only viewer receives
the track, the health of every service, and cannot publish; `tracker up`
with a [secure] table runs its router and services over mutual TLS."""

from __future__ import annotations

import json
import sys
import os
import shutil
import signal
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from common import messages as M
from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.procs import ChildProcess, free_tcp_port, wait_tcp_port
from common.param_client import param_query
from services.supervisor import secure as S

ROOT = Path(__file__).resolve().parents[1]
MAKE_CERTS = ROOT / "deploy" / "secure" / "make-certs.sh"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None,
                                reason="openssl is needed to make the certificates")

SITE = "sec" + uuid.uuid4().hex[:6]


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    subprocess.run(["sh", str(MAKE_CERTS), str(d / "site")], check=True, capture_output=True)
    subprocess.run(["sh", str(MAKE_CERTS), str(d / "other"), "pointing", "viewer"], check=True,
                   capture_output=True, env={**os.environ, "CA_NAME": "another CA"})
    return d


@pytest.fixture(scope="module")
def secure_router(certs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secrouter")
    port = free_tcp_port()
    ep = f"tls/127.0.0.1:{port}"
    conf = S.write_json5(tmp / "router.json5",
                         S.router_config(str(certs / "site"), [ep], [], site=SITE))
    p = ChildProcess("router", ["router", "--zenoh-config", str(conf)], log_path=tmp / "router.log")
    if not wait_tcp_port(port, 20):
        out = p.output()
        p.stop()
        pytest.fail(f"secure router did not start:\n{out}")
    yield ep, tmp
    p.stop()
    if p.p.returncode not in (0, None):
        print(p.output())


class Clients:
    """Sessions and typed buses, one per role, closed at teardown."""

    def __init__(self, ep: str, certs: Path, tmp: Path):
        self.ep, self.certs, self.tmp = ep, certs, tmp
        self.buses: list[Bus] = []

    def config_file(self, role: str, certs_dir: Path | None = None) -> str:
        d = certs_dir or self.certs / "site"
        path = self.tmp / f"client-{role}-{d.name}.json5"
        S.write_json5(path, S.client_config(role, str(d), [self.ep]))
        return str(path)

    def bus(self, role: str, instance: str = "", host: str = "h") -> Bus:
        cfg = BusConfig(site=SITE, host=host, connect=[self.ep], zenoh_config=self.config_file(role))
        b = Bus(open_session(cfg), cfg, instance)
        self.buses.append(b)
        return b

    def close(self) -> None:
        for b in self.buses:
            b.close()
            try:
                b.session.close()
            except Exception:
                pass


@pytest.fixture
def clients(secure_router, certs, tmp_path):
    c = Clients(secure_router[0], certs, tmp_path)
    yield c
    c.close()


def _open_fails(conf: dict) -> float:
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        s.close()
    return time.monotonic() - t0


def test_no_certificate_another_ca_or_plain_tcp_cannot_connect(secure_router, certs, clients):
    ep = secure_router[0]
    site = certs / "site"
    other = certs / "other"
    base = {"mode": "client", "connect": {"endpoints": [ep]},
            "scouting": {"multicast": {"enabled": False}}}
    # TLS, trusts the CA, but presents no client certificate
    no_cert = dict(base, transport={"link": {"tls": {
        "root_ca_certificate": str(site / "ca.pem"), "enable_mtls": True,
        "verify_name_on_connect": True}}})
    assert _open_fails(no_cert) < 5
    # a certificate with a role's name, signed by another CA
    foreign = dict(base, transport={"link": {"tls": {
        "root_ca_certificate": str(site / "ca.pem"), "enable_mtls": True,
        "connect_certificate": str(other / "pointing.pem"),
        "connect_private_key": str(other / "pointing.key")}}})
    assert _open_fails(foreign) < 5
    # the same, trusting only its own CA (the router's certificate is refused too)
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_file(clients.config_file("pointing", other))).close()
    # plain tcp to the TLS port
    assert _open_fails(dict(base, connect={"endpoints": ["tcp/" + ep.split("/", 1)[1]]})) < 5
    # ... while the right certificate connects
    zenoh.open(zenoh.Config.from_file(clients.config_file("viewer"))).close()


def test_only_the_pointing_role_moves_the_gimbal(clients):
    gimbal = clients.bus("gimbal", "gimbal")
    got: list[M.GimbalSetpoint] = []
    gimbal.subscribe(T.POINTING_SETPOINT, lambda m, k: got.append(m))
    pubs = {role: clients.bus(role, role).publisher(T.POINTING_SETPOINT)
            for role in ("operator", "viewer", "estimator", "zoom", "gimbal", "pointing")}
    assert pubs["pointing"].wait_for_subscribers(10)
    for _ in range(3):
        for role, pub in pubs.items():
            if role != "gimbal":    # the gimbal's own put would reach its own session locally
                pub.put(M.GimbalSetpoint(mode="track", reason=f"from {role}"))
        time.sleep(0.1)
    assert wait_until(lambda: any(m.reason == "from pointing" for m in got), 10)
    time.sleep(0.5)
    assert {m.reason for m in got} == {"from pointing"}, [m.reason for m in got]

    # only the gimbal role publishes gimbal feedback and commands
    viewer = clients.bus("viewer")
    seen: list[tuple[str, str]] = []
    for topic in (T.GIMBAL_FEEDBACK, T.GIMBAL_COMMAND, T.GIMBAL_EVENT):
        viewer.subscribe(topic, lambda m, k: seen.append((k.split("/", 2)[2], getattr(m, "reason", "")
                                                          or getattr(m, "text", "") or "fb")))
    time.sleep(0.5)
    clients.bus("pointing", "p2").publisher(T.GIMBAL_COMMAND).put(M.GimbalCommand(reason="forged"))
    clients.bus("operator").publisher(T.GIMBAL_EVENT).put(M.GimbalEvent(text="forged"))
    g = {t: gimbal.publisher(t) for t in (T.GIMBAL_FEEDBACK, T.GIMBAL_COMMAND, T.GIMBAL_EVENT)}
    g[T.GIMBAL_COMMAND].put(M.GimbalCommand(reason="real"))
    g[T.GIMBAL_EVENT].put(M.GimbalEvent(text="real"))
    g[T.GIMBAL_FEEDBACK].put(M.GimbalFeedback())
    assert wait_until(lambda: len(seen) >= 3, 10), seen
    time.sleep(0.3)
    assert sorted(seen) == [("gimbal/command", "real"), ("gimbal/event", "real"),
                            ("gimbal/feedback", "fb")]


def test_only_a_topics_publishing_role_publishes_its_batches(clients):
    """The ACL derives the batch keys from the registry's flag: the gimbal
    role's gimbal/command batches reach a viewer; a batch of gimbal/command
    forged by the operator role never does."""
    viewer = clients.bus("viewer")
    seen: list[str] = []
    viewer.subscribe_batches(T.GIMBAL_COMMAND, lambda ss, k: seen.extend(
        M.GimbalCommand.decode(s.payload).reason for s in ss))
    real = clients.bus("gimbal", "gimbal").publisher(T.GIMBAL_COMMAND)
    forged = clients.bus("operator", "op").publisher(T.BATCH_OF["gimbal/command"])
    assert real.wait_for_subscribers(10)
    time.sleep(0.3)
    forged.put(M.SampleBatch(topic="gimbal/command", samples=[M.GimbalCommand(reason="forged").encode()]))
    real.put(M.GimbalCommand(reason="real"))
    assert wait_until(lambda: "real" in seen, 10), seen
    time.sleep(0.5)
    assert seen == ["real"]


def test_the_latest_setpoint_is_answered_only_by_the_pointing_role(clients):
    """Zoom asks for the latest setpoint (a get, not a subscription): the
    pointing role's answer reaches it; the same queryable declared by another
    role (operator) is never asked / never heard."""
    zoom = clients.bus("zoom", "zoom")
    forged = clients.bus("operator", "op").publisher(T.POINTING_SETPOINT)
    real = clients.bus("pointing", "pointing").publisher(T.POINTING_SETPOINT)
    forged._latest_payload = M.GimbalSetpoint(mode="track", reason="forged", slant_range_m=1.0).encode()
    real.put(M.GimbalSetpoint(mode="track", reason="real", slant_range_m=250.0))
    reader = zoom.latest_reader(T.POINTING_SETPOINT, 0.05)
    seen = []

    def ask():
        reader.poll()
        if reader.latest is not None:
            seen.append(reader.latest.reason)
        return len(seen) >= 20

    assert wait_until(ask, 15, poll_s=0.02)
    assert set(seen) == {"real"}, seen
    assert reader.latest.slant_range_m == 250.0
    assert forged.latest_requests == 0


def test_an_operator_changes_a_parameter_through_the_service_a_viewer_cannot(clients, tmp_path):
    from common.params import ParamRange
    from common.runtime import LiveParams

    svc = clients.bus("pointing", "pointing", host="tripod")
    value = {"latency_s": 0.1}
    params = LiveParams(svc, "pointing", state_dir=str(tmp_path / "state"))
    params.add("latency_s", lambda: value["latency_s"], lambda v: value.__setitem__("latency_s", v),
               ParamRange(0.0, 1.0, "s", "lead time"))
    params.serve()
    try:
        op = clients.bus("operator", host="laptop")
        viewer = clients.bus("viewer", host="laptop")
        assert wait_until(lambda: bool(param_query(op, "tripod/pointing", "get", timeout_s=1.0)), 10)
        r = param_query(op, "tripod/pointing", "set", "latency_s", "0.25")
        assert r and r[0]["ok"], r
        # `tracker param get pointing` (any host: a wildcard key) is allowed too
        r = param_query(op, "pointing", "get")
        assert r and r[0]["params"] == {"latency_s": 0.25}, r
        assert value["latency_s"] == 0.25
        # the owning service validates what the operator asks
        r = param_query(op, "tripod/pointing", "set", "latency_s", "7")
        assert r and not r[0]["ok"] and "latency_s" in r[0]["error"]
        assert value["latency_s"] == 0.25
        # a viewer's requests never reach the service: no reply, nothing changed
        assert param_query(viewer, "tripod/pointing", "get", timeout_s=1.0) == []
        assert param_query(viewer, "tripod/pointing", "set", "latency_s", "0.5", timeout_s=1.0) == []
        assert value["latency_s"] == 0.25
        # other service roles may not send requests either
        est = clients.bus("estimator", "estimator")
        assert param_query(est, "tripod/pointing", "set", "latency_s", "0.5", timeout_s=1.0) == []
    finally:
        params.close()

    # manual pointing: the operator may ask, a viewer may not
    got = []
    svc.subscribe(T.POINTING_MANUAL, lambda m, k: got.append(m.by))
    time.sleep(0.5)
    op.publisher(T.POINTING_MANUAL).put(M.ManualRequest(action="release", by="operator"))
    viewer.publisher(T.POINTING_MANUAL).put(M.ManualRequest(action="release", by="viewer"))
    assert wait_until(lambda: "operator" in got, 10)
    time.sleep(0.3)
    assert got == ["operator"]


def test_a_read_only_viewer_receives_the_track_and_health_and_cannot_publish(clients):
    est = clients.bus("estimator", "estimator", host="mast")
    est.declare_alive()
    viewer = clients.bus("viewer", host="laptop")
    logger = clients.bus("logger", "logger")
    tracks, logged = [], []
    viewer.subscribe(T.TRACK_STATE, lambda m, k: tracks.append(m))
    logger.subscribe(T.TRACK_STATE, lambda m, k: logged.append(m.status))
    pub = est.publisher(T.TRACK_STATE)
    assert pub.wait_for_subscribers(10)
    for i in range(5):
        pub.put(M.TrackState(status="tracking", fix_seq=i))
        time.sleep(0.02)
    assert wait_until(lambda: len(tracks) >= 5, 10)
    assert [m.fix_seq for m in tracks[-5:]] == list(range(5))
    # health is readable by every authenticated role
    assert ("mast", "estimator") in viewer.alive()
    statuses = []
    viewer.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m.instance))
    time.sleep(0.3)
    est.publisher(T.SVC_STATUS).put(M.ServiceStatus(service="estimator", instance="estimator"))
    assert wait_until(lambda: "estimator" in statuses, 10)
    # the viewer cannot publish: its track samples and status reach nobody
    viewer.publisher(T.TRACK_STATE).put(M.TrackState(status="lost", fix_seq=99))
    viewer.publisher(T.SVC_STATUS).put(M.ServiceStatus(service="fake", instance="fake"))
    time.sleep(0.5)
    assert "lost" not in logged and len(logged) >= 5
    # nor declare a liveliness token that others would see
    viewer.session.liveliness().declare_token(T.alive_key(SITE, "laptop", "fake"))
    time.sleep(0.3)
    assert ("laptop", "fake") not in logger.alive()


def test_checked_in_templates_match_the_generator(tmp_path):
    S.write_templates(tmp_path)
    shipped = ROOT / "deploy" / "secure"
    for f in sorted(tmp_path.glob("*.json5")):
        assert (shipped / f.name).read_text() == f.read_text(), \
            f"deploy/secure/{f.name} is stale: python -m services.supervisor.secure templates deploy/secure"
        zenoh.Config.from_file(str(shipped / f.name))      # Zenoh accepts it


def test_client_config_refuses_unknown_roles_and_plain_endpoints():
    with pytest.raises(ValueError, match="allowed supervisor, ingest"):
        S.client_config("admin", "/c", ["tls/127.0.0.1:7447"])
    with pytest.raises(ValueError, match="tls/ endpoints only"):
        S.client_config("viewer", "/c", ["tcp/127.0.0.1:7447"])
    ac = S.access_control("field")
    assert ac["default_permission"] == "deny"
    pol = {p["id"]: p["rules"] for p in ac["policies"]}
    rules = {r["id"]: r for r in ac["rules"]}
    setpoint_writers = {pid for pid, rs in pol.items() for r in rs
                        if "put" in rules[r]["messages"] and "ingress" in rules[r]["flows"]
                        and any(k in ("tracker/field/pointing/setpoint", "**")
                                for k in rules[r]["key_exprs"])}
    assert setpoint_writers == {"pointing", "router"}


def test_tracker_up_secure_profile_runs_services_over_mutual_tls(certs, tmp_path, clients):
    from common.codec.beacon import encode_v1
    from common.serialport import make_pty_pair
    master, slave = make_pty_pair()
    site = "sup" + uuid.uuid4().hex[:6]
    port = free_tcp_port()
    prof = tmp_path / "secure.toml"
    prof.write_text(f"""
site = "{site}"
host = "mast"
[router]
listen = ["tls/127.0.0.1:{port}"]
[secure]
certs_dir = "{certs / 'site'}"
[supervisor]
stop_timeout_s = 5.0
[services.ingest]
set = ["port={slave}"]
""")
    up = ChildProcess("up", ["up", str(prof)], log_path=tmp_path / "up.log")
    viewer = None
    try:
        assert wait_tcp_port(port, 30), up.output()
        ep = f"tls/127.0.0.1:{port}"
        cfg = BusConfig(site=site, host="laptop", connect=[ep],
                        zenoh_config=str(S.write_json5(tmp_path / "v.json5", S.client_config(
                            "viewer", str(certs / "site"), [ep]))))
        viewer = Bus(open_session(cfg, stop=threading.Event()), cfg, "")
        assert viewer.wait_for_alive(["ingest", "supervisor"], 30), up.output()
        fixes = []
        viewer.subscribe(T.RADIO_FIX, lambda m, k: fixes.append(m))
        time.sleep(0.5)

        def feed():
            i = int(time.monotonic() * 10) % 60000
            os.write(master, encode_v1(frame_id=i, timestamp_ms=i * 100, lat_deg=1.0, lon_deg=2.0,
                                       alt_msl_m=3.0))
            return bool(fixes)
        assert wait_until(feed, 20, poll_s=0.1), up.output()
    finally:
        if viewer is not None:
            viewer.close()
            viewer.session.close()
        up.p.send_signal(signal.SIGTERM)
        rc = up.stop(20)
        os.close(master)
    assert rc == 0, up.output()


# ---- the documented operator and viewer commands (docs/security.md), as written ----------
def _tracker(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("TRACKER_CONNECT", "TRACKER_SITE")}
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True,
                          text=True, timeout=timeout_s, env=env, cwd=ROOT)


def _client_config_as_documented(certs: Path, role: str, ep: str, out: Path) -> Path:
    subprocess.run([sys.executable, "-m", "services.supervisor.secure", "client", "--role", role,
                    "--certs-dir", str(certs / "site"), "--connect", ep, "-o", str(out)],
                   check=True, capture_output=True, cwd=ROOT)
    return out


def test_documented_commands_with_only_a_zenoh_config_reach_the_secure_router(secure_router, certs,
                                                                              tmp_path, clients):
    ep = secure_router[0]
    operator = _client_config_as_documented(certs, "operator", ep, tmp_path / "operator.json5")
    viewer = _client_config_as_documented(certs, "viewer", ep, tmp_path / "viewer.json5")
    pointing = _client_config_as_documented(certs, "pointing", ep, tmp_path / "client-pointing.json5")
    site = SITE
    # a service started with only --zenoh-config connects (and says where the endpoint came from)
    env = {"TRACKER_STATE_DIR": str(tmp_path / "state")}
    svc = ChildProcess("pointing", ["run", "pointing", "--site", site, "--host", "tripod",
                                    "--zenoh-config", str(pointing)],
                       log_path=tmp_path / "pointing.log", env=env)
    assert "TRACKER_CONNECT" not in os.environ
    try:
        watcher = clients.bus("operator", host="laptop")
        assert watcher.wait_for_alive(["pointing"], 30), svc.output()
        assert f"connect {ep} (the Zenoh config {pointing})" in svc.output()

        # tracker status --site field --zenoh-config ~/operator.json5
        r = _tracker("status", "--site", site, "--zenoh-config", str(operator))
        assert r.returncode == 0, r.stdout + r.stderr
        assert "pointing" in r.stdout and "tripod" in r.stdout
        assert f"connect {ep} (the Zenoh config {operator})" in r.stderr

        # tracker param get <host>/<instance>.<name> with the operator config
        r = _tracker("param", "get", "tripod/pointing.latency_s", "--site", site,
                     "--zenoh-config", str(operator))
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.startswith("tripod/pointing.latency_s = ")

        # tracker echo track/state --site field --zenoh-config ~/viewer.json5
        est = clients.bus("estimator", "estimator", host="mast")
        pub = est.publisher(T.TRACK_STATE)
        echo = subprocess.Popen([sys.executable, "-m", "services.cli", "echo", "track/state",
                                 "--site", site, "--zenoh-config", str(viewer), "-n", "1",
                                 "--timeout", "30"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                env={k: v for k, v in os.environ.items() if k != "TRACKER_CONNECT"})
        try:
            assert pub.wait_for_subscribers(30), "tracker echo never subscribed"
            deadline = time.monotonic() + 30
            while echo.poll() is None and time.monotonic() < deadline:
                pub.put(M.TrackState(status="tracking", fix_seq=7))
                time.sleep(0.1)
            out, err = echo.communicate(timeout=10)
        finally:
            if echo.poll() is None:
                echo.kill()
        assert echo.returncode == 0, out + err
        assert "tracking" in out and f"(the Zenoh config {viewer})" in err

        # an explicit --connect overrides the file's endpoints (here: a port nobody listens on)
        dead = f"tls/127.0.0.1:{free_tcp_port()}"
        r = _tracker("status", "--site", site, "--zenoh-config", str(operator), "--connect", dead)
        assert r.returncode != 0
        assert f"connect {dead} (--connect)" in r.stderr
        assert "Traceback" not in r.stderr
    finally:
        svc.stop()
