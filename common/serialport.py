"""The one serial-port base for the hardware-facing services (ingest, gimbal,
zoom) and the simulators' shells.

`SerialLink` opens a device path or any pyserial URL (`/dev/ttyUSB0`,
`socket://host:port`, `rfc2217://...`, `loop://`), and survives the device
going away: a failed open or a read/write error closes the port, records a
clear reason, and `ensure_open()` retries no more often than
`reopen_interval_s`. So a USB radio unplugged and replugged resumes without
a restart. Nothing here raises on a missing or vanished device.

`make_pty_pair()` creates a pseudo-terminal pair for simulators: the
simulator keeps the master end, the service opens the printed slave path.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty

import serial

log = logging.getLogger("serial")


class SerialLink:
    def __init__(self, port: str, baud: int, *, reopen_interval_s: float = 1.0,
                 read_timeout_s: float = 0.05, name: str = "serial"):
        self.port = port
        self.baud = baud
        self.reopen_interval_s = reopen_interval_s
        self.read_timeout_s = read_timeout_s
        self.name = name
        self._ser: serial.SerialBase | None = None
        self._next_try = 0.0
        self.last_error = ""
        self.opens = 0
        self.errors = 0
        self._lock = threading.Lock()  # one reader thread and one writer may share a link

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def ensure_open(self) -> bool:
        """Open the port if closed and the retry interval has passed."""
        if self._ser is not None:
            return True
        with self._lock:
            return self._open_locked()

    def _open_locked(self) -> bool:
        if self._ser is not None:
            return True
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + self.reopen_interval_s
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baud,
                                              timeout=self.read_timeout_s, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as e:
            msg = f"cannot open {self.name} port {self.port!r}: {e}; retrying every {self.reopen_interval_s:g} s"
            if msg != self.last_error:
                log.error(msg)
            self.last_error = msg
            return False
        self.opens += 1
        if self.last_error:
            log.info("%s port %s open again", self.name, self.port)
        else:
            log.info("%s port %s open at %d baud", self.name, self.port, self.baud)
        self.last_error = ""
        return True

    def _fail(self, what: str, e: Exception) -> None:
        self.errors += 1
        self.last_error = f"{self.name} port {self.port!r} {what} failed: {e}; reopening"
        log.error(self.last_error)
        self.close()
        self._next_try = time.monotonic() + self.reopen_interval_s

    def read_some(self) -> bytes:
        """Whatever is available, waiting up to read_timeout_s for the first
        byte; b'' on timeout or when the port is closed (sleeps briefly then)."""
        if not self.ensure_open():
            time.sleep(min(self.read_timeout_s, 0.05))
            return b""
        ser = self._ser
        if ser is None:
            return b""
        try:
            fd = getattr(ser, "fd", None)
            if isinstance(fd, int) and fd >= 0:
                # a tty or pty: one select and one read of whatever is there (pyserial's
                # read(1) + in_waiting + read(n) costs four more system calls a frame)
                if not select.select([fd], [], [], self.read_timeout_s)[0]:
                    return b""
                data = os.read(fd, 65536)
                if not data:
                    raise serial.SerialException("the device reports data but returned none "
                                                 "(disconnected?)")
                return data
            n = ser.in_waiting        # URL handlers (socket://, loop://, rfc2217://)
            data = ser.read(n if n > 0 else 1)
            if data:
                n = ser.in_waiting
                if n:
                    data += ser.read(n)
            return data
        except (serial.SerialException, OSError, TypeError, AttributeError, ValueError) as e:
            # TypeError/AttributeError/ValueError: a vanished fd can fail inside select()
            self._fail("read", e)
            return b""

    def write(self, data: bytes) -> bool:
        ser = self._ser
        if ser is None:         # closed: open it if the retry interval has passed
            if not self.ensure_open():
                return False
            ser = self._ser
            if ser is None:
                return False
        try:
            fd = getattr(ser, "fd", None)
            if isinstance(fd, int) and fd >= 0:
                # a tty or pty: one write() call; pyserial's write adds a select and
                # timeout bookkeeping to every line. What the device cannot take at
                # once goes through pyserial (its write timeout then applies).
                try:
                    n = os.write(fd, data)
                except BlockingIOError:
                    n = 0
                if n < len(data):
                    ser.write(data[n:])
                return True
            ser.write(data)
            return True
        except (serial.SerialException, OSError) as e:
            self._fail("write", e)
            return False

    def reset_input(self) -> None:
        if self._ser is not None:
            try:
                self._ser.reset_input_buffer()
            except (serial.SerialException, OSError):
                pass

    def close(self) -> None:
        with self._lock:
            ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass


def make_pty_pair(link_path: str | None = None) -> tuple[int, str]:
    """Create a raw pty pair; returns (master_fd, slave_path). With
    `link_path`, also make a symlink there pointing at the slave (stable
    path for configs). The slave is kept open by nobody: the service opens
    it by path."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    # Keep the slave fd open until the first client opens it, so early writes
    # by the simulator don't fail with EIO; the caller may close it later.
    if link_path:
        try:
            os.unlink(link_path)
        except FileNotFoundError:
            pass
        os.symlink(path, link_path)
    make_pty_pair.slave_fds.append(slave)
    return master, path


make_pty_pair.slave_fds = []
