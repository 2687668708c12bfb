"""The logger service as a real process on a real Zenoh router: round trip,
sequence gaps, kill -9 mid-write, an unwritable directory."""

from __future__ import annotations

import math
import threading
import time

from common import logfile as lf
from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.gpstime import gps_week_of
from common.log_recorder import seq_of


def _statuses(bus, instance="logger"):
    got = []
    bus.subscribe(T.SVC_STATUS, lambda m, k: got.append(m) if m.instance == instance else None)
    return got


def _count(d) -> int:
    files = lf.list_log_files(d)
    if not files:
        return 0
    try:
        with lf.LogReader(files[0]) as r:
            return sum(1 for _ in r)
    except lf.LogFormatError:          # created, header not written yet
        return 0


def _start_logger(procs, bus, directory, *sets):
    args = ["run", "logger", "--set", f"directory='{directory}'"]
    for s in sets:
        args += ["--set", s]
    p = procs.start(*args)
    assert bus.wait_for_alive(["logger"], 30), procs.dump()
    return p


def _samples(i):
    return [
        (T.RADIO_FIX, M.BeaconFix(beacon_id=3, frame_id=i, frame_version=2, time_source="gps",
                                  t_gps_ns=1_400_000_000_000_000_000 + i, lat_deg=47.1 + i * 1e-7,
                                  lon_deg=8.2, alt_hae_m=512.5, vel_enu_mps=(1.0, -2.0, 0.5),
                                  fix_valid=True, hdop=0.9, h_acc_m=math.nan)),
        (T.RADIO_RAW, M.RawFrame(frame=bytes([0xAA, 0x55, i % 256]) + bytes(31), frame_version=1)),
        (T.TRACK_STATE, M.TrackState(status="tracking", pos_enu_m=(i * 1.0, 2.0, 3.0),
                                     cov_m=[0.1] * 36, fix_age_s=math.nan)),
        (T.ZOOM_STATE, M.ZoomState(zoom_cmd_pos=i, fov_h_rad=math.nan, mode="auto")),
        (T.GIMBAL_EVENT, M.GimbalEvent(kind="firmware_text", text=f"line {i} é")),
    ]


def test_logger_round_trip_zero_gaps_then_a_gap_is_counted(procs, bus, tmp_path, site):
    statuses = _statuses(bus)
    d = tmp_path / "logs"
    p = _start_logger(procs, bus, d)
    pubs = {t.name: bus.publisher(t) for t, _ in _samples(0)}
    for pub in pubs.values():
        assert pub.wait_for_subscribers(15), procs.dump()
    sent: dict[str, list[bytes]] = {k: [] for k in pubs}
    n = 120
    for i in range(n):
        for t, msg in _samples(i):
            sent[t.name].append(pubs[t.name].put(msg).encode())
        time.sleep(0.004)
    total = n * len(pubs)
    assert wait_until(lambda: statuses and statuses[-1].counters.get("records_in", 0) >= total, 15), \
        procs.dump()
    st = statuses[-1]
    assert st.counters["gaps_total"] == 0 and st.counters["seq_gaps"] == 0 and not st.problems, st

    # a publisher that skips 5 messages: counted, per key, and a problem line
    pubs["radio/fix"].seq += 5
    pubs["radio/fix"].put(M.BeaconFix(frame_id=999, lat_deg=1.0, lon_deg=2.0))
    assert wait_until(lambda: statuses[-1].counters.get("gaps_total") == 5, 10), statuses[-1:]
    st = statuses[-1]
    assert st.counters["gaps:radio/fix"] == 5
    assert any("sequence gaps" in x and "radio/fix" in x for x in st.problems), st.problems
    assert p.stop() == 0

    files = lf.list_log_files(d)
    assert len(files) == 1
    with lf.LogReader(files[0]) as r:
        h = r.header
        by_id = h.topic_by_id()
        got: dict[str, list[bytes]] = {}
        for rec in r:
            got.setdefault(by_id[rec.topic_id].key, []).append(bytes(rec.payload))
        assert r.stats.corrupt_regions == 0 and r.stats.torn_tail_bytes == 0
    assert h.site == site and h.gps_week == gps_week_of(h.t_start_ns) and h.host
    assert {t.key for t in h.topics} == {t.name for t in T.TOPICS}
    for name, payloads in sent.items():
        logged = got[name][:n]
        assert logged == payloads, name           # byte for byte, in order
        cls = T.BY_NAME[name].msg
        for a, b in zip(logged, payloads):         # and decoded identically
            assert cls.decode(a).to_dict().keys() == cls.decode(b).to_dict().keys()
    fix0 = M.BeaconFix.decode(got["radio/fix"][0])
    assert fix0.t_gps_ns == 1_400_000_000_000_000_000 and math.isnan(fix0.h_acc_m)
    assert M.RawFrame.decode(got["radio/raw"][7]).frame[:3] == bytes([0xAA, 0x55, 7])
    assert M.GimbalEvent.decode(got["gimbal/event"][3]).text == "line 3 é"
    # the logger's own status is in the log too
    assert any(M.ServiceStatus.decode(x).instance == "logger" for x in got["svc/{host}/{instance}/status"])
    info = lf.info(files, seq_of=seq_of)
    assert info.topics["radio/raw"].gaps == 0 and info.topics["track/state"].count == n
    assert info.topics["radio/fix"].gaps == 5


def test_kill_9_mid_write_leaves_every_complete_record_readable(procs, bus, tmp_path):
    d = tmp_path / "logs"
    p = _start_logger(procs, bus, d, "flush_interval_s=0.02", "fsync_max_age_s=0.05")
    pub = bus.publisher(T.RADIO_RAW)
    assert pub.wait_for_subscribers(15)
    stop = threading.Event()

    def flood():
        i = 0
        while not stop.is_set():
            pub.put(M.RawFrame(frame=bytes([i % 256]) * 200))
            i += 1
            if i % 20 == 0:
                time.sleep(0.002)

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    try:
        assert wait_until(lambda: _count(d) > 500, 20), procs.dump()
        time.sleep(0.3)
        p.kill9()
    finally:
        stop.set()
        th.join(5)
    assert p.p.returncode == -9
    files = lf.list_log_files(d)

    def records() -> tuple[list[tuple[int, bytes]], int, int]:
        """Every complete record (topic id, payload), radio/raw's topic id, and
        the size of the torn tail after the last complete record."""
        with lf.LogReader(files[0]) as r:
            recs = [(rec.topic_id, bytes(rec.payload)) for rec in r]
            assert r.stats.corrupt_regions == 0          # at most a torn tail
            rid = next(t.id for t in r.header.topics if t.key == "radio/raw")
            return recs, rid, r.stats.torn_tail_bytes

    recs, rid, torn = records()
    # radio/raw's records (the file also holds the logger's own status and params)
    seqs = [M.RawFrame.decode(x).seq for tid, x in recs if tid == rid]
    assert len(seqs) > 500
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), (   # nothing lost in the middle
        [(a, b) for a, b in zip(seqs, seqs[1:]) if b != a + 1][:5], bus.counters.batch_overflow)
    # a power cut mid-record: cut the file 7 bytes inside its last complete record
    # (the kill may have left a torn tail after that one); every record before it still reads
    data = open(files[0], "rb").read()
    open(files[0], "wb").write(data[:len(data) - torn - 7])
    recs2, _, torn2 = records()
    assert torn2 > 0
    assert recs2 == recs[:-1]


def test_unwritable_directory_is_reported_retried_and_the_logger_keeps_running(procs, bus, tmp_path):
    statuses = _statuses(bus)
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a regular file where the log directory's parent should be")
    d = blocker / "logs"
    # only zoom/state: records_in and records_written then count the test's records alone,
    # not the logger's own status and params (a second's worth of those met ">= 20" at once)
    p = _start_logger(procs, bus, d, "retry_interval_s=0.2", "topics=['zoom/state']")
    pub = bus.publisher(T.ZOOM_STATE)
    assert pub.wait_for_subscribers(15)
    for i in range(10):
        pub.put(M.ZoomState(zoom_cmd_pos=i))
    assert wait_until(lambda: statuses and any("cannot write log" in x and "mkdir" in x
                                               for x in statuses[-1].problems), 15), procs.dump()
    assert statuses[-1].state == "degraded" and statuses[-1].counters["write_errors"] >= 1
    assert "cannot write log" in p.output()
    # it keeps running and receiving
    n_status = len(statuses)
    for i in range(10, 20):
        pub.put(M.ZoomState(zoom_cmd_pos=i))
    assert wait_until(lambda: len(statuses) >= n_status + 2
                      and statuses[-1].counters["records_in"] == 20, 30), statuses[-1:]
    assert p.alive()
    # the directory becomes writable: the buffered records are written, the problem clears
    blocker.unlink()
    assert wait_until(lambda: not statuses[-1].problems
                      and statuses[-1].counters["records_written"] == 20, 30), statuses[-1:]
    assert p.stop() == 0
    files = lf.list_log_files(d)
    with lf.LogReader(files[0]) as r:
        zid = next(t.id for t in r.header.topics if t.key == "zoom/state")
        zs = [M.ZoomState.decode(bytes(x.payload)).zoom_cmd_pos for x in r if x.topic_id == zid]
    assert zs == list(range(20))
