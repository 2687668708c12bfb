"""Camera frame renderer (a pure core: seeded, no I/O): what the lens sees.

From the simulated gimbal's true shaft angles (and rates), the true target
position (relative to the gimbal pivot, ENU) and attitude, the true zoom
FOV and the time, `CameraRenderer.render()` draws one frame (BGR uint8,
OpenCV's layout) and says what is in it (`FrameTruth`):

* the aircraft as a silhouette (fuselage, wing, tailplane, fin) of a
  configurable wingspan, posed by its attitude quaternion, projected through
  the mount model and the camera model (common/camera.py), rasterised with
  4x4 supersampling in a small region of interest;
* a sky with a gradient, a horizon with ground clutter below it, drifting
  clouds (soft puffs fixed in azimuth/elevation, drifting with the wind)
  that hide what is behind them, an optional sun with glare;
* distractors: birds (small dark flapping blobs, near) and a second
  aircraft (the same silhouette, farther) crossing near the target's line
  of sight, on seeded schedules;
* sensor noise, an exposure gain, motion blur along the image motion over
  the exposure (from the gimbal's and the target's angular rates);
* the frame counter written into the top-left corner (FRAME_COUNTER_RECT:
  x 0..63, y 0..7: two rows of sixteen 4x4-pixel black/white cells, 24 bits
  of counter + 8 check bits; a detector masks this rectangle), read back by
  `read_frame_counter` after JPEG compression (`encode_jpeg`).

Truth per frame (FrameTruth, published as sim/frame by the camera
simulator): the centroid of the target's *visible* silhouette (coverage
weighted, not under a cloud, inside the frame) at mid-exposure in pixels
(common/camera.py convention: (0, 0) = centre of the top-left pixel, v
down), its visible area and size, the hidden fraction (1 - visible /
whole silhouette: hidden by clouds or outside the frame), the projected
reference point of the target (the camera model's projection of its
position), the distractors' centroids, the FOV and shaft angles used.

Cost: the sky is evaluated on a grid 1/8 of the image size and upsampled;
objects are drawn in their own small regions; the noise is a window of a
pre-drawn seeded noise field. Determinism: the same config, seed and inputs
give the same frame (the frame's randomness is seeded by (seed,
frame_counter)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from common.camera import CameraModel
from common.models.trajectory import quat_to_dcm
from common.pointing.mount import MountModel

FRAME_COUNTER_RECT = (0, 0, 64, 8)     # x, y, width, height (pixels) of the counter patch
_CELL = 4
_COUNTER_BITS = 24
COUNTER_MAX = (1 << _COUNTER_BITS) - 1


def _check(name: str, v, lo: float, hi: float, where: str = "optical") -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"{name}={v!r}: allowed {lo:g}..{hi:g}")


@dataclass(frozen=True)
class OpticalConfig:
    """[optical] of a scenario: the video and what is in the sky.

    Video: width_px x height_px at fps; latency_s (+- latency_jitter_s,
    uniform) from capture to the frame leaving the simulator's transport;
    exposure_s (motion blur), exposure_gain, noise_sigma (DN, 0..255 scale),
    jpeg_quality. Target: wingspan_m, target_lum (its underside brightness,
    0..255). Sky: cloud_count random cloud groups (plus `clouds`, explicit
    [az_deg, el_deg, radius_deg, opacity] puffs), wind_deg_s (cloud drift in
    azimuth), sun (on/off) at sun_az_deg / sun_el_deg. Distractors: birds
    random crossings over bird_window_s, second_aircraft random crossings;
    explicit ones as [t_start_s, duration_s, x0_deg, y0_deg, vx_deg_s,
    vy_deg_s, range_m, span_m] (offsets from the target's line of sight:
    x right, y up)."""

    width_px: int = 640
    height_px: int = 360
    fps: float = 12.5
    latency_s: float = 0.08
    latency_jitter_s: float = 0.01
    exposure_s: float = 0.01
    exposure_gain: float = 1.0
    noise_sigma: float = 2.0
    jpeg_quality: int = 85
    wingspan_m: float = 2.0
    target_lum: float = 55.0
    cloud_count: int = 4
    clouds: list = field(default_factory=list)
    wind_deg_s: float = 0.05
    sun: bool = False
    sun_az_deg: float = 200.0
    sun_el_deg: float = 35.0
    birds: int = 0
    bird_list: list = field(default_factory=list)
    second_aircraft: int = 0
    second_aircraft_list: list = field(default_factory=list)
    bird_window_s: float = 600.0

    def __post_init__(self) -> None:
        for n, lo, hi in (("width_px", 16, 8192), ("height_px", 16, 8192), ("jpeg_quality", 10, 100),
                          ("cloud_count", 0, 200), ("birds", 0, 1000), ("second_aircraft", 0, 100)):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{n}={v!r}: allowed an integer {lo}..{hi}")
        for n, lo, hi in (("fps", 0.5, 120.0), ("latency_s", 0.0, 2.0), ("latency_jitter_s", 0.0, 1.0),
                          ("exposure_s", 0.0, 0.2), ("exposure_gain", 0.1, 10.0),
                          ("noise_sigma", 0.0, 50.0), ("wingspan_m", 0.1, 50.0),
                          ("target_lum", 0.0, 255.0), ("wind_deg_s", -10.0, 10.0),
                          ("sun_az_deg", -360.0, 360.0), ("sun_el_deg", -10.0, 90.0),
                          ("bird_window_s", 1.0, 86400.0)):
            _check(n, getattr(self, n), lo, hi)
        if self.latency_jitter_s > self.latency_s:
            raise ValueError(f"latency_jitter_s={self.latency_jitter_s!r}: must be <= "
                             f"latency_s={self.latency_s!r} (a frame cannot leave before it is captured)")
        for i, c in enumerate(self.clouds):
            if not isinstance(c, (list, tuple)) or len(c) != 4 or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in c):
                raise ValueError(f"clouds[{i}]={c!r}: expected [az_deg, el_deg, radius_deg, opacity]")
            if not 0 < c[2] <= 45 or not 0 <= c[3] <= 3:
                raise ValueError(f"clouds[{i}]={c!r}: radius_deg 0..45, opacity 0..3")
        for name in ("bird_list", "second_aircraft_list"):
            for i, b in enumerate(getattr(self, name)):
                if not isinstance(b, (list, tuple)) or len(b) != 8 or not all(
                        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in b):
                    raise ValueError(f"{name}[{i}]={b!r}: expected [t_start_s, duration_s, x0_deg, "
                                     f"y0_deg, vx_deg_s, vy_deg_s, range_m, span_m]")
                if b[1] <= 0 or b[6] <= 0 or b[7] <= 0:
                    raise ValueError(f"{name}[{i}]={b!r}: duration_s, range_m, span_m must be > 0")

    def camera(self, lens=None) -> CameraModel:
        return CameraModel(self.width_px, self.height_px) if lens is None else \
            CameraModel(self.width_px, self.height_px, lens)


@dataclass
class FrameTruth:
    """What is in one rendered frame (see the module docstring)."""

    frame_counter: int
    t_capture_s: float                 # mid-exposure, the renderer's time base
    width_px: int
    height_px: int
    fov_h_rad: float
    zoom_pos: float
    el_shaft_rad: float
    az_shaft_rad: float
    range_m: float
    target_u_px: float                 # camera-model projection of the target position (NaN behind)
    target_v_px: float
    target_offset_x_rad: float
    target_offset_y_rad: float
    centroid_u_px: float               # visible silhouette centroid (NaN: nothing visible)
    centroid_v_px: float
    area_px: float                     # visible silhouette area (coverage sum), px^2
    size_px: float                     # visible extent: max(bbox width, height), px
    span_px: float                     # wingspan at its range, f * b / r (whatever its pose), px
    hidden_fraction: float             # 1 - visible / whole silhouette (clouds, frame edge)
    in_frame: bool                     # the target position projects inside the image
    motion_blur_px: float              # image motion over the exposure, px
    distractors_uv_px: list = field(default_factory=list)   # [u0, v0, u1, v1, ...]
    distractor_kinds: list = field(default_factory=list)    # "bird" | "aircraft" | "sun"


def truth_message(truth: FrameTruth, t_capture_ns: int, t_sent_ns: int = 0):
    """The sim/frame message (common.messages.SimFrame) of a frame's truth."""
    from common.messages import SimFrame
    f = lambda x: float(x)   # noqa: E731
    return SimFrame(
        t_sample_ns=int(t_capture_ns), frame_counter=truth.frame_counter, t_capture_ns=int(t_capture_ns),
        t_sent_ns=int(t_sent_ns), width_px=truth.width_px, height_px=truth.height_px,
        fov_h_rad=f(truth.fov_h_rad), zoom_pos=f(truth.zoom_pos), el_shaft_rad=f(truth.el_shaft_rad),
        az_shaft_rad=f(truth.az_shaft_rad), range_m=f(truth.range_m), target_u_px=f(truth.target_u_px),
        target_v_px=f(truth.target_v_px), target_offset_x_rad=f(truth.target_offset_x_rad),
        target_offset_y_rad=f(truth.target_offset_y_rad), centroid_u_px=f(truth.centroid_u_px),
        centroid_v_px=f(truth.centroid_v_px), area_px=f(truth.area_px), size_px=f(truth.size_px),
        span_px=f(truth.span_px), hidden_fraction=f(truth.hidden_fraction), in_frame=bool(truth.in_frame),
        motion_blur_px=f(truth.motion_blur_px), distractors_uv_px=[f(x) for x in truth.distractors_uv_px],
        distractor_kinds=list(truth.distractor_kinds))


# ---- the frame counter in the corner ---------------------------------------------------
def _counter_bits(counter: int) -> list:
    c = int(counter) & COUNTER_MAX
    check = ((c >> 16) ^ (c >> 8) ^ c ^ 0xA5) & 0xFF
    word = (c << 8) | check
    return [(word >> (31 - i)) & 1 for i in range(32)]


def stamp_frame_counter(img: np.ndarray, counter: int) -> None:
    """Write the counter into FRAME_COUNTER_RECT (in place): 32 cells of 4x4
    px, two rows of 16, white = 1, most significant bit first."""
    bits = _counter_bits(counter)
    patch = np.zeros((2, 16), np.uint8)
    patch.flat[:] = np.asarray(bits, np.uint8) * 255
    big = np.repeat(np.repeat(patch, _CELL, 0), _CELL, 1)
    x, y, w, h = FRAME_COUNTER_RECT
    if img.ndim == 3:
        img[y:y + h, x:x + w, :] = big[:, :, None]
    else:
        img[y:y + h, x:x + w] = big


def read_frame_counter(img: np.ndarray) -> int | None:
    """The counter written by stamp_frame_counter, or None if the patch does
    not carry a valid one (check bits wrong, image too small, not stamped)."""
    x, y, w, h = FRAME_COUNTER_RECT
    if img is None or img.shape[0] < h or img.shape[1] < w:
        return None
    p = img[y:y + h, x:x + w]
    if p.ndim == 3:
        p = p[:, :, 1]
    # sample the middle 2x2 of each cell
    cells = p.reshape(2, _CELL, 16, _CELL)[:, 1:3, :, 1:3].astype(np.int32).mean(axis=(1, 3))
    bits = (cells.reshape(-1) >= 128).astype(np.int64)
    word = 0
    for b in bits:
        word = (word << 1) | int(b)
    c, check = word >> 8, word & 0xFF
    if ((c >> 16) ^ (c >> 8) ^ c ^ 0xA5) & 0xFF != check:
        return None
    return c


def encode_jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    """JPEG bytes of a BGR frame (OpenCV's encoder)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:                                  # pragma: no cover - OpenCV cannot fail on uint8 BGR
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


# ---- the aircraft model ---------------------------------------------------------------
def _aircraft_polygons(span_m: float) -> list:
    """Silhouette polygons in body axes (x forward, y right, z down), metres,
    shifted so the planform's area centroid is the body origin."""
    b = span_m
    L = 0.62 * b                              # fuselage length
    hw = 0.035 * b                            # fuselage half width
    fus = [(0.50 * L, 0.0), (0.42 * L, hw), (-0.45 * L, 0.6 * hw), (-0.50 * L, 0.0),
           (-0.45 * L, -0.6 * hw), (0.42 * L, -hw)]
    cr, ct, xle = 0.14 * b, 0.08 * b, 0.10 * L
    wing = [(xle, 0.0), (xle - 0.02 * b, b / 2), (xle - 0.02 * b - ct, b / 2),
            (xle - cr, 0.0), (xle - 0.02 * b - ct, -b / 2), (xle - 0.02 * b, -b / 2)]
    ts, tc, xt = 0.16 * b, 0.07 * b, -0.36 * L
    tail = [(xt, ts), (xt - tc, ts), (xt - tc, -ts), (xt, -ts)]
    planform = [np.array([(x, y, 0.0) for x, y in p]) for p in (fus, wing, tail)]
    fin = np.array([(-0.38 * L, 0.0, 0.0), (-0.47 * L, 0.0, -0.10 * b), (-0.50 * L, 0.0, -0.10 * b),
                    (-0.50 * L, 0.0, 0.0)])
    # the union's area centroid, by rasterising the planform finely
    n = 1024
    ext = 0.55 * b
    img = np.zeros((n, n), np.uint8)
    for p in planform:
        pts = ((p[:, :2] + ext) / (2 * ext) * n * 16).round().astype(np.int32)[:, ::-1]
        cv2.fillPoly(img, [pts.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=4)
    ys, xs = np.nonzero(img)
    cx = (ys.mean() + 0.5) / n * 2 * ext - ext     # rows index body x (we swapped to (y, x))
    cy = (xs.mean() + 0.5) / n * 2 * ext - ext
    shift = np.array([cx, cy, 0.0])
    return [p - shift for p in planform] + [fin - shift]


# ---- distractor schedules -----------------------------------------------------------------
@dataclass(frozen=True)
class _Crossing:
    kind: str
    t0: float
    dur: float
    x0: float          # rad, offset from the target's line of sight (right)
    y0: float          # rad (up)
    vx: float          # rad/s
    vy: float
    range_m: float
    span_m: float
    flap_hz: float = 0.0


def _crossings(kind: str, explicit: list, n_random: int, window_s: float, rng: np.random.Generator,
               span_m: float) -> list:
    out = []
    for b in explicit:
        out.append(_Crossing(kind, float(b[0]), float(b[1]), math.radians(b[2]), math.radians(b[3]),
                             math.radians(b[4]), math.radians(b[5]), float(b[6]), float(b[7]),
                             4.0 if kind == "bird" else 0.0))
    for _ in range(n_random):
        dur = float(rng.uniform(2.0, 6.0))
        t0 = float(rng.uniform(0.0, max(window_s - dur, 1.0)))
        ang = float(rng.uniform(0, 2 * math.pi))
        miss = float(rng.uniform(-0.6, 0.6))          # deg: closest approach to the LOS
        speed = float(rng.uniform(0.8, 3.0))           # deg/s across the view
        vx, vy = speed * math.cos(ang), speed * math.sin(ang)
        # start so that it passes `miss` from the line of sight half-way through
        px, py = -vy / speed * miss, vx / speed * miss
        x0, y0 = px - vx * dur / 2, py - vy * dur / 2
        if kind == "bird":
            rng_m, sp = float(rng.uniform(25.0, 90.0)), float(rng.uniform(0.25, 0.7))
        else:
            rng_m, sp = float(rng.uniform(250.0, 700.0)), float(span_m * rng.uniform(0.8, 2.5))
        out.append(_Crossing(kind, t0, dur, math.radians(x0), math.radians(y0), math.radians(vx),
                             math.radians(vy), rng_m, sp, float(rng.uniform(3.0, 7.0)) if kind == "bird" else 0.0))
    return out


class CameraRenderer:
    """Renders frames for one scenario's optical settings (seeded)."""

    def __init__(self, cfg: OpticalConfig | None = None, camera: CameraModel | None = None,
                 mount: MountModel | None = None, seed: int = 0) -> None:
        self.cfg = cfg = cfg or OpticalConfig()
        self.camera = camera or cfg.camera()
        if (self.camera.width_px, self.camera.height_px) != (cfg.width_px, cfg.height_px):
            raise ValueError(f"camera image {self.camera.width_px}x{self.camera.height_px} differs from "
                             f"optical.width_px x height_px {cfg.width_px}x{cfg.height_px}")
        self.mount = mount or MountModel()
        self.seed = int(seed)
        rng = np.random.default_rng([self.seed, 0x5CA1])
        W, H = cfg.width_px, cfg.height_px
        self._gw, self._gh = max(8, W // 8), max(5, H // 8)
        # the grid's pixel positions (cv2.resize's cell centres)
        gu = (np.arange(self._gw) + 0.5) * W / self._gw - 0.5
        gv = (np.arange(self._gh) + 0.5) * H / self._gh - 0.5
        self._gu, self._gv = np.meshgrid(gu, gv)
        # the noise field: a seeded window of it per frame
        if cfg.noise_sigma > 0:      # as two saturating uint8 fields (cheap to add)
            n = np.round(rng.standard_normal((H + 32, W + 32, 3)) * cfg.noise_sigma)
            self._noise = (np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8))
        else:
            self._noise = None
        # clouds: puffs (az_rad, el_rad, sigma_rad, opacity)
        puffs = [(math.radians(c[0]), math.radians(c[1]), math.radians(c[2]) / 2.0, float(c[3]))
                 for c in cfg.clouds]
        for _ in range(cfg.cloud_count):
            az0 = rng.uniform(0, 2 * math.pi)
            el0 = rng.uniform(math.radians(5), math.radians(60))
            size = rng.uniform(math.radians(3), math.radians(12))
            for _k in range(int(rng.integers(3, 8))):
                puffs.append((az0 + rng.normal(0, size / max(math.cos(el0), 0.2)),
                              el0 + rng.normal(0, size / 2), size * rng.uniform(0.25, 0.6),
                              float(rng.uniform(0.6, 1.6))))
        self._puffs = np.array(puffs, dtype=float).reshape(-1, 4)
        self._ground_phase = rng.uniform(0, 2 * math.pi, 6)
        self._model = _aircraft_polygons(cfg.wingspan_m)
        self._models = {cfg.wingspan_m: self._model}
        self._crossings = (_crossings("bird", cfg.bird_list, cfg.birds, cfg.bird_window_s, rng, cfg.wingspan_m)
                           + _crossings("aircraft", cfg.second_aircraft_list, cfg.second_aircraft,
                                        cfg.bird_window_s, rng, cfg.wingspan_m))
        s_az, s_el = math.radians(cfg.sun_az_deg), math.radians(cfg.sun_el_deg)
        self._sun = (math.cos(s_el) * math.sin(s_az), math.cos(s_el) * math.cos(s_az), math.sin(s_el))

    # -- geometry -------------------------------------------------------------------------
    def _axes(self, el_shaft: float, az_shaft: float) -> np.ndarray:
        r, u, f = self.mount.camera_axes(el_shaft, az_shaft)
        return np.array([r, u, f])                 # rows: camera x, y, z in ENU

    def _project(self, axes: np.ndarray, pts_enu: np.ndarray, f_px: float):
        """ENU points (n, 3) relative to the pivot -> (u, v, z) pixel arrays."""
        c = pts_enu @ axes.T
        z = c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.camera.cx_px + f_px * c[:, 0] / z
            v = self.camera.cy_px - f_px * c[:, 1] / z
        return u, v, z

    def _grid_dirs(self, axes: np.ndarray, f_px: float) -> np.ndarray:
        x = (self._gu - self.camera.cx_px) / f_px
        y = (self.camera.cy_px - self._gv) / f_px
        d = x[..., None] * axes[0] + y[..., None] * axes[1] + axes[2]
        return d / np.sqrt(x * x + y * y + 1.0)[..., None]       # the axes are orthonormal

    def _cloud_alpha(self, az: np.ndarray, el: np.ndarray, t_s: float, view_dir, view_radius: float):
        """Cloud opacity 0..1 at directions (az, el arrays), None if no cloud near the view."""
        if not len(self._puffs):
            return None
        p = self._puffs
        paz = p[:, 0] + math.radians(self.cfg.wind_deg_s) * t_s
        pel = p[:, 1]
        # puffs near the view only
        pc = np.stack([np.cos(pel) * np.sin(paz), np.cos(pel) * np.cos(paz), np.sin(pel)], axis=1)
        ang = np.arccos(np.clip(pc @ np.asarray(view_dir), -1.0, 1.0))
        near = ang < view_radius + 4.0 * p[:, 2]
        if not near.any():
            return None
        dens = np.zeros(az.shape, dtype=np.float64)
        ce = np.cos(el)
        for a0, e0, s, o in zip(paz[near], pel[near], p[near, 2], p[near, 3]):
            da = (az - a0 + math.pi) % (2 * math.pi) - math.pi
            dens += o * np.exp(-((da * ce) ** 2 + (el - e0) ** 2) / (2 * s * s))
        t = np.clip((dens - 0.35) / 0.5, 0.0, 1.0)
        return t * t * (3 - 2 * t)

    # -- one frame ---------------------------------------------------------------------------------
    def render(self, t_s: float, el_shaft_rad: float, az_shaft_rad: float, target_pos_enu_m,
               quat_wxyz=(1.0, 0.0, 0.0, 0.0), hfov_rad: float = math.radians(20.0), *,
               frame_counter: int = 0, el_rate_rad_s: float = 0.0, az_rate_rad_s: float = 0.0,
               target_vel_enu_mps=(0.0, 0.0, 0.0), zoom_pos: float = math.nan):
        """One frame at mid-exposure time t_s -> (BGR uint8 image, FrameTruth).

        target_pos_enu_m: the aircraft relative to the gimbal pivot (ENU, m);
        quat_wxyz: its attitude, body -> NED; hfov_rad: the true zoom FOV."""
        cfg, cam = self.cfg, self.camera
        W, H = cfg.width_px, cfg.height_px
        f_px = cam.focal_px(hfov_rad)
        axes = self._axes(el_shaft_rad, az_shaft_rad)
        rng = np.random.default_rng([self.seed, int(frame_counter) & 0xFFFFFFFF])
        # -- background on the grid -----------------------------------------------------------
        d = self._grid_dirs(axes, f_px)
        el = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
        az = np.arctan2(d[..., 0], d[..., 1])
        ph = self._ground_phase
        horizon = (0.012 * np.sin(7 * az + ph[0]) + 0.006 * np.sin(23 * az + ph[1])
                   + 0.004 * np.abs(np.sin(61 * az + ph[2])) + 0.003)
        ground = el < horizon
        tz = np.clip(el / 0.6, 0.0, 1.0)[..., None]
        sky = (1 - tz) * np.array([235.0, 222.0, 205.0]) + tz * np.array([205.0, 150.0, 95.0])
        tex = 0.75 + 0.25 * np.sin(40 * az + ph[3]) * np.sin(90 * el + ph[4]) \
            + 0.1 * np.sin(150 * az + 70 * el + ph[5])
        grd = tex[..., None] * np.array([55.0, 85.0, 80.0])
        bg = np.where(ground[..., None], grd, sky)
        view_radius = math.hypot(hfov_rad, cam.vfov_for_hfov(hfov_rad)) / 2
        alpha_g = self._cloud_alpha(az, el, t_s, axes[2], view_radius)
        if alpha_g is not None:
            alpha_g = np.where(ground, 0.0, alpha_g)
            shade = 215.0 + 25.0 * np.clip(el / 0.5, 0, 1)
            bg = bg * (1 - alpha_g[..., None]) + (alpha_g * shade)[..., None]
        sun_ang = None
        if cfg.sun:
            sun_ang = np.arccos(np.clip(d @ np.asarray(self._sun), -1.0, 1.0))
            glare = 200.0 * np.exp(-sun_ang / 0.05) + 60.0 * np.exp(-sun_ang / 0.35)
            if alpha_g is not None:
                glare = glare * (1 - 0.7 * alpha_g)
            bg = bg + glare[..., None]
        if cfg.exposure_gain != 1.0:
            bg = bg * cfg.exposure_gain
        img = cv2.resize(np.clip(bg, 0, 255).astype(np.uint8), (W, H), interpolation=cv2.INTER_LINEAR)
        alpha = (cv2.resize(alpha_g.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
                 if alpha_g is not None else None)
        distractors_uv: list = []
        kinds: list = []
        # -- the sun disc (behind clouds) ------------------------------------------------------------
        if cfg.sun:
            su, sv, sz = self._project(axes, np.asarray([self._sun]), f_px)
            r_px = math.radians(0.267) * f_px
            if sz[0] > 0 and -r_px < su[0] < W + r_px and -r_px < sv[0] < H + r_px:
                self._blend_disc(img, alpha, su[0], sv[0], r_px, (255.0, 255.0, 255.0))
                distractors_uv += [float(su[0]), float(sv[0])]
                kinds.append("sun")
        # -- the target -------------------------------------------------------------------------
        pos = np.asarray(target_pos_enu_m, dtype=float)
        vel = np.asarray(target_vel_enu_mps, dtype=float)
        rng_m = float(np.linalg.norm(pos))
        r_b2ned = quat_to_dcm(np.asarray(quat_wxyz, dtype=float))
        ned2enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        r_b2enu = ned2enu @ r_b2ned
        tu, tv, tz_ = self._project(axes, pos[None, :], f_px)
        if tz_[0] > 0:
            tgt_u, tgt_v = float(tu[0]), float(tv[0])
            c = axes @ pos
            ox, oy = math.atan2(c[0], c[2]), math.atan2(c[1], c[2])
        else:
            tgt_u = tgt_v = ox = oy = math.nan
        # image motion of the target over the exposure (gimbal rates and the target's motion)
        blur_vec = (0.0, 0.0)
        if cfg.exposure_s > 0 and tz_[0] > 0:
            h = cfg.exposure_s / 2
            a1 = self._axes(el_shaft_rad + el_rate_rad_s * h, az_shaft_rad + az_rate_rad_s * h)
            a0 = self._axes(el_shaft_rad - el_rate_rad_s * h, az_shaft_rad - az_rate_rad_s * h)
            u1, v1, _ = self._project(a1, (pos + vel * h)[None, :], f_px)
            u0, v0, _ = self._project(a0, (pos - vel * h)[None, :], f_px)
            blur_vec = (float(u1[0] - u0[0]), float(v1[0] - v0[0]))
            # far off the boresight the projection's slope is unbounded: cap the blur at
            # the frame's size (an uncapped one sized a mask of terabytes)
            bl = math.hypot(*blur_vec)
            if not bl <= W + H:
                sc = (W + H) / bl if math.isfinite(bl) and bl > 0 else 0.0
                blur_vec = (blur_vec[0] * sc, blur_vec[1] * sc)
        polys = [(p @ r_b2enu.T) + pos for p in self._model]
        truth_vis = self._draw_object(img, alpha, axes, f_px, polys, cfg.target_lum, blur_vec,
                                      behind_clouds=True, want_truth=True)
        # -- distractors ---------------------------------------------------------------------------
        if self._crossings and rng_m > 0:
            los = pos / rng_m
            right = np.cross(los, (0.0, 0.0, 1.0))
            nr = np.linalg.norm(right)
            right = right / nr if nr > 1e-9 else np.array([1.0, 0.0, 0.0])
            up = np.cross(right, los)
            for cr in self._crossings:
                tt = t_s - cr.t0
                if not 0.0 <= tt <= cr.dur:
                    continue
                x, y = cr.x0 + cr.vx * tt, cr.y0 + cr.vy * tt
                dvec = los + math.tan(x) * right + math.tan(y) * up
                cpos = dvec / np.linalg.norm(dvec) * cr.range_m
                ccu, ccv, ccz = self._project(axes, cpos[None, :], f_px)
                if not ccz[0] > 0:
                    continue
                if cr.kind == "bird":
                    flap = 0.55 + 0.45 * abs(math.sin(2 * math.pi * cr.flap_hz * t_s))
                    s = cr.span_m / 2
                    shape = np.array([(-s * flap, 0.25 * s * (1 - flap)), (0.0, -0.12 * s),
                                      (s * flap, 0.25 * s * (1 - flap)), (0.0, 0.1 * s)])
                    # in the plane across the line of sight, wings across its motion
                    hd = math.atan2(cr.vy, cr.vx)
                    ca, sa = math.cos(hd + math.pi / 2), math.sin(hd + math.pi / 2)
                    a = shape[:, 0] * ca - shape[:, 1] * sa
                    b = shape[:, 0] * sa + shape[:, 1] * ca
                    polys_c = [cpos + a[:, None] * right + b[:, None] * up]
                    lum, behind = 40.0, False
                else:
                    model = self._models.get(cr.span_m)
                    if model is None:
                        model = self._models[cr.span_m] = _aircraft_polygons(cr.span_m)
                    hd = math.atan2(cr.vx, cr.vy)
                    q = np.array([math.cos(hd / 2), 0.0, 0.0, math.sin(hd / 2)])
                    rb = ned2enu @ quat_to_dcm(q)
                    polys_c = [(p @ rb.T) + cpos for p in model]
                    lum, behind = 70.0, True
                if -50 < ccu[0] < W + 50 and -50 < ccv[0] < H + 50:
                    self._draw_object(img, alpha, axes, f_px, polys_c, lum, blur_vec,
                                      behind_clouds=behind, want_truth=False)
                    if -0.5 <= ccu[0] <= W - 0.5 and -0.5 <= ccv[0] <= H - 0.5:
                        distractors_uv += [float(ccu[0]), float(ccv[0])]
                        kinds.append(cr.kind)
        # -- sensor: noise, quantisation, the counter ----------------------------------------------
        if self._noise is not None:
            oy0, ox0 = int(rng.integers(0, 32)), int(rng.integers(0, 32))
            npos, nneg = self._noise
            out = cv2.subtract(cv2.add(img, npos[oy0:oy0 + H, ox0:ox0 + W]), nneg[oy0:oy0 + H, ox0:ox0 + W])
        else:
            out = img
        stamp_frame_counter(out, frame_counter)
        cu, cv_, area, size, hidden = truth_vis
        truth = FrameTruth(
            frame_counter=int(frame_counter), t_capture_s=float(t_s), width_px=W, height_px=H,
            fov_h_rad=float(hfov_rad), zoom_pos=float(zoom_pos), el_shaft_rad=float(el_shaft_rad),
            az_shaft_rad=float(az_shaft_rad), range_m=rng_m, target_u_px=tgt_u, target_v_px=tgt_v,
            target_offset_x_rad=ox, target_offset_y_rad=oy, centroid_u_px=cu, centroid_v_px=cv_,
            area_px=area, size_px=size, span_px=(f_px * cfg.wingspan_m / rng_m if rng_m > 0 else math.nan),
            hidden_fraction=hidden,
            in_frame=bool(math.isfinite(tgt_u) and cam.in_frame(tgt_u, tgt_v)),
            motion_blur_px=float(math.hypot(*blur_vec)), distractors_uv_px=distractors_uv,
            distractor_kinds=kinds)
        return out, truth

    # -- drawing helpers ------------------------------------------------------------------------------
    def _blend_disc(self, img, alpha, u, v, r_px, colour) -> None:
        H, W = img.shape[:2]
        x0, x1 = max(0, int(math.floor(u - r_px - 1))), min(W, int(math.ceil(u + r_px + 2)))
        y0, y1 = max(0, int(math.floor(v - r_px - 1))), min(H, int(math.ceil(v + r_px + 2)))
        if x0 >= x1 or y0 >= y1:
            return
        yy, xx = np.mgrid[y0:y1, x0:x1]
        cov = np.clip(r_px + 0.5 - np.hypot(xx - u, yy - v), 0.0, 1.0).astype(np.float32)
        if alpha is not None:
            cov *= 1 - alpha[y0:y1, x0:x1]
        roi = img[y0:y1, x0:x1].astype(np.float32)
        roi += cov[..., None] * (np.asarray(colour, np.float32) - roi)
        img[y0:y1, x0:x1] = np.clip(roi, 0, 255).astype(np.uint8)

    def _draw_object(self, img, alpha, axes, f_px, polys_enu, lum, blur_vec, *, behind_clouds: bool,
                     want_truth: bool):
        """Rasterise 3-D polygons (ENU, relative to the pivot) into img; with
        want_truth return (centroid_u, centroid_v, area, size, hidden_fraction)."""
        nan5 = (math.nan, math.nan, 0.0, 0.0, 1.0)
        H, W = img.shape[:2]
        projected = []
        for p in polys_enu:
            u, v, z = self._project(axes, p, f_px)
            if not np.all(z > 0):
                return nan5
            projected.append((u, v))
        us = np.concatenate([p[0] for p in projected])
        vs = np.concatenate([p[1] for p in projected])
        if not (np.all(np.isfinite(us)) and np.all(np.isfinite(vs))) or \
                us.max() - us.min() > 8 * W or vs.max() - vs.min() > 8 * H:
            return nan5          # not drawable (non-finite, or so close it is wider than 8 frames)
        bl = math.hypot(*blur_vec)
        pad = 2 + int(math.ceil(bl / 2))
        x0, x1 = int(math.floor(us.min())) - pad, int(math.ceil(us.max())) + pad + 1
        y0, y1 = int(math.floor(vs.min())) - pad, int(math.ceil(vs.max())) + pad + 1
        if x1 <= 0 or y1 <= 0 or x0 >= W or y0 >= H:
            return nan5 if want_truth else None
        w, h = x1 - x0, y1 - y0
        if w * h > 4 * W * H:           # absurdly close: clip the region to the frame
            x0, y0, x1, y1 = max(x0, -pad), max(y0, -pad), min(x1, W + pad), min(y1, H + pad)
            w, h = x1 - x0, y1 - y0
        ss = 4 if max(w, h) <= 160 else 2 if max(w, h) <= 640 else 1
        mask = np.zeros((h * ss, w * ss), np.uint8)
        sh = 4
        for u, v in projected:
            pts = np.stack([((u - x0 + 0.5) * ss - 0.5) * (1 << sh), ((v - y0 + 0.5) * ss - 0.5) * (1 << sh)],
                           axis=1)
            cv2.fillPoly(mask, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], 255,
                         lineType=cv2.LINE_8, shift=sh)
        cov = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0 if ss > 1 \
            else mask.astype(np.float32) / 255.0
        total = float(cov.sum())
        # the region inside the frame
        fx0, fy0, fx1, fy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        c_in = cov[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0]
        vis = c_in if alpha is None or not behind_clouds else c_in * (1 - alpha[fy0:fy1, fx0:fx1])
        result = None
        if want_truth:
            a = float(vis.sum())
            if a > 1e-6 and total > 0:
                yy, xx = np.mgrid[fy0:fy1, fx0:fx1]
                cu = float((vis * xx).sum() / a)
                cvv = float((vis * yy).sum() / a)
                on = vis > 0.25
                if on.any():
                    rows, cols = np.nonzero(on)
                    size = float(max(cols.max() - cols.min() + 1, rows.max() - rows.min() + 1))
                else:
                    size = 1.0
                result = (cu, cvv, a, size, float(min(max(1.0 - a / total, 0.0), 1.0)))
            else:
                result = nan5
        # motion blur of the drawn coverage
        if bl > 0.5:
            k = int(math.ceil(bl)) | 1
            k = max(k, 3)
            ker = np.zeros((k, k), np.float32)
            c0 = (k - 1) / 2
            p0 = (int(round((c0 - blur_vec[0] / 2) * 16)), int(round((c0 - blur_vec[1] / 2) * 16)))
            p1 = (int(round((c0 + blur_vec[0] / 2) * 16)), int(round((c0 + blur_vec[1] / 2) * 16)))
            cv2.line(ker, p0, p1, 1.0, 1, cv2.LINE_AA, 4)
            # the line's rasterisation is not point-symmetric about the kernel's
            # centre (its weight sat up to 0.67 px off it for a third of the
            # directions, shifting the drawn target off its truth centroid):
            # the blur of an exposure centred on the capture time is
            ker += ker[::-1, ::-1].copy()
            s = ker.sum()
            if s > 0:
                cov = cv2.filter2D(cov, -1, ker / s, borderType=cv2.BORDER_CONSTANT)
                c_in = cov[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0]
        draw = c_in if alpha is None or not behind_clouds else c_in * (1 - alpha[fy0:fy1, fx0:fx1])
        roi = img[fy0:fy1, fx0:fx1].astype(np.float32)
        roi += draw[..., None] * (np.float32(lum) - roi)
        img[fy0:fy1, fx0:fx1] = np.clip(roi, 0, 255).astype(np.uint8)
        return result

    # -- conveniences ----------------------------------------------------------------------------------
    def shafts_at(self, direction_enu) -> tuple:
        """(el_shaft_rad, az_shaft_rad) putting the camera's boresight on a direction."""
        return self.mount.direction_to_shafts(tuple(float(x) for x in direction_enu))
