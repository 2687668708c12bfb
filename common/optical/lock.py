"""The optical lock (pure core, no I/O): one decision per frame, detected or not.

`OpticalTracker.process(FrameIn)` runs the detector (common/optical/detect.py)
on the frame, in the window its prediction allows, and decides whether one
candidate is the aircraft. It never guesses: with no candidate, several
equally plausible ones, or one that fails a test, the answer is "no
detection" with a reason (docs/optical.md).

Geometry (common/camera.py): a candidate's pixel centroid -> its offset
from the camera boresight (x right, y up, rad) at the FOV of the capture
time -> its world direction through the mount model at the gimbal's
measured shaft angles at the capture time. Decisions are made on world
directions in a local tangent plane (d_east-ish = d_az cos(el), d_el), so
the gimbal's own motion between frames does not look like target motion.
Without gimbal feedback the tracker works in camera axes (as if the gimbal
stood still) and never uses the track prior.

The prediction (prior and gate):
  * locked, with a track prior: the track predicted to the capture time
    plus the optical-minus-track offset learned while locked (the GPS bias
    seen from the ground varies slowly, so this carries the target's motion
    from the track and its position from the camera);
  * locked, no track: the last detected direction advanced at the measured
    angular rate;
  * not locked, with a track: the track's direction, gated by its
    uncertainty plus `prior_bias_rad` (the GPS bias allowance);
  * nothing: the whole frame.
The gate starts at `gate_sigma` predicted sigmas (at least `min_gate_px`),
widens at `widen_rate_rad_s` with the time since the last detection up to
`max_gate_rad`, and narrows again at the next confirmed detection.

Lock states: searching (no lock, nothing remembered), tracking (detected
this frame or in the last `hold_s`), coasting (locked, missed up to
`coast_s`), lost (the lock has gone; the remembered offset still centres a
widening gate until `memory_s`, then searching). Taking the lock needs
`acquire_frames` consecutive detections of one candidate that stay
consistent (with the track: a constant offset from it; without: a smooth
path) and no competitor; reacquiring inside the remembered gate needs
`reacquire_frames`.

Distractor tests on every candidate: below `min_elevation_rad` (horizon,
ground), touching a saturated region (the sun, glare), truncated by the
frame edge, a size far from the expected one (the wingspan at the track's
range, or the locked size: a bird merging into the blob makes it jump),
extreme elongation (cloud edges), polarity other than the lock's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from common.camera import CameraModel, direction_from_offset, offset_of_direction
from common.optical.detect import (Blob, Detector, DetectorParams, appearance_of, frame_problem,
                                   match_appearance, match_appearance_robust, unexplained_px)
from common.optical.error_model import ErrorModel
from common.params import declared, param
from common.pointing.mount import MountModel, wrap_pi

NAN = math.nan

STATES = ("searching", "tracking", "coasting", "lost")
PSF_PX = 3.0              # what blur and the thresholds add to a blob's size (px), about
PSF_SQRT_AREA_PX = 1.5    # ... and to the square root of its area
PATH_RATE_SPAN_S = 0.3    # a carried split's rate: the line through the path's positions this recent ...
ALONE_AREAS_N = 9         # looks taken with nothing near kept for the look-growth guard (their median)
PATH_RATE_MIN_S = 0.1     # ... spanning at least this long (a split's 0.1-0.4 px over one frame is several px/s)


@declared
@dataclass(frozen=True)
class LockParams:
    gate_sigma: float = param(5.0, 2.0, 20.0, "sigma",
        "gate radius in predicted sigmas while locked", live=True)
    min_gate_px: float = param(3.0, 2.0, 200.0, "px", "smallest gate radius", live=True)
    max_gate_rad: float = param(0.15, 0.005, 1.0, "rad",
        "largest gate radius after a loss", live=True)
    widen_rate_rad_s: float = param(0.02, 0.0, 1.0, "rad/s",
        "gate growth per second since the last detection", live=True)
    prior_bias_rad: float = param(0.07, 0.0, 0.5, "rad",
        "GPS bias allowance of the track prior before the lock", live=True)
    max_rate_rad_s: float = param(0.3, 0.0, 3.0, "rad/s",
        "largest target angular rate a new candidate may have (no track)", live=True)
    min_sharpness: float = param(0.4, 0.0, 2.0, "",
        "blobs softer than this are cloud gaps, not aircraft", live=True)
    min_acquire_snr: float = param(10.0, 3.0, 100.0, "sigma",
        "contrast a candidate needs to start a lock (tracking may go lower)", live=True)
    rate_sigma_rad_s: float = param(0.03, 0.0, 1.0, "rad/s",
        "unmodelled target angular rate (prediction growth, no track)", live=True)
    bias_rate_sigma_rad_s: float = param(0.006, 0.0, 1.0, "rad/s",
        "drift of the optical-minus-track offset (prediction growth)", live=True)
    path_horizon_s: float = param(0.3, 0.0, 5.0, "s",
        "while locked, a gap up to this long is bridged by the target's own path", live=True)
    path_rate_sigma_rad_s: float = param(0.01, 0.0, 1.0, "rad/s",
        "rate uncertainty of the target's own path", live=True)
    coast_s: float = param(1.0, 0.0, 10.0, "s",
        "locked without a detection before the lock counts as lost", live=True)
    hold_s: float = param(0.25, 0.0, 2.0, "s",
        "a miss shorter than this keeps the state 'tracking'", live=True)
    memory_s: float = param(20.0, 0.0, 120.0, "s",
        "the lost target's offset is remembered this long", live=True)
    acquire_frames: int = param(3, 1, 50, "frames",
        "consistent detections to take the lock", "int", live=True)
    sole_acquire_frames: int = param(1, 1, 50, "frames",
        "detections to take the lock when one compact blob of the expected size is alone in the track prior's gate", "int", live=True)
    sole_max_elongation: float = param(2.5, 1.0, 100.0, "",
        "a sole blob more elongated than this (a bird's wings) waits for acquire_frames", live=True)
    sole_size_ratio: float = param(1.8, 1.0, 20.0, "",
        "a sole blob's size vs the wingspan at the track's range, either way", live=True)
    reacquire_frames: int = param(2, 1, 50, "frames",
        "consistent detections to retake it in the remembered gate", "int", live=True)
    assoc_px: float = param(4.0, 0.5, 50.0, "px",
        "frame-to-frame consistency of a candidate (plus 0.3 x its size)", live=True)
    ambiguity_ratio: float = param(2.5, 1.0, 10.0, "",
        "the runner-up must be this much farther than the best", live=True)
    size_ratio_max: float = param(4.0, 1.2, 20.0, "",
        "candidate size vs expected size, either way", live=True)
    size_jump_max: float = param(1.4, 1.1, 10.0, "",
        "candidate size vs the locked size, either way", live=True)
    area_jump_max: float = param(1.3, 1.1, 10.0, "",
        "candidate area above the locked area (a bird merging into it)", live=True)
    max_elongation: float = param(14.0, 1.0, 100.0, "",
        "blobs more elongated than this are edges, not aircraft", live=True)
    max_bg_range_ratio: float = param(1.0, 0.1, 100.0, "",
        "background spread around a blob vs its contrast (cloud edge)", live=True)
    min_elevation_rad: float = param(0.01, -0.5, 0.5, "rad",
        "candidates below this elevation are horizon/ground", live=True)
    wingspan_m: float = param(2.0, 0.1, 50.0, "m",
        "the target's span (expected apparent size)", live=True)
    max_offset_drift_mps: float = param(3.0, 0.1, 100.0, "m/s",
        "the optical-minus-track offset (m at the track's range) may drift this fast; faster: the lock is on something else", live=True)
    time_sigma_s: float = param(0.002, 0.0, 0.2, "s",
        "capture-time uncertainty (times the gimbal rate into sigma)", live=True)
    split_max_mismatch: float = param(0.85, 0.0, 1.0, "",
        "a merged blob is split at the target's last appearance only if it matches this well (SSD / its energy)", live=True)
    split_max_hidden: float = param(0.5, 0.0, 1.0, "",
        "a split is reported only if the look matches this well (SSD / its energy): worse is the target mostly hidden", live=True)
    merge_area_ratio: float = param(1.2, 1.05, 5.0, "",
        "while locked, a blob this much larger (support, plus 4 px) than the locked area has merged with something", live=True)
    split_radius_px: float = param(1.0, 0.5, 50.0, "px",
        "the split searches at least this far from the prediction (3 predicted sigmas, at most a quarter of the target)", live=True)
    pull_max_px: float = param(1.0, 0.1, 20.0, "px",
        "a blob's centroid farther than this from the target's matched appearance is pulled by something merged into it", live=True)
    attach_margin_px: int = param(6, 0, 100, "px",
        "darkening the target's look cannot explain counts this far around the blob's box", "int", live=True)
    attach_search: float = param(0.3, 0.0, 1.0, "",
        "the look is placed within this fraction of its size (at least 2 px) of the blob's centroid to explain it", live=True)
    robust_min_px: float = param(12.0, 0.0, 1000.0, "px",
        "from this look size up the attach test and the robust pull test run (a few-pixel look: the plain SSD pull test)", live=True)
    pull_near_px: float = param(0.25, 0.1, 20.0, "px",
        "pull_max_px while something darker than the target's look is beside it on its path", live=True)
    split_sigma_factor: float = param(1.5, 1.0, 10.0, "",
        "sigma of a split detection vs a clean one", live=True)
    split_max_s: float = param(0.25, 0.0, 5.0, "s",
        "splits are tried up to this long after the last clean detection or position-carrying split", live=True)
    split_refresh_mismatch: float = param(0.5, 0.0, 1.0, "",
        "a split matching this well (and leaving out at most split_refresh_excluded) carries the lock's position on", live=True)
    split_refresh_excluded: float = param(0.2, 0.0, 1.0, "",
        "share of the target's look a position-carrying split may leave out", live=True)
    split_max_excluded: float = param(0.5, 0.0, 1.0, "",
        "a split may leave out at most this share of the target's look (covered by what merged with it)", live=True)
    clean_support_ratio: float = param(0.85, 0.0, 1.0, "",
        "a blob with less support than this x the locked area is partly hidden: it does not refresh the target's look", live=True)
    clean_max_bg_ratio: float = param(0.5, 0.0, 100.0, "",
        "a blob whose background spread is above this x its contrast (a cloud's edge beside it) does not refresh the target's look", live=True)
    look_growth_max: float = param(1.3, 1.0, 10.0, "",
        "after a merge, a blob whose core area is above this x the median core of the looks taken with nothing near (+ 2 px; range- and zoom-scaled) does not refresh the look: something is in it", live=True)
    attach_min_px: int = param(8, 1, 1000, "px",
        "pixels darker than the target's look beside it that make a blob 'merged' (something touches the target)", "int", live=True)
    thin_kernel_ratio: float = param(0.3, 0.2, 2.0, "",
        "the thin second look's closing width vs the expected size (+ 8 px): just wider than the target's thickness", live=True)
    thin_sigma_factor: float = param(2.0, 1.0, 10.0, "",
        "sigma of a detection by the thin second look vs a clean one (the cloud gap's remains bias its centroid)", live=True)


@dataclass(slots=True)
class FrameIn:
    """One frame and what was known at its capture time."""

    t_ns: int
    frame_counter: int
    gray: np.ndarray
    az_shaft_rad: float = NAN      # interpolated measured shafts at t_ns (NaN: unknown)
    el_shaft_rad: float = NAN
    az_rate_rad_s: float = 0.0
    el_rate_rad_s: float = 0.0
    hfov_rad: float = NAN          # FOV at t_ns (NaN: unknown)
    zoom_pos: int = -1
    zooming: bool = False
    fov_rel_sigma: float = 0.0     # relative FOV uncertainty (while zooming)
    prior: object = None           # common.optical.prior.TrackPrior or None


@dataclass(slots=True)
class FrameOut:
    """The decision, in the fields of optical/detection, plus what a preview draws."""

    frame_counter: int
    t_ns: int
    found: bool = False
    centroid_x_px: float = NAN
    centroid_y_px: float = NAN
    size_px: float = NAN
    az_shaft_rad: float = NAN
    el_shaft_rad: float = NAN
    offset_x_rad: float = NAN
    offset_y_rad: float = NAN
    sigma_x_rad: float = NAN
    sigma_y_rad: float = NAN
    confidence: float = 0.0
    lock_state: str = "searching"
    zoom_pos: int = -1
    fov_h_rad: float = NAN
    fov_v_rad: float = NAN
    zooming: bool = False
    reason: str = ""
    track_seq: int = -1
    pred_x_px: float = NAN
    pred_y_px: float = NAN
    gate_px: float = NAN
    bbox: tuple = ()
    n_candidates: int = 0
    snr: float = NAN               # the chosen blob's peak contrast in noise sigmas
    sigma_px: float = NAN          # the error model's centroid 1-sigma (px), before the angle terms
    rejected: dict = field(default_factory=dict)


def _az_el(d) -> tuple:
    return math.atan2(d[0], d[1]), math.atan2(d[2], math.hypot(d[0], d[1]))


def _tangent(a: tuple, b: tuple) -> tuple:
    """(az, el) a minus (az, el) b as small angles (d_az cos el, d_el)."""
    return wrap_pi(a[0] - b[0]) * math.cos(0.5 * (a[1] + b[1])), a[1] - b[1]


def _add_tangent(b: tuple, t: tuple) -> tuple:
    c = math.cos(b[1] + 0.5 * t[1])
    return b[0] + (t[0] / c if abs(c) > 1e-6 else 0.0), b[1] + t[1]


def _dir_of(az_el: tuple) -> tuple:
    ce = math.cos(az_el[1])
    return ce * math.sin(az_el[0]), ce * math.cos(az_el[0]), math.sin(az_el[1])


def _without_separate(res, b, polarity: int, box: tuple, min_support_px: int = 8):
    """The frame's residual with what does not touch the blob left out: the
    support-level (k_sigma_low) connected components inside `box` (full-frame,
    end exclusive) of the other blobs the detector kept, with no pixel inside
    the blob's own box, are set to the median (a bird beside the target, a
    blob of its own, is not attached to it, and its pixels must not make the
    target "merged"). What reaches into the blob's box stays (a bird
    touching it), and so does what is no kept blob (a fragment the detector
    swallowed: a bird's wing beside a large target). -> res itself when nothing is left out, else a
    shallow copy with that residual window copied."""
    r = res.residual.get(polarity)
    if r is None or not res.roi:
        return res
    img, med = r
    x0, y0 = res.roi[0], res.roi[1]
    H, W = img.shape
    wx0, wy0 = max(box[0] - x0, 0), max(box[1] - y0, 0)
    wx1, wy1 = min(box[2] - x0, W), min(box[3] - y0, H)
    if wx1 - wx0 < 2 or wy1 - wy0 < 2:
        return res
    # the other kept blobs whose box reaches into the window (none: nothing
    # to leave out, and the labelling below is not needed)
    near = [o for o in res.blobs if o is not b and o.polarity == polarity and o.support_px >= min_support_px
            and o.bbox[2] > x0 + wx0 and o.bbox[0] < x0 + wx1 and o.bbox[3] > y0 + wy0 and o.bbox[1] < y0 + wy1]
    if not near:
        return res
    sub = img[wy0:wy1, wx0:wx1]
    on = (sub.astype(np.float32) - med > res.support_dn).astype(np.uint8)
    n, lab = cv2.connectedComponents(on, connectivity=8)
    if n <= 2:
        return res
    bx0, by0 = max(b.bbox[0] - x0 - wx0, 0), max(b.bbox[1] - y0 - wy0, 0)
    bx1, by1 = b.bbox[2] - x0 - wx0, b.bbox[3] - y0 - wy0
    own = np.unique(lab[by0:by1, bx0:bx1]) if bx1 > bx0 and by1 > by0 else np.zeros(1, lab.dtype)
    # only the components of the other blobs the detector kept (a fragment it
    # swallowed, a bird's wing beside a large target, is no blob of its own)
    others = set()
    for o in near:          # (a noise speck at the threshold, under min_support_px, is no bird: left as it is)
        ox0, oy0 = max(o.bbox[0] - x0 - wx0, 0), max(o.bbox[1] - y0 - wy0, 0)
        ox1, oy1 = min(o.bbox[2] - x0 - wx0, lab.shape[1]), min(o.bbox[3] - y0 - wy0, lab.shape[0])
        if ox1 > ox0 and oy1 > oy0:
            others.update(int(v) for v in np.unique(lab[oy0:oy1, ox0:ox1]))
    others.discard(0)
    others.difference_update(int(v) for v in own)
    if not others:
        return res
    sep = np.isin(lab, list(others))
    if not sep.any():
        return res
    img2 = img.copy()
    img2[wy0:wy1, wx0:wx1][sep] = int(med)
    return replace(res, residual={**res.residual, polarity: (img2, med)})


class _Tentative:
    __slots__ = ("key", "size", "n", "t_ns", "pol", "first_key", "t_first_ns", "cand", "vel")

    def __init__(self, key, size, t_ns, pol):
        self.key = key
        self.first_key = key
        self.size = size
        self.n = 1
        self.t_ns = t_ns
        self.t_first_ns = t_ns
        self.pol = pol
        self.cand = None
        self.vel = (0.0, 0.0)


class OpticalTracker:
    """Per video source: the detector and the lock."""

    def __init__(self, camera: CameraModel, mount: MountModel | None = None,
                 params: LockParams | None = None, detector: DetectorParams | None = None,
                 error_model: ErrorModel | None = None):
        self.camera = camera
        self.mount = mount or MountModel()
        self.params = params or LockParams()
        self.detector = Detector(detector)
        self.error_model = error_model or ErrorModel.load()
        self.state = "searching"
        self.counts: dict = {}
        self._reset_memory()
        self._mode = None

    # -- state ----------------------------------------------------------------
    def _reset_memory(self) -> None:
        self._locked = False
        self._last = None            # (az, el) of the last detection (world or camera frame)
        self._rate = (0.0, 0.0)      # tangent rate, rad/s
        self._bias = None            # optical minus track prior (tangent), or None
        # the locked apparent size and sqrt(area) without the blur every blob
        # has (PSF_PX, PSF_SQRT_AREA_PX), in rad: zoom- and range-scalable
        self._size_rad = NAN
        self._area_sr = NAN          # (sqrt(area) - PSF_SQRT_AREA_PX) / f, rad
        self._range_m = NAN          # the track range the offset and sizes above are for
        self._out_of_cloud = set()
        self._app_area_px = 0          # the look's core area (px)
        self._alone_areas = []         # (core area px, f_px, range m) of the last looks taken with nothing near
        self._t_cloud_exit_ns = 0      # the lock last retaken out of a cloud by the look
        self._last_support = None    # (support px, track range m or NaN, f_px, area px) of the last accepted blob
        self._pol = 0
        self._sigma = NAN            # last measurement's 1-sigma (rad)
        self._innov2 = {}            # predictor -> mean square error per axis while locked (rad^2)
        self._pred_opt = self._pred_prior = None
        self._which = None           # the predictor this frame gates on: "opt" | "prior" | None
        self._t_rival_ns = 0         # when a second candidate was last in the gate while locked
        self._bias_hist: list = []
        self._t_last_ns = 0
        self._tent: list = []
        self._app = None             # the locked target's last clean appearance (detect.Appearance)
        self._app_range_m = NAN      # the track range it was seen at (NaN: no track)
        self._frame = None           # (detector result, f_px, out, split radius) while deciding
        self._pull = False           # this frame's blob was pulled off the target's appearance
        self._thin = {}              # id(blob) -> its detector result, for the thin second look's blobs
        self._t_now_ns = 0
        self._f_now = NAN            # this frame's focal length (px)
        self._t_merge_ns = 0         # when a blob was last found merged (or split)
        self._t_beside_ns = 0        # when a blob of its own was last left out beside it
        self._robust_memo = None     # (res, look, key, answer) of this frame's last robust match (_robust_match)
        self._sole = False           # this frame's only candidate is alone in the prior's gate (sole_*)
        self._prior_prev = None      # (t_ns, az_el) of the previous frame's track prior
        self._pred_sigma = NAN       # this frame's predictor miss RMS per axis (rad)
        self._prior_rate = (0.0, 0.0)  # the track prior's angular rate (tangent, rad/s): a new lock's path
        self._t_clean_ns = 0         # the last clean (lock-updating) detection's time
        self._path_hist: list = []   # (t_ns, az_el) of the last PATH_RATE_SPAN_S of clean detections and carried splits

    def _count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    # -- one frame --------------------------------------------------------------
    def process(self, fr: FrameIn) -> FrameOut:
        p = self.params
        cam = self.camera
        out = FrameOut(frame_counter=fr.frame_counter, t_ns=fr.t_ns, zoom_pos=fr.zoom_pos,
                       zooming=fr.zooming)
        have_shafts = math.isfinite(fr.az_shaft_rad) and math.isfinite(fr.el_shaft_rad)
        mode = "world" if have_shafts else "camera"
        if mode != self._mode:
            if self._mode is not None:
                self._reset_memory()
                self.state = "searching"
            self._mode = mode
        if have_shafts:
            out.az_shaft_rad, out.el_shaft_rad = fr.az_shaft_rad, fr.el_shaft_rad
        az_s, el_s = (fr.az_shaft_rad, fr.el_shaft_rad) if have_shafts else (0.0, 0.0)
        mount = self.mount if have_shafts else None
        prior = fr.prior if have_shafts else None
        hfov = fr.hfov_rad
        self._age_state(fr.t_ns)
        self._t_now_ns = fr.t_ns
        problem = frame_problem(fr.gray, cam.width_px, cam.height_px, self.detector.params.saturation_dn)
        if not problem and not (math.isfinite(hfov) and 0.0 < hfov < math.pi):
            problem = "no_fov"
        if problem:
            self._count(problem)
            out.reason = problem
            out.lock_state = self.state
            return out
        out.fov_h_rad = hfov
        out.fov_v_rad = cam.vfov_for_hfov(hfov)
        f_px = cam.focal_px(hfov)
        self._f_now = f_px
        t = fr.t_ns
        dt_last = (t - self._t_last_ns) * 1e-9 if self._t_last_ns else math.inf

        # ---- the prediction and its gate -----------------------------------
        pred = None
        rate_sigma = p.rate_sigma_rad_s
        if prior is not None:
            out.track_seq = prior.track_seq
            prior_ae = _az_el(prior.direction_enu)
            # the track's own angular rate: the lock starts at it (a fast
            # crossing moves many pixels a frame)
            pp = self._prior_prev
            vel = getattr(prior, "vel_enu_mps", (NAN, NAN, NAN))
            if all(math.isfinite(c) for c in vel):
                # from the track's velocity: no frame-to-frame position noise
                # (0.3 m of it at 300 m is 2-3 px a frame at 25 fps)
                dt_v = 0.1
                ahead = _az_el(tuple(a + dt_v * b for a, b in zip(prior.pos_enu_m, vel)))
                tp = _tangent(ahead, prior_ae)
                self._prior_rate = (tp[0] / dt_v, tp[1] / dt_v)
            elif pp is not None and 0 < t - pp[0] <= 500_000_000:
                dtp = (t - pp[0]) * 1e-9
                tp = _tangent(prior_ae, pp[1])
                self._prior_rate = (tp[0] / dtp, tp[1] / dtp)
            else:
                self._prior_rate = (0.0, 0.0)
            self._prior_prev = (t, prior_ae)
        # two predictors of a remembered target: its own path (last detection
        # at its angular rate: best over short gaps) and the track plus the
        # learned offset (carries the motion through long gaps)
        self._pred_opt = self._pred_prior = None
        if self._last is not None and math.isfinite(dt_last):
            self._pred_opt = _add_tangent(self._last, (self._rate[0] * dt_last, self._rate[1] * dt_last))
        if prior is not None and self._last is not None:
            self._rescale(prior.range_m)
        if self._last is not None and self._bias is not None and prior is not None:
            self._pred_prior = _add_tangent(prior_ae, self._bias)
        which = None
        if self._pred_opt is not None and self._locked and dt_last <= p.path_horizon_s:
            which, pred, rate_sigma = "opt", self._pred_opt, p.path_rate_sigma_rad_s
        elif self._pred_prior is not None:
            which, pred, rate_sigma = "prior", self._pred_prior, p.bias_rate_sigma_rad_s
        elif self._pred_opt is not None:
            which, pred = "opt", self._pred_opt
        self._which = which
        if pred is not None:
            i2 = self._innov2.get(which, NAN)
            sig = math.sqrt((self._sigma if math.isfinite(self._sigma) else 2.0 / f_px) ** 2
                            + (i2 if math.isfinite(i2) else (2.0 / f_px) ** 2)
                            + (rate_sigma * min(dt_last, 5.0)) ** 2)
            # the predictor's own miss RMS while locked, growing with the time
            # since the last clean detection (how far a split may deviate)
            self._pred_sigma = math.sqrt(i2) * (1.0 + min(dt_last, 5.0) / 0.1) if math.isfinite(i2) else sig
            gate = max(p.gate_sigma * sig, p.min_gate_px / f_px)
            if not self.state == "tracking":
                gate += p.widen_rate_rad_s * max(dt_last - p.hold_s, 0.0)
            gate = min(gate, p.max_gate_rad)
        elif prior is not None:
            pred = prior_ae
            gate = min(p.prior_bias_rad + 3.0 * prior.sigma_pos_m / prior.range_m, 1.0)
        else:
            gate = math.inf
        exp_size = NAN
        size_ratio = p.size_ratio_max        # against the wingspan at the track's range
        if math.isfinite(self._size_rad):    # against the size it had when locked: tighter
            exp_size = self._size_rad * f_px + PSF_PX
            size_ratio = min(p.size_ratio_max, p.size_jump_max + 0.2)
        elif prior is not None:
            exp_size = p.wingspan_m / prior.range_m * f_px
        roi = None
        if pred is not None:
            ox, oy = offset_of_direction(az_s, el_s, _dir_of(pred), mount)
            if math.isfinite(ox):
                u, v = cam.pixel_of_offset(ox, oy, hfov)
                out.pred_x_px, out.pred_y_px = float(u), float(v)
                out.gate_px = gate * f_px
                half = gate * f_px + (2.0 * exp_size if math.isfinite(exp_size) else 48.0) + 8.0
                if half < 0.5 * max(cam.width_px, cam.height_px):
                    roi = (int(u - half), int(v - half), int(u + half) + 1, int(v + half) + 1)
                    if roi[2] <= 0 or roi[3] <= 0 or roi[0] >= cam.width_px or roi[1] >= cam.height_px:
                        roi = "outside"

        if roi == "outside":
            blobs = []
        else:
            res = self.detector.detect(fr.gray, roi=roi, size_hint_px=exp_size)
            blobs = res.blobs
        out.n_candidates = len(blobs)

        # ---- per-candidate tests -------------------------------------------
        cands = []   # (dist_rad or nan, blob, az_el, ox, oy)
        rej = out.rejected
        n_near = 0   # objects inside the gate, whatever their tests said
        big = []     # blobs refused as too large for the remembered target
        ctx = (az_s, el_s, mount, hfov, have_shafts, pred, gate, exp_size, size_ratio)
        self._out_of_cloud = set()     # ids of blobs taken back from `cloud_edge` by the look
        for b in blobs:
            why, near, c = self._test_blob(b, ctx)
            if why == "cloud_edge" and self._look_out_of_cloud(res, b, c[0], gate):
                why, near, c = self._test_blob(b, ctx, look_matched=True)
                self._out_of_cloud.add(id(b))
            n_near += near
            if why:
                rej[why] = rej.get(why, 0) + 1
                if why in ("size", "soft", "cloud_edge", "edge") and b.size_px > exp_size * size_ratio + 3.0:
                    big.append((b, near))
                continue
            cands.append(c)
        self._thin = {}
        self._pull = False
        self._frame = None if roi == "outside" or self._app is None else \
            (res, f_px, out, self._split_radius_px(f_px, gate * f_px))
        self._sole = self._sole_of(cands, n_near, prior, exp_size)
        choice, reason = self._decide(cands, t, prior, f_px, pred, gate, dt_last)
        self._frame = None
        if choice is None:
            if not reason:
                reason = ("no_candidate" if not blobs else
                          max(rej, key=rej.get) if rej else "no_candidate")
            split = None
            if reason in ("merged", "size_jump") and self._locked:
                self._t_merge_ns = t
            if self._locked and reason in ("merged", "size_jump") and cands:
                # the nearest candidate refused as far larger than the target
                # (not only pulled: a bird beside it) is looked into too
                b = min(cands, key=lambda c: c[0])[1]
                area = self._area_ref_px(f_px)
                if b.size_px > (self._size_rad * f_px + PSF_PX) * p.size_jump_max + 3.0 \
                        or b.support_px > p.merge_area_ratio * area + 4.0:
                    big.append((b, 1))
            if (not cands or self._locked and reason in ("merged", "size_jump")) and big and roi != "outside" \
                    and pred is not None and math.isfinite(self._size_rad) and math.isfinite(out.pred_x_px):
                # no candidate, or only one far too large, where the
                # remembered target should be: look inside it again (thin)
                thin = []
                n_near += self._thin_look(fr.gray, big, out, exp_size, gate * f_px, ctx, thin, rej)
                if thin:
                    self._frame = None if self._app is None else \
                        (res, f_px, out, self._split_radius_px(f_px, gate * f_px))
                    self._sole = self._sole_of(thin, n_near, prior, exp_size)
                    split, r2 = self._decide(thin, t, prior, f_px, pred, gate, dt_last, thin=True)
                    self._frame = None
                    if split is not None:
                        out.reason = "thin"
                    elif r2:
                        reason = r2
            if split is None and reason in ("size_jump", "merged", "gated", "size") and roi != "outside":
                split = self._split(res, blobs, out, f_px, hfov, az_s, el_s, mount, pred, gate)
            if split is None:
                out.reason = reason
                self._count("no_detection")
                out.lock_state = self.state
                return out
            choice = split
            if out.reason in ("split", "thin"):
                self._count(out.reason)
        elif self._locked and self.state == "tracking" and roi != "outside" \
                and not choice[1].support_px < p.clean_support_ratio * self._area_ref_px(f_px) \
                and not choice[1].bg_range_dn > p.clean_max_bg_ratio * choice[1].peak_dn \
                and not self._grown_past_look(choice[1], blobs, f_px):
            # the look is refreshed on clean frames only: a blob smaller than
            # the locked area, or on a spread background (a cloud's edge
            # beside it), is partly hidden (going into or coming out of a
            # cloud), and the target coming out must match its whole look
            b0 = choice[1]
            # (a separate blob beside it, a bird within the look's pad, is
            # left out: the look is the target's own)
            mg = max(p.attach_margin_px, 4)
            app = appearance_of(_without_separate(res, b0, b0.polarity, (b0.bbox[0] - mg, b0.bbox[1] - mg,
                                                                        b0.bbox[2] + mg, b0.bbox[3] + mg),
                                                  p.attach_min_px), b0, f_px)
            if app is not None:
                self._app = app
                self._app_range_m = self._range_m
                self._app_area_px = b0.area_px
                if not self._something_near(b0, blobs):
                    self._alone_areas.append((b0.area_px, f_px, self._range_m))
                    del self._alone_areas[:-ALONE_AREAS_N]

        dist, b, ae, ox, oy = choice
        sig_px = self.error_model.sigma_px(b.size_px, b.snr)
        if out.reason == "split":
            sig_px *= p.split_sigma_factor
        elif out.reason == "thin":
            sig_px *= p.thin_sigma_factor
        s_x = math.hypot(sig_px / f_px, fr.fov_rel_sigma * abs(ox),
                         fr.az_rate_rad_s * math.cos(fr.el_shaft_rad if have_shafts else 0.0) * p.time_sigma_s)
        s_y = math.hypot(sig_px / f_px, fr.fov_rel_sigma * abs(oy), fr.el_rate_rad_s * p.time_sigma_s)
        self._sigma = math.hypot(s_x, s_y) / math.sqrt(2.0)
        out.found = True
        out.centroid_x_px, out.centroid_y_px, out.size_px = b.x_px, b.y_px, b.size_px
        out.offset_x_rad, out.offset_y_rad = ox, oy
        out.sigma_x_rad, out.sigma_y_rad = s_x, s_y
        margin = 1.0 if not math.isfinite(dist) or not math.isfinite(gate) else max(0.0, 1.0 - dist / gate)
        out.confidence = float(min(1.0, 0.5 + 0.5 * min(1.0, b.snr / 20.0)) * (0.6 + 0.4 * margin))
        out.bbox = b.bbox
        out.snr = b.snr
        out.sigma_px = sig_px
        out.lock_state = self.state
        self._count("found")
        return out

    def _grown_past_look(self, b, blobs, f_px: float) -> bool:
        """With something near the blob (another blob within the attach
        margin, a merge in the last second, a blob beside it a moment ago),
        its core (area above k_sigma) is larger than the core of the last
        look taken with nothing near (range- and zoom-scaled) by
        look_growth_max (+ 2 px): something is joining it (a second aircraft
        closing in or leaving over a few frames). Such a blob must not
        become the look: a look refreshed from it explains what joined, and
        the attach and pull tests then let the next, more merged blob
        through (640x360 `second` seed 0: the look's core grew 42 -> 71 px
        with the other aircraft in it, then 40 frames of splits 1.2-1.6 px
        off). The core, not the support: a small target's support varies by
        30 % frame to frame at the low threshold's fringe. Against the looks
        with nothing near, not the last look (20 % a frame ratchets), and
        their median, not the last (its core varies by 20 %: 37-50 px on
        640x360 `birds` seed 1).
        Nothing near: the look is refreshed (a target alone growing fast
        with range, 1280x720 `sizes`)."""
        if not self._alone_areas or not self._merged_lately():
            return False
        scaled = []
        for area, f0, r0 in self._alone_areas:
            k = f_px / f0
            if math.isfinite(r0) and math.isfinite(self._range_m) and self._range_m > 0:
                k *= r0 / self._range_m
            elif math.isfinite(r0) != math.isfinite(self._range_m):
                continue
            scaled.append(area * k * k)
        return bool(scaled) and b.area_px > self.params.look_growth_max * float(np.median(scaled)) + 2.0

    def _sole_of(self, cands, n_near, prior, exp_size) -> bool:
        """One compact candidate of the expected size alone in the track
        prior's gate (sole_* parameters)."""
        p = self.params
        if not (len(cands) == 1 and n_near == 1 and prior is not None and math.isfinite(exp_size)):
            return False
        b = cands[0][1]
        return bool(b.snr >= p.min_acquire_snr and b.elongation <= p.sole_max_elongation
                    and exp_size / p.sole_size_ratio - 2.0 <= b.size_px <= exp_size * p.sole_size_ratio + 3.0)

    def _emerging(self, b, f_px: float) -> bool:
        """The lock was retaken out of a cloud (_look_out_of_cloud) in the
        last second and this blob is still partly hidden (support below
        clean_support_ratio x the locked area): the target growing back to
        its size. Its visible centroid is not its whole look's (1280x720
        `clouds` seed 2, 48-36 % hidden: 0.8 px apart), so the pull test
        does not apply, and it teaches no size."""
        return bool(self._t_cloud_exit_ns and (self._t_now_ns - self._t_cloud_exit_ns) * 1e-9 <= 1.0
                    and b.support_px < self.params.clean_support_ratio * self._area_ref_px(f_px))

    def _look_out_of_cloud(self, res, b, dist: float, gate: float) -> bool:
        """A blob refused as a cloud edge while the lock coasts (the target
        went behind a cloud: the cloud tests are back on) is the target
        coming out of it if it is in the gate and the target's stored look
        matches it there (_looks_like_target: a cloud's notch does not).
        640x360 `clouds` seed 2: the target 28-39 % hidden out of a cloud
        edge, 2 frames refused as `cloud_edge` before it was clear of it."""
        return bool(self._locked and self.state == "coasting" and self._app is not None
                    and math.isfinite(dist) and dist <= gate and self._looks_like_target(res, b))

    def _test_blob(self, b, ctx, thin: bool = False, look_matched: bool = False) -> tuple:
        """The candidate tests (docs/optical.md) on one blob -> (why refused
        or "", 1 if it is an object inside the gate, (dist, blob, az_el, ox, oy)).
        thin: found by the thin second look inside a larger blob, where the
        background's spread is the cloud gap the target sits in: no
        background-spread test (its test against a cloud's remains is the
        target's look, _looks_like_target)."""
        p = self.params
        az_s, el_s, mount, hfov, have_shafts, pred, gate, exp_size, size_ratio = ctx
        ox, oy = self.camera.offset_of_pixel(b.x_px, b.y_px, hfov)
        ox, oy = float(ox), float(oy)
        d = direction_from_offset(az_s, el_s, ox, oy, mount)
        ae = _az_el(d)
        why = ""
        if have_shafts and ae[1] < p.min_elevation_rad:
            why = "horizon"
        elif b.near_saturation and b.polarity < 0:
            why = "glare"      # a bright blob by a saturated region: the sun, its glare
        elif b.at_edge:
            why = "edge"
        elif b.elongation > p.max_elongation:
            why = "shape"
        # cloud tests: not while tracking (its tight gate excludes cloud
        # gaps; a target going behind a cloud edge or motion-blurred is
        # what it must keep)
        elif not thin and not look_matched and b.bg_range_dn > p.max_bg_range_ratio * b.peak_dn \
                and self.state != "tracking":
            why = "cloud_edge"
        elif b.sharpness < p.min_sharpness and self.state != "tracking":
            why = "soft"
        elif math.isfinite(exp_size) and not (
                exp_size / size_ratio - 2.0 <= b.size_px <= exp_size * size_ratio + 3.0):
            why = "size"
        elif self._pol and b.polarity != self._pol:
            why = "polarity"
        dist = NAN
        if pred is not None:
            tx, ty = _tangent(ae, pred)
            dist = math.hypot(tx, ty)
            if not why and dist > gate:
                why = "gated"
        # (background the tests recognised, a cloud edge or gap, glare,
        # the horizon, is not a second object there)
        near = int(not dist > gate and why not in ("cloud_edge", "soft", "glare", "horizon"))
        return why, near, (dist, b, ae, ox, oy)

    def _thin_look(self, gray, big, out, exp_size, g_px, ctx, cands, rej) -> int:
        """A remembered target inside a blob far larger than it (a gap
        between two clouds, darker than the closed background, with the
        target in it): the detector's closing is wider than the gap, so
        the gap and the target come out as one blob, refused for its size.
        Look again inside that blob with a closing just wider than the
        target's thickness (`thin_kernel_ratio` x the expected size + 8 px):
        the gap is then background and the target a blob of its own. Only
        blobs the prediction's gate reaches, at most two a frame; the parts
        found go through the candidate tests (the thin variant) and replace
        the large blob in the count of objects near the prediction.
        -> the change in that count."""
        p = self.params
        u, v = out.pred_x_px, out.pred_y_px
        dn = 0
        for b, near in sorted(big, key=lambda x: math.hypot(x[0].x_px - u, x[0].y_px - v))[:2]:
            gap = max(3.0, 0.25 * b.size_px)    # the detector's fragment merge reaches this far
            x0, y0, x1, y1 = b.bbox
            x0, y0, x1, y1 = x0 - gap, y0 - gap, x1 + gap, y1 + gap
            r = g_px + 0.5 * exp_size
            if not (x0 - r <= u <= x1 + r and y0 - r <= v <= y1 + r):
                continue
            h = exp_size
            roi = (int(max(x0 - h, u - r - h)), int(max(y0 - h, v - r - h)),
                   int(min(x1 + h, u + r + h)) + 1, int(min(y1 + h, v + r + h)) + 1)
            res2 = self.detector.detect(gray, roi=roi, size_hint_px=exp_size,
                                        kernel_px=p.thin_kernel_ratio * exp_size + 8.0)
            self._count("thin_look")
            parts = 0
            for b2 in res2.blobs:
                if not (x0 <= b2.x_px <= x1 and y0 <= b2.y_px <= y1) or b2.support_px >= b.support_px:
                    continue        # outside the large blob: the first look has it
                why, near2, c = self._test_blob(b2, ctx, thin=True)
                parts += near2
                if not why and not self._looks_like_target(res2, b2):
                    why = "thin_look"
                if why:
                    rej[why] = rej.get(why, 0) + 1
                    continue
                self._thin[id(b2)] = res2
                cands.append(c)
            dn += parts - near
        return dn

    def _looks_like_target(self, res, b) -> bool:
        """A thin look's blob is taken only if the target's stored look (at
        the scale it was seen at) matches it there: a cloud's remains, a
        bird do not (mismatch above split_max_hidden)."""
        app = self._app
        if app is None or not self._app_scale_ok(self._f_now, locked=False):
            return False
        m = match_appearance(res, app, b.polarity, b.x_px, b.y_px, 2.0)
        return bool(m is not None and m[2] <= self.params.split_max_hidden)

    def _split_radius_px(self, f_px: float, g_px: float) -> float:
        p = self.params
        sp = self._pred_sigma * f_px if math.isfinite(self._pred_sigma) else g_px / p.gate_sigma
        return max(p.split_radius_px, min(3.0 * sp, 0.25 * self._app.size_px))

    def _extent_px(self, f_px: float) -> float:
        """How far (px, each axis) from the target's centroid darkening its
        look does not explain still belongs to the target: none when the look
        is the whole target, half the locked size plus a pixel when the look
        was taken partly hidden (smaller than the locked area: coming out of
        a cloud, the target darkens pixels its last look did not have)."""
        area = (self._area_sr * f_px + PSF_SQRT_AREA_PX) ** 2
        if not (math.isfinite(area) and self._app.support_px < 0.85 * area):
            return 0.0
        s = self._size_rad * f_px + PSF_PX
        return 0.5 * (s if math.isfinite(s) else self._app.size_px) + 1.0

    def _app_usable(self, f_px: float) -> bool:
        """The appearance at the scale it was seen at, within split_max_s of
        a clean detection."""
        return bool(self._app_scale_ok(f_px)
                    and (self._t_now_ns - self._t_last_ns) * 1e-9 <= self.params.split_max_s)

    def _app_scale_ok(self, f_px: float, locked: bool = True) -> bool:
        """Locked (unless locked=False), with an appearance at the scale it
        was seen at (this zoom, this track range, +-5 %)."""
        app = self._app
        return bool((self._locked or not locked) and app is not None
                    and abs(f_px / app.f_px - 1.0) <= 0.05
                    and (not math.isfinite(self._app_range_m)
                         or abs(self._range_m / self._app_range_m - 1.0) <= 0.05))

    def _company(self, b, blobs, sticky: bool = True) -> bool:
        """Cheap first look: is the blob larger than the target's look, or is
        another blob within attach_margin_px of it? (Else the robust tests
        below have nothing to find and are skipped.) sticky: also true for a
        second after a merge."""
        if sticky and self._t_merge_ns and (self._t_now_ns - self._t_merge_ns) * 1e-9 <= 1.0:
            return True     # a merge seen in the last second: keep looking closely
        if sticky and self._t_beside_ns and (self._t_now_ns - self._t_beside_ns) * 1e-9 <= self.params.split_max_s:
            return True     # a blob beside it a moment ago (_without_separate)
        app = self._app
        ph, pw = app.patch.shape[0] - 6, app.patch.shape[1] - 6     # the look's box (appearance_of pads 3 px)
        x0, y0, x1, y1 = b.bbox
        if b.support_px > 1.15 * app.support_px + 4 or x1 - x0 > pw + 3 or y1 - y0 > ph + 3:
            return True
        return self._something_near(b, blobs, sticky=False)

    def _crossing_disagrees(self, cands: list, best, f_px: float) -> bool:
        """After a merge (a bird crossing the target), the path predictor may
        carry a pulled detection's motion onto the bird as they separate: the
        chosen candidate must also be the track predictor's (the track plus
        the learned offset, which the image does not move), and near it.
        Disagreement: no detection (never a guess between the two). Only in
        a crossing: a merge and a second candidate in the gate in the last
        second (a target growing as it nears merges alone: not a crossing)."""
        pr = self._pred_prior
        rival = self._t_rival_ns and (self._t_now_ns - self._t_rival_ns) * 1e-9 <= 1.0
        if not (self._which == "opt" and pr is not None and rival and self._merged_lately()):
            return False
        d_best = math.hypot(*_tangent(best[2], pr))
        if any(math.hypot(*_tangent(c[2], pr)) < d_best for c in cands if c is not best):
            return True
        i2 = self._innov2.get("prior", NAN)
        near = 0.5 * (self._size_rad + PSF_PX / f_px)
        if math.isfinite(i2):
            near = max(near, self.params.gate_sigma * math.sqrt(2.0 * i2))
        return d_best > near

    def _merged_lately(self) -> bool:
        """A merge (`merged`, `size_jump`) in the last second."""
        return bool(self._t_merge_ns and (self._t_now_ns - self._t_merge_ns) * 1e-9 <= 1.0)

    def _alone_as_its_look(self, b, fr) -> bool:
        """No other blob within attach_margin_px (now) but one farther
        (what had merged with the target, seen apart from it: a blob
        something is still part of has none beside it either; without this
        the escape let a merged blob through on 640 `second` seed 3, 0.26
        -> 0.41 px RMS), not on a cloud's edge (background spread at most clean_max_bg_ratio x its contrast:
        a target partly hidden there has a centroid that is not its look's;
        640 `clouds` seeds 0/2, 60-84 % hidden, taken 0.5-1.6 px off) and
        its core (area above k_sigma) and support no larger than the look's
        (scaled; + 2 px, + attach_min_px or 5 %): what pulls a centroid adds
        pixels or is a blob beside it."""
        app = self._app
        k = fr[1] / app.f_px
        if math.isfinite(self._app_range_m) and math.isfinite(self._range_m) and self._range_m > 0:
            k *= self._app_range_m / self._range_m
        blobs = fr[0].blobs
        return bool(self._app_area_px and not self._something_near(b, blobs, sticky=False)
                    and any(o is not b and o.polarity == self._pol for o in blobs)
                    and not b.bg_range_dn > self.params.clean_max_bg_ratio * b.peak_dn
                    and b.area_px <= self._app_area_px * k * k + 2.0
                    and b.support_px <= app.support_px * k * k + max(self.params.attach_min_px, 0.05 * app.support_px))

    def _something_near(self, b, blobs, sticky: bool = True) -> bool:
        """Another blob within attach_margin_px of the blob; sticky: or a
        merge in the last second, or a blob beside it (_without_separate)
        within split_max_s."""
        if sticky and self._t_merge_ns and (self._t_now_ns - self._t_merge_ns) * 1e-9 <= 1.0:
            return True
        if sticky and self._t_beside_ns and (self._t_now_ns - self._t_beside_ns) * 1e-9 <= self.params.split_max_s:
            return True
        mg = self.params.attach_margin_px
        x0, y0, x1, y1 = b.bbox
        return any(o is not b and o.polarity == self._pol and o.bbox[0] - mg <= x1 and x0 - mg <= o.bbox[2]
                   and o.bbox[1] - mg <= y1 and y0 - mg <= o.bbox[3] for o in blobs)

    def _own_outline(self, b, fr) -> bool:
        """The attach test's unexplained pixels are the target's own outline
        changed since its look (its attitude turned while merges kept the look
        from being refreshed), not something attached: nothing is beside the
        blob now (only the second after a merge made the test run), the blob
        no larger than the look (a turn changes the outline, not the area:
        what joins the blob adds its own, attach_min_px or 5 %), and the
        look, matched on the path, sits on the blob's centroid to within
        pull_near_px, whole (what joins a blob pulls its centroid off the
        target's look). Without it a stale look refuses the clean target
        every frame, and each refusal keeps the test running."""
        p = self.params
        if self._company(b, fr[0].blobs, sticky=False) or not math.isfinite(fr[2].pred_x_px) \
                or b.support_px > self._app.support_px + max(p.attach_min_px, 0.05 * self._app.support_px):
            return False
        m = self._robust_match(fr[0], fr[2].pred_x_px, fr[2].pred_y_px, fr[3], self._extent_px(fr[1]))
        return bool(m is not None and m[2] <= p.split_refresh_mismatch and m[3] <= p.split_refresh_excluded
                    and math.hypot(m[0] - b.x_px, m[1] - b.y_px) <= p.pull_near_px)

    def _robust_match(self, res, u_px: float, v_px: float, radius_px: float, extent_px: float):
        """detect.match_appearance_robust of the target's look in `res`, its
        answer kept for the frame: the pull test, the stale-look escape and
        the split that follows a pull (`merged`) ask the same question."""
        key = (self._t_now_ns, self._pol, u_px, v_px, radius_px, extent_px)
        memo = self._robust_memo
        if memo is not None and memo[0] is res and memo[1] is self._app and memo[2] == key:
            return memo[3]
        m = match_appearance_robust(res, self._app, self._pol, u_px, v_px, radius_px, extent_px)
        self._robust_memo = (res, self._app, key, m)
        return m

    def _pulled(self, b) -> bool:
        """A blob that passed every test but whose centroid is more than
        `pull_max_px` from where the target's last clean appearance matches
        on the predicted path: something (a bird coming closer) has joined
        its edge slowly enough not to jump its size. Also a blob larger than
        that appearance where the appearance does not match at all."""
        fr = self._frame
        if fr is None:
            return False
        res = self._thin.get(id(b))
        thin = res is not None
        if thin:
            fr = (res,) + fr[1:]
        robust = self._app_scale_ok(fr[1]) and self._app.size_px >= self.params.robust_min_px \
            and self._company(b, fr[0].blobs)
        if robust:
            # something darker than the target's own look touches it (a bird
            # closing in, an aircraft crossing): no placement of the look
            # near the blob explains all of it
            mg = self.params.attach_margin_px
            box = (b.bbox[0] - mg, b.bbox[1] - mg, b.bbox[2] + mg, b.bbox[3] + mg)
            # a blob of its own beside it is not attached, if the blob is no
            # larger than the look (what joined it adds its own pixels: a
            # bird half joined, half a blob of its own, pulls the centroid)
            own = b.support_px <= self._app.support_px + max(self.params.attach_min_px, 0.05 * self._app.support_px) \
                and b.size_px <= self._app.size_px + 2.0
            res_own = _without_separate(fr[0], b, self._pol, box, self.params.attach_min_px) if own else fr[0]
            if res_own is not fr[0]:
                # something beside it now: keep looking closely for split_max_s
                # (it may join the blob next frame without jumping its size)
                self._t_beside_ns = self._t_now_ns
            n = unexplained_px(res_own, self._app, self._pol, b.x_px, b.y_px,
                               max(2.0, self.params.attach_search * self._app.size_px), self._extent_px(fr[1]), box)
            if n >= self.params.attach_min_px and not self._own_outline(b, fr):
                self._pull = True
                return True
        if thin:
            # a thin look's blob: the look matched it where it is
            # (_looks_like_target); its centroid, biased by the cloud gap's
            # remains by more than pull_max_px, is not compared again
            return False
        if not self._app_usable(fr[1]) or not math.isfinite(fr[2].pred_x_px):
            return False
        if not robust and self._emerging(b, fr[1]):
            return False
        if not robust and math.hypot(b.x_px - fr[2].pred_x_px, b.y_px - fr[2].pred_y_px) > fr[3] + self.params.pull_max_px:
            # the blob (alone, no larger than the look) is farther from the
            # prediction than the look is searched for: the prediction is off
            # (after an occlusion), and where the look matches near it says
            # nothing about the blob
            return False
        if robust:
            # (the same call as _own_outline's when it got that far: its answer)
            m = self._robust_match(fr[0], fr[2].pred_x_px, fr[2].pred_y_px, fr[3], self._extent_px(fr[1]))
        else:
            m = match_appearance(fr[0], self._app, self._pol, fr[2].pred_x_px, fr[2].pred_y_px, fr[3])
            m = None if m is None else (m[0], m[1], m[2], 0.0, 0)
        if m is None or not m[2] <= self.params.split_max_mismatch or not m[3] <= self.params.split_max_excluded:
            # the target's look is not on its path (or only with more of it
            # left out than split_max_excluded: where the look sits then says
            # nothing about the target's centroid), and the blob there is
            # larger than that look: not the target as it was
            return b.support_px > self.params.merge_area_ratio * self._app.support_px + 4.0
        # something darker than the target's look beside it on its path (a
        # faint aircraft crossing its outline): a smaller pull is enough
        # (the look whole: one taken partly hidden differs from the target
        # coming out of the cloud by more than that)
        lim = self.params.pull_max_px if m[4] == 0 or self._extent_px(fr[1]) > 0 else \
            min(self.params.pull_max_px, self.params.pull_near_px)
        if math.hypot(m[0] - b.x_px, m[1] - b.y_px) > lim and self._alone_as_its_look(b, fr):
            # nothing beside it and its core no larger than the look's: nothing
            # can pull it; the look is off (taken from a blob something was
            # leaving: 640x360 `second` seed 4, every frame after the crossing
            # refused and split 1.0-1.4 px off on that look, to the end)
            self._count("stale_look")
            return False
        if math.hypot(m[0] - b.x_px, m[1] - b.y_px) > lim:
            self._pull = True
            return True
        return False

    def _split(self, res, blobs, out, f_px, hfov, az_s, el_s, mount, pred, gate):
        """The target merged with something (a bird, a cloud edge) into one
        larger blob: find its last clean appearance (detect.match_appearance)
        close to the prediction. Only while locked, with an appearance at
        this zoom, and only when a blob larger than the target reaches into
        the gate. The split is reported (reason "split", sigma x
        split_sigma_factor) but does not update the lock. -> a candidate or None."""
        p = self.params
        app = self._app
        # the appearance at the scale it was seen at: this zoom, this range
        # and only shortly after a clean detection (state tracking): the path
        # it is placed on is not refreshed by splits
        if not self._app_usable(f_px) or pred is None or not math.isfinite(out.pred_x_px):
            return None
        u, v = out.pred_x_px, out.pred_y_px
        g_px = gate * f_px
        reach = g_px + app.size_px
        area = (self._area_sr * f_px + PSF_SQRT_AREA_PX) ** 2
        if not self._pull and not any(b.polarity == self._pol and b.support_px > p.merge_area_ratio * area + 4.0
                   and b.bbox[0] - reach <= u <= b.bbox[2] + reach and b.bbox[1] - reach <= v <= b.bbox[3] + reach
                   for b in blobs):
            return None
        # only where the clean path predicts it: the split never steers the
        # prediction (it does not update the lock), so it cannot walk onto the bird
        # (3 predicted sigmas, at least split_radius_px, at most a quarter of
        # the target: a match a bird pulled away from the path is refused)
        # (after a pull test on this frame's blob, the same call: its answer)
        m = self._robust_match(res, u, v, self._split_radius_px(f_px, g_px), self._extent_px(f_px))
        if m is None or not m[2] <= min(p.split_max_mismatch, p.split_max_hidden) or not m[3] <= p.split_max_excluded:
            # (a worse match: the target more than about half hidden, the
            # mismatch about the hidden share; the look's centroid is not
            # that of what is visible)
            return None
        x, y = m[0], m[1]
        ox, oy = self.camera.offset_of_pixel(x, y, hfov)
        ox, oy = float(ox), float(oy)
        ae = _az_el(direction_from_offset(az_s, el_s, ox, oy, mount))
        if self._mode == "world" and ae[1] < p.min_elevation_rad:
            return None
        tx, ty = _tangent(ae, pred)
        dist = math.hypot(tx, ty)
        if dist > gate:
            return None
        h = 0.5 * app.patch.shape[1], 0.5 * app.patch.shape[0]
        b = Blob(x_px=x, y_px=y, size_px=app.size_px, area_px=app.support_px, support_px=app.support_px,
                 peak_dn=float(app.patch.max()), snr=app.snr, fill=1.0, elongation=1.0, polarity=self._pol,
                 near_saturation=False, at_edge=False,
                 bbox=(int(x - h[0]), int(y - h[1]), int(x + h[0]) + 1, int(y + h[1]) + 1))
        cand = (dist, b, ae, ox, oy)
        out.reason = "split"
        if m[2] <= p.split_refresh_mismatch and m[3] <= p.split_refresh_excluded and self._extent_px(f_px) == 0:
            # a close match of nearly all of the target's look: its position
            # (not its rate, size, offset or look) carries the path on
            # through a long merge (a bird or an aircraft crossing slowly)
            self._carry_rate(ae, self._t_now_ns)
            self._last = ae
            self._t_last_ns = self._t_now_ns
            self.state = "tracking"
        return cand

    def _remember_path(self, ae: tuple, t_ns: int) -> None:
        """A clean detection's or a carried split's position, kept for
        PATH_RATE_SPAN_S (_carry_rate's baseline)."""
        h = self._path_hist
        h.append((t_ns, ae))
        while h and (t_ns - h[0][0]) * 1e-9 > PATH_RATE_SPAN_S:
            h.pop(0)

    def _carry_rate(self, ae: tuple, t_ns: int) -> None:
        """A split that carries the position on also carries the path's
        rate once the merge is long: the target's own angular rate changes
        meanwhile (the `large` sequence at 1280x720: 20 frames and more of
        splits on the rate of the last clean frame put the path 0.7 px a
        frame behind, and the split's search, a pixel around it, then found
        no minimum: `merged` to the loss of the lock). The rate is then the
        least-squares line through the carried positions of the last
        PATH_RATE_SPAN_S (4 or more, over PATH_RATE_MIN_S or more), not
        frame to frame: a split's position is off by 0.1-0.4 px, several
        px/s over one frame. While a clean detection is in that span its
        rate stays (a bird crossing a small target biases the splits toward
        it: their line there put the path 0.5 px off and lost 4 frames of
        640x360 birds seed 1)."""
        self._remember_path(ae, t_ns)
        h = self._path_hist
        if (t_ns - self._t_clean_ns) * 1e-9 < PATH_RATE_SPAN_S:
            return      # a clean detection still in the span: its rate (0.05 px a frame) is the better
        if len(h) < 4 or (h[-1][0] - h[0][0]) * 1e-9 < PATH_RATE_MIN_S:
            return
        ts = np.array([(tt - t_ns) * 1e-9 for tt, _ in h])
        xy = np.array([_tangent(a, ae) for _, a in h])
        tc = ts - ts.mean()
        k = tc @ (xy - xy.mean(axis=0)) / float(tc @ tc)
        self._rate = (float(k[0]), float(k[1]))

    # -- decisions -----------------------------------------------------------------
    def _age_state(self, t_ns: int) -> None:
        p = self.params
        if not self._locked and self._last is None:
            self.state = "searching"
            return
        dt = (t_ns - self._t_last_ns) * 1e-9
        if self._locked:
            if dt <= p.hold_s:
                self.state = "tracking"
            elif dt <= p.coast_s:
                self.state = "coasting"
            else:
                self._locked = False
                self._tent = []
                self.state = "lost"
                self._count("lock_lost")
        if not self._locked:
            if dt > p.memory_s:
                self._reset_memory()
                self.state = "searching"
            else:
                self.state = "lost"

    def _key(self, ae: tuple, prior) -> tuple:
        """What stays constant for the real target: its offset from the track
        prior (when there is one) or its direction."""
        if prior is not None:
            return _tangent(ae, _az_el(prior.direction_enu))
        return ae

    def _decide(self, cands: list, t: int, prior, f_px: float, pred, gate: float, dt_last: float,
                thin: bool = False):
        """-> (the chosen candidate or None, the reason for none). thin: the
        candidates of the thin second look: their support counts the cloud
        gap's remains around them (no area tests), and while locked they
        update its path and offset but never its size, area or look."""
        p = self.params
        if self._locked:
            if not cands:
                return None, ""
            cands.sort(key=lambda c: c[0])
            best = cands[0]
            if len(cands) > 1:
                self._t_rival_ns = t
                d1, d2 = best[0], cands[1][0]
                if not d2 >= p.ambiguity_ratio * max(d1, 1.0 / f_px):
                    return None, "ambiguous"
            b = best[1]
            size = self._size_rad * f_px + PSF_PX
            area = self._area_ref_px(f_px)
            if math.isfinite(size) and not (
                    size / p.size_jump_max - 2.5 <= b.size_px <= size * p.size_jump_max + 3.0):
                return None, "size_jump"
            if not thin and math.isfinite(area) and b.support_px > area * p.area_jump_max + 6.0:
                return None, "size_jump"
            if not thin and self._app is not None and math.isfinite(area) \
                    and b.support_px > p.merge_area_ratio * area + 4.0 and not self._core_steady(b, f_px):
                # grown past its recent clean look: something joined it (its
                # centroid is pulled); the caller splits it or says "merged"
                return None, "merged"
            if self._pulled(b):
                return None, "merged"
            if self._crossing_disagrees(cands, best, f_px):
                return None, "ambiguous"
            for name, pr in (("opt", self._pred_opt), ("prior", self._pred_prior)):
                if pr is not None:
                    e = _tangent(best[2], pr)
                    e2 = (e[0] * e[0] + e[1] * e[1]) / 2.0     # per axis
                    old = self._innov2.get(name, NAN)
                    self._innov2[name] = e2 if not math.isfinite(old) else 0.9 * old + 0.1 * e2
            # (a blob coming out of a cloud, partly hidden: like a thin
            # look's, it does not teach the size or area, or the target's
            # growing back to its size is refused as `merged`)
            hidden = self._emerging(b, f_px)
            if id(b) in self._out_of_cloud:
                self._t_cloud_exit_ns = t
            if not self._update_lock(best, t, prior, f_px, teach_size=not thin and not hidden
                                     and id(b) not in self._out_of_cloud):
                return None, "offset_runaway"
            return best, ""
        # not locked: tentatives (consistent candidates over frames)
        need = p.reacquire_frames if self._last is not None else p.acquire_frames
        if prior is None:
            need = max(need, 3)     # two points make any path: a third must lie on it
        keys = [(self._key(c[2], prior), c) for c in cands if c[1].snr >= p.min_acquire_snr]
        new_tent = []
        used = set()
        for tent in self._tent:
            dt = (t - tent.t_ns) * 1e-9
            if dt > 0.5:
                continue
            # the next position: on its path once it has one, else anywhere
            # within the largest plausible motion (none with a track: the
            # real target keeps a constant offset from it)
            kp = (tent.key[0] + tent.vel[0] * dt, tent.key[1] + tent.vel[1] * dt)
            tol = (p.assoc_px + 0.3 * tent.size) / f_px
            if prior is None and tent.n == 1:
                tol += p.max_rate_rad_s * dt
            best_i, best_d = -1, math.inf
            for i, (k, c) in enumerate(keys):
                if i in used or c[1].polarity != tent.pol \
                        or not tent.size / 1.6 - 2.0 <= c[1].size_px <= tent.size * 1.6 + 2.0:
                    continue
                dd = math.hypot(*_tangent(k, kp))
                if dd < best_d:
                    best_i, best_d = i, dd
            if best_i >= 0 and best_d <= tol:
                k, c = keys[best_i]
                used.add(best_i)
                if prior is None and dt > 0:
                    dk = _tangent(k, tent.key)
                    v = (dk[0] / dt, dk[1] / dt)
                    tent.vel = v if tent.n == 1 else (0.5 * tent.vel[0] + 0.5 * v[0], 0.5 * tent.vel[1] + 0.5 * v[1])
                tent.key, tent.t_ns = k, t
                tent.size = 0.6 * tent.size + 0.4 * c[1].size_px
                tent.n += 1
                tent.cand = c
                new_tent.append(tent)
            else:
                tent.cand = None
                new_tent.append(tent)
        for i, (k, c) in enumerate(keys):
            if i not in used:
                tnew = _Tentative(k, c[1].size_px, t, c[1].polarity)
                tnew.cand = c
                new_tent.append(tnew)
        self._tent = new_tent[:16]
        ready = [x for x in self._tent if x.n >= need and x.t_ns == t]
        if not ready and self._sole:
            # one compact blob of the expected size, alone in the track
            # prior's gate: the track says the aircraft is here and nothing
            # else is; the lock is taken now (a bird or a second aircraft in
            # the gate makes two blobs, and the consistency test runs)
            ready = [x for x in self._tent if x.n >= p.sole_acquire_frames and x.t_ns == t]
        if not ready:
            return None, "acquiring" if cands else ""
        if len([x for x in self._tent if x.t_ns == t and x.n >= 2]) > 1:
            # two persistent candidates: pick one only if the prediction clearly prefers it
            live = sorted((x for x in self._tent if x.t_ns == t and x.n >= 2),
                          key=lambda x: x.cand[0] if math.isfinite(x.cand[0]) else math.inf)
            d1, d2 = live[0].cand[0], live[1].cand[0]
            if not (math.isfinite(d1) and d2 >= p.ambiguity_ratio * max(d1, 2.0 / f_px)) \
                    or live[0].n < need:
                return None, "ambiguous"
            ready = [live[0]]
        tent = ready[0]
        c = tent.cand
        # the lock: the path from the first to this detection gives the rate
        self._locked = True
        self._tent = []
        s_rad = max(tent.size - PSF_PX, 0.5) / f_px
        a_sr = max(math.sqrt(c[1].support_px) - PSF_SQRT_AREA_PX, 0.5) / f_px
        if self._last is not None and math.isfinite(self._size_rad) and math.isfinite(self._area_sr):
            # retaken in the remembered gate: a target coming out of a cloud
            # is retaken partly hidden, and must not be refused as it grows
            # to its size (merged, size_jump): the remembered clean size
            # (range- and zoom-scaled) stays the reference if it is larger
            s_rad, a_sr = max(s_rad, self._size_rad), max(a_sr, self._area_sr)
        self._size_rad, self._area_sr = s_rad, a_sr
        self._last_support = None
        self._pol = tent.pol
        self.state = "tracking"
        if self._last is None or prior is not None:
            self._rate = self._prior_rate if prior is not None else (0.0, 0.0)
        if prior is None:
            self._rate = tent.vel
        self._last = c[2]
        self._path_hist = [(t, c[2])]
        self._t_clean_ns = t
        self._bias = self._key(c[2], prior) if prior is not None else None
        self._t_last_ns = t
        self._count("lock_acquired")
        return c, ""

    def _core_steady(self, b, f_px: float) -> bool:
        """The blob's core (its area above k_sigma) is no larger than the
        last accepted blob's (range- and zoom-scaled, by merge_area_ratio +
        2 px): its support grew at the low threshold's fringe only, which
        noise does to a small target (1280x720 `sizes` seeds 0/3, 10 px:
        support 55 -> 69 px with the core 45 -> 44 px, refused as `merged`).
        What joins a blob (a bird, an aircraft) adds core pixels; the
        attach and pull tests still run on it (larger than its look)."""
        ls = self._last_support
        if ls is None or len(ls) < 4:
            return False
        k = f_px / ls[2]
        if math.isfinite(ls[1]) and math.isfinite(self._range_m) and self._range_m > 0:
            k *= ls[1] / self._range_m
        return b.area_px <= self.params.merge_area_ratio * ls[3] * k * k + 2.0

    def _area_ref_px(self, f_px: float) -> float:
        """The support (px) a blob of the locked target should have now: the
        locked area scaled with range and zoom, or, if larger, the last
        accepted blob's support scaled by the same factor k (k^1 while it
        shrinks, k^2 while it grows). The blob's border (blur, JPEG, the
        threshold) does not scale with range: a target shrinking fast (a few
        % a frame) keeps more support than the scaled area says, and must not
        be taken for one that merged with something."""
        area = (self._area_sr * f_px + PSF_SQRT_AREA_PX) ** 2
        ls = self._last_support
        if ls is None or not math.isfinite(area):
            return area
        k = f_px / ls[2]
        if math.isfinite(ls[1]) and math.isfinite(self._range_m) and self._range_m > 0:
            k *= ls[1] / self._range_m
        return max(area, ls[0] * (k if k < 1.0 else k * k))

    def _rescale(self, range_m: float) -> None:
        """The offset from the track and the apparent size scale with 1/range
        (a GPS position bias, a fixed wingspan): carry them to the track's
        current range."""
        if math.isfinite(self._range_m) and self._range_m > 0 and range_m > 0:
            k = self._range_m / range_m
            if self._bias is not None:
                self._bias = (self._bias[0] * k, self._bias[1] * k)
            self._size_rad *= k
            self._area_sr *= k
        self._range_m = range_m

    def _update_lock(self, cand, t: int, prior, f_px: float, teach_size: bool = True) -> bool:
        _, b, ae, _, _ = cand
        dt = (t - self._t_last_ns) * 1e-9
        if self._last is not None and 0.0 < dt < 1.0:
            meas_rate = _tangent(ae, self._last)
            mr = (meas_rate[0] / dt, meas_rate[1] / dt)
            self._rate = (0.6 * self._rate[0] + 0.4 * mr[0], 0.6 * self._rate[1] + 0.4 * mr[1])
        self._last = ae
        self._remember_path(ae, t)
        self._t_clean_ns = t
        if prior is not None:
            k = self._key(ae, prior)
            if self._bias is None:
                self._bias = k
            else:
                self._bias = (0.8 * self._bias[0] + 0.2 * k[0], 0.8 * self._bias[1] + 0.2 * k[1])
            # the offset from the track is a GPS bias: it drifts slowly (metres
            # per second at most, EKF lag in a turn included). A lock whose
            # offset runs away follows something else (a cloud feature): drop it
            h = self._bias_hist
            h.append((t, self._bias[0] * prior.range_m, self._bias[1] * prior.range_m))
            while h and t - h[0][0] > 1_000_000_000:
                h.pop(0)
            span = (h[-1][0] - h[0][0]) * 1e-9
            if span >= 0.5:
                drift = math.hypot(h[-1][1] - h[0][1], h[-1][2] - h[0][2]) / span
                if drift > self.params.max_offset_drift_mps:
                    self._count("offset_runaway")
                    self._reset_memory()
                    self.state = "searching"
                    return False
        if not teach_size:      # (a thin look's blob: its support counts a cloud gap's remains)
            self._t_last_ns = t
            self.state = "tracking"
            return True
        # the locked size follows growth at once but shrinking only slowly:
        # a partly hidden target must not teach it a smaller size
        s_rad = max(b.size_px - PSF_PX, 0.5) / f_px
        a_sr = max(math.sqrt(b.support_px) - PSF_SQRT_AREA_PX, 0.5) / f_px
        if not math.isfinite(self._size_rad):
            self._size_rad, self._area_sr = s_rad, a_sr
        else:
            ks = 0.3 if s_rad > self._size_rad else 0.05
            ka = 0.3 if a_sr > self._area_sr else 0.05
            self._size_rad += ks * (s_rad - self._size_rad)
            self._area_sr += ka * (a_sr - self._area_sr)
        self._last_support = (b.support_px, self._range_m, f_px, b.area_px)
        self._t_last_ns = t
        self.state = "tracking"
        return True
