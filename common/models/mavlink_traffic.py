"""The autopilots' MAVLink stream, in scenario time (pure: no I/O): the
followed vehicle and an optional second one, their GPS, attitude and
heartbeat messages through the radio link model, paced to the baud rate, as
the chunks to write; `truth(t)` the followed vehicle's ground truth. The
simulator (services/sim/mavlink.py) writes them to a pty or UDP; the
benchmarks and tests use the same generator. pymavlink is imported when a
vehicle is made."""

from __future__ import annotations

import heapq
import math

import numpy as np

from common import messages as M
from common.models.truth import truth_state
from common.models.gps_error import GpsErrorModel
from common.models.radio_link import SerialPacer, earliest_event_s

BOOT_S = (73.2, 412.9)         # each autopilot's time since boot when the scenario starts
GPS_RAW_RATE_HZ = 2.0
ATTITUDE_RATE_HZ = 10.0
HEARTBEAT_RATE_HZ = 1.0
SECOND_VEHICLE_TURN_RAD = math.radians(120.0)
SECOND_VEHICLE_SEED = 1000


class _Vehicle:
    def __init__(self, sysid: int, traj, gps: GpsErrorModel, turn_rad: float, boot_s: float,
                 quaternion: bool, mav_type: int, autopilot: int):
        self.sysid = sysid
        self.traj = traj
        self.gps = gps
        self.c, self.s = math.cos(turn_rad), math.sin(turn_rad)
        self.boot_s = boot_s
        self.quaternion = quaternion
        self.mav_type = mav_type
        self.autopilot = autopilot
        from common.codec.mavlink_source import MavlinkWriter   # pymavlink: loaded when a sim runs
        self.w = MavlinkWriter(sysid, 1)
        self.last_fix = None
        self.last_bias = (math.nan, math.nan, math.nan)

    def _turn(self, v) -> np.ndarray:
        v = np.asarray(v, dtype=float).reshape(3)
        return np.array([self.c * v[0] - self.s * v[1], self.s * v[0] + self.c * v[1], v[2]])

    def truth(self, t: float):
        st = self.traj.state(t)
        return self._turn(st.pos_enu_m), self._turn(st.vel_enu_mps), self._turn(st.acc_enu_mps2)

    def fix(self, t: float):
        """The GPS model's fix at the latest GPS epoch <= t."""
        k = int(math.floor(t * self.gps.cfg.rate_hz + 1e-9))
        t_fix = k / self.gps.cfg.rate_hz
        if self.last_fix is None or self.last_fix.index != k:
            pos, vel, _ = self.truth(t_fix)
            self.last_fix = self.gps.fix(t_fix, pos, vel)
            self.last_bias = tuple(float(x) for x in self.last_fix.bias_enu_m)
        return self.last_fix


class MavlinkSim:
    """Message generation + link, in scenario time (no I/O): `advance(t)`
    generates what was sent up to t, `due(t)` the chunks to write now."""

    def __init__(self, scenario, t0_unix_ns: int, baud: int | None = None):
        from pymavlink.dialects.v20 import common as m2
        self._m2 = m2
        self.sc = scenario
        src = scenario.source
        self.t0_unix_ns = t0_unix_ns
        self.site = scenario.site_obj
        self.rate_hz = src.rate_hz
        self.link = scenario.make_link()
        self.pacer = SerialPacer(baud or src.baud)
        self.vehicles = [_Vehicle(src.system_id, scenario.make_trajectory(), scenario.make_gps(), 0.0,
                                  BOOT_S[0], True, m2.MAV_TYPE_FIXED_WING, m2.MAV_AUTOPILOT_ARDUPILOTMEGA)]
        if src.second_vehicle:
            self.vehicles.append(_Vehicle(
                src.system_id + 1, scenario.make_trajectory(),
                GpsErrorModel(scenario.gps, seed=scenario.seed + SECOND_VEHICLE_SEED),
                SECOND_VEHICLE_TURN_RAD, BOOT_S[1], False, m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4))
        # (t_send, order, vehicle index, kind): each stream's next send time
        self._next: list = []
        for i, _v in enumerate(self.vehicles):
            off = 0.013 * i
            for kind, rate in (("gpi", self.rate_hz), ("gps", GPS_RAW_RATE_HZ),
                               ("att", ATTITUDE_RATE_HZ), ("hb", HEARTBEAT_RATE_HZ)):
                heapq.heappush(self._next, (off + 0.5 / rate, len(self._next), i, kind, rate))
        self.heap: list = []
        self._n = 0
        self._t_last_arr = 0.0
        self.sent = 0

    def _message(self, v: _Vehicle, kind: str, t: float) -> bytes:
        m2 = self._m2
        boot_ms = int(round((v.boot_s + t) * 1000.0))
        if kind == "hb":
            return v.w.msg("heartbeat", v.mav_type, v.autopilot,
                           m2.MAV_MODE_FLAG_SAFETY_ARMED | m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                           m2.MAV_STATE_ACTIVE)
        if kind == "att":
            q = np.asarray(v.traj.attitude_quat(t), dtype=float).reshape(4)
            if v.c != 1.0:      # the turned vehicle: yaw turned by the same angle (ENU turn = -NED yaw)
                h = -SECOND_VEHICLE_TURN_RAD / 2
                qz = np.array([math.cos(h), 0.0, 0.0, math.sin(h)])
                w1, x1, y1, z1 = qz
                w2, x2, y2, z2 = q
                q = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                              w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
            if v.quaternion:
                return v.w.msg("attitude_quaternion", boot_ms, *(float(x) for x in q), 0.0, 0.0, 0.0)
            w, x, y, z = (float(a) for a in q)
            roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            return v.w.msg("attitude", boot_ms, roll, pitch, yaw, 0.0, 0.0, 0.0)
        f = v.fix(t)
        lat, lon, hae = (float(x) for x in self.site.enu_to_geodetic(f.pos_enu_m))
        msl = hae - self.site.geoid_sep_m
        ve, vn, vu = (float(x) for x in f.vel_enu_mps)
        if kind == "gpi":
            hdg = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000
            return v.w.msg("global_position_int", boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                           int(round(msl * 1000)), int(round((msl - self.site.alt_hae_m
                                                              + self.site.geoid_sep_m) * 1000)),
                           _i16(vn * 100), _i16(ve * 100), _i16(-vu * 100), hdg)
        # GPS_RAW_INT: the epoch's own UNIX time
        t_fix_us = (self.t0_unix_ns + int(round(f.t_s * 1e9))) // 1000
        speed = math.hypot(ve, vn)
        cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000
        fix_type = 3 if f.gnss_fix_ok else 1
        return v.w.msg("gps_raw_int", t_fix_us, fix_type, int(round(lat * 1e7)), int(round(lon * 1e7)),
                       int(round(msl * 1000)), min(65534, int(round(f.hdop * 100))),
                       min(65534, int(round(f.hdop * 150))), min(65534, int(round(speed * 100))), cog,
                       int(f.num_sv), int(round(hae * 1000)), int(round(f.h_acc_m * 1000)),
                       int(round(f.v_acc_m * 1000)), int(round(f.s_acc_mps * 1000)), 0, 0)

    def advance(self, t_s: float) -> None:
        nxt = self._next
        while nxt and nxt[0][0] <= t_s:
            t, order, i, kind, rate = heapq.heappop(nxt)
            data = self._message(self.vehicles[i], kind, t)
            self.sent += 1
            for t_arr, b in self.link.transmit(t, data):
                t_arr = max(t_arr, self._t_last_arr)   # a telemetry radio is a FIFO: no reordering
                self._t_last_arr = t_arr
                self._n += 1
                heapq.heappush(self.heap, (t_arr, self._n, b))
            heapq.heappush(nxt, (t + 1.0 / rate, order, i, kind, rate))

    def due(self, t_s: float) -> list[tuple[float, bytes]]:
        out = []
        while self.heap and self.heap[0][0] <= t_s:
            t_arr, _, b = heapq.heappop(self.heap)
            _start, end = self.pacer.schedule(t_arr, len(b))
            out.append((end, b))
        return out

    def next_event_s(self) -> float:
        return earliest_event_s(self._next[0][0] if self._next else math.inf, self.heap)

    def truth(self, t_s: float) -> M.TruthState:
        v = self.vehicles[0]
        pos, vel, acc = v.truth(t_s)
        return truth_state(self.site, self.t0_unix_ns, t_s, pos, vel, acc, v.last_bias, self.sc.name)


def _i16(x: float) -> int:
    return max(-32767, min(32767, int(round(x))))
