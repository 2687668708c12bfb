"""A small progress bar for long work (replay, export, benchmarks), on stderr.

Draws only when stderr is a terminal or TRACKER_PROGRESS=1; otherwise prints
a line every 10 %. No dependency."""

from __future__ import annotations

import os
import sys
import time


class Progress:
    def __init__(self, total: float, label: str = "", unit: str = ""):
        self.total = max(total, 1e-9)
        self.label = label
        self.unit = unit
        self.done = 0.0
        self._t0 = time.monotonic()
        self._last_draw = 0.0
        self._last_decile = -1
        self._tty = sys.stderr.isatty() or os.environ.get("TRACKER_PROGRESS") == "1"

    def update(self, n: float = 1.0) -> None:
        self.done += n
        self._draw()

    def set(self, done: float) -> None:
        self.done = done
        self._draw()

    def _draw(self, final: bool = False) -> None:
        frac = min(self.done / self.total, 1.0)
        now = time.monotonic()
        if self._tty:
            if not final and now - self._last_draw < 0.1:
                return
            self._last_draw = now
            width = 30
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            el = now - self._t0
            eta = el / frac - el if frac > 0 else 0.0
            sys.stderr.write(f"\r{self.label} [{bar}] {frac * 100:5.1f}%  {el:5.1f}s  eta {eta:5.1f}s ")
            if final:
                sys.stderr.write("\n")
            sys.stderr.flush()
        else:
            dec = int(frac * 10)
            if final:
                sys.stderr.write(f"{self.label}: done in {now - self._t0:.1f} s\n")
            elif dec != self._last_decile:
                self._last_decile = dec
                sys.stderr.write(f"{self.label}: {frac * 100:.0f}%\n")
            sys.stderr.flush()

    def close(self) -> None:
        self._draw(final=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
