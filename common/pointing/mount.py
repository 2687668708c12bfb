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

The camera on the gimbal (its boresight offset from the gimbal's pointing
axis, two small angles, default 0)::

    gimbal axes at the shafts (base el_b = e, az_b = a):
        forward f = (ce sa, ce ca, se), right r = (ca, -sa, 0), up u = r x f
    camera boresight = cos(cp) sin(cy) r + cos(cp) cos(cy) f + sin(cp) u
        cy = cam_az_offset_rad  (> 0: the camera looks right of the gimbal axis)
        cp = cam_el_offset_rad  (> 0: the camera looks above the gimbal axis)

i.e. the camera is the gimbal's frame turned by cam_az_offset_rad about its
up axis, then by cam_el_offset_rad about its new right axis (rotations, not
angles added to the shafts; `camera_axes` gives the camera's frame in ENU).
`direction_to_shafts` and `shafts_to_direction` are about the CAMERA
boresight: the shafts that put the camera's boresight on a direction, and
the camera's boresight at given shafts, so pointing aims the camera. With
both offsets 0 (the default) the arithmetic is exactly the gimbal axis's
(bit-identical to a mount without a camera offset). With an offset the
boresight cannot reach within about |cam_az_offset_rad| of the base
zenith; there the elevation is clamped.

`direction_to_shafts` and `shafts_to_direction` are exact inverses for base
elevations within [-pi/2, pi/2] (azimuth modulo one shaft turn,
2 pi az_scale). Straight up the base azimuth is undefined; the principal
value returned is then atan2(0, 0) = 0 and the pointing law decides
(docs: zenith behaviour).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.params import declared, param

TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """Angle wrapped into (-pi, pi]."""
    w = math.fmod(a + math.pi, TWO_PI)
    if w <= 0.0:
        w += TWO_PI
    return w - math.pi


@declared
@dataclass(frozen=True)
class TravelLimits:
    """Shaft travel limits, shaft radians (after the mount model).

    The one definition of travel: the pointing law plans within it (clamps
    elevation, unwinds azimuth) and the gimbal safety gate refuses anything
    outside it. Azimuth limits are on the unwrapped shaft angle and may span
    more than one turn (default +-720 deg: two turns each way, so a circling
    target is followed for four laps before the azimuth must unwind; set
    them to the cable or slip-ring limits of the real mount)."""

    el_min_rad: float = param(-0.35, -math.pi, math.pi, "rad",
        "elevation shaft lower travel limit", live=True)
    el_max_rad: float = param(1.6, -math.pi, math.pi, "rad",
        "elevation shaft upper travel limit", live=True)
    az_min_rad: float = param(-4.0 * math.pi, -4.0 * math.pi, 4.0 * math.pi, "rad",
        "azimuth shaft lower travel limit (unwrapped)", live=True)
    az_max_rad: float = param(4.0 * math.pi, -4.0 * math.pi, 4.0 * math.pi, "rad",
        "azimuth shaft upper travel limit (unwrapped)", live=True)

    def __post_init__(self) -> None:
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


@declared
@dataclass(frozen=True)
class MountParams:
    """Mount calibration (see the module docstring for each term's definition)."""

    az_offset_rad: float = param(0.0, -math.pi, math.pi, "rad",
        "base azimuth at which the azimuth shaft reads 0", live=True)
    el_offset_rad: float = param(0.0, -math.pi / 2, math.pi / 2, "rad",
        "base elevation at which the elevation shaft reads 0", live=True)
    tilt_east_rad: float = param(0.0, -0.2, 0.2, "rad",
        "base rotation about the east axis (north edge up > 0)", live=True)
    tilt_north_rad: float = param(0.0, -0.2, 0.2, "rad",
        "base rotation about the north axis (east edge down > 0)", live=True)
    az_sign: int = param(1, -1, 1, "",
        "+1: azimuth shaft grows clockwise seen from above", "choice", (-1, 1), live=True)
    el_sign: int = param(1, -1, 1, "",
        "+1: elevation shaft grows upwards", "choice", (-1, 1), live=True)
    az_scale: float = param(1.0, 0.5, 2.0, "",
        "azimuth encoder scale (shaft reading per true radian)", live=True)
    el_scale: float = param(1.0, 0.5, 2.0, "",
        "elevation encoder scale (shaft reading per true radian)", live=True)
    cam_az_offset_rad: float = param(0.0, -0.2, 0.2, "rad",
        "camera boresight right of the gimbal axis (about the gimbal's up axis)", live=True)
    cam_el_offset_rad: float = param(0.0, -0.2, 0.2, "rad",
        "camera boresight above the gimbal axis (then about the camera's right axis)", live=True)


class MountModel:
    """World direction (unit ENU) <-> shaft angles, for one `MountParams`."""

    __slots__ = ("params", "_r", "_ks_el", "_ks_az", "az_period_rad", "_cam")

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
        self._cam = camera_offset_constants(p.cam_az_offset_rad, p.cam_el_offset_rad)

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

    @property
    def camera_offset(self):
        """The camera offset constants (camera_offset_constants), None without one."""
        return self._cam

    def camera_to_gimbal_base(self, el_b_rad: float, az_b_rad: float) -> tuple:
        """Base (el, az) the CAMERA boresight should have -> base (el, az) of
        the gimbal axis that puts it there (identity without a camera offset)."""
        return camera_to_gimbal_base(self._cam, el_b_rad, az_b_rad)

    def gimbal_to_camera_base(self, el_b_rad: float, az_b_rad: float) -> tuple:
        """Base (el, az) of the gimbal axis -> base (el, az) of the camera
        boresight (identity without a camera offset)."""
        if self._cam is None:
            return el_b_rad, az_b_rad
        fx, fy, fz = _camera_forward_base(self._cam, el_b_rad, az_b_rad)
        return math.atan2(fz, math.hypot(fx, fy)), math.atan2(fx, fy)

    def direction_to_shafts(self, unit_enu) -> tuple:
        """Direction (ENU, any length > 0) -> (el_shaft_rad, az_shaft_rad)
        that put the camera boresight on it.

        The azimuth is the principal value, |az| <= pi * az_scale; the
        pointing law unwraps it."""
        bx, by, bz = self.enu_to_base(unit_enu)
        el_b, az_b = math.atan2(bz, math.hypot(bx, by)), math.atan2(bx, by)
        if self._cam is not None:
            el_b, az_b = camera_to_gimbal_base(self._cam, el_b, az_b)
        return self.base_to_shafts(el_b, az_b)

    def shafts_to_direction(self, el_shaft_rad: float, az_shaft_rad: float) -> tuple:
        """Shaft angles -> unit direction (ENU) of the camera boresight."""
        el_b, az_b = self.shafts_to_base(el_shaft_rad, az_shaft_rad)
        if self._cam is not None:
            return self.base_to_enu(_camera_forward_base(self._cam, el_b, az_b))
        ce = math.cos(el_b)
        return self.base_to_enu((ce * math.sin(az_b), ce * math.cos(az_b), math.sin(el_b)))

    def camera_axes(self, el_shaft_rad: float, az_shaft_rad: float) -> tuple:
        """The camera's axes in ENU at the given shafts: (right, up, forward),
        three unit 3-tuples (x right and y up in the image, forward = the
        boresight); right-handed: right x forward = up."""
        el_b, az_b = self.shafts_to_base(el_shaft_rad, az_shaft_rad)
        ce, se = math.cos(el_b), math.sin(el_b)
        ca, sa = math.cos(az_b), math.sin(az_b)
        f = (ce * sa, ce * ca, se)
        r = (ca, -sa, 0.0)
        u = (-se * sa, -se * ca, ce)
        if self._cam is not None:
            cy, sy, cp, sp = self._cam[0], self._cam[1], self._cam[2], self._cam[3]
            # turn by cy about u (to the right), then by cp about the new right axis (up)
            r1 = (cy * r[0] - sy * f[0], cy * r[1] - sy * f[1], cy * r[2] - sy * f[2])
            f1 = (sy * r[0] + cy * f[0], sy * r[1] + cy * f[1], sy * r[2] + cy * f[2])
            f = (cp * f1[0] + sp * u[0], cp * f1[1] + sp * u[1], cp * f1[2] + sp * u[2])
            u = (-sp * f1[0] + cp * u[0], -sp * f1[1] + cp * u[1], -sp * f1[2] + cp * u[2])
            r = r1
        return self.base_to_enu(r), self.base_to_enu(u), self.base_to_enu(f)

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


# ---- the camera's boresight offset (module docstring) -------------------------
def camera_offset_constants(cam_az_offset_rad: float, cam_el_offset_rad: float):
    """(cos cy, sin cy, cos cp, sin cp, A, phi) for the offset chain, or None
    when both offsets are 0 (then the camera is the gimbal axis, exactly)."""
    if cam_az_offset_rad == 0.0 and cam_el_offset_rad == 0.0:
        return None
    cy, sy = math.cos(cam_az_offset_rad), math.sin(cam_az_offset_rad)
    cp, sp = math.cos(cam_el_offset_rad), math.sin(cam_el_offset_rad)
    # the boresight's up component at gimbal elevation e: cp cy sin e + sp cos e = A sin(e + phi)
    return (cy, sy, cp, sp, math.hypot(cp * cy, sp), math.atan2(sp, cp * cy))


def _camera_forward_base(cam, el_b: float, az_b: float) -> tuple:
    cy, sy, cp, sp = cam[0], cam[1], cam[2], cam[3]
    ce, se = math.cos(el_b), math.sin(el_b)
    # in the gimbal's azimuth frame (x right of the azimuth, y along it, z up)
    x = cp * sy
    y = cp * cy * ce - sp * se
    z = cp * cy * se + sp * ce
    ca, sa = math.cos(az_b), math.sin(az_b)
    return (ca * x + sa * y, -sa * x + ca * y, z)


def camera_to_gimbal_base(cam, el_b_rad: float, az_b_rad: float) -> tuple:
    """Wanted base (el, az) of the camera boresight -> base (el, az) of the
    gimbal axis that puts it there (cam from camera_offset_constants; None =
    identity). The principal solution; beyond the reachable elevation the
    elevation is clamped."""
    if cam is None:
        return el_b_rad, az_b_rad
    cy, sy, cp, sp, amp, phi = cam
    s = math.sin(el_b_rad) / amp
    s = 1.0 if s > 1.0 else -1.0 if s < -1.0 else s
    el_g = math.asin(s) - phi
    ce, se = math.cos(el_g), math.sin(el_g)
    return el_g, az_b_rad - math.atan2(cp * sy, cp * cy * ce - sp * se)
