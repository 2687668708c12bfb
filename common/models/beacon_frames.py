"""The beacon's frames in scenario time (pure: no I/O): trajectory, GPS error
model and radio link model stepped with an explicit time; `due(t)` returns the
byte chunks whose write time has come, paced to the baud rate; `truth(t)` the
ground truth. The simulator (services/sim/beacon.py) writes them to a pty;
the tracking bench and tests use the same generator."""

from __future__ import annotations

import heapq
import math

import numpy as np

from common import gpstime
from common import messages as M
from common.models.truth import truth_state
from common.codec.beacon import encode_v1, encode_v2
from common.models.radio_link import SerialPacer, earliest_event_s

BOOT_MS = 12_345  # the beacon's millis() when the scenario starts


class BeaconSim:
    """Frame generation + link, in scenario time (no I/O): `due(t)` returns
    the byte chunks whose write time has come; `truth(t)` the truth message."""

    def __init__(self, scenario, t0_unix_ns: int, baud: int):
        self.sc = scenario
        self.t0_unix_ns = t0_unix_ns
        self.site = scenario.site_obj
        self.traj = scenario.make_trajectory()
        self.gps = scenario.make_gps()
        self.link = scenario.make_link()
        self.pacer = SerialPacer(baud)
        self.frames_t, self.frames_fresh, self.frames_fix = scenario.frames.schedule(
            scenario.duration_s + 3600.0)
        self.k = 0
        self.heap: list = []  # (t_write_s, seq, bytes)
        self._n = 0
        self.fix_cache: dict[int, object] = {}
        self.last_bias = (math.nan, math.nan, math.nan)
        self.frames_sent = 0

    def _fix(self, idx: int):
        f = self.fix_cache.get(idx)
        if f is None:
            t_fix = idx / 10.0
            st = self.traj.state(t_fix)
            f = self.gps.fix(t_fix, st.pos_enu_m, st.vel_enu_mps)
            self.fix_cache = {idx: f}  # only the latest is ever repeated
        return f

    def _frame(self, j: int) -> bytes:
        fr = self.sc.frames
        t = float(self.frames_t[j])
        fresh = bool(self.frames_fresh[j])
        idx = int(self.frames_fix[j])
        q = np.asarray(self.traj.attitude_quat(t), dtype=float).reshape(4)
        if q[0] < 0:
            q = -q
        ts_ms = BOOT_MS + int(round(t * 1000.0))
        if idx < 0 and fr.firmware == "original":
            # no NAV-PVT yet: the original sends its zero-initialised GPS data (fix type 0)
            lat, lon, hae, vel, hdop, fix_type, ok, hacc, vacc, sacc, nsv = (
                0.0, 0.0, self.site.geoid_sep_m, (0.0, 0.0, 0.0), 0.0, 0, False, 0.0, 0.0, 0.0, 0)
            itow = 0
        elif idx < 0:
            # no fix yet: a frame with no fix (fix type 0)
            lat, lon, hae, vel, hdop, fix_type, ok, hacc, vacc, sacc, nsv = (
                self.site.lat_deg, self.site.lon_deg, self.site.alt_hae_m, (0.0, 0.0, 0.0), 99.0,
                0, False, 50.0, 80.0, 5.0, 0)
            itow = 0
        else:
            f = self._fix(idx)
            self.last_bias = tuple(float(x) for x in f.bias_enu_m)
            lat, lon, hae = (float(x) for x in self.site.enu_to_geodetic(f.pos_enu_m))
            v = f.vel_enu_mps
            vel = (float(v[1]), float(v[0]), -float(v[2]))  # NED
            hdop, fix_type, ok = float(f.hdop), int(f.fix_type), bool(f.gnss_fix_ok)
            hacc, vacc, sacc, nsv = float(f.h_acc_m), float(f.v_acc_m), float(f.s_acc_mps), int(f.num_sv)
            t_fix_unix_ns = self.t0_unix_ns + int(round(idx / 10.0 * 1e9))
            itow = gpstime.gps_ns_to_itow_ms(gpstime.unix_ns_to_gps_ns(t_fix_unix_ns))
        msl = hae - self.site.geoid_sep_m
        if fr.version == 1:
            return encode_v1(frame_id=j, timestamp_ms=ts_ms, lat_deg=lat, lon_deg=lon, alt_msl_m=msl,
                             vel_ned_mps=vel, quat_xyz=(q[1], q[2], q[3]), fix_type=fix_type,
                             hdop=hdop, gps_fresh=fresh, h_acc_m=hacc,
                             quantise="original" if fr.firmware == "original" else "ours")
        return encode_v2(beacon_id=fr.beacon_id, frame_id=j, timestamp_ms=ts_ms, itow_ms=itow,
                         lat_deg=lat, lon_deg=lon, alt_hae_m=hae, alt_msl_m=msl, vel_ned_mps=vel,
                         h_acc_m=hacc, v_acc_m=vacc, s_acc_mps=sacc, quat_xyz=(q[1], q[2], q[3]),
                         fix_type=fix_type, gnss_fix_ok=ok, gps_fresh=fresh, hdop=hdop, num_sv=nsv)

    def advance(self, t_s: float) -> None:
        """Generate (and pass through the link) every frame sent up to t_s."""
        while self.k < len(self.frames_t) and self.frames_t[self.k] <= t_s:
            j = self.k
            self.k += 1
            data = self._frame(j)
            self.frames_sent += 1
            for t_arr, b in self.link.transmit(float(self.frames_t[j]), data):
                self._n += 1
                heapq.heappush(self.heap, (t_arr, self._n, b))

    def due(self, t_s: float) -> list[tuple[float, bytes]]:
        """Chunks to write now, paced to the baud rate: (t_write_end_s, bytes)."""
        out = []
        while self.heap and self.heap[0][0] <= t_s:
            t_arr, _, b = heapq.heappop(self.heap)
            start, end = self.pacer.schedule(t_arr, len(b))
            out.append((end, b))
        return out

    def next_event_s(self) -> float:
        return earliest_event_s(self.frames_t[self.k] if self.k < len(self.frames_t) else math.inf, self.heap)

    def truth(self, t_s: float) -> M.TruthState:
        st = self.traj.state(t_s)
        return truth_state(self.site, self.t0_unix_ns, t_s, st.pos_enu_m, st.vel_enu_mps,
                           st.acc_enu_mps2, self.last_bias, self.sc.name,
                           quat_wxyz=self.traj.attitude_quat(t_s))
