"""MRSLOG03 reader: streaming and bulk reads that keep every intact record of a
damaged file, with linear-time resynchronisation on any input.
"""

from __future__ import annotations

import mmap
import os
import zlib
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import msgpack
import numpy as np

from common.logfile.fileformat import (
    _PREAMBLE,
    _PREAMBLE_START,
    _REC_HDR,
    _U32,
    MAGIC,
    MAGIC_MAX_BIT_ERRORS,
    MAX_PAYLOAD_LEN,
    META_TOPIC_ID,
    REC_HEADER_LEN,
    REC_OVERHEAD,
    SYNC,
    SYNC_U16,
    LogFormatError,
    LogHeader,
    TopicEntry,
    decode_header,
    log,
    parse_header_at,
    preamble_bit_errors,
)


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
