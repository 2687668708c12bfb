"""VISCA packets (codec): constants, typed commands and replies, their encoders and
single-packet parsers, for both directions. Formats: see common/codec/visca/__init__.py
and docs/wire/visca.md.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Union

# ---------------------------------------------------------------- constants
TERMINATOR = 0xFF
BROADCAST = 8                 # address nibble 8 = all cameras (header 0x88)
ADDRESS_MIN, ADDRESS_MAX = 1, 7
MIN_PACKET_LEN = 3
MAX_PACKET_LEN = 16
N_SOCKETS = 2                 # command sockets 1 and 2

ZOOM_POS_WIDE = 0x0000
ZOOM_POS_OPTICAL_MAX = 0x4000   # optical tele end
ZOOM_POS_DIGITAL_MAX = 0x7AC0   # cameras with digital zoom go on up to ~this
ZOOM_POS_ENCODABLE_MAX = 0xFFFF


class ErrorCode(enum.IntEnum):
    MESSAGE_LENGTH = 0x01
    SYNTAX = 0x02
    BUFFER_FULL = 0x03
    CANCELLED = 0x04
    NO_SOCKET = 0x05
    NOT_EXECUTABLE = 0x41


def error_name(code: int) -> str:
    try:
        return ErrorCode(code).name.lower()
    except ValueError:
        return f"unknown_0x{code:02x}"


# ------------------------------------------------------- commands (typed)
@dataclass(frozen=True, slots=True)
class AddressSet:
    """Broadcast Address Set: the first camera takes `next_address`."""
    next_address: int = 1


@dataclass(frozen=True, slots=True)
class IfClear:
    """IF_Clear; address 8 (BROADCAST) is the broadcast form."""
    address: int

    @property
    def broadcast(self) -> bool:
        return self.address == BROADCAST


@dataclass(frozen=True, slots=True)
class Cancel:
    address: int
    socket: int


@dataclass(frozen=True, slots=True)
class ZoomDirect:
    address: int
    zoom_pos: int


@dataclass(frozen=True, slots=True)
class ZoomPositionInquiry:
    address: int


Command = Union[AddressSet, IfClear, Cancel, ZoomDirect, ZoomPositionInquiry]


@dataclass(frozen=True, slots=True)
class CommandRejected:
    """A framed packet a camera cannot parse. `reply` is the syntax-error
    reply the camera sends back (`z0 60 02 FF`)."""
    address: int          # header nibble of the rejected packet (8 = broadcast)
    packet: bytes
    reason: str
    reply: bytes


# -------------------------------------------------------- replies (typed)
@dataclass(frozen=True, slots=True)
class Ack:
    address: int
    socket: int


@dataclass(frozen=True, slots=True)
class Completion:
    address: int
    socket: int
    payload: bytes = b""


@dataclass(frozen=True, slots=True)
class ErrorReply:
    address: int
    socket: int
    code: int

    @property
    def code_name(self) -> str:
        return error_name(self.code)


@dataclass(frozen=True, slots=True)
class AddressSetReply:
    next_address: int     # last camera's address + 1 (1 = no camera answered)


@dataclass(frozen=True, slots=True)
class IfClearEcho:
    pass


@dataclass(frozen=True, slots=True)
class ZoomPositionReply:
    address: int
    zoom_pos: int


@dataclass(frozen=True, slots=True)
class NetworkChange:
    address: int


Reply = Union[Ack, Completion, ErrorReply, AddressSetReply, IfClearEcho,
              ZoomPositionReply, NetworkChange]


# ----------------------------------------------------------------- encoders
def _check_address(address: int, *, allow_broadcast: bool = False) -> int:
    hi = BROADCAST if allow_broadcast else ADDRESS_MAX
    if not isinstance(address, int) or not ADDRESS_MIN <= address <= hi:
        raise ValueError(f"VISCA address={address!r}: allowed {ADDRESS_MIN}..{hi}")
    return address


def _check_nibble(name: str, v: int) -> int:
    if not isinstance(v, int) or not 0 <= v <= 0x0F:
        raise ValueError(f"VISCA {name}={v!r}: allowed 0..15")
    return v


def _pos_nibbles(pos: int) -> bytes:
    return bytes(((pos >> 12) & 0x0F, (pos >> 8) & 0x0F, (pos >> 4) & 0x0F, pos & 0x0F))


def _nibbles_pos(b: bytes) -> int | None:
    if len(b) != 4 or any(x > 0x0F for x in b):
        return None
    return (b[0] << 12) | (b[1] << 8) | (b[2] << 4) | b[3]


def encode_command(cmd: Command) -> bytes:
    """The bytes of one controller -> camera packet. Raises ValueError on
    out-of-range fields (a programming error, not a wire condition)."""
    if isinstance(cmd, ZoomDirect):
        a = _check_address(cmd.address)
        if not isinstance(cmd.zoom_pos, int) or not 0 <= cmd.zoom_pos <= ZOOM_POS_ENCODABLE_MAX:
            raise ValueError(f"VISCA zoom_pos={cmd.zoom_pos!r}: allowed 0..0xFFFF")
        return bytes((0x80 | a, 0x01, 0x04, 0x47)) + _pos_nibbles(cmd.zoom_pos) + b"\xff"
    if isinstance(cmd, ZoomPositionInquiry):
        return bytes((0x80 | _check_address(cmd.address), 0x09, 0x04, 0x47, 0xFF))
    if isinstance(cmd, Cancel):
        a = _check_address(cmd.address)
        return bytes((0x80 | a, 0x20 | _check_nibble("socket", cmd.socket), 0xFF))
    if isinstance(cmd, IfClear):
        return bytes((0x80 | _check_address(cmd.address, allow_broadcast=True), 0x01, 0x00, 0x01, 0xFF))
    if isinstance(cmd, AddressSet):
        if not isinstance(cmd.next_address, int) or not 1 <= cmd.next_address <= 8:
            raise ValueError(f"VISCA next_address={cmd.next_address!r}: allowed 1..8")
        return bytes((0x88, 0x30, cmd.next_address, 0xFF))
    raise TypeError(f"not a VISCA command: {cmd!r}")


def _reply_header(address: int) -> int:
    return (_check_address(address) + 8) << 4


def encode_reply(reply: Reply) -> bytes:
    """The bytes of one camera -> controller packet (used by the simulator)."""
    if isinstance(reply, Ack):
        return bytes((_reply_header(reply.address), 0x40 | _check_nibble("socket", reply.socket), 0xFF))
    if isinstance(reply, Completion):
        if len(reply.payload) > MAX_PACKET_LEN - 3 or TERMINATOR in reply.payload:
            raise ValueError("VISCA completion payload: at most 13 bytes, no 0xFF")
        return (bytes((_reply_header(reply.address), 0x50 | _check_nibble("socket", reply.socket)))
                + bytes(reply.payload) + b"\xff")
    if isinstance(reply, ZoomPositionReply):
        if not isinstance(reply.zoom_pos, int) or not 0 <= reply.zoom_pos <= ZOOM_POS_ENCODABLE_MAX:
            raise ValueError(f"VISCA zoom_pos={reply.zoom_pos!r}: allowed 0..0xFFFF")
        return bytes((_reply_header(reply.address), 0x50)) + _pos_nibbles(reply.zoom_pos) + b"\xff"
    if isinstance(reply, ErrorReply):
        if not isinstance(reply.code, int) or not 0 <= reply.code <= 0x7F:
            raise ValueError(f"VISCA error code={reply.code!r}: allowed 0..0x7F")
        return bytes((_reply_header(reply.address), 0x60 | _check_nibble("socket", reply.socket),
                      reply.code, 0xFF))
    if isinstance(reply, AddressSetReply):
        if not isinstance(reply.next_address, int) or not 1 <= reply.next_address <= 8:
            raise ValueError(f"VISCA next_address={reply.next_address!r}: allowed 1..8")
        return bytes((0x88, 0x30, reply.next_address, 0xFF))
    if isinstance(reply, IfClearEcho):
        return b"\x88\x01\x00\x01\xff"
    if isinstance(reply, NetworkChange):
        return bytes((_reply_header(reply.address), 0x38, 0xFF))
    raise TypeError(f"not a VISCA reply: {reply!r}")


def syntax_error_reply(camera_address: int) -> bytes:
    return encode_reply(ErrorReply(camera_address, 0, ErrorCode.SYNTAX))


# ------------------------------------------------------------ packet parsers
def parse_reply(packet: bytes) -> Reply | None:
    """Classify one FF-terminated camera -> controller packet; None if it is
    not a reply this codec knows (never raises)."""
    n = len(packet)
    if n < MIN_PACKET_LEN or n > MAX_PACKET_LEN or packet[-1] != TERMINATOR:
        return None
    h = packet[0]
    if h == 0x88:
        if n == 4 and packet[1] == 0x30 and 1 <= packet[2] <= 8:
            return AddressSetReply(packet[2])
        if packet == b"\x88\x01\x00\x01\xff":
            return IfClearEcho()
        return None
    if h & 0x0F or not 0x90 <= h <= 0xF0:
        return None
    address = (h >> 4) - 8
    kind, y = packet[1] & 0xF0, packet[1] & 0x0F
    if kind == 0x40 and n == 3:
        return Ack(address, y)
    if kind == 0x50:
        payload = bytes(packet[2:-1])
        if y == 0 and n == 7:
            pos = _nibbles_pos(payload)
            if pos is not None:
                return ZoomPositionReply(address, pos)
        return Completion(address, y, payload)
    if kind == 0x60 and n == 4:
        return ErrorReply(address, y, packet[2])
    if packet[1] == 0x38 and n == 3:
        return NetworkChange(address)
    return None


def parse_command(packet: bytes, camera_address: int = 1) -> Command | CommandRejected | None:
    """Parse one FF-terminated controller -> camera packet.

    Returns a typed command; `CommandRejected` (with the syntax-error reply
    the camera at `camera_address` sends) for a packet with a command header
    (0x81..0x88) it cannot parse; None for a packet that is not a command at
    all (another device's reply on the bus: no reply is due). Never raises."""
    n = len(packet)
    if n < 1 or not 0x81 <= packet[0] <= 0x88:
        return None
    address = packet[0] & 0x0F
    ca = camera_address if ADDRESS_MIN <= camera_address <= ADDRESS_MAX else 1

    def reject(reason: str) -> CommandRejected:
        return CommandRejected(address, bytes(packet), reason, syntax_error_reply(ca))

    if n < MIN_PACKET_LEN or n > MAX_PACKET_LEN or packet[-1] != TERMINATOR:
        return reject("bad length or terminator")
    body = bytes(packet[1:-1])
    if address == BROADCAST:
        if len(body) == 2 and body[0] == 0x30 and 1 <= body[1] <= 8:
            return AddressSet(body[1])
        if body == b"\x01\x00\x01":
            return IfClear(BROADCAST)
        return reject("unknown broadcast command")
    if body == b"\x01\x00\x01":
        return IfClear(address)
    if len(body) == 1 and body[0] & 0xF0 == 0x20:
        return Cancel(address, body[0] & 0x0F)
    if len(body) == 7 and body[:3] == b"\x01\x04\x47":
        pos = _nibbles_pos(body[3:])
        if pos is None:
            return reject("zoom position bytes must be 0x00..0x0F")
        return ZoomDirect(address, pos)
    if body == b"\x09\x04\x47":
        return ZoomPositionInquiry(address)
    return reject("unknown command")
