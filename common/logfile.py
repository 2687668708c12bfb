"""MRSLOG03 flight log files: writer (batched, rotating, crash-safe) and
reader (resynchronising, with a bulk fast path). Byte-exact spec:
docs/wire/mrslog03.md.

File layout (all integers little-endian):

    offset  size  field
    0       8     magic  b"MRSLOG03"
    8       2     uint16 format_version (= 1)
    10      4     uint32 header_len: length of the msgpack map that follows
    14      N     msgpack map: site, t_start_ns, gps_week, gps_leap_s, host,
                  writer, session, file_index, topics [{id, key, type,
                  schema_version, logged}, ...] (unknown keys: ignore)
    14+N    4     uint32 CRC-32 over bytes 0 .. 14+N-1
    then records, back to back:
    0       2     sync C1 E5
    2       2     uint16 topic_id (0xFFFF = writer meta record)
    4       8     int64  t_recv_ns (Unix ns, UTC)
    12      4     uint32 payload_len (<= 16 MiB)
    16      L     payload (the message's msgpack bytes, or raw radio bytes)
    16+L    4     uint32 CRC-32 (zlib.crc32) over record bytes 0 .. 16+L-1

CRC-32 is the zlib/PNG/Ethernet CRC (reflected polynomial 0xEDB88320,
init 0xFFFFFFFF, final xor 0xFFFFFFFF; "123456789" -> 0xCBF43926).

A record is valid iff its sync matches, payload_len <= 16 MiB, it fits in
the file and its CRC matches. On an invalid record the reader searches for
the sync marker from the next byte on and takes the first candidate that is
itself a valid record: a corrupt record costs only itself; invalid bytes
with no valid record after them are a torn tail. Linear in the file size
on any input (a candidate's CRC comes from prefix-CRC checkpoints, not from
its claimed length). A damaged file header is read as far as it parses and
reported, never fatal; the header of a file concatenated onto this one
names the records after it.

Writer policy: records go into a memory buffer; it is written when it holds
`flush_bytes` or its oldest record is `flush_interval_s` old, and fsync'd
when the oldest unsynced record is `fsync_max_age_s` old (defaults 1 MiB,
0.2 s, 0.5 s), so with `tick()` called at >= 10 Hz at most ~0.6 s of data
is at risk on power loss. Files rotate by size and by age:
`<prefix>_<YYYYMMDDTHHMMSSZ>_<nnnn>.mrslog`. Write failures raise
`LogWriteError` and keep the data buffered (up to `buffer_cap_bytes`;
records past the cap are dropped and counted, and a meta record in the file
says so once writing works again).
"""

from __future__ import annotations

import errno as errno_mod
import logging
import math
import mmap
import os
import socket
import struct
import time
import uuid
import zlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Hashable, Iterable, Iterator, Sequence

import msgpack
import numpy as np

from common.gpstime import LEAP_SECONDS_DEFAULT, gps_week_of

log = logging.getLogger(__name__)

MAGIC = b"MRSLOG03"
FORMAT_VERSION = 1
SYNC = b"\xc1\xe5"          # 0xC1 is the one byte msgpack never uses as a type byte
SYNC_U16 = int.from_bytes(SYNC, "little")
META_TOPIC_ID = 0xFFFF
META_TOPIC_KEY = "_meta"
MAX_PAYLOAD_LEN = 16 * 1024 * 1024
MAX_HEADER_LEN = 16 * 1024 * 1024
FILE_SUFFIX = ".mrslog"

GPS_UTC_LEAP_S = LEAP_SECONDS_DEFAULT   # GPS - UTC since 2017-01-01

_PREAMBLE = struct.Struct("<8sHI")   # magic, version, header_len
_REC_HDR = struct.Struct("<HHqI")    # sync (as uint16), topic_id, t_recv_ns, payload_len
_U32 = struct.Struct("<I")
REC_HEADER_LEN = _REC_HDR.size       # 16
REC_OVERHEAD = REC_HEADER_LEN + 4    # 20
assert _PREAMBLE.size == 14 and REC_HEADER_LEN == 16


# ---------------------------------------------------------------- header
@dataclass(frozen=True, slots=True)
class TopicEntry:
    id: int                  # 0..0xFFFE, unique in the file
    key: str                 # relative key, e.g. "radio/fix"
    type: str                # message class name, e.g. "BeaconFix"
    schema_version: int
    logged: bool = True

    def to_map(self) -> dict:
        return {"id": self.id, "key": self.key, "type": self.type,
                "schema_version": self.schema_version, "logged": self.logged}


@dataclass(frozen=True)
class LogHeader:
    site: str
    t_start_ns: int                  # UTC Unix ns when the file was opened
    gps_week: int                    # GPS week at t_start_ns
    host: str
    writer: str
    topics: tuple[TopicEntry, ...]
    session: str = ""                # one id per writer run: links rotated files
    file_index: int = 0              # n in the file name
    gps_leap_s: int = GPS_UTC_LEAP_S
    format_version: int = FORMAT_VERSION
    extra: dict = field(default_factory=dict)   # unknown header keys, kept
    # reading only (never written): what was wrong with this header, if
    # anything ("" = intact), and the file offset it starts at (0 for the
    # file's own header; > 0 for a header of a file concatenated onto it)
    damage: str = ""
    offset: int = 0

    def topic_by_id(self) -> dict[int, TopicEntry]:
        return {t.id: t for t in self.topics}

    def to_map(self) -> dict:
        d = dict(self.extra)
        d.update({"site": self.site, "t_start_ns": self.t_start_ns, "gps_week": self.gps_week,
                  "gps_leap_s": self.gps_leap_s, "host": self.host, "writer": self.writer,
                  "session": self.session, "file_index": self.file_index,
                  "topics": [t.to_map() for t in self.topics]})
        return d

    def encode(self) -> bytes:
        body = msgpack.packb(self.to_map(), use_bin_type=True)
        head = _PREAMBLE.pack(MAGIC, self.format_version, len(body)) + body
        return head + _U32.pack(zlib.crc32(head))


class LogFormatError(ValueError):
    """Not an MRSLOG03 file (too short, not its magic, a format version
    this reader does not know). A damaged header is not this error: the
    reader reads the records anyway and says what was damaged."""


_KNOWN_HEADER_KEYS = {"site", "t_start_ns", "gps_week", "gps_leap_s", "host", "writer",
                      "session", "file_index", "topics"}
MAGIC_MAX_BIT_ERRORS = 2       # a file header whose magic is this close is a damaged one
HEADER_PARSE_CAP = 64 * 1024   # bytes a damaged header map is parsed over, at most
_INT64_MIN, _INT64_MAX = -(1 << 63), (1 << 63) - 1


def _bit_errors(a: bytes, b: bytes) -> int:
    return sum(bin(x ^ y).count("1") for x, y in zip(a, b))


_PREAMBLE_START = MAGIC + struct.pack("<H", FORMAT_VERSION)


def preamble_bit_errors(buf, pos: int) -> int:
    """Bit errors of the 10 bytes at pos against `MRSLOG03` + version 1."""
    return _bit_errors(bytes(buf[pos:pos + 10]), _PREAMBLE_START) + 8 * max(0, pos + 10 - len(buf))


def _header_from_map(d, version: int, damage: list[str], offset: int) -> LogHeader:
    """A LogHeader from a (possibly damaged or hostile) header map: every
    field type-checked; a bad one is noted in `damage` and defaulted."""
    if not isinstance(d, dict):
        damage.append(f"header map is a {type(d).__name__}, not a map")
        d = {}

    def get(key, kind, default, required=False):
        if key not in d:
            if required:
                damage.append(f"header field {key!r} missing")
            return default
        v = d[key]
        ok = (type(v) is int and _INT64_MIN <= v <= _INT64_MAX) if kind is int else type(v) is kind
        if not ok:
            damage.append(f"header field {key!r}: bad value {v!r:.40}")
            return default
        return v

    topics: list[TopicEntry] = []
    raw_topics = d.get("topics", None)
    if raw_topics is None:
        damage.append("header has no topic table (records are named by topic id)")
        raw_topics = []
    elif not isinstance(raw_topics, (list, tuple)):
        damage.append(f"header topic table is a {type(raw_topics).__name__}, not a list")
        raw_topics = []
    seen: set[int] = set()
    for k, t in enumerate(raw_topics):
        e = _topic_from_map(t)
        if e is None:
            damage.append(f"topic table entry {k} unreadable: {t!r:.60}")
        elif e.id in seen:
            damage.append(f"topic table entry {k}: id {e.id} repeats (first kept)")
        else:
            seen.add(e.id)
            topics.append(e)
    return LogHeader(
        site=get("site", str, "", True), t_start_ns=get("t_start_ns", int, 0, True),
        gps_week=get("gps_week", int, -1, True), host=get("host", str, ""),
        writer=get("writer", str, ""), topics=tuple(topics), session=get("session", str, ""),
        file_index=get("file_index", int, 0), gps_leap_s=get("gps_leap_s", int, GPS_UTC_LEAP_S),
        format_version=version,
        extra={k: v for k, v in d.items() if k not in _KNOWN_HEADER_KEYS and type(k) is str},
        damage="; ".join(damage), offset=offset)


def _topic_from_map(t) -> TopicEntry | None:
    if not isinstance(t, dict):
        return None
    tid, key, typ, ver = t.get("id"), t.get("key"), t.get("type"), t.get("schema_version")
    logged = t.get("logged", True)
    if not (type(tid) is int and 0 <= tid < META_TOPIC_ID and type(key) is str
            and type(typ) is str and type(ver) is int and type(logged) is bool):
        return None
    return TopicEntry(tid, key, typ, ver, logged)


def _lenient_map(buf, start: int, stop: int) -> tuple[dict, int, str]:
    """Parse a damaged header map at buf[start:stop] as far as it goes:
    (the fields read, the map's length in bytes or -1 if it did not parse
    to its end, what went wrong). Topic entries after the damage are lost;
    those before it are kept."""
    stop = min(stop, start + HEADER_PARSE_CAP)
    if stop - start > 4096:                  # headers are a few KiB: try that much first
        d, n, why = _lenient_map(buf, start, start + 4096)
        if not why or not why.endswith("(OutOfData)"):
            return d, n, why
    up = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=HEADER_PARSE_CAP + 16)
    up.feed(bytes(buf[start:stop]))
    d = {}
    try:
        n = up.read_map_header()
        for _ in range(n):
            key = up.unpack()
            if key == "topics":
                topics = []
                d["topics"] = topics
                m = up.read_array_header()
                for _ in range(m):
                    topics.append(up.unpack())
            else:
                val = up.unpack()
                if isinstance(key, str):
                    d[key] = val
        return d, up.tell(), ""
    except Exception as e:
        return d, -1, f"header map unreadable after {up.tell()} bytes ({type(e).__name__})"


def parse_header_at(buf, pos: int, where: str = "", *, crc_range=None,
                    first: bool = True, damaged_ok: bool = True) -> tuple[LogHeader, int] | None:
    """A file header at `pos`: (header, offset where its records should
    start). The file's own header (first=True) is read even when damaged
    (header.damage says how); raises LogFormatError only if this is not an
    MRSLOG03 file at all. A header inside a file (first=False: one file
    concatenated onto another) is one if it has the exact magic (8 bytes
    random data does not produce), or a magic + version at most 2 bits off
    and a map with a topic table; if its CRC fails it is read as far as it
    parses, like the first (no table: its records are named by id).
    `crc_range(a, b)` computes CRC-32 of buf[a:b] (the scanner's, O(1 KiB))."""
    w = f"{where}: " if where else ""
    size = len(buf)
    if size - pos < _PREAMBLE.size + 4:
        if first:
            raise LogFormatError(f"{w}file too short for an MRSLOG03 header ({size} bytes)")
        return None
    magic, version, hlen = _PREAMBLE.unpack_from(buf, pos)
    magic = bytes(magic)
    damage: list[str] = []
    exact_magic = magic == MAGIC
    if not first and not exact_magic and preamble_bit_errors(buf, pos) > MAGIC_MAX_BIT_ERRORS:
        return None
    if magic != MAGIC:
        if _bit_errors(magic, MAGIC) > MAGIC_MAX_BIT_ERRORS:
            if first:
                raise LogFormatError(f"{w}bad magic {magic!r}, expected {MAGIC!r}: not an MRSLOG03 file")
            return None
        damage.append(f"magic damaged ({magic!r})")
    end = pos + _PREAMBLE.size + hlen
    fits = hlen <= MAX_HEADER_LEN and end + 4 <= size
    if fits:
        crc = crc_range(pos, end) if crc_range is not None else zlib.crc32(memoryview(buf)[pos:end])
        crc_ok = crc == _U32.unpack_from(buf, end)[0]
    else:
        crc_ok = False
    if crc_ok:
        if version != FORMAT_VERSION:
            if first:
                raise LogFormatError(f"{w}format version {version}, this reader knows {FORMAT_VERSION}")
            return None
        try:
            d = msgpack.unpackb(bytes(buf[pos + _PREAMBLE.size:end]), raw=False, strict_map_key=False)
        except Exception as e:   # a CRC-valid map that does not parse: a hostile or buggy writer
            d, _, why = _lenient_map(buf, pos + _PREAMBLE.size, end)
            damage.append(why or f"header map unreadable ({type(e).__name__})")
        return _header_from_map(d, version, damage, pos), end + 4
    if not first and not damaged_ok:
        return None
    if version != FORMAT_VERSION:
        damage.append(f"format version field damaged ({version})")
    if not fits:
        damage.append(f"header length {hlen} damaged (runs past the end of the file)")
    damage.append("header CRC mismatch: header fields may be wrong")
    d, maplen, why = _lenient_map(buf, pos + _PREAMBLE.size, size)
    if why:
        damage.append(why)
    if not first and not exact_magic and not isinstance(d.get("topics"), list):
        return None          # a damaged magic needs a map with a topic table to be a header
    if maplen >= 0:
        start = pos + _PREAMBLE.size + maplen + 4
    else:
        start = end + 4 if fits else pos + _PREAMBLE.size
    return _header_from_map(d, version, damage, pos), min(start, size)


def decode_header(buf: bytes | memoryview | mmap.mmap, where: str = "") -> tuple[LogHeader, int]:
    """Parse the file header; returns it and the offset where its records
    should start. A damaged header is read as far as it goes
    (`header.damage` says what was wrong); LogFormatError only for a file
    that is not MRSLOG03 at all."""
    return parse_header_at(buf, 0, where, first=True)


def encode_record(topic_id: int, t_recv_ns: int, payload: bytes) -> bytes:
    hdr = _REC_HDR.pack(SYNC_U16, topic_id, t_recv_ns, len(payload))
    return hdr + payload + _U32.pack(zlib.crc32(payload, zlib.crc32(hdr)))


# ---------------------------------------------------------------- writer
class LogWriteError(Exception):
    """A log write failed. `op` says what (mkdir, create, write_header,
    write, fsync, close), `path` where; the unwritten records stay buffered."""

    def __init__(self, op: str, path: str, cause: OSError | None, *, buffered_bytes: int = 0,
                 dropped_records: int = 0):
        self.op = op
        self.path = str(path)
        self.errno = getattr(cause, "errno", None)
        self.strerror = getattr(cause, "strerror", None) or (str(cause) if cause else "")
        self.buffered_bytes = buffered_bytes
        self.dropped_records = dropped_records
        name = errno_mod.errorcode.get(self.errno, "") if self.errno is not None else ""
        super().__init__(
            f"log {op} failed for {self.path}: {name + ' ' if name else ''}{self.strerror} "
            f"({buffered_bytes} bytes buffered, {dropped_records} records dropped so far)")

    @property
    def disk_full(self) -> bool:
        return self.errno in (errno_mod.ENOSPC, errno_mod.EDQUOT)


@dataclass
class LogWriterParams:
    directory: str = "logs"
    prefix: str = "flight"
    max_file_bytes: int = 512 * 1024 * 1024
    max_file_s: float = 3600.0
    flush_interval_s: float = 0.2        # write the buffer when its oldest record is this old
    flush_bytes: int = 1024 * 1024       # ... or when it holds this much
    fsync_max_age_s: float = 0.5         # fsync when the oldest unsynced record is this old
    buffer_cap_bytes: int = 64 * 1024 * 1024   # keep at most this much unwritten
    retry_interval_s: float = 1.0        # after a failure, wait this long before retrying

    def __post_init__(self) -> None:
        if not self.prefix or "/" in self.prefix or os.sep in self.prefix:
            raise ValueError(f"prefix={self.prefix!r}: must be a non-empty file name part")
        if not isinstance(self.max_file_bytes, int) or self.max_file_bytes < 4096:
            raise ValueError(f"max_file_bytes={self.max_file_bytes!r}: must be >= 4096")
        if not (math.isfinite(self.max_file_s) and self.max_file_s >= 1.0):
            raise ValueError(f"max_file_s={self.max_file_s!r}: must be >= 1 s")
        if not 0.0 < self.flush_interval_s <= self.fsync_max_age_s:
            raise ValueError(f"flush_interval_s={self.flush_interval_s!r}: allowed "
                             f"0 < flush_interval_s <= fsync_max_age_s ({self.fsync_max_age_s})")
        if not 0.0 < self.fsync_max_age_s <= 0.9:
            raise ValueError(f"fsync_max_age_s={self.fsync_max_age_s!r}: allowed 0..0.9 s "
                             f"(at most 1 s of data at risk)")
        if not isinstance(self.flush_bytes, int) or self.flush_bytes < 1:
            raise ValueError(f"flush_bytes={self.flush_bytes!r}: must be >= 1")
        if not isinstance(self.buffer_cap_bytes, int) or self.buffer_cap_bytes < self.flush_bytes:
            raise ValueError(f"buffer_cap_bytes={self.buffer_cap_bytes!r}: must be >= flush_bytes")
        if not 0.0 <= self.retry_interval_s <= 60.0:
            raise ValueError(f"retry_interval_s={self.retry_interval_s!r}: allowed 0..60 s")


@dataclass
class LogWriterStats:
    records_appended: int = 0
    records_written: int = 0
    bytes_written: int = 0            # file bytes, headers included
    records_dropped: int = 0          # past buffer_cap_bytes
    bytes_dropped: int = 0
    buffered_bytes: int = 0
    files_opened: int = 0
    writes: int = 0
    fsyncs: int = 0
    write_errors: int = 0
    last_error: str = ""
    current_path: str = ""


def _walk_records(buf: bytearray, limit: int) -> tuple[int, int]:
    """(offset, count) of the last record boundary <= limit in a buffer of
    well-formed records."""
    off = n = 0
    size = len(buf)
    while off + REC_HEADER_LEN <= size:
        (plen,) = _U32.unpack_from(buf, off + 12)
        end = off + REC_OVERHEAD + plen
        if end > limit:
            break
        off = end
        n += 1
    return off, n


class LogWriter:
    """Append records, call `tick()` often (>= 10 Hz), `close()` at the end.

    append() never does I/O; tick()/flush()/close() do and raise
    LogWriteError on failure, keeping the data buffered for the next try.
    Not thread-safe: call it from one thread (or behind one lock)."""

    def __init__(self, params: LogWriterParams, *, site: str, topics: Sequence[TopicEntry],
                 host: str | None = None, writer: str = "beacon-tracker logger",
                 gps_leap_s: int = GPS_UTC_LEAP_S,
                 wall_clock_ns: Callable[[], int] = time.time_ns,
                 monotonic_s: Callable[[], float] = time.monotonic):
        self.params = params
        ids = [t.id for t in topics]
        for t in topics:
            if not 0 <= t.id < META_TOPIC_ID:
                raise ValueError(f"topic {t.key!r}: id={t.id!r}: allowed 0..0xFFFE")
        if len(set(ids)) != len(ids):
            raise ValueError(f"topic ids not unique: {sorted(ids)}")
        self.site = site
        self.topics = tuple(topics)
        self.host = host if host is not None else socket.gethostname()
        self.writer = writer
        self.gps_leap_s = gps_leap_s
        self.session = uuid.uuid4().hex[:16]
        self._topic_ids = frozenset(ids)
        self._wall = wall_clock_ns
        self._mono = monotonic_s
        self._buf = bytearray()
        self._buf_records = 0
        self._t_oldest_unwritten: float | None = None
        self._t_oldest_unsynced: float | None = None
        self._fd: int | None = None
        self._path = ""
        self._file_size = 0
        self._file_records = 0
        self._file_opened_s = 0.0
        self._next_index = 0
        self._rotate_due = False
        self._t_retry_s = -math.inf
        self._drop_pending: list[int] | None = None   # [records, bytes, t_first_ns, t_last_ns]
        self.files: list[str] = []
        self.stats = LogWriterStats()

    # ------------------------------------------------------------- records
    def append(self, topic_id: int, t_recv_ns: int, payload: bytes) -> bool:
        """Buffer one record. False if it was dropped (buffer at its cap)."""
        if topic_id not in self._topic_ids:
            raise ValueError(f"topic_id={topic_id!r}: not in this log's topic table")
        return self._append(topic_id, t_recv_ns, payload)

    def _append(self, topic_id: int, t_recv_ns: int, payload: bytes) -> bool:
        n = len(payload)
        if n > MAX_PAYLOAD_LEN:
            raise ValueError(f"payload of {n} bytes: at most {MAX_PAYLOAD_LEN}")
        st = self.stats
        buf = self._buf
        if len(buf) + n + REC_OVERHEAD > self.params.buffer_cap_bytes:
            st.records_dropped += 1
            st.bytes_dropped += n + REC_OVERHEAD
            d = self._drop_pending
            if d is None:
                self._drop_pending = [1, n + REC_OVERHEAD, t_recv_ns, t_recv_ns]
            else:
                d[0] += 1
                d[1] += n + REC_OVERHEAD
                d[3] = t_recv_ns
            return False
        hdr = _REC_HDR.pack(SYNC_U16, topic_id, t_recv_ns, n)
        buf += hdr
        buf += payload
        buf += _U32.pack(zlib.crc32(payload, zlib.crc32(hdr)))
        self._buf_records += 1
        st.records_appended += 1
        if self._t_oldest_unwritten is None:
            self._t_oldest_unwritten = self._mono()
        return True

    # ------------------------------------------------------------- policy
    @property
    def current_path(self) -> str:
        return self._path

    @property
    def buffered_bytes(self) -> int:
        return len(self._buf)

    def tick(self, now_s: float | None = None) -> None:
        """Apply the flush/fsync/rotation policy. Raises LogWriteError."""
        now = self._mono() if now_s is None else now_s
        if now < self._t_retry_s:
            return
        p = self.params
        if self._fd is not None and now - self._file_opened_s >= p.max_file_s:
            self._rotate_due = True
        t_old = self._t_oldest_unwritten
        if self._buf and (len(self._buf) >= p.flush_bytes or self._rotate_due
                          or (t_old is not None and now - t_old >= p.flush_interval_s)):
            self._guarded(self._write_buffer, now)
        if self._t_oldest_unsynced is not None and now - self._t_oldest_unsynced >= p.fsync_max_age_s:
            self._guarded(self._fsync, now)
        if self._rotate_due and not self._buf and self._fd is not None:
            self._guarded(self._close_file, now)
            self._rotate_due = False

    def flush(self, fsync: bool = True) -> None:
        """Write everything buffered now (and fsync). Raises LogWriteError."""
        now = self._mono()
        if self._buf:
            self._guarded(self._write_buffer, now)
        if fsync and self._t_oldest_unsynced is not None:
            self._guarded(self._fsync, now)

    def rotate(self) -> None:
        """Start a new file at the next write."""
        self._rotate_due = True

    def close(self) -> None:
        """Flush, fsync and close. Raises LogWriteError (data stays buffered)."""
        self.flush(fsync=True)
        if self._fd is not None:
            self._guarded(self._close_file, self._mono())

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------- I/O
    def _guarded(self, fn, now: float) -> None:
        try:
            fn(now)
        except LogWriteError as e:
            self.stats.write_errors += 1
            self.stats.last_error = str(e)
            self.stats.buffered_bytes = len(self._buf)
            self._t_retry_s = now + self.params.retry_interval_s
            raise
        self.stats.buffered_bytes = len(self._buf)

    def _error(self, op: str, path: str, e: OSError | None) -> LogWriteError:
        return LogWriteError(op, path, e, buffered_bytes=len(self._buf),
                             dropped_records=self.stats.records_dropped)

    def _open_new_file(self, now: float) -> None:
        p = self.params
        d = p.directory
        try:
            os.makedirs(d, exist_ok=True)
        except OSError as e:
            raise self._error("mkdir", d, e) from e
        t_ns = self._wall()
        stamp = datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        for _ in range(1000):
            n = self._next_index
            path = os.path.join(d, f"{p.prefix}_{stamp}_{n:04d}{FILE_SUFFIX}")
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND
                             | getattr(os, "O_CLOEXEC", 0), 0o644)
                break
            except FileExistsError:
                self._next_index += 1
            except OSError as e:
                raise self._error("create", path, e) from e
        else:  # pragma: no cover - 1000 files in one second
            raise self._error("create", d, OSError(errno_mod.EEXIST, "no free file name"))
        header = LogHeader(site=self.site, t_start_ns=t_ns,
                           gps_week=gps_week_of(t_ns, self.gps_leap_s), host=self.host,
                           writer=self.writer, topics=self.topics, session=self.session,
                           file_index=n, gps_leap_s=self.gps_leap_s).encode()
        try:
            self._write_all(fd, header)
        except OSError as e:
            try:
                os.close(fd)
                os.unlink(path)
            except OSError:
                pass
            raise self._error("write_header", path, e) from e
        self._next_index = n + 1
        self._fd = fd
        self._path = path
        self._file_size = len(header)
        self._file_records = 0
        self._file_opened_s = now
        self._rotate_due = False
        self.files.append(path)
        self.stats.files_opened += 1
        self.stats.bytes_written += len(header)
        self.stats.current_path = path
        if self._t_oldest_unsynced is None:
            self._t_oldest_unsynced = now

    @staticmethod
    def _write_all(fd: int, data) -> None:
        with memoryview(data) as mv:
            off = 0
            while off < len(mv):
                try:
                    off += os.write(fd, mv[off:])
                except OSError as e:
                    e.bytes_written = off  # type: ignore[attr-defined]
                    raise

    def _write_buffer(self, now: float) -> None:
        p = self.params
        buf = self._buf
        while buf:
            if self._fd is None:
                self._open_new_file(now)
            room = p.max_file_bytes - self._file_size
            chunk, nrec = len(buf), self._buf_records
            split = False
            if chunk > room:
                chunk, nrec = _walk_records(buf, room)
                if chunk == 0 and self._file_records == 0:
                    chunk, nrec = _walk_records(buf, REC_OVERHEAD + _U32.unpack_from(buf, 12)[0])
                split = True
            if chunk:
                # an immutable copy: a view of `buf` kept alive by an exception's
                # traceback would stop the buffer from being resized
                data = bytes(buf) if chunk == len(buf) else bytes(memoryview(buf)[:chunk])
                try:
                    self._write_all(self._fd, data)
                except OSError as e:
                    done = getattr(e, "bytes_written", 0)
                    self._after_partial_write(done)
                    if e.errno not in (errno_mod.ENOSPC, errno_mod.EDQUOT):
                        self._abandon_file()        # a broken file: the next try opens a new one
                    raise self._error("write", self._path, e) from e
                self._consumed(chunk, nrec, now)
            if split:
                self._close_file(now)
        self._t_oldest_unwritten = None
        if self._drop_pending is not None and self._log_drops():
            self._write_buffer(now)          # the meta record goes out with this write

    def _consumed(self, nbytes: int, nrec: int, now: float) -> None:
        del self._buf[:nbytes]
        self._buf_records -= nrec
        self._file_size += nbytes
        self._file_records += nrec
        st = self.stats
        st.records_written += nrec
        st.bytes_written += nbytes
        st.writes += 1
        t_rec = self._t_oldest_unwritten if self._t_oldest_unwritten is not None else now
        if self._t_oldest_unsynced is None or t_rec < self._t_oldest_unsynced:
            self._t_oldest_unsynced = t_rec

    def _after_partial_write(self, done: int) -> None:
        """Keep the file ending on a record boundary after a failed write."""
        if done <= 0:
            return
        boundary, nrec = _walk_records(self._buf, done)
        if boundary < done:
            try:
                os.ftruncate(self._fd, self._file_size + boundary)
            except OSError:
                pass            # the reader skips a torn record anyway
        if boundary:
            self._consumed(boundary, nrec, self._mono())

    def _abandon_file(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
        self._fd = None
        self._t_oldest_unsynced = None

    def _fsync(self, now: float) -> None:
        if self._fd is None:
            self._t_oldest_unsynced = None
            return
        try:
            os.fsync(self._fd)
        except OSError as e:
            raise self._error("fsync", self._path, e) from e
        self.stats.fsyncs += 1
        self._t_oldest_unsynced = None

    def _close_file(self, now: float) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.fsync(fd)
            self.stats.fsyncs += 1
        except OSError as e:
            try:
                os.close(fd)
            except OSError:
                pass
            raise self._error("fsync", self._path, e) from e
        finally:
            self._t_oldest_unsynced = None
        try:
            os.close(fd)
        except OSError as e:
            raise self._error("close", self._path, e) from e

    def _log_drops(self) -> bool:
        """Buffer a meta record saying what was dropped (True if buffered)."""
        recs, nbytes, t0, t1 = self._drop_pending
        payload = msgpack.packb({"event": "dropped", "records": recs, "bytes": nbytes,
                                 "t_first_ns": t0, "t_last_ns": t1,
                                 "total_dropped": self.stats.records_dropped}, use_bin_type=True)
        if len(self._buf) + len(payload) + REC_OVERHEAD <= self.params.buffer_cap_bytes:
            self._drop_pending = None
            self._append(META_TOPIC_ID, self._wall(), payload)
            self.stats.records_appended -= 1        # not a caller's record
            return True
        return False


# ---------------------------------------------------------------- reader
@dataclass(frozen=True, slots=True)
class LogRecord:
    topic_id: int
    t_recv_ns: int
    payload: bytes
    offset: int              # file offset of the record's sync marker
    section: int = 0         # which file header names its topic: index into LogReader.headers


@dataclass
class ReadStats:
    records: int = 0                 # valid records (meta included)
    meta_records: int = 0
    unknown_topic_records: int = 0   # valid CRC, topic id not in the table
    corrupt_regions: int = 0         # invalid spans followed by a valid record
    corrupt_bytes: int = 0
    torn_tail_bytes: int = 0         # invalid bytes at the end (power cut mid-record)
    headers: int = 1                 # file headers read (> 1: files concatenated)
    damaged_headers: int = 0
    header_damage: list[str] = field(default_factory=list)   # per damaged header, what (first 100)
    bad_meta_records: int = 0        # meta records (valid CRC) whose content is unreadable
    warnings: list[str] = field(default_factory=list)

    def _warn(self, msg: str) -> None:
        n = len(self.warnings)
        if n < WARNINGS_MAX:
            log.warning("%s", msg)
            self.warnings.append(msg)
        elif n == WARNINGS_MAX:
            log.warning("%s (further warnings about this file not shown; the counts go on)", msg)
            self.warnings.append("... further warnings not shown")


WARNINGS_MAX = 100       # per read pass: a hostile file must not flood the log
DAMAGED_HEADERS_MAX = 256   # damaged file headers read per file; past that only intact ones
                            # (CRC) start a new topic table, the rest is corrupt bytes


# --- CRC-32 of any byte range in O(1 KiB), for linear-time resynchronisation.
# crc32(A + B) = shift(crc32(A), len(B)) ^ crc32(B), where shift(c, L) is the
# CRC register advanced over L zero bytes without conditioning (a linear map,
# zlib's crc32_combine). With the CRC of every prefix buf[:k * _CK] kept as a
# checkpoint, crc32(buf[a:b]) = P(b) ^ shift(P(a), b - a): a range costs two
# short CRCs (< _CK bytes each) and one shift, however long it is.
_CK = 256
_SHIFT_LEVELS = 27               # shifts up to 2^27 bytes (records and headers are <= 16 MiB)
_shift_tables: list | None = None


def _shift_tables_build() -> list:
    """Per power of two 2^k: the shift-by-2^k map as four 256-entry byte
    tables (one per byte of the register)."""
    f = 0xFFFFFFFF
    cols = [zlib.crc32(b"\0", (1 << i) ^ f) ^ f for i in range(32)]   # shift by one byte

    def apply(cs, v):
        r = i = 0
        while v:
            if v & 1:
                r ^= cs[i]
            v >>= 1
            i += 1
        return r

    tables = []
    for _ in range(_SHIFT_LEVELS):
        level = []
        for j in range(4):
            t = [0] * 256
            for v in range(1, 256):
                low = v & -v
                t[v] = t[v ^ low] ^ cols[8 * j + low.bit_length() - 1]
            level.append(t)
        tables.append(tuple(level))
        cols = [apply(cols, c) for c in cols]                         # shift by twice as much
    return tables


_shift_seen: dict[int, int] = {}          # shift length -> times asked
_shift_direct: dict[int, tuple] = {}     # shift length -> its own byte tables (lengths asked often)


def _tables_for(nbytes: int) -> tuple:
    """The four byte tables of the shift-by-nbytes map itself."""
    cols = [_shift_by_levels(1 << i, nbytes) for i in range(32)]
    level = []
    for j in range(4):
        t = [0] * 256
        for v in range(1, 256):
            low = v & -v
            t[v] = t[v ^ low] ^ cols[8 * j + low.bit_length() - 1]
        level.append(t)
    return tuple(level)


def crc32_shift(crc: int, nbytes: int) -> int:
    """shift(crc, nbytes) above: crc32(A + B) == crc32_shift(crc32(A), len(B)) ^ crc32(B)."""
    global _shift_tables
    tb = _shift_tables
    if tb is None:
        tb = _shift_tables = _shift_tables_build()
    direct = _shift_direct.get(nbytes)
    if direct is not None:
        t0, t1, t2, t3 = direct
        return t0[crc & 255] ^ t1[(crc >> 8) & 255] ^ t2[(crc >> 16) & 255] ^ t3[crc >> 24]
    seen = _shift_seen.get(nbytes, 0) + 1
    if seen >= 64 and len(_shift_direct) < 16:
        # a length asked for again and again (a hostile run of equal headers):
        # its own tables cost ~1 ms once and make every later shift 4 lookups
        _shift_direct[nbytes] = _tables_for(nbytes)
    elif len(_shift_seen) < 4096:
        _shift_seen[nbytes] = seen
    return _shift_by_levels(crc, nbytes)


def _shift_by_levels(crc: int, nbytes: int) -> int:
    tb = _shift_tables
    k = 0
    while nbytes:
        if nbytes & 1:
            t0, t1, t2, t3 = tb[k]
            crc = t0[crc & 255] ^ t1[(crc >> 8) & 255] ^ t2[(crc >> 16) & 255] ^ t3[crc >> 24]
        nbytes >>= 1
        k += 1
    return crc


DIRECT_CRC_MAX = 4096   # a range up to this long is CRC'd directly, longer ones by checkpoints


class _Scanner:
    """Validation and resynchronisation over a file image, linear in its size
    on any input: every record candidate costs O(DIRECT_CRC_MAX) however long
    it claims to be, and each is tested at most once per pass."""

    def __init__(self, buf, start: int, where: str, stats: ReadStats):
        self.buf = buf
        self.mv = memoryview(buf)
        self.start = start
        self.end = len(buf)
        self.where = where
        self.stats = stats
        self._ckpt = [0]                     # crc32(buf[:k * _CK])
        self._hdr_from = -1                  # next_header cache: searched from here ...
        self._hdr_at = -1                    # ... and found this (-1: none up to the end)
        self._hdr_cache: dict[int, tuple[LogHeader, int] | None] = {}

    # ---- CRC of a range
    def _prefix_crc(self, x: int) -> int:
        ck = self._ckpt
        k = x // _CK
        if k >= len(ck):
            mv, c = self.mv, ck[-1]
            for j in range(len(ck), k + 1):
                c = zlib.crc32(mv[(j - 1) * _CK:j * _CK], c)
                ck.append(c)
        base = k * _CK
        return zlib.crc32(self.mv[base:x], ck[k]) if x > base else ck[k]

    def crc_range(self, a: int, b: int) -> int:
        if b - a <= DIRECT_CRC_MAX:
            return zlib.crc32(self.mv[a:b])
        return self._prefix_crc(b) ^ crc32_shift(self._prefix_crc(a), b - a)

    # ---- records
    def valid_at(self, pos: int) -> int:
        """End offset of a valid record at pos, or -1."""
        end = self.end
        if end - pos < REC_OVERHEAD:
            return -1
        sync, _tid, _t, n = _REC_HDR.unpack_from(self.buf, pos)
        rec_end = pos + REC_OVERHEAD + n
        if sync != SYNC_U16 or n > MAX_PAYLOAD_LEN or rec_end > end:
            return -1
        if self.crc_range(pos, rec_end - 4) != _U32.unpack_from(self.buf, rec_end - 4)[0]:
            return -1
        return rec_end

    # ---- headers of concatenated files
    def header_at(self, pos: int) -> tuple[LogHeader, int] | None:
        """(header, first record offset) of a file header at pos, or None."""
        got = self._hdr_cache.get(pos, False)
        if got is False:
            got = parse_header_at(self.buf, pos, self.where, crc_range=self.crc_range, first=False,
                                  damaged_ok=self.stats.damaged_headers < DAMAGED_HEADERS_MAX)
            if len(self._hdr_cache) > 64:
                self._hdr_cache.clear()
            self._hdr_cache[pos] = got
        return got

    def next_header(self, pos: int) -> int:
        """Offset of the first file header at or after pos, or -1. Cached:
        reading goes forward, so the file is searched once per pass."""
        if 0 <= self._hdr_from <= pos and (self._hdr_at < 0 or self._hdr_at >= pos):
            return self._hdr_at
        q = pos
        find = self.buf.find
        while True:
            q = find(MAGIC, q, self.end)
            if q < 0 or self.header_at(q) is not None:
                break
            q += 1
        self._hdr_from, self._hdr_at = pos, q
        return q

    def resync(self, bad_pos: int) -> int:
        """Offset of the next valid record (or file header) after an invalid
        record at bad_pos, or -1 (then the rest is a torn tail). Updates the
        stats."""
        find = self.buf.find
        pos = bad_pos + 1
        h = self.next_header(pos)
        limit = h if h >= 0 else self.end
        while True:
            p = find(SYNC, pos, limit)
            if p < 0:
                p = h
                break
            if self.valid_at(p) >= 0:
                break
            pos = p + 1
        q = self.damaged_header_in(bad_pos, p if p >= 0 else self.end)
        if q >= 0:
            p = h = q
        if p >= 0:
            self.stats.corrupt_regions += 1
            self.stats.corrupt_bytes += p - bad_pos
            self.stats._warn(f"{self.where}: skipped {p - bad_pos} corrupt bytes at offset "
                             f"{bad_pos} (resynchronised at {p}"
                             + (", a file header)" if p == h else ")"))
            return p
        self.stats.torn_tail_bytes += self.end - bad_pos
        self.stats._warn(f"{self.where}: torn tail of {self.end - bad_pos} bytes at offset {bad_pos} "
                         f"skipped")
        return -1

    def near_header(self, pos: int) -> bool:
        """A file header (its preamble at most 2 bits off) may start at pos."""
        b = self.buf
        return (b[pos:pos + 4] == _PREAMBLE_START[:4] or b[pos + 4:pos + 8] == _PREAMBLE_START[4:8]) \
            and preamble_bit_errors(b, pos) <= MAGIC_MAX_BIT_ERRORS

    def damaged_header_in(self, a: int, b: int) -> int:
        """First offset in [a, b) of a file header whose magic was damaged
        (one of its halves intact), or -1. Exact magics are next_header's."""
        find = self.buf.find
        best = -1
        for half, back in ((_PREAMBLE_START[:4], 0), (_PREAMBLE_START[4:8], 4)):
            q = find(half, a + back, b + back)
            while q >= 0:
                c = q - back
                if a <= c < b and (best < 0 or c < best) and self.buf[c:c + 8] != MAGIC \
                        and self.near_header(c) and self.header_at(c) is not None:
                    best = c
                    break
                q = find(half, q + 1, b + back)
        return best

    def first_record(self, header: LogHeader, start: int) -> int:
        """Where reading starts after a file header: `start`, unless the
        header is damaged and no record starts there; then the first valid
        record (or file header) after the header's magic, or the end."""
        if not header.damage or start >= self.end or self.valid_at(start) >= 0:
            return start
        base = header.offset + _PREAMBLE.size
        find = self.buf.find
        h = self.next_header(header.offset + 1)
        limit = h if h >= 0 else self.end
        pos = base
        while True:
            p = find(SYNC, pos, limit)
            if p < 0:
                return h if h >= 0 else self.end
            if self.valid_at(p) >= 0:
                return p
            pos = p + 1

    def enter_header(self, hdr: LogHeader, start: int, headers: list) -> int:
        """Account a file header met while reading; returns where its records start."""
        st = self.stats
        if hdr.offset > 0:
            st.headers += 1
            st._warn(f"{self.where}: another file's header at offset {hdr.offset} "
                     f"(files concatenated): its records use its own topic table")
        headers.append(hdr)
        first = self.first_record(hdr, start)
        if hdr.damage:
            st.damaged_headers += 1
            if len(st.header_damage) < WARNINGS_MAX:
                st.header_damage.append(f"offset {hdr.offset}: {hdr.damage}")
            st._warn(f"{self.where}: damaged file header at offset {hdr.offset}: {hdr.damage}; "
                     f"{len(hdr.topics)} topic(s) read from it, records read from offset {first}")
        return first

    def close(self) -> None:
        self.mv.release()


class LogReader:
    """Read one MRSLOG03 file. `header`, iterate records, `stats` after.

    Never raises on damage: damaged records are skipped, counted and warned
    about; a damaged file header is read as far as it goes and said so
    (`header.damage`, `stats.header_damage`). A file with another file
    concatenated onto it is read with each file's own topic table
    (`headers`, `LogRecord.section`). Raises LogFormatError only for a file
    that is not MRSLOG03 at all."""

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)
        self._f = open(self.path, "rb")
        try:
            size = os.fstat(self._f.fileno()).st_size
            if size == 0:
                raise LogFormatError(f"{self.path}: empty file")
            self._buf = mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ)
            self.header, self._start = decode_header(self._buf, self.path)
        except Exception:
            self.close()
            raise
        self.headers: list[LogHeader] = [self.header]
        self.stats = ReadStats()

    @property
    def data_offset(self) -> int:
        return self._start

    def close(self) -> None:
        buf = getattr(self, "_buf", None)
        if buf is not None:
            try:
                buf.close()
            except BufferError:  # pragma: no cover - a live iterator still holds a view
                pass
            self._buf = None
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> "LogReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[LogRecord]:
        return self.records()

    def topic_table(self, rec: LogRecord) -> dict[int, TopicEntry]:
        """The topic table that names `rec`'s topic id."""
        return self._tables[rec.section]

    def records(self, include_meta: bool = False) -> Iterator[LogRecord]:
        """Every valid record in file order (resets `stats` and `headers`)."""
        self.stats = st = ReadStats()
        headers: list[LogHeader] = []
        self.headers = headers
        self._tables = tables = []
        sc = _Scanner(self._buf, self._start, self.path, st)
        buf, mv, end = self._buf, sc.mv, sc.end
        pos = sc.enter_header(self.header, self._start, headers)
        topics = self.header.topic_by_id()
        tables.append(topics)
        section = 0
        unpack, u32, crc32 = _REC_HDR.unpack_from, _U32.unpack_from, zlib.crc32
        try:
            while pos < end:
                if end - pos >= REC_OVERHEAD:
                    sync, tid, t_ns, n = unpack(buf, pos)
                    body_end = pos + REC_HEADER_LEN + n
                    if (sync == SYNC_U16 and n <= MAX_PAYLOAD_LEN and body_end + 4 <= end
                            and (crc32(mv[pos:body_end]) if n <= DIRECT_CRC_MAX
                                 else sc.crc_range(pos, body_end)) == u32(buf, body_end)[0]):
                        st.records += 1
                        if tid == META_TOPIC_ID:
                            st.meta_records += 1
                            if not include_meta:
                                pos = body_end + 4
                                continue
                        elif tid not in topics:
                            st.unknown_topic_records += 1
                        yield LogRecord(tid, t_ns, buf[pos + REC_HEADER_LEN:body_end], pos, section)
                        pos = body_end + 4
                        continue
                if buf[pos:pos + 8] == MAGIC or sc.near_header(pos):
                    got = sc.header_at(pos)
                    if got is not None:
                        pos = sc.enter_header(got[0], got[1], headers)
                        topics = got[0].topic_by_id()
                        tables.append(topics)
                        section += 1
                        continue
                pos = sc.resync(pos)
                if pos < 0:
                    break
        finally:
            sc.close()

    def read_bulk(self) -> "RecordBatch":
        return _bulk(bytes(self._buf), self.header, self._start, self.path)


@dataclass
class RecordBatch:
    """Columnar view of a file's valid records (meta records excluded).
    `data` holds the whole file image; payload i is
    data[payload_offset[i] : payload_offset[i] + payload_len[i]].
    `headers[section[i]]` is the file header whose topic table names
    record i's topic (one header unless files were concatenated)."""

    header: LogHeader
    topic_id: np.ndarray          # uint16
    t_recv_ns: np.ndarray         # int64
    payload_offset: np.ndarray    # int64
    payload_len: np.ndarray       # uint32
    data: bytes
    stats: ReadStats
    meta: list[dict] = field(default_factory=list)   # decoded writer meta records (maps only)
    headers: list[LogHeader] = field(default_factory=list)
    section: np.ndarray | None = None                # uint32, per record

    def __len__(self) -> int:
        return len(self.topic_id)

    def payload(self, i: int) -> bytes:
        o = int(self.payload_offset[i])
        return self.data[o:o + int(self.payload_len[i])]

    def payloads(self, indices: Iterable[int] | None = None) -> list[bytes]:
        d, off, ln = self.data, self.payload_offset.tolist(), self.payload_len.tolist()
        idx = range(len(off)) if indices is None else indices
        return [d[off[i]:off[i] + ln[i]] for i in idx]

    def indices_of(self, topic_id: int, section: int | None = None) -> np.ndarray:
        m = self.topic_id == topic_id
        if section is not None and self.section is not None:
            m &= self.section == section
        return np.flatnonzero(m)


def _meta_map(payload: bytes, where: str, offset: int, st: ReadStats) -> dict | None:
    """A meta record's map, or None (counted, warned) if its payload is not
    a msgpack map with a str `event`."""
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as e:
        why = f"not msgpack ({type(e).__name__})"
    else:
        if isinstance(m, dict) and type(m.get("event")) is str:
            return m
        why = f"payload is a {type(m).__name__}" if not isinstance(m, dict) else "no str 'event'"
    st.bad_meta_records += 1
    st._warn(f"{where}: meta record at offset {offset} unreadable: {why}")
    return None


def meta_dropped_records(m: dict) -> int | None:
    """The record count of a `dropped` meta record, None if the field is
    missing or not a count (a non-negative int)."""
    v = m.get("records")
    return v if type(v) is int and 0 <= v < (1 << 63) else None


def _bulk(data: bytes, header: LogHeader, start: int, where: str) -> RecordBatch:
    st = ReadStats()
    sc = _Scanner(data, start, where, st)
    mv, end = sc.mv, sc.end
    unpack, u32, crc32 = _REC_HDR.unpack_from, _U32.unpack_from, zlib.crc32
    headers: list[LogHeader] = []
    # the loop only validates and keeps each record's offset; the columns are
    # then gathered from the file image with numpy
    offs: list[int] = []
    sec_starts: list[int] = []       # index of the first record of each header's section
    meta: list[dict] = []
    a_off = offs.append
    pos = sc.enter_header(header, start, headers)
    sec_starts.append(0)
    n_meta = 0
    try:
        while pos < end:
            if end - pos >= REC_OVERHEAD:
                sync, tid, _t, n = unpack(data, pos)
                body_end = pos + REC_HEADER_LEN + n
                if (sync == SYNC_U16 and n <= MAX_PAYLOAD_LEN and body_end + 4 <= end
                        and (crc32(mv[pos:body_end]) if n <= DIRECT_CRC_MAX
                             else sc.crc_range(pos, body_end)) == u32(data, body_end)[0]):
                    if tid == META_TOPIC_ID:
                        n_meta += 1
                        m = _meta_map(data[pos + REC_HEADER_LEN:body_end], where, pos, st)
                        if m is not None:
                            meta.append(m)
                    else:
                        a_off(pos)
                    pos = body_end + 4
                    continue
            if data[pos:pos + 8] == MAGIC or sc.near_header(pos):
                got = sc.header_at(pos)
                if got is not None:
                    pos = sc.enter_header(got[0], got[1], headers)
                    sec_starts.append(len(offs))
                    continue
            pos = sc.resync(pos)
            if pos < 0:
                break
    finally:
        sc.close()
    st.meta_records = n_meta
    st.records = len(offs) + n_meta
    rec_off = np.array(offs, dtype=np.int64)
    img = np.frombuffer(data, dtype=np.uint8)
    heads = img[rec_off[:, None] + np.arange(REC_HEADER_LEN)] if len(offs) else np.zeros((0, 16), np.uint8)
    heads = np.ascontiguousarray(heads)
    tid_arr = heads[:, 2:4].copy().view("<u2").ravel().astype(np.uint16)
    t_arr = heads[:, 4:12].copy().view("<i8").ravel().astype(np.int64)
    len_arr = heads[:, 12:16].copy().view("<u4").ravel().astype(np.uint32)
    section = (np.searchsorted(np.array(sec_starts, dtype=np.int64), np.arange(len(offs)),
                               side="right") - 1).astype(np.uint32)
    known = np.array([(k << 16) | t.id for k, h in enumerate(headers) for t in h.topics],
                     dtype=np.int64)
    st.unknown_topic_records = int(len(offs) - np.isin(
        (section.astype(np.int64) << 16) | tid_arr.astype(np.int64), known).sum())
    return RecordBatch(header, tid_arr, t_arr, rec_off + REC_HEADER_LEN, len_arr, data, st, meta,
                       headers, section)


def read_bulk(path: str | os.PathLike) -> RecordBatch:
    """Fast path: read a whole file into columns (topic id, time, payload
    offset/length). Same validation, resync and header rules as LogReader."""
    p = str(path)
    with open(p, "rb") as f:
        data = f.read()
    if not data:
        raise LogFormatError(f"{p}: empty file")
    header, start = decode_header(data, p)
    return _bulk(data, header, start, p)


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
