"""Radio ingest service: the beacon radio's serial port -> the bus.

Owns one serial port (device path or pyserial URL, 230 400 baud default),
decodes the v1/v2 telemetry frames (common/codec/beacon.py) and publishes:

    radio/raw       RawFrame        every intact frame, with its receive time
    radio/fix       BeaconFix       each fresh fix (duplicates dropped)
    radio/attitude  BeaconAttitude  every frame
    radio/link      LinkStats       once a second: rates, loss, CRC errors, age
    svc/<host>/<instance>/status    ServiceStatus once a second

Config ([ingest] table; see docs/services.md):
    port = "/dev/ttyUSB0"   device path or pyserial URL (socket://, rfc2217://, loop://)
    baud = 230400
    beacon_id = -1          only this v2 beacon id is published (-1: all)
    reopen_interval_s = 1.0 how often a missing/unplugged port is retried
    leap_seconds = 18       GPS-UTC offset used to stamp v2 fixes

A missing port is reported (log + status) and retried forever; bad bytes are
counted, never fatal.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from common import topics as T
from common.bus import Bus
from common.config import check_range
from common.radio import RadioIngestCore
from common.runtime import ServiceContext, ServiceSpec
from common.serialport import SerialLink

log = logging.getLogger("ingest")


@dataclass
class IngestConfig:
    port: str = "/dev/ttyUSB0"
    baud: int = 230400
    beacon_id: int = -1
    reopen_interval_s: float = 1.0
    leap_seconds: int = 18
    link_stats_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port='': give a device path or pyserial URL, e.g. /dev/ttyUSB0")
        check_range("baud", self.baud, 300, 4_000_000)
        check_range("beacon_id", self.beacon_id, -1, 65535)
        check_range("reopen_interval_s", self.reopen_interval_s, 0.05, 60.0)
        check_range("leap_seconds", self.leap_seconds, 0, 60)
        check_range("link_stats_period_s", self.link_stats_period_s, 0.1, 60.0)


def run(cfg: IngestConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    status = ctx.status
    core = RadioIngestCore(beacon_id=cfg.beacon_id, leap_s=cfg.leap_seconds)
    pub_raw = bus.publisher(T.RADIO_RAW)
    pub_fix = bus.publisher(T.RADIO_FIX)
    pub_att = bus.publisher(T.RADIO_ATTITUDE)
    pub_link = bus.publisher(T.RADIO_LINK)
    link = SerialLink(cfg.port, cfg.baud, reopen_interval_s=cfg.reopen_interval_s, name="radio")
    status.state = "running"
    next_stats = time.monotonic() + cfg.link_stats_period_s
    try:
        while not stop.is_set():
            data = link.read_some()
            if data:
                t_rx = time.time_ns()
                out = core.feed(t_rx, data)
                for m in out.fixes:
                    pub_fix.put(m)
                for m in out.raw:
                    pub_raw.put(m)
                for m in out.attitudes:
                    pub_att.put(m)
            now = time.monotonic()
            if now >= next_stats:
                next_stats = now + cfg.link_stats_period_s
                stats = core.link_stats(time.time_ns(), cfg.port, link.is_open)
                pub_link.put(stats)
                d = core.decoder
                status.counters.update(
                    frames_ok=d.frames_ok, crc_errors=d.crc_errors,
                    frames_implausible=d.frames_implausible,
                    bytes_discarded=d.bytes_discarded, lost_frames=stats.lost_frames,
                    duplicates=stats.duplicates, fixes_out=core.fixes_out,
                    frames_other_beacon=core.frames_other_beacon, port_opens=link.opens)
                status.info.update(port=cfg.port, port_open=link.is_open,
                                   frame_rate_hz=round(stats.frame_rate_hz, 2))
                status.problem("port", link.last_error or None)
    finally:
        link.close()


SPEC = ServiceSpec(name="ingest", config_cls=IngestConfig, run=run, doc=__doc__)
