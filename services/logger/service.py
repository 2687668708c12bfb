"""Logger service: every logged topic of the registry -> MRSLOG03 flight logs.

Run it on the host of the publishers it must not miss (a loss is counted,
never silent, but it is still a loss).

Subscribes:
    every topic of common/topics.py with logged=True at tracker/<site>/...
    (per-service topics, status and params, with wildcards for every host and
    instance), raw: the exact payload bytes go into the file, radio/raw
    included (its map carries the exact radio frame bytes). A batched topic
    (the fast ones: radio/raw, radio/attitude, track/state, pointing/setpoint,
    gimbal/command, gimbal/feedback, sim/truth, sim/gimbal; and radio/fix,
    latest-wins at 10 Hz) is taken from its
    reliable batch topic batch/<name> instead of sample by sample: ~10
    messages a second instead of 100-300, and no sample is lost to a busy
    machine. Each sample of a batch becomes one record of its own topic,
    exactly as it went out, stamped with its own t_pub_ns (docs/wire/mrslog03.md);
    sequence gaps are counted on the samples' own seq, per topic key.
Publishes:
    svc/<host>/<instance>/status    ServiceStatus once a second: records in and
        written, bytes, files, write errors, sequence gaps (total, per topic key
        as "gaps:<key>", places, publisher restarts), and problems:
        "cannot write log ..." (full disk, unwritable directory: retried every
        retry_interval_s, data kept in memory up to buffer_cap_bytes), "sequence
        gaps ..." while gaps were seen in the last gap_window_s, "records dropped"
        when the memory buffer overflowed
    svc/<host>/<instance>/params

File format, write and fsync policy: docs/wire/mrslog03.md (common/logfile/
LogWriter). Records are appended from the Zenoh callbacks into a queue and
written in batches from the service's own loop (tick_rate_hz); with the
defaults at most ~0.6 s of data is at risk on power loss. A write failure
never stops the service or blocks a publisher: the callbacks only queue.

Config ([logger] table; docs/logging.md):
    directory = "logs"          where files go (created if missing)
    prefix = "flight"           <prefix>_<YYYYMMDDTHHMMSSZ>_<nnnn>.mrslog
    max_file_bytes = 536870912  rotate by size (512 MiB)
    max_file_s = 3600.0         rotate by age
    flush_interval_s = 0.2      write the buffer when its oldest record is this old
    flush_bytes = 1048576       ... or when it holds this much
    fsync_max_age_s = 0.5       fsync when the oldest unsynced record is this old (<= 0.9)
    buffer_cap_bytes = 67108864 unwritten data kept while writing fails (then dropped, counted)
    retry_interval_s = 1.0      retry a failed write this often
    tick_rate_hz = 20.0         the writer's loop
    gap_window_s = 10.0         how long a sequence gap stays a status problem
    topics = []                 registry names to log (empty: every logged topic)
    exclude = []                registry names not to log (e.g. ["sim/truth"])
"""

from __future__ import annotations

import errno as errno_mod
import logging
import threading
from dataclasses import dataclass, field

from common.params import declared, param
from common import topics as T
from common.bus import Bus
from common.log_recorder import TOPIC_IDS, LoggerCore
from common.logfile import LogWriterParams
from common.runtime import PacedLoop, ServiceContext, ServiceSpec

log = logging.getLogger("logger")


@declared
@dataclass
class LoggerConfig:
    directory: str = "logs"
    prefix: str = "flight"
    max_file_bytes: int = 512 * 1024 * 1024
    max_file_s: float = 3600.0
    flush_interval_s: float = 0.2
    flush_bytes: int = 1024 * 1024
    fsync_max_age_s: float = 0.5
    buffer_cap_bytes: int = 64 * 1024 * 1024
    retry_interval_s: float = 1.0
    tick_rate_hz: float = param(20.0, 10.0, 1000.0, "Hz")
    gap_window_s: float = param(10.0, 0.0, 3600.0, "s")
    queue_cap: int = param(500_000, 1000, 100_000_000)
    topics: list = field(default_factory=list)
    exclude: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.directory:
            raise ValueError("directory='': give the directory logs are written to")
        for key in ("topics", "exclude"):
            for name in getattr(self, key):
                t = T.BY_NAME.get(name)
                if t is None or not t.logged:
                    logged = ", ".join(x.name for x in T.logged_topics())
                    raise ValueError(f"{key}: {name!r} is not a logged topic of the registry; "
                                     f"allowed: {logged}")
        self.writer_params()

    def writer_params(self) -> LogWriterParams:
        return LogWriterParams(
            directory=self.directory, prefix=self.prefix, max_file_bytes=self.max_file_bytes,
            max_file_s=self.max_file_s, flush_interval_s=self.flush_interval_s,
            flush_bytes=self.flush_bytes, fsync_max_age_s=self.fsync_max_age_s,
            buffer_cap_bytes=self.buffer_cap_bytes, retry_interval_s=self.retry_interval_s)

    def selected_topics(self) -> list[T.Topic]:
        want = set(self.topics) if self.topics else None
        return [t for t in T.TOPICS if t.logged and (want is None or t.name in want)
                and t.name not in self.exclude]


def run(cfg: LoggerConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    clock = ctx.clock     # the service's clock (common/runtime.py): loops, timers, stamps
    status = ctx.status
    ctx.params.serve()
    core = LoggerCore(cfg.writer_params(), site=bus.site, host=bus.host, queue_cap=cfg.queue_cap,
                      gap_window_s=cfg.gap_window_s)
    root = f"{T.ROOT}/{bus.site}/"

    def make_cb(tid: int):
        on_message = core.on_message

        def cb(item, key: str) -> None:
            msg, payload = item
            on_message(tid, key[len(root):] if key.startswith(root) else key, msg.seq, payload,
                       clock.time_ns())
        return cb

    def make_batch_cb(tid: int):
        on_message = core.on_message

        def cb(samples, key: str) -> None:
            rel = key[len(root):] if key.startswith(root) else key     # gaps per publisher key
            for s in samples:
                on_message(tid, rel, s.seq, s.payload, s.t_pub_ns)
        return cb

    topics = cfg.selected_topics()
    for t in topics:
        if t.batched:
            bus.subscribe_batches(t, make_batch_cb(TOPIC_IDS[t.name]))
        else:
            bus.subscribe(t, make_cb(TOPIC_IDS[t.name]), decode=False, direct=True)
    log.info("logging %d topics to %s/%s_*.mrslog: %s", len(topics), cfg.directory, cfg.prefix,
             ", ".join(t.name + (" (batches)" if t.batched else "") for t in topics))
    loop = PacedLoop(cfg.tick_rate_hz, stop=stop, clock=clock)
    status.loops.append(loop)
    status.state = "running"
    t_next_status = 0.0
    try:
        while not stop.is_set():
            loop.wait()
            core.tick()
            now = clock.now()
            if now < t_next_status:
                continue
            t_next_status = now + 0.5
            _update_status(status, core, cfg)
    finally:
        core.close()
        _update_status(status, core, cfg)
        st = core.writer.stats
        log.info("closed: %d records, %d bytes in %d file(s); %d sequence gaps", st.records_written,
                 st.bytes_written, st.files_opened, core.gaps_total)


def _update_status(status, core: LoggerCore, cfg: LoggerConfig) -> None:
    st = core.writer.stats
    counters = dict(records_in=core.records_in, records_written=st.records_written,
                    bytes_written=st.bytes_written, records_dropped=st.records_dropped + core.queue_dropped,
                    write_errors=st.write_errors, files_opened=st.files_opened, fsyncs=st.fsyncs,
                    buffered_bytes=st.buffered_bytes, gaps_total=core.gaps_total,
                    gap_events=core.gap_events, publisher_restarts=core.publisher_restarts,
                    publishers=len(core.last_seq))
    counters.update({f"gaps:{k}": v for k, v in core.gaps_by_key.items()})
    status.counters.update(counters)
    status.info.update(directory=cfg.directory, current_file=core.writer.current_path,
                       files=len(core.writer.files))
    e = core.write_error
    if e is not None:
        # a stable text (logged once per change); what is buffered is in the counters
        what = "disk full" if e.disk_full else "cannot write log"
        code = errno_mod.errorcode.get(e.errno, "") if e.errno is not None else ""
        status.problem("write", f"{what}: {e.op} failed for {e.path}: {code + ' ' if code else ''}"
                                f"{e.strerror}; retrying every {cfg.retry_interval_s:g} s, keeping up to "
                                f"{cfg.buffer_cap_bytes / 2**20:g} MiB in memory")
    else:
        status.problem("write", None)
    recent = core.recent_gaps()
    if recent:
        worst = ", ".join(f"{k}: {n}" for k, n in sorted(recent.items(), key=lambda kv: -kv[1])[:4])
        status.problem("gaps", f"sequence gaps: {sum(recent.values())} messages missing in the last "
                               f"{cfg.gap_window_s:g} s ({worst}); {core.gaps_total} since start")
    else:
        status.problem("gaps", None)
    dropped = st.records_dropped + core.queue_dropped
    status.problem("dropped", f"{dropped} records dropped (log buffer full): not in the log"
                   if dropped else None)


SPEC = ServiceSpec(name="logger", config_cls=LoggerConfig, run=run, doc=__doc__)
