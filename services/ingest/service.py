"""Radio ingest service: a target's telemetry link -> the bus.

One ingest process reads one link of one source (`source`):

    "mrs"      the MRS beacon radio: v1/v2 telemetry frames (common/codec/beacon.py,
               docs/wire/beacon-frames.md); the default
    "mavlink"  an ArduPilot / PX4 autopilot's MAVLink telemetry, MAVLink 1 or 2
               (common/codec/mavlink_source.py, docs/wire/mavlink.md); every
               vehicle on the link is published, named by its system id
    "adsb"     a 1090 MHz ADS-B receiver's stream (dump1090 / readsb): Beast binary
               (TCP 30005) or SBS/BaseStation text (TCP 30003)
               (common/codec/adsb.py, docs/wire/adsb.md); every aircraft is
               published, named by its ICAO address (and flight number)

and publishes (the MRS beacon on the topics' own keys, any other source on a
sub-key named by it, e.g. radio/fix/mavlink, so two ingest processes with
different sources run at once; every message also names its source and
target):

    radio/raw       RawFrame        every intact frame / MAVLink message, with its receive time
    radio/fix       BeaconFix       each fresh fix (beacon duplicates dropped; MAVLink: one
                                    per GLOBAL_POSITION_INT, or per GPS_RAW_INT)
    radio/attitude  BeaconAttitude  every beacon frame; MAVLink ATTITUDE_QUATERNION / ATTITUDE
    radio/link      LinkStats       once a second: rates, loss, CRC errors, age
    radio/target    TargetInfo      once a second per target seen (`tracker targets`)
    svc/<host>/<instance>/status    ServiceStatus once a second

Config ([ingest] table; see docs/services.md):
    source = "mrs"          "mrs" | "mavlink" | "adsb"
    port = ""               the link ("" = the source's default: /dev/ttyUSB0; ADS-B
                            tcp:127.0.0.1:30005 (beast) / :30003 (sbs)): a device path, socket://HOST:PORT or tcp:HOST:PORT
                            (TCP client), udpin:HOST:PORT (UDP listen), udpout:HOST:PORT
                            (UDP to a server), or a pyserial URL
    baud = 230400           serial links (a SiK telemetry radio: 57600)
    beacon_id = -1          mrs: only this v2 beacon id is published (-1: all)
    reopen_interval_s = 1.0 how often a missing/unplugged port is retried
    leap_seconds = 18       mrs: GPS-UTC offset used to stamp v2 fixes
    mavlink = {fix_message = "global_position_int" | "gps_raw_int", latency_s = 0.05,
               boot_min_latency_s = 0.0, gcs_heartbeat = true, gcs_system_id = 255}
    adsb = {format = "beast" | "sbs", qnh_hpa = 1013.25, latency_s = 0.0}
    site = {lat_deg, lon_deg, ...}   the shared [site] table: ADS-B's receiver position (the
                            CPR local-decoding reference; 0/0 = pairs only)

A missing port is reported (log + status) and retried forever; bad bytes are
counted, never fatal.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

from common.params import declared, param
from common import topics as T
from common.bus import Bus
from common.codec.adsb import AdsbIngestCore
from common.codec.mavlink_source import FIX_MESSAGES, MavlinkIngestCore, MavlinkWriter
from common.geodesy import Site
from common.links import check_link_spec, open_link
from common.messages import TargetInfo
from common.radio import RadioIngestCore
from common.runtime import ServiceContext, ServiceSpec

log = logging.getLogger("ingest")

SOURCES = ("mrs", "mavlink", "adsb")
ADSB_FORMATS = ("beast", "sbs")
ADSB_DEFAULT_PORT = {"beast": "tcp:127.0.0.1:30005", "sbs": "tcp:127.0.0.1:30003"}
NETWORK_PREFIXES = ("udpin:", "udpout:", "tcp:", "socket://")
TARGET_MAX_AGE_S = 60.0      # a target silent this long leaves radio/target


@declared
@dataclass
class MavlinkSourceConfig:
    """[ingest.mavlink]: what feeds the estimator and how it is stamped."""

    fix_message: str = param("global_position_int", choices=FIX_MESSAGES)
    latency_s: float = param(0.05, 0.0, 2.0,
                            "s", "subtracted from arrival when a message carries no time")
    boot_min_latency_s: float = param(0.0, 0.0, 1.0,
                                     "s", "the link's fastest delivery, subtracted from boot-mapped stamps")
    gps_raw_max_age_s: float = param(3.0, 0.1, 60.0,
                                    "s", "a GPS_RAW_INT's accuracy applies this long")
    gcs_heartbeat: bool = True       # UDP/TCP links: a 1 Hz GCS HEARTBEAT (servers then stream to us)
    gcs_system_id: int = param(255, 1, 255)


@declared
@dataclass
class AdsbSourceConfig:
    """[ingest.adsb]: the receiver stream's format and the barometric conversion."""

    format: str = param("beast", choices=ADSB_FORMATS)
    qnh_hpa: float = param(1013.25, 900.0, 1100.0,
                          "hPa", "the area's QNH: barometric altitude -> height above MSL")
    latency_s: float = param(0.0, 0.0, 5.0,
                            "s", "subtracted from arrival when a message has no receiver time")


@declared
@dataclass
class IngestConfig:
    source: str = param("mrs", choices=SOURCES)
    port: str = ""
    baud: int = param(230400, 300, 4_000_000)
    beacon_id: int = param(-1, -1, 65535)
    reopen_interval_s: float = param(1.0, 0.05, 60.0, "s")
    leap_seconds: int = param(18, 0, 60)
    link_stats_period_s: float = param(1.0, 0.1, 60.0, "s")
    mavlink: MavlinkSourceConfig = field(default_factory=MavlinkSourceConfig)
    adsb: AdsbSourceConfig = field(default_factory=AdsbSourceConfig)
    site: Site = field(default_factory=lambda: Site(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if not self.port:
            self.port = (ADSB_DEFAULT_PORT[self.adsb.format] if self.source == "adsb"
                         else "/dev/ttyUSB0")
        check_link_spec(self.port, "port")


class _MrsSource:
    """The beacon: RadioIngestCore plus a TargetInfo per beacon id."""

    name = "mrs"

    def __init__(self, cfg: IngestConfig):
        self.core = RadioIngestCore(beacon_id=cfg.beacon_id, leap_s=cfg.leap_seconds)
        self._last: dict[str, tuple] = {}     # target id -> (fix, t_rx_ns, fixes in window)
        # feed(t_rx_ns, data) is the core's own (no pass-through call per read)
        self.feed = self.core.feed

    def published(self, t_rx_ns: int, out) -> None:
        """After the output has been put: the targets' bookkeeping."""
        for f in out.fixes:
            prev = self._last.get(f.target_id)
            self._last[f.target_id] = (f, t_rx_ns, (prev[2] if prev else 0) + 1)

    def link_stats(self, t_ns: int, port: str, is_open: bool):
        return self.core.link_stats(t_ns, port, is_open)

    def targets(self, t_ns: int, window_s: float) -> list[TargetInfo]:
        out = []
        for tid, (f, t_rx, n) in list(self._last.items()):
            age = (t_ns - t_rx) * 1e-9
            if age > TARGET_MAX_AGE_S:
                del self._last[tid]
                continue
            out.append(TargetInfo(t_sample_ns=t_ns, source="mrs", target_id=tid, kind="beacon",
                                  state="fix" if f.fix_valid else "no fix", lat_deg=f.lat_deg,
                                  lon_deg=f.lon_deg, alt_msl_m=f.alt_msl_m, position_age_s=age,
                                  age_s=age, fix_rate_hz=n / window_s if window_s > 0 else 0.0,
                                  h_acc_m=f.h_acc_m))
            self._last[tid] = (f, t_rx, 0)
        return out

    def counters(self, stats) -> dict:
        d, c = self.core.decoder, self.core
        return dict(frames_ok=d.frames_ok, crc_errors=d.crc_errors,
                    frames_implausible=d.frames_implausible, bytes_discarded=d.bytes_discarded,
                    lost_frames=stats.lost_frames, duplicates=stats.duplicates, fixes_out=c.fixes_out,
                    frames_other_beacon=c.frames_other_beacon)

    def heartbeat(self) -> bytes:
        return b""


class _MavlinkSource:
    name = "mavlink"

    def __init__(self, cfg: IngestConfig):
        mc = cfg.mavlink
        self.core = MavlinkIngestCore(mc.fix_message, mc.latency_s, mc.boot_min_latency_s,
                                      mc.gps_raw_max_age_s)
        self._gcs = MavlinkWriter(mc.gcs_system_id, 190) if mc.gcs_heartbeat else None

    def feed(self, t_rx_ns: int, data: bytes):
        return self.core.feed(t_rx_ns, data)

    def published(self, t_rx_ns: int, out) -> None:
        pass

    def link_stats(self, t_ns: int, port: str, is_open: bool):
        return self.core.link_stats(t_ns, port, is_open)

    def targets(self, t_ns: int, window_s: float) -> list[TargetInfo]:
        return self.core.targets(t_ns, window_s, TARGET_MAX_AGE_S)

    def counters(self, stats) -> dict:
        c = self.core
        out = dict(frames_ok=c.messages_ok, crc_errors=c.crc_errors, bytes_discarded=c.bytes_discarded,
                   lost_frames=c.lost_total, fixes_out=c.fixes_out, unknown_messages=c.unknown_messages,
                   refused=c.refused, vehicles=len(c.vehicles), seq_behind=c.seq_behind)
        # per system and component (the 8-bit sequence is per sender): received / lost
        for n, (sysid, v) in enumerate(sorted(c.vehicles.items())):
            if n >= 16:
                break
            for compid, cs in sorted(v.comps.items())[:4]:
                out[f"rx_{sysid}_{compid}"] = cs.received
                out[f"lost_{sysid}_{compid}"] = cs.lost
        return out

    def heartbeat(self) -> bytes:
        if self._gcs is None:
            return b""
        from pymavlink.dialects.v20 import common as m2
        return self._gcs.msg("heartbeat", m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0,
                             m2.MAV_STATE_ACTIVE)


class _AdsbSource:
    name = "adsb"

    def __init__(self, cfg: IngestConfig):
        a, s = cfg.adsb, cfg.site
        receiver = (s.lat_deg, s.lon_deg) if (s.lat_deg, s.lon_deg) != (0.0, 0.0) else None
        self.core = AdsbIngestCore(a.format, receiver, a.qnh_hpa, a.latency_s)

    def feed(self, t_rx_ns: int, data: bytes):
        return self.core.feed(t_rx_ns, data)

    def published(self, t_rx_ns: int, out) -> None:
        pass

    def link_stats(self, t_ns: int, port: str, is_open: bool):
        return self.core.link_stats(t_ns, port, is_open)

    def targets(self, t_ns: int, window_s: float) -> list[TargetInfo]:
        return self.core.targets(t_ns, window_s, TARGET_MAX_AGE_S)

    def counters(self, stats) -> dict:
        c, f = self.core, self.core.framer
        return dict(frames_ok=c.messages_ok, crc_errors=c.crc_errors, escape_errors=f.escape_errors,
                    malformed=c.malformed, bytes_discarded=f.bytes_discarded, fixes_out=c.fixes_out,
                    unknown_messages=c.unknown_messages + f.other_types, refused=c.refused,
                    aircraft=len(c.aircraft),
                    cpr_unresolved=sum(a.cpr.unresolved for a in c.aircraft.values()),
                    cpr_mismatched=sum(a.cpr.mismatched for a in c.aircraft.values()))

    def heartbeat(self) -> bytes:
        return b""


def make_source(cfg: IngestConfig):
    return {"mrs": _MrsSource, "mavlink": _MavlinkSource, "adsb": _AdsbSource}[cfg.source](cfg)


def run(cfg: IngestConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    clock = ctx.clock     # the service's clock (common/runtime.py): loops, timers, stamps
    status = ctx.status
    src = make_source(cfg)
    name = src.name
    pub_raw = bus.publisher(T.RADIO_RAW, source=name)
    pub_fix = bus.publisher(T.RADIO_FIX, source=name)
    pub_att = bus.publisher(T.RADIO_ATTITUDE, source=name)
    pub_link = bus.publisher(T.RADIO_LINK, source=name)
    pub_target = bus.publisher(T.RADIO_TARGET, source=name)
    link = open_link(cfg.port, cfg.baud, reopen_interval_s=cfg.reopen_interval_s, name="radio")
    status.state = "running"
    period = cfg.link_stats_period_s
    next_stats = clock.now() + period
    seen: set[str] = set()
    network = cfg.port.startswith(NETWORK_PREFIXES)   # heartbeats only where a server needs them
    log.info("source %s on %s", name, cfg.port)
    try:
        while not stop.is_set():
            data = link.read_some()
            if data:
                t_rx = clock.time_ns()
                out = src.feed(t_rx, data)
                for m in out.fixes:
                    pub_fix.put(m)
                for m in out.raw:
                    pub_raw.put(m)
                for m in out.attitudes:
                    pub_att.put(m)
                src.published(t_rx, out)
            now = clock.now()
            if now >= next_stats:
                next_stats = now + period
                t_ns = clock.time_ns()
                stats = src.link_stats(t_ns, cfg.port, link.is_open)
                pub_link.put(stats)
                targets = src.targets(t_ns, period)
                for ti in targets:
                    pub_target.put(ti)
                    if ti.target_id not in seen:
                        seen.add(ti.target_id)
                        log.info("new target %s:%s (%s)", name, ti.target_id, ti.kind or "?")
                hb = src.heartbeat() if network else b""
                if hb and link.is_open:
                    link.write(hb)
                status.counters.update(port_opens=link.opens, **src.counters(stats))
                status.info.update(source=name, port=cfg.port, port_open=link.is_open,
                                   frame_rate_hz=round(stats.frame_rate_hz, 2), targets=len(targets))
                status.problem("port", link.last_error or None)
    finally:
        link.close()


SPEC = ServiceSpec(name="ingest", config_cls=IngestConfig, run=run, doc=__doc__,
                   shared_sections=("site",))
