"""The MAVLink source (pure parts): streams made by pymavlink itself ->
MavlinkIngestCore -> bus messages; the time mapping; sequence loss across
the 8-bit wrap; bad input counted; target selection with two vehicles."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as m2

from common import messages as M
from common.codec.mavlink_source import (UNIX_TIME_MIN_US, BootClock, MavlinkIngestCore,
                                         MavlinkWriter)
from common.estimation.fixes import FixConverter
from common.estimation.target import TargetSelector
from common.geodesy import Site

T0 = 1_790_000_000_000_000_000   # our clock (Unix ns) at the autopilot's boot + 0


def gpi(w: MavlinkWriter, boot_ms: int, lat=52.1234567, lon=5.7654321, alt_msl=123.456,
        vn=1.0, ve=2.0, vd=-0.5) -> bytes:
    return w.msg("global_position_int", boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt_msl * 1e3),
                 50_000, round(vn * 100), round(ve * 100), round(vd * 100), 9000)


def gps_raw(w: MavlinkWriter, time_usec: int, fix_type=3, lat=52.1234567, lon=5.7654321, eph=85,
            h_acc_mm=1800, v_acc_mm=3100, vel_acc_mm=250, hae_mm=170_000) -> bytes:
    base = (time_usec, fix_type, round(lat * 1e7), round(lon * 1e7), 123_456, eph, 140, 1500, 9000, 14)
    if w.mavlink1:                      # MAVLink 1: no extension fields on the wire
        return w.msg("gps_raw_int", *base)
    return w.msg("gps_raw_int", *base, hae_mm, h_acc_mm, v_acc_mm, vel_acc_mm, 0, 0)


def test_global_position_int_with_gps_raw_accuracy():
    w = MavlinkWriter(7, 1)
    core = MavlinkIngestCore()
    out = core.feed(T0 + 1_000_000_000, gps_raw(w, 999_000))
    assert out.fixes == [] and len(out.raw) == 1 and out.raw[0].source == "mavlink"
    frame = gpi(w, 1000)
    out = core.feed(T0 + 1_010_000_000, frame)
    (f,) = out.fixes
    assert f.source == "mavlink" and f.target_id == "7" and f.time_source == "boot"
    assert f.lat_deg == pytest.approx(52.1234567, abs=1e-9) and f.lon_deg == pytest.approx(5.7654321, abs=1e-9)
    assert f.alt_msl_m == pytest.approx(123.456) and math.isnan(f.alt_hae_m)
    assert f.vel_enu_mps == pytest.approx((2.0, 1.0, 0.5))           # NED (1, 2, -0.5) -> ENU
    # accuracy from GPS_RAW_INT: h_acc/v_acc/vel_acc in mm, eph is HDOP x 100 (not metres)
    assert f.h_acc_m == pytest.approx(1.8) and f.v_acc_m == pytest.approx(3.1)
    assert f.s_acc_mps == pytest.approx(0.25) and f.hdop == pytest.approx(0.85)
    assert f.fix_type == 3 and f.fix_valid and f.num_sv == 14
    assert f.t_rx_ns == T0 + 1_010_000_000 and f.timestamp_ms == 1000
    # radio/raw carries the exact frame
    assert out.raw[0].frame == frame and out.raw[0].frame_version == 2
    assert M.BeaconFix.decode(f.encode()).encode() == f.encode()


def test_no_3d_fix_marks_position_invalid_and_mavlink1_accuracy_unknown():
    w1 = MavlinkWriter(3, 1, mavlink1=True)
    core = MavlinkIngestCore()
    core.feed(T0, gps_raw(w1, 5_000, fix_type=2))
    (f,) = core.feed(T0 + 10**7, gpi(w1, 6)).fixes
    assert not f.fix_valid and f.fix_type == 2
    # MAVLink 1 carries no extension fields: accuracies unknown (NaN), never 0 m
    assert math.isnan(f.h_acc_m) and math.isnan(f.v_acc_m) and f.hdop == pytest.approx(0.85)
    assert core.vehicles[3].comps[1].received == 2


def test_boot_time_mapping_learns_offset_and_resets_on_reboot():
    rng = random.Random(3)
    clock = BootClock()
    lat_min = 0.020
    errs = []
    for k in range(300):
        boot_ns = 5_000_000_000 + k * 200_000_000
        t_true = T0 + boot_ns
        t_rx = t_true + int((lat_min + rng.random() * 0.030) * 1e9)   # 20..50 ms link latency
        t_map = clock.map(boot_ns, t_rx)
        errs.append((t_map - t_true) * 1e-9)
    # after a few samples the mapping is boot time + the fastest delivery seen
    assert all(lat_min - 1e-6 <= e <= 0.050 for e in errs)
    assert max(errs[50:]) - lat_min < 0.002
    # configured minimum latency removes the rest
    c2 = BootClock(min_latency_s=lat_min)
    for k in range(100):
        boot_ns = k * 100_000_000
        t_map = c2.map(boot_ns, T0 + boot_ns + int((lat_min + (0.0 if k == 7 else 0.01)) * 1e9))
    assert abs((t_map - (T0 + boot_ns)) * 1e-9) < 1e-6
    # reboot: boot time starts again from 0, our clock goes on
    t_reboot = T0 + 40 * 10**9
    m = c2.map(1_000_000, t_reboot + 1_000_000 + int(lat_min * 1e9))
    assert c2.resets == 1 and abs(m - (t_reboot + 1_000_000)) < 1000


def test_gps_raw_int_time_usec_unix_vs_boot_by_magnitude():
    w = MavlinkWriter(1, 1)
    core = MavlinkIngestCore(fix_message="gps_raw_int")
    t_unix_us = 1_765_000_000_123_456        # a UNIX time in us (2025)
    assert t_unix_us >= UNIX_TIME_MIN_US
    (f,) = core.feed(t_unix_us * 1000 + 80_000_000, gps_raw(w, t_unix_us)).fixes
    assert f.time_source == "gps" and f.t_sample_ns == t_unix_us * 1000
    assert f.alt_hae_m == pytest.approx(170.0) and f.vel_enu_mps[2] == 0.0
    # a small time_usec is time since boot: mapped by the boot offset like time_boot_ms
    (g,) = core.feed(T0 + 12_345_678_000 + 30_000_000, gps_raw(w, 12_345_678)).fixes
    assert g.time_source == "boot" and g.t_sample_ns == T0 + 12_345_678_000 + 30_000_000
    (h,) = core.feed(T0 + 12_545_678_000 + 50_000_000, gps_raw(w, 12_545_678)).fixes
    assert h.t_sample_ns == T0 + 12_545_678_000 + 30_000_000   # the minimum delivery is kept
    # GLOBAL_POSITION_INT is not a fix in this mode
    assert core.feed(T0, gpi(w, 1)).fixes == []


def test_loss_counted_across_the_8bit_wrap_per_system_and_component():
    w = MavlinkWriter(1, 1)
    wc = MavlinkWriter(1, 154)                # a gimbal component of the same system
    core = MavlinkIngestCore()
    dropped = set(range(250, 262))            # seq 250..255, 0..5 of the first wrap
    for k in range(300):
        b = w.msg("heartbeat", m2.MAV_TYPE_FIXED_WING, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
        if k not in dropped:
            core.feed(T0 + k, b)
        core.feed(T0 + k, wc.msg("heartbeat", m2.MAV_TYPE_GIMBAL, m2.MAV_AUTOPILOT_INVALID, 0, 0, 4))
    v = core.vehicles[1]
    assert v.comps[1].lost == len(dropped) and v.comps[154].lost == 0
    assert v.comps[1].received == 300 - len(dropped) and core.lost_total == len(dropped)
    # a duplicate (the same sequence number again) is not 255 losses
    again = w.msg("heartbeat", m2.MAV_TYPE_FIXED_WING, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    core.feed(T0, again)
    core.feed(T0, again)
    assert v.comps[1].lost == len(dropped) and core.seq_behind == 1
    # the type is the autopilot's, not the gimbal's
    (ti,) = core.targets(T0 + 10**9, 1.0)
    assert ti.kind == "fixed_wing" and ti.lost == len(dropped) and ti.messages == 2 * 300 - len(dropped) + 2
    st = core.link_stats(T0 + 10**9)
    assert st.lost_frames == len(dropped) and st.source == "mavlink"


def test_bad_input_dropped_and_counted():
    w = MavlinkWriter(1, 1)
    core = MavlinkIngestCore()
    good = [gpi(w, 100 * k) for k in range(1, 6)]
    bad = bytearray(good[2])
    bad[14] ^= 0x10                            # a payload bit: CRC fails
    unknown = MavlinkWriter(1, 1)
    u = bytearray(unknown.msg("heartbeat", 1, 3, 0, 0, 4))
    u[7:10] = (0x4242).to_bytes(3, "little")   # a message id no dialect of ours knows
    zero = gpi(w, 600, lat=0.0, lon=0.0)
    out_of_range = w.msg("global_position_int", 700, 95 * 10**7, 0, 0, 0, 0, 0, 0, 0)
    stream = (b"\x00junk\xfd\x03" + good[0] + good[1] + bytes(bad) + good[3] + bytes(u) + zero
              + out_of_range + good[4])
    fixes = []
    for i in range(0, len(stream), 7):        # arbitrary chunking
        fixes += core.feed(T0 + i, stream[i:i + 7]).fixes
    assert [f.timestamp_ms for f in fixes] == [100, 200, 400, 500]
    assert core.crc_errors == 1 and core.unknown_messages == 1 and core.refused == 2
    assert core.bytes_discarded > 0
    st = core.link_stats(T0)
    assert st.crc_errors == 1 and st.unknown_messages == 1 and st.refused == 2


def test_attitude_quaternion_and_euler():
    w = MavlinkWriter(1, 1)
    core = MavlinkIngestCore()
    (a,) = core.feed(T0, w.msg("attitude_quaternion", 10, -0.7071068, 0.0, 0.0, -0.7071068,
                               0.0, 0.0, 0.0)).attitudes
    assert a.quat_wxyz == pytest.approx([0.7071068, 0.0, 0.0, 0.7071068], abs=1e-6)   # w >= 0
    assert a.source == "mavlink" and a.target_id == "1"
    # a system that sends quaternions: its ATTITUDE is not used
    assert core.feed(T0 + 10**8, w.msg("attitude", 20, 0.0, 0.0, 1.0, 0, 0, 0)).attitudes == []
    w2 = MavlinkWriter(2, 1)
    (b,) = core.feed(T0, w2.msg("attitude", 20, 0.0, 0.0, math.pi / 2, 0, 0, 0)).attitudes
    assert b.quat_wxyz == pytest.approx([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], abs=1e-6)


def test_two_vehicles_selection_by_system_id():
    core = MavlinkIngestCore()
    wa, wb = MavlinkWriter(1, 1), MavlinkWriter(2, 1)
    fixes = []
    for k in range(1, 11):
        fixes += core.feed(T0 + k * 10**8, gpi(wa, k * 100, lat=52.0)).fixes
        fixes += core.feed(T0 + k * 10**8, gpi(wb, k * 100 + 5_000_000, lat=52.01)).fixes
    assert {f.target_id for f in fixes} == {"1", "2"}
    sel = TargetSelector("mavlink", "2")
    chosen = [f for f in fixes if sel.matches(f.source, f.target_id, f.target_name, f.beacon_id)]
    assert len(chosen) == 10 and all(f.lat_deg == 52.01 for f in chosen)
    # an empty id takes the first vehicle heard and keeps it
    first = TargetSelector("mavlink", "")
    got = [f.target_id for f in fixes if first.matches(f.source, f.target_id)]
    assert set(got) == {"1"} and first.label == "mavlink:1"
    # another source never matches; the beacon's selection is as before
    mrs = TargetSelector("mrs", "", beacon_id=3)
    assert not any(mrs.matches(f.source, f.target_id) for f in fixes)
    assert mrs.matches("mrs", "3", beacon_id=3) and not mrs.matches("mrs", "4", beacon_id=4)
    assert mrs.matches("mrs", "")              # v1 frames carry no id
    with pytest.raises(ValueError, match="target_source"):
        TargetSelector("acars", "")


def test_boot_stamped_fix_is_fused_at_its_stamp():
    site = Site(52.0, 5.0, 10.0)
    conv = FixConverter(site, v1_latency_s=0.5)
    w = MavlinkWriter(1, 1)
    core = MavlinkIngestCore()
    core.feed(T0 + 1_000_000_000 + 20_000_000, gpi(w, 1000, lat=52.001, lon=5.0))
    (f,) = core.feed(T0 + 1_100_000_000 + 40_000_000, gpi(w, 1100, lat=52.001, lon=5.0)).fixes
    fi = conv.convert(f, None)
    assert fi.t_sample_s == pytest.approx((T0 + 1_100_000_000 + 20_000_000) * 1e-9)
    assert fi.gps_time_known
    assert fi.pos_enu_m[1] == pytest.approx(111.25, abs=0.5)


def test_old_payload_without_source_fields_decodes_as_beacon():
    f = M.BeaconFix(lat_deg=1.0, lon_deg=2.0, beacon_id=4)
    d = f.to_dict()
    for k in ("source", "target_id", "target_name"):
        del d[k]
    g = M.BeaconFix.from_dict(d)
    assert g.source == "mrs" and g.target_id == "" and g.lat_deg == 1.0
    d2 = f.to_dict()
    del d2["lat_deg"]                          # a field of the version itself is still required
    with pytest.raises(M.DecodeError, match="lat_deg"):
        M.BeaconFix.from_dict(d2)


def test_ingest_config_refuses_bad_values():
    from common.config import ConfigError, build
    from services.ingest.service import IngestConfig
    with pytest.raises(ValueError, match="source='acars'"):
        IngestConfig(source="acars")
    with pytest.raises(ValueError, match="port='udpin:nohost'"):
        IngestConfig(source="mavlink", port="udpin:nohost")
    with pytest.raises(ConfigError, match="fix_message='attitude'"):
        build(IngestConfig, {"source": "mavlink", "mavlink": {"fix_message": "attitude"}}, "ingest")
    c = build(IngestConfig, {"source": "mavlink", "port": "udpin:127.0.0.1:14550",
                             "mavlink": {"fix_message": "gps_raw_int"}}, "ingest")
    assert c.mavlink.fix_message == "gps_raw_int"
