"""The bus layer over a real router: typed pub/sub with validation counts,
liveliness, `tracker status`, `tracker echo`, and live parameters via
`tracker param` (each CLI a real subprocess)."""

from __future__ import annotations

import subprocess
import sys
import threading

import msgpack

from common import messages as M
from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.params import ParamRange
from common.runtime import LiveParams, Status
from tests.conftest import ROOT


def _cli(router, site, *args, timeout=60):
    env = {"TRACKER_CONNECT": router, "TRACKER_SITE": site, "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _second_client(router, site, instance):
    cfg = BusConfig(site=site, host="otherhost", connect=[router])
    return Bus(open_session(cfg, stop=threading.Event()), cfg, instance)


def test_typed_pubsub_counts_malformed_and_gaps(router, site, bus):
    pub_bus = _second_client(router, site, "pubber")
    try:
        got = []
        bus.subscribe(T.TRACK_EVENT, lambda m, k: got.append(m))
        pub = pub_bus.publisher(T.TRACK_EVENT)
        assert pub.wait_for_subscribers(10)
        pub.put(M.TrackEvent(kind="status", status="tracking"))
        # a malformed payload on the same key is dropped and counted
        raw = pub_bus.session.declare_publisher(T.TRACK_EVENT.key(site))
        raw.put(msgpack.packb({"kind": 5}))
        raw.put(b"\xff\xfe")
        pub.seq += 3  # simulate 3 lost messages
        pub.put(M.TrackEvent(kind="status", status="coasting"))
        assert wait_until(lambda: len(got) == 2 and bus.counters.decode_errors == 2, 10)
        assert [m.status for m in got] == ["tracking", "coasting"]
        assert got[0].seq == 1 and got[0].t_pub_ns > 0
        assert bus.counters.seq_gaps == 3
        assert "TrackEvent" in bus.counters.last_decode_error
    finally:
        pub_bus.close()
        pub_bus.session.close()


def test_liveliness_status_and_echo_cli(router, site, bus):
    svc = _second_client(router, site, "fakesvc")
    try:
        svc.declare_alive()
        st = Status(svc, "fakesvc")
        st.state = "running"
        st.count("widgets", 3)
        st.problem("port", "cannot open port /dev/nowhere")
        stop = threading.Event()
        st.run_publisher(stop, period_s=0.2)
        assert bus.wait_for_alive(["fakesvc"], 10)
        r = _cli(router, site, "status", "--wait", "1.0")
        assert r.returncode == 0, r.stderr
        assert "otherhost" in r.stdout and "fakesvc" in r.stdout and "degraded" in r.stdout
        assert "cannot open port /dev/nowhere" in r.stdout

        pub = svc.publisher(T.TRACK_STATE)
        done = threading.Event()

        def feed():
            while not done.is_set():
                pub.put(M.TrackState(status="tracking", pos_enu_m=(1.0, 2.0, 3.0)))
                done.wait(0.05)

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        r = _cli(router, site, "echo", "track/state", "-n", "2", "--timeout", "20")
        done.set()
        stop.set()
        assert r.returncode == 0, r.stderr
        lines = r.stdout.strip().splitlines()
        assert len(lines) == 2 and "pos_enu_m=(1, 2, 3)" in lines[0] and "status='tracking'" in lines[0]
    finally:
        svc.close()
        svc.session.close()


def test_live_params_get_set_validate_persist(router, site, tmp_path):
    svc = _second_client(router, site, "tuner")
    try:
        value = {"latency_s": 0.3}
        lp = LiveParams(svc, "tuner", state_dir=str(tmp_path))
        lp.add("latency_s", lambda: value["latency_s"], lambda v: value.__setitem__("latency_s", v),
               ParamRange(0.0, 1.0, "s", "lead"))
        lp.serve()
        r = _cli(router, site, "param", "set", "tuner.latency_s", "0.55")
        assert r.returncode == 0, r.stderr
        assert value["latency_s"] == 0.55 and "applied" in r.stdout
        r = _cli(router, site, "param", "set", "tuner.latency_s", "1.5")
        assert r.returncode == 1 and "within 0.0..1.0" in r.stderr
        assert value["latency_s"] == 0.55
        r = _cli(router, site, "param", "get", "tuner.latency_s")
        assert r.returncode == 0 and "tuner.latency_s = 0.55" in r.stdout
        r = _cli(router, site, "param", "get", "nobody.x")
        assert r.returncode == 1 and "no service instance" in r.stderr
        lp.close()
        # kept across restarts
        value2 = {"latency_s": 0.3}
        lp2 = LiveParams(svc, "tuner", state_dir=str(tmp_path))
        lp2.add("latency_s", lambda: value2["latency_s"], lambda v: value2.__setitem__("latency_s", v),
                ParamRange(0.0, 1.0, "s", "lead"))
        lp2.load_saved()
        assert value2["latency_s"] == 0.55
    finally:
        svc.close()
        svc.session.close()
