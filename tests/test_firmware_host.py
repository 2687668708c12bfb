"""Host tests of the firmware core (firmware/lib) against the Python side.

The core is built for the host by `make -C firmware` (a session fixture):
build/libtrackerfw.so, loaded with ctypes (API: firmware/capi/trackerfw.h),
the C++ unit tests (build/test_runner) and the two sketches linked against
the stub Arduino / SimpleFOC / sensor libraries (build/sketch_*).

Cross-language vectors:
- beacon frames: C++ encoder bytes == common.codec.beacon bytes, both decode;
- gimbal commands: gimbal_link.format_command lines parse in the C++ parser
  to the same double; on any bytes the C++ and Python parsers agree;
- gimbal feedback: C++ frames (v1, v2) parse with gimbal_link.FeedbackParser,
  also amid the firmware's text lines; v2 bytes are identical;
- fault machine: C++ == common.models.fault_machine, tick by tick, states
  and printed lines, in both of our modes (isolated, board_halt);
- airborne EKF: fed common.models.imu traces (accelerometer, attitude,
  barometer from the simulator's truth), it converges and rejects spikes;
- WGS-84: C++ conversions == pymap3d / common.geodesy.
Pure-Python properties of common/codec/gimbal_link.py are here too.
"""

from __future__ import annotations

import ctypes as C
import math
import os
import shutil
import struct
import subprocess
from binascii import crc_hqx
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.codec import beacon, gimbal_link as gl
from common.models import rng_stream
from common.models.fault_machine import FaultMachine, FaultState

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware"
BUILD = FW / "build"

HYP = settings(derandomize=True, deadline=None, max_examples=150,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


# -- ctypes mirror of capi/trackerfw.h ---------------------------------------

class BeaconV1(C.Structure):
    _fields_ = [("frame_id", C.c_uint16), ("timestamp_ms", C.c_uint32), ("lat_deg7", C.c_int32),
                ("lon_deg7", C.c_int32), ("alt_cm", C.c_int16), ("vel_n_cms", C.c_int16),
                ("vel_e_cms", C.c_int16), ("vel_d_cms", C.c_int16), ("quat_x", C.c_int16),
                ("quat_y", C.c_int16), ("quat_z", C.c_int16), ("gps_fix", C.c_uint8),
                ("gps_fresh", C.c_uint8)]


class BeaconV2(C.Structure):
    _fields_ = [("beacon_id", C.c_uint16), ("frame_id", C.c_uint16), ("timestamp_ms", C.c_uint32),
                ("itow_ms", C.c_uint32), ("lat_deg7", C.c_int32), ("lon_deg7", C.c_int32),
                ("height_hae_mm", C.c_int32), ("height_msl_mm", C.c_int32),
                ("vel_n_cms", C.c_int16), ("vel_e_cms", C.c_int16), ("vel_d_cms", C.c_int16),
                ("h_acc_mm", C.c_uint16), ("v_acc_mm", C.c_uint16), ("s_acc_mms", C.c_uint16),
                ("quat_x", C.c_int16), ("quat_y", C.c_int16), ("quat_z", C.c_int16),
                ("fix_type", C.c_uint8), ("flags", C.c_uint8), ("hdop_x10", C.c_uint8),
                ("num_sv", C.c_uint8)]


class NavPvt(C.Structure):
    _fields_ = [("itow_ms", C.c_uint32), ("lat_deg7", C.c_int32), ("lon_deg7", C.c_int32),
                ("height_hae_mm", C.c_int32), ("height_msl_mm", C.c_int32),
                ("vel_n_mms", C.c_int32), ("vel_e_mms", C.c_int32), ("vel_d_mms", C.c_int32),
                ("h_acc_mm", C.c_uint32), ("v_acc_mm", C.c_uint32), ("s_acc_mms", C.c_uint32),
                ("fix_type", C.c_uint8), ("gnss_fix_ok", C.c_uint8), ("num_sv", C.c_uint8),
                ("hdop_x100", C.c_uint16)]


class Command(C.Structure):
    _fields_ = [("axis", C.c_int32), ("angle_rad", C.c_double)]


class CmdStats(C.Structure):
    _fields_ = [(n, C.c_uint32) for n in ("lines_ok", "rejected_garbage", "rejected_overlong",
                                          "rejected_number", "empty_lines")]


class FeedbackV2(C.Structure):
    _fields_ = ([("seq", C.c_uint16), ("timestamp_us", C.c_uint32)]
                + [(n, C.c_float) for n in ("el_rad", "az_rad", "el_vel_rad_s", "az_vel_rad_s",
                                            "vq_el_v", "vq_az_v", "el_target_rad", "az_target_rad")]
                + [(n, C.c_uint8) for n in ("el_state", "az_state", "el_halt_reason",
                                            "az_halt_reason", "el_runaways", "az_runaways")]
                + [(n, C.c_uint16) for n in ("el_spikes", "az_spikes", "cmd_ok", "cmd_rejected")]
                + [("flags", C.c_uint8)])


class FaultAxis(C.Structure):
    _fields_ = [("state", C.c_uint8), ("halt_reason", C.c_uint8), ("runaways", C.c_uint8),
                ("watchdog_armed", C.c_uint8), ("spikes", C.c_uint16), ("since_us", C.c_uint32),
                ("until_us", C.c_uint32)]


EKF_CONFIG_FIELDS = ("q_accel_m2_s3", "q_bias_m2_s5", "r_pos_m2", "r_vel_m2_s2", "r_baro_m2",
                     "vertical_factor", "spike_gate_m", "mahalanobis_gate", "baro_gate_sigma",
                     "init_bias_var_m2_s4", "gravity_mps2", "baro_ref_tau_s", "max_dt_s")


class EkfConfig(C.Structure):
    _fields_ = [(n, C.c_double) for n in EKF_CONFIG_FIELDS] + [("reinit_after_rejects", C.c_uint32)]


class EkfStats(C.Structure):
    _fields_ = ([(n, C.c_uint32) for n in ("predicts", "predicts_refused", "gps_accepted",
                                           "gps_rejected_spike", "gps_rejected_mahalanobis",
                                           "gps_reinit", "baro_accepted", "baro_rejected")]
                + [(n, C.c_double) for n in ("last_mahalanobis2", "last_innovation_m",
                                             "baro_reference_m")])


class GimbalTickOut(C.Structure):
    _fields_ = [("driven", C.c_uint8 * 2), ("events", C.c_uint8 * 2), ("vq_v", C.c_float * 2),
                ("target_rad", C.c_float * 2), ("feedback_sent", C.c_uint8)]


STRUCTS = {"tfw_beacon_v1": BeaconV1, "tfw_beacon_v2": BeaconV2, "tfw_nav_pvt": NavPvt,
           "tfw_command": Command, "tfw_cmd_stats": CmdStats, "tfw_feedback_v2": FeedbackV2,
           "tfw_fault_axis": FaultAxis, "tfw_ekf_config": EkfConfig, "tfw_ekf_stats_t": EkfStats,
           "tfw_gimbal_tick_out": GimbalTickOut}

# GpsResult / BaroResult codes (firmware/lib/ekf9.h)
GPS_INITIALISED, GPS_ACCEPTED, GPS_SPIKE, GPS_MAHALANOBIS, GPS_REINIT, GPS_INVALID = range(6)

P = C.POINTER
u8p, f32p, f64p, u32p = P(C.c_uint8), P(C.c_float), P(C.c_double), P(C.c_uint32)
vp, sz = C.c_void_p, C.c_size_t

SIGNATURES = {
    "tfw_version": (C.c_char_p, []),
    "tfw_struct_size": (sz, [C.c_char_p]),
    "tfw_crc16": (C.c_uint16, [C.c_char_p, sz]),
    "tfw_crc16_self_test": (C.c_int, []),
    "tfw_beacon_encode_v1": (sz, [P(BeaconV1), u8p, sz]),
    "tfw_beacon_encode_v2": (sz, [P(BeaconV2), u8p, sz]),
    "tfw_beacon_make_frame": (sz, [C.c_int, C.c_uint16, C.c_uint16, C.c_uint32, P(NavPvt), f32p,
                                   C.c_int, u8p, sz]),
    "tfw_parse_command_line": (C.c_int, [C.c_char_p, sz, P(Command)]),
    "tfw_cmd_parser_new": (vp, []),
    "tfw_cmd_parser_free": (None, [vp]),
    "tfw_cmd_parser_feed": (sz, [vp, C.c_char_p, sz, P(Command), sz]),
    "tfw_cmd_parser_stats": (None, [vp, P(CmdStats)]),
    "tfw_cmd_parser_state": (C.c_int, [vp]),
    "tfw_feedback_encode_v1": (sz, [C.c_uint32, C.c_float, C.c_float, C.c_float, C.c_float, u8p,
                                    sz]),
    "tfw_feedback_encode_v2": (sz, [P(FeedbackV2), u8p, sz]),
    "tfw_fault_new": (vp, [C.c_int]),
    "tfw_fault_free": (None, [vp]),
    "tfw_fault_step": (None, [vp, C.c_uint32, C.c_float, C.c_float, C.c_float, C.c_float,
                              C.c_float, C.c_float, u8p, u8p]),
    "tfw_fault_axis_status": (None, [vp, C.c_int, P(FaultAxis)]),
    "tfw_fault_take_lines": (sz, [vp, C.c_char_p, sz]),
    "tfw_fault_run": (sz, [C.c_int, sz, u32p, f32p, f32p, f32p, f32p, f32p, f32p, u8p, u8p,
                           C.c_char_p, sz]),
    "tfw_ekf_default_config": (None, [P(EkfConfig)]),
    "tfw_ekf_new": (vp, [P(EkfConfig)]),
    "tfw_ekf_free": (None, [vp]),
    "tfw_ekf_predict": (C.c_int, [vp, f64p, f64p, C.c_double]),
    "tfw_ekf_gps": (C.c_int, [vp, f64p, f64p, C.c_double, C.c_double]),
    "tfw_ekf_baro": (C.c_int, [vp, C.c_double]),
    "tfw_ekf_state": (None, [vp, f64p, f64p]),
    "tfw_ekf_stats": (None, [vp, P(EkfStats)]),
    "tfw_geodetic_to_ecef": (None, [C.c_double, C.c_double, C.c_double, f64p]),
    "tfw_ecef_to_geodetic": (None, [f64p, f64p]),
    "tfw_geodetic_to_ned": (None, [C.c_double] * 6 + [f64p]),
    "tfw_ned_to_geodetic": (None, [C.c_double] * 3 + [f64p, f64p]),
    "tfw_notch_run": (None, [C.c_double, C.c_double, C.c_double, f64p, f64p, sz]),
    "tfw_notch_magnitude": (C.c_double, [C.c_double] * 4),
    "tfw_slew_run": (None, [C.c_float, C.c_float, C.c_float, f32p, f32p, sz]),
    "tfw_gimbal_new": (vp, [C.c_int, C.c_int]),
    "tfw_gimbal_free": (None, [vp]),
    "tfw_gimbal_rx": (None, [vp, C.c_char_p, sz]),
    "tfw_gimbal_tick": (None, [vp, C.c_uint32, C.c_float, C.c_float, C.c_float, C.c_float,
                               P(GimbalTickOut)]),
    "tfw_gimbal_take_tx": (sz, [vp, u8p, sz]),
    "tfw_gimbal_cmd_stats": (None, [vp, P(CmdStats)]),
    "tfw_beacon_new": (vp, [C.c_int, C.c_uint16, C.c_uint16]),
    "tfw_beacon_free": (None, [vp]),
    "tfw_beacon_gps": (C.c_int, [vp, P(NavPvt)]),
    "tfw_beacon_baro": (C.c_int, [vp, C.c_double]),
    "tfw_beacon_imu": (sz, [vp, C.c_uint32, f32p, f32p, C.c_float, u8p, sz]),
    "tfw_beacon_ekf_state": (None, [vp, f64p]),
}


@pytest.fixture(scope="session")
def fw():
    """Build firmware/ for the host (make -j2) and load libtrackerfw.so."""
    for tool in ("g++", "make"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found: the firmware host tests need g++ and make "
                        f"(Debian: apt-get install g++ make)")
    r = subprocess.run(["make", "-C", str(FW), "-j2"], capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        pytest.fail(f"firmware host build failed (make -C firmware):\n{r.stdout[-3000:]}\n"
                    f"{r.stderr[-6000:]}")
    lib = C.CDLL(str(BUILD / "libtrackerfw.so"))
    for name, (res, args) in SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    return lib


def out_buf(n: int = 128):
    return (C.c_uint8 * n)()


def arr(ctype, values):
    return (ctype * len(values))(*values)


def f64(values):
    return arr(C.c_double, list(values))


# -- build, C++ unit tests, struct layouts ----------------------------------

def test_cpp_unit_tests_pass(fw):
    r = subprocess.run([str(BUILD / "test_runner")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert last.endswith(" passed, 0 failed"), r.stdout
    assert int(last.split()[0]) > 100


def test_struct_mirrors_and_wire_sizes(fw):
    for name, cls in STRUCTS.items():
        assert fw.tfw_struct_size(name.encode()) == C.sizeof(cls), name
    sizes = {b"V1Frame": beacon.V1_FRAME_LEN, b"V2Frame": beacon.V2_FRAME_LEN,
             b"FeedbackV1": gl.FEEDBACK_V1_LEN, b"FeedbackV2": gl.FEEDBACK_V2_LEN}
    for name, n in sizes.items():
        assert fw.tfw_struct_size(name) == n, name
    assert fw.tfw_version().startswith(b"trackerfw")


@HYP
@given(st.binary(max_size=300))
def test_crc16_matches_binascii(fw, data):
    assert fw.tfw_crc16_self_test() == 1
    assert fw.tfw_crc16(data, len(data)) == crc_hqx(data, 0xFFFF)


# -- beacon frames -----------------------------------------------------------

i16 = st.integers(-32768, 32767)
q16 = st.integers(-32767, 32767)
u16 = st.integers(0, 65535)
u32 = st.integers(0, 2**32 - 1)

v1_fields = st.fixed_dictionaries({
    "frame_id": u16, "timestamp_ms": u32, "lat_deg7": st.integers(-900000000, 900000000),
    "lon_deg7": st.integers(-1800000000, 1800000000), "alt_cm": st.integers(-32767, 32767),
    "vel_n_cms": i16, "vel_e_cms": i16, "vel_d_cms": i16, "quat_x": q16, "quat_y": q16,
    "quat_z": q16, "fix_type": st.integers(0, 5), "hdop_x2": st.integers(0, 15),
    "gps_fresh": st.booleans()})


@HYP
@given(v1_fields)
def test_beacon_v1_bytes_identical(fw, f):
    c = BeaconV1(f["frame_id"], f["timestamp_ms"], f["lat_deg7"], f["lon_deg7"], f["alt_cm"],
                 f["vel_n_cms"], f["vel_e_cms"], f["vel_d_cms"], f["quat_x"], f["quat_y"],
                 f["quat_z"], (f["fix_type"] << 4) | f["hdop_x2"], int(f["gps_fresh"]))
    out = out_buf()
    n = fw.tfw_beacon_encode_v1(C.byref(c), out, len(out))
    cpp = bytes(out[:n])
    py = beacon.encode_v1(
        frame_id=f["frame_id"], timestamp_ms=f["timestamp_ms"], lat_deg=f["lat_deg7"] / 1e7,
        lon_deg=f["lon_deg7"] / 1e7, alt_msl_m=f["alt_cm"] / 100,
        vel_ned_mps=(f["vel_n_cms"] / 100, f["vel_e_cms"] / 100, f["vel_d_cms"] / 100),
        quat_xyz=(f["quat_x"] / 32767, f["quat_y"] / 32767, f["quat_z"] / 32767),
        fix_type=f["fix_type"], hdop=f["hdop_x2"] / 2, gps_fresh=f["gps_fresh"])
    assert cpp == py
    (fr,) = beacon.FrameDecoder().feed(cpp)
    assert (fr.version, fr.frame_id, fr.timestamp_ms, fr.fix_type) == \
        (1, f["frame_id"], f["timestamp_ms"], f["fix_type"])
    assert round(fr.lat_deg * 1e7) == f["lat_deg7"] and fr.gps_fresh == f["gps_fresh"]


v2_fields = st.fixed_dictionaries({
    "beacon_id": u16, "frame_id": u16, "timestamp_ms": u32, "itow_ms": st.integers(0, 604799999),
    "lat_deg7": st.integers(-900000000, 900000000), "lon_deg7": st.integers(-1800000000, 1800000000),
    "height_hae_mm": st.integers(-500000, 9000000), "height_msl_mm": st.integers(-500000, 9000000),
    "vel_n_cms": i16, "vel_e_cms": i16, "vel_d_cms": i16, "h_acc_mm": u16, "v_acc_mm": u16,
    "s_acc_mms": u16, "quat_x": q16, "quat_y": q16, "quat_z": q16, "fix_type": st.integers(0, 5),
    "flags": st.integers(0, 3), "hdop_x10": st.integers(0, 255), "num_sv": st.integers(0, 255)})


@HYP
@given(v2_fields)
def test_beacon_v2_bytes_identical(fw, f):
    c = BeaconV2(**f)
    out = out_buf()
    n = fw.tfw_beacon_encode_v2(C.byref(c), out, len(out))
    cpp = bytes(out[:n])
    py = beacon.encode_v2(
        beacon_id=f["beacon_id"], frame_id=f["frame_id"], timestamp_ms=f["timestamp_ms"],
        itow_ms=f["itow_ms"], lat_deg=f["lat_deg7"] / 1e7, lon_deg=f["lon_deg7"] / 1e7,
        alt_hae_m=f["height_hae_mm"] / 1000, alt_msl_m=f["height_msl_mm"] / 1000,
        vel_ned_mps=(f["vel_n_cms"] / 100, f["vel_e_cms"] / 100, f["vel_d_cms"] / 100),
        h_acc_m=f["h_acc_mm"] / 1000, v_acc_m=f["v_acc_mm"] / 1000, s_acc_mps=f["s_acc_mms"] / 1000,
        quat_xyz=(f["quat_x"] / 32767, f["quat_y"] / 32767, f["quat_z"] / 32767),
        fix_type=f["fix_type"], gnss_fix_ok=bool(f["flags"] & 1), gps_fresh=bool(f["flags"] & 2),
        hdop=f["hdop_x10"] / 10, num_sv=f["num_sv"])
    assert cpp == py
    (fr,) = beacon.FrameDecoder().feed(cpp)
    assert (fr.beacon_id, fr.itow_ms, fr.num_sv) == (f["beacon_id"], f["itow_ms"], f["num_sv"])


def _pvt(**kw) -> NavPvt:
    base = dict(itow_ms=345600000, lat_deg7=473977420, lon_deg7=85455940, height_hae_mm=500000,
                height_msl_mm=452000, vel_n_mms=0, vel_e_mms=0, vel_d_mms=0, h_acc_mm=1500,
                v_acc_mm=2500, s_acc_mms=100, fix_type=3, gnss_fix_ok=1, num_sv=14, hdop_x100=0)
    base.update(kw)
    return NavPvt(**base)


@HYP
@given(st.integers(-2000000, 2000000), st.integers(-60000, 60000), st.integers(0, 100000),
       st.lists(st.floats(-1, 1), min_size=4, max_size=4), st.sampled_from([1, 2]))
def test_beacon_quantisation_decodes_within_one_lsb(fw, msl_mm, vel_mms, hacc_mm, q, version):
    """The firmware's NAV-PVT -> frame path, checked through the Python decoder."""
    qn = np.array(q, dtype=np.float32)
    if np.linalg.norm(qn) < 1e-3:
        qn = np.array([1, 0, 0, 0], np.float32)
    pvt = _pvt(height_msl_mm=msl_mm, height_hae_mm=msl_mm + 47000, vel_n_mms=vel_mms,
               vel_e_mms=-vel_mms, vel_d_mms=vel_mms // 3, h_acc_mm=hacc_mm)
    out = out_buf()
    n = fw.tfw_beacon_make_frame(version, 7, 42, 123456, C.byref(pvt), arr(C.c_float, qn), 1,
                                 out, len(out))
    (fr,) = beacon.FrameDecoder().feed(bytes(out[:n]))
    assert fr.version == version and fr.frame_id == 42 and fr.gps_fresh
    vel = np.clip(np.array([vel_mms, -vel_mms, vel_mms // 3]) / 1000, -327.68, 327.67)
    assert np.allclose(fr.vel_ned_mps, vel, atol=0.0051)
    qd = qn.astype(float) / np.linalg.norm(qn)
    qd = qd if qd[0] >= 0 else -qd
    assert np.allclose(fr.quat_wxyz[1:], qd[1:], atol=1.0 / 32767 + 1e-6)
    if version == 1:
        if abs(msl_mm) < 327660:
            assert abs(fr.alt_msl_m - msl_mm / 1000) <= 0.0051 and not fr.alt_saturated
        elif abs(msl_mm) > 327680:
            assert fr.alt_saturated and math.isnan(fr.alt_msl_m)
        assert fr.hdop == min(15, round(hacc_mm / 1500 + 1e-9)) / 2 or \
            abs(fr.hdop - min(7.5, hacc_mm / 3000)) <= 0.25
    else:
        assert round(fr.alt_msl_m * 1000) == msl_mm
        assert round(fr.alt_hae_m * 1000) == msl_mm + 47000
        assert round(fr.h_acc_m * 1000) == min(hacc_mm, 65535) and fr.beacon_id == 7
        assert abs(fr.hdop - min(25.5, hacc_mm / 3000)) <= 0.051


def test_beacon_core_frame_patterns(fw):
    """The airborne core: one frame per IMU sample, fresh once per fix (v2);
    the 100 ms pattern (v1)."""
    q = arr(C.c_float, [1, 0, 0, 0])
    f = arr(C.c_float, [0, 0, -9.80665])
    out = out_buf()
    for version, interval, expect_frames, expect_fresh in ((2, 0, 112 * 2, 20), (1, 100, 20, 20)):
        h = fw.tfw_beacon_new(version, 3, interval)
        stream = b""
        for k in range(112 * 2):
            t_ms = int(k * 1000 / 112)
            if k % 11 == 0 and k // 11 < 20:
                fw.tfw_beacon_gps(h, C.byref(_pvt(itow_ms=345600000 + 100 * (k // 11))))
            n = fw.tfw_beacon_imu(h, t_ms, q, f, 1 / 112, out, len(out))
            stream += bytes(out[:n])
        fw.tfw_beacon_free(h)
        dec = beacon.FrameDecoder()
        frames = dec.feed(stream)
        assert dec.crc_errors == 0 and dec.bytes_discarded == 0
        assert abs(len(frames) - expect_frames) <= 1
        fresh = [fr for fr in frames if fr.gps_fresh]
        assert len(fresh) == expect_fresh
        assert all(fr.version == version for fr in frames)
        assert dec.totals().lost_frames == 0
        if version == 2:
            assert [fr.itow_ms for fr in fresh] == [345600000 + 100 * i for i in range(20)]


# -- gimbal command lines ----------------------------------------------------

def cpp_parse_line(fw, line: bytes):
    c = Command()
    r = fw.tfw_parse_command_line(line, len(line), C.byref(c))
    return gl.LineResult(r), (gl.Command("EA"[c.axis], c.angle_rad) if r == 0 else None)


@HYP
@given(st.sampled_from("EA"), st.floats(-100, 100, allow_nan=False))
def test_formatted_commands_parse_identically_in_cpp(fw, axis, angle):
    line = gl.format_command(axis, angle)
    assert line.endswith(b"\n") and b"e" not in line.lower()[1:] and len(line) <= 12
    res, cmd = cpp_parse_line(fw, line[:-1])
    assert res == gl.LineResult.OK
    assert cmd == gl.parse_command_line(line[:-1])[1]
    assert cmd.angle_rad == float(line[1:-1]) and abs(cmd.angle_rad - angle) <= 5e-7


def test_format_command_refuses_bad_values():
    assert gl.format_command("E", math.pi / 2) == b"E1.570796\n"
    assert gl.format_command("A", -0.349) == b"A-0.349000\n"
    assert gl.format_command("A", -1e-9) == b"A0.000000\n"
    assert gl.format_command("E", 1e-30) == b"E0.000000\n"  # never an exponent
    for bad in (math.nan, math.inf, -math.inf, 100.5):
        with pytest.raises(ValueError):
            gl.format_command("E", bad)
    with pytest.raises(ValueError):
        gl.format_command("X", 0.0)


@pytest.mark.parametrize("line, result", [
    (b"E1.5", gl.LineResult.OK), (b"A-.25\r", gl.LineResult.OK), (b"", gl.LineResult.EMPTY),
    (b"\r", gl.LineResult.EMPTY), (b"Q1", gl.LineResult.UNKNOWN_COMMAND),
    (b"e1", gl.LineResult.UNKNOWN_COMMAND), (b"Enan", gl.LineResult.BAD_NUMBER),
    (b"Einf", gl.LineResult.BAD_NUMBER), (b"E-inf", gl.LineResult.BAD_NUMBER),
    (b"E1e2", gl.LineResult.BAD_NUMBER), (b"E1.0\x00", gl.LineResult.BAD_NUMBER),
    (b"E 1", gl.LineResult.BAD_NUMBER), (b"E", gl.LineResult.BAD_NUMBER),
    (b"E1234567890123456", gl.LineResult.BAD_NUMBER), (b"E100.0000001", gl.LineResult.OUT_OF_RANGE),
    (b"E" + b"1" * 32, gl.LineResult.OVERLONG), (b"A-99.999999", gl.LineResult.OK),
])
def test_command_line_classification_both_languages(fw, line, result):
    assert gl.parse_command_line(line)[0] == result
    assert cpp_parse_line(fw, line)[0] == result


command_junk = st.lists(st.one_of(
    st.binary(max_size=40),
    st.sampled_from([b"\n", b"\r\n", b"E", b"A", b"-", b".", b"nan", b"inf", b"1e3", b"0", b"7"]),
    st.builds(lambda a, x: gl.format_command(a, x), st.sampled_from("EA"),
              st.floats(-100, 100, allow_nan=False)),
), max_size=60).map(b"".join)


@HYP
@given(command_junk, st.integers(1, 64))
def test_command_parsers_agree_on_any_bytes(fw, data, chunk):
    """Garbage never crashes the C++ parser, and it yields exactly what the
    Python parser (the simulator's) yields, with the same counters."""
    h = fw.tfw_cmd_parser_new()
    try:
        py = gl.CommandParser()
        out = (Command * 64)()
        got_c, got_py = [], []
        for i in range(0, len(data), chunk):
            part = data[i:i + chunk]
            n = fw.tfw_cmd_parser_feed(h, part, len(part), out, 64)
            got_c += [gl.Command("EA"[out[k].axis], out[k].angle_rad) for k in range(n)]
            got_py += py.feed(part)
        assert got_c == got_py
        assert all(abs(c.angle_rad) <= gl.MAX_ABS_ANGLE_RAD for c in got_c)
        s = CmdStats()
        fw.tfw_cmd_parser_stats(h, C.byref(s))
        assert (s.lines_ok, s.rejected_garbage, s.rejected_overlong, s.rejected_number,
                s.empty_lines) == (py.stats.lines_ok, py.stats.rejected_garbage,
                                   py.stats.rejected_overlong, py.stats.rejected_number,
                                   py.stats.empty_lines)
    finally:
        fw.tfw_cmd_parser_free(h)


def test_command_parser_resyncs_after_overlong_line():
    p = gl.CommandParser()
    assert p.feed(b"E" + b"9" * 100) == []
    assert p.feed(b"A1\nE0.5\n") == [gl.Command("E", 0.5)]
    assert p.stats.rejected_overlong == 1 and p.stats.lines_ok == 1


# -- gimbal feedback -----------------------------------------------------------

def cpp_feedback_v1(fw, ts, el, az, vqe, vqa) -> bytes:
    out = out_buf()
    n = fw.tfw_feedback_encode_v1(ts, el, az, vqe, vqa, out, len(out))
    return bytes(out[:n])


f32 = st.floats(-19.0, 19.0, width=32)
vq32 = st.floats(-29.0, 29.0, width=32)


@HYP
@given(u32, f32, f32, vq32, vq32)
def test_feedback_v1_cpp_equals_python(fw, ts, el, az, vqe, vqa):
    cpp = cpp_feedback_v1(fw, ts, el, az, vqe, vqa)
    assert cpp == gl.encode_feedback_v1(ts, el, az, vqe, vqa)
    assert len(cpp) == 21 and cpp[0] == 0x46


@HYP
@given(st.integers(0, 65535), u32, st.lists(st.floats(-19, 19, width=32), min_size=8, max_size=8),
       st.lists(st.integers(0, 3), min_size=2, max_size=2), st.lists(st.integers(0, 4), min_size=2,
                                                                     max_size=2),
       st.lists(st.integers(0, 255), min_size=2, max_size=2),
       st.lists(st.integers(0, 65535), min_size=4, max_size=4), st.integers(0, 7))
def test_feedback_v2_cpp_equals_python(fw, seq, ts, fl, states, reasons, runaways, counts, flags):
    names = ("el_rad", "az_rad", "el_vel_rad_s", "az_vel_rad_s", "vq_el_v", "vq_az_v",
             "el_target_rad", "az_target_rad")
    kw = dict(zip(names, fl))
    kw.update(el_state=states[0], az_state=states[1], el_halt_reason=reasons[0],
              az_halt_reason=reasons[1], el_runaways=runaways[0], az_runaways=runaways[1],
              el_spikes=counts[0], az_spikes=counts[1], cmd_ok=counts[2], cmd_rejected=counts[3],
              flags=flags)
    c = FeedbackV2(seq=seq, timestamp_us=ts, **kw)
    out = out_buf()
    n = fw.tfw_feedback_encode_v2(C.byref(c), out, len(out))
    cpp = bytes(out[:n])
    assert cpp == gl.encode_feedback_v2(seq=seq, timestamp_us=ts, **kw)
    (fb,) = gl.FeedbackParser().feed(cpp)
    assert fb.version == 2 and fb.seq == seq and fb.timestamp_us == ts
    assert fb.el_spikes == counts[0] and fb.flags == flags and fb.el_state == states[0]


FIRMWARE_TEXT = [
    b"=FAULT DUMP [E]: vel\tangle\tVq\r\n", b"41.000\t0.5000\t0.460\r\n", b"SPIKE [A] #3\r\n",
    b"GLITCH [E]: recovered after 2000ms\r\n", b"FOC calibration: zero 1.2345\r\n", b"F\r\n",
    b"FFFFFFFFFFFFFFFFFFFFFFFF\r\n", b"RUNAWAY [E] #1\r\n", b"HALT [A]: board halted by [E]\r\n",
]


def text_lines(data: bytes) -> list[str]:
    return [ln.decode() for ln in data.split(b"\r\n") if ln]


stream_items = st.lists(st.one_of(
    st.tuples(st.just("v1"), f32, f32, vq32, vq32),
    st.tuples(st.just("v2"), f32, f32, vq32, vq32),
    st.tuples(st.just("text"), st.sampled_from(FIRMWARE_TEXT)),
    st.tuples(st.just("text"), st.text(st.characters(min_codepoint=32, max_codepoint=126),
                                       min_size=1, max_size=60).map(lambda s: s.encode() + b"\r\n")),
), min_size=1, max_size=40)


@HYP
@given(stream_items, u32, st.integers(1, 200), st.integers(1000, 20000))
def test_feedback_parser_separates_frames_and_text(fw, items, ts0, chunk, step_us):
    """C++ v1 frames, v2 frames and text lines in any order and any chunking
    come out exactly, in order (the first v1 frame is confirmed by what
    follows it, the last by flush())."""
    ts = ts0
    stream, want = b"", []
    for it in items:
        if it[0] == "text":
            stream += it[1]
            want += [("text", s) for s in text_lines(it[1])]
            continue
        ts = (ts + step_us) & 0xFFFFFFFF
        if it[0] == "v1":
            stream += cpp_feedback_v1(fw, ts, *it[1:])
            want.append(("v1", ts, *(struct.unpack("<f", struct.pack("<f", x))[0] for x in it[1:])))
        else:
            stream += gl.encode_feedback_v2(timestamp_us=ts, el_rad=it[1], az_rad=it[2],
                                            vq_el_v=it[3], vq_az_v=it[4])
            want.append(("v2", ts, *(struct.unpack("<f", struct.pack("<f", x))[0] for x in it[1:])))
    p = gl.FeedbackParser()
    got = []
    for i in range(0, len(stream), chunk):
        got += p.feed(stream[i:i + chunk])
    got += p.flush()
    flat = [("text", g.text) if isinstance(g, gl.TextLine)
            else (f"v{g.version}", g.timestamp_us, g.el_rad, g.az_rad, g.vq_el_v, g.vq_az_v)
            for g in got]
    assert flat == want
    assert p.bytes_discarded == 0 and p.implausible_rejected == 0


@HYP
@given(st.binary(max_size=2000), st.integers(1, 300))
def test_feedback_parser_never_raises_on_garbage(data, chunk):
    p = gl.FeedbackParser()
    for i in range(0, len(data), chunk):
        for item in p.feed(data[i:i + chunk]):
            assert isinstance(item, (gl.Feedback, gl.TextLine))
        assert p.pending_bytes <= 260
    p.flush()
    assert p.pending_bytes == 0


@pytest.mark.parametrize("chunk", [None, 21, 7])
def test_feedback_parser_resyncs_after_garbage(fw, chunk):
    """Corrupt bytes (a cut frame, random junk, an 'F' inside float bytes)
    cost the frames they touch (junk: also the frame before it); every other
    frame is found, none is invented (whole buffers, or live-sized chunks)."""
    rng = np.random.default_rng(5)
    frames = [cpp_feedback_v1(fw, 10_000 + 5000 * k, 0.1 * math.sin(k / 7), 1.0 + 0.01 * k, 0.46,
                              -0.01) for k in range(400)]
    stream = b""
    damaged = set()
    for k, fr in enumerate(frames):
        if k % 50 == 25:
            stream += fr[: rng.integers(1, 20)]  # a cut frame
            damaged.add(k)
        elif k % 50 == 40:
            stream += bytes(rng.integers(0, 256, 30, dtype=np.uint8)) + b"F" + fr
            # the frame before the junk is not confirmed by what follows it, so it
            # is dropped too: without a CRC it looks like a frame with bytes
            # inserted inside it (#26: never read a frame with shifted fields)
            damaged.add(k - 1)
        else:
            stream += fr
        if k % 60 == 10:
            stream += b"SPIKE [E] #1\r\n=FAULT DUMP [E]: vel\tangle\tVq\r\n"
    p = gl.FeedbackParser()
    step = chunk or len(stream)
    got = []
    for i in range(0, len(stream), step):
        got += p.feed(stream[i:i + step])
    got += p.flush()
    texts = [g.text for g in got if isinstance(g, gl.TextLine)]
    got = [g for g in got if isinstance(g, gl.Feedback)]
    ts = [g.timestamp_us for g in got]
    assert all(g.raw in frames for g in got)  # no frame made of pieces
    want = [10_000 + 5000 * k for k in range(400) if k not in damaged]
    assert ts == want
    # (random junk may hold a printable run ending in '\n': it comes out as a line)
    assert texts.count("SPIKE [E] #1") == len(range(10, 400, 60))
    assert p.bytes_discarded > 0


def test_feedback_parser_rejects_implausible_and_accepts_a_reboot():
    p = gl.FeedbackParser()
    good = [gl.encode_feedback_v1(1_000_000 + 5000 * k, 0.5, 0.2, 0.4, 0.0) for k in range(3)]
    bad_angle = gl.encode_feedback_v1(1_020_000, 25.0, 0.2, 0.4, 0.0)
    bad_nan = gl.encode_feedback_v1(1_025_000, math.nan, 0.2, 0.4, 0.0)
    bad_vq = gl.encode_feedback_v1(1_030_000, 0.5, 0.2, 31.0, 0.0)
    reboot = [gl.encode_feedback_v1(100 + 5000 * k, 0.5, 0.2, 0.4, 0.0) for k in range(2)]
    got = p.feed(b"".join(good) + bad_angle + bad_nan + bad_vq + b"".join(reboot)) + p.flush()
    assert [g.timestamp_us for g in got] == [1_000_000, 1_005_000, 1_010_000, 100, 5100]
    assert p.implausible_rejected >= 3 and p.frames_v1 == 5


# -- the gimbal core end to end through the C API -------------------------------

def run_gimbal_core(fw, commands: bytes, seconds: float, spike_at_s: float | None = None,
                    version: int = 2, mode: int = 1):
    """Ground lines in, a toy plant, everything the firmware writes out."""
    h = fw.tfw_gimbal_new(version, mode)
    fw.tfw_gimbal_rx(h, commands, len(commands))
    ang, vel = [0.0, 0.0], [0.0, 0.0]
    o = GimbalTickOut()
    tx = out_buf(1 << 16)
    stream = b""
    trace = []
    last_vq = [0.0, 0.0]
    t_us = 1_000_000
    for k in range(int(seconds * 2000)):
        meas_vel = list(vel)
        if spike_at_s is not None and k == int(spike_at_s * 2000):
            meas_vel[1] = 55.0
        fw.tfw_gimbal_tick(h, t_us, ang[0], meas_vel[0], ang[1], meas_vel[1], C.byref(o))
        trace.append((t_us, meas_vel[0], ang[0], last_vq[0], meas_vel[1], ang[1], last_vq[1]))
        last_vq = [o.vq_v[0], o.vq_v[1]]
        for a in range(2):
            acc = 20.0 * o.vq_v[a] - 5.0 * vel[a]
            vel[a] = float(np.float32(vel[a] + acc * 5e-4))
            ang[a] = float(np.float32(ang[a] + vel[a] * 5e-4))
        n = fw.tfw_gimbal_take_tx(h, tx, len(tx))
        stream += bytes(tx[:n])
        t_us += 500
    s = CmdStats()
    fw.tfw_gimbal_cmd_stats(h, C.byref(s))
    fw.tfw_gimbal_free(h)
    return stream, trace, ang, s


def test_gimbal_core_follows_ground_commands_and_reports(fw):
    cmds = gl.format_command("E", 0.4) + gl.format_command("A", -0.3) + b"Egarbage\nA1e5\n"
    stream, _, ang, stats = run_gimbal_core(fw, cmds, 4.0)
    assert stats.lines_ok == 2 and stats.rejected_number == 2
    assert abs(ang[0] - 0.4) < 0.02 and abs(ang[1] + 0.3) < 0.02
    p = gl.FeedbackParser()
    got = p.feed(stream) + p.flush()
    frames = [g for g in got if isinstance(g, gl.Feedback)]
    assert len(frames) == 800 and p.bytes_discarded == 0 and p.text_lines == 0
    last = frames[-1]
    assert last.version == 2 and last.cmd_ok == 2 and last.cmd_rejected == 2
    assert last.el_state == FaultState.RUNNING and last.flags == 0x07
    assert abs(last.el_target_rad - 0.4) < 1e-6 and abs(last.az_target_rad + 0.3) < 1e-6
    assert [f.seq for f in frames] == list(range(800))


@pytest.mark.parametrize("version", [1, 2])
def test_gimbal_core_fault_lines_match_the_simulator_model(fw, version):
    """A velocity spike on azimuth: the firmware's text lines (parsed off the
    feedback stream) equal what the simulator's fault model prints for the
    same measurements, and elevation keeps running (isolation)."""
    cmds = gl.format_command("E", 0.2) + gl.format_command("A", 0.1)
    stream, trace, _, _ = run_gimbal_core(fw, cmds, 3.0, spike_at_s=0.5, version=version)
    p = gl.FeedbackParser()
    got = p.feed(stream) + p.flush()
    lines = [g.text for g in got if isinstance(g, gl.TextLine)]
    frames = [g for g in got if isinstance(g, gl.Feedback)]
    assert len(frames) == 600 and p.bytes_discarded == 0
    model = FaultMachine("isolated")
    want = []
    for t_us, ve, ae, qe, va, aa, qa in trace:
        want += model.tick(t_us / 1e6, ve, ae, va, aa, qe, qa).lines
    assert lines == want
    assert lines[0] == "SPIKE [A] #1" and lines[-1] == "GLITCH [A]: recovered after 2000ms"
    if version == 2:
        during = frames[int(1.0 * 200)]
        assert during.az_state == FaultState.GLITCH_HOLD and during.el_state == FaultState.RUNNING
        assert during.flags & 0x01 and not during.flags & 0x02 and during.az_spikes == 1
        assert frames[-1].az_state == FaultState.RUNNING


# -- fault machine: C++ vs common.models.fault_machine -------------------------------

def fault_trace(seed: int, seconds: float, rate_hz: float = 2000.0):
    """Velocity/angle traces with calm stretches, spikes, glitches (fast but
    no travel), true runaways and long holds, on both axes (float32 values)."""
    rng = rng_stream(seed, "fw.fault")
    n = int(seconds * rate_hz)
    vel = np.zeros((2, n))
    ang = np.zeros((2, n))
    for a in range(2):
        k = 0
        while k < n:
            kind = rng.choice(["calm", "spike", "glitch", "runaway", "shake"],
                              p=[0.45, 0.2, 0.1, 0.15, 0.1])
            dur = int(rng.uniform(0.05, 3.0) * rate_hz)
            seg = slice(k, min(n, k + dur))
            m = seg.stop - seg.start
            if kind == "calm":
                vel[a, seg] = rng.normal(0, 0.5, m)
            elif kind == "spike":
                vel[a, seg] = rng.normal(0, 0.5, m)
                vel[a, k] = rng.choice([-1, 1]) * rng.uniform(41, 80)
            elif kind == "glitch":
                vel[a, seg] = rng.choice([-1, 1]) * rng.uniform(16, 39)
            elif kind == "runaway":
                vel[a, seg] = rng.choice([-1, 1]) * rng.uniform(16, 35)
            else:  # above the recovery speed for a while: holds get extended
                vel[a, seg] = rng.uniform(3.5, 12) * np.sign(rng.normal(0, 1, m))
            k = seg.stop
        travel = np.where(np.abs(vel[a]) > 15, vel[a], 0.0)
        glitchy = rng.random(n) < 0.5
        ang[a] = np.cumsum(np.where(glitchy, 0.0, travel)) / rate_hz + rng.normal(0, 1e-3, n)
    t_s = np.arange(n) / rate_hz + 0.25
    vq = rng.normal(0.3, 0.2, (2, n))
    f = lambda x: x.astype(np.float32)  # noqa: E731  the firmware's floats
    return t_s, f(vel), f(ang), f(vq)


def cpp_fault_run(fw, mode: int, t_s, vel, ang, vq):
    n = len(t_s)
    t_us = np.round(t_s * 1e6).astype(np.int64).astype(np.uint32)
    ptr = lambda x, t: np.ascontiguousarray(x).ctypes.data_as(P(t))  # noqa: E731
    se = np.zeros(n, np.uint8)
    sa = np.zeros(n, np.uint8)
    cap = 1 << 20
    buf = C.create_string_buffer(cap)
    keep = [np.ascontiguousarray(x) for x in (t_us, vel[0], ang[0], vq[0], vel[1], ang[1], vq[1])]
    m = fw.tfw_fault_run(mode, n, ptr(keep[0], C.c_uint32), *(ptr(x, C.c_float) for x in keep[1:]),
                         se.ctypes.data_as(u8p), sa.ctypes.data_as(u8p), buf, cap)
    lines = []
    for row in buf.raw[:m].decode().splitlines():
        i, text = row.split("\t", 1)
        lines.append((int(i), text))
    return se, sa, lines


@pytest.mark.parametrize("mode", ["isolated", "board_halt"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fault_machine_agrees_with_simulator_tick_by_tick(fw, seed, mode):
    t_s, vel, ang, vq = fault_trace(seed, 40.0)
    py = FaultMachine(mode).run(t_s, vel[0].astype(float), ang[0].astype(float),
                                vel[1].astype(float), ang[1].astype(float),
                                vq[0].astype(float), vq[1].astype(float))
    se, sa, lines = cpp_fault_run(fw, 1 if mode == "isolated" else 0, t_s, vel, ang, vq)
    first_diff = np.flatnonzero((se != py.el_state) | (sa != py.az_state))
    assert first_diff.size == 0, f"states differ first at tick {first_diff[:1]}"
    assert lines == py.lines
    kinds = {ln.split(" [")[0] for _, ln in py.lines}
    assert {"SPIKE", "RUNAWAY", "GLITCH", "=FAULT DUMP"} <= kinds  # the trace exercises the tiers


@settings(derandomize=True, deadline=None, max_examples=25)
@given(st.integers(0, 10_000), st.floats(0.0, 4000.0))
def test_fault_machine_agrees_on_random_traces_and_clock_wrap(fw, seed, t0_s):
    """Short random traces at 1 kHz starting anywhere, including across the
    2^32 us wrap of micros() (the model's times are unbounded integers)."""
    t_s, vel, ang, vq = fault_trace(seed, 12.0, rate_hz=1000.0)
    t_s = t_s + t0_s
    py = FaultMachine("isolated").run(t_s, vel[0].astype(float), ang[0].astype(float),
                                      vel[1].astype(float), ang[1].astype(float),
                                      vq[0].astype(float), vq[1].astype(float))
    se, sa, lines = cpp_fault_run(fw, 1, t_s, vel, ang, vq)
    assert np.array_equal(se, py.el_state) and np.array_equal(sa, py.az_state)
    assert lines == py.lines


def test_fault_isolation_keeps_the_other_axis_running(fw):
    """Eleven spikes halt elevation: the whole board in `board_halt` mode, only
    elevation in `isolated` mode."""
    n = 11 * 4400 + 100
    t_s = np.arange(n) / 2000.0
    vel = np.zeros((2, n), np.float32)
    vel[0, ::4400] = 50.0
    zero = np.zeros((2, n), np.float32)
    for mode, az_final in ((0, FaultState.HALTED), (1, FaultState.RUNNING)):
        se, sa, lines = cpp_fault_run(fw, mode, t_s, vel, zero, zero)
        assert se[-1] == FaultState.HALTED and sa[-1] == az_final
        assert (lines[-1][1] == "HALT [A]: board halted by [E]") == (mode == 0)


# -- airborne EKF on simulator truth ------------------------------------------------

def ekf_run(fw, trace, *, gps_every: int = 11, spike_every: int = 0, spike_m: float = 30.0,
            h_acc_m: float = 1.5, seed: int = 3):
    """Drive the C++ EKF with an IMU trace; GPS (truth + noise) at ~10 Hz and
    the barometer at the same rate. Returns per-sample estimates and results."""
    h = fw.tfw_ekf_new(None)
    rng = rng_stream(seed, "fw.gps")
    n = len(trace.t_s)
    est = np.full((n, 9), np.nan)
    x = (C.c_double * 9)()
    results = []
    dt = float(trace.t_s[1] - trace.t_s[0])
    try:
        for k in range(n):
            q = f64(trace.quat_wxyz[k])
            f = f64(trace.specific_force_body_mps2[k])
            fw.tfw_ekf_predict(h, q, f, dt)
            if k % gps_every == 0:
                pos = trace.pos_ned_m[k] + rng.normal(0, [h_acc_m, h_acc_m, 2 * h_acc_m])
                vel = trace.vel_ned_mps[k] + rng.normal(0, 0.1, 3)
                spike = spike_every and (k // gps_every) % spike_every == spike_every - 1
                if spike:
                    pos = pos + np.array([spike_m, -spike_m / 2, 0.0])
                r = fw.tfw_ekf_gps(h, f64(pos), f64(vel), h_acc_m, 0.1)
                results.append((k, bool(spike), r))
            if k % gps_every == 5:
                fw.tfw_ekf_baro(h, float(trace.baro_alt_msl_m[k]))
            fw.tfw_ekf_state(h, x, None)
            est[k] = list(x)
        s = EkfStats()
        fw.tfw_ekf_stats(h, C.byref(s))
    finally:
        fw.tfw_ekf_free(h)
    return est, results, s


@pytest.fixture(scope="module")
def flight():
    from common.geodesy import Site
    from common.models.imu import ImuConfig, generate_imu_trace
    from common.models.trajectory import Circle

    site = Site(47.397742, 8.545594, 488.0, "msl", geoid_sep_m=47.4)
    traj = Circle(radius_m=120.0, speed_mps=18.0, center_enu_m=(50.0, -30.0, 60.0))
    cfg = ImuConfig(accel_noise_mps2=0.03, accel_bias_mps2=(0.12, -0.08, 0.05), baro_noise_m=0.2,
                    baro_bias_m=3.0)
    return generate_imu_trace(traj, site, 60.0, cfg, seed=11)


def test_ekf_converges_on_simulated_flight(fw, flight):
    est, results, stats = ekf_run(fw, flight)
    late = flight.t_s > 20.0
    pos_err = np.linalg.norm(est[late, 0:3] - flight.pos_ned_m[late], axis=1)
    vel_err = np.linalg.norm(est[late, 3:6] - flight.vel_ned_mps[late], axis=1)
    assert np.sqrt(np.mean(pos_err ** 2)) < 1.0, np.sqrt(np.mean(pos_err ** 2))
    assert pos_err.max() < 2.5
    assert np.sqrt(np.mean(vel_err ** 2)) < 0.25
    # The barometer carries the vertical (its 3 m offset is referenced away).
    assert np.sqrt(np.mean((est[late, 2] - flight.pos_ned_m[late, 2]) ** 2)) < 0.6
    # The bias is observable on a circle: horizontal components within 0.05 m/s^2.
    assert np.all(np.abs(est[-1, 6:8] - flight.accel_bias_mps2[:2]) < 0.05), est[-1, 6:9]
    assert stats.gps_reinit == 0 and stats.gps_rejected_spike == 0
    assert stats.predicts == len(flight.t_s) - 1  # the first predict precedes the first fix
    assert stats.baro_accepted > 500


def test_ekf_rejects_injected_spikes(fw, flight):
    est, results, stats = ekf_run(fw, flight, spike_every=25, spike_m=30.0)
    spikes = [r for k, s, r in results if s]
    assert len(spikes) >= 20 and all(r == GPS_SPIKE for r in spikes)
    assert all(r in (GPS_ACCEPTED, GPS_INITIALISED, GPS_MAHALANOBIS) for k, s, r in results if not s)
    late = flight.t_s > 20.0
    pos_err = np.linalg.norm(est[late, 0:3] - flight.pos_ned_m[late], axis=1)
    assert pos_err.max() < 2.5  # the spikes never reach the estimate


def test_ekf_mahalanobis_gate_catches_what_the_15m_gate_misses(fw, flight):
    """An 8 m multipath jump with hAcc 0.5 m: inside the original's 15 m
    gate, far outside the filter's 3-sigma ellipsoid."""
    est, results, stats = ekf_run(fw, flight, spike_every=30, spike_m=8.0, h_acc_m=0.5)
    spikes = [r for k, s, r in results if s]
    assert len(spikes) >= 15 and all(r == GPS_MAHALANOBIS for r in spikes)
    clean = [r for k, s, r in results if not s]
    assert clean.count(GPS_MAHALANOBIS) <= 0.02 * len(clean)
    assert stats.gps_reinit == 0


def test_ekf_reinitialises_when_locked_out(fw, flight):
    """If the fixes really moved (a 60 m jump that persists), ten rejections
    in a row re-initialise the filter instead of locking it out."""
    h = fw.tfw_ekf_new(None)
    try:
        zero = f64([0, 0, 0])
        q, f = f64([1, 0, 0, 0]), f64([0, 0, -9.80665])
        assert fw.tfw_ekf_gps(h, zero, zero, 1.0, 0.1) == GPS_INITIALISED
        codes = []
        for k in range(300):
            fw.tfw_ekf_predict(h, q, f, 1 / 112)
            if k % 11 == 0:
                codes.append(fw.tfw_ekf_gps(h, f64([60, 0, 0] if k > 100 else [0, 0, 0]), zero,
                                            1.0, 0.1))
        assert GPS_REINIT in codes
        x = (C.c_double * 9)()
        fw.tfw_ekf_state(h, x, None)
        assert abs(x[0] - 60.0) < 2.0
        assert fw.tfw_ekf_gps(h, f64([math.nan, 0, 0]), zero, 1.0, 0.1) == GPS_INVALID
    finally:
        fw.tfw_ekf_free(h)


def test_ekf_default_noise_matches_the_original(fw):
    c = EkfConfig()
    fw.tfw_ekf_default_config(C.byref(c))
    assert (c.q_accel_m2_s3, c.q_bias_m2_s5, c.r_pos_m2, c.r_vel_m2_s2, c.r_baro_m2) == \
        (0.03, 1e-3, 4.0, 0.04, 0.05)
    assert (c.spike_gate_m, c.mahalanobis_gate, c.vertical_factor) == (15.0, 14.16, 4.0)


# -- WGS-84 ------------------------------------------------------------------------

def test_wgs84_matches_pymap3d(fw):
    rng = np.random.default_rng(2)
    out = (C.c_double * 3)()
    for _ in range(300):
        lat, lon, h = rng.uniform(-89.9, 89.9), rng.uniform(-180, 180), rng.uniform(-500, 20000)
        fw.tfw_geodetic_to_ecef(lat, lon, h, out)
        ref = pymap3d.geodetic2ecef(lat, lon, h)
        assert np.allclose(list(out), ref, atol=1e-6, rtol=0)
        back = (C.c_double * 3)()
        fw.tfw_ecef_to_geodetic(out, back)
        assert abs(back[0] - lat) < 1e-10 and abs(back[1] - lon) < 1e-10 and abs(back[2] - h) < 1e-6
    lat0, lon0, h0 = 47.397742, 8.545594, 535.4
    for _ in range(100):
        d = rng.uniform(-20000, 20000, 2)
        lat, lon, h = pymap3d.ned2geodetic(d[0], d[1], rng.uniform(-3000, 100), lat0, lon0, h0)
        fw.tfw_geodetic_to_ned(lat0, lon0, h0, lat, lon, h, out)
        assert np.allclose(list(out), pymap3d.geodetic2ned(lat, lon, h, lat0, lon0, h0),
                           atol=1e-6, rtol=0)
    # 10 km east the exact down is ~7.8 m below the tangent plane (flat earth: 0).
    lat, lon, h = pymap3d.ned2geodetic(0, 10000, 0, lat0, lon0, h0)
    fw.tfw_geodetic_to_ned(lat0, lon0, h0, lat, lon, h0, out)
    assert 7.0 < out[2] < 8.5


# -- notch and slew ------------------------------------------------------------------

def test_notch_filter_response(fw):
    mag = lambda f: fw.tfw_notch_magnitude(4.85, 1.0, 2000.0, f)  # noqa: E731
    assert mag(4.85) < 1e-6 and mag(4.8) < 0.15 and mag(4.9) < 0.15
    assert abs(mag(0.0) - 1.0) < 1e-9 and mag(1.0) > 0.95 and mag(20.0) > 0.99
    assert abs(mag(4.35) - math.sqrt(0.5)) < 0.03 and abs(mag(5.35) - math.sqrt(0.5)) < 0.03
    t = np.arange(40000) / 2000.0
    for f_hz, lo, hi in ((4.85, 0.0, 0.01), (1.0, 0.95, 1.01), (15.0, 0.98, 1.01)):
        x = np.sin(2 * np.pi * f_hz * t)
        y = np.zeros_like(x)
        fw.tfw_notch_run(4.85, 1.0, 2000.0, x.ctypes.data_as(f64p), y.ctypes.data_as(f64p), x.size)
        amp = np.abs(y[30000:]).max()
        assert lo <= amp <= hi, (f_hz, amp)


def test_slew_limiter(fw):
    x = np.array([0.0] * 5 + [1.0] * 300, np.float32)
    y = np.zeros_like(x)
    fw.tfw_slew_run(2.0, 0.01, 0.0, x.ctypes.data_as(f32p), y.ctypes.data_as(f32p), x.size)
    assert np.all(np.abs(np.diff(y)) <= 0.02 + 1e-6)
    assert y[-1] == 1.0 and abs(y[54] - 1.0) < 1e-5 and y[20] < 0.5


# -- the sketches, compiled and linked against stubs/ ----------------------------------

def test_gimbal_sketch_runs_against_stubs(fw):
    """build/sketch_gimbal is firmware/gimbal/src/main.cpp linked with the
    stub Arduino/SimpleFOC libraries and a toy plant: its USB output is
    start-up text then feedback frames, and it follows the ground's lines."""
    cmds = gl.format_command("E", 0.3) + gl.format_command("A", -0.2)
    r = subprocess.run([str(BUILD / "sketch_gimbal"), "3"], input=cmds, capture_output=True,
                       timeout=60, env={**os.environ, "TFW_STUB_STDOUT": "Serial"})
    assert r.returncode == 0, r.stderr
    p = gl.FeedbackParser()
    got = p.feed(r.stdout) + p.flush()
    text = [g.text for g in got if isinstance(g, gl.TextLine)]
    frames = [g for g in got if isinstance(g, gl.Feedback)]
    assert text[0].startswith("gimbal controller: feedback v2") and text[-1] == "READY"
    assert any(t.startswith("CAL [E]: initFOC ok") for t in text)
    assert abs(len(frames) - 600) <= 2 and p.bytes_discarded == 0
    assert frames[-1].cmd_ok == 2 and abs(frames[-1].az_rad + 0.2) < 0.02
    assert abs(frames[-1].el_target_rad - 0.3) < 1e-6


def test_airborne_sketch_runs_against_stubs(fw):
    r = subprocess.run([str(BUILD / "sketch_airborne"), "2"], capture_output=True, timeout=60,
                       env={**os.environ, "TFW_STUB_STDOUT": "Serial3"})
    assert r.returncode == 0, r.stderr
    diag = r.stderr.decode()
    assert "imu: DMP ok" in diag and "gnss: ok" in diag and "baro: ok" in diag
    dec = beacon.FrameDecoder()
    frames = dec.feed(r.stdout)
    assert dec.crc_errors == 0 and dec.bytes_discarded == 0
    assert abs(len(frames) - 224) <= 2 and all(f.version == 2 for f in frames)
    fresh = [f for f in frames if f.gps_fresh]
    assert abs(len(fresh) - 20) <= 1 and all(f.fix_valid for f in fresh)
    assert np.diff([f.itow_ms for f in fresh]).tolist() == [100] * (len(fresh) - 1)
    w, x, y, z = frames[-1].quat_wxyz  # level, chip up, x forward, DMP at identity: yaw 90 deg
    assert abs(w - math.sqrt(0.5)) < 1e-3 and abs(z - math.sqrt(0.5)) < 1e-3


@pytest.mark.parametrize("sketch, flags", [
    ("gimbal", ["-DGIMBAL_FEEDBACK_VERSION=1", "-DGIMBAL_FAULT_ISOLATED=0"]),
    ("airborne", ["-DBEACON_FRAME_VERSION=1", "-DBEACON_FRAME_INTERVAL_MS=100"]),
])
def test_sketch_build_options_compile(fw, sketch, flags):
    r = subprocess.run(["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", "-fsyntax-only",
                        f"-I{FW / 'stubs'}", f"-I{FW / 'lib'}", *flags,
                        str(FW / sketch / "src" / "main.cpp")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
