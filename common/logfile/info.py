"""`tracker log info`: what a set of flight logs holds, per topic.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Hashable, Sequence

import numpy as np

from common.logfile.fileformat import (
    FILE_SUFFIX,
    LogHeader,
)
from common.logfile.reader import (
    ReadStats,
    meta_dropped_records,
    read_bulk,
)

# ---------------------------------------------------------------- info
# (topic key, payload) -> (publisher id, seq), or None if it has none
SeqExtractor = Callable[[str, bytes], "tuple[Hashable, int] | None"]


@dataclass
class TopicInfo:
    key: str
    type: str
    count: int = 0
    bytes: int = 0
    t_first_ns: int = 0
    t_last_ns: int = 0
    rate_hz: float = 0.0             # (count - 1) / (t_last - t_first): mean rate while active
    publishers: int = 0              # distinct publishers seen (with a seq extractor)
    gaps: int = 0                    # messages missing by sequence number
    gap_events: int = 0              # places where one or more were missing
    seq_restarts: int = 0            # seq went backwards (publisher restarted)


@dataclass
class LogInfo:
    paths: list[str]
    site: str
    host: str
    t_start_ns: int
    gps_week: int
    t_first_ns: int
    t_last_ns: int
    duration_s: float
    records: int
    topics: dict[str, TopicInfo]
    corrupt_regions: int
    corrupt_bytes: int
    torn_tail_bytes: int
    unknown_topic_records: int
    writer_dropped_records: int      # from the writer's meta records
    gaps_counted: bool               # a seq extractor was given
    warnings: list[str]
    headers: int = 1                 # file headers read (more than files: files concatenated)
    header_damage: list[str] = field(default_factory=list)   # what was damaged, per header
    bad_meta_records: int = 0        # meta records with unreadable content

    def format(self) -> str:
        """Human-readable summary (what `tracker log info` prints)."""
        try:
            start = datetime.fromtimestamp(self.t_start_ns / 1e9, tz=timezone.utc).isoformat()
        except (OverflowError, OSError, ValueError):
            start = f"t_start_ns={self.t_start_ns} (out of range)"
        lines = [
            f"files      {len(self.paths)}: {', '.join(os.path.basename(p) for p in self.paths)}",
            f"site       {self.site}   host {self.host}",
            f"start      {start}   GPS week {self.gps_week}",
            f"duration   {self.duration_s:.3f} s   records {self.records}",
            f"damage     corrupt regions {self.corrupt_regions} ({self.corrupt_bytes} B), "
            f"torn tail {self.torn_tail_bytes} B, unknown topic {self.unknown_topic_records}, "
            f"writer dropped {self.writer_dropped_records}, bad meta {self.bad_meta_records}",
        ]
        if self.headers > len(self.paths):
            lines.append(f"headers    {self.headers} file headers in {len(self.paths)} file(s): "
                         f"files concatenated (each read with its own topic table)")
        for d in self.header_damage:
            lines.append(f"header     DAMAGED {d}")
        lines.append(f"{'topic':32s} {'count':>9s} {'rate_hz':>9s} {'bytes':>11s}"
                     + (f" {'pubs':>5s} {'gaps':>7s} {'restarts':>8s}" if self.gaps_counted else ""))
        for key in sorted(self.topics):
            ti = self.topics[key]
            row = f"{key:32s} {ti.count:9d} {ti.rate_hz:9.2f} {ti.bytes:11d}"
            if self.gaps_counted:
                row += f" {ti.publishers:5d} {ti.gaps:7d} {ti.seq_restarts:8d}"
            lines.append(row)
        return "\n".join(lines)


def info(paths: str | os.PathLike | Sequence[str | os.PathLike],
         seq_of: SeqExtractor | None = None) -> LogInfo:
    """Summarise one file or a rotated set (given in order)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    plist = [str(p) for p in paths]
    if not plist:
        raise ValueError("info(): no files")
    topics: dict[str, TopicInfo] = {}
    last_seq: dict[tuple[str, Hashable], int] = {}
    pubs: dict[str, set] = {}
    agg = ReadStats(headers=0)
    dropped = 0
    first_header: LogHeader | None = None
    t_first, t_last = None, None
    for p in plist:
        b = read_bulk(p)
        first_header = first_header or b.header
        for name in ("records", "meta_records", "unknown_topic_records", "corrupt_regions",
                     "corrupt_bytes", "torn_tail_bytes", "headers", "bad_meta_records"):
            setattr(agg, name, getattr(agg, name) + getattr(b.stats, name))
        agg.header_damage.extend(f"{os.path.basename(p)} {d}" for d in b.stats.header_damage)
        agg.warnings.extend(b.stats.warnings)
        for m in b.meta:
            if m.get("event") != "dropped":
                continue
            n = meta_dropped_records(m)
            if n is None:
                agg.bad_meta_records += 1
                agg.warnings.append(f"{p}: 'dropped' meta record with records={m.get('records')!r:.40}: "
                                    f"not a count, ignored")
            else:
                dropped += n
        if len(b) == 0:
            continue
        t_first = int(b.t_recv_ns.min()) if t_first is None else min(t_first, int(b.t_recv_ns.min()))
        t_last = int(b.t_recv_ns.max()) if t_last is None else max(t_last, int(b.t_recv_ns.max()))
        tables = [h.topic_by_id() for h in b.headers]
        keys = (b.section.astype(np.int64) << 16) | b.topic_id.astype(np.int64)
        order = np.argsort(keys, kind="stable")
        uniq, first_idx = np.unique(keys[order], return_index=True)
        bounds = first_idx.tolist() + [len(order)]
        for j, k in enumerate(uniq.tolist()):
            idx = order[bounds[j]:bounds[j + 1]]          # file order within one (section, topic)
            sec, tid = k >> 16, k & 0xFFFF
            te = tables[sec].get(tid)
            key = te.key if te else f"?{tid}"
            ti = topics.get(key)
            if ti is None:
                ti = topics[key] = TopicInfo(key, te.type if te else "?")
                ti.t_first_ns = int(b.t_recv_ns[idx].min())
            ti.count += len(idx)
            ti.bytes += int(b.payload_len[idx].sum())
            ti.t_first_ns = min(ti.t_first_ns, int(b.t_recv_ns[idx].min()))
            ti.t_last_ns = max(ti.t_last_ns, int(b.t_recv_ns[idx].max()))
            if seq_of is None:
                continue
            for payload in b.payloads(idx.tolist()):
                try:
                    got = seq_of(key, payload)
                except Exception:
                    got = None
                if got is None:
                    continue
                pub, seq = got
                pubs.setdefault(key, set()).add(pub)
                k2 = (key, pub)
                prev = last_seq.get(k2)
                if prev is not None:
                    if seq > prev + 1:
                        ti.gaps += seq - prev - 1
                        ti.gap_events += 1
                    elif seq <= prev:
                        ti.seq_restarts += 1
                last_seq[k2] = seq
    for key, ti in topics.items():
        span = (ti.t_last_ns - ti.t_first_ns) / 1e9
        ti.rate_hz = (ti.count - 1) / span if span > 0 and ti.count > 1 else 0.0
        ti.publishers = len(pubs.get(key, ()))
    h = first_header
    t_first = t_first if t_first is not None else h.t_start_ns
    t_last = t_last if t_last is not None else h.t_start_ns
    return LogInfo(paths=plist, site=h.site, host=h.host, t_start_ns=h.t_start_ns,
                   gps_week=h.gps_week, t_first_ns=t_first, t_last_ns=t_last,
                   duration_s=(t_last - t_first) / 1e9, records=agg.records - agg.meta_records,
                   topics=topics, corrupt_regions=agg.corrupt_regions,
                   corrupt_bytes=agg.corrupt_bytes, torn_tail_bytes=agg.torn_tail_bytes,
                   unknown_topic_records=agg.unknown_topic_records,
                   writer_dropped_records=dropped, gaps_counted=seq_of is not None,
                   warnings=agg.warnings, headers=agg.headers, header_damage=agg.header_damage,
                   bad_meta_records=agg.bad_meta_records)


def list_log_files(directory: str | os.PathLike, prefix: str | None = None) -> list[str]:
    """The .mrslog files in a directory, in name (= time, then index) order."""
    d = Path(directory)
    pat = f"{prefix}_*{FILE_SUFFIX}" if prefix else f"*{FILE_SUFFIX}"
    return sorted(str(p) for p in d.glob(pat))
