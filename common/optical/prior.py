"""The optical service's prior inputs (pure cores, no I/O): the gimbal's
measured shaft angles at any capture time, and the track predicted to it.

- `ShaftHistory`: a short history of gimbal/feedback (t_sample_ns, shaft
  angles), linearly interpolated at a capture time. Outside the history
  (older than its oldest sample, newer than the newest by more than
  `max_extrapolate_s`) or across a gap longer than `max_gap_s` there is no
  answer (NaN): a detection's boresight is never a guess.
- `TrackPrior`: a track/state sample predicted to a capture time at
  constant velocity, with its direction, range and 1-sigma position
  uncertainty; None when the track is not usable (not tracking or coasting,
  non-finite, too old).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

NAN = math.nan


class ShaftHistory:
    """gimbal/feedback shaft angles over the last `span_s` seconds."""

    def __init__(self, span_s: float = 2.0, max_gap_s: float = 0.1, max_extrapolate_s: float = 0.03):
        self.span_ns = int(span_s * 1e9)
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.max_extra_ns = int(max_extrapolate_s * 1e9)
        self._t: deque = deque()
        self._az: deque = deque()
        self._el: deque = deque()
        self.rejected = 0

    def add(self, t_ns: int, az_shaft_rad: float, el_shaft_rad: float) -> bool:
        """Add a sample; non-finite or out-of-order samples are refused (False)."""
        if not (math.isfinite(az_shaft_rad) and math.isfinite(el_shaft_rad)) or t_ns <= 0 \
                or (self._t and t_ns <= self._t[-1]):
            self.rejected += 1
            return False
        self._t.append(t_ns)
        self._az.append(az_shaft_rad)
        self._el.append(el_shaft_rad)
        while self._t and self._t[0] < t_ns - self.span_ns:
            self._t.popleft()
            self._az.popleft()
            self._el.popleft()
        return True

    def __len__(self) -> int:
        return len(self._t)

    @property
    def newest_ns(self) -> int:
        return self._t[-1] if self._t else 0

    def at(self, t_ns: int) -> tuple:
        """(az_shaft_rad, el_shaft_rad, az_rate_rad_s, el_rate_rad_s) at t_ns,
        interpolated; NaNs when the history does not cover t_ns."""
        t = self._t
        n = len(t)
        if n == 0 or t_ns < t[0] or t_ns > t[-1] + self.max_extra_ns:
            return NAN, NAN, NAN, NAN
        if n == 1:
            return (self._az[0], self._el[0], 0.0, 0.0) if abs(t_ns - t[0]) <= self.max_extra_ns \
                else (NAN, NAN, NAN, NAN)
        i = bisect.bisect_right(t, t_ns)
        i = min(max(i, 1), n - 1)
        t0, t1 = t[i - 1], t[i]
        if t1 - t0 > self.max_gap_ns:
            return NAN, NAN, NAN, NAN
        a = (t_ns - t0) / (t1 - t0)
        dt = (t1 - t0) * 1e-9
        az = self._az[i - 1] + a * (self._az[i] - self._az[i - 1])
        el = self._el[i - 1] + a * (self._el[i] - self._el[i - 1])
        return az, el, (self._az[i] - self._az[i - 1]) / dt, (self._el[i] - self._el[i - 1]) / dt


@dataclass(frozen=True, slots=True)
class TrackPrior:
    """A track sample predicted to a capture time."""

    pos_enu_m: tuple          # predicted position at t_ns
    range_m: float
    direction_enu: tuple      # unit vector from the pivot
    sigma_pos_m: float        # 1-sigma position uncertainty (RMS of the axes)
    track_seq: int
    t_ns: int
    vel_enu_mps: tuple = (NAN, NAN, NAN)   # the track's velocity (NaN: unknown)


USABLE_TRACK = ("tracking", "coasting")


def predict_track(track, t_ns: int, max_age_s: float = 1.0) -> TrackPrior | None:
    """A track/state message (common.messages.TrackState) predicted to t_ns at
    constant velocity; None if it is not usable (status, NaN, age, range)."""
    if track is None or track.status not in USABLE_TRACK:
        return None
    dt = (t_ns - track.t_sample_ns) * 1e-9
    if not abs(dt) <= max_age_s:
        return None
    p, v = track.pos_enu_m, track.vel_enu_mps
    x, y, z = p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt
    r = math.sqrt(x * x + y * y + z * z)
    if not (math.isfinite(r) and r > 1.0):
        return None
    cov = track.cov_m
    sig = NAN
    if len(cov) == 36:
        tr = cov[0] + cov[7] + cov[14]
        if math.isfinite(tr) and tr >= 0:
            sig = math.sqrt(tr / 3.0)
    if not math.isfinite(sig):
        sig = 5.0
    vel = tuple(float(c) for c in v) if all(math.isfinite(c) for c in v) else (NAN, NAN, NAN)
    return TrackPrior((x, y, z), r, (x / r, y / r, z / r), sig, track.seq, t_ns, vel)
