"""The beacon radio on a serial port: v1/v2 telemetry frames from a scenario.

A thin real-time shell over the pure model cores (common/models/): the
scenario's trajectory, GPS error model and radio link model, all stepped
with scenario time = seconds since this process started. Frames follow the
scenario's [frames] (our firmware: one per 100 ms, or attitude frames at
~112 Hz with the first after each new fix fresh; the original firmware: its
two streams sharing one frame-id counter, attitude frames at ~112 Hz and
fresh frames every 100 ms, truncated as it truncates, HDOP from hAcc); v2
frames carry GPS time (iTOW from this host's clock).
The radio link model adds latency, jitter, random and burst loss,
duplicates, late frames and corrupted bytes; writes are paced to the baud
rate (a pty does not pace itself). Ground truth is published on sim/truth
at the scenario's truth rate (>= 100 Hz), with the GPS bias so benchmarks
can report the GPS floor.

Output: a pty pair; prints "beacon pty: <path>" (the path ingest opens), or
writes to --device. If nothing reads the pty the bytes are dropped, as a
radio with nobody listening would.
"""

from __future__ import annotations

import argparse
import heapq
import logging
import math
import os
import sys
import threading
import time

import numpy as np

from common import gpstime
from common import messages as M
from common import topics as T
from common.codec.beacon import encode_v1, encode_v2
from common.models.radio_link import SerialPacer
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import install_stop_handlers, setup_logging
from services.sim.shell import add_sim_arguments, start_sim

log = logging.getLogger("sim-beacon")

BAUD_DEFAULT = 230400
BOOT_MS = 12_345  # the beacon's millis() when the scenario starts


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set frames.version=1")
    p.add_argument("--baud", type=int, default=BAUD_DEFAULT, help="pacing baud rate (default 230400)")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to run (default: the scenario's duration)")
    add_sim_arguments(p)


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
        nxt = self.frames_t[self.k] if self.k < len(self.frames_t) else math.inf
        if self.heap:
            nxt = min(nxt, self.heap[0][0])
        return float(nxt)

    def truth(self, t_s: float) -> M.TruthState:
        st = self.traj.state(t_s)
        pos = np.asarray(st.pos_enu_m, dtype=float).reshape(3)
        lat, lon, hae = self.site.enu_to_geodetic(pos)
        return M.TruthState(
            t_sample_ns=self.t0_unix_ns + int(round(t_s * 1e9)),
            pos_enu_m=tuple(float(x) for x in pos),
            vel_enu_mps=tuple(float(x) for x in np.asarray(st.vel_enu_mps).reshape(3)),
            acc_enu_mps2=tuple(float(x) for x in np.asarray(st.acc_enu_mps2).reshape(3)),
            lat_deg=float(lat), lon_deg=float(lon), alt_hae_m=float(hae),
            gps_bias_enu_m=self.last_bias, scenario=self.sc.name,
            quat_wxyz=[float(x) for x in np.asarray(self.traj.attitude_quat(t_s)).reshape(4)])


def main(args) -> int:
    setup_logging("sim-beacon", args.log_level)
    try:
        scenario = load_scenario(args.scenario, args.set)
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    duration = args.duration if args.duration is not None else scenario.duration_s
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        started = start_sim(args, "beacon", stop)
    except (OSError, ValueError) as e:
        log.error("%s", e)
        return 2
    if started is None:
        return 0
    fd, sb = started
    bus, status = sb.bus, sb.status
    pub_truth = bus.publisher(T.SIM_TRUTH)
    t0_mono = time.monotonic()
    sim = BeaconSim(scenario, time.time_ns(), args.baud)
    log.info("scenario %s: %s frames v%d %s, %.0f s", scenario.name, scenario.frames.pattern,
             scenario.frames.version, scenario.trajectory.kind, duration)
    truth_dt = 1.0 / scenario.truth_rate_hz
    t_truth = 0.0
    bytes_dropped = 0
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
                    os.write(fd, b)
                except BlockingIOError:
                    bytes_dropped += len(b)  # nobody reading: the radio talks to the air
                except OSError as e:
                    log.debug("write failed: %s", e)
                    bytes_dropped += len(b)
            while t_truth <= t:
                pub_truth.put(sim.truth(t_truth))
                t_truth += truth_dt
            nxt = min(sim.next_event_s(), t_truth, pending[0][0] if pending else math.inf)
            wait = nxt - (time.monotonic() - t0_mono)
            if wait > 0:
                stop.wait(min(wait, 0.05))
            st = sim.link.stats
            status.counters.update(frames_generated=sim.frames_sent, bytes_dropped_no_reader=bytes_dropped,
                                   **{f"link_{k}": int(v) for k, v in vars(st).items()
                                      if isinstance(v, (int, np.integer))})
    finally:
        stop.set()
        sb.close()
        os.close(fd)
    log.info("done: %d frames generated", sim.frames_sent)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
