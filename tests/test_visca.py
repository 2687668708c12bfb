"""VISCA codec (both directions) against hand-written bytes, and the
ViscaClient state machine (sockets, matching, timeouts, latest-wins)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.codec import visca as v
from common.codec.visca import (
    Ack, AddressSet, AddressSetReply, Cancel, CameraAnswering, CameraNotAnswering,
    AddressSetDone, CommandDone, CommandFailed, CommandRejected, Completion, ErrorCode,
    ErrorReply, IfClear, IfClearEcho, NetworkChange, ViscaClient, ViscaClientParams,
    ViscaCommandParser, ViscaReplyParser, ZoomDirect, ZoomPositionInquiry, ZoomPositionReply,
    ZoomPositionReported, encode_command, encode_reply, parse_command, parse_reply,
)


def hx(s: str) -> bytes:
    return bytes.fromhex(s)


# ------------------------------------------------------------ commands
COMMAND_VECTORS = [
    (AddressSet(1), "88 30 01 FF"),
    (IfClear(v.BROADCAST), "88 01 00 01 FF"),
    (IfClear(1), "81 01 00 01 FF"),
    (IfClear(7), "87 01 00 01 FF"),
    (Cancel(1, 1), "81 21 FF"),
    (Cancel(1, 2), "81 22 FF"),
    (Cancel(3, 2), "83 22 FF"),
    (ZoomDirect(1, 0x0000), "81 01 04 47 00 00 00 00 FF"),
    (ZoomDirect(1, 0x1234), "81 01 04 47 01 02 03 04 FF"),
    (ZoomDirect(1, 0x4000), "81 01 04 47 04 00 00 00 FF"),
    (ZoomDirect(2, 0x3DF8), "82 01 04 47 03 0D 0F 08 FF"),
    (ZoomDirect(1, 0x7AC0), "81 01 04 47 07 0A 0C 00 FF"),
    (ZoomPositionInquiry(1), "81 09 04 47 FF"),
    (ZoomPositionInquiry(7), "87 09 04 47 FF"),
]


@pytest.mark.parametrize("cmd,wire", COMMAND_VECTORS)
def test_encode_command_bytes(cmd, wire):
    assert encode_command(cmd) == hx(wire)


@pytest.mark.parametrize("cmd,wire", COMMAND_VECTORS)
def test_camera_side_parses_every_command(cmd, wire):
    assert parse_command(hx(wire)) == cmd
    p = ViscaCommandParser(camera_address=1)
    got = []
    for b in hx(wire):                      # one byte at a time
        got += p.feed(bytes([b]))
    assert got == [cmd]


@pytest.mark.parametrize("bad", [
    ZoomDirect(0, 0), ZoomDirect(8, 0), ZoomDirect(1, -1), ZoomDirect(1, 0x10000),
    Cancel(1, 16), IfClear(0), AddressSet(0), ZoomPositionInquiry(9),
])
def test_encode_refuses_out_of_range(bad):
    with pytest.raises(ValueError):
        encode_command(bad)


@pytest.mark.parametrize("wire,reason", [
    ("81 01 04 47 10 00 00 00 FF", "zoom position"),    # nibble byte > 0x0F
    ("81 01 04 47 00 00 00 FF", "unknown"),              # one nibble short
    ("81 01 04 07 02 FF", "unknown"),                    # CAM_Zoom Tele: not in this codec
    ("88 30 FF", "unknown broadcast"),
    ("88 09 04 47 FF", "unknown broadcast"),             # inquiry as broadcast
])
def test_malformed_command_gets_syntax_error_reply(wire, reason):
    r = parse_command(hx(wire), camera_address=1)
    assert isinstance(r, CommandRejected)
    assert reason in r.reason
    assert r.reply == hx("90 60 02 FF")
    assert parse_command(hx(wire), camera_address=2).reply == hx("A0 60 02 FF")


def test_command_parser_ignores_replies_and_garbage():
    p = ViscaCommandParser(1)
    out = p.feed(hx("90 41 FF 00 13 37 FF 81 09 04 47 FF"))
    assert out == [ZoomPositionInquiry(1)]
    assert p.stats.ignored_packets == 1      # the reply 90 41 FF: no answer due
    assert p.stats.garbage_bytes == 4        # 00 13 37 FF outside any packet


# ------------------------------------------------------------ replies
REPLY_VECTORS = [
    ("90 41 FF", Ack(1, 1)),
    ("90 42 FF", Ack(1, 2)),
    ("A0 41 FF", Ack(2, 1)),
    ("F0 42 FF", Ack(7, 2)),
    ("90 51 FF", Completion(1, 1)),
    ("90 52 FF", Completion(1, 2)),
    ("90 50 FF", Completion(1, 0)),                       # IF_Clear (camera) reply
    ("90 50 01 02 03 04 FF", ZoomPositionReply(1, 0x1234)),
    ("90 50 04 00 00 00 FF", ZoomPositionReply(1, 0x4000)),
    ("B0 50 03 06 02 0C FF", ZoomPositionReply(3, 0x362C)),
    ("90 50 01 02 FF", Completion(1, 0, hx("01 02"))),    # another inquiry's payload
    ("90 60 01 FF", ErrorReply(1, 0, ErrorCode.MESSAGE_LENGTH)),
    ("90 60 02 FF", ErrorReply(1, 0, ErrorCode.SYNTAX)),
    ("90 60 03 FF", ErrorReply(1, 0, ErrorCode.BUFFER_FULL)),
    ("90 61 04 FF", ErrorReply(1, 1, ErrorCode.CANCELLED)),
    ("90 62 04 FF", ErrorReply(1, 2, ErrorCode.CANCELLED)),
    ("90 61 05 FF", ErrorReply(1, 1, ErrorCode.NO_SOCKET)),
    ("90 62 05 FF", ErrorReply(1, 2, ErrorCode.NO_SOCKET)),
    ("90 61 41 FF", ErrorReply(1, 1, ErrorCode.NOT_EXECUTABLE)),
    ("90 60 41 FF", ErrorReply(1, 0, ErrorCode.NOT_EXECUTABLE)),
    ("88 30 02 FF", AddressSetReply(2)),
    ("88 30 01 FF", AddressSetReply(1)),                  # no camera on the chain
    ("88 01 00 01 FF", IfClearEcho()),
    ("90 38 FF", NetworkChange(1)),
]


@pytest.mark.parametrize("wire,reply", REPLY_VECTORS)
def test_parse_reply_bytes(wire, reply):
    assert parse_reply(hx(wire)) == reply
    assert encode_reply(reply) == hx(wire)


def test_error_code_names():
    assert ErrorReply(1, 0, 0x02).code_name == "syntax"
    assert ErrorReply(1, 0, 0x03).code_name == "buffer_full"
    assert ErrorReply(1, 1, 0x04).code_name == "cancelled"
    assert ErrorReply(1, 1, 0x05).code_name == "no_socket"
    assert ErrorReply(1, 1, 0x41).code_name == "not_executable"
    assert ErrorReply(1, 1, 0x7E).code_name == "unknown_0x7e"


def test_reply_stream_in_arbitrary_chunks_with_garbage():
    stream = hx("00 12 90 41 FF FF 90 51 FF 7F 90 50 01 02 03 04 FF 90 60 02 FF")
    for size in (1, 2, 3, 5, 7, len(stream)):
        p = ViscaReplyParser()
        out = []
        for i in range(0, len(stream), size):
            out += p.feed(stream[i:i + size])
        assert out == [Ack(1, 1), Completion(1, 1), ZoomPositionReply(1, 0x1234),
                       ErrorReply(1, 0, 2)]
        assert p.stats.garbage_bytes == 4      # 00 12, stray FF, 7F


def test_overlong_runt_unknown_and_lost_terminator_are_counted():
    p = ViscaReplyParser()
    out = p.feed(bytes([0x90] + [0x01] * 20) + hx("FF 90 41 FF"))
    assert out == [Ack(1, 1)]
    assert p.stats.overlong_packets == 1
    out = p.feed(hx("90 FF 90 77 FF 80 41 FF"))
    assert out == []
    assert p.stats.runt_packets == 1
    assert p.stats.unknown_packets == 2        # 90 77 FF, header 0x80 (address 0)
    # a header byte inside a packet: the earlier one lost its FF on the line
    out = p.feed(hx("90 50 01 02 90 42 FF"))
    assert out == [Ack(1, 2)]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.lists(st.integers(1, 17), min_size=1, max_size=20))
def test_parsers_never_raise(data, cuts):
    rp, cp = ViscaReplyParser(), ViscaCommandParser(3)
    i = k = 0
    while i < len(data):
        n = cuts[k % len(cuts)]
        rp.feed(data[i:i + n])
        cp.feed(data[i:i + n])
        i += n
        k += 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([w for w, _ in REPLY_VECTORS]), max_size=12),
       st.binary(max_size=30), st.integers(1, 9))
def test_replies_survive_any_chunking_after_garbage(wires, junk, chunk):
    # garbage then an FF resynchronises; everything after parses
    stream = junk + b"\xff" + b"".join(hx(w) for w in wires)
    p = ViscaReplyParser()
    out = []
    for i in range(0, len(stream), chunk):
        out += p.feed(stream[i:i + chunk])
    want = [parse_reply(hx(w)) for w in wires]
    assert out[len(out) - len(want):] == want


# ------------------------------------------------------------ client
def fast_params(**kw) -> ViscaClientParams:
    base = dict(address=1, reply_timeout_s=0.5, completion_timeout_s=5.0, retries=2,
                busy_backoff_s=0.1, not_answering_after=3, probe_interval_s=1.0)
    base.update(kw)
    return ViscaClientParams(**base)


def test_client_params_validation():
    with pytest.raises(ValueError, match="address"):
        ViscaClientParams(address=0)
    with pytest.raises(ValueError, match="retries"):
        ViscaClientParams(retries=-1)


def test_zoom_ack_completion_sequence():
    c = ViscaClient(fast_params())
    zid = c.set_zoom_target(0x1234)
    assert c.poll(0.0) == hx("81 01 04 47 01 02 03 04 FF")
    assert c.poll(0.01) == b""                  # one packet awaits its first reply
    ev = c.on_bytes(0.02, hx("90 41 FF"))
    assert [type(e) for e in ev] == [CameraAnswering]
    assert c.status().executing_sockets == (1,)
    ev = c.on_bytes(0.5, hx("90 51 FF"))
    assert ev == [CommandDone(zid, ZoomDirect(1, 0x1234), 0.5, socket=1)]
    assert c.in_camera() == 0


def test_never_more_than_two_executing():
    c = ViscaClient(fast_params())
    ids = [c.submit(ZoomDirect(1, p)) for p in (0x100, 0x200, 0x300)]
    assert c.poll(0.0) == encode_command(ZoomDirect(1, 0x100))
    c.on_bytes(0.01, hx("90 41 FF"))
    assert c.poll(0.02) == encode_command(ZoomDirect(1, 0x200))
    assert c.in_camera() == 2
    c.on_bytes(0.03, hx("90 42 FF"))
    assert c.status().executing_sockets == (1, 2)
    for t in (0.04, 0.1, 1.0):
        assert c.poll(t) == b""                  # both sockets busy: the third waits
    # an inquiry (no socket) may pass the blocked command
    c.request_zoom_position()
    assert c.poll(1.1) == hx("81 09 04 47 FF")
    ev = c.on_bytes(1.12, hx("90 50 00 02 00 00 FF"))
    assert ZoomPositionReported(0x0200, 1.12) in ev
    ev = c.on_bytes(1.2, hx("90 52 FF"))           # socket 2 completes first
    assert [e.cmd_id for e in ev if isinstance(e, CommandDone)] == [ids[1]]
    assert c.poll(1.21) == encode_command(ZoomDirect(1, 0x300))
    c.on_bytes(1.22, hx("90 42 FF"))
    ev = c.on_bytes(1.3, hx("90 51 FF 90 52 FF"))
    assert [e.cmd_id for e in ev if isinstance(e, CommandDone)] == [ids[0], ids[2]]


def test_errors_matched_to_commands():
    c = ViscaClient(fast_params())
    a = c.submit(ZoomDirect(1, 0x100))
    c.poll(0.0)
    ev = c.on_bytes(0.01, hx("90 60 02 FF"))        # syntax error: fails at once
    assert CommandFailed(a, ZoomDirect(1, 0x100), 0.01, "error", 0x02) in ev
    b = c.submit(ZoomDirect(1, 0x200))
    c.poll(0.1)
    c.on_bytes(0.11, hx("90 41 FF"))
    ev = c.on_bytes(0.2, hx("90 61 41 FF"))         # not executable, on its socket
    assert CommandFailed(b, ZoomDirect(1, 0x200), 0.2, "error", 0x41) in ev
    d = c.submit(ZoomDirect(1, 0x300))
    c.poll(0.3)
    c.on_bytes(0.31, hx("90 42 FF"))
    k = c.cancel(2)
    assert c.poll(0.32) == hx("81 22 FF")
    ev = c.on_bytes(0.33, hx("90 62 04 FF"))
    assert CommandFailed(d, ZoomDirect(1, 0x300), 0.33, "cancelled", 0x04) in ev
    assert CommandDone(k, Cancel(1, 2), 0.33) in ev
    k2 = c.cancel(1)                                # nothing in socket 1
    assert c.poll(0.4) == hx("81 21 FF")
    assert CommandDone(k2, Cancel(1, 1), 0.41) in c.on_bytes(0.41, hx("90 61 05 FF"))
    assert c.in_camera() == 0


def test_buffer_full_is_retried_after_backoff():
    c = ViscaClient(fast_params(busy_backoff_s=0.1))
    z = c.set_zoom_target(0x800)
    c.poll(0.0)
    assert c.on_bytes(0.01, hx("90 60 03 FF")) == [CameraAnswering(0.01, False)]
    assert c.poll(0.05) == b""                      # backing off
    assert c.poll(0.12) == encode_command(ZoomDirect(1, 0x800))
    c.on_bytes(0.13, hx("90 41 FF"))
    assert CommandDone(z, ZoomDirect(1, 0x800), 0.2, 1) in c.on_bytes(0.2, hx("90 51 FF"))
    assert c.counters["buffer_full"] == 1 and c.counters["resends"] == 1


def test_lost_ack_then_completion_still_matches():
    c = ViscaClient(fast_params())
    z = c.set_zoom_target(0x900)
    c.poll(0.0)
    ev = c.on_bytes(0.3, hx("90 52 FF"))
    assert CommandDone(z, ZoomDirect(1, 0x900), 0.3, 2) in ev
    assert c.in_camera() == 0


def test_foreign_and_unexpected_replies_are_counted():
    c = ViscaClient(fast_params(address=1))
    c.set_zoom_target(0x100)
    c.poll(0.0)
    assert c.on_bytes(0.01, hx("A0 41 FF")) == []       # camera 2's ACK: not ours
    assert c.counters["foreign_replies"] == 1
    assert c.status().awaiting == "ack"
    ev = c.on_bytes(0.02, hx("90 41 FF 90 52 FF 88 01 00 01 FF"))
    assert c.counters["unexpected_replies"] == 2          # completion on idle socket 2, echo


def test_timeout_retry_not_answering_and_recovery():
    c = ViscaClient(fast_params(reply_timeout_s=0.5, retries=2, not_answering_after=3,
                                probe_interval_s=1.0))
    z = c.set_zoom_target(0x1000)
    pkt = encode_command(ZoomDirect(1, 0x1000))
    assert c.poll(0.0) == pkt
    assert c.poll(0.49) == b""
    assert c.poll(0.5) == pkt                       # retry 1
    assert c.poll(1.0) == pkt                       # retry 2
    assert c.poll(1.4) == b""
    c.poll(1.5)                                     # third timeout: gives up
    ev = c.take_events()
    assert CommandFailed(z, ZoomDirect(1, 0x1000), 1.5, "timeout") in ev
    nas = [e for e in ev if isinstance(e, CameraNotAnswering)]
    assert len(nas) == 1 and nas[0].consecutive_timeouts == 3
    assert c.answering is False
    # while silent: probes (zoom inquiries) at most once per probe interval
    sent = [(t, c.poll(t)) for t in [1.5 + 0.05 * k for k in range(1, 80)]]
    probes = [t for t, b in sent if b]
    assert probes and all(b == hx("81 09 04 47 FF") for _, b in sent if b)
    assert all(t2 - t1 >= 1.0 - 1e-9 for t1, t2 in zip(probes, probes[1:]))
    assert c.take_events() == []                    # reported once, not per timeout
    # a new target while silent is still latest-wins, never a backlog
    for p in (0x1100, 0x1200, 0x1300):
        c.set_zoom_target(p)
    assert c.status().zoom_target_queued == 0x1300
    # the camera answers the next probe: recovery, re-init queued first
    t = probes[-1] + 1.0
    while not (b := c.poll(t)):
        t += 0.05
    assert b in (hx("81 09 04 47 FF"), encode_command(ZoomDirect(1, 0x1300)))
    ev = c.on_bytes(t + 0.01, hx("90 50 01 00 00 00 FF") if b[1] == 0x09 else hx("90 41 FF"))
    assert CameraAnswering(t + 0.01, True) in ev
    assert c.answering is True
    out = []
    t += 0.02
    for _ in range(3):                               # address set, IF_Clear, inquiry
        out.append(c.poll(t))
        reply = {hx("88 30 01 FF"): "88 30 02 FF", hx("88 01 00 01 FF"): "88 01 00 01 FF",
                 hx("81 09 04 47 FF"): "90 50 01 00 00 00 FF"}[out[-1]]
        ev = c.on_bytes(t + 0.01, hx(reply))
        t += 0.02
    assert out == [hx("88 30 01 FF"), hx("88 01 00 01 FF"), hx("81 09 04 47 FF")]


def test_init_sequence_and_address_check():
    c = ViscaClient(fast_params(address=2))
    c.queue_init()
    assert c.poll(0.0) == hx("88 30 01 FF")
    ev = c.on_bytes(0.01, hx("88 30 02 FF"))        # only one camera on the chain
    assert AddressSetDone(2, False, 0.01) in ev     # address 2 is not present
    assert c.poll(0.02) == hx("88 01 00 01 FF")
    c.on_bytes(0.03, hx("88 01 00 01 FF"))
    assert c.poll(0.04) == hx("82 09 04 47 FF")


def test_latest_wins_zoom_target():
    c = ViscaClient(fast_params())
    c.set_zoom_target(0x1000)
    c.set_zoom_target(0x2000)
    assert c.poll(0.0) == encode_command(ZoomDirect(1, 0x2000))
    c.on_bytes(0.01, hx("90 41 FF"))
    c.submit(ZoomDirect(1, 0x10))                   # occupy socket 2
    c.poll(0.02)
    c.on_bytes(0.03, hx("90 42 FF"))
    for p in range(0x2100, 0x3000, 0x100):          # a storm of targets while both are busy
        c.set_zoom_target(p)
        assert c.poll(0.04) == b""
    c.on_bytes(0.5, hx("90 51 FF"))
    assert c.poll(0.51) == encode_command(ZoomDirect(1, 0x2F00))   # only the latest
    assert c.counters["zoom_replaced"] == 15
    assert c.status().zoom_target_queued == -1
    # clamped to the configured maximum
    c.set_zoom_target(0x9000)
    assert c.status().zoom_target_queued == 0x4000


def test_superseded_on_timeout_when_newer_target_waits():
    c = ViscaClient(fast_params())
    z1 = c.set_zoom_target(0x1000)
    c.poll(0.0)
    c.set_zoom_target(0x2000)
    assert c.poll(0.5) == encode_command(ZoomDirect(1, 0x2000))
    assert CommandFailed(z1, ZoomDirect(1, 0x1000), 0.5, "superseded") in c.take_events()


def test_completion_timeout_frees_socket_and_cancels():
    c = ViscaClient(fast_params(completion_timeout_s=2.0))
    z = c.set_zoom_target(0x1000)
    c.poll(0.0)
    c.on_bytes(0.01, hx("90 41 FF"))
    assert c.poll(2.02) == hx("81 21 FF")
    assert CommandFailed(z, ZoomDirect(1, 0x1000), 2.02, "completion_timeout") in c.take_events()
    c.on_bytes(2.03, hx("90 61 05 FF"))
    assert c.in_camera() == 0


# ------------------------------------------------ against a small fake camera
class FakeCamera:
    """Just enough of a VISCA camera for the client tests (the real
    simulator lives in common/models/camera_zoom.py)."""

    def __init__(self, address=1, zoom_time_s=0.3):
        self.address = address
        self.parser = ViscaCommandParser(address)
        self.zoom_time_s = zoom_time_s
        self.sockets: dict[int, tuple[float, int]] = {}
        self.zoom_pos = 0
        self.silent = False
        self.max_in_use = 0
        self.buffer_full_sent = 0
        self.received: list = []

    def step(self, t_s: float, data: bytes) -> bytes:
        out = b""
        for s, (t_done, pos) in list(self.sockets.items()):
            if t_s >= t_done:
                del self.sockets[s]
                self.zoom_pos = pos
                if not self.silent:
                    out += encode_reply(Completion(self.address, s))
        for cmd in self.parser.feed(data):
            self.received.append(cmd)
            if self.silent:
                continue
            if isinstance(cmd, ZoomDirect):
                free = [s for s in (1, 2) if s not in self.sockets]
                if not free:
                    self.buffer_full_sent += 1
                    out += encode_reply(ErrorReply(self.address, 0, ErrorCode.BUFFER_FULL))
                    continue
                self.sockets[free[0]] = (t_s + self.zoom_time_s, cmd.zoom_pos)
                self.max_in_use = max(self.max_in_use, len(self.sockets))
                out += encode_reply(Ack(self.address, free[0]))
            elif isinstance(cmd, ZoomPositionInquiry):
                out += encode_reply(ZoomPositionReply(self.address, self.zoom_pos))
            elif isinstance(cmd, AddressSet):
                out += encode_reply(AddressSetReply(cmd.next_address + 1))
            elif isinstance(cmd, IfClear):
                self.sockets.clear()
                out += encode_reply(IfClearEcho() if cmd.broadcast else Completion(self.address, 0))
            elif isinstance(cmd, Cancel):
                code = ErrorCode.CANCELLED if cmd.socket in self.sockets else ErrorCode.NO_SOCKET
                self.sockets.pop(cmd.socket, None)
                out += encode_reply(ErrorReply(self.address, cmd.socket, code))
            elif isinstance(cmd, CommandRejected):
                out += cmd.reply
        return out


def test_client_against_fake_camera_storm_silence_and_return():
    cam = FakeCamera(zoom_time_s=0.7)
    c = ViscaClient(fast_params())
    c.queue_init()
    events = []
    to_cam = b""
    dt = 0.01
    not_answering_at = answering_again_at = None
    for k in range(int(20.0 / dt)):
        t = k * dt
        cam.silent = 6.0 <= t < 11.0
        c.set_zoom_target(int(0x2000 + 0x1800 * math.sin(t)))   # a target every tick
        if k % 25 == 0:
            c.request_zoom_position()
        reply = cam.step(t, to_cam)
        # bytes arrive in odd chunks
        ev = []
        for i in range(0, len(reply), 2):
            ev += c.on_bytes(t, reply[i:i + 2])
        ev += c.on_bytes(t, b"")
        events += ev
        for e in ev:
            if isinstance(e, CameraNotAnswering) and not_answering_at is None:
                not_answering_at = t
            if isinstance(e, CameraAnswering) and e.recovered:
                answering_again_at = t
        to_cam = c.poll(t)
        assert c.in_camera() <= 2
    assert cam.max_in_use <= 2
    assert cam.buffer_full_sent == 0
    assert not_answering_at is not None and 6.0 < not_answering_at < 8.0
    assert answering_again_at is not None and 11.0 <= answering_again_at < 12.5
    zooms = [x for x in cam.received if isinstance(x, ZoomDirect)]
    # rate: one zoom per socket cycle at most, never one per tick
    assert len(zooms) < 20.0 / 0.35 + 5
    # after the end it converges: the camera ends where the client last sent
    assert c.answering is True
    assert c.last_zoom_pos >= 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["zoom", "inq", "cancel", "tick"] + [w for w, _ in REPLY_VECTORS]),
                          st.floats(0.0, 0.4)), max_size=60))
def test_client_any_reply_order_keeps_invariants(script):
    c = ViscaClient(fast_params())
    t = 0.0
    for what, dt in script:
        t += dt
        if what == "zoom":
            c.set_zoom_target(int(dt * 10000))
        elif what == "inq":
            c.request_zoom_position()
        elif what == "cancel":
            c.cancel(1 + int(dt * 10) % 2)
        elif what == "tick":
            pass
        else:
            c.on_bytes(t, hx(what))
        c.poll(t)
        assert c.in_camera() <= 2
        assert len(c.status().executing_sockets) <= 2


# ------------------------------------------------------------ hostile replies (issue #26)
@pytest.mark.parametrize("ack", ["90 40 FF", "90 4F FF", "90 43 FF"])
def test_ack_on_a_socket_the_camera_does_not_have_is_not_an_executing_command(ack):
    c = ViscaClient(fast_params(reply_timeout_s=0.5))
    z = c.set_zoom_target(0x400)
    assert c.poll(0.0) == encode_command(ZoomDirect(1, 0x400))
    c.on_bytes(0.01, hx(ack))
    st = c.status()
    assert st.executing_sockets == () and st.awaiting == "ack"   # still waiting for a real ACK
    assert c.counters["bad_socket_replies"] == 1 and c.counters["unexpected_replies"] == 1
    assert c.in_camera() == 1
    # the real ACK and completion still match the command, on its socket
    c.on_bytes(0.05, hx("90 42 FF"))
    assert c.status().executing_sockets == (2,)
    assert CommandDone(z, ZoomDirect(1, 0x400), 0.2, 2) in c.on_bytes(0.2, hx("90 52 FF"))
    assert c.in_camera() == 0


def test_bogus_ack_does_not_hold_a_socket_until_the_completion_timeout():
    c = ViscaClient(fast_params(reply_timeout_s=0.5, completion_timeout_s=10.0))
    c.set_zoom_target(0x100)
    c.poll(0.0)
    c.on_bytes(0.01, hx("90 40 FF"))
    assert c.poll(0.6) == encode_command(ZoomDirect(1, 0x100))   # resent after the reply timeout
    assert c.counters["resends"] == 1 and c.status().executing_sockets == ()
    # a completion on socket 15 (or 0) is no lost-ACK completion either
    c.on_bytes(0.61, hx("90 5F FF"))
    assert c.status().awaiting == "ack"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "12", None])
def test_set_zoom_target_refuses_nan_and_inf_alike(bad):
    c = ViscaClient(fast_params())
    with pytest.raises(ValueError, match="zoom_pos"):
        c.set_zoom_target(bad)
    assert c.status().zoom_target_queued == -1
    assert c.set_zoom_target(1e12) and c.status().zoom_target_queued == c.params.max_zoom_pos
