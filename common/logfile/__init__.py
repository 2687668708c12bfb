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

The package: `fileformat` (constants, header, records), `writer`, `reader`,
`info`; every public name is importable from `common.logfile`.
"""

from common.logfile.fileformat import (  # noqa: F401
    FILE_SUFFIX,
    FORMAT_VERSION,
    GPS_UTC_LEAP_S,
    HEADER_PARSE_CAP,
    MAGIC,
    MAGIC_MAX_BIT_ERRORS,
    MAX_HEADER_LEN,
    MAX_PAYLOAD_LEN,
    META_TOPIC_ID,
    META_TOPIC_KEY,
    REC_HEADER_LEN,
    REC_OVERHEAD,
    SYNC,
    SYNC_U16,
    LogFormatError,
    LogHeader,
    TopicEntry,
    decode_header,
    encode_record,
    log,
    parse_header_at,
    preamble_bit_errors,
)
from common.logfile.info import (  # noqa: F401
    LogInfo,
    SeqExtractor,
    TopicInfo,
    info,
    list_log_files,
)
from common.logfile.reader import (  # noqa: F401
    DAMAGED_HEADERS_MAX,
    DIRECT_CRC_MAX,
    WARNINGS_MAX,
    LogReader,
    LogRecord,
    ReadStats,
    RecordBatch,
    crc32_shift,
    meta_dropped_records,
    read_bulk,
)
from common.logfile.writer import (  # noqa: F401
    LogWriteError,
    LogWriter,
    LogWriterParams,
    LogWriterStats,
)
