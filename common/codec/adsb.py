"""ADS-B (1090 MHz extended squitter) -> the radio/* bus messages (pure).

Two receiver streams, as dump1090 / readsb serve them (docs/wire/adsb.md):

- SBS / BaseStation text (TCP 30003): one CSV line per decoded message
  ("MSG,3,...": position, "MSG,1": flight number, "MSG,4": velocity, ...);
  positions are already decoded by the receiver; barometric altitude only.
- Beast binary (TCP 30005): <1A> <type> <6-byte 12 MHz timestamp> <signal>
  <Mode S bytes>, every 1A byte inside doubled. We parse the framing, the
  escapes and the timestamps (`BeastFramer`), check the Mode S parity and
  decode the extended squitters (DF17/18) with pyModeS; airborne positions
  are CPR-decoded here (`CprTrack`): globally from an even/odd pair
  (pyModeS's pair decoder), cross-checked against a local decode with the
  receiver's position as the reference, then locally against the aircraft's
  last position.

Per aircraft (ICAO address) we keep the flight number, the latest velocity
(with NACv), NACp, the barometric altitude and the GNSS - baro difference
(BDS 0,9 geo_minus_baro), and publish one BeaconFix per position message:
time = the Beast timestamp mapped to our clock (like MAVLink's boot clock:
the minimum of arrival - counter), else arrival minus `latency_s`;
height = the GNSS height (TC 20-22, or baro + the learned difference:
HAE), else the barometric altitude converted with the configured QNH (MSL);
accuracy h_acc from NACp (EPU / 2), v_acc by height source.

Bad input never raises: a malformed SBS line, a Beast escape error, a
frame of an unknown type, a Mode S frame whose parity fails are counted and
skipped; an aircraft whose CPR pair does not resolve (or disagrees with the
receiver-local decode) is not positioned until one does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pyModeS
from pyModeS.position import airborne_position_pair, airborne_position_with_ref, cprNL

from common.codec.sourceclock import BootClock
from common.messages import BeaconFix, LinkStats, RawFrame, TargetInfo

SOURCE = "adsb"
FT_M = 0.3048
KT_MPS = 0.514444
FPM_MPS = FT_M / 60.0
ISA_P0_HPA = 1013.25
BEAST_CLOCK_HZ = 12_000_000
BEAST_LEN = {0x31: 2, 0x32: 7, 0x33: 14}       # '1' Mode A/C, '2' Mode S short, '3' Mode S long
BEAST_STATUS = 0x34                            # '4': receiver status (ignored)
CPR_PAIR_MAX_S = 10.0                          # an even/odd pair older than this is not a pair
CPR_LOCAL_MAX_AGE_S = 60.0                     # last position usable as the local reference
RECEIVER_RANGE_MAX_M = 333_000.0               # half an airborne CPR zone (180 NM): local decoding's limit
CPR_AGREE_M = 2_000.0                          # global vs receiver-local decode must agree this well
NACP_EPU_M = {11: 3.0, 10: 10.0, 9: 30.0, 8: 92.6, 7: 185.2, 6: 555.6, 5: 926.0, 4: 1852.0,
              3: 3704.0, 2: 7408.0, 1: 18520.0}
NUCP_FROM_TC = {9: 9, 10: 8, 11: 7, 12: 6, 13: 5, 14: 4, 15: 3, 16: 2, 17: 1, 18: 0,
                20: 9, 21: 8, 22: 0}
NUCP_HPL_M = {9: 7.5, 8: 25.0, 7: 185.2, 6: 370.4, 5: 926.0, 4: 1852.0, 3: 3704.0, 2: 18520.0,
              1: 37040.0}
NACV_MPS = {4: 0.3, 3: 1.0, 2: 3.0, 1: 10.0}
V_ACC_GNSS_M = 15.0          # GNSS height (VFOM class of ADS-B GNSS)
V_ACC_BARO_DIFF_M = 20.0     # baro + the aircraft's own GNSS-baro difference
V_ACC_QNH_M = 40.0           # baro with a configured QNH (about 8 m per hPa of QNH error, plus temperature)
VEL_MAX_AGE_S = 3.0          # a velocity older than this is not attached to a position
VEL_UNKNOWN_S_ACC = 30.0


# ---------------------------------------------------------------- altitude
def pressure_altitude_to_msl_m(alt_ft: float, qnh_hpa: float) -> float:
    """ISA: the pressure altitude (ft, referenced to 1013.25 hPa, what ADS-B
    and SBS carry) -> height above MSL (m) with the area's QNH. About
    +8.3 m per hPa above 1013.25 near sea level; the temperature's deviation
    from ISA adds ~4 % of the height per 10 K, not corrected."""
    h_p = alt_ft * FT_M
    p = ISA_P0_HPA * (1.0 - h_p / 44330.77) ** 5.25588
    return 44330.77 * (1.0 - (p / qnh_hpa) ** (1.0 / 5.25588))


# ---------------------------------------------------------------- Mode S parity
_CRC_GEN = 0xFFF409


def _crc_table() -> list[int]:
    t = []
    for b in range(256):
        c = b << 16
        for _ in range(8):
            c = ((c << 1) ^ _CRC_GEN) if c & 0x800000 else (c << 1)
        t.append(c & 0xFFFFFF)
    return t


_CRC_TABLE = _crc_table()


def modes_crc(data: bytes) -> int:
    """The 24-bit Mode S parity of `data` (everything but the parity field):
    the remainder of data x 2^24 by the generator 0x1FFF409, a byte at a time."""
    c = 0
    t = _CRC_TABLE
    for b in data:
        c = ((c << 8) & 0xFFFFFF) ^ t[((c >> 16) ^ b) & 0xFF]
    return c


# ---------------------------------------------------------------- Beast framing
@dataclass(slots=True)
class BeastFrame:
    kind: int            # 0x31 / 0x32 / 0x33
    ticks: int           # 48-bit 12 MHz receiver counter (0 = none)
    signal: int
    payload: bytes       # the Mode S / Mode A/C bytes, unescaped
    raw: bytes           # the frame as received (escaped), for radio/raw


class BeastFramer:
    """The Beast binary framing: 0x1A, a type byte, 6 timestamp bytes, 1
    signal byte, 2 / 7 / 14 message bytes; a 0x1A inside is sent twice.
    A lone 0x1A inside a frame (an escape error: the next frame started,
    the rest was lost) is counted and the frame dropped; parsing resumes at
    that 0x1A. Bytes outside frames are discarded and counted."""

    def __init__(self):
        self._buf = bytearray()
        self.frames_ok = 0
        self.escape_errors = 0
        self.bytes_discarded = 0
        self.other_types = 0

    def feed(self, chunk: bytes) -> list[BeastFrame]:
        buf = self._buf
        buf += chunk
        out: list[BeastFrame] = []
        n = len(buf)
        i = 0
        while True:
            j = buf.find(b"\x1a", i)
            if j < 0:
                self.bytes_discarded += n - i
                i = n
                break
            if j > i:
                self.bytes_discarded += j - i
            if j + 1 >= n:
                i = j
                break
            kind = buf[j + 1]
            if kind == 0x1A:           # an escaped 0x1A outside a frame: data, not a start
                self.bytes_discarded += 2
                i = j + 2
                continue
            body_len = BEAST_LEN.get(kind)
            if body_len is None:
                if kind == BEAST_STATUS:
                    body_len = 14      # skipped like a long frame
                else:
                    self.other_types += 1
                    self.bytes_discarded += 1
                    i = j + 1
                    continue
            need = 7 + body_len        # 6 timestamp + 1 signal + message
            body = bytearray()
            k = j + 2
            bad = False
            while len(body) < need and k < n:
                c = buf[k]
                if c == 0x1A:
                    if k + 1 >= n:
                        break
                    if buf[k + 1] != 0x1A:
                        bad = True     # a new frame starts: this one is cut short
                        break
                    k += 1
                body.append(c)
                k += 1
            if bad:
                self.escape_errors += 1
                self.bytes_discarded += k - j
                i = k
                continue
            if len(body) < need:
                i = j                  # wait for the rest
                break
            raw = bytes(buf[j:k])
            i = k
            if kind == BEAST_STATUS:
                continue
            self.frames_ok += 1
            out.append(BeastFrame(kind, int.from_bytes(body[0:6], "big"), body[6], bytes(body[7:]), raw))
        del buf[:i]
        return out


def beast_encode(payload: bytes, ticks: int = 0, signal: int = 0x80) -> bytes:
    """One Beast frame (the simulator's and the tests' encoder)."""
    kind = {2: 0x31, 7: 0x32, 14: 0x33}[len(payload)]
    body = (ticks & 0xFFFFFFFFFFFF).to_bytes(6, "big") + bytes([signal & 0xFF]) + payload
    return b"\x1a" + bytes([kind]) + body.replace(b"\x1a", b"\x1a\x1a")


# ---------------------------------------------------------------- SBS
@dataclass(slots=True)
class SbsMessage:
    msg_type: int
    icao: str
    callsign: str = ""
    alt_ft: float = math.nan
    gs_kt: float = math.nan
    track_deg: float = math.nan
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    vr_fpm: float = math.nan
    on_ground: bool = False


def _num(s: str) -> float:
    return float(s) if s.strip() else math.nan


def parse_sbs_line(line: str) -> SbsMessage:
    """One BaseStation line -> SbsMessage; ValueError (with the reason) for a
    malformed one. Only MSG lines carry data; field 5 is the ICAO address."""
    f = line.strip().split(",")
    if len(f) < 11 or f[0] != "MSG":
        raise ValueError(f"not an SBS MSG line ({len(f)} fields)")
    if not f[1].strip().isdigit() or not 1 <= int(f[1]) <= 8:
        raise ValueError(f"message type {f[1]!r}")
    icao = f[4].strip().lower()
    if len(icao) != 6 or any(c not in "0123456789abcdef" for c in icao):
        raise ValueError(f"ICAO address {f[4]!r}")
    g = f + [""] * (22 - len(f))
    try:
        m = SbsMessage(int(f[1]), icao, callsign=g[10].strip(), alt_ft=_num(g[11]), gs_kt=_num(g[12]),
                       track_deg=_num(g[13]), lat_deg=_num(g[14]), lon_deg=_num(g[15]),
                       vr_fpm=_num(g[16]), on_ground=g[21].strip() in ("-1", "1"))
    except ValueError:
        raise ValueError("a numeric field is not a number") from None
    for v in (m.alt_ft, m.gs_kt, m.track_deg, m.lat_deg, m.lon_deg, m.vr_fpm):
        if math.isinf(v):
            raise ValueError("an infinite value")
    return m


def sbs_line(msg_type: int, icao: str, *, callsign: str = "", alt_ft=None, gs_kt=None, track_deg=None,
             lat=None, lon=None, vr_fpm=None, t_unix_s: float = 0.0, on_ground: bool = False) -> str:
    """One BaseStation line as dump1090 writes it (the simulator's encoder)."""
    import time as _t
    tm = _t.gmtime(t_unix_s)
    d = _t.strftime("%Y/%m/%d", tm)
    hms = _t.strftime("%H:%M:%S", tm) + f".{int((t_unix_s % 1) * 1000):03d}"

    def v(x, fmt):
        return "" if x is None else format(x, fmt)
    fields = ["MSG", str(msg_type), "1", "1", icao.upper(), "1", d, hms, d, hms, callsign,
              v(alt_ft, ".0f"), v(gs_kt, ".0f"), v(track_deg, ".1f"), v(lat, ".5f"), v(lon, ".5f"),
              v(vr_fpm, ".0f"), "", "0", "0", "0", "-1" if on_ground else "0"]
    return ",".join(fields) + "\r\n"


# ---------------------------------------------------------------- CPR
def cpr_encode(lat: float, lon: float, odd: bool) -> tuple[int, int]:
    """Airborne CPR (DO-260B A.1.7): (lat, lon) -> 17-bit (YZ, XZ)."""
    i = 1 if odd else 0
    dlat = 360.0 / (60 - i)
    yz = math.floor(131072 * ((lat % dlat) / dlat) + 0.5)
    rlat = dlat * (yz / 131072 + math.floor(lat / dlat))
    nl = cprNL(rlat) - i
    dlon = 360.0 / nl if nl > 0 else 360.0
    xz = math.floor(131072 * ((lon % dlon) / dlon) + 0.5)
    return yz & 0x1FFFF, xz & 0x1FFFF


def _distance_m(lat1, lon1, lat2, lon2) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    return 2 * 6_371_008.8 * math.asin(min(1.0, math.sqrt(a)))


class CprTrack:
    """CPR decoding for one aircraft (airborne positions).

    Not positioned until an even/odd pair (received within CPR_PAIR_MAX_S)
    resolves globally AND agrees within CPR_AGREE_M with the local decode
    against the receiver (`ref`, when given; it must be within 180 NM).
    Then every message is decoded locally against the last position
    (fresh within CPR_LOCAL_MAX_AGE_S), else the pair is needed again."""

    def __init__(self, ref: tuple[float, float] | None):
        self.ref = ref
        self.even: tuple | None = None       # (t_s, yz, xz)
        self.odd: tuple | None = None
        self.last: tuple | None = None       # (t_s, lat, lon)
        self.unresolved = 0
        self.mismatched = 0

    def add(self, t_s: float, odd: bool, yz: int, xz: int) -> tuple[float, float] | None:
        if odd:
            self.odd = (t_s, yz, xz)
        else:
            self.even = (t_s, yz, xz)
        if self.last is not None and t_s - self.last[0] <= CPR_LOCAL_MAX_AGE_S:
            lat, lon = airborne_position_with_ref(1 if odd else 0, yz, xz, self.last[1], self.last[2])
            self.last = (t_s, lat, lon)
            return lat, lon
        e, o = self.even, self.odd
        if e is None or o is None or abs(e[0] - o[0]) > CPR_PAIR_MAX_S:
            return None
        pos = airborne_position_pair(e[1], e[2], o[1], o[2], even_is_newer=not odd)
        if pos is None:
            self.unresolved += 1             # the pair straddles a latitude-zone boundary
            return None
        lat, lon = pos
        if self.ref is not None:
            rl = airborne_position_with_ref(1 if odd else 0, yz, xz, self.ref[0], self.ref[1])
            if _distance_m(lat, lon, *rl) > CPR_AGREE_M or _distance_m(lat, lon, *self.ref) > RECEIVER_RANGE_MAX_M:
                self.mismatched += 1
                self.even = self.odd = None
                return None
        self.last = (t_s, lat, lon)
        return lat, lon


# ---------------------------------------------------------------- the ingest core
@dataclass
class _Aircraft:
    icao: str
    cpr: CprTrack
    callsign: str = ""
    category: str = ""
    on_ground: bool = False
    alt_baro_ft: float = math.nan
    t_alt_baro_ns: int = 0
    geo_minus_baro_ft: float = math.nan
    vel_enu: tuple | None = None
    t_vel_ns: int = 0
    nac_v: int = -1
    nac_p: int = -1
    last_fix: BeaconFix | None = None
    t_last_fix_ns: int = 0
    t_last_msg_ns: int = 0
    messages: int = 0
    fixes: int = 0
    w_msgs: int = 0
    w_fixes: int = 0
    seq: int = 0
    extra: dict = field(default_factory=dict)


@dataclass
class AdsbOutput:
    raw: list[RawFrame]
    fixes: list[BeaconFix]
    attitudes: list


class AdsbIngestCore:
    """Decoder + per-aircraft state + stamping for one receiver stream.

    fmt: "beast" or "sbs"; receiver: (lat, lon) of the antenna (the CPR
    local-decoding reference; None: global pairs only); qnh_hpa: the area's
    QNH for barometric heights; latency_s: subtracted from arrival when a
    message carries no receiver time."""

    def __init__(self, fmt: str = "beast", receiver: tuple[float, float] | None = None,
                 qnh_hpa: float = ISA_P0_HPA, latency_s: float = 0.0):
        if fmt not in ("beast", "sbs"):
            raise ValueError(f"format={fmt!r}: allowed beast, sbs")
        self.fmt = fmt
        self.receiver = receiver
        self.qnh_hpa = qnh_hpa
        self.latency_ns = int(latency_s * 1e9)
        self.framer = BeastFramer()
        self.clock = BootClock()
        self.aircraft: dict[str, _Aircraft] = {}
        self._line = bytearray()
        self.messages_ok = 0
        self.crc_errors = 0
        self.malformed = 0
        self.refused = 0
        self.unknown_messages = 0
        self.fixes_out = 0
        self.t_last_msg_ns = 0
        self._w = [0, 0, 0]            # window: t0, messages, fixes

    # -- input --------------------------------------------------------------------------
    def feed(self, t_rx_ns: int, chunk: bytes) -> AdsbOutput:
        out = AdsbOutput([], [], [])
        if self.fmt == "beast":
            for fr in self.framer.feed(chunk):
                self._beast(fr, t_rx_ns, out)
        else:
            buf = self._line
            buf += chunk
            while True:
                k = buf.find(b"\n")
                if k < 0:
                    if len(buf) > 4096:        # no line end in 4 KiB: not an SBS stream
                        self.malformed += 1
                        buf.clear()
                    break
                line = bytes(buf[:k + 1])
                del buf[:k + 1]
                self._sbs(line, t_rx_ns, out)
        return out

    def _ac(self, icao: str, t_rx_ns: int) -> _Aircraft:
        a = self.aircraft.get(icao)
        if a is None:
            a = self.aircraft[icao] = _Aircraft(icao, CprTrack(self.receiver))
        a.t_last_msg_ns = t_rx_ns
        a.messages += 1
        a.w_msgs += 1
        self.messages_ok += 1
        self._w[1] += 1
        self.t_last_msg_ns = t_rx_ns
        return a

    def _beast(self, fr: BeastFrame, t_rx_ns: int, out: AdsbOutput) -> None:
        if fr.kind != 0x33:
            self.unknown_messages += 1          # Mode A/C and short Mode S: no ADS-B in them
            return
        df = fr.payload[0] >> 3
        if df not in (17, 18):
            self.unknown_messages += 1
            return
        if modes_crc(fr.payload[:11]) != int.from_bytes(fr.payload[11:14], "big"):
            self.crc_errors += 1
            return
        try:
            d = pyModeS.decode(fr.payload.hex())
        except Exception:                       # pyModeS refuses it: malformed
            self.malformed += 1
            return
        icao = str(d.get("icao", "")).lower()
        a = self._ac(icao, t_rx_ns)
        out.raw.append(RawFrame(t_sample_ns=t_rx_ns, frame=fr.raw, frame_version=2, source=SOURCE))
        if fr.ticks:
            t_s_ns = self.clock.map(fr.ticks * 1_000_000_000 // BEAST_CLOCK_HZ, t_rx_ns)
        else:
            t_s_ns = t_rx_ns - self.latency_ns
        tc = d.get("typecode", 0)
        if 1 <= tc <= 4:
            cs = (d.get("callsign") or "").strip("_# ").strip()
            if cs:
                a.callsign = cs
            a.category = f"{chr(ord('A') + 4 - tc)}{d.get('category', 0)}"
        elif 9 <= tc <= 18 or 20 <= tc <= 22:
            self._beast_position(a, d, tc, t_s_ns, t_rx_ns, out)
        elif tc == 19:
            self._velocity_from(a, d, t_s_ns)
        elif tc == 31:
            if d.get("nac_p") is not None:
                a.nac_p = int(d["nac_p"])
        elif 5 <= tc <= 8:
            a.on_ground = True

    def _velocity_from(self, a: _Aircraft, d, t_s_ns: int) -> None:
        gs, trk = d.get("groundspeed"), d.get("track")
        vr = d.get("vertical_rate")
        if d.get("geo_minus_baro") is not None:
            a.geo_minus_baro_ft = float(d["geo_minus_baro"])
        if gs is None or trk is None:
            return                          # airspeed subtypes: no ground velocity
        v = float(gs) * KT_MPS
        t = math.radians(float(trk))
        a.vel_enu = (v * math.sin(t), v * math.cos(t), float(vr) * FPM_MPS if vr is not None else 0.0)
        a.t_vel_ns = t_s_ns
        a.nac_v = int(d.get("nac_v", -1) if d.get("nac_v") is not None else -1)

    def _beast_position(self, a: _Aircraft, d, tc: int, t_s_ns: int, t_rx_ns: int, out) -> None:
        a.on_ground = False
        alt_ft = d.get("altitude")
        pos = a.cpr.add(t_s_ns * 1e-9, bool(d.get("cpr_format")), int(d["cpr_lat"]), int(d["cpr_lon"]))
        if alt_ft is not None and tc <= 18:
            a.alt_baro_ft, a.t_alt_baro_ns = float(alt_ft), t_s_ns
        if pos is None:
            return
        lat, lon = pos
        if tc >= 20 and alt_ft is not None:
            msl, hae, v_acc = math.nan, float(alt_ft) * FT_M, V_ACC_GNSS_M
        elif alt_ft is not None and not math.isnan(a.geo_minus_baro_ft):
            msl, hae, v_acc = math.nan, (float(alt_ft) + a.geo_minus_baro_ft) * FT_M, V_ACC_BARO_DIFF_M
        elif alt_ft is not None:
            msl, hae, v_acc = pressure_altitude_to_msl_m(float(alt_ft), self.qnh_hpa), math.nan, V_ACC_QNH_M
        else:
            msl, hae, v_acc = math.nan, math.nan, math.nan
        if a.nac_p in NACP_EPU_M:
            h_acc = NACP_EPU_M[a.nac_p] / 2.0
        else:
            hpl = NUCP_HPL_M.get(NUCP_FROM_TC.get(tc, 0))
            h_acc = hpl / 2.0 if hpl else math.nan
        self._emit(a, lat, lon, msl, hae, h_acc, v_acc, t_s_ns, t_rx_ns, "receiver", out)

    def _emit(self, a, lat, lon, msl, hae, h_acc, v_acc, t_s_ns, t_rx_ns, time_source, out) -> None:
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            self.refused += 1
            return
        if a.vel_enu is not None and abs(t_s_ns - a.t_vel_ns) <= VEL_MAX_AGE_S * 1e9:
            vel = a.vel_enu
            s_acc = NACV_MPS.get(a.nac_v, 10.0) + 2.0 * abs(t_s_ns - a.t_vel_ns) * 1e-9
        else:
            vel, s_acc = (0.0, 0.0, 0.0), VEL_UNKNOWN_S_ACC
        a.seq += 1
        fix = BeaconFix(
            t_sample_ns=t_s_ns, beacon_id=-1, frame_id=a.seq & 0xFFFF, frame_version=2,
            time_source=time_source, t_rx_ns=t_rx_ns, timestamp_ms=0, lat_deg=lat, lon_deg=lon,
            alt_msl_m=msl, alt_hae_m=hae, vel_enu_mps=vel, fix_type=3,
            fix_valid=not (math.isnan(msl) and math.isnan(hae)), hdop=1.0,
            h_acc_m=h_acc, v_acc_m=v_acc, s_acc_mps=s_acc, num_sv=-1,
            source=SOURCE, target_id=a.icao, target_name=a.callsign)
        out.fixes.append(fix)
        a.last_fix, a.t_last_fix_ns = fix, t_rx_ns
        a.fixes += 1
        a.w_fixes += 1
        self.fixes_out += 1
        self._w[2] += 1

    def _sbs(self, line: bytes, t_rx_ns: int, out) -> None:
        try:
            m = parse_sbs_line(line.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            if line.strip():
                self.malformed += 1
            return
        a = self._ac(m.icao, t_rx_ns)
        out.raw.append(RawFrame(t_sample_ns=t_rx_ns, frame=line, frame_version=0, source=SOURCE))
        t_s = t_rx_ns - self.latency_ns
        if m.callsign:
            a.callsign = m.callsign
        a.on_ground = m.on_ground
        if not math.isnan(m.gs_kt) and not math.isnan(m.track_deg):
            v = m.gs_kt * KT_MPS
            t = math.radians(m.track_deg)
            a.vel_enu = (v * math.sin(t), v * math.cos(t), 0.0 if math.isnan(m.vr_fpm) else m.vr_fpm * FPM_MPS)
            a.t_vel_ns = t_s
        if not math.isnan(m.alt_ft):
            a.alt_baro_ft, a.t_alt_baro_ns = m.alt_ft, t_s
        if m.msg_type in (2, 3) and not math.isnan(m.lat_deg) and not math.isnan(m.lon_deg):
            alt = m.alt_ft if not math.isnan(m.alt_ft) else a.alt_baro_ft
            msl = pressure_altitude_to_msl_m(alt, self.qnh_hpa) if not math.isnan(alt) else math.nan
            h_acc = NACP_EPU_M[a.nac_p] / 2.0 if a.nac_p in NACP_EPU_M else math.nan
            self._emit(a, m.lat_deg, m.lon_deg, msl, math.nan, h_acc, V_ACC_QNH_M, t_s, t_rx_ns,
                       "receiver", out)

    # -- statistics --------------------------------------------------------------------
    def link_stats(self, t_now_ns: int, port: str = "", port_open: bool = True) -> LinkStats:
        t0, nm, nf = self._w
        window_s = (t_now_ns - t0) * 1e-9 if t0 else 0.0
        fr = self.framer
        st = LinkStats(
            t_sample_ns=t_now_ns, port=port, port_open=port_open, window_s=window_s if window_s > 0 else 1.0,
            frame_rate_hz=nm / window_s if window_s > 0 else 0.0,
            fix_rate_hz=nf / window_s if window_s > 0 else 0.0,
            frames_ok=self.messages_ok, crc_errors=self.crc_errors + fr.escape_errors,
            bytes_discarded=fr.bytes_discarded,
            age_last_frame_s=(t_now_ns - self.t_last_msg_ns) * 1e-9 if self.t_last_msg_ns else math.nan,
            source=SOURCE, unknown_messages=self.unknown_messages + fr.other_types,
            refused=self.refused + self.malformed)
        self._w = [t_now_ns, 0, 0]
        return st

    def targets(self, t_now_ns: int, window_s: float, max_age_s: float = 60.0) -> list[TargetInfo]:
        out = []
        for icao, a in list(self.aircraft.items()):
            age = (t_now_ns - a.t_last_msg_ns) * 1e-9
            if age > max_age_s:
                del self.aircraft[icao]
                continue
            f = a.last_fix
            alt = (f.alt_msl_m if f and not math.isnan(f.alt_msl_m) else
                   pressure_altitude_to_msl_m(a.alt_baro_ft, self.qnh_hpa)
                   if not math.isnan(a.alt_baro_ft) else math.nan)
            out.append(TargetInfo(
                t_sample_ns=t_now_ns, source=SOURCE, target_id=icao, target_name=a.callsign,
                kind=a.category, state="ground" if a.on_ground else "airborne",
                lat_deg=f.lat_deg if f else math.nan, lon_deg=f.lon_deg if f else math.nan,
                alt_msl_m=alt, position_age_s=(t_now_ns - a.t_last_fix_ns) * 1e-9 if f else math.nan,
                age_s=age, msg_rate_hz=a.w_msgs / window_s if window_s > 0 else 0.0,
                fix_rate_hz=a.w_fixes / window_s if window_s > 0 else 0.0, messages=a.messages,
                h_acc_m=f.h_acc_m if f else math.nan))
            a.w_msgs = a.w_fixes = 0
        return out


# ---------------------------------------------------------------- encoders (simulator, tests)
_CHARS = "#ABCDEFGHIJKLMNOPQRSTUVWXYZ##### ###############0123456789######"


def _df17(icao: str, me: int) -> bytes:
    head = bytes([0x8D]) + bytes.fromhex(icao) + me.to_bytes(7, "big")
    return head + modes_crc(head).to_bytes(3, "big")


def encode_identification(icao: str, callsign: str, tc: int = 4, category: int = 1) -> bytes:
    cs = (callsign.upper() + " " * 8)[:8]
    me = (tc << 51) | (category << 48)
    for k, c in enumerate(cs):
        me |= (_CHARS.index(c) if c in _CHARS and c != "#" else 32) << (42 - 6 * k)
    return _df17(icao, me)


def encode_airborne_position(icao: str, lat: float, lon: float, alt_ft: float, odd: bool,
                             tc: int = 11) -> bytes:
    """TC 9-18 (baro altitude, 25 ft steps) or 20-22 (GNSS height: alt_ft is then the
    height in feet, carried in whole metres)."""
    if tc >= 20:
        ac = max(0, min(4095, int(round(alt_ft * FT_M))))
    else:
        n = max(0, min(2047, int(round((alt_ft + 1000) / 25))))
        ac = ((n >> 4) << 5) | 0x10 | (n & 0xF)
    yz, xz = cpr_encode(lat, lon, odd)
    me = (tc << 51) | (ac << 36) | ((1 if odd else 0) << 34) | (yz << 17) | xz
    return _df17(icao, me)


def encode_velocity(icao: str, ve_mps: float, vn_mps: float, vu_mps: float,
                    geo_minus_baro_ft: float | None = None, nac_v: int = 2) -> bytes:
    """TC 19 subtype 1 (ground speed, knots), GNSS vertical rate, GNSS - baro difference."""
    vew, vns = ve_mps / KT_MPS, vn_mps / KT_MPS
    vr = vu_mps / FPM_MPS
    me = (19 << 51) | (1 << 48) | (nac_v << 43)
    me |= ((1 if vew < 0 else 0) << 42) | (min(1022, int(round(abs(vew)))) + 1) << 32
    me |= ((1 if vns < 0 else 0) << 31) | (min(1022, int(round(abs(vns)))) + 1) << 21
    me |= ((1 if vr < 0 else 0) << 19) | (min(510, int(round(abs(vr) / 64))) + 1) << 10
    if geo_minus_baro_ft is not None:
        me |= ((1 if geo_minus_baro_ft < 0 else 0) << 7) | (min(126, int(round(abs(geo_minus_baro_ft) / 25))) + 1)
    return _df17(icao, me)


def encode_operational_status(icao: str, nac_p: int, version: int = 2) -> bytes:
    me = (31 << 51) | (version << 13) | ((nac_p & 0xF) << 8)
    return _df17(icao, me)
