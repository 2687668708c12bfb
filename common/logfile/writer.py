"""MRSLOG03 writer: batched, rotating, crash-safe (see common/logfile/__init__.py).
"""

from __future__ import annotations

import errno as errno_mod
import math
import os
import socket
import time
import uuid
import zlib
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Callable, Sequence

import msgpack

from common.gpstime import gps_week_of
from common.logfile.fileformat import (
    _REC_HDR,
    _U32,
    FILE_SUFFIX,
    GPS_UTC_LEAP_S,
    MAX_PAYLOAD_LEN,
    META_TOPIC_ID,
    REC_HEADER_LEN,
    REC_OVERHEAD,
    SYNC_U16,
    LogHeader,
    TopicEntry,
)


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
