"""VISCA over RS-485 (9600 baud 8N1): codec for both directions and a pure
client state machine. Byte-exact spec: docs/wire/visca.md.

Packet formats (x = camera address 1..7, z = x + 8, y = socket nibble,
w = next free address, ee = error code, pqrs = 16-bit zoom position as four
nibbles, one per byte, each byte 0x0_). Every packet is 3..16 bytes and
ends with FF; FF appears nowhere else.

  controller -> camera                         bytes
    Address Set (broadcast)                    88 30 01 FF
    IF_Clear (broadcast)                       88 01 00 01 FF
    IF_Clear (camera x)                        8x 01 00 01 FF
    Cancel (socket y)                          8x 2y FF
    CAM_Zoom Direct                            8x 01 04 47 0p 0q 0r 0s FF
    CAM_Zoom position inquiry                  8x 09 04 47 FF

  camera -> controller                         bytes
    Address Set reply (from the last camera)   88 30 0w FF
    IF_Clear broadcast echo                    88 01 00 01 FF
    ACK (command accepted into socket y)       z0 4y FF
    Completion (command in socket y done)      z0 5y FF
    Completion (IF_Clear camera, inquiries)    z0 50 [payload] FF
    Zoom position inquiry reply                z0 50 0p 0q 0r 0s FF
    Error                                      z0 6y ee FF
        ee: 01 message length, 02 syntax (y = 0), 03 command buffer full
            (y = 0), 04 cancelled, 05 no socket, 41 not executable
    Network change (camera powered/reset)      z0 38 FF

Parsers: `ViscaReplyParser` (controller side) and `ViscaCommandParser`
(camera-simulator side) take bytes in arbitrary chunks, split at FF and
return typed packets. They never raise on bad bytes: garbage, runts,
overlong and unknown packets are counted in `stats` and dropped. The framer
also resynchronises on a header byte (0x80..0xFE) seen inside a packet:
VISCA never sends such a byte after the header, so it means the previous
packet lost its FF on the line.

`ViscaClient` is the I/O-free command state machine a zoom service drives:
`poll(t_s) -> bytes to write`, `on_bytes(t_s, data) -> events`. One packet
at a time awaits its first reply (ACK, inquiry reply, IF_Clear reply,
cancel reply), which makes reply matching unambiguous; at most two socket
commands are in the camera at once (the one awaiting its ACK included).

The package: `codec` (packets), `framer` (byte streams), `client` (the
command state machine); every name is importable from here.
"""

from common.codec.visca.client import (  # noqa: F401
    AddressSetDone,
    CameraAnswering,
    CameraNotAnswering,
    ClientEvent,
    CommandDone,
    CommandFailed,
    UnexpectedReply,
    ViscaClient,
    ViscaClientParams,
    ViscaClientStatus,
    ZoomPositionReported,
)
from common.codec.visca.codec import (  # noqa: F401
    ADDRESS_MAX,
    ADDRESS_MIN,
    BROADCAST,
    MAX_PACKET_LEN,
    MIN_PACKET_LEN,
    N_SOCKETS,
    TERMINATOR,
    ZOOM_POS_DIGITAL_MAX,
    ZOOM_POS_ENCODABLE_MAX,
    ZOOM_POS_OPTICAL_MAX,
    ZOOM_POS_WIDE,
    Ack,
    AddressSet,
    AddressSetReply,
    Cancel,
    Command,
    CommandRejected,
    Completion,
    ErrorCode,
    ErrorReply,
    IfClear,
    IfClearEcho,
    NetworkChange,
    Reply,
    ZoomDirect,
    ZoomPositionInquiry,
    ZoomPositionReply,
    encode_command,
    encode_reply,
    error_name,
    parse_command,
    parse_reply,
    syntax_error_reply,
)
from common.codec.visca.framer import (  # noqa: F401
    FramerState,
    ParserStats,
    ViscaCommandParser,
    ViscaReplyParser,
)
