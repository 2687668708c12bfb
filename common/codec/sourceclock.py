"""A source's own clock mapped to ours (pure): an autopilot's time since boot
(MAVLink), an ADS-B receiver's 12 MHz counter (Beast).

Used by the MAVLink and the ADS-B ingest cores; no I/O, no third-party
imports (the `tracker` command builds its parser without loading pymavlink
or pyModeS).
"""

from __future__ import annotations

BOOT_RESET_BACK_S = 1.0      # a source time that goes back by more than this: the source restarted
BOOT_WINDOW_S = 30.0         # the minimum of (arrival - source time) is kept over two such windows


class BootClock:
    """Maps an autopilot's time since boot to our clock.

    offset = the smallest (arrival - boot time) seen: the boot instant plus
    the fastest delivery, kept as the minimum over the last two windows of
    BOOT_WINDOW_S (so a clock drift of tens of ppm is followed), reset when
    the boot time goes back (a reboot). `min_latency_s` is subtracted: the
    link's fastest delivery, which the minimum cannot see."""

    def __init__(self, min_latency_s: float = 0.0):
        self.min_latency_ns = int(min_latency_s * 1e9)
        self.offset_ns: int | None = None
        self._cur = self._prev = None
        self._t_window_ns = 0
        self._last_boot_ns = -1
        self.resets = 0

    def map(self, boot_ns: int, t_rx_ns: int) -> int:
        if self._last_boot_ns >= 0 and boot_ns < self._last_boot_ns - int(BOOT_RESET_BACK_S * 1e9):
            self._cur = self._prev = None
            self.resets += 1
        self._last_boot_ns = boot_ns
        cand = t_rx_ns - boot_ns
        if self._cur is None:
            self._cur, self._prev, self._t_window_ns = cand, None, t_rx_ns
        elif t_rx_ns - self._t_window_ns > BOOT_WINDOW_S * 1e9:
            self._prev, self._cur, self._t_window_ns = self._cur, cand, t_rx_ns
        elif cand < self._cur:
            self._cur = cand
        off = self._cur if self._prev is None else min(self._cur, self._prev)
        self.offset_ns = off
        return boot_ns + off - self.min_latency_ns
