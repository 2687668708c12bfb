"""The VISCA camera's behaviour over the zoom model (pure: bytes and an
explicit time in, reply bytes out): the commands, replies, sockets and errors
the simulator (services/sim/camera.py) answers on its serial port, and the
zoom service's tests drive directly."""

from __future__ import annotations

from common.codec import visca as V
from common.models.camera_zoom import ZoomCamera


class ViscaCamera:
    """The camera's VISCA behaviour over the zoom model (pure: bytes and an
    explicit time in, reply bytes out). `on_bytes(t, data)` handles commands,
    `poll(t)` emits completions that are due, `next_due_s()` says when the
    next one is."""

    def __init__(self, model: ZoomCamera, address: int = 1) -> None:
        self.model = model
        self.address = address
        self._parser = V.ViscaCommandParser(address)
        self._sockets: dict[int, float] = {}        # socket -> completion time
        self.max_executing = 0
        self.counters: dict[str, int] = {k: 0 for k in (
            "packets", "zoom_direct", "inquiries", "address_set", "if_clear", "cancel",
            "syntax_errors", "buffer_full", "not_executable", "no_socket", "cancelled", "acks",
            "completions", "ignored_other_address")}

    @property
    def executing(self) -> int:
        return len(self._sockets)

    @property
    def parser_stats(self) -> V.ParserStats:
        return self._parser.stats

    def _reply(self, r) -> bytes:
        return V.encode_reply(r)

    def next_due_s(self) -> float | None:
        return min(self._sockets.values()) if self._sockets else None

    def poll(self, t_s: float) -> bytes:
        out = bytearray()
        for sock in sorted(s for s, t_done in self._sockets.items() if t_done <= t_s):
            del self._sockets[sock]
            self.counters["completions"] += 1
            out += self._reply(V.Completion(self.address, sock))
        return bytes(out)

    def on_bytes(self, t_s: float, data: bytes) -> bytes:
        out = bytearray(self.poll(t_s))
        for c in self._parser.feed(data):
            out += self._handle(t_s, c)
        return bytes(out)

    def _mine(self, address: int) -> bool:
        if address == V.BROADCAST or address == self.address:
            return True
        self.counters["ignored_other_address"] += 1
        return False

    def _handle(self, t: float, c) -> bytes:
        cnt = self.counters
        cnt["packets"] += 1
        if isinstance(c, V.CommandRejected):
            if not self._mine(c.address):
                return b""
            cnt["syntax_errors"] += 1
            return c.reply
        if isinstance(c, V.AddressSet):
            cnt["address_set"] += 1
            self.address = min(c.next_address, V.ADDRESS_MAX)
            self._parser.camera_address = self.address
            return self._reply(V.AddressSetReply(min(c.next_address + 1, 8)))
        if not self._mine(c.address):
            return b""
        if isinstance(c, V.IfClear):
            cnt["if_clear"] += 1
            if self._sockets:
                self.model.cancel(t)
                self._sockets.clear()
            return self._reply(V.IfClearEcho() if c.broadcast else V.Completion(self.address, 0))
        if isinstance(c, V.ZoomPositionInquiry):
            cnt["inquiries"] += 1
            return self._reply(V.ZoomPositionReply(self.address, self.model.position_at(t)))
        if isinstance(c, V.Cancel):
            cnt["cancel"] += 1
            if c.socket in self._sockets:
                del self._sockets[c.socket]
                self.model.cancel(t)
                for s in self._sockets:          # the motion they were part of stopped here
                    self._sockets[s] = t
                cnt["cancelled"] += 1
                return self._reply(V.ErrorReply(self.address, c.socket, V.ErrorCode.CANCELLED)) + self.poll(t)
            cnt["no_socket"] += 1
            return self._reply(V.ErrorReply(self.address, c.socket, V.ErrorCode.NO_SOCKET))
        if isinstance(c, V.ZoomDirect):
            cnt["zoom_direct"] += 1
            if len(self._sockets) >= V.N_SOCKETS:
                cnt["buffer_full"] += 1
                return self._reply(V.ErrorReply(self.address, 0, V.ErrorCode.BUFFER_FULL))
            sock = min(s for s in range(1, V.N_SOCKETS + 1) if s not in self._sockets)
            cnt["acks"] += 1
            out = self._reply(V.Ack(self.address, sock))
            if c.zoom_pos > self.model.lens.max_position:
                cnt["not_executable"] += 1
                return out + self._reply(V.ErrorReply(self.address, sock, V.ErrorCode.NOT_EXECUTABLE))
            t_done = self.model.command(t, c.zoom_pos)
            for s in self._sockets:              # retargeted: they complete on arrival too
                self._sockets[s] = t_done
            self._sockets[sock] = t_done
            self.max_executing = max(self.max_executing, len(self._sockets))
            return out + self.poll(t)
        return b""                                # pragma: no cover - parser returns no other type
