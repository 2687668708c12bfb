"""MRSLOG03 writer and reader: round trip, torn tails, corruption, rotation,
flush/fsync policy, write errors and the info summary."""

from __future__ import annotations

import errno
import os
import re
import struct
import tempfile
import zlib

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import logfile as lf
from common.logfile import (
    LogFormatError, LogReader, LogWriteError, LogWriter, LogWriterParams, TopicEntry,
    decode_header, encode_record, info, list_log_files, read_bulk,
)

TOPICS = [TopicEntry(0, "radio/raw", "RawFrame", 1), TopicEntry(1, "radio/fix", "BeaconFix", 1),
          TopicEntry(7, "track/state", "TrackState", 2, logged=True)]
T0_NS = 1_718_000_000_000_000_000     # 2024-06-10


class Clock:
    def __init__(self, t_s=0.0):
        self.t_s = t_s

    def mono(self) -> float:
        return self.t_s

    def wall_ns(self) -> int:
        return T0_NS + int(self.t_s * 1e9)


def make_writer(directory, clock=None, **kw) -> LogWriter:
    clock = clock or Clock()
    return LogWriter(LogWriterParams(directory=str(directory), **kw), site="testsite",
                     topics=TOPICS, host="hostA", writer="test-writer",
                     wall_clock_ns=clock.wall_ns, monotonic_s=clock.mono)


def sample_records(n: int):
    out = []
    for i in range(n):
        tid = (0, 1, 7)[i % 3]
        payload = msgpack.packb({"seq": i, "x": i * 0.5, "blob": bytes([i % 256]) * (i % 40)})
        out.append((tid, T0_NS + i * 1_000_000, payload))
    return out


def write_all(directory, records, **kw) -> LogWriter:
    w = make_writer(directory, **kw)
    for r in records:
        w.append(*r)
    w.close()
    return w


def read_all(path):
    with LogReader(path) as r:
        recs = [(x.topic_id, x.t_recv_ns, x.payload) for x in r]
        return recs, r.stats


# ------------------------------------------------------------ round trip
def test_round_trip_and_header(tmp_path):
    recs = sample_records(300)
    w = write_all(tmp_path, recs)
    assert len(w.files) == 1
    path = w.files[0]
    assert re.fullmatch(r"flight_20240610T\d{6}Z_0000\.mrslog", os.path.basename(path))
    got, stats = read_all(path)
    assert got == recs
    assert stats.records == 300 and stats.torn_tail_bytes == 0 and stats.corrupt_regions == 0
    with LogReader(path) as r:
        h = r.header
    assert (h.site, h.host, h.writer, h.t_start_ns) == ("testsite", "hostA", "test-writer", T0_NS)
    assert h.gps_week == 2318                      # GPS week of 2024-06-10
    assert h.topics == tuple(TOPICS) and h.file_index == 0 and h.session == w.session
    b = read_bulk(path)
    assert len(b) == 300
    assert [(int(b.topic_id[i]), int(b.t_recv_ns[i]), b.payload(i)) for i in range(300)] == recs
    assert b.payloads() == [p for _, _, p in recs]


def test_byte_layout_matches_the_spec(tmp_path):
    w = write_all(tmp_path, [(1, 123456789, b"\x01\x02\x03")])
    data = open(w.files[0], "rb").read()
    assert data[:8] == b"MRSLOG03"
    version, hlen = struct.unpack_from("<HI", data, 8)
    assert version == 1
    assert struct.unpack_from("<I", data, 14 + hlen)[0] == zlib.crc32(data[:14 + hlen])
    hdr_map = msgpack.unpackb(data[14:14 + hlen])
    assert hdr_map["topics"][1] == {"id": 1, "key": "radio/fix", "type": "BeaconFix",
                                    "schema_version": 1, "logged": True}
    rec = data[14 + hlen + 4:]
    assert rec == (b"\xc1\xe5" + struct.pack("<HqI", 1, 123456789, 3) + b"\x01\x02\x03"
                   + struct.pack("<I", zlib.crc32(rec[:19])))
    assert len(rec) == 23
    assert encode_record(1, 123456789, b"\x01\x02\x03") == rec
    # the worked example in docs/wire/mrslog03.md
    assert rec == bytes.fromhex("c1 e5 01 00 15 cd 5b 07 00 00 00 00 03 00 00 00 01 02 03 79 92 14 f3")
    assert zlib.crc32(b"123456789") == 0xCBF43926


# ------------------------------------------------------------ damage
def test_torn_tail_at_every_byte_offset_of_the_last_record(tmp_path):
    recs = sample_records(30)
    w = write_all(tmp_path, recs)
    data = open(w.files[0], "rb").read()
    last_len = len(recs[-1][2]) + lf.REC_OVERHEAD
    start = len(data) - last_len
    cut_path = tmp_path / "cut.mrslog"
    for cut in range(start, len(data)):
        cut_path.write_bytes(data[:cut])
        got, stats = read_all(cut_path)
        assert got == recs[:-1], cut
        assert stats.torn_tail_bytes == cut - start
        assert stats.corrupt_regions == 0
        b = read_bulk(cut_path)
        assert len(b) == 29 and b.stats.torn_tail_bytes == cut - start


def test_a_corrupted_byte_in_the_middle_loses_only_that_record(tmp_path):
    recs = sample_records(40)
    w = write_all(tmp_path, recs)
    data = bytearray(open(w.files[0], "rb").read())
    _, first = decode_header(bytes(data))
    k = 20
    start = first + sum(len(p) + lf.REC_OVERHEAD for _, _, p in recs[:k])
    end = start + len(recs[k][2]) + lf.REC_OVERHEAD
    bad_path = tmp_path / "bad.mrslog"
    for off in range(start, end):
        for flip in (0x01, 0xFF):
            bad = bytearray(data)
            bad[off] ^= flip
            bad_path.write_bytes(bad)
            got, stats = read_all(bad_path)
            assert got == recs[:k] + recs[k + 1:], (off, flip)
            assert stats.corrupt_regions == 1 and stats.torn_tail_bytes == 0
            assert stats.corrupt_bytes == end - start
            assert stats.warnings


def test_garbage_between_records_and_a_false_sync_inside_a_payload(tmp_path):
    sync_payload = b"xx" + lf.SYNC + struct.pack("<HqI", 1, 5, 2) + b"zz" + b"\0\0\0\0" + b"tail"
    recs = [(1, 1, b"a"), (1, 2, sync_payload), (7, 3, b"c")]
    w = write_all(tmp_path, recs)
    data = open(w.files[0], "rb").read()
    _, first = decode_header(data)
    r0 = first + 21
    spliced = data[:r0] + b"\xc1\xe5GARBAGE\xc1" + data[r0:]
    p = tmp_path / "g.mrslog"
    p.write_bytes(spliced)
    got, stats = read_all(p)
    assert got == recs
    assert stats.corrupt_regions == 1 and stats.corrupt_bytes == 10


def test_bad_headers_raise_format_error(tmp_path):
    p = tmp_path / "x.mrslog"
    for content in (b"", b"MRSLOG0", b"NOTALOG3" + b"\0" * 40):
        p.write_bytes(content)
        with pytest.raises(LogFormatError):
            LogReader(p)
    w = write_all(tmp_path / "d", sample_records(3))
    data = bytearray(open(w.files[0], "rb").read())
    data[8] = 9                                      # unknown format version (a real one:
    _, first = decode_header(bytes(open(w.files[0], "rb").read()))   # its header CRC matches)
    data[first - 4:first] = struct.pack("<I", zlib.crc32(bytes(data[:first - 4])))
    p.write_bytes(data)
    with pytest.raises(LogFormatError, match="version 9"):
        read_bulk(p)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=400), st.integers(0, 2000), st.integers(0, 255))
def test_reader_never_raises_on_damaged_records(tmp_path, junk, where, value):
    recs = sample_records(12)
    d = tempfile.mkdtemp(dir=tmp_path)
    w = write_all(d, recs)
    data = bytearray(open(w.files[0], "rb").read())
    _, first = decode_header(bytes(data))
    pos = first + where % (len(data) - first)
    data[pos] = value
    data[pos:pos] = junk
    p = os.path.join(d, "damaged.mrslog")
    with open(p, "wb") as f:
        f.write(data)
    got, stats = read_all(p)
    assert len(got) >= len(recs) - 2                  # at most the two records around the damage
    assert all(r in recs for r in got)
    assert len(read_bulk(p)) == len(got)


# ------------------------------------------------------------ hypothesis round trip
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from([0, 1, 7]), st.integers(-2**63, 2**63 - 1),
                          st.binary(max_size=300)), max_size=60),
       st.integers(4096, 20000))
def test_random_payload_lists_round_trip(tmp_path, recs, max_file_bytes):
    d = tempfile.mkdtemp(dir=tmp_path)
    w = write_all(d, recs, max_file_bytes=max_file_bytes, flush_bytes=1000)
    got = []
    for p in w.files:
        got += read_all(p)[0]
        assert os.path.getsize(p) <= max_file_bytes
    assert got == recs


# ------------------------------------------------------------ rotation
def test_rotation_by_size(tmp_path):
    recs = sample_records(600)
    w = write_all(tmp_path, recs, max_file_bytes=8192)
    files = list_log_files(tmp_path, "flight")
    assert files == w.files and len(files) > 3
    got = []
    for i, p in enumerate(files):
        assert os.path.getsize(p) <= 8192
        assert p.endswith(f"_{i:04d}.mrslog")
        with LogReader(p) as r:
            assert r.header.file_index == i and r.header.session == w.session
        got += read_all(p)[0]
    assert got == recs
    inf = info(files)
    assert inf.records == 600 and sum(t.count for t in inf.topics.values()) == 600


def test_rotation_by_time(tmp_path):
    clock = Clock()
    w = make_writer(tmp_path, clock, max_file_s=10.0)
    for k in range(300):                          # 30 s at 10 Hz
        clock.t_s = k * 0.1
        w.append(1, clock.wall_ns(), b"x" * 10)
        w.tick()
    w.close()
    assert len(w.files) == 3
    starts = []
    for p in w.files:
        with LogReader(p) as r:
            starts.append(r.header.t_start_ns)
    assert all(10e9 - 0.5e9 <= b - a <= 10e9 + 0.5e9 for a, b in zip(starts, starts[1:]))
    assert sum(len(read_all(p)[0]) for p in w.files) == 300


# ------------------------------------------------------------ flush policy
def test_flush_and_fsync_policy(tmp_path, monkeypatch):
    fsyncs = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (fsyncs.append(fd), real_fsync(fd)))
    clock = Clock()
    w = make_writer(tmp_path, clock, flush_interval_s=0.2, fsync_max_age_s=0.5)
    w.append(1, 1, b"a")
    w.tick()
    assert w.files == [] and w.buffered_bytes == 21          # nothing written yet
    clock.t_s = 0.19
    w.tick()
    assert w.files == []
    clock.t_s = 0.2
    w.tick()                                                  # written, not yet synced
    assert len(w.files) == 1 and w.buffered_bytes == 0 and fsyncs == []
    clock.t_s = 0.5
    w.tick()
    assert len(fsyncs) == 1                                   # oldest unsynced record 0.5 s old
    # continuous data at 100 Hz: at most 1 s of data ever unsynced, ~2 fsyncs/s
    fsyncs.clear()
    worst_age = 0.0
    last_sync_t = 0.5
    for k in range(1, 1001):
        clock.t_s = 0.5 + k * 0.01
        w.append(1, k, b"b" * 50)
        n = len(fsyncs)
        w.tick()
        if len(fsyncs) > n:
            last_sync_t = clock.t_s
        worst_age = max(worst_age, clock.t_s - last_sync_t)
    assert worst_age < 1.0
    assert 15 <= len(fsyncs) <= 25                            # 10 s: about two a second
    # a big burst is written at once (flush_bytes), before the interval
    clock.t_s += 0.001
    for k in range(30000):
        w.append(0, k, b"c" * 50)
    w.tick()
    assert w.buffered_bytes < 1024 * 1024
    w.close()


def test_params_validation():
    with pytest.raises(ValueError, match="fsync_max_age_s"):
        LogWriterParams(fsync_max_age_s=2.0)
    with pytest.raises(ValueError, match="flush_interval_s"):
        LogWriterParams(flush_interval_s=0.8, fsync_max_age_s=0.5)
    with pytest.raises(ValueError, match="max_file_bytes"):
        LogWriterParams(max_file_bytes=10)
    w = make_writer("/nonexistent-never-written")
    with pytest.raises(ValueError, match="topic_id=3"):
        w.append(3, 0, b"")


# ------------------------------------------------------------ write errors
def test_unwritable_directory_raises_with_the_path(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    target = blocker / "logs"
    w = make_writer(target)
    w.append(1, 1, b"keep me")
    with pytest.raises(LogWriteError) as ei:
        w.flush()
    e = ei.value
    assert e.op == "mkdir" and e.path == str(target) and str(target) in str(e)
    assert e.errno == errno.ENOTDIR
    assert w.buffered_bytes == 7 + 20 and w.stats.write_errors == 1


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_directory_raises_with_the_path(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        w = make_writer(d)
        w.append(1, 1, b"x")
        with pytest.raises(LogWriteError) as ei:
            w.flush()
        assert ei.value.op == "create" and str(d) in ei.value.path
        assert ei.value.errno == errno.EACCES
    finally:
        d.chmod(0o755)


def test_permission_denied_then_retry_keeps_every_record(tmp_path, monkeypatch):
    real_open = os.open

    def denied(path, *a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", path)

    monkeypatch.setattr(os, "open", denied)
    clock = Clock()
    w = make_writer(tmp_path / "logs", clock, retry_interval_s=1.0)
    recs = sample_records(50)
    for r in recs[:25]:
        w.append(*r)
    clock.t_s = 0.3
    with pytest.raises(LogWriteError) as ei:
        w.tick()
    assert ei.value.op == "create" and str(tmp_path / "logs") in ei.value.path
    assert ei.value.errno == errno.EACCES and "EACCES" in str(ei.value)
    clock.t_s = 0.8
    w.tick()                                           # within the retry interval: no attempt
    assert w.stats.write_errors == 1
    monkeypatch.setattr(os, "open", real_open)
    for r in recs[25:]:
        w.append(*r)
    clock.t_s = 1.4
    w.tick()
    w.close()
    assert read_all(w.files[0])[0] == recs


def test_disk_full_mid_write_keeps_buffer_and_file_on_a_record_boundary(tmp_path, monkeypatch):
    clock = Clock()
    w = make_writer(tmp_path, clock, retry_interval_s=0.0)
    recs = sample_records(200)
    for r in recs[:100]:
        w.append(*r)
    w.flush()                                         # header + 100 records on disk
    size_before = os.path.getsize(w.files[0])
    real_write = os.write
    state = {"budget": 1000}

    def full_write(fd, data):
        if fd != w._fd:
            return real_write(fd, data)
        if state["budget"] <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = real_write(fd, bytes(data[:state["budget"]]))
        state["budget"] -= n
        return n

    monkeypatch.setattr(os, "write", full_write)
    for r in recs[100:]:
        w.append(*r)
    with pytest.raises(LogWriteError) as ei:
        w.flush()
    assert ei.value.disk_full and ei.value.op == "write"
    assert ei.value.buffered_bytes > 0 and ei.value.path == w.files[0]
    got, stats = read_all(w.files[0])                 # what is on disk reads clean
    assert stats.torn_tail_bytes == 0 and got == recs[:len(got)] and len(got) > 100
    assert os.path.getsize(w.files[0]) > size_before
    monkeypatch.setattr(os, "write", real_write)   # space freed
    w.flush()
    w.close()
    assert read_all(w.files[0])[0] == recs


def test_buffer_cap_drops_are_counted_and_logged(tmp_path, monkeypatch):
    def denied(path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", path)

    real_open = os.open
    monkeypatch.setattr(os, "open", denied)
    w = make_writer(tmp_path, flush_bytes=1000, buffer_cap_bytes=5000, retry_interval_s=0.0)
    kept = dropped = 0
    for i in range(100):
        if w.append(1, i, b"p" * 80):
            kept += 1
        else:
            dropped += 1
    assert kept == 5000 // 100 and dropped == 50
    with pytest.raises(LogWriteError) as ei:
        w.flush()
    assert ei.value.dropped_records == 50 and ei.value.disk_full
    monkeypatch.setattr(os, "open", real_open)
    w.close()
    assert w.stats.records_dropped == 50 and w.stats.records_written == 51   # + the meta record
    got, _ = read_all(w.files[0])
    assert [t for _, t, _ in got] == list(range(50))
    inf = info(w.files[0])
    assert inf.writer_dropped_records == 50 and inf.records == 50
    with LogReader(w.files[0]) as r:
        meta = [msgpack.unpackb(x.payload) for x in r.records(include_meta=True)
                if x.topic_id == lf.META_TOPIC_ID]
    assert meta[0]["event"] == "dropped" and meta[0]["t_first_ns"] == 50 and meta[0]["t_last_ns"] == 99


# ------------------------------------------------------------ info
def test_info_counts_rates_and_gaps_through_the_hook(tmp_path):
    w = make_writer(tmp_path)
    seqs = [s for s in range(100) if s not in (10, 11, 50)]     # 3 missing, 2 places
    for s in seqs:
        w.append(1, T0_NS + s * 100_000_000, msgpack.packb({"seq": s, "pub": "ingest@a"}))
    for s in range(20):                                         # second publisher, no gaps
        w.append(1, T0_NS + s * 100_000_000, msgpack.packb({"seq": s, "pub": "ingest@b"}))
    for s in range(0, 200):
        w.append(7, T0_NS + s * 10_000_000, msgpack.packb({"seq": s, "pub": "est"}))
    w.close()

    def seq_of(key, payload):
        d = msgpack.unpackb(payload)
        return d["pub"], d["seq"]

    inf = info(w.files[0], seq_of=seq_of)
    fix, trk = inf.topics["radio/fix"], inf.topics["track/state"]
    assert (fix.count, fix.publishers, fix.gaps, fix.gap_events) == (117, 2, 3, 2)
    assert (trk.count, trk.gaps, trk.rate_hz) == (200, 0, pytest.approx(100.0))
    assert inf.duration_s == pytest.approx(9.9)
    assert inf.site == "testsite" and inf.gaps_counted
    text = inf.format()
    assert "radio/fix" in text and "track/state" in text
    no_hook = info(w.files[0])
    assert not no_hook.gaps_counted and no_hook.topics["radio/fix"].gaps == 0


# ------------------------------------------------------------ hostile files (issue #26)
def _meta(payload_obj=None, raw: bytes | None = None) -> bytes:
    payload = raw if raw is not None else msgpack.packb(payload_obj)
    return encode_record(lf.META_TOPIC_ID, T0_NS, payload)


def _file_with_tail(tmp_path, name, tail: bytes, n=9):
    w = write_all(tmp_path / name, sample_records(n))
    with open(w.files[0], "ab") as f:
        f.write(tail)
    return w.files[0]


def test_info_survives_meta_records_that_are_not_maps_or_have_odd_values(tmp_path, capsys):
    from services import cli
    tail = b"".join([
        _meta([1, 2, 3]),                                   # CRC-valid, payload a list
        _meta("dropped"), _meta(7), _meta(raw=b"\xc1\xc1"),  # a str, an int, not msgpack
        _meta({"event": 5}),                                # event not a str
        _meta({"event": "dropped", "records": "abc"}), _meta({"event": "dropped", "records": [1]}),
        _meta({"event": "dropped", "records": 1e30}), _meta({"event": "dropped", "records": True}),
        _meta({"event": "dropped", "records": -4}), _meta({"event": "dropped"}),
        _meta({"event": "dropped", "records": 12}),          # the one good drop report
    ]) + encode_record(1, T0_NS + 10**9, b"after")
    p = _file_with_tail(tmp_path, "m", tail)
    li = info(p)
    assert li.writer_dropped_records == 12
    assert li.bad_meta_records == 5 + 6
    assert li.records == 10
    assert cli.main(["log", "info", p]) == 0
    out = capsys.readouterr().out
    assert "writer dropped 12, bad meta 11" in out
    b = read_bulk(p)
    assert all(isinstance(m, dict) for m in b.meta) and b.stats.bad_meta_records == 5


def test_header_values_of_the_wrong_type_are_damage_not_a_crash(tmp_path):
    h = lf.LogHeader(site="s", t_start_ns=T0_NS, gps_week=2318, host="h", writer="w", topics=tuple(TOPICS))
    d = h.to_map()
    d.update(t_start_ns=1e300, gps_week="x", site=None, topics=[d["topics"][0], [1], {"id": True}])
    body = msgpack.packb(d)
    head = struct.pack("<8sHI", lf.MAGIC, 1, len(body)) + body
    p = tmp_path / "odd.mrslog"
    p.write_bytes(head + struct.pack("<I", zlib.crc32(head)) + encode_record(0, T0_NS, b"x"))
    got = info(str(p))
    assert got.records == 1 and "t_start_ns" in got.header_damage[0]
    assert "topic table entry 1 unreadable" in got.header_damage[0]
    assert got.topics["radio/raw"].count == 1
    assert "DAMAGED" in got.format()


def test_crc_of_a_range_by_checkpoints_equals_the_direct_crc():
    import random
    rng = random.Random(1)
    data = bytes(rng.randrange(256) for _ in range(300_000))
    from common.logfile.reader import _Scanner
    sc = _Scanner(data, 0, "x", lf.ReadStats())
    for _ in range(300):
        a = rng.randrange(len(data))
        b = rng.randrange(a, len(data) + 1)
        assert sc.crc_range(a, b) == zlib.crc32(data[a:b]), (a, b)
    a1, b1 = b"hello " * 999, b"world" * 12345
    assert lf.crc32_shift(zlib.crc32(a1), len(b1)) ^ zlib.crc32(b1) == zlib.crc32(a1 + b1)
    sc.close()


class _CountingZlib:
    """zlib with crc32 counting the bytes it is given (the work a reader does)."""

    def __init__(self):
        self.nbytes = 0

    def crc32(self, data, value=0):
        self.nbytes += len(data)
        return zlib.crc32(data, value)


@pytest.mark.parametrize("kind", ["fitting_headers", "dense", "magics", "alternating"])
def test_resynchronisation_work_is_linear_in_the_file_size(tmp_path, monkeypatch, kind):
    from bench.bench_logfile import hostile_file
    lf.crc32_shift(1, 1)                                    # build the shift tables first
    recs = sample_records(6)
    per_byte = []
    for size in (96 * 1024, 384 * 1024):          # both past the dense candidates' 57 KiB reach
        p = str(tmp_path / f"{kind}{size}.mrslog")
        hostile_file(p, kind, size, recs)
        z = _CountingZlib()
        mods = [m for m in (lf.fileformat, lf.reader, lf.writer) if hasattr(m, "zlib")]
        for m in mods:
            monkeypatch.setattr(m, "zlib", z)
        got, stats = read_all(p)
        n_bulk = len(read_bulk(p))
        for m in mods:
            monkeypatch.setattr(m, "zlib", zlib)
        # every intact record after the damage ("alternating" has its own among the damage)
        assert got[-len(recs):] == recs and n_bulk == len(got)
        assert kind == "alternating" or len(got) == len(recs)
        # the damage is accounted: skipped bytes, or (MRSLOG03 magics) unreadable file headers
        assert stats.corrupt_regions + stats.torn_tail_bytes + stats.damaged_headers >= 1
        per_byte.append(z.nbytes / os.path.getsize(p))
    # CRC work per file byte does not grow with the size (quadratic would be 4x)
    assert per_byte[1] < 1.5 * per_byte[0] + 50, per_byte
    assert per_byte[1] < 5000, per_byte


def _big_log(tmp_path, n=1000):
    recs = [((0, 1, 7)[i % 3], T0_NS + i * 1_000_000, msgpack.packb({"seq": i})) for i in range(n)]
    w = write_all(tmp_path / "big", recs)
    return w.files[0], recs


def test_one_flipped_bit_anywhere_in_the_file_header_keeps_every_record(tmp_path):
    path, recs = _big_log(tmp_path)
    data = open(path, "rb").read()
    _, first = decode_header(data)
    p = tmp_path / "flipped.mrslog"
    for pos in range(first):
        for bit in (0, 5) if pos < 18 else (pos % 8,):
            bad = bytearray(data)
            bad[pos] ^= 1 << bit
            p.write_bytes(bad)
            with LogReader(p) as r:
                got = [(x.topic_id, x.t_recv_ns, x.payload) for x in r]
                assert got == recs, (pos, bit)
                assert r.header.damage and r.stats.header_damage, (pos, bit)
                assert r.stats.corrupt_regions == 0 and r.stats.torn_tail_bytes == 0
            assert len(read_bulk(p)) == len(recs)


def test_damaged_header_topics_as_far_as_it_parses_else_by_id(tmp_path):
    path, recs = _big_log(tmp_path)
    data = bytearray(open(path, "rb").read())
    i = data.index(b"track/state")
    data[i - 1] = 0xC1                      # a never-used msgpack byte inside the last topic entry
    p = tmp_path / "half.mrslog"
    p.write_bytes(data)
    li = info(str(p))
    assert li.records == 1000 and li.header_damage
    assert li.topics["radio/raw"].count == 334 and li.topics["radio/fix"].count == 333
    assert li.topics["?7"].count == 333 and li.unknown_topic_records == 333
    data[10:14] = struct.pack("<I", 0xFFFFFFF0)          # and a length that runs past the end
    data[14] = 0xC1                                      # and a map that does not parse at all
    p.write_bytes(data)
    li = info(str(p))
    assert li.records == 1000 and set(li.topics) == {"?0", "?1", "?7"}
    assert "header length" in li.header_damage[0] and "DAMAGED" in li.format()


def test_not_a_log_file_is_still_an_error(tmp_path):
    p = tmp_path / "x.mrslog"
    p.write_bytes(b"MRSLOGXY" + bytes(200))          # 7 bits off the magic: not ours
    with pytest.raises(LogFormatError, match="not an MRSLOG03 file"):
        LogReader(p)


def _log_with_topics(directory, topics, records):
    w = LogWriter(LogWriterParams(directory=str(directory)), site="s2", topics=topics, host="hostB",
                  wall_clock_ns=lambda: T0_NS)
    for r in records:
        w.append(*r)
    w.close()
    return open(w.files[0], "rb").read()


@pytest.mark.parametrize("torn", [False, True])
def test_a_concatenated_second_file_is_read_with_its_own_topic_table(tmp_path, torn):
    a = _log_with_topics(tmp_path / "a", TOPICS, [(1, T0_NS + i, b"fix%d" % i) for i in range(5)])
    other = [TopicEntry(1, "gimbal/feedback", "GimbalFeedback", 1), TopicEntry(3, "zoom/state", "ZoomState", 1)]
    b = _log_with_topics(tmp_path / "b", other, [(1, T0_NS + 100 + i, b"fb%d" % i) for i in range(7)]
                         + [(3, T0_NS + 200, b"z")])
    if torn:
        a = a[:-7]                                   # the first file's last record torn
    p = tmp_path / "cat.mrslog"
    p.write_bytes(a + b)
    with LogReader(p) as r:
        got = [(r.headers[x.section].topic_by_id()[x.topic_id].key, x.payload) for x in r]
        assert r.stats.headers == 2 and r.headers[1].host == "hostB"
    n_a = 4 if torn else 5
    assert got == ([("radio/fix", b"fix%d" % i) for i in range(n_a)]
                   + [("gimbal/feedback", b"fb%d" % i) for i in range(7)] + [("zoom/state", b"z")])
    li = info(str(p))
    assert li.topics["radio/fix"].count == n_a and li.topics["gimbal/feedback"].count == 7
    assert li.topics["zoom/state"].count == 1 and li.unknown_topic_records == 0
    assert li.headers == 2 and "files concatenated" in li.format()
