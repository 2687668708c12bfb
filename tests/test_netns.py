"""Several "hosts" on one machine: network namespaces joined by veth pairs.

The `lab` fixture (a `NetLab`) creates namespaces with unique names
(`trk<pid><rand>-<host>`), veth links with link-local addresses
(169.254.<link>.1 and .2 /24, inside the namespaces only), starts
`tracker ...` processes inside them (ChildProcess with netns=), and at
teardown — also after a failure — stops every process it started, kills
whatever is left in its namespaces, and deletes them.

    def test_something(lab):
        mast, tripod = lab.host("mast"), lab.host("tripod")
        link = lab.link(mast, tripod)             # mast 169.254.1.1, tripod 169.254.1.2
        mast.router(link)                         # `tracker router`: loopback, link, unix socket
        tripod.up(f'''                            # or a whole host under `tracker up`
            [router]
            listen = {json.dumps(tripod.listen_endpoints(link))}
            connect = ["tcp/{link.addr(mast)}:7447"]
            [services.pointing]
            ''')
        obs = lab.observer(tripod)                # a typed Bus in the test process
        st = Statuses(obs)                        # latest status of every service
        os.kill(st.pid("tripod", "pointing"), signal.SIGKILL)   # kill tests
        with link.partitioned(5.0): ...           # link down for 5 s, then up again

Processes in a namespace reach their host's router on tcp/127.0.0.1:7447
(each namespace has its own loopback). The test process stays in the root
namespace and observes through a unix socket every lab router also listens
on (`Host.listen_endpoints()` includes it, `lab.observer(host)` connects a
typed Bus to it; a partition does not cut it), or through processes it
starts inside (e.g. `tracker echo <topic> --json`, parsed by
`Host.json_lines()`). `_three_hosts(lab)` brings up the mast (radio
simulator, ingest, estimator) and the tripod (gimbal simulator, pointing,
gimbal) under `tracker up`, and the laptop's router.

Needs root and iproute2; skipped with the reason otherwise.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest

from common.bus import wait_until
from common.codec.beacon import encode_v1
from common.procs import ChildProcess

ROUTER_PORT = 7447


def _skip_reason() -> str | None:
    if os.geteuid() != 0:
        return "needs root: network namespaces (ip netns) are created as root"
    if shutil.which("ip") is None:
        return "needs iproute2: the `ip` command is missing"
    probe = f"trkprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


_REASON = _skip_reason()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(_REASON is not None, reason=_REASON or "")]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


class Host:
    """One namespace: a "host" with its own loopback and links."""

    def __init__(self, lab: "NetLab", name: str):
        self.lab = lab
        self.name = name
        self.ns = f"{lab.prefix}-{name}"
        self.procs: list[ChildProcess] = []
        _ip("netns", "add", self.ns)
        lab.namespaces.append(self.ns)
        _ip("-n", self.ns, "link", "set", "lo", "up")

    def start(self, *args: str, name: str | None = None, env: dict | None = None) -> ChildProcess:
        """`tracker <args>` inside this namespace, output to a file in the lab dir."""
        name = name or "-".join(a for a in args[:2] if not a.startswith("-"))
        e = {"TRACKER_SITE": self.lab.site, "TRACKER_STATE_DIR": str(self.lab.tmp / "state" / self.name)}
        e.update(env or {})
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
        log = self.lab.tmp / f"{self.name}-{safe}-{len(self.procs)}.log"
        p = ChildProcess(f"{self.name}/{name}", list(args), env=e, log_path=log, netns=self.ns)
        self.procs.append(p)
        return p

    @property
    def unix_endpoint(self) -> str:
        """A unix socket of this host's router: the test process (root
        namespace) observes through it, and it is not cut by a partition."""
        return f"unixsock-stream/{self.lab.sock_dir}/{self.name}.sock"

    def listen_endpoints(self, *links: "Link", proto: str = "tcp", observer: bool = True) -> list[str]:
        eps = [f"{proto}/127.0.0.1:{ROUTER_PORT}"]
        eps += [f"{proto}/{ln.addr(self)}:{ROUTER_PORT}" for ln in links]
        if observer and proto == "tcp":
            eps.append(self.unix_endpoint)
        return eps

    def router(self, *links: "Link", connect: tuple[str, ...] = (),
               certs: Path | None = None) -> ChildProcess:
        """`tracker router` on loopback, on this host's end of each link and
        (plain profile) on a unix socket for observers; with `certs`
        (make-certs.sh output) the secure profile: tls/ endpoints, mutual
        TLS, access control."""
        proto = "tls" if certs else "tcp"
        listen = self.listen_endpoints(*links, proto=proto)
        if certs:
            from services.supervisor import secure as S
            conf = S.write_json5(self.lab.tmp / f"{self.name}-router.json5",
                                 S.router_config(str(certs), listen, list(connect)))
            args = ["router", "--zenoh-config", str(conf)]
        else:
            args = ["router"]
            for ep in listen:
                args += ["--listen", ep]
            for c in connect:
                args += ["--connect", c]
        p = self.start(*args, name="router")
        assert self.wait_listening(ROUTER_PORT, 20), p.output()
        return p

    def client_args(self, role: str, certs: Path | None) -> list[str]:
        """Bus arguments for a `tracker` client of this host's router (with a
        role's certificate in the secure profile)."""
        if not certs:
            return ["--connect", f"tcp/127.0.0.1:{ROUTER_PORT}"]
        from services.supervisor import secure as S
        ep = f"tls/127.0.0.1:{ROUTER_PORT}"
        conf = S.write_json5(self.lab.tmp / f"{self.name}-client-{role}.json5",
                             S.client_config(role, str(certs), [ep]))
        return ["--connect", ep, "--zenoh-config", str(conf)]

    def up(self, profile: str, name: str = "up") -> ChildProcess:
        """`tracker up` with a profile (site and host filled in when absent)."""
        text = textwrap.dedent(profile)
        head = ""
        if "\nsite" not in "\n" + text:
            head += f'site = "{self.lab.site}"\n'
        if "\nhost" not in "\n" + text:
            head += f'host = "{self.name}"\n'
        path = self.lab.tmp / f"{self.name}-{name}.toml"
        path.write_text(head + text)
        return self.start("up", str(path), name=name)

    def run(self, *cmd: str, timeout: float = 10.0) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.ns, *cmd], capture_output=True,
                              text=True, timeout=timeout)

    def wait_listening(self, port: int, timeout_s: float) -> bool:
        def listening():
            r = self.run("ss", "-Htln", f"sport = :{port}")
            return r.returncode == 0 and bool(r.stdout.strip())
        return wait_until(listening, timeout_s, poll_s=0.1)

    @staticmethod
    def json_lines(p: ChildProcess) -> list[dict]:
        out = []
        for line in p.output().splitlines():
            if line.startswith("{"):
                try:
                    out.append(json.loads(line))
                except ValueError:
                    pass      # a line being written
        return out


class Link:
    """A veth pair between two hosts, 169.254.<index>.1 (a) and .2 (b)."""

    def __init__(self, lab: "NetLab", a: Host, b: Host, index: int):
        if not 1 <= index <= 254:
            raise ValueError(f"link index {index}: at most 254 links")
        self.a, self.b, self.index = a, b, index
        self.if_a = f"l{index}-{b.name}"[:15]
        self.if_b = f"l{index}-{a.name}"[:15]
        # created directly inside the namespaces: no name ever appears in the root namespace
        _ip("link", "add", self.if_a, "netns", a.ns, "type", "veth",
            "peer", "name", self.if_b, "netns", b.ns)
        for host, ifname, n in ((a, self.if_a, 1), (b, self.if_b, 2)):
            _ip("-n", host.ns, "addr", "add", f"169.254.{index}.{n}/24", "dev", ifname)
            _ip("-n", host.ns, "link", "set", ifname, "up")

    def addr(self, host: Host) -> str:
        return f"169.254.{self.index}.{1 if host is self.a else 2}"

    def set(self, up: bool) -> None:
        for host, ifname in ((self.a, self.if_a), (self.b, self.if_b)):
            _ip("-n", host.ns, "link", "set", ifname, "up" if up else "down")

    def set_silent(self, silent: bool) -> None:
        """A silent partition, as a radio link out of range is: the interfaces
        stay up and every packet is lost on arrival (a policy rule ahead of the
        local table blackholes what comes in from the peer: the sender sees no
        error, only missing acknowledgements, and TCP backs off as it would)."""
        for host, peer, ifname in ((self.a, self.b, self.if_a), (self.b, self.a, self.if_b)):
            if silent:
                rules = subprocess.run(["ip", "-n", host.ns, "rule", "show"],
                                       capture_output=True, text=True).stdout
                if not any(line.startswith("100:") for line in rules.splitlines()):
                    _ip("-n", host.ns, "rule", "add", "pref", "100", "table", "local")
                    _ip("-n", host.ns, "rule", "del", "pref", "0", "table", "local")
                _ip("-n", host.ns, "rule", "add", "pref", "10", "iif", ifname,
                    "from", f"{self.addr(peer)}/32", "blackhole")
            else:
                _ip("-n", host.ns, "rule", "del", "pref", "10", "iif", ifname,
                    "from", f"{self.addr(peer)}/32", "blackhole")

    @contextlib.contextmanager
    def partitioned(self, seconds: float, *, silent: bool = False):
        """Link down on both ends for `seconds` (the body runs meanwhile), then
        up; `silent`: the interfaces stay up and packets are dropped instead."""
        (self.set_silent(True) if silent else self.set(False))
        t_end = time.monotonic() + seconds
        try:
            yield
            remaining = t_end - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
        finally:
            (self.set_silent(False) if silent else self.set(True))


class Statuses:
    """The latest ServiceStatus of every (host, instance), from an observer:
    pids to kill (`os.kill(st.pid("mast", "estimator"), SIGKILL)`: network
    namespaces share the pid space), supervisors' restart counters."""

    def __init__(self, bus):
        from common import topics as T
        self.latest: dict[tuple[str, str], object] = {}
        bus.subscribe(T.SVC_STATUS, lambda m, k: self.latest.__setitem__((m.host, m.instance), m))

    def get(self, host: str, instance: str, timeout_s: float = 30.0):
        wait_until(lambda: (host, instance) in self.latest, timeout_s, poll_s=0.1)
        return self.latest.get((host, instance))

    def pid(self, host: str, instance: str, timeout_s: float = 30.0) -> int:
        st = self.get(host, instance, timeout_s)
        assert st is not None, f"no status from {host}/{instance}"
        return st.pid


class NetLab:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.prefix = f"trk{os.getpid() % 100000}{uuid.uuid4().hex[:4]}"
        self.site = "ns" + uuid.uuid4().hex[:8]
        self.namespaces: list[str] = []
        self.hosts: dict[str, Host] = {}
        self.links: list[Link] = []
        self.sock_dir = tempfile.mkdtemp(prefix="trklab")      # short: unix socket paths <= 107
        self.observers: list = []

    def observer(self, host: Host, timeout_s: float = 30.0):
        """A typed Bus in this (the test) process, a client of `host`'s router
        through its unix socket."""
        from common.bus import Bus, BusConfig, open_session
        sock = Path(host.unix_endpoint.split("/", 1)[1])
        assert wait_until(sock.exists, timeout_s), f"{sock}: no router socket\n{self.dump()}"
        cfg = BusConfig(site=self.site, host="observer", connect=[host.unix_endpoint])
        b = Bus(open_session(cfg, stop=threading.Event()), cfg, "")
        self.observers.append(b)
        return b

    def host(self, name: str) -> Host:
        h = Host(self, name)
        self.hosts[name] = h
        return h

    def link(self, a: Host, b: Host) -> Link:
        ln = Link(self, a, b, len(self.links) + 1)
        self.links.append(ln)
        return ln

    def dump(self) -> str:
        return "\n".join(f"===== {p.name}: {' '.join(p.args)} =====\n{p.output()[-3000:]}"
                         for h in self.hosts.values() for p in h.procs)

    def cleanup(self) -> None:
        for b in self.observers:
            try:
                b.close()
                b.session.close()
            except Exception:
                pass
        self.observers.clear()
        for h in reversed(list(self.hosts.values())):
            for p in reversed(h.procs):
                try:
                    p.stop(5)
                except Exception:
                    pass
        for ns in self.namespaces:
            r = _ip("netns", "pids", ns, check=False)
            for pid in r.stdout.split():      # anything still inside our namespace is ours
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", ns, check=False)
        self.namespaces.clear()
        shutil.rmtree(self.sock_dir, ignore_errors=True)


@pytest.fixture
def lab(tmp_path, request):
    lb = NetLab(tmp_path)
    try:
        yield lb
    finally:
        rep = getattr(request.node, "rep_call", None)
        if rep is not None and rep.failed:
            print(lb.dump())
        lb.cleanup()


# ---- tests ------------------------------------------------------------------------------------
def test_the_lab_deletes_its_namespaces_even_after_a_failure(tmp_path):
    lb = NetLab(tmp_path)
    try:
        with pytest.raises(RuntimeError):
            a, b = lb.host("a"), lb.host("b")
            ln = lb.link(a, b)
            a.router(ln)
            assert not b.wait_listening(ROUTER_PORT, 0.2)     # separate network stacks
            connect = (f"import socket; socket.create_connection(('{ln.addr(a)}', {ROUTER_PORT}), 3)")
            assert b.run(sys.executable, "-c", connect).returncode == 0      # over the veth
            assert b.run(sys.executable, "-c", connect.replace(ln.addr(a), "127.0.0.1")).returncode != 0
            raise RuntimeError("a test failing half way")
    finally:
        lb.cleanup()
    names = _ip("netns", "list").stdout
    assert lb.prefix not in names


@pytest.fixture(scope="module")
def lab_certs(tmp_path_factory):
    """Role certificates whose router certificate names the lab's link addresses."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed for the secure variant")
    d = tmp_path_factory.mktemp("labcerts") / "certs"
    root = Path(__file__).resolve().parents[1]
    sans = "IP:127.0.0.1," + ",".join(f"IP:169.254.{i}.{j}" for i in range(1, 4) for j in (1, 2))
    subprocess.run(["sh", str(root / "deploy" / "secure" / "make-certs.sh"), str(d),
                    "router", "ingest", "viewer"], check=True, capture_output=True,
                   env={**os.environ, "ROUTER_SANS": sans})
    return d


@pytest.mark.parametrize("profile", ["plain", "secure"])
def test_two_hosts_exchange_registry_messages_and_recover_from_a_partition(lab, profile, request):
    from common.serialport import make_pty_pair
    certs = request.getfixturevalue("lab_certs") if profile == "secure" else None
    proto = "tls" if certs else "tcp"
    mast, tripod = lab.host("mast"), lab.host("tripod")
    link = lab.link(mast, tripod)
    mast.router(link, certs=certs)
    tripod.router(link, connect=(f"{proto}/{link.addr(mast)}:{ROUTER_PORT}",), certs=certs)

    # mast: ingest reads a pty we feed (devices are not namespaced); tripod: a subscriber
    # (in the secure profile: the ingest role publishes, a read-only viewer subscribes)
    master, slave = make_pty_pair()
    ingest = mast.start("run", "ingest", "--host", "mast", "--set", f"port={slave}",
                        *mast.client_args("ingest", certs))
    echo = tripod.start("echo", "radio/fix", "--json", "--host", "tripod",
                        *tripod.client_args("viewer", certs))
    sent: dict[int, float] = {}
    stop = threading.Event()

    def feed():
        i = 0
        while not stop.is_set():
            i += 1
            sent[i] = time.monotonic()
            os.write(master, encode_v1(frame_id=i, timestamp_ms=i * 50, lat_deg=47.0 + i * 1e-6,
                                       lon_deg=8.0, alt_msl_m=400.0, vel_ned_mps=(1.0, 2.0, 0.0)))
            stop.wait(0.05)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        got = lambda: {m["frame_id"] for m in Host.json_lines(echo)}  # noqa: E731
        assert wait_until(lambda: len(got()) >= 10, 40, poll_s=0.2), lab.dump()
        m = Host.json_lines(echo)[-1]
        assert m["key"] == f"tracker/{lab.site}/radio/fix"
        assert abs(m["lat_deg"] - (47.0 + m["frame_id"] * 1e-6)) < 1e-6
        assert m["vel_enu_mps"] == [2.0, 1.0, 0.0]          # NED (1, 2, 0) -> ENU

        # partition: the link is down for 5 s
        counts = []
        with link.partitioned(5.0, silent=True):
            t_down = time.monotonic()
            time.sleep(0.5)
            while time.monotonic() - t_down < 4.8:
                counts.append(len(got()))
                time.sleep(0.2)
        t_up = time.monotonic()
        assert counts and counts[-1] == counts[0], f"messages crossed a downed link: {counts}"
        # after the link returns, fresh messages flow again (no restart of anything)
        fresh = lambda: {i for i in got() if sent.get(i, 0) > t_up}  # noqa: E731
        assert wait_until(lambda: len(fresh()) >= 1, 30, poll_s=0.02), lab.dump()
        print(f"[{profile}] link up -> first fresh radio/fix across it: "
              f"{time.monotonic() - t_up:.2f} s (5 s partition)")
        assert wait_until(lambda: len(fresh()) >= 10, 30, poll_s=0.2), lab.dump()
        for p in mast.procs + tripod.procs:
            assert p.alive(), f"{p.name} died:\n{p.output()[-2000:]}"
        assert ingest.alive() and echo.alive()
    finally:
        stop.set()
        feeder.join(2)
        os.close(master)


# ---- three hosts, the real services -------------------------------------------------------------
def _site_config(lab: NetLab, scenario_name: str) -> Path:
    from common.models.scenario import load_scenario
    sc = load_scenario(scenario_name)
    s = sc.site
    path = lab.tmp / "site.toml"
    path.write_text(f"""
[site]
lat_deg = {s.lat_deg!r}
lon_deg = {s.lon_deg!r}
height_m = {s.height_m!r}
height_datum = "{s.height_datum}"
geoid_sep_m = {s.geoid_sep_m!r}

[estimator]
beacon_id = {sc.frames.beacon_id if sc.frames.version >= 2 else -1}
""")
    return path


def _three_hosts(lab: NetLab, scenario: str = "circle"):
    """mast (radio sim, ingest, estimator) and tripod (gimbal sim, pointing,
    gimbal), each under `tracker up`, and the laptop's router; every router
    also listens on a unix socket for the test's observers."""
    mast, tripod, laptop = lab.host("mast"), lab.host("tripod"), lab.host("laptop")
    mt, ml, tl = lab.link(mast, tripod), lab.link(mast, laptop), lab.link(tripod, laptop)
    site = _site_config(lab, scenario)
    beacon_pty, gimbal_pty = lab.tmp / "beacon.pty", lab.tmp / "gimbal.pty"
    sup = """
[supervisor]
backoff_initial_s = 0.2
stop_timeout_s = 5.0
"""
    mast.up(f"""
config = ["{site}"]
[router]
listen = {json.dumps(mast.listen_endpoints(mt, ml))}
{sup}
[services.sim-beacon]
args = ["--scenario", "{scenario}", "--link", "{beacon_pty}"]
[services.ingest]
set = ["port={beacon_pty}", "reopen_interval_s=0.2"]
[services.estimator]
""")
    tripod.up(f"""
config = ["{site}"]
[router]
listen = {json.dumps(tripod.listen_endpoints(mt, tl))}
connect = ["tcp/{mt.addr(mast)}:{ROUTER_PORT}"]
{sup}
[services.sim-gimbal]
args = ["--scenario", "{scenario}", "--link", "{gimbal_pty}"]
[services.pointing]
[services.gimbal]
set = ["port={gimbal_pty}", "armed=true", "reopen_interval_s=0.2"]
""")
    laptop.router(ml, tl, connect=(f"tcp/{ml.addr(mast)}:{ROUTER_PORT}", f"tcp/{tl.addr(tripod)}:{ROUTER_PORT}"))
    return mast, tripod, laptop, (mt, ml, tl)


def _pointing_errors_deg(truth: list, gimbal: list) -> list[float]:
    """Angle between the simulated boresight (SimGimbal shaft angles through
    the mount model) and the true target direction (TruthState), each
    gimbal sample against the truth sample nearest in time (within 20 ms)."""
    import bisect
    import math

    import numpy as np

    from common.geodesy import angle_between_rad
    from common.pointing.mount import MountModel
    mount = MountModel()
    truth = sorted(truth, key=lambda m: m.t_sample_ns)
    ts = [m.t_sample_ns for m in truth]
    out = []
    for g in gimbal:
        i = bisect.bisect_left(ts, g.t_sample_ns)
        cands = [j for j in (i - 1, i) if 0 <= j < len(ts)]
        if not cands:
            continue
        j = min(cands, key=lambda k: abs(ts[k] - g.t_sample_ns))
        if abs(ts[j] - g.t_sample_ns) > 20_000_000:
            continue
        bore = mount.shafts_to_direction(g.el_shaft_rad, g.az_shaft_rad)
        out.append(math.degrees(float(angle_between_rad(np.asarray(bore),
                                                        np.asarray(truth[j].pos_enu_m)))))
    return out


def test_three_hosts_track_the_target_and_survive_a_tripod_partition(lab):
    """The estimator (mast) is on another host than the gimbal link (tripod):
    the simulated gimbal follows the simulated target; with the tripod cut off
    for 5 s, pointing holds on its staleness limit and nothing crashes; when
    the link returns, commands are derived from fresh track samples again."""
    from common import topics as T
    mast, tripod, laptop, (mt, ml, tl) = _three_hosts(lab)
    on_laptop = lab.observer(laptop)          # a remote subscriber on the operator's laptop
    on_tripod = lab.observer(tripod)          # sees the tripod's own traffic during the partition
    truth, sim_g, cmds, setp = [], [], [], []
    on_laptop.subscribe(T.SIM_TRUTH, lambda m, k: truth.append(m))
    on_laptop.subscribe(T.SIM_GIMBAL, lambda m, k: sim_g.append(m))
    on_tripod.subscribe(T.GIMBAL_COMMAND, lambda m, k: cmds.append(m))
    on_tripod.subscribe(T.POINTING_SETPOINT, lambda m, k: setp.append(m))
    sim_g_local: list = []                    # the boresight seen on the tripod itself (not cut off)
    on_tripod.subscribe(T.SIM_GIMBAL, lambda m, k: sim_g_local.append(m))

    def fresh_cmds(after_ns: float = 0) -> list:
        return [c for c in list(cmds) if c.state == "following" and c.track_seq >= 0
                and c.t_pub_ns > after_ns]
    assert wait_until(lambda: len(fresh_cmds()) >= 200, 90, poll_s=0.5), lab.dump()

    # 1. tracking: the boresight follows the truth once the filters have settled
    def settled_errors() -> list[float]:
        g = list(sim_g)
        if not g:
            return []
        last = g[-1].t_sample_ns
        return sorted(_pointing_errors_deg(list(truth), [x for x in g if x.t_sample_ns > last - 3e9]))
    errs: list[float] = []
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline:
        time.sleep(2.0)
        errs = settled_errors()
        if len(errs) > 30 and errs[len(errs) // 2] < 5.0:
            break
    assert len(errs) > 30, (len(truth), len(sim_g), lab.dump())
    print(f"pointing error vs truth, last 3 s: median {errs[len(errs) // 2]:.2f} deg, "
          f"max {errs[-1]:.2f} deg ({len(errs)} samples)")
    assert errs[len(errs) // 2] < 5.0

    # 2. partition the tripod (both its links) for 5 s, silently (interfaces up, packets lost)
    t_down_ns = time.time_ns()
    mt.set_silent(True)
    tl.set_silent(True)
    time.sleep(5.0)
    mt.set_silent(False)
    tl.set_silent(False)
    t_up_ns = time.time_ns()
    held = [m for m in list(setp) if t_down_ns + 1.5e9 < m.t_pub_ns < t_up_ns]
    assert held, "pointing published nothing while cut off"
    assert all(m.track_seq == -1 and m.mode.startswith("hold") for m in held), \
        sorted({(m.mode, m.track_seq) for m in held})[:5]
    assert not [c for c in fresh_cmds(t_down_ns + 1.5e9) if c.t_pub_ns < t_up_ns], \
        "a gimbal command was derived from a track sample while the tripod was cut off"

    # 3. after the link returns: commands from fresh track samples again, nothing restarted
    assert wait_until(lambda: len(fresh_cmds(t_up_ns)) >= 1, 30, poll_s=0.02), lab.dump()
    print(f"link up -> first gimbal command from a fresh track sample on the tripod: "
          f"{(min(c.t_pub_ns for c in fresh_cmds(t_up_ns)) - t_up_ns) / 1e9:.2f} s (5 s partition)")
    assert wait_until(lambda: len(fresh_cmds(t_up_ns)) >= 50, 30, poll_s=0.5), lab.dump()

    # 4. the camera back on target: the boresight within max(2 deg, 1.2 x the settled median
    # error before the partition) and staying so for 0.25 s (the tracking benchmark's rule)
    limit_deg = max(2.0, 1.2 * errs[len(errs) // 2])

    def back_on_target_s() -> float | None:
        g = sorted((x for x in list(sim_g_local) if x.t_sample_ns >= t_up_ns), key=lambda x: x.t_sample_ns)
        e = _pointing_errors_deg(list(truth), g)
        ts = [x.t_sample_ns for x in g]
        if len(e) != len(ts):   # a sample without truth near it: pair them again
            pairs = [(x.t_sample_ns, _pointing_errors_deg(list(truth), [x])) for x in g]
            ts = [t for t, v in pairs if v]
            e = [v[0] for t, v in pairs if v]
        start = None
        for t, v in zip(ts, e):
            if v <= limit_deg:
                start = t if start is None else start
                if t - start >= 0.25e9:
                    return (start - t_up_ns) / 1e9
            else:
                start = None
        return None
    assert wait_until(lambda: back_on_target_s() is not None, 30, poll_s=0.5), \
        (limit_deg, sorted(_pointing_errors_deg(list(truth), list(sim_g_local)[-200:]))[-5:])
    print(f"link up -> camera back on target (within {limit_deg:.1f} deg for 0.25 s): "
          f"{back_on_target_s():.2f} s (5 s partition)")
    for h in (mast, tripod, laptop):
        for p in h.procs:
            assert p.alive(), f"{p.name} died:\n{p.output()[-2000:]}"
    for h in (mast, tripod):
        assert "restarted (restart" not in h.procs[0].output(), h.procs[0].output()[-3000:]
