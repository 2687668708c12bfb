"""Radio ingest core (pure): bytes with their receive time in, bus messages out.

Used by the ingest service (serial port -> bus), by raw log replay (logged
frames -> the same path) and by the benchmarks. No I/O here.

Conversions happen once, at this boundary:
- NED velocity from the frame -> ENU;
- v2 frames: iTOW + the week from a reference clock -> t_gps_ns and the
  Unix sample time (time_source "gps"); v1 frames: sample time = arrival
  time (time_source "arrival"; the estimator subtracts its configured link
  latency);
- v1 saturated altitude -> NaN + alt_saturated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from common import gpstime
from common.codec.beacon import FIX_VALID_TYPES, NO_BEACON_ID, BeaconFrame, FrameDecoder
from common.messages import BeaconAttitude, BeaconFix, LinkStats, RawFrame


@dataclass
class RadioOutput:
    raw: list[RawFrame]
    fixes: list[BeaconFix]
    attitudes: list[BeaconAttitude]


class BeaconOutput:
    """RadioIngestCore.feed's output: the fixes built at once, the raw frames
    and attitudes (RadioOutput's other two lists) built when first read, so
    the ingest service puts a fix before it spends anything on the others."""

    __slots__ = ("fixes", "_t_rx_ns", "_frames", "_att_frames", "_raw", "_attitudes")

    def __init__(self, t_rx_ns: int, frames: list, att_frames: list, fixes: list):
        self.fixes = fixes
        self._t_rx_ns = t_rx_ns
        self._frames = frames            # every intact frame: one RawFrame each
        self._att_frames = att_frames    # the frames that give an attitude
        self._raw = None
        self._attitudes = None

    @property
    def raw(self) -> list[RawFrame]:
        if self._raw is None:
            t = self._t_rx_ns
            self._raw = [RawFrame(t_sample_ns=t, frame=f.raw, frame_version=f.version)
                         for f in self._frames]
        return self._raw

    @property
    def attitudes(self) -> list[BeaconAttitude]:
        if self._attitudes is None:
            t = self._t_rx_ns
            self._attitudes = [BeaconAttitude(
                t_sample_ns=t, beacon_id=f.beacon_id, frame_id=f.frame_id,
                quat_wxyz=list(f.quat_wxyz), source="mrs",
                target_id=str(f.beacon_id) if f.beacon_id != NO_BEACON_ID else "")
                for f in self._att_frames]
        return self._attitudes


_NO_OUTPUT_FRAMES: list = []


_new = object.__new__
_GPS_TO_UNIX_NS = gpstime.GPS_EPOCH_UNIX_S * 1_000_000_000


def frame_to_fix(f: BeaconFrame, t_rx_ns: int, t_ref_unix_ns: int,
                 leap_s: int = gpstime.LEAP_SECONDS_DEFAULT) -> BeaconFix:
    """Convert a decoded fresh frame to a BeaconFix message.

    The fix's slots are filled in place rather than through the dataclass's
    keyword __init__ (one function less per fix on the ingest's path to its
    put, where every first touch after a wake-up costs); tests/test_radio_stream.py
    checks it is the message the keyword constructor builds, every field."""
    vn, ve, vd = f.vel_ned_mps
    m = _new(BeaconFix)
    if f.version >= 2:
        t_gps_ns = gpstime.itow_to_gps_ns(f.itow_ms, t_ref_unix_ns, leap_s)
        m.t_sample_ns = t_gps_ns + _GPS_TO_UNIX_NS - leap_s * 1_000_000_000   # gps_ns_to_unix_ns
        m.time_source = "gps"
    else:
        t_gps_ns = -1
        m.t_sample_ns = t_rx_ns
        m.time_source = "arrival"
    bid = f.beacon_id
    m.seq = 0
    m.t_pub_ns = 0
    m.beacon_id = bid
    m.frame_id = f.frame_id
    m.frame_version = f.version
    m.t_rx_ns = t_rx_ns
    m.t_gps_ns = t_gps_ns
    m.timestamp_ms = f.timestamp_ms
    m.lat_deg = f.lat_deg
    m.lon_deg = f.lon_deg
    m.alt_msl_m = f.alt_msl_m
    m.alt_hae_m = f.alt_hae_m
    m.alt_saturated = f.alt_saturated
    m.vel_enu_mps = (ve, vn, -vd)
    fix_type = m.fix_type = f.fix_type
    m.fix_valid = fix_type in FIX_VALID_TYPES and f.gnss_fix_ok     # BeaconFrame.fix_valid, inline
    m.hdop = f.hdop
    m.h_acc_m = f.h_acc_m
    m.v_acc_m = f.v_acc_m
    m.s_acc_mps = f.s_acc_mps
    m.num_sv = f.num_sv
    m.source = "mrs"
    m.target_id = str(bid) if bid != NO_BEACON_ID else ""
    m.target_name = ""
    return m


class RadioIngestCore:
    """Decoder + message conversion + link statistics for one radio stream.

    beacon_id: only frames of this id are turned into fixes/attitude
    (-1: every beacon; v1 frames, which carry no id, always pass)."""

    def __init__(self, beacon_id: int = NO_BEACON_ID, leap_s: int = gpstime.LEAP_SECONDS_DEFAULT):
        self.decoder = FrameDecoder()
        self.beacon_id = beacon_id
        self.leap_s = leap_s
        self.frames_other_beacon = 0
        self.fixes_out = 0
        self.duplicates_dropped = 0
        self.t_last_frame_ns = 0
        # window for rates
        self._w_t0_ns = 0
        self._w_frames = 0
        self._w_fixes = 0
        self._w_lost0 = 0

    def feed(self, t_rx_ns: int, chunk: bytes, t_ref_unix_ns: int | None = None) -> BeaconOutput:
        """Decode `chunk` received at `t_rx_ns`. `t_ref_unix_ns` is the clock
        that resolves the GPS week (default: t_rx_ns; on replay, log time).
        The output's raw frames and attitudes are built when first read."""
        frames = self.decoder.feed(chunk)
        if not frames:
            return BeaconOutput(t_rx_ns, _NO_OUTPUT_FRAMES, _NO_OUTPUT_FRAMES, [])
        ref = t_rx_ns if t_ref_unix_ns is None else t_ref_unix_ns
        self.t_last_frame_ns = t_rx_ns
        want = self.beacon_id
        att: list = []
        fixes: list[BeaconFix] = []
        for f in frames:
            self._w_frames += 1
            if want != NO_BEACON_ID and f.beacon_id != NO_BEACON_ID and f.beacon_id != want:
                self.frames_other_beacon += 1
                continue
            if f.duplicate:
                self.duplicates_dropped += 1
                continue
            att.append(f)
            if f.gps_fresh:
                fixes.append(frame_to_fix(f, t_rx_ns, ref, self.leap_s))
                self.fixes_out += 1
                self._w_fixes += 1
        return BeaconOutput(t_rx_ns, frames, att, fixes)

    def link_stats(self, t_now_ns: int, port: str = "", port_open: bool = True) -> LinkStats:
        """Statistics since the previous call (rates) and since start (counters)."""
        d = self.decoder
        tot = d.totals()
        window_s = (t_now_ns - self._w_t0_ns) * 1e-9 if self._w_t0_ns else 0.0
        lost_w = tot.lost_frames - self._w_lost0
        denom = self._w_frames + lost_w
        stats = LinkStats(
            t_sample_ns=t_now_ns, port=port, port_open=port_open,
            window_s=max(window_s, 1e-9) if window_s else 1.0,
            frame_rate_hz=self._w_frames / window_s if window_s > 0 else 0.0,
            fix_rate_hz=self._w_fixes / window_s if window_s > 0 else 0.0,
            loss_ratio=(lost_w / denom) if denom > 0 else float("nan"),
            frames_ok=d.frames_ok, crc_errors=d.crc_errors, bytes_discarded=d.bytes_discarded,
            lost_frames=tot.lost_frames, duplicates=tot.duplicates, late_frames=tot.late_frames,
            reboots=tot.reboots, frames_other_beacon=self.frames_other_beacon,
            age_last_frame_s=((t_now_ns - self.t_last_frame_ns) * 1e-9
                              if self.t_last_frame_ns else float("nan")),
        )
        self._w_t0_ns = t_now_ns
        self._w_frames = 0
        self._w_fixes = 0
        self._w_lost0 = tot.lost_frames
        return stats


def now_ns() -> int:
    return time.time_ns()
