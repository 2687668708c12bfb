"""Beacon telemetry frames, v1 (34 bytes) and v2 (56 bytes): encoder and
streaming decoder. Byte layouts: docs/wire/beacon-frames.md.

    v1  AA 55 | <HIiihhhhhhhBB (30 B, CRC'd) | crc16 LE
    v2  AA 56 | len ver <HHIIiiiihhhHHHhhhBBBB (52 B incl. len, CRC'd) | crc16 LE

CRC-16/CCITT-FALSE == binascii.crc_hqx(data, 0xFFFF).

This module is a pure core: bytes in, frames and counters out. It never
raises on bad input; everything odd is counted.
"""

from __future__ import annotations

import math
import struct
from binascii import crc_hqx
from dataclasses import dataclass

import numpy as np

SYNC_V1 = b"\xaa\x55"
SYNC_V2 = b"\xaa\x56"
V1_FRAME_LEN = 34
V2_LEN_FIELD = 51  # bytes from offset 3 up to the CRC in our v2 layout
V2_FRAME_LEN = 2 + 1 + V2_LEN_FIELD + 2  # 56
V2_LEN_MIN, V2_LEN_MAX = 51, 200

_V1_BODY = struct.Struct("<HIiihhhhhhhBB")  # 30 bytes
_V2_BODY = struct.Struct("<BBHHIIiiiihhhHHHhhhBBBB")  # 52 bytes (len .. num_sv)
_CRC = struct.Struct("<H")
assert _V1_BODY.size == 30 and _V2_BODY.size == 52

# v1 altitude clamp: the int16 extremes (the original clamps there; so do we).
# Only these two values mean "clamped": -32767 cm (-327.67 m) is a real reading.
ALT_SATURATED_HIGH_CM = 32767
ALT_SATURATED_LOW_CM = -32768
QUANTISE_MODES = ("ours", "original")
FIX_VALID_TYPES = (3, 4)
V2_FLAG_GNSS_FIX_OK = 0x01
V2_FLAG_GPS_FRESH = 0x02
QUAT_SCALE = 32767.0

NO_BEACON_ID = -1  # v1 frames carry no id


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); '123456789' -> 0x29B1."""
    return crc_hqx(data, 0xFFFF)


def _clamp(v: int, lo: int, hi: int) -> int:
    return lo if v < lo else hi if v > hi else v


def _i16(x: float) -> int:
    return _clamp(int(round(x)), -32768, 32767)


def _u16(x: float) -> int:
    return _clamp(int(round(x)), 0, 65535)


def _trunc_i16(x) -> int:
    """C's (long) cast (toward zero), then clamped to int16, as the original does."""
    return _clamp(int(x), -32768, 32767)


def encode_v1(*, frame_id: int, timestamp_ms: int, lat_deg: float, lon_deg: float,
              alt_msl_m: float, vel_ned_mps=(0.0, 0.0, 0.0), quat_xyz=(0.0, 0.0, 0.0),
              fix_type: int = 3, hdop: float = 1.0, gps_fresh: bool = True,
              quantise: str = "ours", h_acc_m: float | None = None) -> bytes:
    """Build a v1 frame.

    quantise='ours' (our firmware): every field rounded to the nearest LSB,
    HDOP x 2 rounded from `hdop`. quantise='original' (the original
    firmware): the receiver's integers first (lat/lon 1e-7 deg, height and
    velocity in mm and mm/s, hAcc in mm, each rounded as the receiver
    reports them), then as the original converts them: alt_cm = hMSL_mm / 10
    truncated toward zero; velocity (long)(float(v_mm / 1000.0f) * 100.0f),
    toward zero; quaternion (long)(q * 32767.0f), toward zero, clamped to
    +-32767; the HDOP nibble min((int)(hAcc_m / 3.0f * 2.0f), 15) from
    `h_acc_m` (required; `hdop` is not used), all in single precision.
    Both clamp the altitude to the int16 range (-32768..32767)."""
    if quantise not in QUANTISE_MODES:
        raise ValueError(f"quantise={quantise!r}: allowed {', '.join(QUANTISE_MODES)}")
    lat7, lon7 = int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7))
    if quantise == "ours":
        alt_cm = _clamp(int(round(alt_msl_m * 100.0)), ALT_SATURATED_LOW_CM, ALT_SATURATED_HIGH_CM)
        hdop_x2 = _clamp(int(round(hdop * 2.0)), 0, 15)
        vel = [_i16(v * 100.0) for v in vel_ned_mps]
        quat = [_i16(q * QUAT_SCALE) for q in quat_xyz]
    else:
        if h_acc_m is None or not h_acc_m >= 0.0:
            raise ValueError(f"h_acc_m={h_acc_m!r}: quantise='original' derives HDOP from hAcc (m, >= 0)")
        f32 = np.float32
        msl_mm = int(round(alt_msl_m * 1000.0))
        alt_cm = _clamp(_c_div(msl_mm, 10), ALT_SATURATED_LOW_CM, ALT_SATURATED_HIGH_CM)
        vel = [_trunc_i16(float(f32(f32(int(round(v * 1000.0))) / f32(1000.0)) * f32(100.0)))
               for v in vel_ned_mps]
        quat = [_clamp(int(float(f32(q) * f32(QUAT_SCALE))), -32767, 32767) for q in quat_xyz]
        hacc_mm = min(int(round(h_acc_m * 1000.0)), 0xFFFFFFFF)
        hdop_x2 = min(int(float(f32(f32(f32(hacc_mm) / f32(1000.0)) / f32(3.0)) * f32(2.0))), 15)
    body = _V1_BODY.pack(
        frame_id & 0xFFFF, timestamp_ms & 0xFFFFFFFF, lat7, lon7, alt_cm, *vel, *quat,
        ((fix_type & 0x0F) << 4) | hdop_x2, 1 if gps_fresh else 0,
    )
    return SYNC_V1 + body + _CRC.pack(crc_hqx(body, 0xFFFF))


def _c_div(a: int, b: int) -> int:
    """C integer division (truncates toward zero)."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


def encode_v2(*, beacon_id: int, frame_id: int, timestamp_ms: int, itow_ms: int,
              lat_deg: float, lon_deg: float, alt_hae_m: float, alt_msl_m: float,
              vel_ned_mps=(0.0, 0.0, 0.0), h_acc_m: float = 2.5, v_acc_m: float = 5.0,
              s_acc_mps: float = 0.3, quat_xyz=(0.0, 0.0, 0.0), fix_type: int = 3,
              gnss_fix_ok: bool = True, gps_fresh: bool = True, hdop: float = 1.0,
              num_sv: int = 12) -> bytes:
    """Build a v2 frame (docs/wire/beacon-frames.md)."""
    flags = (V2_FLAG_GNSS_FIX_OK if gnss_fix_ok else 0) | (V2_FLAG_GPS_FRESH if gps_fresh else 0)
    body = _V2_BODY.pack(
        V2_LEN_FIELD, 2, beacon_id & 0xFFFF, frame_id & 0xFFFF, timestamp_ms & 0xFFFFFFFF,
        itow_ms & 0xFFFFFFFF, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
        int(round(alt_hae_m * 1000.0)), int(round(alt_msl_m * 1000.0)),
        _i16(vel_ned_mps[0] * 100.0), _i16(vel_ned_mps[1] * 100.0), _i16(vel_ned_mps[2] * 100.0),
        _u16(h_acc_m * 1000.0), _u16(v_acc_m * 1000.0), _u16(s_acc_mps * 1000.0),
        _i16(quat_xyz[0] * QUAT_SCALE), _i16(quat_xyz[1] * QUAT_SCALE), _i16(quat_xyz[2] * QUAT_SCALE),
        fix_type & 0xFF, flags, _clamp(int(round(hdop * 10.0)), 0, 255), _clamp(num_sv, 0, 255),
    )
    return SYNC_V2 + body + _CRC.pack(crc_hqx(body, 0xFFFF))


class BeaconFrame:
    """One decoded frame of either version. Units in the names; NED velocity
    as on the wire (conversion to ENU happens at the ingest boundary).
    Unknown floats are NaN, unknown ints -1."""

    __slots__ = (
        "version", "beacon_id", "frame_id", "timestamp_ms", "itow_ms", "lat_deg", "lon_deg",
        "alt_msl_m", "alt_hae_m", "alt_saturated", "vel_ned_mps", "quat_wxyz", "fix_type",
        "gnss_fix_ok", "gps_fresh", "hdop", "h_acc_m", "v_acc_m", "s_acc_mps", "num_sv", "raw",
        "duplicate",
    )

    def __init__(self, version, beacon_id, frame_id, timestamp_ms, itow_ms, lat_deg, lon_deg,
                 alt_msl_m, alt_hae_m, alt_saturated, vel_ned_mps, quat_wxyz, fix_type,
                 gnss_fix_ok, gps_fresh, hdop, h_acc_m, v_acc_m, s_acc_mps, num_sv, raw):
        self.version = version
        self.beacon_id = beacon_id
        self.frame_id = frame_id
        self.timestamp_ms = timestamp_ms
        self.itow_ms = itow_ms
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg
        self.alt_msl_m = alt_msl_m
        self.alt_hae_m = alt_hae_m
        self.alt_saturated = alt_saturated
        self.vel_ned_mps = vel_ned_mps
        self.quat_wxyz = quat_wxyz
        self.fix_type = fix_type
        self.gnss_fix_ok = gnss_fix_ok
        self.gps_fresh = gps_fresh
        self.hdop = hdop
        self.h_acc_m = h_acc_m
        self.v_acc_m = v_acc_m
        self.s_acc_mps = s_acc_mps
        self.num_sv = num_sv
        self.raw = raw
        self.duplicate = False

    @property
    def fix_valid(self) -> bool:
        """v1: fix type 3 or 4; v2: and gnssFixOK."""
        return self.fix_type in FIX_VALID_TYPES and self.gnss_fix_ok

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return (f"BeaconFrame(v{self.version} id={self.beacon_id} fid={self.frame_id} "
                f"ts={self.timestamp_ms} lat={self.lat_deg:.7f} lon={self.lon_deg:.7f} "
                f"fresh={self.gps_fresh} fix={self.fix_type})")


_sqrt = math.sqrt


def _quat_w(qx: float, qy: float, qz: float) -> float:
    s = 1.0 - qx * qx - qy * qy - qz * qz
    return math.sqrt(s) if s > 0.0 else 0.0


_new = object.__new__

# _frame_v1 / _frame_v2 fill a BeaconFrame's slots in place rather than call
# its __init__: one function less to run per frame (on the ingest's path to
# its fix, where every first touch after a wake-up costs), the same frame
# (tests/test_beacon_codec.py compares the two).


def _frame_v1(raw: bytes, off: int) -> BeaconFrame:
    (fid, ts, lat7, lon7, alt_cm, vn, ve, vd, qx, qy, qz, fix, fresh) = _V1_BODY.unpack_from(raw, off + 2)
    sat = alt_cm == ALT_SATURATED_HIGH_CM or alt_cm == ALT_SATURATED_LOW_CM
    qx /= QUAT_SCALE
    qy /= QUAT_SCALE
    qz /= QUAT_SCALE
    s = 1.0 - qx * qx - qy * qy - qz * qz      # _quat_w, inline
    f = _new(BeaconFrame)
    f.version = 1
    f.beacon_id = NO_BEACON_ID
    f.frame_id = fid
    f.timestamp_ms = ts
    f.itow_ms = -1
    f.lat_deg = lat7 * 1e-7
    f.lon_deg = lon7 * 1e-7
    f.alt_msl_m = math.nan if sat else alt_cm * 0.01
    f.alt_hae_m = math.nan
    f.alt_saturated = sat
    f.vel_ned_mps = (vn * 0.01, ve * 0.01, vd * 0.01)
    f.quat_wxyz = (_sqrt(s) if s > 0.0 else 0.0, qx, qy, qz)
    f.fix_type = fix >> 4
    f.gnss_fix_ok = True
    f.gps_fresh = fresh == 1
    f.hdop = (fix & 0x0F) * 0.5
    f.h_acc_m = math.nan
    f.v_acc_m = math.nan
    f.s_acc_mps = math.nan
    f.num_sv = -1
    f.raw = bytes(raw[off:off + V1_FRAME_LEN])
    f.duplicate = False
    return f


def _frame_v2(raw: bytes, off: int, total_len: int) -> BeaconFrame:
    (_ln, _ver, bid, fid, ts, itow, lat7, lon7, hae_mm, msl_mm, vn, ve, vd, hacc, vacc, sacc,
     qx, qy, qz, fix_type, flags, hdop10, nsv) = _V2_BODY.unpack_from(raw, off + 2)
    qx /= QUAT_SCALE
    qy /= QUAT_SCALE
    qz /= QUAT_SCALE
    s = 1.0 - qx * qx - qy * qy - qz * qz      # _quat_w, inline
    f = _new(BeaconFrame)
    f.version = 2
    f.beacon_id = bid
    f.frame_id = fid
    f.timestamp_ms = ts
    f.itow_ms = itow
    f.lat_deg = lat7 * 1e-7
    f.lon_deg = lon7 * 1e-7
    f.alt_msl_m = msl_mm * 0.001
    f.alt_hae_m = hae_mm * 0.001
    f.alt_saturated = False
    f.vel_ned_mps = (vn * 0.01, ve * 0.01, vd * 0.01)
    f.quat_wxyz = (_sqrt(s) if s > 0.0 else 0.0, qx, qy, qz)
    f.fix_type = fix_type
    f.gnss_fix_ok = bool(flags & V2_FLAG_GNSS_FIX_OK)
    f.gps_fresh = bool(flags & V2_FLAG_GPS_FRESH)
    f.hdop = hdop10 * 0.1
    f.h_acc_m = hacc * 0.001
    f.v_acc_m = vacc * 0.001
    f.s_acc_mps = sacc * 0.001
    f.num_sv = nsv
    f.raw = bytes(raw[off:off + total_len])
    f.duplicate = False
    return f


# -- link-quality accounting ---------------------------------------------

REORDER_WINDOW = 8
REBOOT_BACKSTEP_MS = 1000


@dataclass
class LinkCounters:
    """Per-beacon sequence accounting (see docs/wire/beacon-frames.md)."""

    frames: int = 0
    lost_frames: int = 0
    duplicates: int = 0
    late_frames: int = 0
    reboots: int = 0


class SequenceTracker:
    """Frame-id gap/duplicate/late/reboot accounting for one beacon.

    A gap is counted as lost immediately; a frame arriving late (within
    REORDER_WINDOW of the newest id) un-counts it. A timestamp_ms that goes
    back by more than REBOOT_BACKSTEP_MS (and not by a 2^32 wrap) is a
    reboot: the id sequence restarts without counting a gap.
    """

    __slots__ = ("c", "_newest", "_last_ts", "_missing", "_seen")

    def __init__(self) -> None:
        self.c = LinkCounters()
        self._newest = -1
        self._last_ts = 0
        self._missing: set[int] = set()
        self._seen: dict[int, int] = {}  # frame_id -> timestamp_ms, last window ids

    def steps_back(self, frame_id: int, timestamp_ms: int) -> bool:
        """True if a frame with a newer frame id carries a timestamp up to
        REBOOT_BACKSTEP_MS older than the newest frame's: time that steps
        back without being a reboot (a longer step back is the reboot rule;
        an older id is a late frame and may carry an older time)."""
        if self._newest < 0:
            return False
        d = (frame_id - self._newest) & 0xFFFF
        if d == 0 or d >= 0x8000:
            return False
        back_ms = (self._last_ts - timestamp_ms) & 0xFFFFFFFF
        return 0 < back_ms <= REBOOT_BACKSTEP_MS

    def observe(self, frame_id: int, timestamp_ms: int) -> str:
        """Account one frame; returns 'new', 'late', 'duplicate' or 'reboot'."""
        c = self.c
        c.frames += 1
        if self._newest < 0:
            self._start(frame_id, timestamp_ms)
            return "new"
        back_ms = (self._last_ts - timestamp_ms) & 0xFFFFFFFF
        if REBOOT_BACKSTEP_MS < back_ms < 0x80000000:
            c.reboots += 1
            self._missing.clear()
            self._seen.clear()
            self._start(frame_id, timestamp_ms)
            return "reboot"
        d = (frame_id - self._newest) & 0xFFFF
        if d == 0:
            c.duplicates += 1
            return "duplicate"
        if d < 0x8000:
            if d > 1:
                gap = d - 1
                c.lost_frames += gap
                for k in range(1, min(gap, REORDER_WINDOW) + 1):
                    self._missing.add((self._newest + k) & 0xFFFF)
            self._newest = frame_id
            self._last_ts = timestamp_ms
            self._remember(frame_id, timestamp_ms)
            return "new"
        # older than the newest id
        if frame_id in self._missing:
            self._missing.discard(frame_id)
            c.lost_frames -= 1
            c.late_frames += 1
            self._remember(frame_id, timestamp_ms)
            return "late"
        if frame_id in self._seen:
            c.duplicates += 1
            return "duplicate"
        c.late_frames += 1
        return "late"

    def _start(self, frame_id: int, timestamp_ms: int) -> None:
        self._newest = frame_id
        self._last_ts = timestamp_ms
        self._remember(frame_id, timestamp_ms)

    def _remember(self, frame_id: int, timestamp_ms: int) -> None:
        seen = self._seen
        seen[frame_id] = timestamp_ms
        if len(seen) > 4 * REORDER_WINDOW:
            newest = self._newest
            for k in [k for k in seen if ((newest - k) & 0xFFFF) > 2 * REORDER_WINDOW]:
                del seen[k]
            for k in [k for k in self._missing if ((newest - k) & 0xFFFF) > REORDER_WINDOW]:
                self._missing.discard(k)


FIX_TYPE_MAX = 5            # u-blox NAV-PVT: 0 none .. 5 time only
ITOW_MS_MAX = 604_799_999   # one GPS week
IMPLAUSIBLE_REASONS = ("lat_lon", "fix_type", "itow", "time_backstep")


def implausible_reason(f: BeaconFrame) -> str:
    """'' if a CRC-valid frame passes the cheap field checks, else which
    failed (see IMPLAUSIBLE_REASONS). The time check needs the stream's
    history: SequenceTracker.steps_back."""
    if not (-90.0 <= f.lat_deg <= 90.0 and -180.0 <= f.lon_deg <= 180.0):
        return "lat_lon"
    if not 0 <= f.fix_type <= FIX_TYPE_MAX:
        return "fix_type"
    if f.version == 2 and not 0 <= f.itow_ms <= ITOW_MS_MAX:
        return "itow"
    return ""


class FrameDecoder:
    """Streaming decoder for mixed v1/v2 byte streams.

    `feed(chunk)` returns the frames completed by this chunk, in stream
    order. Counters: frames_ok, frames_v1, frames_v2, crc_errors,
    bytes_discarded (bytes skipped that were not part of a good frame),
    frames_implausible (CRC-valid frames refused by the plausibility checks,
    by reason in `implausible`), v2_waits_abandoned (a v2 sync whose claimed
    length was still arriving when a complete frame turned up inside it),
    and per beacon id a SequenceTracker (`trackers`). A frame whose id
    repeats one just seen is returned with `.duplicate = True`.

    The output does not depend on how the stream is split into chunks.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames_ok = 0
        self.frames_v1 = 0
        self.frames_v2 = 0
        self.crc_errors = 0
        self.bytes_discarded = 0
        self.bytes_in = 0
        self.frames_implausible = 0
        self.implausible: dict[str, int] = {k: 0 for k in IMPLAUSIBLE_REASONS}
        self.v2_waits_abandoned = 0
        self.trackers: dict[int, SequenceTracker] = {}

    # aggregate link counters over all beacons
    def totals(self) -> LinkCounters:
        t = LinkCounters()
        for tr in self.trackers.values():
            t.frames += tr.c.frames
            t.lost_frames += tr.c.lost_frames
            t.duplicates += tr.c.duplicates
            t.late_frames += tr.c.late_frames
            t.reboots += tr.c.reboots
        return t

    def feed(self, chunk: bytes) -> list[BeaconFrame]:
        self.bytes_in += len(chunk)
        buf = self._buf
        buf += chunk
        out: list[BeaconFrame] = []
        i = 0
        n = len(buf)
        while True:
            j = buf.find(0xAA, i)
            if j < 0:
                self.bytes_discarded += n - i
                i = n
                break
            if j > i:
                self.bytes_discarded += j - i
            i = j
            if n - i < 3:
                break  # need the second sync byte and (v2) the length
            b1 = buf[i + 1]
            if b1 == 0x55:
                if n - i < V1_FRAME_LEN:
                    break
                if crc_hqx(buf[i + 2:i + 32], 0xFFFF) == (buf[i + 32] | (buf[i + 33] << 8)):
                    f = _frame_v1(buf, i)
                    self.frames_v1 += 1
                    i += V1_FRAME_LEN
                else:
                    self.crc_errors += 1
                    self.bytes_discarded += 1
                    i += 1
                    continue
            elif b1 == 0x56:
                ln = buf[i + 2]
                if ln < V2_LEN_MIN or ln > V2_LEN_MAX:
                    self.bytes_discarded += 1
                    i += 1
                    continue
                total = 3 + ln + 2
                if n - i < total:
                    # still arriving: wait, but only as long as no complete
                    # frame shows up inside the span it claims (a stray
                    # `AA 56 C8` must not hold back the v1 frames after it;
                    # a real v2 frame contains a CRC-valid frame only by chance)
                    if _complete_frame_in(buf, i + 1, n):
                        self.v2_waits_abandoned += 1
                        self.bytes_discarded += 1
                        i += 1
                        continue
                    break
                end = i + 3 + ln
                if crc_hqx(buf[i + 2:end], 0xFFFF) == (buf[end] | (buf[end + 1] << 8)) and buf[i + 3] == 2:
                    f = _frame_v2(buf, i, total)
                    self.frames_v2 += 1
                    i += total
                else:
                    self.crc_errors += 1
                    self.bytes_discarded += 1
                    i += 1
                    continue
            else:
                self.bytes_discarded += 1
                i += 1
                continue
            tr = self.trackers.get(f.beacon_id)
            why = implausible_reason(f)
            if not why and tr is not None and tr.steps_back(f.frame_id, f.timestamp_ms):
                why = "time_backstep"
            if why:
                # passed the 16-bit CRC by chance (or a beacon bug): refuse it,
                # and look for a real frame from the next byte on
                self.frames_implausible += 1
                self.implausible[why] += 1
                if f.version == 1:
                    self.frames_v1 -= 1
                    i -= V1_FRAME_LEN
                else:
                    self.frames_v2 -= 1
                    i -= len(f.raw)
                self.bytes_discarded += 1
                i += 1
                continue
            self.frames_ok += 1
            if tr is None:
                tr = self.trackers[f.beacon_id] = SequenceTracker()
            if tr.observe(f.frame_id, f.timestamp_ms) == "duplicate":
                f.duplicate = True
            out.append(f)
        if i:
            del buf[:i]
        return out

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)


def _complete_frame_in(buf, start: int, end: int) -> bool:
    """Whether buf[start:end] holds a complete CRC-valid v1 or v2 frame."""
    j = buf.find(0xAA, start, end)
    while 0 <= j:
        if end - j >= V1_FRAME_LEN and buf[j + 1] == 0x55 and \
                crc_hqx(buf[j + 2:j + 32], 0xFFFF) == (buf[j + 32] | (buf[j + 33] << 8)):
            return True
        if end - j >= 3 and buf[j + 1] == 0x56 and V2_LEN_MIN <= buf[j + 2] <= V2_LEN_MAX:
            e = j + 3 + buf[j + 2]
            if e + 2 <= end and buf[j + 3] == 2 and \
                    crc_hqx(buf[j + 2:e], 0xFFFF) == (buf[e] | (buf[e + 1] << 8)):
                return True
        j = buf.find(0xAA, j + 1, end)
    return False


# -- bulk decoding (log reading, benchmarks) ----------------------------

V1_FIELDS = ("frame_id", "timestamp_ms", "lat_deg7", "lon_deg7", "alt_cm", "vel_n_cms",
             "vel_e_cms", "vel_d_cms", "quat_x", "quat_y", "quat_z", "gps_fix", "gps_fresh")


def decode_v1_bulk(data: bytes) -> list[tuple]:
    """Decode every intact v1 frame in `data` to raw field tuples (V1_FIELDS
    order, wire units), skipping garbage. The fast path for log reading."""
    out = []
    append = out.append
    find = data.find
    unpack = _V1_BODY.unpack_from
    i = 0
    end = len(data) - V1_FRAME_LEN
    while True:
        i = find(SYNC_V1, i)
        if i < 0 or i > end:
            break
        if crc_hqx(data[i + 2:i + 32], 0xFFFF) == data[i + 32] | (data[i + 33] << 8):
            append(unpack(data, i + 2))
            i += V1_FRAME_LEN
        else:
            i += 1
    return out
