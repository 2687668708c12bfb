"""Gimbal serial link (USB CDC, 115 200 baud), both directions: a pure codec.

Byte-exact description: docs/wire/gimbal-link.md. C++ twin (the gimbal
firmware): firmware/lib/gimbal_command.* and firmware/lib/feedback_frame.*,
tested against this module in tests/test_firmware_host.py.

Ground -> gimbal: ASCII command lines, up to 200 Hz

    | line            | meaning                                   |
    |-----------------|-------------------------------------------|
    | E<radians>\\n    | elevation target shaft angle               |
    | A<radians>\\n    | azimuth target shaft angle (unwrapped)     |

    <radians> = [+-]?([0-9]+(.[0-9]*)?|.[0-9]+), at most 15 digits: fixed
    decimal, no exponent, no nan/inf; written with 6 decimals
    (E1.570796\\n). A line holds at most 32 bytes before its '\\n' (one
    '\\r' before the '\\n' is tolerated); |angle| <= 100 rad. Anything
    else is rejected and counted.

Gimbal -> ground: binary feedback frames and ASCII text lines on one stream

    v1, 21 bytes, every 10 FOC ticks (~200 Hz), no length, no CRC:
    | off | size | type | field                         |
    |-----|------|------|-------------------------------|
    | 0   | 1    | u8   | header 0x46 ('F')             |
    | 1   | 4    | u32  | timestamp_us (micros())       |
    | 5   | 4    | f32  | elevation shaft angle, rad    |
    | 9   | 4    | f32  | azimuth shaft angle, rad      |
    | 13  | 4    | f32  | elevation Vq, V               |
    | 17  | 4    | f32  | azimuth Vq, V                 |

    v2, 59 bytes (ours): sync AA 47, length (54; 54..200 accepted, unknown
    trailing bytes skipped), version 2, seq u16, timestamp_us u32, el/az
    angle, el/az velocity, el/az Vq, el/az applied target (f32 each),
    el/az fault state u8, el/az halt reason u8, el/az runaways u8,
    el/az spikes u16, commands accepted u16, command lines rejected u16,
    flags u8, CRC-16/CCITT-FALSE (binascii.crc_hqx(data, 0xFFFF)) over
    wire bytes 2 .. 2+length.

    text: UTF-8 lines ending in "\\r\\n" (ours: printable ASCII and tab; the
    original's halt lines carry an em dash): fault dumps, SPIKE [A] #3,
    GLITCH [E]: ..., RUNAWAY [E] #1, HALT [A]: ..., start-up prints.

All multi-byte fields little-endian, floats IEEE-754 single. v1 frames have
no CRC, so FeedbackParser resynchronises with plausibility checks (finite
values, each angle inside its axis's plausible range, |Vq| < 30 V,
timestamp advancing by 0 < dt <= 2 s from the previous frame, never
stepping back by up to 0.25 s) and by checking, for every frame, that the
next frame (or a text line) starts where this one ends: a frame is emitted
once the bytes after it are there, so a shifted frame is refused and the
output does not depend on how the stream was split. v2 frames (CRC) must
also carry finite, plausible values. The angle ranges come from the user (the gimbal service
derives them from the travel limits and the firmware's turn offset); a run
of frames that are out of range but otherwise consistent re-learns the
range (a `ParserNote` says so). It never raises on bad bytes; everything
odd is counted.
"""

from __future__ import annotations

import math
import numbers
import re
import struct
from binascii import crc_hqx
from dataclasses import dataclass
from enum import IntEnum

# The per-axis fault states carried by v2 frames are the fault machine's own
# (RUNNING 0, GLITCH_HOLD 1, RUNAWAY_PAUSE 2, HALTED 3): one definition.
from common.models.fault_machine import FaultState

__all__ = [
    "MAX_LINE_LEN", "MAX_ABS_ANGLE_RAD", "MAX_DIGITS", "COMMAND_DECIMALS", "AXES",
    "LineResult", "Command", "CommandStats", "CommandParser",
    "format_command", "parse_command_line",
    "FaultState", "HaltReason", "Feedback", "TextLine", "ParserNote", "FeedbackParser",
    "encode_feedback_v1", "encode_feedback_v2",
    "FEEDBACK_V1_HEADER", "FEEDBACK_V1_LEN", "FEEDBACK_V2_SYNC", "FEEDBACK_V2_LEN",
    "FEEDBACK_V2_LENGTH_FIELD",
]

# -- command lines, ground -> gimbal ---------------------------------------

MAX_LINE_LEN = 32  # bytes before '\n' (a final '\r' not counted)
MAX_ABS_ANGLE_RAD = 100.0
MAX_DIGITS = 15  # keeps the firmware's decimal conversion exact (mantissa < 2^53)
COMMAND_DECIMALS = 6
AXES = ("E", "A")  # elevation, azimuth

_NUMBER = re.compile(rb"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)\Z")


class LineResult(IntEnum):
    """Outcome of one command line; same codes as the C++ LineResult."""

    OK = 0
    EMPTY = 1            # nothing before '\n': ignored, not an error
    UNKNOWN_COMMAND = 2  # first byte not 'E' / 'A'
    OVERLONG = 3         # more than MAX_LINE_LEN bytes
    BAD_NUMBER = 4       # not a fixed-decimal number (nan, inf, 1e3, > 15 digits, junk)
    OUT_OF_RANGE = 5     # |angle| > MAX_ABS_ANGLE_RAD


@dataclass(frozen=True, slots=True)
class Command:
    """A parsed command: axis 'E' or 'A', target shaft angle in radians."""

    axis: str
    angle_rad: float


def _shown(value) -> str:
    """repr(value), shortened for messages (a 400-digit integer)."""
    r = repr(value)
    return r if len(r) <= 60 else f"{r[:40]}...({len(r)} characters)"


def format_command(axis: str, angle_rad: float) -> bytes:
    """`E1.570796\\n` / `A-0.349000\\n`: 6 decimals, never an exponent.

    Raises ValueError naming the argument for an unknown axis, an angle that
    is not a real number (a string such as "1.5", a bool, None), an integer
    too large for a float, a non-finite angle, or one the gimbal would refuse
    (|angle| > MAX_ABS_ANGLE_RAD)."""
    if axis not in AXES:
        raise ValueError(f"axis {axis!r}: must be 'E' or 'A'")
    if type(angle_rad) is float:  # the hot path: the pointing loop's floats
        a = angle_rad
    else:
        if isinstance(angle_rad, bool) or not isinstance(angle_rad, numbers.Real):
            raise ValueError(f"angle_rad={_shown(angle_rad)}: must be a real number (radians), "
                             f"not {type(angle_rad).__name__}")
        try:
            a = float(angle_rad)
        except OverflowError:
            raise ValueError(f"angle_rad={_shown(angle_rad)}: too large for a float; "
                             f"|angle| must be <= {MAX_ABS_ANGLE_RAD}") from None
    if not math.isfinite(a):
        raise ValueError(f"angle_rad={angle_rad!r}: must be finite")
    if abs(a) > MAX_ABS_ANGLE_RAD:
        raise ValueError(f"angle_rad={a!r}: |angle| must be <= {MAX_ABS_ANGLE_RAD}")
    text = f"{a:.{COMMAND_DECIMALS}f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]  # "-0.000000" -> "0.000000"
    return f"{axis}{text}\n".encode("ascii")


_PAIR_FORMAT = f"E%.{COMMAND_DECIMALS}f\nA%.{COMMAND_DECIMALS}f\n".encode("ascii")
_NEGATIVE_ZERO = ("-%.*f\n" % (COMMAND_DECIMALS, 0.0)).encode("ascii")


def format_command_pair(el_rad: float, az_rad: float) -> bytes:
    """format_command("E", el_rad) + format_command("A", az_rad), the same
    bytes and the same errors, formatted in one step for the common case
    (two finite floats within the range: the gimbal service's every command)."""
    if type(el_rad) is float and type(az_rad) is float and \
            -MAX_ABS_ANGLE_RAD <= el_rad <= MAX_ABS_ANGLE_RAD and \
            -MAX_ABS_ANGLE_RAD <= az_rad <= MAX_ABS_ANGLE_RAD:      # finite: NaN fails these
        text = _PAIR_FORMAT % (el_rad, az_rad)
        if _NEGATIVE_ZERO not in text:
            return text
    return format_command("E", el_rad) + format_command("A", az_rad)


def parse_command_line(line: bytes) -> tuple[LineResult, Command | None]:
    """Classify one line (the bytes before '\\n'; a final '\\r' is stripped)."""
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line:
        return LineResult.EMPTY, None
    if len(line) > MAX_LINE_LEN:
        return LineResult.OVERLONG, None
    head = line[:1]
    if head == b"E":
        axis = "E"
    elif head == b"A":
        axis = "A"
    else:
        return LineResult.UNKNOWN_COMMAND, None
    body = line[1:]
    if not _NUMBER.match(body) or sum(48 <= c <= 57 for c in body) > MAX_DIGITS:
        return LineResult.BAD_NUMBER, None
    value = float(body)
    if not math.isfinite(value):
        return LineResult.BAD_NUMBER, None
    if abs(value) > MAX_ABS_ANGLE_RAD:
        return LineResult.OUT_OF_RANGE, None
    return LineResult.OK, Command(axis, value)


@dataclass
class CommandStats:
    lines_ok: int = 0
    rejected_garbage: int = 0   # UNKNOWN_COMMAND
    rejected_overlong: int = 0  # OVERLONG
    rejected_number: int = 0    # BAD_NUMBER + OUT_OF_RANGE
    empty_lines: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_garbage + self.rejected_overlong + self.rejected_number


class CommandParser:
    """Streaming command-line parser (the gimbal simulator's side; the same
    rules as the firmware's CommandParser, which keeps at most 33 bytes of a
    line and discards the rest of an overlong one up to its '\\n')."""

    _HOLD = MAX_LINE_LEN + 1  # a full line plus its possible '\r'

    def __init__(self) -> None:
        self.stats = CommandStats()
        self._line = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[Command]:
        out: list[Command] = []
        start = 0
        n = len(data)
        while start < n:
            nl = data.find(b"\n", start)
            end = n if nl < 0 else nl
            if not self._discarding:
                self._line += data[start:end]
                if len(self._line) > self._HOLD:
                    self._discarding = True
                    self._line.clear()
            if nl < 0:
                break
            if self._discarding:
                self._count(LineResult.OVERLONG)
            else:
                res, cmd = parse_command_line(bytes(self._line))
                self._count(res)
                if cmd is not None:
                    out.append(cmd)
            self._line.clear()
            self._discarding = False
            start = nl + 1
        return out

    def _count(self, r: LineResult) -> None:
        s = self.stats
        if r is LineResult.OK:
            s.lines_ok += 1
        elif r is LineResult.EMPTY:
            s.empty_lines += 1
        elif r is LineResult.UNKNOWN_COMMAND:
            s.rejected_garbage += 1
        elif r is LineResult.OVERLONG:
            s.rejected_overlong += 1
        else:
            s.rejected_number += 1


# -- feedback, gimbal -> ground ---------------------------------------------

FEEDBACK_V1_HEADER = 0x46
FEEDBACK_V1_LEN = 21
FEEDBACK_V2_SYNC = b"\xaa\x47"
FEEDBACK_V2_LENGTH_FIELD = 54
FEEDBACK_V2_LEN = 2 + 1 + FEEDBACK_V2_LENGTH_FIELD + 2  # 59
FEEDBACK_V2_LENGTH_MIN, FEEDBACK_V2_LENGTH_MAX = 54, 200
FLAG_EL_DRIVEN, FLAG_AZ_DRIVEN, FLAG_ISOLATED = 0x01, 0x02, 0x04

_V1 = struct.Struct("<BIffff")
# length, version, seq, ts, 8 floats, 6 u8, 4 u16, flags
_V2_BODY = struct.Struct("<BBHIffffffffBBBBBBHHHHB")
_CRC = struct.Struct("<H")
_U32 = struct.Struct("<I")
assert _V1.size == FEEDBACK_V1_LEN and _V2_BODY.size == 1 + FEEDBACK_V2_LENGTH_FIELD


class HaltReason(IntEnum):
    """Why an axis halted (v2 frames; the firmware's HaltReason)."""

    NONE = 0
    RUNAWAYS = 1
    SPIKES = 2
    GLITCH_HOLD = 3
    OTHER_AXIS = 4  # original (whole-board) mode: the other axis halted


@dataclass(frozen=True, slots=True)
class Feedback:
    """One feedback frame. v1 frames leave the v2-only fields unknown (NaN
    floats, -1 integers)."""

    version: int
    timestamp_us: int
    el_rad: float
    az_rad: float
    vq_el_v: float
    vq_az_v: float
    seq: int = -1
    el_vel_rad_s: float = math.nan
    az_vel_rad_s: float = math.nan
    el_target_rad: float = math.nan
    az_target_rad: float = math.nan
    el_state: int = -1
    az_state: int = -1
    el_halt_reason: int = -1
    az_halt_reason: int = -1
    el_runaways: int = -1
    az_runaways: int = -1
    el_spikes: int = -1
    az_spikes: int = -1
    cmd_ok: int = -1
    cmd_rejected: int = -1
    flags: int = -1
    raw: bytes = b""


@dataclass(frozen=True, slots=True)
class TextLine:
    """One text line from the firmware (UTF-8), without its line ending."""

    text: str


@dataclass(frozen=True, slots=True)
class ParserNote:
    """Something the parser itself decided that an operator should know
    (kind 'range_relearned': the plausible angle range was widened)."""

    kind: str
    text: str


def encode_feedback_v1(timestamp_us: int, el_rad: float, az_rad: float, vq_el_v: float,
                       vq_az_v: float) -> bytes:
    """The original firmware's 21-byte frame (floats rounded to single)."""
    return _V1.pack(FEEDBACK_V1_HEADER, timestamp_us & 0xFFFFFFFF, el_rad, az_rad, vq_el_v,
                    vq_az_v)


def encode_feedback_v2(*, timestamp_us: int, el_rad: float, az_rad: float, vq_el_v: float,
                       vq_az_v: float, seq: int = 0, el_vel_rad_s: float = 0.0,
                       az_vel_rad_s: float = 0.0, el_target_rad: float = 0.0,
                       az_target_rad: float = 0.0, el_state: int = 0, az_state: int = 0,
                       el_halt_reason: int = 0, az_halt_reason: int = 0, el_runaways: int = 0,
                       az_runaways: int = 0, el_spikes: int = 0, az_spikes: int = 0,
                       cmd_ok: int = 0, cmd_rejected: int = 0,
                       flags: int = FLAG_EL_DRIVEN | FLAG_AZ_DRIVEN | FLAG_ISOLATED) -> bytes:
    """Our 59-byte frame with the fault state and a CRC (counters wrap)."""
    body = _V2_BODY.pack(
        FEEDBACK_V2_LENGTH_FIELD, 2, seq & 0xFFFF, timestamp_us & 0xFFFFFFFF,
        el_rad, az_rad, el_vel_rad_s, az_vel_rad_s, vq_el_v, vq_az_v, el_target_rad,
        az_target_rad, el_state & 0xFF, az_state & 0xFF, el_halt_reason & 0xFF,
        az_halt_reason & 0xFF, min(el_runaways, 255), min(az_runaways, 255),
        min(el_spikes, 0xFFFF), min(az_spikes, 0xFFFF), cmd_ok & 0xFFFF, cmd_rejected & 0xFFFF,
        flags & 0xFF,
    )
    return FEEDBACK_V2_SYNC + body + _CRC.pack(crc_hqx(body, 0xFFFF))


def _printable(b: int) -> bool:
    return 0x20 <= b <= 0x7E or b == 0x09 or b == 0x0D


def _utf8_seq(buf, k: int, n: int) -> int:
    """Length of the valid multi-byte UTF-8 sequence at k (lead byte >= 0x80),
    0 when it is not one, -1 when the buffer ends inside it."""
    b = buf[k]
    if 0xC2 <= b <= 0xDF:
        ln = 2
    elif 0xE0 <= b <= 0xEF:
        ln = 3
    elif 0xF0 <= b <= 0xF4:
        ln = 4
    else:
        return 0
    for m in range(1, ln):
        if k + m >= n:
            return -1
        c = buf[k + m]
        if not 0x80 <= c <= 0xBF:
            return 0
    # no overlong forms, surrogates or code points past U+10FFFF
    c1 = buf[k + 1]
    if (b == 0xE0 and c1 < 0xA0) or (b == 0xED and c1 > 0x9F) or \
            (b == 0xF0 and c1 < 0x90) or (b == 0xF4 and c1 > 0x8F):
        return 0
    return ln


def _text_run(buf, j: int, end: int) -> tuple[int, bool]:
    """Scan text bytes (printable ASCII, tab, CR, valid UTF-8) from j up to
    end: (index of the first byte that is not text or end, whether the
    buffer ended inside a UTF-8 sequence)."""
    n = len(buf)
    while j < end:
        b = buf[j]
        if _printable(b):
            j += 1
            continue
        if b >= 0x80:
            ln = _utf8_seq(buf, j, n)
            if ln > 0:
                j += ln
                continue
            if ln < 0:
                return j, True
        return j, False
    return j, False


# Outcomes of a candidate check (_RANGE: a consistent frame whose angles are
# outside the plausible ranges).
_NEED_MORE, _NO, _YES, _RANGE, _END = 0, 1, 2, 3, 4   # _END: nothing follows, end of stream
STRUCTURAL_MAX_ABS_ANGLE_RAD = 1.0e4  # beyond this a float is not an angle, whatever the range
STEP_BACK_MAX_US = 250_000            # a v1 timestamp this much before the last one (or equal): refused


class FeedbackParser:
    """Streaming separator of feedback frames (v1 and v2) and text lines.

    `feed(chunk)` returns the frames (`Feedback`), text lines (`TextLine`,
    UTF-8, kept whole) and the parser's own notes (`ParserNote`) completed
    by this chunk, in stream order; `flush()` settles what is left at the
    end of a stream. Counters: frames_v1, frames_v2, text_lines,
    bytes_discarded, implausible_rejected (an 'F' that was neither a
    plausible frame nor the start of a text line), range_rejected (a
    consistent v1 frame outside the angle ranges), range_relearned,
    crc_errors (v2).

    Plausible angles: per axis (`el_range_rad`, `az_range_rad`, or
    +-max_abs_angle_rad; `set_angle_ranges` changes them live). A v1 frame
    whose only fault is an angle out of range, and that is consistent (it
    follows the previous frame and the next frame starts right after it),
    is skipped whole; after `relearn_after` of them in a row the ranges are
    widened to take it (plus relearn_margin_rad), a ParserNote says so, and
    frames flow again: one wrong assumption never loses every frame.

    A v1 candidate at an 'F' is a frame when its values are plausible and
    either its timestamp follows the previous frame's (0 < dt <= max_gap_us,
    modulo 2^32) or the next frame starts right after it (or after the text
    lines that follow it). Bytes that could also be a short text line
    ("F...\\n" within the 21 bytes) need both. An 'F' inside a text line is
    never looked at unless a confirmed frame starts there (its timestamp
    follows and the next frame starts right after it).

    Every v1 frame is confirmed by what follows it: the next frame (or the
    text lines before it) must start right after its 21 bytes, so a frame
    cut short by a lost USB packet, or with a byte inserted inside it, is
    refused instead of read with shifted fields. A frame is therefore
    emitted when the next one's first 21 bytes have arrived (one frame
    period late), and the output never depends on how the stream was split
    into reads. v2 frames (CRC) come out at once, if their values are
    finite and plausible.
    """

    MAX_TEXT_LEN = 200
    MAX_SKIP_LINES = 16  # text lines looked past when confirming a frame by the next one

    def __init__(self, *, max_abs_angle_rad: float = 20.0, max_abs_vq_v: float = 30.0,
                 max_gap_us: int = 2_000_000,
                 el_range_rad: tuple[float, float] | None = None,
                 az_range_rad: tuple[float, float] | None = None,
                 relearn_after: int = 20, relearn_margin_rad: float = 2.0 * math.pi) -> None:
        self.max_abs_vq_v = max_abs_vq_v
        self.max_gap_us = max_gap_us
        if relearn_after < 1:
            raise ValueError(f"relearn_after={relearn_after!r}: must be >= 1 frame")
        self.relearn_after = relearn_after
        self.relearn_margin_rad = relearn_margin_rad
        sym = (-max_abs_angle_rad, max_abs_angle_rad)
        self.set_angle_ranges(el_range_rad or sym, az_range_rad or sym)
        self.reset()

    def set_angle_ranges(self, el_range_rad: tuple[float, float],
                         az_range_rad: tuple[float, float]) -> None:
        """The plausible v1 angles per axis, (lo, hi) rad exclusive, e.g. the
        travel limits in the firmware's own turn count plus a margin."""
        for name, (lo, hi) in (("el_range_rad", el_range_rad), ("az_range_rad", az_range_rad)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name}=({lo!r}, {hi!r}): need finite lo < hi (rad)")
        self.el_range_rad = (float(el_range_rad[0]), float(el_range_rad[1]))
        self.az_range_rad = (float(az_range_rad[0]), float(az_range_rad[1]))

    def reset(self) -> None:
        """Forget buffered bytes, the last timestamp and the counters (a new connection)."""
        self.frames_v1 = 0
        self.frames_v2 = 0
        self.text_lines = 0
        self.bytes_discarded = 0
        self.implausible_rejected = 0
        self.range_rejected = 0
        self.range_relearned = 0
        self.crc_errors = 0
        self.bytes_in = 0
        self._buf = bytearray()
        self._last_ts: int | None = None
        self._range_run = 0

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    def feed(self, chunk: bytes) -> list[Feedback | TextLine | ParserNote]:
        self.bytes_in += len(chunk)
        self._buf += chunk
        return self._run(final=False)

    def flush(self) -> list[Feedback | TextLine | ParserNote]:
        """End of stream: accept a plausible last frame without waiting for
        the next, drop an unterminated text line."""
        out = self._run(final=True)
        if self._buf:
            self.bytes_discarded += len(self._buf)
            self._buf.clear()
        return out

    # -- checks -------------------------------------------------------------

    def _structural_v1(self, buf, i: int):
        """Unpacked v1 fields at i if finite with |Vq| in range and angles
        that could be angles at all (any turn count), else None."""
        _h, ts, el, az, vqe, vqa = _V1.unpack_from(buf, i)
        lim_a = STRUCTURAL_MAX_ABS_ANGLE_RAD
        lim_v = self.max_abs_vq_v
        # NaN fails every comparison, so this also checks finiteness.
        if (-lim_a < el < lim_a and -lim_a < az < lim_a and -lim_v < vqe < lim_v
                and -lim_v < vqa < lim_v):
            return ts, el, az, vqe, vqa
        return None

    def _in_range(self, fields) -> bool:
        el, az = fields[1], fields[2]
        return (self.el_range_rad[0] < el < self.el_range_rad[1]
                and self.az_range_rad[0] < az < self.az_range_rad[1])

    def _plausible_v1(self, buf, i: int):
        """Unpacked v1 fields at i if finite and in range, else None."""
        f = self._structural_v1(buf, i)
        return f if f is not None and self._in_range(f) else None

    def _relearn(self, fields) -> ParserNote:
        m = self.relearn_margin_rad
        old = (self.el_range_rad, self.az_range_rad)
        el, az = fields[1], fields[2]
        self.el_range_rad = (min(self.el_range_rad[0], el - m), max(self.el_range_rad[1], el + m))
        self.az_range_rad = (min(self.az_range_rad[0], az - m), max(self.az_range_rad[1], az + m))
        self.range_relearned += 1
        self._range_run = 0
        return ParserNote("range_relearned", (
            f"feedback angles outside the plausible range for {self.relearn_after} consistent frames "
            f"(el {el:.3f}, az {az:.3f} rad; range el [{old[0][0]:.2f}, {old[0][1]:.2f}], "
            f"az [{old[1][0]:.2f}, {old[1][1]:.2f}]): range re-learned, now el "
            f"[{self.el_range_rad[0]:.2f}, {self.el_range_rad[1]:.2f}], az "
            f"[{self.az_range_rad[0]:.2f}, {self.az_range_rad[1]:.2f}] rad"))

    def _steps_back(self, ts: int) -> bool:
        """A timestamp equal to the previous frame's or up to
        STEP_BACK_MAX_US before it: time does not go back (a reboot restarts
        micros() further back than that; such a frame is made of pieces)."""
        if self._last_ts is None:
            return False
        return ((self._last_ts - ts) & 0xFFFFFFFF) <= STEP_BACK_MAX_US

    def _follows(self, prev_ts: int | None, ts: int) -> bool:
        if prev_ts is None:
            return False
        d = (ts - prev_ts) & 0xFFFFFFFF
        return 0 < d <= self.max_gap_us

    def _next_starts(self, buf, j: int, ts: int, final: bool, skip_text: bool = True,
                     line_is_enough: bool = True) -> int:
        """Does the next frame start at j (right after a candidate with
        timestamp ts), or after up to MAX_SKIP_LINES complete text lines?"""
        n = len(buf)
        for _ in range(self.MAX_SKIP_LINES + 1):
            if j >= n:
                return _END if final else _NEED_MORE
            b = buf[j]
            if b == 0xAA:
                # a whole v2 frame with a good CRC, not just its two sync bytes
                r = self._v2_complete(buf, j)
                if r == _NEED_MORE:
                    return _END if final else _NEED_MORE
                return r
            if b == FEEDBACK_V1_HEADER:
                if n - j < FEEDBACK_V1_LEN:
                    if not final:
                        return _NEED_MORE
                    # the stream ends inside the next frame: its timestamp, if
                    # there (else it may be a text line starting with 'F')
                    if n - j < 5:
                        return _END
                    if self._follows(ts, _U32.unpack_from(buf, j + 1)[0]):
                        return _YES
                else:
                    nxt = self._structural_v1(buf, j)
                    if nxt is not None and self._follows(ts, nxt[0]):
                        return _YES
                    cut = self._cut_then_frame(buf, j, ts, final)
                    if cut != _NO:
                        return cut
            if not skip_text:
                return _NO
            end = min(n, j + self.MAX_TEXT_LEN + 2)
            k, cut = _text_run(buf, j, end)
            if cut or k >= n:
                # at the end of the stream an unfinished line is no evidence
                # for the frame before it (it may be that frame's displaced tail)
                return _NO if final else _NEED_MORE
            if buf[k] != 0x0A:
                return _NO
            if line_is_enough and (k - j >= 2 or (k > j and buf[j] != 0x0D)):
                # a whole, non-blank text line right after it: the firmware's
                # line (a halt message must not wait for a frame that never comes)
                return _YES
            j = k + 1
        return _NO

    def _cut_then_frame(self, buf, j: int, ts: int, final: bool) -> int:
        """At j, after a candidate with timestamp ts: a frame cut short (a
        lost USB packet: its 'F' and, if 5+ bytes of it survived, a timestamp
        that follows ts) and then, inside its 21 bytes, a whole frame that
        follows ts? That confirms the candidate too; a candidate with a byte
        inserted inside it has its own displaced tail there instead."""
        n = len(buf)
        for m in range(1, FEEDBACK_V1_LEN):
            p = j + m
            if m == 5 and not self._follows(ts, _U32.unpack_from(buf, j + 1)[0]):
                return _NO
            if p >= n:
                return _NO if final else _NEED_MORE
            b = buf[p]
            if b == FEEDBACK_V1_HEADER:
                if n - p < FEEDBACK_V1_LEN:
                    return _NO if final else _NEED_MORE
                f = self._structural_v1(buf, p)
                if f is not None and self._follows(ts, f[0]):
                    return _YES
            elif b == 0xAA:
                r = self._v2_complete(buf, p)
                if r == _YES:
                    return _YES
                if r == _NEED_MORE:
                    return _NO if final else _NEED_MORE
        return _NO

    def _looks_like_text(self, buf, i: int, end: int) -> bool:
        """Bytes i+1 .. end-1 are printable up to a '\\n' or all of them."""
        for k in range(i + 1, end):
            b = buf[k]
            if b == 0x0A:
                return True
            if not _printable(b):
                return False
        return True

    def _try_v1(self, buf, i: int, final: bool):
        """(_YES, fields) | (_NO, None) | (_NEED_MORE, None) for an 'F' at i."""
        n = len(buf)
        if n - i < FEEDBACK_V1_LEN:
            return (_NO if final else _NEED_MORE), None
        fields = self._plausible_v1(buf, i)
        if fields is None:
            # out of range only? A frame that follows the last one (or the first
            # of a connection) and is followed by the next is consistent.
            st = self._structural_v1(buf, i)
            if st is None or not (self._last_ts is None or self._follows(self._last_ts, st[0])):
                return _NO, None
            nxt = self._next_starts(buf, i + FEEDBACK_V1_LEN, st[0], final)
            if nxt == _NEED_MORE:
                return _NEED_MORE, None
            return (_RANGE, st) if nxt in (_YES, _END) else (_NO, None)
        ts = fields[0]
        ts_ok = self._follows(self._last_ts, ts)
        if self._steps_back(ts):
            return _NO, None
        ambiguous = self._looks_like_text(buf, i, i + FEEDBACK_V1_LEN)
        # a text line after it is enough when its timestamp follows; a first
        # frame (nothing to follow) needs a frame after the lines
        nxt = self._next_starts(buf, i + FEEDBACK_V1_LEN, ts, final, line_is_enough=ts_ok)
        # Every frame is confirmed by what follows it: the next frame (or the
        # text lines before it) must start right after its 21 bytes. A frame
        # with a byte inserted or lost inside it fails that (its fields are
        # shifted), and deciding only once the following bytes are there
        # makes the result independent of how the stream was split (#26).
        if nxt == _NEED_MORE:
            return _NEED_MORE, None
        if nxt == _END:
            nxt = _YES       # the stream ends after it (flush): nothing more can confirm it
        if nxt != _YES:
            return _NO, None
        if ambiguous:
            # could be a short text line ("F\n..."): it also needs its timestamp
            # to follow the previous frame's -- unless it is the first frame,
            # whose low timestamp byte may well be 0x0A
            return (_YES, fields) if ts_ok or self._last_ts is None else (_NO, None)
        return _YES, fields

    @staticmethod
    def _v2_complete(buf, k: int) -> int:
        """A whole v2 frame with a good CRC at k? (no counting)"""
        n = len(buf)
        if n - k < 3:
            return _NEED_MORE
        ln = buf[k + 2]
        if buf[k + 1] != 0x47 or not FEEDBACK_V2_LENGTH_MIN <= ln <= FEEDBACK_V2_LENGTH_MAX:
            return _NO
        end = k + 3 + ln
        if n < end + 2:
            return _NEED_MORE
        ok = crc_hqx(bytes(buf[k + 2:end]), 0xFFFF) == (buf[end] | (buf[end + 1] << 8))
        return _YES if ok else _NO

    def _confirmed_v1(self, buf, i: int, final: bool) -> int:
        """Strict test for an 'F' inside a text candidate: plausible, follows
        the previous frame and the next frame starts after it (_YES / _NO /
        _NEED_MORE: the bytes that decide are not all there yet)."""
        if len(buf) - i < FEEDBACK_V1_LEN:
            return _NO if final else _NEED_MORE
        fields = self._plausible_v1(buf, i)
        if fields is None or not self._follows(self._last_ts, fields[0]):
            return _NO
        r = self._next_starts(buf, i + FEEDBACK_V1_LEN, fields[0], final, False)
        return r if r != _NEED_MORE or not final else _NO

    def _try_v2(self, buf, i: int, final: bool):
        n = len(buf)
        if n - i < 3:
            return (_NO if final else _NEED_MORE), None
        if buf[i + 1] != 0x47:
            return _NO, None
        ln = buf[i + 2]
        if ln < FEEDBACK_V2_LENGTH_MIN or ln > FEEDBACK_V2_LENGTH_MAX:
            return _NO, None
        total = 3 + ln + 2
        if n - i < total:
            return (_NO if final else _NEED_MORE), None
        end = i + 3 + ln
        if buf[i + 3] != 2 or crc_hqx(bytes(buf[i + 2:end]), 0xFFFF) != (buf[end] | (buf[end + 1] << 8)):
            self.crc_errors += 1
            return _NO, None
        v = _V2_BODY.unpack_from(buf, i + 2)
        lim_a, lim_v = STRUCTURAL_MAX_ABS_ANGLE_RAD, self.max_abs_vq_v
        # the CRC vouches for the bytes, not for the firmware: NaN and inf
        # fail every comparison (angles, velocities, Vq, targets)
        if not (-lim_a < v[4] < lim_a and -lim_a < v[5] < lim_a and -lim_a < v[6] < lim_a
                and -lim_a < v[7] < lim_a and -lim_v < v[8] < lim_v and -lim_v < v[9] < lim_v
                and -lim_a < v[10] < lim_a and -lim_a < v[11] < lim_a):
            return _RANGE, total
        fb = Feedback(
            version=2, seq=v[2], timestamp_us=v[3], el_rad=v[4], az_rad=v[5],
            el_vel_rad_s=v[6], az_vel_rad_s=v[7], vq_el_v=v[8], vq_az_v=v[9],
            el_target_rad=v[10], az_target_rad=v[11], el_state=v[12], az_state=v[13],
            el_halt_reason=v[14], az_halt_reason=v[15], el_runaways=v[16], az_runaways=v[17],
            el_spikes=v[18], az_spikes=v[19], cmd_ok=v[20], cmd_rejected=v[21], flags=v[22],
            raw=bytes(buf[i:i + total]),
        )
        return _YES, (fb, total)

    # -- the scanner ----------------------------------------------------------

    def _run(self, final: bool) -> list[Feedback | TextLine | ParserNote]:
        buf = self._buf
        out: list[Feedback | TextLine | ParserNote] = []
        i = 0
        n = len(buf)
        while i < n:
            b = buf[i]
            if b == 0xAA:
                res, got = self._try_v2(buf, i, final)
                if res == _NEED_MORE:
                    break
                if res == _RANGE:                # CRC-valid, values not plausible: skipped whole
                    self.implausible_rejected += 1
                    self.bytes_discarded += got
                    i += got
                    continue
                if res == _YES:
                    fb, total = got
                    out.append(fb)
                    self.frames_v2 += 1
                    self._last_ts = fb.timestamp_us
                    i += total
                    continue
                self.bytes_discarded += 1
                i += 1
                continue
            v1_rejected = False
            if b == FEEDBACK_V1_HEADER:
                res, fields = self._try_v1(buf, i, final)
                if res == _NEED_MORE:
                    break
                if res == _RANGE:
                    self._range_run += 1
                    if self._range_run < self.relearn_after:
                        # consistent but out of range: skipped whole (never read as text)
                        self.range_rejected += 1
                        self.bytes_discarded += FEEDBACK_V1_LEN
                        self._last_ts = fields[0]
                        i += FEEDBACK_V1_LEN
                        continue
                    out.append(self._relearn(fields))
                    res = _YES
                if res == _YES:
                    ts, el, az, vqe, vqa = fields
                    out.append(Feedback(1, ts, el, az, vqe, vqa,
                                        raw=bytes(buf[i:i + FEEDBACK_V1_LEN])))
                    self.frames_v1 += 1
                    self._last_ts = ts
                    self._range_run = 0
                    i += FEEDBACK_V1_LEN
                    continue
                v1_rejected = True
            if b == 0x0A or b == 0x0D:  # blank line / stray line ending
                i += 1
                continue
            if _printable(b):
                res, j = self._scan_text(buf, i, final)
                if res == _NEED_MORE:
                    break
                if res == _YES:
                    line = bytes(buf[i:j])
                    if line.endswith(b"\r"):
                        line = line[:-1]
                    out.append(TextLine(line.decode("utf-8")))
                    self.text_lines += 1
                    i = j + 1
                    continue
                # Not a text line: skip to the next possible frame start.
                k = i + 1
                while k < j and buf[k] != FEEDBACK_V1_HEADER and buf[k] != 0xAA:
                    k += 1
                if v1_rejected:
                    self.implausible_rejected += 1
                self.bytes_discarded += k - i
                i = k
                continue
            if v1_rejected:  # pragma: no cover - 'F' is printable
                self.implausible_rejected += 1
            self.bytes_discarded += 1
            i += 1
        if i:
            del buf[:i]
        return out

    def _scan_text(self, buf, i: int, final: bool) -> tuple[int, int]:
        """(_YES, index of '\\n') for a text line at i; (_NO, stop) when a
        non-text byte, an overlong run or a confirmed frame comes first;
        (_NEED_MORE, 0) when the buffer ends inside the line."""
        n = len(buf)
        limit = min(n, i + self.MAX_TEXT_LEN + 2)
        j, cut = _text_run(buf, i, limit)
        if cut:
            return (_NO, j) if final else (_NEED_MORE, 0)
        if j >= limit:
            if j >= i + self.MAX_TEXT_LEN + 2:
                return _NO, j
            return (_NO, j) if final else (_NEED_MORE, 0)
        if buf[j] != 0x0A:
            return _NO, j
        # A confirmed v1 frame inside the run ends the garbage before it.
        k = buf.find(FEEDBACK_V1_HEADER, i + 1, j)
        while k >= 0:
            r = self._confirmed_v1(buf, k, final)
            if r == _YES:
                return _NO, k
            if r == _NEED_MORE:
                return _NEED_MORE, 0
            k = buf.find(FEEDBACK_V1_HEADER, k + 1, j)
        return _YES, j
