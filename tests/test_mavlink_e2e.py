"""The MAVLink source with real processes: ingest on UDP fed by pymavlink
frames (two vehicles, `tracker targets`), and end to end: the MAVLink
simulator -> ingest -> estimator -> pointing -> gimbal -> gimbal sim keeps
the gimbal on vehicle 1 and never on vehicle 2; a live `tracker param`
switches the track to vehicle 2."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from common import topics as T
from common.bus import wait_until
from common.codec.mavlink_source import MavlinkWriter
from common.geodesy import angle_between_rad
from common.models.mavlink_traffic import SECOND_VEHICLE_TURN_RAD
from common.models.scenario import load_scenario
from common.pointing.mount import MountModel
from tests.conftest import ROOT

pytestmark = pytest.mark.slow


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Recorder:
    def __init__(self):
        self.lock = threading.Lock()
        self.items: dict[str, list] = {}

    def cb(self, name):
        def f(m, k):
            with self.lock:
                self.items.setdefault(name, []).append((time.time_ns(), m, k))
        return f

    def get(self, name):
        with self.lock:
            return list(self.items.get(name, []))


def test_ingest_mavlink_over_udp_two_vehicles_and_targets(procs, bus, tmp_path):
    port = _free_udp_port()
    rec = Recorder()
    bus.subscribe(T.RADIO_FIX, rec.cb("fix"))
    bus.subscribe(T.RADIO_TARGET, rec.cb("target"))
    bus.subscribe(T.RADIO_LINK, rec.cb("link"))
    bus.subscribe(T.SVC_STATUS, rec.cb("status"))
    cfg = tmp_path / "ingest.toml"
    cfg.write_text(f'[site]\nlat_deg = 52.0\nlon_deg = 5.0\nheight_m = 0.0\n\n'
                   f'[ingest]\nsource = "mavlink"\nport = "udpin:127.0.0.1:{port}"\n')
    procs.start("run", "ingest", "-c", str(cfg))
    assert bus.wait_for_alive(["ingest"], 30), procs.dump()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.0)
    writers = {1: MavlinkWriter(1, 1), 2: MavlinkWriter(2, 1)}
    kinds = {1: m2.MAV_TYPE_FIXED_WING, 2: m2.MAV_TYPE_QUADROTOR}
    # vehicle 1 due north of the site, 1000 m; vehicle 2 east, 500 m
    pos = {1: (52.0 + 1000 / 111_250.0, 5.0), 2: (52.0, 5.0 + 500 / 68_600.0)}
    got_heartbeat = []
    try:
        t_end = time.monotonic() + 30
        k = 0
        while time.monotonic() < t_end:
            k += 1
            for sysid, w in writers.items():
                lat, lon = pos[sysid]
                b = w.msg("global_position_int", 1000 + 100 * k, round(lat * 1e7), round(lon * 1e7),
                          120_000, 120_000, 0, 0, 0, 0)
                if k % 10 == 1:
                    b += w.msg("heartbeat", kinds[sysid], m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
                sock.sendto(b, ("127.0.0.1", port))
            try:
                got_heartbeat.append(sock.recv(1024))    # the ingest's GCS heartbeat comes back
            except (BlockingIOError, OSError):
                pass
            ids = {m.target_id for _, m, _ in rec.get("target")}
            if k > 30 and ids >= {"1", "2"} and got_heartbeat:
                break
            time.sleep(0.05)
        fixes = rec.get("fix")
        assert {m.target_id for _, m, _ in fixes} == {"1", "2"}, procs.dump()
        assert all(key.endswith("/radio/fix/mavlink") and m.source == "mavlink" for _, m, key in fixes)
        tgt = {m.target_id: m for _, m, _ in rec.get("target")}
        assert tgt["1"].kind == "fixed_wing" and tgt["2"].kind == "quadrotor"
        assert got_heartbeat and got_heartbeat[0][0] == 0xFD
        # `tracker targets` lists both, with distance and bearing from the site
        out = subprocess.run(
            [sys.executable, "-m", "services.cli", "targets", "-c", str(cfg), "--json", "--wait", "3",
             "--site", procs.site, "--connect", procs.endpoint],
            capture_output=True, text=True, timeout=60, cwd=ROOT)
        import json
        rows = {r["id"]: r for r in map(json.loads, out.stdout.splitlines())}
        assert set(rows) == {"1", "2"}, (out.stdout, out.stderr)
        assert rows["1"]["distance_m"] == pytest.approx(1000, rel=0.01)
        assert rows["1"]["bearing_deg"] == pytest.approx(0, abs=1) or rows["1"]["bearing_deg"] > 359
        assert rows["2"]["distance_m"] == pytest.approx(500, rel=0.01)
        assert rows["2"]["bearing_deg"] == pytest.approx(90, abs=1)
        assert rows["1"]["type"] == "fixed_wing" and rows["1"]["source"] == "mavlink"
        assert any(m.source == "mavlink" and m.frames_ok > 0 for _, m, _ in rec.get("link"))
        st = [m for _, m, _ in rec.get("status") if m.service == "ingest"]
        assert st and st[-1].counters.get("rx_1_1", 0) > 30 and st[-1].counters.get("lost_2_1") == 0
    finally:
        sock.close()


def _rot(p, a):
    c, s = math.cos(a), math.sin(a)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])


@pytest.fixture
def mavlink_pipeline(procs, bus, tmp_path):
    scenario = load_scenario("circle")
    links = {n: tmp_path / f"{n}.pty" for n in ("mavlink", "gimbal")}
    rec = Recorder()
    for name, topic in (("truth", T.SIM_TRUTH), ("simg", T.SIM_GIMBAL), ("cmd", T.GIMBAL_COMMAND),
                        ("track", T.TRACK_STATE), ("status", T.SVC_STATUS), ("fix", T.RADIO_FIX)):
        bus.subscribe(topic, rec.cb(name))
    procs.start("sim", "mavlink", "--scenario", "circle", "--link", str(links["mavlink"]),
                "--duration", "600", name="sim-mavlink")
    procs.start("sim", "gimbal", "--scenario", "circle", "--link", str(links["gimbal"]), name="sim-gimbal")
    assert wait_until(lambda: all(p.exists() for p in links.values()), 30), procs.dump()
    cfg = tmp_path / "pipeline.toml"
    cfg.write_text(f"""
{scenario.site.toml()}[ingest]
source = "mavlink"
port = "{links['mavlink']}"
baud = 57600
[estimator]
target_source = "mavlink"
target_id = "1"
[gimbal]
port = "{links['gimbal']}"
armed = true
""")
    names = ("ingest", "estimator", "pointing", "gimbal")
    for n in names:
        procs.start("run", n, "-c", str(cfg), name=n)
    assert bus.wait_for_alive(["sim-mavlink", "sim-gimbal", *names], 60), procs.dump()
    return scenario, rec


def test_gimbal_follows_vehicle_1_never_vehicle_2_then_switches_live(mavlink_pipeline, procs):
    scenario, rec = mavlink_pipeline
    mount = MountModel()
    assert wait_until(lambda: len(rec.get("cmd")) > 200, 60), procs.dump()
    # both vehicles are on the link and published
    assert wait_until(lambda: {m.target_id for _, m, _ in rec.get("fix")} >= {"1", "2"}, 20)
    time.sleep(8.0)
    t_start = time.time_ns()
    time.sleep(10.0)
    truth = [(m.t_sample_ns, m.pos_enu_m) for _, m, _ in rec.get("truth")]
    tt = np.array([t for t, _ in truth], dtype=float)
    pos = np.array([p for _, p in truth])
    err1, err2 = [], []
    # scored on the samples' own stamps: this process's receive time lags
    # under load and would pair the boresight with a later truth
    simg = [(m.t_sample_ns, m) for _, m, _ in rec.get("simg") if m.t_sample_ns >= t_start]
    assert len(simg) > 200
    for t, m in simg:
        k = int(np.clip(np.searchsorted(tt, t), 0, len(tt) - 1))
        bore = np.asarray(mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad))
        err1.append(math.degrees(float(angle_between_rad(bore, pos[k]))))
        err2.append(math.degrees(float(angle_between_rad(bore, _rot(pos[k], SECOND_VEHICLE_TURN_RAD)))))
    err1, err2 = np.array(err1), np.array(err2)
    rms = float(np.sqrt(np.mean(err1 ** 2)))
    # a working chain on a 5 Hz source sits near the GPS floor (~1-2 deg); 5 deg is the bound
    # it always meets and a broken one (no track, the wrong vehicle, frozen) never does
    assert rms < 5.0, f"RMS pointing error {rms:.2f} deg"
    # vehicle 2 flies 120 deg away in azimuth: the boresight is never near it
    assert float(err2.min()) > 30.0
    est = [m for _, m, _ in rec.get("status") if m.service == "estimator"]
    assert est and est[-1].counters.get("fixes_other_target", 0) > 0
    assert est[-1].info.get("target") == "mavlink:1"

    # live: follow vehicle 2 instead; the track restarts on it
    out = subprocess.run([sys.executable, "-m", "services.cli", "param", "set", "estimator.target_id", "2",
                          "--site", procs.site, "--connect", procs.endpoint],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    t_switch = time.time_ns()

    def on_vehicle_2():
        tr = [(t, m) for t, m, _ in rec.get("track") if t > t_switch + 2e9 and m.status == "tracking"]
        if len(tr) < 50:
            return False
        m = tr[-1][1]
        truth_now = [(mm.t_sample_ns, mm.pos_enu_m) for _, mm, _ in rec.get("truth")[-300:]]
        tn = np.array([a for a, _ in truth_now], dtype=float)
        pn = np.array([b for _, b in truth_now])
        k = int(np.clip(np.searchsorted(tn, m.t_sample_ns), 0, len(tn) - 1))
        return np.linalg.norm(np.asarray(m.pos_enu_m) - _rot(pn[k], SECOND_VEHICLE_TURN_RAD)) < 25.0
    assert wait_until(on_vehicle_2, 30), procs.dump()


def test_logger_records_raw_mavlink_and_raw_replay_reproduces_the_fixes(procs, bus, site, tmp_path):
    import dataclasses

    from common import logfile as lf
    from common import messages as M
    from common.bus import Bus
    from common.log_recorder import TOPIC_IDS
    port = _free_udp_port()
    logdir = tmp_path / "logs"
    procs.start("run", "logger", "--set", f"directory='{logdir}'")
    procs.start("run", "ingest", "--set", 'source="mavlink"', "--set", f'port="udpin:127.0.0.1:{port}"')
    assert bus.wait_for_alive(["logger", "ingest"], 30), procs.dump()
    statuses = {}
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.__setitem__(m.instance, m))
    time.sleep(1.0)
    n = 40
    w1, w2 = MavlinkWriter(1, 1), MavlinkWriter(9, 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for i in range(n):
            for w, lat in ((w1, 46.5), (w2, 46.6)):
                sock.sendto(w.msg("global_position_int", 5000 + 100 * i, round(lat * 1e7),
                                  round((7.5 + i * 1e-5) * 1e7), 800_000, 0, 100, 200, 0, 0),
                            ("127.0.0.1", port))
            time.sleep(0.02)
    assert wait_until(lambda: statuses.get("ingest") and statuses["ingest"].counters.get("fixes_out") == 2 * n
                      and statuses.get("logger") and statuses["logger"].counters.get("records_in", 0) > 4 * n,
                      15), procs.dump()
    time.sleep(1.0)
    procs.stop_all()
    files = lf.list_log_files(logdir)
    with lf.LogReader(files[0]) as r:
        fid, rid = TOPIC_IDS["radio/fix"], TOPIC_IDS["radio/raw"]
        recs = [(x.topic_id, bytes(x.payload)) for x in r]
    logged = [M.BeaconFix.decode(p) for t, p in recs if t == fid]
    raws = [M.RawFrame.decode(p) for t, p in recs if t == rid]
    assert len(logged) == 2 * n and {m.target_id for m in logged} == {"1", "9"}
    assert len(raws) == 2 * n and all(r.source == "mavlink" and r.frame[0] == 0xFD for r in raws)

    fixes = []
    rsite = f"{site}-raw"
    rbus = Bus(bus.session, dataclasses.replace(bus.cfg, site=rsite), "tester3")
    rbus.subscribe(T.RADIO_FIX, lambda m, k: fixes.append((m, k)))
    p = procs.start("log", "replay", files[0], "--mode", "raw", "--fast", "--site", rsite)
    assert p.p.wait(30) == 0, p.output()
    assert wait_until(lambda: len(fixes) == 2 * n, 10), (len(fixes), p.output())

    def key(m):
        return (m.target_id, m.timestamp_ms, m.t_rx_ns, m.t_sample_ns, m.lat_deg, m.lon_deg, m.vel_enu_mps)
    assert sorted(key(m) for m, _ in fixes) == sorted(map(key, logged))
    assert all(k.endswith("radio/fix/mavlink") for _, k in fixes)
    rbus.close()


def test_a_beacon_ingest_and_a_mavlink_ingest_run_at_once(procs, bus, tmp_path, pty_pair):
    """Two ingest processes, different sources: each on its own keys with its own
    sequence numbers (no false gaps), the estimator fusing only its target's."""
    from common.codec.beacon import encode_v2
    master, slave = pty_pair
    port = _free_udp_port()
    rec = Recorder()
    bus.subscribe(T.RADIO_FIX, rec.cb("fix"))
    bus.subscribe(T.RADIO_LINK, rec.cb("link"))
    bus.subscribe(T.SVC_STATUS, rec.cb("status"))
    cfg = tmp_path / "two.toml"
    cfg.write_text('[site]\nlat_deg = 46.5\nlon_deg = 7.5\nheight_m = 700.0\n\n'
                   '[estimator]\ntarget_source = "mavlink"\ntarget_id = "3"\n')
    procs.start("run", "ingest", "-c", str(cfg), "--set", f"port='{slave}'")
    procs.start("run", "ingest", "-c", str(cfg), "--instance", "ingest-mavlink", "--set", "source=mavlink",
                "--set", f'port="udpin:127.0.0.1:{port}"')
    procs.start("run", "estimator", "-c", str(cfg))
    assert bus.wait_for_alive(["ingest", "ingest-mavlink", "estimator"], 30), procs.dump()
    w = MavlinkWriter(3, 1)
    itow0 = int((time.time() + 18 - 315964800) * 1000) % 604_800_000
    keys = lambda: {k.rsplit("/radio/", 1)[1] for _, _, k in rec.get("fix")}  # noqa: E731

    def send(sock, i):
        os.write(master, encode_v2(beacon_id=1, frame_id=i, timestamp_ms=100 * i, itow_ms=itow0 + 100 * i,
                                   lat_deg=46.5, lon_deg=7.5 + 1e-5 * i, alt_hae_m=800.0, alt_msl_m=750.0))
        sock.sendto(w.msg("global_position_int", 1000 + 100 * i, round(46.501 * 1e7), round(7.5 * 1e7),
                          760_000, 60_000, 0, 0, 0, 0), ("127.0.0.1", port))

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        # the same stream, until a fix of each source has come back: both ingests'
        # publishers have reached this subscriber (no sleep-and-hope)
        i = 0
        while keys() != {"fix", "fix/mavlink"}:
            assert i < 600, (keys(), procs.dump())
            send(sock, i)
            i += 1
            time.sleep(0.05)
        n_probe = len(rec.get("fix"))
        for j in range(60):
            send(sock, i + j)
            time.sleep(0.05)
    assert wait_until(lambda: len(rec.get("fix")) >= n_probe + 110, 15), \
        (keys(), len(rec.get("fix")) - n_probe, procs.dump())
    srcs = {(m.source, m.target_id) for _, m, _ in rec.get("fix")}
    assert srcs == {("mrs", "1"), ("mavlink", "3")}
    # each source on its own key with its own sequence: the gaps the bus counts are
    # exactly the messages missing on each key (radio/fix is latest-wins and may
    # drop under load, so real gaps may be > 0), never a false gap from two
    # publishers' sequences mixed on one topic
    missing, restarts = 0, 0
    for name in ("fix", "link", "status"):
        last: dict[str, int] = {}
        for _, m, k in rec.get(name):
            if k in last:
                missing += max(0, m.seq - last[k] - 1)
                restarts += m.seq <= last[k] and m.seq <= 1
            last[k] = m.seq
    by_key: dict[str, list[int]] = {}
    for _, m, k in rec.get("fix"):
        by_key.setdefault(k, []).append(m.seq)
    assert all(b > a for seqs in by_key.values() for a, b in zip(seqs, seqs[1:])), by_key
    assert bus.counters.seq_gaps == missing and bus.counters.publisher_restarts == restarts == 0
    assert wait_until(lambda: {m.source for _, m, _ in rec.get("link")} == {"mrs", "mavlink"}, 10)

    def est():
        s = [m for _, m, _ in rec.get("status") if m.service == "estimator"]
        return s[-1] if s else None
    assert wait_until(lambda: est() is not None and est().counters.get("fixes_accepted", 0) >= 40
                      and est().counters.get("fixes_other_target", 0) >= 40, 15), procs.dump()
    assert est().info.get("target") == "mavlink:3"
