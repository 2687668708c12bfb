"""Zoom camera model (BirdDog MAKI Ultra 20x-like), pure core.

VISCA zoom positions run 0x0000 (wide) .. 0x4000 (optical tele). The
position is not linear in magnification, so each camera has a table of
(position, horizontal field of view); between rows the FOV is interpolated
linearly in log(FOV) (i.e. magnification changes by a constant factor per
position step within a row). The table is common.zoom.ZoomFovTable, the
same one the zoom service plans with (DEFAULT_20X_FOV_TABLE: ~60 deg wide
to ~3.3 deg tele, an illustrative table until one is measured on the camera).

Zoom motion: after `start_delay_s` the position moves at a constant rate,
full travel (0x0000 -> 0x4000) in `full_travel_s` (~3 s), so the zoom
time depends on the distance travelled. `command(t_s, target)` starts a
move from wherever the zoom is at t_s; `position_at(t_s)` gives the
position as it moves; `busy_until` is when the current move ends.

Angles in radians (`fov_for_position`, `position_for_fov`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.zoom import DEFAULT_20X_FOV_TABLE, ZoomFovTable

ZOOM_WIDE = 0x0000
ZOOM_TELE = 0x4000


@dataclass(frozen=True)
class ZoomLens:
    """A camera's zoom drive: its zoom -> FOV table (common.zoom.ZoomFovTable,
    the one table the zoom service also plans with) and motion constants."""

    name: str
    fov: ZoomFovTable = DEFAULT_20X_FOV_TABLE
    aspect: float = 16.0 / 9.0
    full_travel_s: float = 3.0
    start_delay_s: float = 0.05

    def __post_init__(self):
        if self.fov.zoom_pos[0] != ZOOM_WIDE:
            raise ValueError(f"{self.name!r}: the FOV table must start at zoom position 0")
        if not 0.1 <= self.full_travel_s <= 60:
            raise ValueError(f"full_travel_s={self.full_travel_s!r}: allowed 0.1..60 s")
        if not 0 <= self.start_delay_s <= 5:
            raise ValueError(f"start_delay_s={self.start_delay_s!r}: allowed 0..5 s")

    @property
    def positions(self) -> tuple:
        return self.fov.zoom_pos

    @property
    def hfov_rad(self) -> tuple:
        return self.fov.hfov_rad

    @property
    def max_position(self) -> int:
        return int(self.positions[-1])


MAKI_ULTRA_20X = ZoomLens(name="BirdDog MAKI Ultra 20x", fov=DEFAULT_20X_FOV_TABLE)


def fov_for_position(position, lens: ZoomLens = MAKI_ULTRA_20X):
    """Horizontal FOV (rad) at zoom position(s) (clamped to the table)."""
    p = np.clip(np.asarray(position, dtype=float), lens.positions[0], lens.positions[-1])
    logf = np.interp(p, lens.positions, np.log(lens.hfov_rad))
    out = np.exp(logf)
    return float(out) if out.ndim == 0 else out


def vfov_for_position(position, lens: ZoomLens = MAKI_ULTRA_20X):
    """Vertical FOV (rad) at zoom position(s), from the lens aspect ratio."""
    h = np.asarray(fov_for_position(position, lens))
    out = 2 * np.arctan(np.tan(h / 2) / lens.aspect)
    return float(out) if out.ndim == 0 else out


def position_for_fov(hfov_rad, lens: ZoomLens = MAKI_ULTRA_20X):
    """Zoom position (float; round for VISCA) giving horizontal FOV hfov_rad,
    clamped to the lens's range (the inverse of fov_for_position)."""
    logf = np.log(lens.hfov_rad)[::-1]
    pos = np.asarray(lens.positions, dtype=float)[::-1]
    out = np.interp(np.log(np.asarray(hfov_rad, dtype=float)), logf, pos)
    return float(out) if out.ndim == 0 else out


class ZoomCamera:
    """The zoom drive: one move at a time, retargeted by each `command`."""

    def __init__(self, lens: ZoomLens = MAKI_ULTRA_20X, position: int = ZOOM_WIDE, t_s: float = 0.0):
        self.lens = lens
        p = float(np.clip(position, 0, lens.max_position))
        self._from, self._to = p, p
        self._t_cmd = float(t_s)
        self._t_start = float(t_s)
        self._t_end = float(t_s)

    @property
    def rate_per_s(self) -> float:
        """Zoom speed in position units per second."""
        return self.lens.max_position / self.lens.full_travel_s

    @property
    def busy_until(self) -> float:
        """Time (s) at which the current move completes (<= now when idle)."""
        return self._t_end

    @property
    def target(self) -> int:
        return int(round(self._to))

    def zoom_time_s(self, from_pos: float, to_pos: float) -> float:
        """How long a move from_pos -> to_pos takes (0 if already there)."""
        d = abs(float(to_pos) - float(from_pos))
        return 0.0 if d < 0.5 else self.lens.start_delay_s + d / self.rate_per_s

    def _pos(self, t_s: float) -> float:
        if t_s <= self._t_start:
            return self._from
        if t_s >= self._t_end:
            return self._to
        sgn = 1.0 if self._to >= self._from else -1.0
        return self._from + sgn * self.rate_per_s * (t_s - self._t_start)

    def position_at(self, t_s: float) -> int:
        """Zoom position at t_s (integer, as the inquiry reports it)."""
        return int(round(self._pos(t_s)))

    def fov_at(self, t_s: float) -> float:
        """Horizontal FOV (rad) at t_s."""
        return fov_for_position(self._pos(t_s), self.lens)

    def moving(self, t_s: float) -> bool:
        return t_s < self._t_end

    def command(self, t_s: float, target_pos: int) -> float:
        """CAM_Zoom Direct at t_s: move to target_pos (clamped to 0..max_position)
        from the current position. Returns busy_until (the completion time)."""
        if t_s < self._t_cmd:
            raise ValueError(f"t_s={t_s!r}: before the previous command at {self._t_cmd!r}")
        here = self._pos(t_s)
        to = float(min(max(int(target_pos), 0), self.lens.max_position))
        self._t_cmd = float(t_s)
        self._from, self._to = here, to
        dur = self.zoom_time_s(here, to)
        self._t_start = t_s + (self.lens.start_delay_s if dur > 0 else 0.0)
        self._t_end = t_s + dur
        return self._t_end

    def reset(self, t_s: float, position: float) -> None:
        """At rest at `position` from t_s on (e.g. re-synchronised to a report)."""
        p = float(min(max(position, 0), self.lens.max_position))
        self._from = self._to = p
        self._t_cmd = self._t_start = self._t_end = float(t_s)

    def cancel(self, t_s: float) -> int:
        """Stop where the zoom is at t_s; returns that position."""
        here = self._pos(t_s)
        self._from = self._to = here
        self._t_cmd = self._t_start = self._t_end = float(t_s)
        return int(round(here))
