"""The VISCA client (pure command state machine a zoom service drives):
`poll(t_s) -> bytes to write`, `on_bytes(t_s, data) -> events`; one packet at a
time awaits its first reply, at most two socket commands in the camera.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Union

from common.codec.visca.codec import (
    ADDRESS_MAX,
    ADDRESS_MIN,
    BROADCAST,
    N_SOCKETS,
    ZOOM_POS_ENCODABLE_MAX,
    ZOOM_POS_OPTICAL_MAX,
    Ack,
    AddressSet,
    AddressSetReply,
    Cancel,
    Command,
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
)
from common.codec.visca.framer import (
    ParserStats,
    ViscaReplyParser,
)


# ------------------------------------------------------------- client events
@dataclass(frozen=True, slots=True)
class CommandDone:
    cmd_id: int
    command: Command
    t_s: float
    socket: int = 0                 # the socket it ran in (0: none)
    payload: bytes = b""            # inquiry payload, if any


@dataclass(frozen=True, slots=True)
class CommandFailed:
    """reason: timeout (no reply after all retries), completion_timeout,
    error (camera error `error_code`), cancelled, superseded (a newer zoom
    target replaced it before a resend), cleared (IF_Clear dropped it),
    dropped (queue full), lost (its socket was reused by a new ACK)."""
    cmd_id: int
    command: Command
    t_s: float
    reason: str
    error_code: int = -1


@dataclass(frozen=True, slots=True)
class ZoomPositionReported:
    zoom_pos: int
    t_s: float


@dataclass(frozen=True, slots=True)
class CameraNotAnswering:
    t_s: float
    last_reply_t_s: float           # NaN: never answered
    consecutive_timeouts: int


@dataclass(frozen=True, slots=True)
class CameraAnswering:
    t_s: float
    recovered: bool                 # False for the first reply ever


@dataclass(frozen=True, slots=True)
class AddressSetDone:
    next_address: int
    camera_present: bool            # our address < next_address
    t_s: float


@dataclass(frozen=True, slots=True)
class UnexpectedReply:
    reply: Reply
    t_s: float


ClientEvent = Union[CommandDone, CommandFailed, ZoomPositionReported, CameraNotAnswering,
                    CameraAnswering, AddressSetDone, UnexpectedReply]


# ------------------------------------------------------------- the client
@dataclass
class ViscaClientParams:
    address: int = 1                    # camera address 1..7
    reply_timeout_s: float = 0.5        # first reply (ACK / inquiry / IF_Clear / cancel)
    completion_timeout_s: float = 10.0  # ACK -> completion (a full zoom sweep is a few s)
    retries: int = 2                    # resends after a reply timeout or buffer-full
    busy_backoff_s: float = 0.1         # wait after "command buffer full"
    not_answering_after: int = 3        # consecutive reply timeouts -> CameraNotAnswering
    probe_interval_s: float = 1.0       # while not answering: one packet per interval
    queue_cap: int = 16                 # queued commands (the zoom target slot not included)
    reinit_on_recovery: bool = True     # address set + IF_Clear + inquiry when it returns
    max_zoom_pos: int = ZOOM_POS_OPTICAL_MAX

    def __post_init__(self) -> None:
        def rng(name, lo, hi, integer=False):
            v = getattr(self, name)
            ok = (type(v) is int) if integer else (isinstance(v, (int, float)) and math.isfinite(v))
            if not ok or not lo <= v <= hi:
                raise ValueError(f"{name}={v!r}: allowed {lo}..{hi}")
        rng("address", ADDRESS_MIN, ADDRESS_MAX, True)
        rng("reply_timeout_s", 0.01, 10.0)
        rng("completion_timeout_s", 0.1, 120.0)
        rng("retries", 0, 20, True)
        rng("busy_backoff_s", 0.0, 5.0)
        rng("not_answering_after", 1, 100, True)
        rng("probe_interval_s", 0.05, 60.0)
        rng("queue_cap", 1, 1000, True)
        rng("max_zoom_pos", 1, ZOOM_POS_ENCODABLE_MAX, True)


class _Expect(enum.Enum):
    ACK = "ack"                     # socket command: ACK, then completion
    INQUIRY = "inquiry"             # z0 50 payload FF
    IF_CLEAR = "if_clear"           # z0 50 FF
    IF_CLEAR_BCAST = "if_clear_bcast"   # 88 01 00 01 FF
    ADDRESS_SET = "address_set"     # 88 30 0w FF
    CANCEL = "cancel"               # z0 6y 04|05 FF


def _expect_for(cmd: Command) -> _Expect:
    if isinstance(cmd, ZoomDirect):
        return _Expect.ACK
    if isinstance(cmd, ZoomPositionInquiry):
        return _Expect.INQUIRY
    if isinstance(cmd, IfClear):
        return _Expect.IF_CLEAR_BCAST if cmd.broadcast else _Expect.IF_CLEAR
    if isinstance(cmd, AddressSet):
        return _Expect.ADDRESS_SET
    if isinstance(cmd, Cancel):
        return _Expect.CANCEL
    raise TypeError(f"not a VISCA command: {cmd!r}")


@dataclass(slots=True)
class _Item:
    cmd_id: int
    command: Command
    packet: bytes
    expect: _Expect
    attempts: int = 0
    t_sent_s: float = math.nan
    t_not_before_s: float = -math.inf
    t_ack_s: float = math.nan
    socket: int = 0
    internal: bool = False          # a probe the client made up itself


@dataclass(frozen=True, slots=True)
class ViscaClientStatus:
    answering: bool | None          # None: no reply and no verdict yet
    executing_sockets: tuple[int, ...]
    awaiting: str                   # what the in-flight packet waits for, "" if none
    queued: int
    zoom_target_queued: int         # -1: none
    last_zoom_pos: int              # -1: never reported
    last_reply_t_s: float
    counters: dict[str, int] = field(default_factory=dict)


class ViscaClient:
    """Pure VISCA command state machine (no I/O, explicit time).

    Drive it from one loop:
        events = client.on_bytes(t_s, port.read())   # also returns timer events
        port.write(client.poll(t_s))

    `set_zoom_target()` is latest-wins: a new target replaces a queued one
    that has not been sent (or is waiting for a resend). Other commands
    queue in order, up to `queue_cap`.
    """

    def __init__(self, params: ViscaClientParams | None = None) -> None:
        self.params = params or ViscaClientParams()
        self._parser = ViscaReplyParser()
        self._queue: deque[_Item] = deque()
        self._zoom: _Item | None = None
        self._pending: _Item | None = None
        self._executing: dict[int, _Item] = {}
        self._events: list[ClientEvent] = []
        self._next_id = 1
        self._answering: bool | None = None
        self._consecutive_timeouts = 0
        self._last_reply_t_s = math.nan
        self._t_next_send_s = -math.inf
        self._t_next_probe_s = -math.inf
        self.last_zoom_pos = -1
        self.counters: dict[str, int] = {k: 0 for k in (
            "packets_sent", "resends", "reply_timeouts", "completion_timeouts", "camera_errors",
            "buffer_full", "unexpected_replies", "foreign_replies", "zoom_replaced",
            "queue_dropped", "probes", "completed", "failed", "network_changes",
            "bad_socket_replies")}

    # ------------------------------------------------------------ requests
    @property
    def answering(self) -> bool | None:
        return self._answering

    @property
    def parser_stats(self) -> ParserStats:
        return self._parser.stats

    def _new_item(self, cmd: Command, internal: bool = False) -> _Item:
        item = _Item(self._next_id, cmd, encode_command(cmd), _expect_for(cmd), internal=internal)
        self._next_id += 1
        return item

    def submit(self, cmd: Command, *, front: bool = False) -> int:
        """Queue any command; returns its id (events name it)."""
        item = self._new_item(cmd)
        if front:
            self._queue.appendleft(item)
        else:
            self._queue.append(item)
        while len(self._queue) > self.params.queue_cap:
            dropped = self._queue.pop() if front else self._queue.popleft()
            self.counters["queue_dropped"] += 1
            self._fail(dropped, math.nan, "dropped")
        return item.cmd_id

    def set_zoom_target(self, zoom_pos: int) -> int:
        """Latest-wins CAM_Zoom Direct target (clamped to 0..max_zoom_pos).
        ValueError for a NaN or infinite target (no position to clamp to)."""
        try:
            finite = math.isfinite(zoom_pos)
        except TypeError:
            finite = False
        if not finite:
            raise ValueError(f"zoom_pos={zoom_pos!r}: must be a finite number")
        pos = int(min(max(int(round(zoom_pos)), 0), self.params.max_zoom_pos))
        if self._zoom is not None:
            self.counters["zoom_replaced"] += 1
        self._zoom = self._new_item(ZoomDirect(self.params.address, pos))
        return self._zoom.cmd_id

    def request_zoom_position(self) -> int:
        """Queue a zoom position inquiry unless one is already queued or in flight."""
        for it in self._queue:
            if isinstance(it.command, ZoomPositionInquiry):
                return it.cmd_id
        pend = self._pending
        if pend is not None and not pend.internal and isinstance(pend.command, ZoomPositionInquiry):
            return pend.cmd_id
        return self.submit(ZoomPositionInquiry(self.params.address))

    def cancel(self, socket: int) -> int:
        return self.submit(Cancel(self.params.address, socket), front=True)

    def queue_init(self) -> list[int]:
        """Address Set, IF_Clear (broadcast), then a zoom position inquiry,
        ahead of anything already queued."""
        cmds = [AddressSet(1), IfClear(BROADCAST), ZoomPositionInquiry(self.params.address)]
        return [self.submit(c, front=True) for c in reversed(cmds)][::-1]

    # ------------------------------------------------------------- status
    def status(self) -> ViscaClientStatus:
        return ViscaClientStatus(
            answering=self._answering,
            executing_sockets=tuple(sorted(self._executing)),
            awaiting=self._pending.expect.value if self._pending else "",
            queued=len(self._queue),
            zoom_target_queued=self._zoom.command.zoom_pos if self._zoom else -1,
            last_zoom_pos=self.last_zoom_pos,
            last_reply_t_s=self._last_reply_t_s,
            counters=dict(self.counters),
        )

    def in_camera(self) -> int:
        """Socket commands the camera may be holding (executing + awaiting ACK)."""
        n = len(self._executing)
        if self._pending is not None and self._pending.expect is _Expect.ACK:
            n += 1
        return n

    def take_events(self) -> list[ClientEvent]:
        ev, self._events = self._events, []
        return ev

    # ------------------------------------------------------------ driving
    def poll(self, t_s: float) -> bytes:
        """Run timers and return the bytes to write now (b"" if none)."""
        self._run_timers(t_s)
        if self._pending is not None or t_s < self._t_next_send_s:
            return b""
        item = self._next_sendable(t_s)
        if item is None:
            if self._answering is False and t_s >= self._t_next_probe_s:
                item = self._new_item(ZoomPositionInquiry(self.params.address), internal=True)
                self.counters["probes"] += 1
            else:
                return b""
        if item.attempts > 0:
            self.counters["resends"] += 1
        item.attempts += 1
        item.t_sent_s = t_s
        self._pending = item
        self.counters["packets_sent"] += 1
        if self._answering is False:
            self._t_next_send_s = t_s + self.params.probe_interval_s
            self._t_next_probe_s = t_s + self.params.probe_interval_s
        return item.packet

    def on_bytes(self, t_s: float, data: bytes) -> list[ClientEvent]:
        """Feed received bytes; returns every event since the last call
        (including timer events raised by `poll`)."""
        if data:
            for reply in self._parser.feed(data):
                self._handle(reply, t_s)
        return self.take_events()

    # ------------------------------------------------------------ internals
    def _next_sendable(self, t_s: float) -> _Item | None:
        socket_free = len(self._executing) < N_SOCKETS
        for i, it in enumerate(self._queue):
            if it.t_not_before_s > t_s:
                if it.expect is _Expect.ACK:
                    break           # keep socket commands in order
                continue
            if it.expect is _Expect.ACK and not socket_free:
                continue            # inquiries and the like may pass a blocked command
            del self._queue[i]
            return it
        if self._zoom is not None and socket_free and self._zoom.t_not_before_s <= t_s:
            it, self._zoom = self._zoom, None
            return it
        return None

    def _emit(self, ev: ClientEvent) -> None:
        self._events.append(ev)

    def _done(self, item: _Item, t_s: float, payload: bytes = b"") -> None:
        self.counters["completed"] += 1
        if not item.internal:
            self._emit(CommandDone(item.cmd_id, item.command, t_s, item.socket, payload))

    def _fail(self, item: _Item, t_s: float, reason: str, code: int = -1) -> None:
        self.counters["failed"] += 1
        if not item.internal:
            self._emit(CommandFailed(item.cmd_id, item.command, t_s, reason, code))

    def _requeue(self, item: _Item, t_not_before_s: float) -> None:
        item.t_not_before_s = t_not_before_s
        if item.expect is _Expect.ACK and isinstance(item.command, ZoomDirect):
            if self._zoom is None:
                self._zoom = item           # a newer target may still replace it
            else:
                self._fail(item, t_not_before_s, "superseded")
        elif not item.internal:
            self._queue.appendleft(item)

    def _run_timers(self, t_s: float) -> None:
        p = self.params
        it = self._pending
        if it is not None and t_s - it.t_sent_s >= p.reply_timeout_s:
            self._pending = None
            self.counters["reply_timeouts"] += 1
            self._consecutive_timeouts += 1
            if self._consecutive_timeouts >= p.not_answering_after and self._answering is not False:
                self._answering = False
                self._t_next_probe_s = t_s
                self._emit(CameraNotAnswering(t_s, self._last_reply_t_s, self._consecutive_timeouts))
            if it.internal:
                pass
            elif it.attempts <= p.retries:
                self._requeue(it, t_s)
            else:
                self._fail(it, t_s, "timeout")
        for sock in [s for s, e in self._executing.items() if t_s - e.t_ack_s >= p.completion_timeout_s]:
            e = self._executing.pop(sock)
            self.counters["completion_timeouts"] += 1
            self._fail(e, t_s, "completion_timeout")
            # free the camera's socket too, in case it is still holding it
            self.submit(Cancel(p.address, sock), front=True)

    def _alive(self, t_s: float) -> None:
        self._consecutive_timeouts = 0
        self._last_reply_t_s = t_s
        if self._answering is not True:
            recovered = self._answering is False
            self._answering = True
            self._t_next_send_s = -math.inf
            self._emit(CameraAnswering(t_s, recovered))
            if recovered and self.params.reinit_on_recovery:
                self.queue_init()

    def _unexpected(self, reply: Reply, t_s: float) -> None:
        self.counters["unexpected_replies"] += 1
        self._emit(UnexpectedReply(reply, t_s))

    def _clear_executing(self, t_s: float) -> None:
        for sock in sorted(self._executing):
            self._fail(self._executing.pop(sock), t_s, "cleared")

    def _handle(self, r: Reply, t_s: float) -> None:
        pend = self._pending
        exp = pend.expect if pend is not None else None
        addr = getattr(r, "address", None)
        if addr is not None and addr != self.params.address:
            self.counters["foreign_replies"] += 1
            return
        if isinstance(r, (AddressSetReply, IfClearEcho)):
            want = _Expect.ADDRESS_SET if isinstance(r, AddressSetReply) else _Expect.IF_CLEAR_BCAST
            if exp is not want:
                self._unexpected(r, t_s)
                return
        self._alive(t_s)

        if isinstance(r, Ack):
            if not 1 <= r.socket <= N_SOCKETS:
                # `z0 40 FF` / `z0 4F FF`: no camera socket has that number, so
                # no command is executing; the one in flight keeps waiting
                # for its real ACK (or its reply timeout and a resend)
                self.counters["bad_socket_replies"] += 1
                self._unexpected(r, t_s)
            elif exp is _Expect.ACK:
                old = self._executing.pop(r.socket, None)
                if old is not None:
                    self._fail(old, t_s, "lost")
                pend.socket = r.socket
                pend.t_ack_s = t_s
                self._executing[r.socket] = pend
                self._pending = None
            else:
                self._unexpected(r, t_s)
        elif isinstance(r, ZoomPositionReply):
            self.last_zoom_pos = r.zoom_pos
            self._emit(ZoomPositionReported(r.zoom_pos, t_s))
            if exp is _Expect.INQUIRY:
                self._pending = None
                self._done(pend, t_s, encode_reply(r)[2:-1])
            else:
                self._unexpected(r, t_s)
        elif isinstance(r, Completion):
            if r.socket != 0 and r.socket in self._executing:
                self._done(self._executing.pop(r.socket), t_s)
            elif 1 <= r.socket <= N_SOCKETS and exp is _Expect.ACK:
                pend.socket = r.socket          # its ACK was lost on the line
                self._pending = None
                self._done(pend, t_s)
            elif r.socket == 0 and exp is _Expect.IF_CLEAR and not r.payload:
                self._pending = None
                self._clear_executing(t_s)
                self._done(pend, t_s)
            elif r.socket == 0 and exp is _Expect.INQUIRY:
                self._pending = None
                self._done(pend, t_s, r.payload)
            else:
                self._unexpected(r, t_s)
        elif isinstance(r, ErrorReply):
            self.counters["camera_errors"] += 1
            self._handle_error(r, t_s, pend, exp)
        elif isinstance(r, AddressSetReply):
            self._pending = None
            self._done(pend, t_s)
            self._emit(AddressSetDone(r.next_address, self.params.address < r.next_address, t_s))
        elif isinstance(r, IfClearEcho):
            self._pending = None
            self._clear_executing(t_s)
            self._done(pend, t_s)
        elif isinstance(r, NetworkChange):
            self.counters["network_changes"] += 1
            if not any(isinstance(i.command, AddressSet) for i in self._queue):
                self.queue_init()

    def _handle_error(self, r: ErrorReply, t_s: float, pend: _Item | None, exp) -> None:
        y, code = r.socket, r.code
        is_cancel_reply = (exp is _Expect.CANCEL and pend.command.socket == y
                           and code in (ErrorCode.CANCELLED, ErrorCode.NO_SOCKET))
        if y != 0 and y in self._executing:
            item = self._executing.pop(y)
            if code == ErrorCode.CANCELLED:
                self._fail(item, t_s, "cancelled", code)
            else:
                self._fail(item, t_s, "error", code)
            if is_cancel_reply:
                self._pending = None
                self._done(pend, t_s)
            return
        if is_cancel_reply:
            self._pending = None
            self._done(pend, t_s)
            return
        if pend is None or exp is _Expect.CANCEL:
            self._unexpected(r, t_s)
            return
        self._pending = None
        if code == ErrorCode.BUFFER_FULL:
            self.counters["buffer_full"] += 1
            if pend.attempts <= self.params.retries:
                self._requeue(pend, t_s + self.params.busy_backoff_s)
                return
        if not pend.internal:
            self._fail(pend, t_s, "error", code)
