"""Beacon telemetry codec: check values, hand-computed frames, stream
resynchronisation and link accounting; property tests with hypothesis."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.codec.beacon import (
    FrameDecoder, SequenceTracker, crc16_ccitt_false, decode_v1_bulk, encode_v1, encode_v2)


def crc_bitwise(data: bytes) -> int:
    """Independent CRC-16/CCITT-FALSE, bit by bit."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


HAND_V1 = bytes.fromhex("aa 55 01 00 e8 03 00 00 4b 52 40 1c 43 f4 17 05 39 30 96 00 38 ff 19 00"
                        " 00 00 00 00 00 40 33 01 6f 65")


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc_bitwise(b"123456789") == 0x29B1


def test_v1_hand_computed_frame():
    # lat 47.3977419 -> 0x1C40524B, lon 8.5455939 -> 0x0517F443, alt 123.45 m -> 12345 cm,
    # vel N 1.5 / E -2.0 / D 0.25 m/s -> 150 / -200 / 25 cm/s, qz 0.5 -> 16384, fix 3 + HDOP 1.5 -> 0x33
    b = encode_v1(frame_id=1, timestamp_ms=1000, lat_deg=47.3977419, lon_deg=8.5455939,
                  alt_msl_m=123.45, vel_ned_mps=(1.5, -2.0, 0.25), quat_xyz=(0, 0, 0.5),
                  fix_type=3, hdop=1.5, gps_fresh=True)
    assert b == HAND_V1
    assert len(b) == 34
    assert struct.unpack_from("<H", b, 32)[0] == crc_bitwise(b[2:32])
    (f,) = FrameDecoder().feed(HAND_V1)
    assert f.version == 1 and f.frame_id == 1 and f.timestamp_ms == 1000
    assert abs(f.lat_deg - 47.3977419) < 1e-9 and abs(f.lon_deg - 8.5455939) < 1e-9
    assert abs(f.alt_msl_m - 123.45) < 1e-9 and not f.alt_saturated
    assert f.vel_ned_mps == (1.5, -2.0, 0.25)
    w, x, y, z = f.quat_wxyz
    assert abs(z - 16384 / 32767) < 1e-12 and abs(w - math.sqrt(1 - z * z)) < 1e-12 and w >= 0
    assert f.fix_type == 3 and f.hdop == 1.5 and f.gps_fresh and f.fix_valid


def test_v1_saturated_altitude_is_not_a_height():
    for alt in (400.0, 327.67, -400.0):
        (f,) = FrameDecoder().feed(encode_v1(frame_id=0, timestamp_ms=0, lat_deg=0, lon_deg=0,
                                             alt_msl_m=alt))
        assert f.alt_saturated and math.isnan(f.alt_msl_m)
    (f,) = FrameDecoder().feed(encode_v1(frame_id=0, timestamp_ms=0, lat_deg=0, lon_deg=0,
                                         alt_msl_m=327.66))
    assert not f.alt_saturated and abs(f.alt_msl_m - 327.66) < 1e-9


def test_fix_validity_rules():
    for fix_type, valid in ((0, False), (1, False), (2, False), (3, True), (4, True), (5, False)):
        (f,) = FrameDecoder().feed(encode_v1(frame_id=0, timestamp_ms=0, lat_deg=0, lon_deg=0,
                                             alt_msl_m=0, fix_type=fix_type))
        assert f.fix_valid is valid
    (f,) = FrameDecoder().feed(encode_v2(beacon_id=1, frame_id=0, timestamp_ms=0, itow_ms=0,
                                         lat_deg=0, lon_deg=0, alt_hae_m=0, alt_msl_m=0,
                                         fix_type=3, gnss_fix_ok=False))
    assert not f.fix_valid


def test_v2_fields_round_trip_and_layout():
    b = encode_v2(beacon_id=0x1234, frame_id=65535, timestamp_ms=123456, itow_ms=604_799_999,
                  lat_deg=-33.8688197, lon_deg=151.2092955, alt_hae_m=8999.999, alt_msl_m=-499.5,
                  vel_ned_mps=(10.0, -20.0, 3.5), h_acc_m=1.234, v_acc_m=2.5, s_acc_mps=0.125,
                  quat_xyz=(0.1, -0.2, 0.3), fix_type=4, gnss_fix_ok=True, gps_fresh=False,
                  hdop=1.7, num_sv=17)
    assert len(b) == 56 and b[:2] == b"\xaa\x56" and b[2] == 51 and b[3] == 2
    assert struct.unpack_from("<H", b, 54)[0] == crc_bitwise(b[2:54])
    (f,) = FrameDecoder().feed(b)
    assert (f.version, f.beacon_id, f.frame_id, f.itow_ms) == (2, 0x1234, 65535, 604_799_999)
    assert abs(f.alt_hae_m - 8999.999) < 1e-9 and abs(f.alt_msl_m + 499.5) < 1e-9
    assert f.vel_ned_mps == (10.0, -20.0, 3.5)
    assert abs(f.h_acc_m - 1.234) < 1e-9 and f.num_sv == 17 and not f.gps_fresh
    assert f.fix_valid and abs(f.hdop - 1.7) < 1e-9


def test_v2_longer_length_is_accepted_and_tail_ignored():
    b = bytearray(encode_v2(beacon_id=1, frame_id=2, timestamp_ms=3, itow_ms=4, lat_deg=1,
                            lon_deg=2, alt_hae_m=3, alt_msl_m=4))
    body = bytes([55]) + bytes(b[3:54]) + b"\x01\x02\x03\x04"  # a future v2 with 4 extra bytes
    import binascii
    frame = b"\xaa\x56" + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))
    (f,) = FrameDecoder().feed(frame)
    assert f.frame_id == 2 and len(f.raw) == len(frame)


def _v1(fid, ts):
    return encode_v1(frame_id=fid, timestamp_ms=ts, lat_deg=1, lon_deg=2, alt_msl_m=3)


def test_resync_after_garbage_false_sync_truncation_and_crc_failure():
    good = [_v1(i, i * 100) for i in range(6)]
    bad = bytearray(good[2])
    bad[20] ^= 1
    stream = (b"\x00\xaa\xaa\x55garbage" + good[0] + good[1][:20] + good[1] + bytes(bad)
              + b"\xaa\x56\xff" + good[3] + good[4] + good[5][:10])
    d = FrameDecoder()
    frames = d.feed(stream)
    assert [f.frame_id for f in frames] == [0, 1, 3, 4]
    assert d.crc_errors >= 2
    assert d.bytes_discarded > 0
    frames = d.feed(good[5][10:])  # the truncated tail completes in the next chunk
    assert [f.frame_id for f in frames] == [5]
    tot = d.totals()
    assert tot.lost_frames == 1  # frame 2 (corrupted) is a gap


def test_sequence_accounting_wrap_reorder_duplicates_reboot():
    t = SequenceTracker()
    for fid in (65533, 65534, 65535, 0, 1):       # wrap is not a gap
        t.observe(fid, 1000 + fid % 100)
    assert t.c.lost_frames == 0
    t.observe(3, 2000)                           # 2 missing
    assert t.c.lost_frames == 1
    assert t.observe(2, 1990) == "late"          # arrives late: not a gap after all
    assert t.c.lost_frames == 0 and t.c.late_frames == 1
    assert t.observe(3, 2000) == "duplicate"
    assert t.c.duplicates == 1
    t.observe(10, 2700)
    assert t.c.lost_frames == 6
    assert t.observe(0, 50) == "reboot"          # timestamp went back: no gap counted
    assert t.c.reboots == 1 and t.c.lost_frames == 6
    t.observe(1, 150)
    assert t.c.lost_frames == 6


def test_duplicate_frames_are_flagged():
    d = FrameDecoder()
    f = _v1(5, 500)
    out = d.feed(f + f + _v1(6, 600))
    assert [x.duplicate for x in out] == [False, True, False]
    assert d.totals().duplicates == 1


def test_bulk_decoder_matches_streaming():
    frames = [_v1(i, i * 10) for i in range(200)]
    data = b"\x13\xaa".join(frames)
    rows = decode_v1_bulk(data)
    assert [r[0] for r in rows] == list(range(200))


# ---- properties --------------------------------------------------------------
# each frame is built with a timestamp the test chooses (1 s apart: the decoder
# refuses a frame whose time steps back without being a reboot)
frame_strategy = st.one_of(
    st.builds(lambda fid, lat, lon, alt: ("v1", fid, lambda ts: encode_v1(
        frame_id=fid, timestamp_ms=ts, lat_deg=lat, lon_deg=lon, alt_msl_m=alt)),
        st.integers(0, 65535), st.floats(-90, 90), st.floats(-180, 180),
        st.floats(-300, 300)),
    st.builds(lambda bid, fid, itow: ("v2", fid, lambda ts: encode_v2(
        beacon_id=bid, frame_id=fid, timestamp_ms=ts, itow_ms=itow, lat_deg=10, lon_deg=20,
        alt_hae_m=100, alt_msl_m=50)),
        st.integers(0, 65535), st.integers(0, 65535), st.integers(0, 604_799_999)),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(frame_strategy, st.binary(max_size=40)), min_size=1, max_size=25),
       st.lists(st.integers(1, 60), min_size=1, max_size=30), st.data())
def test_frames_in_noise_split_anywhere_are_all_recovered(items, cuts, data):
    stream = b""
    expected = []
    for k, ((ver, fid, build), noise) in enumerate(items):
        fr = build(5000 + 1000 * k)
        # noise must not end with a partial sync that swallows the frame start; a real
        # decoder may legitimately lose a frame only if noise+frame forms a valid frame,
        # which the CRC makes vanishingly rare; we keep noise free of 0xAA to make the
        # property exact.
        noise = noise.replace(b"\xaa", b"\x00")
        stream += noise + fr
        expected.append(fr)
    d = FrameDecoder()
    got = []
    pos = 0
    for c in cuts:
        got += d.feed(stream[pos:pos + c])
        pos += c
    got += d.feed(stream[pos:])
    assert [f.raw for f in got] == expected


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=20))
def test_random_bytes_never_raise(chunks):
    d = FrameDecoder()
    for c in chunks:
        for f in d.feed(c):
            assert f.version in (1, 2)
    assert d.bytes_discarded + d.pending_bytes + 34 * d.frames_v1 + 56 * d.frames_v2 <= \
        sum(map(len, chunks)) + 200


# ---- hostile streams (issue #26) -------------------------------------------
def _hv1(fid, ts, **kw):
    args = dict(frame_id=fid, timestamp_ms=ts, lat_deg=47.4, lon_deg=8.5, alt_msl_m=400.0)
    args.update(kw)
    return encode_v1(**args)


def _hv2(fid, ts, **kw):
    args = dict(beacon_id=7, frame_id=fid, timestamp_ms=ts, itow_ms=100_000 + ts, lat_deg=47.4,
                lon_deg=8.5, alt_hae_m=450.0, alt_msl_m=400.0)
    args.update(kw)
    return encode_v2(**args)


def test_a_stray_v2_sync_does_not_hold_back_the_v1_frames_after_it():
    d = FrameDecoder()
    assert d.feed(b"\xaa\x56\xc8") == []                 # claims 200 bytes: wait ...
    for k in range(5):
        got = d.feed(_hv1(k, 1000 + 10 * k))
        assert [f.frame_id for f in got] == [k], k    # ... but each v1 frame comes out as it completes
    assert d.v2_waits_abandoned == 1 and d.frames_ok == 5 and d.crc_errors == 0


def test_a_real_v2_frame_split_anywhere_is_still_awaited_and_delivered():
    v2 = _hv2(3, 5000)
    for cut in range(1, len(v2)):
        d = FrameDecoder()
        got = d.feed(v2[:cut]) + d.feed(v2[cut:])
        assert [(f.version, f.frame_id) for f in got] == [(2, 3)]
        assert d.v2_waits_abandoned == 0


@pytest.mark.parametrize("frame,reason", [
    (_hv1(1, 1000, lat_deg=95.0), "lat_lon"),
    (_hv1(1, 1000, lon_deg=-180.5), "lat_lon"),
    (_hv1(1, 1000, fix_type=7), "fix_type"),
    (_hv2(1, 1000, fix_type=9), "fix_type"),
    (_hv2(1, 1000, lat_deg=-91.0), "lat_lon"),
    (_hv2(1, 1000, itow_ms=604_800_000), "itow"),
])
def test_crc_valid_but_implausible_frames_are_refused_and_counted(frame, reason):
    d = FrameDecoder()
    got = d.feed(frame + _hv1(2, 1100))
    assert [f.frame_id for f in got] == [2]              # the next real frame is still found
    assert d.frames_implausible == 1 and d.implausible[reason] == 1
    assert d.frames_ok == 1 and d.crc_errors == 0


def test_time_stepping_back_is_refused_except_as_a_reboot():
    d = FrameDecoder()
    got = d.feed(_hv1(10, 50_000) + _hv1(11, 49_500) + _hv1(12, 50_020))
    assert [f.frame_id for f in got] == [10, 12]         # 11 went back 0.5 s: not plausible
    assert d.implausible["time_backstep"] == 1
    got = d.feed(_hv1(0, 300))                            # back by ~50 s: the beacon rebooted
    assert [f.frame_id for f in got] == [0] and d.totals().reboots == 1
    # a late frame (older id) carries an older time and is not refused
    got = d.feed(_hv1(2, 320) + _hv1(1, 310))
    assert [f.frame_id for f in got] == [2, 1] and d.implausible["time_backstep"] == 1
    # the plain millis() wrap is forward time
    d2 = FrameDecoder()
    assert len(d2.feed(_hv1(1, 0xFFFFFFF0) + _hv1(2, 0x10))) == 2 and d2.frames_implausible == 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.sampled_from(["v1", "v2", "stray2", "stray1", "junk"]), min_size=1, max_size=12),
       st.lists(st.integers(1, 120), max_size=30), st.data())
def test_decoded_frames_do_not_depend_on_how_the_stream_is_split(kinds, cuts, data):
    parts = []
    for k, kind in enumerate(kinds):
        if kind == "v1":
            parts.append(_hv1(k, 1000 + 10 * k))
        elif kind == "v2":
            parts.append(_hv2(k, 1000 + 10 * k))
        elif kind == "stray2":
            parts.append(b"\xaa\x56" + bytes([data.draw(st.integers(51, 200))]))
        elif kind == "stray1":
            parts.append(b"\xaa\x55")
        else:
            parts.append(data.draw(st.binary(max_size=40)))
    stream = b"".join(parts)

    def run(sizes):
        d = FrameDecoder()
        out, i, k = [], 0, 0
        while i < len(stream):
            n = sizes[k % len(sizes)] if sizes else len(stream)
            out += [f.raw for f in d.feed(stream[i:i + n])]
            i += n
            k += 1
        return out, d.frames_implausible

    assert run(cuts) == run([]) == run([1])


def _frame_by_init(raw: bytes) -> "BeaconFrame":
    """The frame as BeaconFrame's constructor builds it from the wire fields
    (the decoder fills the slots in place: the two must agree)."""
    from common.codec.beacon import _V1_BODY, _V2_BODY, BeaconFrame, _quat_w
    nan = math.nan
    if raw[1] == 0x55:
        (fid, ts, lat7, lon7, alt_cm, vn, ve, vd, qx, qy, qz, fix, fresh) = _V1_BODY.unpack_from(raw, 2)
        sat = alt_cm in (32767, -32768)
        q = (qx / 32767.0, qy / 32767.0, qz / 32767.0)
        return BeaconFrame(1, -1, fid, ts, -1, lat7 * 1e-7, lon7 * 1e-7, nan if sat else alt_cm * 0.01,
                           nan, sat, (vn * 0.01, ve * 0.01, vd * 0.01), (_quat_w(*q), *q), fix >> 4,
                           True, fresh == 1, (fix & 0x0F) * 0.5, nan, nan, nan, -1, bytes(raw[:34]))
    (_ln, _ver, bid, fid, ts, itow, lat7, lon7, hae_mm, msl_mm, vn, ve, vd, hacc, vacc, sacc,
     qx, qy, qz, fix_type, flags, hdop10, nsv) = _V2_BODY.unpack_from(raw, 2)
    q = (qx / 32767.0, qy / 32767.0, qz / 32767.0)
    return BeaconFrame(2, bid, fid, ts, itow, lat7 * 1e-7, lon7 * 1e-7, msl_mm * 0.001, hae_mm * 0.001,
                       False, (vn * 0.01, ve * 0.01, vd * 0.01), (_quat_w(*q), *q), fix_type,
                       bool(flags & 1), bool(flags & 2), hdop10 * 0.1, hacc * 0.001, vacc * 0.001,
                       sacc * 0.001, nsv, bytes(raw))


@settings(max_examples=150, deadline=None)
@given(v2=st.booleans(), lat=st.floats(-89.0, 89.0), lon=st.floats(-179.0, 179.0),
       alt=st.floats(-400.0, 400.0), vel=st.tuples(*[st.floats(-300.0, 300.0)] * 3),
       quat=st.tuples(*[st.floats(-1.0, 1.0)] * 3), fix_type=st.integers(0, 5),
       fresh=st.booleans(), ok=st.booleans())
def test_decoded_frames_fill_every_slot_as_the_constructor_would(v2, lat, lon, alt, vel, quat,
                                                                 fix_type, fresh, ok):
    if v2:
        raw = encode_v2(beacon_id=7, frame_id=3, timestamp_ms=1000, itow_ms=5000, lat_deg=lat,
                        lon_deg=lon, alt_hae_m=alt + 48.0, alt_msl_m=alt, vel_ned_mps=vel,
                        quat_xyz=quat, fix_type=fix_type, gnss_fix_ok=ok, gps_fresh=fresh)
    else:
        raw = encode_v1(frame_id=3, timestamp_ms=1000, lat_deg=lat, lon_deg=lon, alt_msl_m=alt * 100.0,
                        vel_ned_mps=vel, quat_xyz=quat, fix_type=fix_type, gps_fresh=fresh)
    (f,) = FrameDecoder().feed(raw)
    ref = _frame_by_init(raw)
    for name in type(f).__slots__:
        a, b = getattr(f, name), getattr(ref, name)
        assert a == b or (a != a and b != b), (name, a, b)      # NaN where the reference has NaN
        assert type(a) is type(b), name
