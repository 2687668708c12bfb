"""MAVLink telemetry -> the radio/* bus messages (pure: bytes and times in).

Decoding is pymavlink's (MAVLink 1 and 2, the common dialect); this module
is what we read from it and how we stamp it (docs/wire/mavlink.md):

- one BeaconFix per GLOBAL_POSITION_INT (default `fix_message`): the
  autopilot's fused position (lat/lon 1e-7 deg, alt MSL mm, velocity NED
  cm/s -> ENU m/s), stamped from its time_boot_ms mapped to our clock by a
  boot offset learned from the stream (`BootClock`), with the accuracy of
  the same system's latest GPS_RAW_INT: h_acc / v_acc / vel_acc (MAVLink 2
  extension fields, mm and mm/s; 0 = unknown) and eph (HDOP x 100; 65535
  unknown) -- eph/epv are dilutions, never metres. The fix type and
  satellite count come from GPS_RAW_INT too; a position whose latest
  GPS_RAW_INT says no 3D fix is published with fix_valid false.
- or, with `fix_message = "gps_raw_int"`, one fix per GPS_RAW_INT: the raw
  GNSS fix, stamped from time_usec, which is UNIX time when large and time
  since boot when small (told apart by magnitude, as the MAVLink spec says;
  UNIX_TIME_MIN_US), velocity from vel/cog (horizontal only).
- ATTITUDE_QUATERNION (or ATTITUDE when a system sends no quaternion) ->
  BeaconAttitude; HEARTBEAT -> the vehicle's type and state.
- per system and component: the 8-bit sequence number, loss counted across
  the wrap (a number up to 64 behind the last one is a duplicate or a
  reordered datagram, counted apart, not 200 losses), rates and ages
  (TargetInfo once a second per system).

Bad input never raises: we find the frames, pymavlink checks and decodes
each; a frame with a bad CRC is counted as a CRC error and the search
resumes one byte after its start (a false start never hides the next
frame); bytes between frames are counted as discarded; a message of an id
we do not know (another dialect: its CRC cannot be checked) is counted as
unknown; a position at 0/0 or out of range, or with an impossible value, is
refused and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from common.codec.sourceclock import BootClock
from common.messages import BeaconAttitude, BeaconFix, LinkStats, RawFrame, TargetInfo

SOURCE = "mavlink"
FIX_MESSAGES = ("global_position_int", "gps_raw_int")
UNIX_TIME_MIN_US = 1_000_000_000_000_000  # 1e15 us = Sept 2001: at or above it, time_usec is UNIX time
SEQ_BEHIND = 192             # a forward gap this large (mod 256) is a message 64 or fewer behind
MAV_TYPE_GCS = mavlink2.MAV_TYPE_GCS
MAV_AUTOPILOT_INVALID = mavlink2.MAV_AUTOPILOT_INVALID
MAV_MODE_FLAG_SAFETY_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
_IDX_UNKNOWN = 65535


def _enum_name(enum: str, value: int, prefix: str) -> str:
    e = mavlink2.enums.get(enum, {}).get(value)
    name = e.name if e is not None else str(value)
    return name[len(prefix):].lower() if name.startswith(prefix) else name.lower()


def euler_to_quat_wxyz(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler (rad) -> quaternion body -> NED, w >= 0."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
    return q if q[0] >= 0 else [-x for x in q]


@dataclass
class _CompStats:
    last_seq: int = -1
    received: int = 0
    lost: int = 0
    behind: int = 0


@dataclass
class _Vehicle:
    sysid: int
    comps: dict = field(default_factory=dict)       # compid -> _CompStats
    clock: BootClock = field(default_factory=BootClock)
    kind: str = ""
    autopilot: str = ""
    state: str = ""
    gps_raw: object = None                          # the latest GPS_RAW_INT
    t_gps_raw_ns: int = 0
    t_quat_ns: int = 0
    last_fix: BeaconFix | None = None
    t_last_msg_ns: int = 0
    t_last_fix_ns: int = 0
    messages: int = 0
    fixes: int = 0
    # window counters for rates
    w_msgs: int = 0
    w_fixes: int = 0
    w_lost: int = 0
    positioned: bool = False


@dataclass
class MavlinkOutput:
    raw: list[RawFrame]
    fixes: list[BeaconFix]
    attitudes: list[BeaconAttitude]


class MavlinkIngestCore:
    """Decoder + stamping + per-system statistics for one MAVLink stream.

    fix_message: "global_position_int" (default) or "gps_raw_int".
    latency_s: subtracted from arrival when a message has no usable time.
    boot_min_latency_s: the link's fastest delivery (see BootClock).
    gps_raw_max_age_s: how long a GPS_RAW_INT's accuracy and fix type
    apply to the GLOBAL_POSITION_INTs after it."""

    def __init__(self, fix_message: str = "global_position_int", latency_s: float = 0.05,
                 boot_min_latency_s: float = 0.0, gps_raw_max_age_s: float = 3.0):
        if fix_message not in FIX_MESSAGES:
            raise ValueError(f"fix_message={fix_message!r}: allowed {', '.join(FIX_MESSAGES)}")
        self.fix_message = fix_message
        self.latency_ns = int(latency_s * 1e9)
        self.boot_min_latency_s = boot_min_latency_s
        self.gps_raw_max_age_ns = int(gps_raw_max_age_s * 1e9)
        self.parser = _new_parser()
        self._buf = bytearray()
        self._fail_end = 0
        self.vehicles: dict[int, _Vehicle] = {}
        self.messages_ok = 0
        self.crc_errors = 0
        self.bytes_discarded = 0
        self.unknown_messages = 0
        self.refused = 0
        self.fixes_out = 0
        self.lost_total = 0
        self.seq_behind = 0
        self.t_last_msg_ns = 0
        self._w_t0_ns = 0
        self._w_msgs = 0
        self._w_fixes = 0
        self._w_lost = 0

    # -- decoding ----------------------------------------------------------------
    def _vehicle(self, sysid: int) -> _Vehicle:
        v = self.vehicles.get(sysid)
        if v is None:
            v = self.vehicles[sysid] = _Vehicle(sysid, clock=BootClock(self.boot_min_latency_s))
        return v

    def feed(self, t_rx_ns: int, chunk: bytes) -> MavlinkOutput:
        """Frame and decode `chunk` (any split of the stream), received at t_rx_ns.

        We find the frames ourselves (magic byte, length from the header, 8 /
        12 bytes of framing, +13 for a MAVLink 2 signature) and hand pymavlink
        exactly one candidate at a time: a candidate that fails (bad CRC,
        bad header) is skipped by ONE byte and the search goes on, so a false
        start in noise never swallows the good frame behind it (pymavlink's
        own stream parser drops the whole assumed length)."""
        out = MavlinkOutput([], [], [])
        buf = self._buf
        buf += chunk
        n_buf = len(buf)
        i = 0
        while True:
            j1 = buf.find(b"\xfd", i)
            j2 = buf.find(b"\xfe", i, j1 if j1 >= 0 else n_buf)
            j = j2 if j2 >= 0 else j1
            if j < 0:
                self.bytes_discarded += n_buf - i
                i = n_buf
                break
            if j > i:
                self.bytes_discarded += j - i
            if n_buf - j < 3:
                i = j
                break
            if buf[j] == 0xFE:
                n = buf[j + 1] + 8
            else:
                n = buf[j + 1] + 12 + (13 if buf[j + 2] & 0x01 else 0)
            if n_buf - j < n:
                i = j
                break
            frame = bytes(buf[j:j + n])
            try:
                msgs = self.parser.parse_buffer(frame) or []
            except Exception:   # a payload pymavlink cannot unpack: as a bad frame
                msgs = []
                self.parser = _new_parser()
            msg = msgs[0] if len(msgs) == 1 else None
            mtype = msg.get_type() if msg is not None else "BAD_DATA"
            if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
                if j >= self._fail_end:     # not a false start inside a frame already refused
                    if mtype.startswith("UNKNOWN"):
                        self.unknown_messages += 1
                    elif "CRC" in str(getattr(msg, "reason", "")).upper():
                        self.crc_errors += 1
                    self._fail_end = j + n
                self.bytes_discarded += 1
                if self.parser.buf_len():
                    self.parser = _new_parser()
                i = j + 1
                continue
            self._one(msg, t_rx_ns, out)
            i = j + n
        del buf[:i]
        self._fail_end = max(0, self._fail_end - i)
        return out

    def _one(self, msg, t_rx_ns: int, out: MavlinkOutput) -> None:
        mtype = msg.get_type()
        self.messages_ok += 1
        self._w_msgs += 1
        self.t_last_msg_ns = t_rx_ns
        hdr = msg.get_header()
        sysid, compid, seq = hdr.srcSystem, hdr.srcComponent, hdr.seq
        raw = bytes(msg.get_msgbuf())
        out.raw.append(RawFrame(t_sample_ns=t_rx_ns, frame=raw,
                                frame_version=2 if raw[:1] == b"\xfd" else 1, source=SOURCE))
        v = self._vehicle(sysid)
        cs = v.comps.get(compid)
        if cs is None:
            cs = v.comps[compid] = _CompStats()
        gap = (seq - cs.last_seq - 1) & 0xFF if cs.last_seq >= 0 else 0
        if gap >= SEQ_BEHIND:
            # a sequence number at or behind the last one: a duplicate or a reordered
            # message (UDP), not 200+ losses; the next in-order one counts the gap
            cs.behind += 1
            self.seq_behind += 1
        else:
            cs.lost += gap
            v.w_lost += gap
            self.lost_total += gap
            self._w_lost += gap
            cs.last_seq = seq
        cs.received += 1
        v.messages += 1
        v.w_msgs += 1
        v.t_last_msg_ns = t_rx_ns
        handler = _HANDLERS.get(mtype)
        if handler is not None:
            handler(self, v, msg, t_rx_ns, out)

    # -- per message ----------------------------------------------------------------
    def _heartbeat(self, v: _Vehicle, msg, t_rx_ns: int, out) -> None:
        if msg.type == MAV_TYPE_GCS:
            return
        if msg.autopilot == MAV_AUTOPILOT_INVALID and v.kind:
            return          # a gimbal / camera component: keep the autopilot's type
        v.kind = _enum_name("MAV_TYPE", msg.type, "MAV_TYPE_")
        v.autopilot = _enum_name("MAV_AUTOPILOT", msg.autopilot, "MAV_AUTOPILOT_")
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        v.state = (_enum_name("MAV_STATE", msg.system_status, "MAV_STATE_")
                   + (" armed" if armed else ""))

    def _stamp_boot(self, v: _Vehicle, boot_ns: int, t_rx_ns: int) -> tuple[int, str]:
        if boot_ns <= 0:
            return t_rx_ns - self.latency_ns, "receiver"
        return v.clock.map(boot_ns, t_rx_ns), "boot"

    def _valid_position(self, lat: float, lon: float) -> bool:
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            self.refused += 1
            return False
        return True

    def _accuracy(self, v: _Vehicle, t_rx_ns: int):
        g = v.gps_raw
        if g is None or t_rx_ns - v.t_gps_raw_ns > self.gps_raw_max_age_ns:
            return None
        return g

    def _global_position_int(self, v: _Vehicle, msg, t_rx_ns: int, out) -> None:
        if self.fix_message != "global_position_int":
            return
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if not self._valid_position(lat, lon):
            return
        t_s, source = self._stamp_boot(v, msg.time_boot_ms * 1_000_000, t_rx_ns)
        g = self._accuracy(v, t_rx_ns)
        fix_type, valid, hdop, hacc, vacc, sacc, nsv = -1, True, 99.0, math.nan, math.nan, math.nan, -1
        if g is not None:
            fix_type = int(g.fix_type)
            valid = fix_type >= 3
            hdop, hacc, vacc, sacc, nsv = _gps_accuracy(g)
        fix = BeaconFix(
            t_sample_ns=t_s, beacon_id=-1, frame_id=msg.get_seq(), frame_version=2,
            time_source=source, t_rx_ns=t_rx_ns, timestamp_ms=int(msg.time_boot_ms),
            lat_deg=lat, lon_deg=lon, alt_msl_m=msg.alt * 1e-3,
            vel_enu_mps=(msg.vy * 0.01, msg.vx * 0.01, -msg.vz * 0.01), fix_type=fix_type,
            fix_valid=valid, hdop=hdop, h_acc_m=hacc, v_acc_m=vacc, s_acc_mps=sacc, num_sv=nsv,
            source=SOURCE, target_id=str(v.sysid))
        self._emit_fix(v, fix, t_rx_ns, out)

    def _gps_raw_int(self, v: _Vehicle, msg, t_rx_ns: int, out) -> None:
        v.gps_raw = msg
        v.t_gps_raw_ns = t_rx_ns
        if self.fix_message != "gps_raw_int":
            return
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if msg.fix_type < 2:
            return              # no position in it at all
        if not self._valid_position(lat, lon):
            return
        tu = int(msg.time_usec)
        if tu >= UNIX_TIME_MIN_US:
            t_s, source = tu * 1000, "gps"
        else:
            t_s, source = self._stamp_boot(v, tu * 1000, t_rx_ns)
        hdop, hacc, vacc, sacc, nsv = _gps_accuracy(msg)
        speed = msg.vel * 0.01 if msg.vel != _IDX_UNKNOWN else 0.0
        cog = math.radians(msg.cog * 0.01) if msg.cog != _IDX_UNKNOWN else 0.0
        hae = msg.alt_ellipsoid * 1e-3 if getattr(msg, "alt_ellipsoid", 0) else math.nan
        fix = BeaconFix(
            t_sample_ns=t_s, beacon_id=-1, frame_id=msg.get_seq(), frame_version=2,
            time_source=source, t_rx_ns=t_rx_ns, timestamp_ms=int(tu // 1000),
            lat_deg=lat, lon_deg=lon, alt_msl_m=msg.alt * 1e-3, alt_hae_m=hae,
            vel_enu_mps=(speed * math.sin(cog), speed * math.cos(cog), 0.0),
            fix_type=int(msg.fix_type), fix_valid=msg.fix_type >= 3, hdop=hdop, h_acc_m=hacc,
            v_acc_m=vacc, s_acc_mps=sacc, num_sv=nsv, source=SOURCE, target_id=str(v.sysid))
        self._emit_fix(v, fix, t_rx_ns, out)

    def _emit_fix(self, v: _Vehicle, fix: BeaconFix, t_rx_ns: int, out) -> None:
        out.fixes.append(fix)
        v.last_fix = fix
        v.t_last_fix_ns = t_rx_ns
        v.fixes += 1
        v.w_fixes += 1
        self.fixes_out += 1
        self._w_fixes += 1

    def _attitude_quaternion(self, v: _Vehicle, msg, t_rx_ns: int, out) -> None:
        q = [msg.q1, msg.q2, msg.q3, msg.q4]
        n = math.sqrt(sum(x * x for x in q))
        if not math.isfinite(n) or n < 0.5 or n > 1.5:
            self.refused += 1
            return
        q = [x / n for x in q]
        if q[0] < 0:
            q = [-x for x in q]
        v.t_quat_ns = t_rx_ns
        out.attitudes.append(BeaconAttitude(t_sample_ns=t_rx_ns, frame_id=msg.get_seq(),
                                            quat_wxyz=q, source=SOURCE, target_id=str(v.sysid)))

    def _attitude(self, v: _Vehicle, msg, t_rx_ns: int, out) -> None:
        if v.t_quat_ns and t_rx_ns - v.t_quat_ns < 2_000_000_000:
            return              # this system sends quaternions: those are used
        e = (msg.roll, msg.pitch, msg.yaw)
        if not all(math.isfinite(x) for x in e):
            self.refused += 1
            return
        out.attitudes.append(BeaconAttitude(t_sample_ns=t_rx_ns, frame_id=msg.get_seq(),
                                            quat_wxyz=euler_to_quat_wxyz(*e), source=SOURCE,
                                            target_id=str(v.sysid)))

    # -- statistics ------------------------------------------------------------------
    def link_stats(self, t_now_ns: int, port: str = "", port_open: bool = True) -> LinkStats:
        window_s = (t_now_ns - self._w_t0_ns) * 1e-9 if self._w_t0_ns else 0.0
        denom = self._w_msgs + self._w_lost
        st = LinkStats(
            t_sample_ns=t_now_ns, port=port, port_open=port_open,
            window_s=window_s if window_s > 0 else 1.0,
            frame_rate_hz=self._w_msgs / window_s if window_s > 0 else 0.0,
            fix_rate_hz=self._w_fixes / window_s if window_s > 0 else 0.0,
            loss_ratio=self._w_lost / denom if denom else math.nan,
            frames_ok=self.messages_ok, crc_errors=self.crc_errors,
            bytes_discarded=self.bytes_discarded, lost_frames=self.lost_total,
            age_last_frame_s=((t_now_ns - self.t_last_msg_ns) * 1e-9 if self.t_last_msg_ns
                              else math.nan),
            source=SOURCE, unknown_messages=self.unknown_messages, refused=self.refused)
        self._w_t0_ns, self._w_msgs, self._w_fixes, self._w_lost = t_now_ns, 0, 0, 0
        return st

    def targets(self, t_now_ns: int, window_s: float, max_age_s: float = 60.0) -> list[TargetInfo]:
        """One TargetInfo per system heard within max_age_s that sent a
        position or an autopilot heartbeat; resets the per-system windows."""
        out = []
        for v in self.vehicles.values():
            age = (t_now_ns - v.t_last_msg_ns) * 1e-9
            if age > max_age_s or not (v.kind or v.last_fix is not None):
                continue
            f = v.last_fix
            denom = v.w_msgs + v.w_lost
            out.append(TargetInfo(
                t_sample_ns=t_now_ns, source=SOURCE, target_id=str(v.sysid),
                kind=v.kind, state=v.state,
                lat_deg=f.lat_deg if f else math.nan, lon_deg=f.lon_deg if f else math.nan,
                alt_msl_m=f.alt_msl_m if f else math.nan,
                position_age_s=(t_now_ns - v.t_last_fix_ns) * 1e-9 if f else math.nan,
                age_s=age, msg_rate_hz=v.w_msgs / window_s if window_s > 0 else 0.0,
                fix_rate_hz=v.w_fixes / window_s if window_s > 0 else 0.0,
                messages=v.messages, lost=sum(c.lost for c in v.comps.values()),
                loss_ratio=v.w_lost / denom if denom else math.nan,
                h_acc_m=f.h_acc_m if f else math.nan))
            v.w_msgs = v.w_fixes = v.w_lost = 0
        return out


def _new_parser():
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    return p


def _gps_accuracy(g) -> tuple[float, float, float, float, int]:
    """(hdop, h_acc_m, v_acc_m, s_acc_mps, num_sv) of a GPS_RAW_INT; the
    accuracies are MAVLink 2 extensions (0 = unknown, also in MAVLink 1)."""
    hdop = g.eph * 0.01 if g.eph not in (_IDX_UNKNOWN, 0) else 99.0
    hacc = getattr(g, "h_acc", 0) * 1e-3 or math.nan
    vacc = getattr(g, "v_acc", 0) * 1e-3 or math.nan
    sacc = getattr(g, "vel_acc", 0) * 1e-3 or math.nan
    nsv = int(g.satellites_visible) if g.satellites_visible != 255 else -1
    return hdop, hacc, vacc, sacc, nsv


_HANDLERS = {
    "HEARTBEAT": MavlinkIngestCore._heartbeat,
    "GLOBAL_POSITION_INT": MavlinkIngestCore._global_position_int,
    "GPS_RAW_INT": MavlinkIngestCore._gps_raw_int,
    "ATTITUDE_QUATERNION": MavlinkIngestCore._attitude_quaternion,
    "ATTITUDE": MavlinkIngestCore._attitude,
}


class MavlinkWriter:
    """Encode MAVLink 2 messages from one system/component with a running
    sequence number (the simulator's and the tests' encoder):
    `w.msg("global_position_int", ...)` -> the frame's bytes."""

    def __init__(self, sysid: int, compid: int = 1, mavlink1: bool = False):
        self._buf = bytearray()
        self.mavlink1 = mavlink1
        self.mav = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        if mavlink1:
            from pymavlink.dialects.v10 import common as mavlink1_mod
            self.mav = mavlink1_mod.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, b: bytes) -> None:        # pymavlink's file interface
        self._buf += b

    def msg(self, name: str, *args) -> bytes:
        getattr(self.mav, f"{name}_send")(*args)
        b = bytes(self._buf)
        self._buf.clear()
        return b

