"""Zoom scheduler core (pure, no I/O): slant range -> VISCA zoom position.

Pieces, in the order the zoom service uses them:

- `ZoomFovTable`: the camera's zoom position -> horizontal field of view,
  piecewise linear in log(FOV) between calibration points (zoom is far from
  linear in magnification). `DEFAULT_20X_FOV_TABLE` is a 20x camera, 60 deg
  wide to 3.3 deg tele. This module is the one source of the table type and
  the default table: the camera simulator (common/models/camera_zoom.py)
  imports it from here.
- `ZoomAnchorTable`: the per-camera smooth-step anchor table (slant range
  -> zoom position), validated at load; between anchors i and i+1, with
  t = (r - r_i) / (r_i+1 - r_i), zoom = z_i + (z_i+1 - z_i) (3t^2 - 2t^3);
  clamped to the end anchors outside the table.
- `apparent_size_anchor_table()`: builds the anchor table from a FOV table
  so the target keeps a configured apparent size: its span is
  `frame_fraction` of the horizontal FOV, i.e.
  hfov(r) = 2 atan(span_m / frame_fraction / 2 / r).
- `ZoomScheduler`: its own critically damped filter on the zoom position,
  sends at most `max_rate_hz` and only when the change is at least
  `threshold_pos`; a manual override pins a fixed position.
- `LockedZoom`: while the camera has the target locked, a floor on the zoom
  position: the tightest FOV that keeps the aircraft in frame given the
  pointing error the detections measure (their offsets from the
  boresight), up to the tele end; gone when the lock is (the scheduler's
  filter then backs off smoothly to the range table).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from common.filters import WN_MAX_RAD_S, WN_MIN_RAD_S, CriticallyDampedFilter
from common.params import declared, param, replace_param

ZOOM_POS_MIN = 0x0000
ZOOM_POS_OPTICAL_MAX = 0x4000
ZOOM_POS_DIGITAL_MAX = 0x7AC0


def smoothstep(t: float) -> float:
    """3t^2 - 2t^3 on t clamped to 0..1."""
    t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
    return t * t * (3.0 - 2.0 * t)


def required_hfov_rad(slant_range_m: float, target_span_m: float, frame_fraction: float) -> float:
    """Horizontal FOV in which a target of `target_span_m` at `slant_range_m`
    spans `frame_fraction` of the frame width."""
    return 2.0 * math.atan(target_span_m / frame_fraction / 2.0 / slant_range_m)


def apparent_fraction(slant_range_m: float, target_span_m: float, hfov_rad: float) -> float:
    """Fraction of the frame width the target spans in a given FOV."""
    return target_span_m / (2.0 * slant_range_m * math.tan(hfov_rad / 2.0))


UNCERTAINTY_K_SIGMA = 2.0   # the frame's half height covers this many sigma of a growing uncertainty
# Setpoint modes in which no fix has come for a while: the track coasts, or a lost
# track's prediction is followed (common/pointing/law.py).
COAST_MODES = ("coasting", "predicting")
# While coasting / predicting, the pointing error the track covariance does not hold,
# 1-sigma (m), added in quadrature to the setpoint's sigma: the GPS bias (unobservable
# GPS-only, so the covariance lacks it; 2.1 m horizontal, 4.1 m vertical 1-sigma on the
# suite's receiver, CEP 2.5 m) and the boresight's own lag. Radio outages (issue 27):
# docs/zoom.md "Uncertainty ceiling".
COAST_UNMODELLED_M = 4.0


def uncertainty_ceiling_pos(fov_table: "ZoomFovTable", sigma_rad: float, slant_range_m: float,
                            target_span_m: float = 2.0, k_sigma: float = UNCERTAINTY_K_SIGMA,
                            aspect: float = 16.0 / 9.0, mode: str = "",
                            coast_unmodelled_m: float = COAST_UNMODELLED_M) -> float | None:
    """The most zoomed-in position whose frame still covers a pointing uncertainty:
    half the vertical FOV >= k_sigma x sigma + half the target's angular span, with
    sigma = sigma_rad, or, while the setpoint's `mode` is one of COAST_MODES,
    hypot(sigma_rad, coast_unmodelled_m / slant_range_m).

    sigma_rad: the track's position 1-sigma seen from the pivot (a setpoint's
    `sigma_rad`; it grows while a track coasts or a lost one's prediction is
    followed). None when sigma_rad or the range is not finite (no ceiling).
    mode: the setpoint's mode; outside COAST_MODES (tracking) the ceiling is
    sigma_rad's alone, as before."""
    if not (sigma_rad >= 0.0 and slant_range_m > 0.0) or math.isinf(sigma_rad):
        return None
    if mode in COAST_MODES and coast_unmodelled_m > 0.0:
        sigma_rad = math.hypot(sigma_rad, coast_unmodelled_m / slant_range_m)
    half_v = k_sigma * sigma_rad + math.atan(target_span_m / 2.0 / slant_range_m)
    if half_v >= math.pi / 2 * 0.99:
        return float(fov_table.zoom_pos[0])
    hfov = 2.0 * math.atan(math.tan(half_v) * aspect)
    return fov_table.position_for_fov(hfov)


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _zoom_value(x: Any, where: str) -> float:
    """A zoom position from configuration: a number or a '0x....' string."""
    if isinstance(x, str):
        try:
            return float(int(x, 0))
        except ValueError:
            raise ValueError(f"{where}={x!r}: not a number (use 12345 or '0x3000')") from None
    if not _finite(x):
        raise ValueError(f"{where}={x!r}: must be a finite number")
    return float(x)


# ------------------------------------------------------------ zoom -> FOV
@dataclass(frozen=True)
class ZoomFovTable:
    """Camera zoom position -> horizontal FOV (rad), log-linear between points.

    zoom_pos strictly increasing, hfov_rad strictly decreasing, 0 < hfov < pi.
    Outside the table both lookups clamp to the end points."""

    zoom_pos: tuple[float, ...]
    hfov_rad: tuple[float, ...]
    name: str = ""
    _log_fov: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _neg_log_fov: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        zp, fv = tuple(self.zoom_pos), tuple(self.hfov_rad)
        where = f"zoom FOV table {self.name!r}" if self.name else "zoom FOV table"
        if len(zp) < 2 or len(zp) != len(fv):
            raise ValueError(f"{where}: need >= 2 points and as many FOVs as positions "
                             f"(got {len(zp)} positions, {len(fv)} FOVs)")
        for i, (z, f) in enumerate(zip(zp, fv)):
            if not _finite(z) or not 0 <= z <= 0xFFFF:
                raise ValueError(f"{where}: zoom_pos[{i}]={z!r}: allowed 0..0xFFFF")
            if not _finite(f) or not 0.0 < f < math.pi:
                raise ValueError(f"{where}: hfov_rad[{i}]={f!r}: allowed 0 < hfov < pi")
            if i and z <= zp[i - 1]:
                raise ValueError(f"{where}: zoom_pos[{i}]={z!r} must be greater than "
                                 f"zoom_pos[{i - 1}]={zp[i - 1]!r}")
            if i and f >= fv[i - 1]:
                raise ValueError(f"{where}: hfov_rad[{i}]={f!r} must be less than "
                                 f"hfov_rad[{i - 1}]={fv[i - 1]!r} (FOV narrows with zoom)")
        object.__setattr__(self, "zoom_pos", tuple(float(z) for z in zp))
        object.__setattr__(self, "hfov_rad", tuple(float(f) for f in fv))
        object.__setattr__(self, "_log_fov", tuple(math.log(f) for f in fv))
        object.__setattr__(self, "_neg_log_fov", tuple(-math.log(f) for f in fv))

    @classmethod
    def from_deg(cls, points: Iterable[tuple[float, float]], name: str = "") -> "ZoomFovTable":
        """From (zoom_pos, hfov_deg) pairs, as a datasheet or calibration gives them."""
        pts = [tuple(p) for p in points]
        return cls(tuple(p[0] for p in pts), tuple(math.radians(p[1]) for p in pts), name)

    @property
    def min_zoom_pos(self) -> float:
        return self.zoom_pos[0]

    @property
    def max_zoom_pos(self) -> float:
        return self.zoom_pos[-1]

    @property
    def wide_hfov_rad(self) -> float:
        return self.hfov_rad[0]

    @property
    def tele_hfov_rad(self) -> float:
        return self.hfov_rad[-1]

    def fov_for_position(self, zoom_pos: float) -> float:
        """Horizontal FOV (rad) at a zoom position (clamped to the table)."""
        zp = self.zoom_pos
        if not zoom_pos > zp[0]:        # also NaN -> wide end
            return self.hfov_rad[0] if not math.isnan(zoom_pos) else math.nan
        if zoom_pos >= zp[-1]:
            return self.hfov_rad[-1]
        i = bisect.bisect_right(zp, zoom_pos) - 1
        t = (zoom_pos - zp[i]) / (zp[i + 1] - zp[i])
        lf = self._log_fov
        return math.exp(lf[i] + (lf[i + 1] - lf[i]) * t)

    def position_for_fov(self, hfov_rad: float) -> float:
        """Zoom position (float) giving a horizontal FOV (clamped to the table)."""
        if math.isnan(hfov_rad):
            return math.nan
        if hfov_rad >= self.hfov_rad[0]:
            return self.zoom_pos[0]
        if hfov_rad <= self.hfov_rad[-1]:
            return self.zoom_pos[-1]
        lf = self._log_fov
        x = math.log(hfov_rad)
        # log FOV strictly decreasing: find i with lf[i] >= x > lf[i+1]
        i = bisect.bisect_left(self._neg_log_fov, -x) - 1
        i = min(max(i, 0), len(lf) - 2)
        t = (x - lf[i]) / (lf[i + 1] - lf[i])
        return self.zoom_pos[i] + (self.zoom_pos[i + 1] - self.zoom_pos[i]) * t

    def magnification(self, zoom_pos: float) -> float:
        """Optical magnification relative to the wide end."""
        return math.tan(self.hfov_rad[0] / 2.0) / math.tan(self.fov_for_position(zoom_pos) / 2.0)


# A 20x camera (the BirdDog MAKI Ultra class): 60 deg wide, 3.3 deg tele at
# 0x4000, magnification 1, 1.25, 1.55, 1.95, 2.55, 3.5, 5.2, 9, 13, 20x at
# the points below (shaped like the published 25x lens curve: 2x near
# 0x1781, 10x near 0x362C). Replace with the camera's own calibration.
DEFAULT_20X_FOV_TABLE = ZoomFovTable.from_deg(
    [
        (0x0000, 60.00),
        (0x0800, 49.58),
        (0x1000, 40.86),
        (0x1800, 32.99),
        (0x2000, 25.51),
        (0x2800, 18.73),
        (0x3000, 12.67),
        (0x3800, 7.34),
        (0x3C00, 5.09),
        (0x4000, 3.31),
    ],
    name="default-20x",
)


# ------------------------------------------------------- range -> zoom
@dataclass(frozen=True)
class ZoomAnchorTable:
    """Smooth-step anchor table: slant range (m) -> zoom position.

    Validated at construction: at least 2 anchors, ranges finite, >= 0 and
    strictly increasing, zoom positions non-decreasing within
    0..max_zoom_pos. Errors name `where` (the config key), the index and
    the value."""

    range_m: tuple[float, ...]
    zoom_pos: tuple[float, ...]
    max_zoom_pos: int = ZOOM_POS_OPTICAL_MAX
    where: str = "anchors"

    def __post_init__(self) -> None:
        rs, zs, w = tuple(self.range_m), tuple(self.zoom_pos), self.where
        if not isinstance(self.max_zoom_pos, int) or not 1 <= self.max_zoom_pos <= 0xFFFF:
            raise ValueError(f"{w}: max_zoom_pos={self.max_zoom_pos!r}: allowed 1..0xFFFF")
        if len(rs) != len(zs):
            raise ValueError(f"{w}: {len(rs)} ranges but {len(zs)} zoom positions")
        if len(rs) < 2:
            raise ValueError(f"{w}: need at least 2 anchors, got {len(rs)}")
        for i, (r, z) in enumerate(zip(rs, zs)):
            if not _finite(r) or r < 0:
                raise ValueError(f"{w}[{i}].range_m={r!r}: must be a finite range >= 0 m")
            if not _finite(z) or not ZOOM_POS_MIN <= z <= self.max_zoom_pos:
                raise ValueError(f"{w}[{i}].zoom_pos={z!r}: allowed "
                                 f"0x0000..0x{self.max_zoom_pos:04X} ({self.max_zoom_pos})")
            if i and r <= rs[i - 1]:
                raise ValueError(f"{w}[{i}].range_m={r!r}: must be greater than "
                                 f"{w}[{i - 1}].range_m={rs[i - 1]!r} (ranges strictly increasing)")
            if i and z < zs[i - 1]:
                raise ValueError(f"{w}[{i}].zoom_pos={z!r}: must be >= {w}[{i - 1}].zoom_pos="
                                 f"{zs[i - 1]!r} (zoom non-decreasing with range)")
        object.__setattr__(self, "range_m", tuple(float(r) for r in rs))
        object.__setattr__(self, "zoom_pos", tuple(float(z) for z in zs))

    @classmethod
    def from_pairs(cls, pairs: Iterable[Any], *, max_zoom_pos: int = ZOOM_POS_OPTICAL_MAX,
                   where: str = "anchors") -> "ZoomAnchorTable":
        """From configuration: a list of [range_m, zoom_pos] pairs or of
        {range_m = .., zoom_pos = ..} tables; zoom_pos may be '0x3000'."""
        rs: list[float] = []
        zs: list[float] = []
        for i, p in enumerate(pairs):
            if isinstance(p, Mapping):
                missing = {"range_m", "zoom_pos"} - set(p)
                extra = set(p) - {"range_m", "zoom_pos"}
                if missing or extra:
                    raise ValueError(f"{where}[{i}]={dict(p)!r}: expected keys range_m and zoom_pos")
                r, z = p["range_m"], p["zoom_pos"]
            elif isinstance(p, (list, tuple)) and len(p) == 2:
                r, z = p
            else:
                raise ValueError(f"{where}[{i}]={p!r}: expected [range_m, zoom_pos]")
            if not _finite(r):
                raise ValueError(f"{where}[{i}].range_m={r!r}: must be a finite number")
            rs.append(float(r))
            zs.append(_zoom_value(z, f"{where}[{i}].zoom_pos"))
        return cls(tuple(rs), tuple(zs), max_zoom_pos, where)

    def as_pairs(self) -> tuple[tuple[float, float], ...]:
        return tuple(zip(self.range_m, self.zoom_pos))

    def zoom_for_range(self, slant_range_m: float) -> float:
        """Smooth-step interpolated zoom position; NaN for a non-finite range."""
        if not math.isfinite(slant_range_m):
            return math.nan
        rs, zs = self.range_m, self.zoom_pos
        if slant_range_m <= rs[0]:
            return zs[0]
        if slant_range_m >= rs[-1]:
            return zs[-1]
        i = bisect.bisect_right(rs, slant_range_m) - 1
        t = (slant_range_m - rs[i]) / (rs[i + 1] - rs[i])
        return zs[i] + (zs[i + 1] - zs[i]) * smoothstep(t)


def apparent_size_anchor_table(fov_table: ZoomFovTable = DEFAULT_20X_FOV_TABLE, *,
                               target_span_m: float = 2.0, frame_fraction: float = 0.1,
                               range_min_m: float | None = None, range_max_m: float | None = None,
                               n_anchors: int = 16, max_zoom_pos: int | None = None,
                               where: str = "anchors") -> ZoomAnchorTable:
    """Anchor table keeping a target of `target_span_m` at `frame_fraction`
    of the horizontal FOV. Anchors are spaced geometrically between
    range_min_m and range_max_m, by default the ranges at which the wide
    and the tele end are reached (outside them the zoom saturates anyway)."""
    if not _finite(target_span_m) or target_span_m <= 0:
        raise ValueError(f"target_span_m={target_span_m!r}: must be > 0")
    if not _finite(frame_fraction) or not 0 < frame_fraction <= 1:
        raise ValueError(f"frame_fraction={frame_fraction!r}: allowed 0 < f <= 1")
    if not isinstance(n_anchors, int) or n_anchors < 2:
        raise ValueError(f"n_anchors={n_anchors!r}: need >= 2")
    half_w = target_span_m / frame_fraction / 2.0
    r_wide = half_w / math.tan(fov_table.wide_hfov_rad / 2.0)
    r_tele = half_w / math.tan(fov_table.tele_hfov_rad / 2.0)
    lo = r_wide if range_min_m is None else float(range_min_m)
    hi = r_tele if range_max_m is None else float(range_max_m)
    if not (_finite(lo) and _finite(hi) and 0 < lo < hi):
        raise ValueError(f"range_min_m={lo!r}, range_max_m={hi!r}: need 0 < min < max")
    cap = int(fov_table.max_zoom_pos) if max_zoom_pos is None else int(max_zoom_pos)
    ranges, zooms = [], []
    for k in range(n_anchors):
        r = lo * (hi / lo) ** (k / (n_anchors - 1))
        z = fov_table.position_for_fov(required_hfov_rad(r, target_span_m, frame_fraction))
        z = min(max(z, 0.0), float(cap))
        if zooms:
            z = max(z, zooms[-1])       # guard rounding: keep the table monotonic
        ranges.append(r)
        zooms.append(z)
    return ZoomAnchorTable(tuple(ranges), tuple(zooms), max(cap, 1), where)


DEFAULT_ANCHORS: tuple[tuple[float, float], ...] = tuple(
    (round(r, 2), round(z, 1)) for r, z in apparent_size_anchor_table().as_pairs())


# --------------------------------------------------------------- scheduler
# Live-tunable parameters: declared beside their fields (common/params.py); the
# live-tuning layer checks a `set` against them and applies it with
# replace_param / ZoomScheduler.set_param.


@declared
@dataclass(frozen=True)
class ZoomSchedulerParams:
    """Zoom scheduler configuration (maps onto the [zoom] TOML table);
    the live ones declared with their ranges and units.

    anchors: (range_m, zoom_pos) pairs of the smooth-step table (TOML: a list
        of [range_m, zoom_pos] or of {range_m, zoom_pos}; zoom_pos may be a
        "0x3000" string); stored as a tuple of float pairs.
    max_zoom_pos: the camera's top zoom position (0x4000 optical tele).
    wn_rad_s: natural frequency of the zoom's own critically damped filter.
    max_rate_hz: at most this many zoom commands per second.
    threshold_pos: send only when the target moved at least this many zoom
        units since the last send (automatic mode).
    manual_zoom_pos: -1 = automatic; 0..max_zoom_pos = fixed zoom (sent as
        soon as the rate limit allows, threshold not applied).
    """

    anchors: tuple[Any, ...] = DEFAULT_ANCHORS
    max_zoom_pos: int = param(ZOOM_POS_OPTICAL_MAX, 1, 0xFFFF, "zoom units",
                              "the camera's top zoom position (0x4000 optical tele)")
    wn_rad_s: float = param(2.0, WN_MIN_RAD_S, WN_MAX_RAD_S, "rad/s",
        "zoom CDF natural frequency (0->90 % rise ~3.89/wn s)", live=True)
    max_rate_hz: float = param(2.0, 0.1, 10.0, "Hz",
        "at most this many zoom commands per second", live=True)
    threshold_pos: float = param(128.0, 0.0, 4096.0, "zoom units",
        "send only when the target moved at least this much (automatic mode)", live=True)
    widen_interval_s: float = param(0.1, 0.02, 10.0, "s",
        "a zoom-out to a ceiling (the frame must widen now) may follow the last command after this "
        "long, not only after 1 / max_rate_hz (widen fast, tighten slowly)", live=True)
    manual_zoom_pos: int = param(-1, -1, ZOOM_POS_DIGITAL_MAX, "zoom units",
        "-1: automatic (by range); else a fixed zoom position", "int", live=True)

    def __post_init__(self) -> None:
        if self.manual_zoom_pos != -1 and not 0 <= self.manual_zoom_pos <= self.max_zoom_pos:
            raise ValueError(f"manual_zoom_pos={self.manual_zoom_pos!r}: allowed -1 (automatic) "
                             f"or 0..{self.max_zoom_pos}")
        # validate the anchors (errors name anchors[i] and the value) and keep
        # them in one canonical form: a tuple of (range_m, zoom_pos) floats
        object.__setattr__(self, "anchors", self.anchor_table().as_pairs())

    def anchor_table(self) -> ZoomAnchorTable:
        return ZoomAnchorTable.from_pairs(self.anchors, max_zoom_pos=self.max_zoom_pos, where="anchors")


@dataclass(frozen=True, slots=True)
class ZoomDecision:
    target_pos: int       # the zoom position to command (what is sent when send is True)
    send: bool
    desired_pos: float    # table (or manual) value before smoothing; NaN if none yet
    mode: str             # "auto" | "manual" | "hold" (no finite range: keeps the last target)


class ZoomScheduler:
    """Slant range -> rate-limited, thresholded, smoothed zoom commands.

    `update(t_s, slant_range_m)` is called at the setpoint rate (e.g. 200 Hz)
    with monotonic time; it returns whether to send a zoom target now. The
    decision assumes a sent target is delivered (the VISCA client retries
    and reports otherwise)."""

    def __init__(self, params: ZoomSchedulerParams | None = None) -> None:
        self._params = params or ZoomSchedulerParams()
        self._table = self._params.anchor_table()
        self._filter = CriticallyDampedFilter(self._params.wn_rad_s)
        self._filter_ready = False
        self._t_last_s: float | None = None
        self._t_sent_s: float | None = None
        self._last_sent: int | None = None
        self._desired: float | None = None
        self.sends = 0

    @property
    def params(self) -> ZoomSchedulerParams:
        return self._params

    @property
    def table(self) -> ZoomAnchorTable:
        return self._table

    @property
    def last_sent_pos(self) -> int:
        return -1 if self._last_sent is None else self._last_sent

    def set_params(self, params: ZoomSchedulerParams) -> None:
        self._params = params
        self._table = params.anchor_table()
        self._filter.set_wn(params.wn_rad_s)

    def set_param(self, name: str, value: Any) -> None:
        """Live tuning of one live ZoomSchedulerParams field (ValueError naming
        the key, the value and the range if refused)."""
        self.set_params(replace_param(self._params, name, value))

    def set_manual(self, zoom_pos: int | None) -> None:
        """Fix the zoom at `zoom_pos`, or None to return to automatic."""
        self.set_param("manual_zoom_pos", -1 if zoom_pos is None else int(zoom_pos))

    def reset(self, zoom_pos: float, t_s: float | None = None) -> None:
        """Start from the camera's reported position (treated as already sent)."""
        p = float(min(max(zoom_pos, 0), self._params.max_zoom_pos))
        self._filter.reset(p, 0.0)
        self._filter_ready = True
        self._last_sent = int(round(p))
        if t_s is not None:
            self._t_last_s = t_s

    def update(self, t_s: float, slant_range_m: float, floor_pos: float | None = None,
               ceiling_pos: float | None = None) -> ZoomDecision:
        """floor_pos: in automatic mode, zoom in at least this far (the locked
        camera's `LockedZoom.floor_pos`); None: the table alone. ceiling_pos:
        zoom in at most this far (`uncertainty_ceiling_pos`: the frame covers
        a growing track uncertainty); it wins over floor_pos and is applied at
        once (the smoothing filter is cut to it), not smoothed."""
        p = self._params
        dt_s = 0.0 if self._t_last_s is None else t_s - self._t_last_s
        if dt_s < 0.0:      # time went backwards: no filter step, keep the rate limit sane
            dt_s = 0.0
            if self._t_sent_s is not None and t_s < self._t_sent_s:
                self._t_sent_s = t_s
        self._t_last_s = t_s
        widen = False

        if p.manual_zoom_pos >= 0:
            desired = float(p.manual_zoom_pos)
            self._filter.reset(desired, 0.0)    # released later, it glides from here
            self._filter_ready = True
            target = p.manual_zoom_pos
            significant = target != self._last_sent
            mode = "manual"
        else:
            d = self._table.zoom_for_range(slant_range_m)
            if floor_pos is not None and floor_pos > d:
                d = floor_pos
            if ceiling_pos is not None and ceiling_pos < d:
                d = ceiling_pos
            mode = "auto"
            if math.isfinite(d):
                self._desired = d
            else:
                mode = "hold"
            if self._desired is None:
                return ZoomDecision(self.last_sent_pos, False, math.nan, "hold")
            desired = self._desired
            if not self._filter_ready:
                self._filter.reset(desired, 0.0)
                self._filter_ready = True
            elif dt_s > 0.0:
                self._filter.step(desired, dt_s)
            if ceiling_pos is not None and self._filter.x > ceiling_pos:
                # a hard cap, not a smoothed target: zoom out at once (the lens
                # then moves at its own speed)
                self._filter.reset(ceiling_pos, min(self._filter.v, 0.0))
            x = min(max(self._filter.x, 0.0), float(p.max_zoom_pos))
            target = int(round(x))
            significant = self._last_sent is None or abs(target - self._last_sent) >= p.threshold_pos
            if significant and target == self._last_sent:
                significant = False
            # held at a ceiling below what was last sent: the frame must widen now
            widen = (ceiling_pos is not None and self._last_sent is not None
                     and target < self._last_sent and x >= ceiling_pos - 0.5)

        interval = 1.0 / p.max_rate_hz
        if widen:
            interval = min(interval, p.widen_interval_s)
        rate_ok = self._t_sent_s is None or t_s - self._t_sent_s >= interval
        send = rate_ok and significant
        if send:
            self._t_sent_s = t_s
            self._last_sent = target
            self.sends += 1
        return ZoomDecision(target, send, desired, mode)


# ----------------------------------------------------- zoom while locked

@declared
@dataclass(frozen=True)
class LockedZoomParams:
    """`LockedZoom` configuration (each field live, declared with its range and unit)."""

    enabled: bool = param(True, 0, 1, "",
        "zoom in beyond the range table while the camera is locked", "bool", live=True)
    k_sigma: float = param(1.7, 0.0, 10.0, "",
        "the frame's half height covers k_sigma x the measured RMS pointing error (per axis; 0: off)", live=True)
    err_tau_s: float = param(3.0, 0.1, 60.0, "s",
        "time constant of the measured pointing error's running mean square", live=True)
    err_floor_rad: float = param(0.002, 0.0, 0.1, "rad",
        "floor on the measured RMS pointing error per axis", live=True)
    span_margin: float = param(0.5, 0.0, 2.0, "",
        "plus this fraction of the target's half span (so the whole aircraft stays in)", live=True)
    target_span_m: float = param(2.0, 0.1, 100.0, "m", "the aircraft's span", live=True)
    aspect: float = param(16.0 / 9.0, 0.5, 4.0, "", "frame width / height", live=True)
    lock_timeout_s: float = param(0.5, 0.05, 10.0, "s",
        "no tracked detection for this long: not locked", live=True)
    min_detections: int = param(10, 1, 1000, "",
        "tracked detections before the floor applies", "int", live=True)
    peak_margin: float = param(1.1, 0.0, 10.0, "",
        "the frame's half height also covers peak_margin x the envelope of the offsets seen (0: RMS only)", live=True)
    peak_decay_s: float = param(2.0, 0.1, 60.0, "s",
        "the offsets' envelope rises at once and decays with this time constant", live=True)
    lead_s: float = param(0.3, 0.0, 10.0, "s",
        "the envelope also takes each offset extrapolated this far along its rate (the error's growth while the lens moves)", live=True)
    rate_tau_s: float = param(0.3, 0.01, 10.0, "s",
        "time constant of the offsets' rate estimate", live=True)
    settle_s: float = param(2.0, 0.0, 30.0, "s",
        "a lock's first seconds are the acquisition slew onto the aircraft (offsets of tens of degrees): "
        "this long after a lock begins, the running mean square and the envelope restart from the "
        "last settle_window_s of offsets (0: never)", live=True)
    settle_window_s: float = param(0.5, 0.04, 10.0, "s",
        "the offsets the restart takes (their mean square and their largest)", live=True)
    widen: bool = param(True, 0, 1, "",
        "while locked the measured error also widens the zoom beyond the range table (a ceiling: "
        "at the tele end the gimbal's own hold error alone leaves a tight frame)", "bool", live=True)
    widen_table_hfov_rad: float = param(math.radians(6.0), 0.0, 3.0, "rad",
        "widen only where the range table's FOV is at most this (far away: a narrow frame the hold "
        "error fills; nearer, a wide measured error is a lock's acquisition transient)", live=True)
    follow: bool = param(True, 0, 1, "",
        "where the measured error's FOV is tighter than the range table's it is also a ceiling: a "
        "growing error widens the frame at once, not through the scheduler's smoothing", "bool", live=True)


class LockedZoom:
    """While locked, the zoom floor that keeps the aircraft in frame.

    `on_detection(t_s, found, tracking, offset_x_rad, offset_y_rad)` for every
    detection (in arrival order): a found, tracked detection's offset from the
    boresight is the pointing error at its capture time; its running mean
    square per axis (time constant err_tau_s) is the measured error. Its
    envelope per axis rises at once to each offset (and to the offset
    extrapolated lead_s along its smoothed rate: the error's growth in a turn,
    seen before it happens) and decays with peak_decay_s, so the zoom backs off
    as soon as the error grows, not one running-mean time constant later.
    `floor_pos(t_s, slant_range_m)`: None unless locked (a tracked detection
    within lock_timeout_s, and min_detections since the lock began); else
    the zoom position of the narrowest FOV with

        half width  >= max(k_sigma * rms_x, peak_margin * env_x) + span_margin * span / 2 / range
        half height >= max(k_sigma * rms_y, peak_margin * env_y) + span_margin * span / 2 / range

    (height = width / aspect), at most the table's tele end. On loss the floor
    disappears and the scheduler's own filter glides back to the range table."""

    def __init__(self, params: LockedZoomParams | None = None,
                 fov_table: ZoomFovTable | None = None) -> None:
        self.params = params or LockedZoomParams()
        self.fov_table = fov_table or DEFAULT_20X_FOV_TABLE
        self._ms = [0.0, 0.0]
        self._env = [0.0, 0.0]
        self._rate = [0.0, 0.0]
        self._last = [0.0, 0.0]
        self._t_last = -math.inf
        self._t_lock = math.nan
        self._n = 0
        self._win: deque = deque()      # (t_s, offset_x_rad, offset_y_rad) of the last settle_window_s
        self._settled = False

    def set_params(self, params: LockedZoomParams) -> None:
        self.params = params

    def reset(self) -> None:
        self._ms = [0.0, 0.0]
        self._env = [0.0, 0.0]
        self._rate = [0.0, 0.0]
        self._t_last = -math.inf
        self._n = 0
        self._win.clear()
        self._settled = False

    def on_detection(self, t_s: float, found: bool, tracking: bool, offset_x_rad: float,
                     offset_y_rad: float) -> None:
        if not (found and tracking and math.isfinite(offset_x_rad) and math.isfinite(offset_y_rad)):
            return
        p = self.params
        if t_s - self._t_last > p.lock_timeout_s:
            # a new lock: start from the first offsets (no memory of the last lock)
            self._ms = [offset_x_rad * offset_x_rad, offset_y_rad * offset_y_rad]
            self._env = [abs(offset_x_rad), abs(offset_y_rad)]
            self._rate = [0.0, 0.0]
            self._n = 0
            self._t_lock = t_s
            self._win.clear()
            self._settled = p.settle_s <= 0.0
        else:
            dt = max(0.0, t_s - self._t_last)
            g = min(1.0, dt / p.err_tau_s)
            self._ms[0] += g * (offset_x_rad * offset_x_rad - self._ms[0])
            self._ms[1] += g * (offset_y_rad * offset_y_rad - self._ms[1])
            decay = math.exp(-dt / p.peak_decay_s)
            gr = min(1.0, dt / p.rate_tau_s)
            for i, o in enumerate((offset_x_rad, offset_y_rad)):
                if dt > 0.0:
                    self._rate[i] += gr * ((o - self._last[i]) / dt - self._rate[i])
                self._env[i] = max(self._env[i] * decay, abs(o), abs(o + p.lead_s * self._rate[i]))
        if not self._settled:
            win = self._win
            win.append((t_s, offset_x_rad, offset_y_rad))
            while win and win[0][0] < t_s - p.settle_window_s:
                win.popleft()
            if t_s - self._t_lock >= p.settle_s:
                # the acquisition slew is over: its offsets leave the statistics
                self._settled = True
                for i in (0, 1):
                    os_ = [w[1 + i] for w in win]
                    self._ms[i] = sum(o * o for o in os_) / len(os_)
                    self._env[i] = max(abs(o) for o in os_)
                win.clear()
        self._last = [offset_x_rad, offset_y_rad]
        self._n += 1
        self._t_last = t_s

    def locked(self, t_s: float) -> bool:
        p = self.params
        return p.enabled and self._n >= p.min_detections and t_s - self._t_last <= p.lock_timeout_s

    def rms_err_rad(self) -> tuple:
        f = self.params.err_floor_rad
        return (max(math.sqrt(self._ms[0]), f), max(math.sqrt(self._ms[1]), f))

    def envelope_rad(self) -> tuple:
        """The offsets' envelope per axis (fast attack, slow decay, with the lead)."""
        return (self._env[0], self._env[1])

    def locked_hfov_rad(self, slant_range_m: float) -> float:
        """The narrowest horizontal FOV that keeps the aircraft in frame."""
        p = self.params
        ex, ey = self.rms_err_rad()
        half_span = p.span_margin * p.target_span_m / 2.0 / max(slant_range_m, 1.0)
        half_w = math.tan(max(p.k_sigma * ex, p.peak_margin * self._env[0]) + half_span)
        half_h = math.tan(max(p.k_sigma * ey, p.peak_margin * self._env[1]) + half_span)
        return 2.0 * math.atan(max(half_w, half_h * p.aspect))

    def floor_pos(self, t_s: float, slant_range_m: float) -> float | None:
        """While locked: zoom in at least this far (the measured error's FOV)."""
        if not self.locked(t_s) or not math.isfinite(slant_range_m):
            return None
        hfov = max(self.locked_hfov_rad(slant_range_m), self.fov_table.tele_hfov_rad)
        return self.fov_table.position_for_fov(hfov)

    def ceiling_pos(self, t_s: float, slant_range_m: float, table_pos: float) -> float | None:
        """While locked and `widen`, far away (the range table's `table_pos` at most
        `widen_table_hfov_rad` wide: at or near the tele end), when the measured
        error's position is wider than the table's: zoom in at most that far; None
        otherwise (above the table it is a floor only, through the scheduler's
        smoothing; nearer, the table's frame is several hold errors wide and a wide
        measured error is the lock's acquisition slew, which the floor's decay
        already spans). The scheduler applies a ceiling at once, so a growing error
        widens the frame before the aircraft leaves it."""
        p = self.params
        if not p.widen:
            return None
        pos = self.floor_pos(t_s, slant_range_m)
        if pos is None:
            return None
        if p.follow and pos >= table_pos:
            return pos
        if not (pos < table_pos and self.fov_table.fov_for_position(table_pos) <= p.widen_table_hfov_rad):
            return None
        return pos
