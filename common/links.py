"""Byte links for the ingest sources: one spec string, one interface.

`open_link(spec, baud)` gives an object with the SerialLink interface
(`read_some()`, `write()`, `is_open`, `ensure_open()`, `last_error`,
`opens`, `close()`), whatever the transport:

    /dev/ttyUSB0, COM3        a serial port (baud applies)
    socket://HOST:PORT        a TCP client (pyserial's URL handler; reconnects)
    tcp:HOST:PORT             the same, spelled as MAVLink tools spell it
    udpin:HOST:PORT           UDP, listening on HOST:PORT (e.g. udpin:0.0.0.0:14550);
                              writes go to the last sender
    udpout:HOST:PORT          UDP, sending to HOST:PORT from an ephemeral port
                              (connect to a mavlink-router / MAVProxy UDP server:
                              it answers whoever sends, so something must be written)
    any other pyserial URL    (rfc2217://, loop://)

Nothing here raises on a missing device, a refused connection or an
address in use: the link stays closed, says why in `last_error`, and is
retried every `reopen_interval_s`.
"""

from __future__ import annotations

import logging
import select
import socket
import time

from common.serialport import SerialLink

log = logging.getLogger("link")

UDP_MAX = 65535


def parse_host_port(spec: str, what: str, allow_any_port: bool = False) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); ValueError naming `what` otherwise.
    allow_any_port: port 0 (a free one, for a server) is allowed."""
    host, sep, port = spec.rpartition(":")
    lo = 0 if allow_any_port else 1
    if not sep or not host or not port.isdigit() or not lo <= int(port) < 65536:
        raise ValueError(f"{what}={spec!r}: expected HOST:PORT with a port {lo}..65535")
    return host, int(port)


def check_link_spec(spec: str, what: str = "port") -> None:
    """Validate a link spec at configuration time (ValueError naming `what`)."""
    if not spec:
        raise ValueError(f"{what}='': give a device path, socket://HOST:PORT, tcp:HOST:PORT, "
                         "udpin:HOST:PORT or udpout:HOST:PORT")
    for prefix in ("udpin:", "udpout:", "tcp:"):
        if spec.startswith(prefix):
            try:
                parse_host_port(spec[len(prefix):], what)
            except ValueError:
                raise ValueError(f"{what}={spec!r}: expected {prefix}HOST:PORT with a port "
                                 "1..65535") from None


class UdpLink:
    """A UDP socket with the SerialLink interface (see the module doc)."""

    def __init__(self, spec: str, *, reopen_interval_s: float = 1.0, read_timeout_s: float = 0.05,
                 name: str = "udp"):
        if spec.startswith("udpin:"):
            self.listen = True
            self.addr = parse_host_port(spec[6:], "port")
        elif spec.startswith("udpout:"):
            self.listen = False
            self.addr = parse_host_port(spec[7:], "port")
        else:
            raise ValueError(f"port={spec!r}: not a udpin:/udpout: spec")
        self.port = spec
        self.name = name
        self.reopen_interval_s = reopen_interval_s
        self.read_timeout_s = read_timeout_s
        self._sock: socket.socket | None = None
        self._peer: tuple | None = None if self.listen else self.addr
        self._next_try = 0.0
        self.last_error = ""
        self.opens = 0
        self.errors = 0

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def ensure_open(self) -> bool:
        if self._sock is not None:
            return True
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + self.reopen_interval_s
        try:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                if self.listen:
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    s.bind(self.addr)
                else:
                    s.bind(("0.0.0.0", 0))
                s.setblocking(False)
            except OSError:
                s.close()
                raise
        except OSError as e:
            msg = (f"cannot open {self.name} link {self.port!r}: {e}; retrying every "
                   f"{self.reopen_interval_s:g} s")
            if msg != self.last_error:
                log.error(msg)
            self.last_error = msg
            return False
        self._sock = s
        self.opens += 1
        log.info("%s link %s open", self.name, self.port)
        self.last_error = ""
        return True

    def read_some(self) -> bytes:
        if not self.ensure_open():
            time.sleep(min(self.read_timeout_s, 0.05))
            return b""
        s = self._sock
        try:
            if not select.select([s], [], [], self.read_timeout_s)[0]:
                return b""
            out = bytearray()
            while True:
                try:
                    data, peer = s.recvfrom(UDP_MAX)
                except BlockingIOError:
                    break
                if self.listen:
                    self._peer = peer
                out += data
            return bytes(out)
        except ConnectionRefusedError:
            # udpout to a port nobody listens on: ICMP refused; keep trying
            self.last_error = f"{self.name} link {self.port!r}: connection refused (nobody there yet)"
            return b""
        except OSError as e:
            self.errors += 1
            self.last_error = f"{self.name} link {self.port!r} read failed: {e}; reopening"
            log.error(self.last_error)
            self.close()
            return b""

    def write(self, data: bytes) -> bool:
        if not self.ensure_open() or self._peer is None:
            return False
        try:
            self._sock.sendto(data, self._peer)
            return True
        except OSError as e:
            self.last_error = f"{self.name} link {self.port!r} write failed: {e}"
            return False

    def close(self) -> None:
        s, self._sock = self._sock, None
        if s is not None:
            try:
                s.close()
            except OSError:
                pass


def open_link(spec: str, baud: int = 115200, *, reopen_interval_s: float = 1.0,
              name: str = "radio"):
    """The link for `spec` (see the module doc). Opening happens lazily, on
    the first read/write, and is retried; ValueError for a malformed spec."""
    check_link_spec(spec)
    if spec.startswith(("udpin:", "udpout:")):
        return UdpLink(spec, reopen_interval_s=reopen_interval_s, name=name)
    if spec.startswith("tcp:"):
        spec = "socket://" + spec[4:]
    return SerialLink(spec, baud, reopen_interval_s=reopen_interval_s, name=name)
