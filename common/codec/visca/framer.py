"""VISCA byte streams (framer): `ViscaReplyParser` (controller side) and
`ViscaCommandParser` (camera-simulator side) take bytes in arbitrary chunks,
split at FF and return typed packets; they never raise on bad bytes (counted
in `stats`, dropped) and resynchronise on a header byte inside a packet.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from common.codec.visca.codec import (
    MAX_PACKET_LEN,
    MIN_PACKET_LEN,
    TERMINATOR,
    Command,
    CommandRejected,
    Reply,
    parse_command,
    parse_reply,
)


# -------------------------------------------------------------- the framer
class FramerState(enum.Enum):
    IDLE = 0          # between packets: waiting for a header byte 0x80..0xFE
    IN_PACKET = 1     # header seen: collecting until FF


@dataclass
class ParserStats:
    packets: int = 0            # FF-terminated packets of valid length
    parsed: int = 0             # packets that parsed into a typed reply/command
    garbage_bytes: int = 0      # bytes outside any packet, or of a dropped partial packet
    overlong_packets: int = 0   # more than 16 bytes without FF
    runt_packets: int = 0       # FF after fewer than 3 bytes
    unknown_packets: int = 0    # well framed, but not a packet this codec knows
    ignored_packets: int = 0    # command parser: not addressed like a command


class _Framer:
    """Split a VISCA byte stream into packets, resynchronising on FF and on
    header bytes. Never raises."""

    __slots__ = ("state", "_buf", "stats")

    def __init__(self, stats: ParserStats):
        self.state = FramerState.IDLE
        self._buf = bytearray()
        self.stats = stats

    def feed(self, data: bytes) -> list[bytes]:
        out: list[bytes] = []
        buf = self._buf
        st = self.stats
        for b in bytes(data):
            if self.state is FramerState.IDLE:
                if b == TERMINATOR or b < 0x80:
                    st.garbage_bytes += 1
                    continue
                buf.append(b)
                self.state = FramerState.IN_PACKET
                continue
            # IN_PACKET
            if b == TERMINATOR:
                buf.append(b)
                if len(buf) < MIN_PACKET_LEN:
                    st.runt_packets += 1
                    st.garbage_bytes += len(buf)
                else:
                    st.packets += 1
                    out.append(bytes(buf))
                buf.clear()
                self.state = FramerState.IDLE
            elif b >= 0x80:
                # a new header: the previous packet lost its terminator
                st.garbage_bytes += len(buf)
                buf.clear()
                buf.append(b)
            else:
                buf.append(b)
                if len(buf) >= MAX_PACKET_LEN:   # no room left for the FF
                    st.overlong_packets += 1
                    st.garbage_bytes += len(buf)
                    buf.clear()
                    self.state = FramerState.IDLE
        return out

    def reset(self) -> None:
        self._buf.clear()
        self.state = FramerState.IDLE


class ViscaReplyParser:
    """Controller side: camera bytes in arbitrary chunks -> typed replies."""

    def __init__(self) -> None:
        self.stats = ParserStats()
        self._framer = _Framer(self.stats)

    def feed(self, data: bytes) -> list[Reply]:
        out: list[Reply] = []
        for pkt in self._framer.feed(data):
            r = parse_reply(pkt)
            if r is None:
                self.stats.unknown_packets += 1
            else:
                self.stats.parsed += 1
                out.append(r)
        return out

    def reset(self) -> None:
        self._framer.reset()


class ViscaCommandParser:
    """Camera (simulator) side: controller bytes -> typed commands, or
    `CommandRejected` carrying the syntax-error reply to send."""

    def __init__(self, camera_address: int = 1) -> None:
        self.camera_address = camera_address
        self.stats = ParserStats()
        self._framer = _Framer(self.stats)

    def feed(self, data: bytes) -> list[Command | CommandRejected]:
        out: list[Command | CommandRejected] = []
        for pkt in self._framer.feed(data):
            c = parse_command(pkt, self.camera_address)
            if c is None:
                self.stats.ignored_packets += 1
            elif isinstance(c, CommandRejected):
                self.stats.unknown_packets += 1
                out.append(c)
            else:
                self.stats.parsed += 1
                out.append(c)
        return out
