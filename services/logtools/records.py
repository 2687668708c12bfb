"""Reading flight logs for the tools: file sets, decoded records, the
sequence-number hook for `info`, and the field flattening CSV/MCAP use.

A log's topic table names each topic by its registry name and message type;
records are decoded with the registry's message class of that name (the
schema version must match, else the record is counted and skipped with one
warning per topic). Per-service topics (svc/{host}/{instance}/...) get a
concrete name from the message (ServiceStatus.host/instance,
ParamState.instance)."""

from __future__ import annotations

import heapq
import logging
import math
import os
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Sequence

from common import logfile as lf
from common import messages as M
from common import topics as T

log = logging.getLogger("logtools")


def expand_paths(paths: Sequence[str]) -> list[str]:
    """Files as given; a directory stands for its .mrslog files in name order."""
    out: list[str] = []
    for p in paths:
        if os.path.isdir(p):
            files = lf.list_log_files(p)
            if not files:
                raise FileNotFoundError(f"{p}: no {lf.FILE_SUFFIX} files in this directory")
            out += files
        elif os.path.exists(p):
            out.append(str(p))
        else:
            raise FileNotFoundError(f"{p}: no such file")
    return out


def concrete_name(topic: T.Topic, msg: M.Message | dict) -> str:
    """The topic's name with {host}/{instance} filled in from the message."""
    if not topic.is_per_service:
        return topic.name
    get = msg.get if isinstance(msg, dict) else (lambda k, d="": getattr(msg, k, d))
    host = get("host", "") or "_"
    inst = get("instance", "") or get("service", "") or "_"
    return topic.name.replace("{host}", str(host)).replace("{instance}", str(inst))


@dataclass
class Decoded:
    topic: T.Topic
    name: str              # concrete topic name
    msg: M.Message
    payload: bytes
    t_recv_ns: int


@dataclass
class ReadSummary:
    files: int = 0
    records: int = 0
    decoded: int = 0
    undecodable: int = 0
    unknown_topic: int = 0
    corrupt_regions: int = 0
    corrupt_bytes: int = 0
    torn_tail_bytes: int = 0
    header_damage: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def add_stats(self, st: lf.ReadStats) -> None:
        self.header_damage += st.header_damage
        self.corrupt_regions += st.corrupt_regions
        self.corrupt_bytes += st.corrupt_bytes
        self.torn_tail_bytes += st.torn_tail_bytes
        self.warnings += st.warnings

    def warn(self, text: str) -> None:
        log.warning("%s", text)
        if len(self.warnings) < 100:
            self.warnings.append(text)

    def format(self) -> str:
        s = (f"{self.records} records from {self.files} file(s): {self.decoded} decoded, "
             f"{self.undecodable} undecodable, {self.unknown_topic} of unknown topics; "
             f"damage skipped: {self.corrupt_regions} corrupt region(s) ({self.corrupt_bytes} B), "
             f"torn tail {self.torn_tail_bytes} B")
        for d in self.header_damage:
            s += f"\ndamaged file header: {d}"
        return s


# How far a record may come before an earlier-stamped one in a file: samples
# of batched topics are written when their batch arrives, stamped with their
# own publish time, up to a batch period (more on a busy machine) earlier
# than the records received directly around them (docs/wire/mrslog03.md).
REORDER_WINDOW_NS = 3_000_000_000


def time_ordered(items: Iterable, t_of, window_ns: int = REORDER_WINDOW_NS) -> Iterator:
    """`items` in order of `t_of(item)`, for inputs in which an item is never
    more than `window_ns` later in the input than in time order; ties keep
    their input order (an already ordered input comes out unchanged).
    Holds at most `window_ns` worth of items."""
    heap: list = []
    n = 0
    push, pop = heapq.heappush, heapq.heappop
    for it in items:
        t = t_of(it)
        push(heap, (t, n, it))
        n += 1
        while heap[0][0] <= t - window_ns:
            yield pop(heap)[2]
    while heap:
        yield pop(heap)[2]


def registry_topic(entry: lf.TopicEntry) -> T.Topic | None:
    return T.BY_NAME.get(entry.key)


class LogSet:
    """One or more MRSLOG03 files read in order (a rotated session, or any list)."""

    def __init__(self, paths: Sequence[str]):
        self.paths = expand_paths(paths)
        if not self.paths:
            raise FileNotFoundError("no log files given")
        with lf.LogReader(self.paths[0]) as r:
            self.header = r.header
        self.summary = ReadSummary()

    def count_records(self) -> int:
        """Valid records (meta excluded), for progress bars (a fast scan)."""
        n = 0
        for p in self.paths:
            with lf.LogReader(p) as r:
                for _ in r.records():
                    n += 1
        return n

    def raw_records(self, ordered: bool = True
                    ) -> Iterator[tuple[lf.TopicEntry | None, lf.LogRecord, lf.LogHeader]]:
        """Every valid record with its topic table entry (None if unknown),
        in t_recv_ns order (`ordered`, the default; see `time_ordered`) or in
        file order."""
        it = self._file_order()
        return time_ordered(it, lambda x: x[1].t_recv_ns) if ordered else it

    def _file_order(self):
        s = self.summary
        for p in self.paths:
            s.files += 1
            with lf.LogReader(p) as r:
                for rec in r.records():
                    s.records += 1
                    e = r.topic_table(rec).get(rec.topic_id)   # a concatenated file: its own table
                    if e is None:
                        s.unknown_topic += 1
                    yield e, rec, r.headers[rec.section]
                s.add_stats(r.stats)

    def decoded(self, names: set[str] | None = None) -> Iterator[Decoded]:
        """Records decoded with the registry's message classes. `names`:
        only these registry topic names."""
        s = self.summary
        warned: set[str] = set()
        for e, rec, _h in self.raw_records():
            if e is None:
                continue
            if names is not None and e.key not in names:
                continue
            t = registry_topic(e)
            if t is None or t.msg.__name__ != e.type:
                if e.key not in warned:
                    warned.add(e.key)
                    s.warn(f"topic {e.key!r} ({e.type}) is not in this build's registry: skipped")
                s.undecodable += 1
                continue
            payload = bytes(rec.payload)
            try:
                msg = t.msg.decode(payload)
            except M.DecodeError as err:
                s.undecodable += 1
                if e.key not in warned:
                    warned.add(e.key)
                    s.warn(f"{e.key}: record at offset {rec.offset} not decodable ({err}); "
                           f"further ones of this topic are counted only")
                continue
            s.decoded += 1
            yield Decoded(t, concrete_name(t, msg), msg, payload, rec.t_recv_ns)


# ---------------------------------------------------------------- flattening
def json_value(kind: str, v):
    """A field value as JSON data: NaN -> None, bytes -> base64 handled by caller."""
    if kind in ("F", "FN"):
        return None if math.isnan(v) else v
    if kind in ("V3", "V3N", "FL"):
        return [None if math.isnan(x) else x for x in v]
    if kind == "DS":
        return {k: (None if isinstance(x, float) and math.isnan(x) else x) for k, x in v.items()}
    return v


_SCHEMA_OF_KIND = {
    "F": {"type": "number"},
    "FN": {"type": ["number", "null"], "description": "null = unknown (NaN)"},
    "V3": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
    "V3N": {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 3, "maxItems": 3},
    "FL": {"type": "array", "items": {"type": ["number", "null"]}},
    "I": {"type": "integer"},
    "B": {"type": "boolean"},
    "S": {"type": "string"},
    "BY": {"type": "string", "contentEncoding": "base64"},
    "DI": {"type": "object", "additionalProperties": {"type": "integer"}},
    "DS": {"type": "object", "additionalProperties": {"type": ["string", "number", "boolean", "null"]}},
    "LS": {"type": "array", "items": {"type": "string"}},
}


def json_schema(msg_cls: type[M.Message]) -> dict:
    """JSON schema of a message class (the MCAP channel schema)."""
    props = {name: dict(_SCHEMA_OF_KIND[kind]) for name, kind in msg_cls._SPEC}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": msg_cls.__name__, "description": (msg_cls.__doc__ or "").strip()[:500],
            "type": "object", "properties": props, "required": [n for n, _ in msg_cls._SPEC]}

