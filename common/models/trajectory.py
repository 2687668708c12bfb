"""Analytic target trajectories in the site's ENU frame (pure, vectorised).

Every trajectory gives position (m), velocity (m/s) and acceleration
(m/s^2) in ENU at the ground-station site (x east, y north, z up) for a
time `t_s` (float seconds since the scenario start) or an array of times:

    traj = Circle(radius_m=100.0, speed_mps=20.0, center_enu_m=(0, 0, 40))
    s = traj.state(np.arange(0.0, 60.0, 0.01))   # s.pos_enu_m.shape == (6000, 3)

Velocity and acceleration are the exact derivatives of the position (no
finite differences), except `Waypoints`, whose constant-speed
reparameterisation of a spline is tabulated (velocity consistent with the
position to < 1 mm/s).

`attitude_quat(t_s)` gives the aircraft attitude as a unit quaternion
(w, x, y, z), body (x forward, y right, z down) -> NED, with w >= 0 as the
beacon firmware sends it: heading along the horizontal velocity, pitch
along the flight path, bank from the lateral acceleration (coordinated
flight: the specific force has no body-y component).

Kinds (the `kind` key of a scenario's [trajectory] table):
hover, flyby, circle, figure8, climb_dive, waypoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from common.params import declared, param

G0_MPS2 = 9.80665
#: below this horizontal speed the heading is the trajectory's own heading_deg
MIN_HEADING_SPEED_MPS = 0.5


@dataclass(frozen=True)
class TrajectoryState:
    """Truth at one or more times: arrays of shape (..., 3), ENU at the site."""

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    acc_enu_mps2: np.ndarray


# --------------------------------------------------------------------------
# validation (messages name the key, the value and what is allowed): each
# number is declared on its field (common/params.py `param`, checked at
# construction, given as a number: text is refused); `_vec3` checks a point.
_INF = math.inf


def _positive(default: float, unit: str, doc: str = "") -> float:
    """A field that must be a finite number > 0."""
    return param(default, 0.0, _INF, unit, doc, lo_open=True, strict=True)


def _number(default: float, unit: str, doc: str = "") -> float:
    """A field that must be a finite number."""
    return param(default, -_INF, _INF, unit, doc, strict=True)


def _vec3(name: str, v) -> tuple:
    try:
        if any(isinstance(x, bool) for x in v):
            raise TypeError
        vals = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={v!r}: must be a list of 3 numbers [e, n, u] in metres") from None
    if len(vals) != 3 or not all(math.isfinite(x) for x in vals):
        raise ValueError(f"{name}={v!r}: must be a list of 3 finite numbers [e, n, u] in metres")
    return vals


# --------------------------------------------------------------------------
# attitude


def quat_from_euler(yaw_rad, pitch_rad, roll_rad) -> np.ndarray:
    """ZYX Euler angles (body->NED) -> unit quaternion (..., 4) as (w, x, y, z), w >= 0."""
    cy, sy = np.cos(np.asarray(yaw_rad) / 2), np.sin(np.asarray(yaw_rad) / 2)
    cp, sp = np.cos(np.asarray(pitch_rad) / 2), np.sin(np.asarray(pitch_rad) / 2)
    cr, sr = np.cos(np.asarray(roll_rad) / 2), np.sin(np.asarray(roll_rad) / 2)
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_dcm(q_wxyz) -> np.ndarray:
    """Unit quaternion(s) (w, x, y, z), body->NED -> rotation matrices (..., 3, 3)
    with v_ned = R @ v_body."""
    q = np.asarray(q_wxyz, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def enu_to_ned(v_enu) -> np.ndarray:
    """ENU vector(s) -> NED components (north, east, down)."""
    v = np.asarray(v_enu, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def attitude_from_motion(vel_enu_mps, acc_enu_mps2, default_heading_rad: float = 0.0) -> np.ndarray:
    """Coordinated-flight attitude, body->NED quaternion (..., 4) (w, x, y, z), w >= 0.

    Heading = direction of the horizontal velocity (clockwise from north);
    below MIN_HEADING_SPEED_MPS it is `default_heading_rad` and the pitch
    fades to level. Pitch = flight-path angle. Roll makes the body-y
    component of the specific force (acceleration minus gravity) zero:
    in a level turn tan(roll) = a_lateral / g, positive = right wing down.
    """
    v = enu_to_ned(vel_enu_mps)
    a = enu_to_ned(acc_enu_mps2)
    vh = np.hypot(v[..., 0], v[..., 1])
    moving = vh >= MIN_HEADING_SPEED_MPS
    yaw = np.where(moving, np.arctan2(v[..., 1], v[..., 0]), default_heading_rad)
    speed = np.sqrt(vh * vh + v[..., 2] ** 2)
    fade = np.clip((speed - MIN_HEADING_SPEED_MPS) / 1.0, 0.0, 1.0)
    pitch = fade * np.arctan2(-v[..., 2], np.maximum(vh, 1e-9))
    # specific force f = a - g, g = (0, 0, +g0) in NED
    f = a - np.array([0.0, 0.0, G0_MPS2])
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    # f' = Ry(pitch)^T Rz(yaw)^T f
    fx1 = cy * f[..., 0] + sy * f[..., 1]
    fy1 = -sy * f[..., 0] + cy * f[..., 1]
    fz1 = f[..., 2]
    fz2 = sp * fx1 + cp * fz1
    roll = np.arctan2(fy1, -fz2)
    return quat_from_euler(yaw, pitch, roll)


# --------------------------------------------------------------------------
# base class


class Trajectory:
    """Base class: subclasses implement `_pva(t) -> (pos, vel, acc)` on a 1-D array."""

    kind: ClassVar[str] = ""
    heading_deg: float = 0.0

    def _pva(self, t: np.ndarray):  # pragma: no cover - abstract
        raise NotImplementedError

    def state(self, t_s) -> TrajectoryState:
        """Position/velocity/acceleration (ENU) at t_s (scalar -> shape (3,), array (n,) -> (n, 3))."""
        t = np.asarray(t_s, dtype=float)
        flat = np.atleast_1d(t).ravel()
        p, v, a = self._pva(flat)
        shape = t.shape + (3,)
        return TrajectoryState(t, p.reshape(shape), v.reshape(shape), a.reshape(shape))

    def position_enu_m(self, t_s) -> np.ndarray:
        return self.state(t_s).pos_enu_m

    def velocity_enu_mps(self, t_s) -> np.ndarray:
        return self.state(t_s).vel_enu_mps

    def acceleration_enu_mps2(self, t_s) -> np.ndarray:
        return self.state(t_s).acc_enu_mps2

    def attitude_quat(self, t_s) -> np.ndarray:
        """Body->NED attitude quaternion(s) (w, x, y, z), w >= 0, at t_s."""
        s = self.state(t_s)
        return attitude_from_motion(s.vel_enu_mps, s.acc_enu_mps2, math.radians(self.heading_deg))


def _bcast(t: np.ndarray, vec) -> np.ndarray:
    return np.broadcast_to(np.asarray(vec, dtype=float), (t.size, 3)).copy()


# --------------------------------------------------------------------------
# kinds


@declared
@dataclass(frozen=True)
class Hover(Trajectory):
    """Hovering at `center_enu_m`, optionally wandering by up to ~`drift_m`
    (smooth sinusoids of period ~`drift_period_s` on each axis, vertical 30 %)."""

    kind: ClassVar[str] = "hover"
    center_enu_m: tuple = (66.45, 66.45, 34.2)
    drift_m: float = param(0.0, 0.0, 100.0, "m", "wander amplitude", strict=True)
    drift_period_s: float = _positive(60.0, "s", "wander period")
    heading_deg: float = _number(0.0, "deg", "heading while hovering")

    def __post_init__(self):
        object.__setattr__(self, "center_enu_m", _vec3("center_enu_m", self.center_enu_m))

    # (amplitude factor, period factor, phase) per axis
    _DRIFT = ((1.0, 1.0, 0.0), (1.0, 1.37, 1.0), (0.3, 0.77, 2.0))

    def _pva(self, t):
        p = _bcast(t, self.center_enu_m)
        v = np.zeros_like(p)
        a = np.zeros_like(p)
        if self.drift_m > 0:
            for i, (amp, per, ph) in enumerate(self._DRIFT):
                w = 2 * math.pi / (self.drift_period_s * per)
                A = self.drift_m * amp
                p[:, i] += A * np.sin(w * t + ph)
                v[:, i] = A * w * np.cos(w * t + ph)
                a[:, i] = -A * w * w * np.sin(w * t + ph)
        return p, v, a


@declared
@dataclass(frozen=True)
class Flyby(Trajectory):
    """Straight, level pass at constant speed.

    Flies along `course_deg` (clockwise from north) at `speed_mps`, `up_m`
    above the site, passing the closest point of approach at `t_cpa_s`; the
    CPA lies `abeam_m` horizontally from the site, at bearing course+90 deg
    (negative abeam_m: course-90 deg)."""

    kind: ClassVar[str] = "flyby"
    speed_mps: float = _positive(15.0, "m/s")
    abeam_m: float = _number(50.0, "m")
    course_deg: float = _number(90.0, "deg")
    up_m: float = _number(30.0, "m")
    t_cpa_s: float = _number(30.0, "s")

    @property
    def heading_deg(self) -> float:  # type: ignore[override]
        return self.course_deg

    def _pva(self, t):
        c = math.radians(self.course_deg)
        d = np.array([math.sin(c), math.cos(c), 0.0])
        cpa = np.array([self.abeam_m * math.cos(c), -self.abeam_m * math.sin(c), self.up_m])
        p = cpa + np.outer(t - self.t_cpa_s, d * self.speed_mps)
        return p, _bcast(t, d * self.speed_mps), np.zeros_like(p)


@declared
@dataclass(frozen=True)
class Circle(Trajectory):
    """Level circle of `radius_m` about `center_enu_m` at constant `speed_mps`.

    Starts at bearing `phase_deg` from the centre (clockwise from north) and
    goes clockwise (seen from above) if `clockwise`, else counter-clockwise.
    Lateral acceleration speed^2 / radius (r 100 m at 20 m/s: 4 m/s^2)."""

    kind: ClassVar[str] = "circle"
    radius_m: float = _positive(100.0, "m")
    speed_mps: float = _positive(20.0, "m/s")
    center_enu_m: tuple = (0.0, 0.0, 40.0)
    clockwise: bool = False
    phase_deg: float = _number(0.0, "deg")

    def __post_init__(self):
        object.__setattr__(self, "center_enu_m", _vec3("center_enu_m", self.center_enu_m))
        if not isinstance(self.clockwise, bool):
            raise ValueError(f"clockwise={self.clockwise!r}: must be true or false")

    @property
    def lateral_accel_mps2(self) -> float:
        return self.speed_mps**2 / self.radius_m

    def _horizontal(self, t, speed_mps):
        r = self.radius_m
        rate = (1.0 if self.clockwise else -1.0) * speed_mps / r
        b = math.radians(self.phase_deg) + rate * t
        sb, cb = np.sin(b), np.cos(b)
        p = np.stack([r * sb, r * cb, np.zeros_like(t)], axis=-1)
        v = np.stack([r * rate * cb, -r * rate * sb, np.zeros_like(t)], axis=-1)
        a = np.stack([-r * rate * rate * sb, -r * rate * rate * cb, np.zeros_like(t)], axis=-1)
        return p, v, a

    def _pva(self, t):
        p, v, a = self._horizontal(t, self.speed_mps)
        return p + np.asarray(self.center_enu_m), v, a


@declared
@dataclass(frozen=True)
class Figure8(Trajectory):
    """Level figure-eight (1:2 Lissajous) about `center_enu_m`.

    Along the long axis (bearing `axis_deg`): X = half_length_m sin(w t);
    across it: Y = half_width_m sin(2 w t). The rate w is chosen so that the
    peak *lateral* (normal-to-velocity) acceleration over a lap equals
    `peak_lateral_accel_mps2`; the speed then varies along the lap
    (`peak_speed_mps`, `period_s` are reported)."""

    kind: ClassVar[str] = "figure8"
    center_enu_m: tuple = (0.0, 200.0, 40.0)
    half_length_m: float = _positive(150.0, "m")
    half_width_m: float = _positive(60.0, "m")
    peak_lateral_accel_mps2: float = param(3.0, 0.0, 50.0, "m/s^2", lo_open=True, strict=True)
    axis_deg: float = _number(90.0, "deg")
    _w: float = field(init=False, repr=False, compare=False, default=0.0)

    def __post_init__(self):
        object.__setattr__(self, "center_enu_m", _vec3("center_enu_m", self.center_enu_m))
        # lateral acceleration at w = 1, maximised over a lap; it scales as w^2
        u = np.linspace(0.0, 2 * math.pi, 20001)
        L, W = self.half_length_m, self.half_width_m
        xd, yd = L * np.cos(u), 2 * W * np.cos(2 * u)
        xdd, ydd = -L * np.sin(u), -4 * W * np.sin(2 * u)
        lat1 = np.abs(xd * ydd - yd * xdd) / np.hypot(xd, yd)
        object.__setattr__(self, "_w", math.sqrt(self.peak_lateral_accel_mps2 / float(lat1.max())))

    @property
    def period_s(self) -> float:
        return 2 * math.pi / self._w

    @property
    def peak_speed_mps(self) -> float:
        u = np.linspace(0.0, 2 * math.pi, 20001)
        return float(self._w * np.hypot(self.half_length_m * np.cos(u),
                                        2 * self.half_width_m * np.cos(2 * u)).max())

    def _pva(self, t):
        w, L, W = self._w, self.half_length_m, self.half_width_m
        al = math.radians(self.axis_deg)
        ax = np.array([math.sin(al), math.cos(al), 0.0])
        pe = np.array([math.cos(al), -math.sin(al), 0.0])
        X, Xd, Xdd = L * np.sin(w * t), L * w * np.cos(w * t), -L * w * w * np.sin(w * t)
        Y = W * np.sin(2 * w * t)
        Yd = 2 * W * w * np.cos(2 * w * t)
        Ydd = -4 * W * w * w * np.sin(2 * w * t)
        p = np.asarray(self.center_enu_m) + np.outer(X, ax) + np.outer(Y, pe)
        v = np.outer(Xd, ax) + np.outer(Yd, pe)
        a = np.outer(Xdd, ax) + np.outer(Ydd, pe)
        return p, v, a


@declared
@dataclass(frozen=True)
class ClimbDive(Circle):
    """A circle (horizontal `speed_mps`) whose height swings smoothly between
    `up_min_m` and `up_max_m` with period `vertical_period_s`, starting at the
    bottom: up(t) = mid - amp cos(2 pi t / period). Peak climb/sink rate
    amp * 2 pi / period. `center_enu_m`'s up component is ignored."""

    kind: ClassVar[str] = "climb_dive"
    radius_m: float = _positive(150.0, "m")
    speed_mps: float = _positive(18.0, "m/s")
    center_enu_m: tuple = (0.0, 0.0, 0.0)
    up_min_m: float = _number(20.0, "m")
    up_max_m: float = _number(120.0, "m")
    vertical_period_s: float = _positive(40.0, "s")

    def __post_init__(self):
        super().__post_init__()
        if self.up_max_m < self.up_min_m:
            raise ValueError(f"up_max_m={self.up_max_m!r}: must be >= up_min_m={self.up_min_m!r}")

    @property
    def peak_vertical_speed_mps(self) -> float:
        return 0.5 * (self.up_max_m - self.up_min_m) * 2 * math.pi / self.vertical_period_s

    def _pva(self, t):
        p, v, a = self._horizontal(t, self.speed_mps)
        c = np.asarray(self.center_enu_m)
        mid, amp = 0.5 * (self.up_max_m + self.up_min_m), 0.5 * (self.up_max_m - self.up_min_m)
        w = 2 * math.pi / self.vertical_period_s
        p[:, 0] += c[0]
        p[:, 1] += c[1]
        p[:, 2] = mid - amp * np.cos(w * t)
        v[:, 2] = amp * w * np.sin(w * t)
        a[:, 2] = amp * w * w * np.cos(w * t)
        return p, v, a


@declared
@dataclass(frozen=True)
class Waypoints(Trajectory):
    """Constant-speed flight through a list of ENU waypoints.

    The path is a centripetal Catmull-Rom spline through the points (corners
    rounded, velocity continuous, no cusps), flown at constant `speed_mps`
    by arc length. `loop` closes the path back to the first waypoint and
    repeats it; otherwise, after the last waypoint the aircraft goes on
    straight along the final tangent (and before t = 0 it is on the
    initial tangent). `peak_lateral_accel_mps2` reports the sharpest turn.
    """

    kind: ClassVar[str] = "waypoints"
    waypoints_enu_m: tuple = ((-150.0, 0.0, 40.0), (0.0, 150.0, 60.0), (150.0, 0.0, 40.0),
                              (0.0, -150.0, 30.0))
    speed_mps: float = _positive(12.0, "m/s")
    loop: bool = True
    _coef: np.ndarray = field(init=False, repr=False, compare=False, default=None)
    _s_tab: np.ndarray = field(init=False, repr=False, compare=False, default=None)
    _u_tab: np.ndarray = field(init=False, repr=False, compare=False, default=None)
    _length_m: float = field(init=False, repr=False, compare=False, default=0.0)

    _SAMPLES = 256

    def __post_init__(self):
        try:
            pts = [_vec3(f"waypoints_enu_m[{i}]", w) for i, w in enumerate(self.waypoints_enu_m)]
        except TypeError:
            raise ValueError(f"waypoints_enu_m={self.waypoints_enu_m!r}: must be a list of [e, n, u]") from None
        if len(pts) < 2 or (self.loop and len(pts) < 3):
            raise ValueError(
                f"waypoints_enu_m has {len(pts)} points: at least 2 (3 with loop = true) needed"
            )
        if not isinstance(self.loop, bool):
            raise ValueError(f"loop={self.loop!r}: must be true or false")
        P = np.array(pts)
        n = len(P)
        for i in range(n if self.loop else n - 1):
            if np.linalg.norm(P[(i + 1) % n] - P[i]) < 1.0:
                raise ValueError(
                    f"waypoints_enu_m[{i}] and [{(i + 1) % n}] are < 1 m apart: consecutive points must differ"
                )
        object.__setattr__(self, "waypoints_enu_m", tuple(pts))
        if self.loop:
            ext = np.vstack([P[-1], P, P[0], P[1]])
        else:
            ext = np.vstack([2 * P[0] - P[1], P, 2 * P[-1] - P[-2]])
        nseg = n if self.loop else n - 1
        coef = np.empty((nseg, 4, 3))
        for k in range(nseg):
            p0, p1, p2, p3 = ext[k], ext[k + 1], ext[k + 2], ext[k + 3]
            t0 = 0.0
            t1 = t0 + np.linalg.norm(p1 - p0) ** 0.5
            t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
            t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
            m1 = (t2 - t1) * ((p1 - p0) / (t1 - t0) - (p2 - p0) / (t2 - t0) + (p2 - p1) / (t2 - t1))
            m2 = (t2 - t1) * ((p2 - p1) / (t2 - t1) - (p3 - p1) / (t3 - t1) + (p3 - p2) / (t3 - t2))
            # Hermite -> power basis: P(u) = c0 + c1 u + c2 u^2 + c3 u^3
            coef[k] = [p1, m1, -3 * p1 - 2 * m1 + 3 * p2 - m2, 2 * p1 + m1 - 2 * p2 + m2]
        u = np.linspace(0.0, 1.0, self._SAMPLES + 1)
        d1 = self._d1(coef, np.arange(nseg)[:, None], u[None, :])
        sp = np.linalg.norm(d1, axis=-1)
        seg_len = np.concatenate(
            [np.zeros((nseg, 1)), np.cumsum(0.5 * (sp[:, 1:] + sp[:, :-1]) * np.diff(u), axis=1)], axis=1
        )
        starts = np.concatenate([[0.0], np.cumsum(seg_len[:, -1])[:-1]])
        # u(s) per table interval as a cubic Hermite with the exact du/ds =
        # 1/|P'(u)| at both ends (|P'| may jump where segments join, so each
        # segment keeps its own end slopes)
        s_nodes = starts[:, None] + seg_len
        dus = 1.0 / sp
        gu = np.arange(nseg)[:, None] + u[None, :]
        object.__setattr__(self, "_coef", coef)
        object.__setattr__(self, "_s_tab", s_nodes[:, :-1].ravel())
        object.__setattr__(self, "_u_tab", np.stack(
            [s_nodes[:, 1:].ravel(), gu[:, :-1].ravel(), gu[:, 1:].ravel(),
             dus[:, :-1].ravel(), dus[:, 1:].ravel()]))
        object.__setattr__(self, "_length_m", float(s_nodes[-1, -1]))

    def _u_of_s(self, s):
        i = np.clip(np.searchsorted(self._s_tab, s, side="right") - 1, 0, self._s_tab.size - 1)
        s0 = self._s_tab[i]
        s1, u0, u1, d0, d1 = self._u_tab[:, i]
        h = s1 - s0
        x = (s - s0) / h
        x2, x3 = x * x, x * x * x
        return ((2 * x3 - 3 * x2 + 1) * u0 + (x3 - 2 * x2 + x) * h * d0
                + (-2 * x3 + 3 * x2) * u1 + (x3 - x2) * h * d1)

    @staticmethod
    def _d0(c, k, u):
        return c[k, 0] + u[..., None] * (c[k, 1] + u[..., None] * (c[k, 2] + u[..., None] * c[k, 3]))

    @staticmethod
    def _d1(c, k, u):
        return c[k, 1] + u[..., None] * (2 * c[k, 2] + 3 * u[..., None] * c[k, 3])

    @staticmethod
    def _d2(c, k, u):
        return 2 * c[k, 2] + 6 * u[..., None] * c[k, 3]

    @property
    def path_length_m(self) -> float:
        return self._length_m

    @property
    def lap_time_s(self) -> float:
        return self.path_length_m / self.speed_mps

    @property
    def peak_lateral_accel_mps2(self) -> float:
        t = np.linspace(0.0, self.lap_time_s, 4001)
        return float(np.linalg.norm(self.state(t).acc_enu_mps2, axis=-1).max())

    def _pva(self, t):
        L = self._length_m
        nseg = self._coef.shape[0]
        s = self.speed_mps * t
        if self.loop:
            s = np.mod(s, L)
            extra = np.zeros_like(s)
        else:
            extra = np.where(s > L, s - L, np.where(s < 0, s, 0.0))
            s = np.clip(s, 0.0, L)
        ug = np.clip(self._u_of_s(s), 0.0, float(nseg))
        k = np.minimum(ug.astype(int), nseg - 1)
        u = ug - k
        c = self._coef
        p = self._d0(c, k, u)
        d1 = self._d1(c, k, u)
        d2 = self._d2(c, k, u)
        n1 = np.linalg.norm(d1, axis=-1, keepdims=True)
        tan = d1 / n1
        v = self.speed_mps * tan
        a = self.speed_mps**2 * (d2 - np.sum(d2 * tan, axis=-1, keepdims=True) * tan) / n1**2
        straight = extra != 0
        if np.any(straight):
            p = p + extra[:, None] * tan
            a = np.where(straight[:, None], 0.0, a)
        return p, v, a


TRAJECTORY_KINDS: dict[str, type] = {
    cls.kind: cls for cls in (Hover, Flyby, Circle, Figure8, ClimbDive, Waypoints)
}


def make_trajectory(kind: str, **params) -> Trajectory:
    """Build a trajectory of `kind` from keyword parameters (scenario [trajectory] table).

    Raises ValueError naming an unknown kind or key, or a bad value."""
    cls = TRAJECTORY_KINDS.get(kind)
    if cls is None:
        raise ValueError(f"kind={kind!r}: allowed {', '.join(TRAJECTORY_KINDS)}")
    allowed = [f for f in cls.__dataclass_fields__ if cls.__dataclass_fields__[f].init]
    for k in params:
        if k not in allowed:
            raise ValueError(f"{k}: unknown key for kind {kind!r}; allowed: {', '.join(allowed)}")
    return cls(**params)
