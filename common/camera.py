"""The camera model (pure, no I/O): zoom -> FOV, image size, the lens's zoom
motion in time, pixels <-> camera axes <-> world directions.

Defined once here and shared by the zoom service, the camera simulator and
renderer, the optical service and the estimator's bearing fusion. It builds
on the existing pieces rather than repeating them: the zoom -> horizontal FOV
table is common.zoom.ZoomFovTable (DEFAULT_20X_FOV_TABLE), the lens (table +
zoom motion constants) is common.models.camera_zoom.ZoomLens and its motion
ZoomCamera, the gimbal chain (shafts <-> world, the camera's boresight
offset) is common.pointing.mount.MountModel.

Conventions (docs/camera.md):

* Camera axes: x right, y up in the image, z forward along the boresight
  (right-handed: x cross z = y ... i.e. right x forward = up). An *offset*
  of a direction from the boresight is the pair (offset_x_rad, offset_y_rad)
  = (atan(d_x / d_z), atan(d_y / d_z)) for the direction d in camera axes:
  the angles of its projections onto the camera's x-z and y-z planes,
  radians, > 0 right / up. They are what a pinhole camera measures exactly
  (u - cx = f tan(offset_x)), not a small-angle approximation; they are
  composed with the boresight as rotations (through `MountModel.camera_axes`),
  never added to shaft angles.
* Pixels: OpenCV's convention, (u_px, v_px) = (column, row), the centre of
  the top-left pixel is (0, 0), u grows right and v DOWN; the principal
  point is the image centre ((W - 1) / 2, (H - 1) / 2); square pixels, so the
  focal length in pixels is f_px = (W / 2) / tan(hfov / 2) and
  vfov = 2 atan((H / 2) / f_px).
* Times: Unix ns (`t_*_ns`) on the bus; the zoom motion model takes float
  seconds on any clock.

Public functions and classes:

    CameraModel(width_px=640, height_px=360, lens=MAKI_ULTRA_20X)
        .hfov_rad(zoom_pos) / .vfov_rad(zoom_pos)   FOV at a VISCA zoom position
        .vfov_for_hfov(hfov_rad)                    the vertical FOV of a horizontal one
        .focal_px(hfov_rad)                         focal length in pixels
        .pixel_of_offset(offset_x_rad, offset_y_rad, hfov_rad) -> (u_px, v_px)
        .offset_of_pixel(u_px, v_px, hfov_rad) -> (offset_x_rad, offset_y_rad)
        .in_frame(u_px, v_px)                       inside the image (pixel edges)
        .zoom_motion(position, t_s)                 a ZoomCamera (the lens's motion)
    direction_from_offset(az_shaft_rad, el_shaft_rad, offset_x_rad, offset_y_rad,
                          mount=None) -> unit ENU 3-tuple
    offset_of_direction(az_shaft_rad, el_shaft_rad, direction_enu, mount=None)
                          -> (offset_x_rad, offset_y_rad)   (NaN, NaN) if behind the camera
    camera_from_enu(az_shaft_rad, el_shaft_rad, vec_enu, mount=None) -> (x, y, z) camera axes
    offset_of_camera_vector(x, y, z) / camera_vector_of_offset(offset_x_rad, offset_y_rad)
    zoom_pos_at_ns(state, t_ns) / hfov_at_ns(state, t_ns, camera)
        the lens's zoom position / FOV at any time from a zoom/state message (its
        move_* fields describe the current zoom move; the lens moves at a
        constant rate between move_t_start_ns and move_t_end_ns)

Note the argument order of direction_from_offset / offset_of_direction:
azimuth shaft first, then elevation shaft (MountModel's own methods take
elevation first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.models.camera_zoom import MAKI_ULTRA_20X, ZoomCamera, ZoomLens
from common.pointing.mount import MountModel

_IDENTITY_MOUNT = MountModel()


@dataclass(frozen=True)
class CameraModel:
    """A zoom camera: its lens (zoom -> horizontal FOV table and zoom motion)
    and its image size. Square pixels, principal point at the image centre."""

    width_px: int = 640
    height_px: int = 360
    lens: ZoomLens = MAKI_ULTRA_20X

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 16 <= v <= 8192:
                raise ValueError(f"{name}={v!r}: allowed an integer 16..8192 pixels")

    # -- zoom -> FOV -------------------------------------------------------------
    def hfov_rad(self, zoom_pos: float) -> float:
        """Horizontal FOV (rad) at a VISCA zoom position (clamped to the lens table)."""
        return self.lens.fov.fov_for_position(float(zoom_pos))

    def vfov_for_hfov(self, hfov_rad: float) -> float:
        """Vertical FOV (rad) of the image for a horizontal FOV (square pixels)."""
        return 2.0 * math.atan(math.tan(hfov_rad / 2.0) * self.height_px / self.width_px)

    def vfov_rad(self, zoom_pos: float) -> float:
        """Vertical FOV (rad) at a VISCA zoom position."""
        return self.vfov_for_hfov(self.hfov_rad(zoom_pos))

    def zoom_pos_for_hfov(self, hfov_rad: float) -> float:
        """The zoom position (float) giving a horizontal FOV (clamped)."""
        return self.lens.fov.position_for_fov(hfov_rad)

    def zoom_motion(self, position: float = 0, t_s: float = 0.0) -> ZoomCamera:
        """The lens's zoom drive starting at rest at `position`, time `t_s`
        (ZoomCamera: command(t_s, target), position_at(t_s), fov_at(t_s))."""
        return ZoomCamera(self.lens, position=int(round(position)), t_s=t_s)

    # -- pinhole projection ------------------------------------------------------------
    @property
    def cx_px(self) -> float:
        return (self.width_px - 1) / 2.0

    @property
    def cy_px(self) -> float:
        return (self.height_px - 1) / 2.0

    def focal_px(self, hfov_rad: float) -> float:
        """Focal length in pixels at a horizontal FOV."""
        return (self.width_px / 2.0) / math.tan(hfov_rad / 2.0)

    def pixel_of_offset(self, offset_x_rad, offset_y_rad, hfov_rad: float):
        """Offset from the boresight (rad, x right, y up) -> pixel (u_px, v_px),
        v down. Arrays work element-wise. |offset| must be < pi/2."""
        f = self.focal_px(hfov_rad)
        return (self.cx_px + f * np.tan(offset_x_rad), self.cy_px - f * np.tan(offset_y_rad))

    def offset_of_pixel(self, u_px, v_px, hfov_rad: float):
        """Pixel (u_px, v_px) -> offset from the boresight (offset_x_rad,
        offset_y_rad), x right, y up. Arrays work element-wise."""
        f = self.focal_px(hfov_rad)
        return (np.arctan((np.asarray(u_px, dtype=float) - self.cx_px) / f),
                np.arctan((self.cy_px - np.asarray(v_px, dtype=float)) / f))

    def pixel_of_camera_vector(self, x, y, z, hfov_rad: float):
        """A vector in camera axes (z forward, > 0) -> pixel (u_px, v_px)."""
        f = self.focal_px(hfov_rad)
        return self.cx_px + f * np.asarray(x) / z, self.cy_px - f * np.asarray(y) / z

    def in_frame(self, u_px, v_px) -> bool:
        """True if the pixel position lies inside the image (pixel edges:
        -0.5 .. W - 0.5, -0.5 .. H - 0.5)."""
        return bool(-0.5 <= u_px <= self.width_px - 0.5 and -0.5 <= v_px <= self.height_px - 0.5)

    def px_per_rad(self, hfov_rad: float) -> float:
        """Pixels per radian at the image centre (the focal length in pixels)."""
        return self.focal_px(hfov_rad)


DEFAULT_CAMERA = CameraModel()


# ---- camera axes <-> world -------------------------------------------------------
def offset_of_camera_vector(x: float, y: float, z: float) -> tuple:
    """A vector in camera axes -> (offset_x_rad, offset_y_rad); (NaN, NaN) if
    it is not in front of the camera (z <= 0)."""
    if not z > 0.0:
        return math.nan, math.nan
    return math.atan(x / z), math.atan(y / z)


def camera_vector_of_offset(offset_x_rad: float, offset_y_rad: float) -> tuple:
    """(offset_x_rad, offset_y_rad) -> the unit vector in camera axes (x right,
    y up, z forward). Offsets must be within (-pi/2, pi/2)."""
    x, y = math.tan(offset_x_rad), math.tan(offset_y_rad)
    n = math.sqrt(x * x + y * y + 1.0)
    return x / n, y / n, 1.0 / n


def camera_from_enu(az_shaft_rad: float, el_shaft_rad: float, vec_enu, mount: MountModel | None = None) -> tuple:
    """A vector in ENU -> the same vector in camera axes (x right, y up, z
    forward) with the gimbal at the given shaft angles (rad)."""
    r, u, f = (mount or _IDENTITY_MOUNT).camera_axes(el_shaft_rad, az_shaft_rad)
    vx, vy, vz = vec_enu[0], vec_enu[1], vec_enu[2]
    return (r[0] * vx + r[1] * vy + r[2] * vz,
            u[0] * vx + u[1] * vy + u[2] * vz,
            f[0] * vx + f[1] * vy + f[2] * vz)


def direction_from_offset(az_shaft_rad: float, el_shaft_rad: float, offset_x_rad: float,
                          offset_y_rad: float, mount: MountModel | None = None) -> tuple:
    """The unit ENU direction (from the gimbal pivot) seen at an offset
    (offset_x_rad right, offset_y_rad up, radians, module docstring) from the
    camera boresight, with the gimbal at shaft angles az_shaft_rad,
    el_shaft_rad (rad, what gimbal/feedback reports) and the mount model
    `mount` (its tilt, offsets, signs, scales and the camera's boresight
    offset; None = an ideal mount). The offset is composed as a rotation of
    the camera's frame, not added to the shafts."""
    r, u, f = (mount or _IDENTITY_MOUNT).camera_axes(el_shaft_rad, az_shaft_rad)
    x, y, z = camera_vector_of_offset(offset_x_rad, offset_y_rad)
    return (x * r[0] + y * u[0] + z * f[0],
            x * r[1] + y * u[1] + z * f[1],
            x * r[2] + y * u[2] + z * f[2])


def offset_of_direction(az_shaft_rad: float, el_shaft_rad: float, direction_enu,
                        mount: MountModel | None = None) -> tuple:
    """The inverse of direction_from_offset: a direction (ENU, any length > 0)
    -> (offset_x_rad, offset_y_rad) from the camera boresight at the given
    shaft angles; (NaN, NaN) if the direction is behind the camera."""
    return offset_of_camera_vector(*camera_from_enu(az_shaft_rad, el_shaft_rad, direction_enu, mount))


# ---- the zoom over time, from zoom/state -----------------------------------------
def zoom_pos_at_ns(state, t_ns: int) -> float:
    """The lens's zoom position (float VISCA units) at Unix time t_ns from a
    zoom/state message (common.messages.ZoomState): the current move runs
    from move_from_pos at move_t_start_ns to move_to_pos (zoom_cmd_pos when
    -1) at move_t_end_ns at a constant rate (the lens model: start delay, then constant speed).
    Before the move starts: move_from_pos; after it ends: zoom_cmd_pos. A
    state without a move (move_t_end_ns == 0) gives its zoom_est_pos, else
    the reported, else the commanded position; NaN if none is known."""
    t0, t1 = state.move_t_start_ns, state.move_t_end_ns
    to = state.move_to_pos if state.move_to_pos >= 0 else state.zoom_cmd_pos
    if t1 > 0 and state.move_from_pos >= 0 and to >= 0:
        if t_ns <= t0:
            return float(state.move_from_pos)
        if t_ns >= t1 or t1 <= t0:
            return float(to)
        a = (t_ns - t0) / (t1 - t0)
        return state.move_from_pos + (to - state.move_from_pos) * a
    for p in (state.zoom_est_pos, state.zoom_reported_pos, state.zoom_cmd_pos):
        if p >= 0:          # False for NaN
            return float(p)
    return math.nan


def hfov_at_ns(state, t_ns: int, camera: CameraModel = DEFAULT_CAMERA) -> float:
    """Horizontal FOV (rad) at Unix time t_ns from a zoom/state message
    (zoom_pos_at_ns through the camera's FOV table); NaN if unknown."""
    p = zoom_pos_at_ns(state, t_ns)
    return camera.hfov_rad(p) if math.isfinite(p) else math.nan


def zooming_at_ns(state, t_ns: int) -> bool:
    """True while the zoom/state's move is under way at t_ns (the FOV is then
    changing: a consumer may widen its uncertainty)."""
    return state.move_t_end_ns > 0 and state.t_cmd_ns <= t_ns < state.move_t_end_ns
