"""An autopilot's MAVLink telemetry radio: two vehicles from a scenario.

A thin real-time shell over the pure model cores, like the beacon
simulator: vehicle 1 (system id [source] system_id) flies the scenario's
trajectory with the scenario's GPS error model; vehicle 2 (system id + 1,
with [source] second_vehicle) flies the same trajectory turned 120 degrees
about the ground station, with its own GPS errors, on the same link. Each
sends, as ArduPilot or PX4 does over a telemetry radio (pymavlink encodes,
MAVLink 2):

    GLOBAL_POSITION_INT   at [source] rate_hz (5 Hz default): the fused
                          position (the GPS model's fix), time_boot_ms
    GPS_RAW_INT           2 Hz: the raw fix with time_usec in UNIX time,
                          h_acc / v_acc / vel_acc from the GPS model,
                          eph = HDOP x 100
    ATTITUDE_QUATERNION   10 Hz (vehicle 1); ATTITUDE (Euler) 10 Hz (vehicle 2)
    HEARTBEAT             1 Hz (vehicle 1 a fixed-wing ArduPilot, vehicle 2 a PX4 quadrotor)

Every message passes through the scenario's radio link model (latency,
jitter, loss, bursts, duplicates, corrupted bytes) and is paced to the
radio's baud rate ([source] baud, 57600). Ground truth of vehicle 1 (the
one to follow) is published on sim/truth.

Output: a pty pair ("mavlink pty: <path>", the path ingest opens with
source = "mavlink"), --device, or --udp HOST:PORT (datagrams to an ingest
listening with port = "udpin:HOST:PORT").
"""

from __future__ import annotations

import argparse
import heapq
import logging
import math
import os
import socket
import sys
import threading
import time

import numpy as np

from common import messages as M
from common import topics as T
from common.links import parse_host_port
from common.models.gps_error import GpsErrorModel
from common.models.radio_link import SerialPacer
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import install_stop_handlers, setup_logging
from services.sim.shell import add_sim_arguments, join_bus, open_port

log = logging.getLogger("sim-mavlink")

BOOT_S = (73.2, 412.9)         # each autopilot's time since boot when the scenario starts
GPS_RAW_RATE_HZ = 2.0
ATTITUDE_RATE_HZ = 10.0
HEARTBEAT_RATE_HZ = 1.0
SECOND_VEHICLE_TURN_RAD = math.radians(120.0)
SECOND_VEHICLE_SEED = 1000


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set source.rate_hz=10")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to run (default: the scenario's duration)")
    p.add_argument("--udp", metavar="HOST:PORT", help="send UDP datagrams here instead of a pty")
    add_sim_arguments(p)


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
        t = self._next[0][0] if self._next else math.inf
        if self.heap:
            t = min(t, self.heap[0][0])
        return float(t)

    def truth(self, t_s: float) -> M.TruthState:
        v = self.vehicles[0]
        pos, vel, acc = v.truth(t_s)
        lat, lon, hae = self.site.enu_to_geodetic(pos)
        return M.TruthState(
            t_sample_ns=self.t0_unix_ns + int(round(t_s * 1e9)), pos_enu_m=tuple(float(x) for x in pos),
            vel_enu_mps=tuple(float(x) for x in vel), acc_enu_mps2=tuple(float(x) for x in acc),
            lat_deg=float(lat), lon_deg=float(lon), alt_hae_m=float(hae),
            gps_bias_enu_m=v.last_bias, scenario=self.sc.name)


def _i16(x: float) -> int:
    return max(-32767, min(32767, int(round(x))))


def main(args) -> int:
    setup_logging("sim-mavlink", args.log_level)
    try:
        scenario = load_scenario(args.scenario, args.set)
        udp = parse_host_port(args.udp, "--udp") if args.udp else None
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    duration = args.duration if args.duration is not None else scenario.duration_s
    stop = threading.Event()
    install_stop_handlers(stop)
    fd = sock = None
    try:
        if udp is None:
            fd, _path = open_port(args, "mavlink")
        else:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            print(f"mavlink udp: {args.udp}", flush=True)
        sb = join_bus(args, "sim-mavlink", stop)
    except (OSError, ValueError) as e:
        log.error("%s", e)
        return 2
    if sb is None:
        return 0
    bus, status = sb.bus, sb.status
    pub_truth = bus.publisher(T.SIM_TRUTH)
    t0_mono = time.monotonic()
    sim = MavlinkSim(scenario, time.time_ns(), None if udp is None else 10_000_000)
    log.info("scenario %s: %d vehicle(s), GLOBAL_POSITION_INT at %g Hz, %.0f s", scenario.name,
             len(sim.vehicles), sim.rate_hz, duration)
    truth_dt = 1.0 / scenario.truth_rate_hz
    t_truth = 0.0
    dropped = 0
    pending: list[tuple[float, bytes]] = []
    try:
        while not stop.is_set():
            t = time.monotonic() - t0_mono
            if t >= duration:
                break
            sim.advance(t)
            pending += sim.due(t)
            while pending and pending[0][0] <= t + 0.0005:
                _, b = pending.pop(0)
                try:
                    if sock is not None:
                        sock.sendto(b, udp)
                    else:
                        os.write(fd, b)
                except OSError:      # nobody reading (pty full, UDP refused): the radio talks to the air
                    dropped += len(b)
            if fd is not None:
                try:
                    os.read(fd, 4096)     # a GCS heartbeat from ingest: read and ignore
                except OSError:
                    pass
            while t_truth <= t:
                pub_truth.put(sim.truth(t_truth))
                t_truth += truth_dt
            nxt = min(sim.next_event_s(), t_truth, pending[0][0] if pending else math.inf)
            wait = nxt - (time.monotonic() - t0_mono)
            if wait > 0:
                stop.wait(min(wait, 0.05))
            st = sim.link.stats
            status.counters.update(messages_generated=sim.sent, bytes_dropped_no_reader=dropped,
                                   **{f"link_{k}": int(v) for k, v in vars(st).items()
                                      if isinstance(v, (int, np.integer))})
    finally:
        stop.set()
        sb.close()
        if fd is not None:
            os.close(fd)
        if sock is not None:
            sock.close()
    log.info("done: %d messages generated", sim.sent)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
