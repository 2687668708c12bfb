"""Mount model and shaft travel limits: defined once, read by pointing and the gimbal gate.

Conventions (docs/conventions.md, docs/estimation-and-pointing.md):
  * world directions are unit vectors in ENU at the site (x east, y north, z up);
  * azimuth is clockwise from true north (0 = north, +pi/2 = east),
    elevation is up from the local horizontal; radians;
  * the *base* frame is the gimbal base: nominally ENU, tilted by two small
    rotations about the horizontal axes;
  * shaft angles are what the gimbal controller's encoders read and what
    the `E`/`A` command lines carry.

The chain, world -> shafts::

    u_enu --R_eb--> u_base --(az_b, el_b)--> shafts
    az_b = atan2(bx, by)                        (clockwise from the base's north)
    el_b = atan2(bz, hypot(bx, by))             (from the base's horizontal)
    el_shaft = el_sign * el_scale * (el_b - el_offset_rad)
    az_shaft = az_sign * az_scale * wrap(az_b - az_offset_rad)     (principal value)

R_be = Rx(tilt_east_rad) @ Ry(tilt_north_rad) maps base coordinates into ENU
(right-handed rotations about the east (x) and north (y) axes); R_eb is its
transpose. tilt_east_rad > 0 raises the base's north edge (its azimuth axis
leans south); tilt_north_rad > 0 lowers the base's east edge (the azimuth
axis leans east). Offsets: az_offset_rad is the base azimuth at which the
azimuth shaft reads 0; el_offset_rad the base elevation at which the
elevation shaft reads 0. Signs: +1 when the shaft angle grows with azimuth
(clockwise seen from above) / with elevation (up), -1 otherwise. Scales:
encoder counts per true radian, as a ratio (1 = exact).

`direction_to_shafts` and `shafts_to_direction` are exact inverses for base
elevations within [-pi/2, pi/2] (azimuth modulo one shaft turn,
2 pi az_scale). Straight up the base azimuth is undefined; the principal
value returned is then atan2(0, 0) = 0 and the pointing law decides
(docs: zenith behaviour).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.params import ParamRange, validate_params

TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """Angle wrapped into (-pi, pi]."""
    w = math.fmod(a + math.pi, TWO_PI)
    if w <= 0.0:
        w += TWO_PI
    return w - math.pi


TRAVEL_PARAM_RANGES: dict[str, ParamRange] = {
    "el_min_rad": ParamRange(-math.pi, math.pi, "rad", "elevation shaft lower travel limit"),
    "el_max_rad": ParamRange(-math.pi, math.pi, "rad", "elevation shaft upper travel limit"),
    "az_min_rad": ParamRange(-4.0 * math.pi, 4.0 * math.pi, "rad", "azimuth shaft lower travel limit (unwrapped)"),
    "az_max_rad": ParamRange(-4.0 * math.pi, 4.0 * math.pi, "rad", "azimuth shaft upper travel limit (unwrapped)"),
}


@dataclass(frozen=True)
class TravelLimits:
    """Shaft travel limits, shaft radians (after the mount model).

    The one definition of travel: the pointing law plans within it (clamps
    elevation, unwinds azimuth) and the gimbal safety gate refuses anything
    outside it. Azimuth limits are on the unwrapped shaft angle and may span
    more than one turn (default +-720 deg: two turns each way, so a circling
    target is followed for four laps before the azimuth must unwind; set
    them to the cable or slip-ring limits of the real mount)."""

    el_min_rad: float = -0.35
    el_max_rad: float = 1.6
    az_min_rad: float = -4.0 * math.pi
    az_max_rad: float = 4.0 * math.pi

    PARAM_RANGES = TRAVEL_PARAM_RANGES

    def __post_init__(self) -> None:
        validate_params(self, TRAVEL_PARAM_RANGES)
        if not self.el_min_rad < self.el_max_rad:
            raise ValueError(f"el_min_rad={self.el_min_rad!r}: must be below el_max_rad={self.el_max_rad!r}")
        if not self.az_min_rad < self.az_max_rad:
            raise ValueError(f"az_min_rad={self.az_min_rad!r}: must be below az_max_rad={self.az_max_rad!r}")

    def contains(self, el_shaft_rad: float, az_shaft_rad: float) -> bool:
        """True if both angles are finite and within travel (NaN -> False)."""
        return (self.el_min_rad <= el_shaft_rad <= self.el_max_rad
                and self.az_min_rad <= az_shaft_rad <= self.az_max_rad)

    def violation(self, el_shaft_rad: float, az_shaft_rad: float) -> str:
        """'' if within travel, else a reason such as 'az 7.1 rad outside travel -4.71..4.71'."""
        if not (math.isfinite(el_shaft_rad) and math.isfinite(az_shaft_rad)):
            return f"non-finite setpoint el={el_shaft_rad!r} az={az_shaft_rad!r}"
        if not self.el_min_rad <= el_shaft_rad <= self.el_max_rad:
            return (f"el {el_shaft_rad:.3g} rad outside travel "
                    f"{self.el_min_rad:.2f}..{self.el_max_rad:.2f}")
        if not self.az_min_rad <= az_shaft_rad <= self.az_max_rad:
            return (f"az {az_shaft_rad:.3g} rad outside travel "
                    f"{self.az_min_rad:.2f}..{self.az_max_rad:.2f}")
        return ""

    def clamp_el(self, el_shaft_rad: float) -> float:
        return min(max(el_shaft_rad, self.el_min_rad), self.el_max_rad)

    def clamp_az(self, az_shaft_rad: float) -> float:
        return min(max(az_shaft_rad, self.az_min_rad), self.az_max_rad)


MOUNT_PARAM_RANGES: dict[str, ParamRange] = {
    "az_offset_rad": ParamRange(-math.pi, math.pi, "rad", "base azimuth at which the azimuth shaft reads 0"),
    "el_offset_rad": ParamRange(-math.pi / 2, math.pi / 2, "rad", "base elevation at which the elevation shaft reads 0"),
    "tilt_east_rad": ParamRange(-0.2, 0.2, "rad", "base rotation about the east axis (north edge up > 0)"),
    "tilt_north_rad": ParamRange(-0.2, 0.2, "rad", "base rotation about the north axis (east edge down > 0)"),
    "az_sign": ParamRange(-1, 1, "", "+1: azimuth shaft grows clockwise seen from above", "choice", (-1, 1)),
    "el_sign": ParamRange(-1, 1, "", "+1: elevation shaft grows upwards", "choice", (-1, 1)),
    "az_scale": ParamRange(0.5, 2.0, "", "azimuth encoder scale (shaft reading per true radian)"),
    "el_scale": ParamRange(0.5, 2.0, "", "elevation encoder scale (shaft reading per true radian)"),
}


@dataclass(frozen=True)
class MountParams:
    """Mount calibration (see the module docstring for each term's definition)."""

    az_offset_rad: float = 0.0
    el_offset_rad: float = 0.0
    tilt_east_rad: float = 0.0
    tilt_north_rad: float = 0.0
    az_sign: int = 1
    el_sign: int = 1
    az_scale: float = 1.0
    el_scale: float = 1.0

    PARAM_RANGES = MOUNT_PARAM_RANGES

    def __post_init__(self) -> None:
        validate_params(self, MOUNT_PARAM_RANGES)


class MountModel:
    """World direction (unit ENU) <-> shaft angles, for one `MountParams`."""

    __slots__ = ("params", "_r", "_ks_el", "_ks_az", "az_period_rad")

    def __init__(self, params: MountParams | None = None):
        self.params = p = params or MountParams()
        ce, se = math.cos(p.tilt_east_rad), math.sin(p.tilt_east_rad)
        cn, sn = math.cos(p.tilt_north_rad), math.sin(p.tilt_north_rad)
        # R_be = Rx(te) @ Ry(tn), row-major
        self._r = (cn, 0.0, sn,
                   se * sn, ce, -se * cn,
                   -ce * sn, se, ce * cn)
        self._ks_el = p.el_sign * p.el_scale
        self._ks_az = p.az_sign * p.az_scale
        self.az_period_rad = TWO_PI * p.az_scale

    # -- frames ------------------------------------------------------------
    def enu_to_base(self, v) -> tuple:
        """A vector in ENU -> the same vector in base coordinates (R_eb v)."""
        r = self._r
        x, y, z = v[0], v[1], v[2]
        return (r[0] * x + r[3] * y + r[6] * z,
                r[1] * x + r[4] * y + r[7] * z,
                r[2] * x + r[5] * y + r[8] * z)

    def base_to_enu(self, b) -> tuple:
        """A vector in base coordinates -> ENU (R_be b)."""
        r = self._r
        x, y, z = b[0], b[1], b[2]
        return (r[0] * x + r[1] * y + r[2] * z,
                r[3] * x + r[4] * y + r[5] * z,
                r[6] * x + r[7] * y + r[8] * z)

    # -- angles --------------------------------------------------------------
    def base_to_shafts(self, el_b_rad: float, az_b_rad: float) -> tuple:
        """Base elevation/azimuth -> (el_shaft_rad, az_shaft_rad principal value)."""
        p = self.params
        return (self._ks_el * (el_b_rad - p.el_offset_rad),
                self._ks_az * wrap_pi(az_b_rad - p.az_offset_rad))

    def shafts_to_base(self, el_shaft_rad: float, az_shaft_rad: float) -> tuple:
        """Shaft angles -> (el_b_rad, az_b_rad) in the base frame."""
        p = self.params
        return (p.el_offset_rad + el_shaft_rad / self._ks_el,
                p.az_offset_rad + az_shaft_rad / self._ks_az)

    def direction_to_shafts(self, unit_enu) -> tuple:
        """Direction (ENU, any length > 0) -> (el_shaft_rad, az_shaft_rad).

        The azimuth is the principal value, |az| <= pi * az_scale; the
        pointing law unwraps it."""
        bx, by, bz = self.enu_to_base(unit_enu)
        return self.base_to_shafts(math.atan2(bz, math.hypot(bx, by)), math.atan2(bx, by))

    def shafts_to_direction(self, el_shaft_rad: float, az_shaft_rad: float) -> tuple:
        """Shaft angles -> unit direction in ENU."""
        el_b, az_b = self.shafts_to_base(el_shaft_rad, az_shaft_rad)
        ce = math.cos(el_b)
        return self.base_to_enu((ce * math.sin(az_b), ce * math.cos(az_b), math.sin(el_b)))

    def base_el_az_and_rates(self, d_enu, d_rate_enu) -> tuple:
        """For a line of sight d (ENU, m) moving at d_rate (m/s): base
        (el_b, az_b, el_b_rate, az_b_rate), rad and rad/s. The azimuth rate
        is infinite at the base zenith; it is returned as 0 there."""
        bx, by, bz = self.enu_to_base(d_enu)
        rx, ry, rz = self.enu_to_base(d_rate_enu)
        h2 = bx * bx + by * by
        h = math.sqrt(h2)
        r2 = h2 + bz * bz
        el = math.atan2(bz, h)
        az = math.atan2(bx, by)
        if h2 > 0.0:
            az_rate = (by * rx - bx * ry) / h2
            h_rate = (bx * rx + by * ry) / h
            el_rate = (h * rz - bz * h_rate) / r2
        else:
            az_rate = 0.0
            el_rate = 0.0
        return el, az, el_rate, az_rate

    def base_rates_to_shaft_rates(self, el_b_rate: float, az_b_rate: float) -> tuple:
        return self._ks_el * el_b_rate, self._ks_az * az_b_rate

    def coefficients(self) -> tuple:
        """The chain's constants, for a hot loop that inlines it (the pointing
        law): (R_be row-major 9-tuple, el_sign * el_scale, az_sign * az_scale,
        el_offset_rad, az_offset_rad, az_period_rad). The same numbers the
        methods above use, so inlined arithmetic gives the same results."""
        p = self.params
        return (self._r, self._ks_el, self._ks_az, p.el_offset_rad, p.az_offset_rad,
                self.az_period_rad)
