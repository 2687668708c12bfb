"""The bus layer over a real router: typed pub/sub with validation counts,
liveliness, `tracker status`, `tracker echo`, and live parameters via
`tracker param` (each CLI a real subprocess)."""

from __future__ import annotations

import subprocess
import sys
import threading

import msgpack
import pytest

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


def test_latest_value_on_request_from_the_publisher(router, site, bus):
    """GIVEN a publisher that serves its latest message and a reader asking
    every 50 ms, WHEN messages are put, THEN the reader gets the newest one
    without subscribing; a malformed answer is dropped and counted; when the
    publisher is gone, the reader's value ages instead of being refreshed."""
    pub_bus = _second_client(router, site, "pubber")
    try:
        pub = pub_bus.publisher(T.GIMBAL_FEEDBACK)
        reader = bus.latest_reader(T.GIMBAL_FEEDBACK, 0.05)
        # only topics the registry marks latest_on_request are served: asking for another is refused
        with pytest.raises(ValueError, match="latest_on_request"):
            bus.latest_reader(T.TRACK_STATE, 0.05)

        def ask_until(pred, timeout_s=10.0):
            return wait_until(lambda: (reader.poll(), pred())[1], timeout_s, poll_s=0.01)

        # nothing put yet: the publisher has nothing to answer
        assert not ask_until(lambda: reader.latest is not None, 0.5)
        assert reader.requests >= 2
        for i in range(5):
            pub.put(M.GimbalFeedback(el_shaft_rad=0.1 * i, az_shaft_rad=-0.2 * i))
        assert ask_until(lambda: reader.latest is not None and reader.latest.seq == 5)
        assert reader.latest.el_shaft_rad == 0.4 and reader.latest.az_shaft_rad == -0.8
        assert reader.age_s() < 5.0 and pub.latest_requests >= 1
        # at most one request per period, however often poll() is called
        n0 = reader.requests
        for _ in range(100):
            reader.poll()
        assert reader.requests - n0 <= 1

        # a queryable answering garbage on the same key: dropped, counted
        def junk(query):
            query.reply(query.key_expr, b"\xff\xfe")
        pub.undeclare()
        q = pub_bus.session.declare_queryable(T.GIMBAL_FEEDBACK.key(site), junk)
        assert ask_until(lambda: bus.counters.decode_errors >= 1)
        assert "latest" in bus.counters.last_decode_error
        assert reader.latest.seq == 5            # the good value kept
        q.undeclare()
        # nobody answers any more: the value only ages
        t_last = reader.t_mono_s
        assert not ask_until(lambda: reader.t_mono_s > t_last, 0.5)
        assert reader.age_s() >= 0.5
    finally:
        pub_bus.close()
        pub_bus.session.close()


def test_batched_topic_every_sample_in_batches_in_order_per_publisher(router, site, bus):
    """GIVEN a fast topic the registry batches and a subscriber of its batches
    only, WHEN two publishers put bursts of it, THEN every sample arrives
    exactly as it went out, in order, with its own seq, many per batch; a
    malformed sample inside a batch is dropped and counted; the per-sample
    topic stays a latest-wins topic of its own."""
    assert T.TRACK_STATE.batched and T.RADIO_FIX.batched and not T.RADIO_LINK.batched
    assert not T.SVC_STATUS.batched
    assert T.BATCH_OF["track/state"].qos == "data"           # reliable
    assert T.BATCH_OF["track/state"].name == "batch/track/state"
    got: list[tuple[str, int, bytes]] = []
    keys = set()

    def on_batch(samples, key):
        keys.add(key)
        got.extend((s.topic, s.seq, s.payload) for s in samples)

    batches = bus.subscribe_batches(T.TRACK_STATE, on_batch)
    with pytest.raises(ValueError, match="not a batched topic"):
        bus.subscribe_batches(T.RADIO_LINK, on_batch)
    a = _second_client(router, site, "pub-a")
    b = _second_client(router, site, "pub-b")
    try:
        pa, pb = a.publisher(T.TRACK_STATE), b.publisher(T.TRACK_STATE)
        # nobody subscribes to the per-sample key, yet the batches' subscriber counts
        assert pa.wait_for_subscribers(10) and pb.wait_for_subscribers(10)
        sent = {"a": [], "b": []}
        for i in range(300):
            sent["a"].append(pa.put(M.TrackState(status="tracking", pos_enu_m=(i, 0.0, 0.0))).encode())
            if i % 3 == 0:
                sent["b"].append(pb.put(M.TrackState(status="coasting", pos_enu_m=(0.0, i, 0.0))).encode())
            if i % 50 == 0:
                threading.Event().wait(0.05)
        assert wait_until(lambda: len(got) == 400, 15), len(got)
        assert keys == {T.TRACK_STATE.key(site)}         # the samples' own key
        by_pub = {"a": [p for _, _, p in got if M.TrackState.decode(p).status == "tracking"],
                  "b": [p for _, _, p in got if M.TrackState.decode(p).status == "coasting"]}
        assert by_pub == sent                        # byte for byte, in order, per publisher
        assert [s for t, s, p in got if p in sent["a"]] == list(range(1, 301))
        assert {t for t, _, _ in got} == {"track/state"}
        assert bus.counters.msgs_in < 100            # batches, not samples
        assert a.counters.batches_out < 300 and a.counters.batch_overflow == 0

        # a batch holding a sample without a message header: that sample dropped, counted
        n_err = bus.counters.decode_errors
        raw = a.publisher(T.BATCH_OF["track/state"])
        good = M.TrackState(seq=1000, status="lost").encode()
        raw.put(M.SampleBatch(topic="track/state", samples=[b"\x93\x01\x02\x03", good]))
        assert wait_until(lambda: len(got) == 401 and bus.counters.decode_errors == n_err + 1, 10)
        assert got[-1][1] == 1000
        # a batch of another topic on this key: dropped, counted
        raw.put(M.SampleBatch(topic="gimbal/feedback", samples=[good]))
        assert wait_until(lambda: bus.counters.decode_errors == n_err + 2, 10)
        assert len(got) == 401
    finally:
        batches.undeclare()
        for x in (a, b):
            x.close()
            x.session.close()


def test_a_full_batch_queue_drops_and_counts_and_never_waits(router, site, bus):
    """GIVEN a publisher whose batch queue is full (its batch thread behind),
    WHEN more samples are put, THEN put returns at once, the samples still go
    out on the per-sample topic, the overflow is counted (bus counters,
    the batch's `overflow`, a status problem) and shows as a seq gap."""
    got = []
    bus.subscribe_batches(T.GIMBAL_COMMAND, lambda ss, k: got.extend(ss))
    per_sample = []
    bus.subscribe(T.GIMBAL_COMMAND, lambda m, k: per_sample.append(m.seq))
    overflows = []
    bus.subscribe(T.BATCH_OF["gimbal/command"], lambda m, k: overflows.append(m.overflow))
    a = _second_client(router, site, "pub-c")
    try:
        pub = a.publisher(T.GIMBAL_COMMAND)
        q = pub._batch
        assert wait_until(lambda: q.has_subscribers, 10)   # the batches' subscriber, not only the topic's
        q.cap = 10
        with a._batcher._lock:         # the batch thread is stuck meanwhile (as behind a slow link)
            for i in range(25):
                pub.put(M.GimbalCommand(line=f"E{i}"))
            assert q.overflow == 15 and a.counters.batch_overflow == 15
            assert a.counters.msgs_out >= 25       # every put went out at once, none waited
        # (the per-sample topic is latest-wins: a burst may lose some to a busy machine)
        assert wait_until(lambda: len(per_sample) > 0, 10)
        assert wait_until(lambda: len(got) == 10, 10)
        assert [s.seq for s in got] == list(range(1, 11))
        assert overflows[-1] == 15
        pub.put(M.GimbalCommand(line="after"))
        assert wait_until(lambda: len(got) == 11, 10)
        assert got[-1].seq == 26                    # the 15 missing show as a gap
        st = Status(a, "pubber").snapshot()
        assert st.counters["batch_overflow"] == 15
        assert any("batch queue full" in p for p in st.problems), st.problems
    finally:
        a.close()
        a.session.close()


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
        assert r.returncode == 1 and "allowed 0.0..1.0" in r.stderr
        assert value["latency_s"] == 0.55
        r = _cli(router, site, "param", "get", "tuner.latency_s")
        assert r.returncode == 0 and "tuner.latency_s = 0.55" in r.stdout
        assert "# 0.0..1.0 s" in r.stdout   # the declaration, printed beside the value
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
