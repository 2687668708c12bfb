"""MRSLOG03 format: constants, the file header (encode, decode, damaged-header
parsing) and the record encoding. Byte layout: docs/wire/mrslog03.md.
"""

from __future__ import annotations

import logging
import mmap
import struct
import zlib
from dataclasses import dataclass, field

import msgpack

from common.gpstime import LEAP_SECONDS_DEFAULT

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
