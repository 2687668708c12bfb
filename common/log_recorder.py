"""The logger's core (no bus, no service loop): bus messages in from any
thread, MRSLOG03 records out through a LogWriter (docs/logging.md), with the
sequence-gap accounting per publisher key; `seq_of`, a logged payload's
(publisher, seq) for the gap count of `common.logfile.info`; and the file's
topic table, whose ids are the topics' positions in the registry
(common/topics.py). The logger
service (services/logger/service.py) runs it; the replay benchmark and the
log tools' tests write logs with the same table."""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Hashable

import msgpack

from common import topics as T
from common.logfile import LogWriteError, LogWriter, LogWriterParams, TopicEntry

log = logging.getLogger("logger")


def seq_of(key: str, payload: bytes) -> tuple[Hashable, int] | None:
    """`common.logfile.info` hook: (publisher, seq) from a msgpack payload.
    Per-service topics share a topic id across publishers: the message's
    host/instance tell them apart."""
    try:
        d = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    if not isinstance(d, dict):
        return None
    seq = d.get("seq")
    if type(seq) is not int:
        return None
    pub: Hashable = ""
    if key.startswith("svc/"):
        pub = (str(d.get("host", "")), str(d.get("instance", "") or d.get("service", "")))
    return pub, seq


def topic_table() -> list[TopicEntry]:
    """The file's topic table: the whole registry (id = position in it)."""
    return [TopicEntry(i, t.name, t.msg.__name__, t.msg.SCHEMA_VERSION, t.logged)
            for i, t in enumerate(T.TOPICS)]


TOPIC_IDS: dict[str, int] = {t.name: i for i, t in enumerate(T.TOPICS)}


class LoggerCore:
    """Bus messages in (from any thread), MRSLOG03 records out.

    `on_message()` only queues (it runs on Zenoh's threads and must never
    block a publisher); `tick()` (the service loop) counts sequence gaps per
    key, appends to the LogWriter and applies its flush/fsync/rotation
    policy. Write failures are kept in `write_error` (and retried by the
    writer), never raised."""

    def __init__(self, params: LogWriterParams, *, site: str, host: str, queue_cap: int = 500_000,
                 gap_window_s: float = 10.0, monotonic_s=time.monotonic):
        self.writer = LogWriter(params, site=site, topics=topic_table(), host=host)
        self._q: deque = deque()
        self._mono = monotonic_s
        self.queue_cap = queue_cap
        self.queue_dropped = 0
        self.records_in = 0
        self.last_seq: dict[str, int] = {}
        self.gaps_by_key: dict[str, int] = {}
        self.gaps_total = 0
        self.gap_events = 0
        self.publisher_restarts = 0
        self.gap_window_s = gap_window_s
        self._recent_gaps: deque = deque()          # (t_mono, key, n)
        self.write_error: LogWriteError | None = None
        self._written_at_error = 0
        self._files_seen = 0

    # -- any thread -----------------------------------------------------------------
    def on_message(self, topic_id: int, key: str, seq: int, payload: bytes, t_recv_ns: int) -> None:
        if len(self._q) >= self.queue_cap:
            self.queue_dropped += 1
            return
        self._q.append((topic_id, key, seq, payload, t_recv_ns))

    # -- the loop's thread --------------------------------------------------------------
    def _count_seq(self, key: str, seq: int, now: float) -> None:
        last = self.last_seq.get(key)
        self.last_seq[key] = seq
        if last is None:
            return
        if seq > last + 1:
            n = seq - last - 1
            self.gaps_total += n
            self.gap_events += 1
            self.gaps_by_key[key] = self.gaps_by_key.get(key, 0) + n
            self._recent_gaps.append((now, key, n))
        elif seq <= last:
            self.publisher_restarts += 1

    def drain(self) -> int:
        q = self._q
        w = self.writer
        now = self._mono()
        n = 0
        while q:
            tid, key, seq, payload, t_ns = q.popleft()
            self._count_seq(key, seq, now)
            w.append(tid, t_ns, payload)
            n += 1
        self.records_in += n
        return n

    def tick(self) -> None:
        self.drain()
        w = self.writer
        try:
            w.tick()
        except LogWriteError as e:       # reported once by the service's status (and its log)
            if self.write_error is None:
                self._written_at_error = w.stats.records_written
            self.write_error = e
        else:
            if self.write_error is not None and w.stats.records_written > self._written_at_error:
                log.info("log writing works again: %s", w.current_path)
                self.write_error = None
        if w.stats.files_opened != self._files_seen:
            self._files_seen = w.stats.files_opened
            log.info("logging to %s", w.current_path)

    def recent_gaps(self) -> dict[str, int]:
        now = self._mono()
        rg = self._recent_gaps
        while rg and now - rg[0][0] > self.gap_window_s:
            rg.popleft()
        out: dict[str, int] = {}
        for _, key, n in rg:
            out[key] = out.get(key, 0) + n
        return out

    def close(self) -> None:
        self.drain()
        try:
            self.writer.close()
        except LogWriteError as e:
            log.error("closing the log: %s (the buffered records are lost)", e)
