"""`tracker log replay`: a flight log back onto the bus (or into a serial port).

Modes
    topics  every logged message republished from its logged payload, byte
            for byte (TypedPublisher.put_raw: the original seq and t_pub_ns
            travel along). Status and parameter topics (svc/...) only when
            named with --topics.
    raw     the radio frames (radio/raw payloads' `frame` bytes):
            --serial PATH   written into a serial port (e.g. a pty the ingest
                            service reads); the ingest then stamps them with its
                            own host clock;
            default         fed through the ingest path in-process (the
                            record's source names it: common/radio.py
                            RadioIngestCore for the beacon,
                            common/codec/mavlink_source.py for MAVLink)
                            with each frame's logged receive time, so the GPS week of v2 fixes is
                            resolved from the log's own times (the header's
                            gps_week), not from the host clock: last month's
                            flight fuses its fixes at their own times. radio/raw,
                            radio/fix, radio/attitude and radio/link are
                            published as the ingest would (each source on its
                            own sub-key). --retime shifts every
                            time by (now - log start) after the week is resolved,
                            for a live estimator that judges fix age by its clock.

Timing: at the logged pace (--speed 1, the default), N times faster
(--speed N), or as fast as possible (--fast). Every topic is replayed with
reliable delivery (Zenoh BLOCK, also the control topics that are
latest-wins live), so no subscriber misses a message; at --fast the replay
goes as fast as the slowest subscriber takes it.

Safety: by default everything goes to a separate site, "<log site>-replay"
(or --site). A site where a gimbal service is alive (liveliness instance
"gimbal" or "gimbal-...") is refused unless --force: a replayed setpoint
must never drive a real gimbal.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import threading
import time

import msgpack

from common import messages as M
from common import topics as T
from common.bus import Bus, TypedPublisher, bus_config_from_args, open_session
from common.progress import Progress
from common.radio import RadioIngestCore
from common.runtime import install_stop_handlers
from common.serialport import SerialLink
from services.logtools.records import LogSet, concrete_name

log = logging.getLogger("replay")

INSTANCE = "log-replay"


class ReplayRefused(RuntimeError):
    pass


def is_gimbal_instance(instance: str) -> bool:
    return instance == "gimbal" or instance.startswith("gimbal-") or instance.startswith("gimbal_")


def live_gimbals(bus: Bus, timeout_s: float = 1.0) -> list[str]:
    return [f"{h}/{i}" for h, i in bus.alive(timeout_s) if is_gimbal_instance(i)]


def _open_bus(args, site: str, timeout_s: float) -> Bus:
    ns = argparse.Namespace(**{k: getattr(args, k, None) for k in
                                ("host", "connect", "listen", "zenoh_config")},
                            mode=getattr(args, "zenoh_mode", None), site=site)
    cfg = bus_config_from_args(ns)
    cfg = dataclasses.replace(cfg, site=site)
    giveup = threading.Event()
    timer = threading.Timer(timeout_s, giveup.set)
    timer.daemon = True
    timer.start()
    session = open_session(cfg, stop=giveup)
    timer.cancel()
    if session is None:
        raise ConnectionError(f"cannot reach Zenoh at {','.join(cfg.connect)} within {timeout_s:g} s")
    return Bus(session, cfg, INSTANCE)


class _Clock:
    """Log time -> wall time pacing."""

    def __init__(self, t_first_ns: int, speed: float, fast: bool, stop: threading.Event):
        self.t_first_ns = t_first_ns
        self.speed = speed
        self.fast = fast
        self.stop = stop
        self.t0 = time.monotonic()

    def wait_for(self, t_ns: int) -> None:
        if self.fast:
            return
        due = self.t0 + (t_ns - self.t_first_ns) * 1e-9 / self.speed
        while not self.stop.is_set():
            dt = due - time.monotonic()
            if dt <= 0:
                return
            self.stop.wait(min(dt, 0.1))


@dataclasses.dataclass
class ReplayResult:
    site: str
    records: int = 0
    published: dict = dataclasses.field(default_factory=dict)
    frames: int = 0
    fixes: int = 0
    elapsed_s: float = 0.0
    log_span_s: float = 0.0

    def format(self) -> str:
        rate = self.log_span_s / self.elapsed_s if self.elapsed_s > 0 else float("inf")
        pubs = ", ".join(f"{k} {v}" for k, v in sorted(self.published.items()))
        return (f"replayed {self.records} records ({self.log_span_s:.1f} s of log) in "
                f"{self.elapsed_s:.1f} s ({rate:.1f}x) to site {self.site!r}: {pubs}")


def _first_last(logs: LogSet, names: set[str] | None) -> tuple[int, int, int]:
    t_first = t_last = None
    n = 0
    for e, rec, _h in logs.raw_records():
        if e is None or (names is not None and e.key not in names):
            continue
        n += 1
        t = rec.t_recv_ns
        t_first = t if t_first is None else min(t_first, t)
        t_last = t if t_last is None else max(t_last, t)
    logs.summary = type(logs.summary)()
    return (t_first or 0), (t_last or 0), n


def _source_name(topic: T.Topic, source: str) -> str:
    """The relative key a per-source topic of `source` is published on."""
    return topic.key("", source=source)[len(T.ROOT) + 2:]


def _peek_source(payload: bytes) -> str:
    try:
        d = msgpack.unpackb(payload, raw=False)
        src = d.get("source", T.MRS_SOURCE) if isinstance(d, dict) else T.MRS_SOURCE
        T.check_name("source", src)
        return src
    except Exception:
        return T.MRS_SOURCE


def run_replay(args, stop: threading.Event | None = None) -> ReplayResult:
    logs = LogSet(args.files)
    h = logs.header
    stop = stop or threading.Event()
    site = args.site or f"{h.site}-replay"
    T.check_name("site", site)
    if args.retime and (args.fast or args.speed != 1.0 or args.mode != "raw" or args.serial):
        raise ValueError("--retime needs --mode raw in-process at --speed 1 (no --fast, no --serial)")
    if args.speed <= 0:
        raise ValueError(f"--speed={args.speed!r}: must be > 0")
    if args.mode == "raw":
        names = {T.RADIO_RAW.name}
    elif args.topics:
        names = set(args.topics)
        unknown = names - set(T.BY_NAME)
        if unknown:
            raise ValueError(f"--topics: not registry topics: {', '.join(sorted(unknown))}")
    else:
        names = {t.name for t in T.TOPICS if t.logged and not t.name.startswith("svc/")}

    bus = _open_bus(args, site, args.connect_timeout)
    res = ReplayResult(site)
    link = None
    pubs: dict[str, TypedPublisher] = {}
    try:
        gimbals = live_gimbals(bus)
        if gimbals:
            if not args.force:
                raise ReplayRefused(
                    f"refusing to replay into site {site!r}: a gimbal service is alive there "
                    f"({', '.join(gimbals)}); a replayed setpoint could move it. Use another --site "
                    f"(default {h.site}-replay) or --force")
            log.warning("--force: replaying into site %r with a live gimbal (%s)", site, ", ".join(gimbals))
        if site == h.site:
            log.warning("replaying into the log's own site %r: live subscribers will see old data", site)
        bus.declare_alive()

        def pub_for(topic: T.Topic, name: str) -> TypedPublisher:
            p = pubs.get(name)
            if p is None:
                # reliable delivery (BLOCK) for every topic, control ones included: a replay
                # is not a control loop, and at --fast a latest-wins topic would lose most
                # of its messages to any subscriber slower than the reader
                p = pubs[name] = TypedPublisher(bus, dataclasses.replace(topic, qos="data"),
                                                f"{T.ROOT}/{site}/{name}")
            return p

        if args.mode == "topics":
            for n in names:
                t = T.BY_NAME[n]
                if not t.is_per_service:
                    pub_for(t, n)
        elif not args.serial:
            for t in (T.RADIO_RAW, T.RADIO_FIX, T.RADIO_ATTITUDE, T.RADIO_LINK):
                pub_for(t, t.name)

        else:
            link = SerialLink(args.serial, args.baud, name="replay")
            if not link.ensure_open():
                raise ConnectionError(link.last_error)
        if pubs and args.wait_subscribers > 0:
            deadline = time.monotonic() + args.wait_subscribers
            while time.monotonic() < deadline and not any(p.has_subscribers for p in pubs.values()):
                time.sleep(0.05)
            time.sleep(0.1)         # let the rest of the routing settle

        t_first, t_last, total = _first_last(logs, names)
        res.log_span_s = (t_last - t_first) * 1e-9
        clock = _Clock(t_first, args.speed, args.fast, stop)
        cores = {T.MRS_SOURCE: RadioIngestCore(leap_s=h.gps_leap_s)}
        offset_ns = (time.time_ns() - t_first) if args.retime else 0
        t_next_link = None
        t_start = time.monotonic()
        prog = Progress(max(res.log_span_s, 1e-3), f"replay ({args.mode})", "s")
        try:
            for e, rec, _hdr in logs.raw_records():
                if stop.is_set():
                    break
                if e is None or e.key not in names:
                    continue
                clock.wait_for(rec.t_recv_ns)
                prog.set((rec.t_recv_ns - t_first) * 1e-9)
                res.records += 1
                payload = bytes(rec.payload)
                topic = T.BY_NAME.get(e.key)
                if args.mode == "topics":
                    name = e.key
                    if topic.per_source:
                        name = _source_name(topic, _peek_source(payload))
                    elif topic.is_per_service:
                        try:
                            d = msgpack.unpackb(payload, raw=False)
                        except Exception:
                            continue
                        name = concrete_name(topic, d if isinstance(d, dict) else {})
                    pub_for(topic, name).put_raw(payload)
                    res.published[e.key] = res.published.get(e.key, 0) + 1
                    continue
                try:
                    raw = M.RawFrame.decode(payload)
                except M.DecodeError as err:
                    log.warning("radio/raw record at offset %d not decodable: %s", rec.offset, err)
                    continue
                res.frames += 1
                if link is not None:
                    if not link.write(raw.frame):
                        log.warning("serial write failed: %s", link.last_error)
                    res.published["serial"] = res.published.get("serial", 0) + 1
                    continue
                t_rx = raw.t_sample_ns or rec.t_recv_ns
                src = raw.source
                core = cores.get(src)
                if core is None:
                    if src != "mavlink":
                        res.published["unknown_source"] = res.published.get("unknown_source", 0) + 1
                        continue
                    from common.codec.mavlink_source import MavlinkIngestCore  # pymavlink: only when needed
                    core = cores[src] = MavlinkIngestCore()
                out = (core.feed(t_rx, raw.frame, t_ref_unix_ns=t_rx) if src == T.MRS_SOURCE
                       else core.feed(t_rx, raw.frame))
                for group, topic_ in ((out.raw, T.RADIO_RAW), (out.fixes, T.RADIO_FIX),
                                      (out.attitudes, T.RADIO_ATTITUDE)):
                    p = pub_for(topic_, _source_name(topic_, src))
                    for m in group:
                        if offset_ns:
                            _shift(m, offset_ns)
                        p.put(m)
                        res.published[topic_.name] = res.published.get(topic_.name, 0) + 1
                res.fixes += len(out.fixes)
                if t_next_link is None:
                    t_next_link = t_rx + 1_000_000_000
                elif t_rx >= t_next_link:
                    t_next_link = t_rx + 1_000_000_000
                    for src_, core_ in cores.items():
                        ls = core_.link_stats(t_rx, port=f"replay:{logs.paths[0]}")
                        if offset_ns:
                            ls.t_sample_ns += offset_ns
                        pub_for(T.RADIO_LINK, _source_name(T.RADIO_LINK, src_)).put(ls)
                        res.published[T.RADIO_LINK.name] = res.published.get(T.RADIO_LINK.name, 0) + 1
        finally:
            prog.close()
        res.elapsed_s = time.monotonic() - t_start
        if pubs:
            time.sleep(0.3)      # let the last messages leave before the session closes
    finally:
        if link is not None:
            link.close()
        for p in pubs.values():
            p.undeclare()
        bus.close()
        try:
            bus.session.close()
        except Exception:
            pass
    for w in logs.summary.warnings[:20]:
        print(f"warning: {w}")
    return res


def _shift(m: M.Message, offset_ns: int) -> None:
    m.t_sample_ns += offset_ns
    if isinstance(m, M.BeaconFix):
        m.t_rx_ns += offset_ns
        if m.t_gps_ns >= 0:
            m.t_gps_ns += offset_ns


def main(args) -> int:
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        res = run_replay(args, stop)
    except ReplayRefused as e:
        print(f"error: {e}")
        return 3
    except (ValueError, FileNotFoundError, ConnectionError) as e:
        print(f"error: {e}")
        return 2
    print(res.format(), flush=True)
    return 0
