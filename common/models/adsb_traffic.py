"""The ADS-B traffic a receiver hears, in scenario time (pure: no I/O): the
followed aircraft and the scenario's others, their squitters (position,
velocity, identification, operational status) through the radio link model,
as the (time, Beast bytes, SBS line) a receiver would serve; `truth(t)` the
followed aircraft's ground truth. The simulator (services/sim/adsb.py)
serves them on TCP; the benchmarks and tests use the same generator. The
Mode S codec (pyModeS) is imported when a squitter is first made."""

from __future__ import annotations

import heapq
import math

import numpy as np

from common import messages as M
from common.models.truth import truth_state
from common.models.gps_error import GpsErrorModel
from common.models.radio_link import earliest_event_s

IDENT_PERIOD_S = 5.0
STATUS_PERIOD_S = 2.5
NAC_P = 9
FOLLOWED_ICAO = "4ca001"
FOLLOWED_CALLSIGN = "TRK001"
OTHER_CALLSIGNS = ("KLM1023", "EZY85MH", "DLH4AB", "BAW12", "RYR7TQ", "AFR90", "SAS31", "TAP5")
QNH_SIM_HPA = 1013.25
FT_M = 0.3048


def _beast_encode(payload: bytes, ticks: int) -> bytes:
    from common.codec.adsb import beast_encode
    return beast_encode(payload, ticks)


def msl_to_pressure_altitude_ft(msl_m: float, qnh_hpa: float = QNH_SIM_HPA) -> float:
    """ISA: height above MSL with the area's QNH -> pressure altitude (ft)."""
    p = qnh_hpa * (1.0 - msl_m / 44330.77) ** 5.25588
    return 44330.77 * (1.0 - (p / 1013.25) ** (1.0 / 5.25588)) / FT_M


class _Aircraft:
    def __init__(self, icao, callsign, traj, gps, turn_rad, push_out_m, up_m):
        self.icao, self.callsign = icao, callsign
        self.traj, self.gps = traj, gps
        self.c, self.s = math.cos(turn_rad), math.sin(turn_rad)
        self.push_out_m, self.up_m = push_out_m, up_m
        self.odd = False
        self.last_fix = None
        self.last_bias = (math.nan, math.nan, math.nan)

    def _map(self, v, is_pos: bool):
        v = np.asarray(v, dtype=float).reshape(3)
        w = np.array([self.c * v[0] - self.s * v[1], self.s * v[0] + self.c * v[1], v[2]])
        if is_pos and (self.push_out_m or self.up_m):
            h = math.hypot(w[0], w[1]) or 1.0
            w = w + np.array([w[0] / h * self.push_out_m, w[1] / h * self.push_out_m, self.up_m])
        return w

    def truth(self, t):
        st = self.traj.state(t)
        return self._map(st.pos_enu_m, True), self._map(st.vel_enu_mps, False), self._map(st.acc_enu_mps2, False)

    def fix(self, t):
        k = int(math.floor(t * self.gps.cfg.rate_hz + 1e-9))
        if self.last_fix is None or self.last_fix.index != k:
            t_fix = k / self.gps.cfg.rate_hz
            pos, vel, _ = self.truth(t_fix)
            self.last_fix = self.gps.fix(t_fix, pos, vel)
            self.last_bias = tuple(float(x) for x in self.last_fix.bias_enu_m)
        return self.last_fix


class AdsbSim:
    """Squitter generation + link, in scenario time (no I/O): `advance(t)`
    generates what was sent up to t; `due(t)` the (t, Beast bytes, SBS bytes) to serve."""

    def __init__(self, scenario, t0_unix_ns: int):
        self.sc = scenario
        self.t0_unix_ns = t0_unix_ns
        self.site = scenario.site_obj
        self.rate_hz = scenario.source.rate_hz
        self.link = scenario.make_link()
        n_other = scenario.source.other_aircraft
        self.aircraft = [_Aircraft(FOLLOWED_ICAO, FOLLOWED_CALLSIGN, scenario.make_trajectory(),
                                   scenario.make_gps(), 0.0, 0.0, 0.0)]
        for k in range(n_other):
            self.aircraft.append(_Aircraft(
                f"4ca{0x101 + k:03x}", OTHER_CALLSIGNS[k % len(OTHER_CALLSIGNS)],
                scenario.make_trajectory(), GpsErrorModel(scenario.gps, seed=scenario.seed + 7 + k),
                2 * math.pi * (k + 1) / (n_other + 1), 1500.0 * (k + 1), 300.0 * (k + 1)))
        self._next: list = []
        for i, _a in enumerate(self.aircraft):
            off = 0.037 * i
            for kind, period in (("pos", 1.0 / self.rate_hz), ("vel", 1.0 / self.rate_hz),
                                 ("ident", IDENT_PERIOD_S), ("status", STATUS_PERIOD_S)):
                start = off + (0.5 / self.rate_hz if kind == "vel" else 0.0) + (0.2 if kind != "pos" else 0.0)
                heapq.heappush(self._next, (start, len(self._next), i, kind, period))
        self.heap: list = []
        self._n = 0
        self._t_last = 0.0
        self.sent = 0

    def _squitter(self, a: _Aircraft, kind: str, t: float) -> tuple[bytes, str]:
        from common.codec.adsb import (KT_MPS, encode_airborne_position, encode_identification,
                                       encode_operational_status, encode_velocity, sbs_line)
        t_unix = (self.t0_unix_ns + int(t * 1e9)) * 1e-9
        if kind == "ident":
            return encode_identification(a.icao, a.callsign), sbs_line(1, a.icao, callsign=a.callsign,
                                                                       t_unix_s=t_unix)
        if kind == "status":
            return encode_operational_status(a.icao, NAC_P), ""
        f = a.fix(t)
        lat, lon, hae = (float(x) for x in self.site.enu_to_geodetic(f.pos_enu_m))
        msl = hae - self.site.geoid_sep_m
        p_alt_ft = msl_to_pressure_altitude_ft(msl)
        ve, vn, vu = (float(x) for x in f.vel_enu_mps)
        if kind == "pos":
            a.odd = not a.odd
            return (encode_airborne_position(a.icao, lat, lon, p_alt_ft, a.odd),
                    sbs_line(3, a.icao, alt_ft=round(p_alt_ft / 25) * 25, lat=lat, lon=lon, t_unix_s=t_unix))
        geo_minus_baro = (hae / FT_M) - p_alt_ft
        gs = math.hypot(ve, vn) / KT_MPS
        trk = math.degrees(math.atan2(ve, vn)) % 360.0
        return (encode_velocity(a.icao, ve, vn, vu, geo_minus_baro),
                sbs_line(4, a.icao, gs_kt=gs, track_deg=trk, vr_fpm=vu / FT_M * 60.0, t_unix_s=t_unix))

    def advance(self, t_s: float) -> None:
        nxt = self._next
        while nxt and nxt[0][0] <= t_s:
            t, order, i, kind, period = heapq.heappop(nxt)
            modes, sbs = self._squitter(self.aircraft[i], kind, t)
            self.sent += 1
            for t_arr, b in self.link.transmit(t, modes):
                t_arr = max(t_arr, self._t_last)
                self._t_last = t_arr
                self._n += 1
                ticks = int(t_arr * 12_000_000) + 1_000_000     # the receiver stamps reception
                # the receiver's SBS line exists only for a squitter it decoded (parity good)
                line = sbs if b == modes else ""
                heapq.heappush(self.heap, (t_arr, self._n, _beast_encode(b, ticks), line.encode()))
            heapq.heappush(nxt, (t + period, order, i, kind, period))

    def due(self, t_s: float) -> list[tuple[float, bytes, bytes]]:
        out = []
        while self.heap and self.heap[0][0] <= t_s:
            t, _, beast, sbs = heapq.heappop(self.heap)
            out.append((t, beast, sbs))
        return out

    def next_event_s(self) -> float:
        return earliest_event_s(self._next[0][0] if self._next else math.inf, self.heap)

    def truth(self, t_s: float) -> M.TruthState:
        a = self.aircraft[0]
        pos, vel, acc = a.truth(t_s)
        return truth_state(self.site, self.t0_unix_ns, t_s, pos, vel, acc, a.last_bias, self.sc.name)
