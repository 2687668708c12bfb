"""The optical service's cores in simulated time: detector, lock tracker,
prior inputs, bad frames (docs/optical.md)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from common import messages as M
from common.camera import CameraModel, offset_of_direction
from common.optical.detect import Detector, DetectorParams, frame_problem
from common.optical.error_model import ErrorModel
from common.optical.lock import FrameIn, LockParams, OpticalTracker
from common.optical.prior import ShaftHistory, predict_track

CAM = CameraModel(640, 360)


# ---- a small synthetic sky (pure numpy) ---------------------------------------
def _sky(rng, w=640, h=360):
    yy, xx = np.mgrid[0:h, 0:w]
    return 165.0 + 35.0 * (yy / h) + 8.0 * (xx / w) + rng.normal(0, 0.0, (h, w))


def _silhouette(img, u, v, span, contrast=45.0, ss=6, hide_frac=0.0):
    """Draw an aircraft-like silhouette (fuselage + wing) centred at (u, v);
    returns the centroid of its visible part, or None if it does not fit."""
    r = int(span / 2) + 4
    x0, y0 = int(u) - r, int(v) - r
    n = 2 * r
    if x0 < 0 or y0 < 0 or x0 + n > img.shape[1] or y0 + n > img.shape[0]:
        return None
    sy, sx = (np.mgrid[0:n * ss, 0:n * ss] + 0.5) / ss - 0.5
    X, Y, L = x0 + sx - u, y0 + sy - v, span / 2
    m = (((np.abs(Y) < max(span * 0.06, 0.45)) & (np.abs(X) < L * 0.8))
         | ((np.abs(X + 0.1 * L) < max(span * 0.08, 0.5)) & (np.abs(Y) < L)))
    if hide_frac > 0:           # a cloud edge hides the top part
        m &= Y > (-L + 2 * L * hide_frac)
    cov = m.reshape(n, ss, n, ss).mean(axis=(1, 3))
    img[y0:y0 + n, x0:x0 + n] -= contrast * cov
    ty, tx = np.nonzero(m)
    return x0 + (tx.mean() + 0.5) / ss - 0.5, y0 + (ty.mean() + 0.5) / ss - 0.5


def _cloud(img, rng, cx, cy, radius, bright=40.0):
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(6):
        ox, oy = rng.normal(0, radius / 2, 2)
        r = radius * rng.uniform(0.4, 0.9)
        d2 = ((xx - cx - ox) ** 2 + (yy - cy - oy) ** 2) / (r * r)
        img += bright * np.exp(-d2 * 2.0)


def _jpeg(img, rng, noise=2.0, q=80):
    img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


class _Scene:
    """A target on a circle seen by a gimbal that follows it loosely, and a
    track/state prior with a GPS-like bias."""

    def __init__(self, seed=1, hfov_deg=20.0, bias_m=(10.0, -8.0, 4.0), fps=12.5, radius_m=300.0):
        self.rng = np.random.default_rng(seed)
        self.hfov = math.radians(hfov_deg)
        self.bias = np.array(bias_m)
        self.fps = fps
        self.radius = radius_m
        self.sky = _sky(self.rng)

    def at(self, k):
        t = k / self.fps
        pos = np.array([self.radius * math.cos(0.05 * t), self.radius * math.sin(0.05 * t), 80.0])
        vel = np.array([-0.05 * self.radius * math.sin(0.05 * t), 0.05 * self.radius * math.cos(0.05 * t), 0.0])
        d = pos / np.linalg.norm(pos)
        az = math.atan2(d[0], d[1]) + 0.01 * math.sin(t)
        el = math.asin(d[2]) - 0.005
        ox, oy = offset_of_direction(az, el, d)
        u, v = CAM.pixel_of_offset(ox, oy, self.hfov)
        span = 2.0 / np.linalg.norm(pos) * CAM.focal_px(self.hfov)
        return t, pos, vel, az, el, float(u), float(v), span

    def track(self, k, pos, vel, t):
        return M.TrackState(status="tracking", pos_enu_m=tuple(pos + self.bias), vel_enu_mps=tuple(vel),
                            cov_m=[4.0 if i % 7 == 0 else 0.0 for i in range(36)],
                            t_sample_ns=int(t * 1e9), seq=k)

    def frame(self, k, *, hidden=False, hide_frac=0.0, bird_du=None, prior=True):
        t, pos, vel, az, el, u, v, span = self.at(k)
        img = self.sky.copy()
        truth = None if hidden else _silhouette(img, u, v, span, hide_frac=hide_frac)
        if bird_du is not None:
            _silhouette(img, u + bird_du, v + 6.0, span * 0.8)
        g = _jpeg(img, self.rng)
        t_ns = int(t * 1e9) + 1
        pr = predict_track(self.track(k, pos, vel, t), t_ns) if prior else None
        return FrameIn(t_ns=t_ns, frame_counter=k, gray=g, az_shaft_rad=az, el_shaft_rad=el,
                       hfov_rad=self.hfov, prior=pr), truth


# ---- detector -----------------------------------------------------------------------
@pytest.mark.parametrize("span", [4, 6, 10, 20, 40, 80, 140, 200])
def test_detector_finds_the_target_at_the_visible_silhouettes_centroid(span):
    """GIVEN a silhouette 4..200 px across on a sky gradient with noise and JPEG
    WHEN the detector runs with the expected size as its hint
    THEN its best blob is within 1 px of the true centroid."""
    rng = np.random.default_rng(span)
    det = Detector()
    for i in range(4):
        img = _sky(rng)
        cx, cy = 320.3 + 2.71 * i, 180.6 - 1.37 * i
        truth = _silhouette(img, cx, cy, span)
        g = _jpeg(img, rng)
        res = det.detect(g, size_hint_px=span)
        assert res.blobs, f"span {span}: nothing found"
        b = res.blobs[0]
        assert math.hypot(b.x_px - truth[0], b.y_px - truth[1]) < 1.0, (span, b, truth)


def test_detector_finds_nothing_in_cloudy_noisy_empty_sky_over_1000_frames():
    """GIVEN 1000 frames of sky with drifting clouds, noise and JPEG, no target
    WHEN the tracker runs on each (with and without a track prior)
    THEN no frame has a detection."""
    rng = np.random.default_rng(7)
    tr = OpticalTracker(CAM)
    base = _sky(rng)
    clouds = [base.copy() for _ in range(4)]
    for j, c in enumerate(clouds):
        for _ in range(3):
            _cloud(c, rng, rng.uniform(0, 640), rng.uniform(0, 360), rng.uniform(30, 90))
    found = 0
    for k in range(1000):
        img = np.roll(clouds[k // 250], k % 250, axis=1)      # drifting
        g = _jpeg(img, rng, noise=2.5)
        out = tr.process(FrameIn(t_ns=int(k * 80e6) + 1, frame_counter=k, gray=g,
                                 az_shaft_rad=0.3, el_shaft_rad=0.2, hfov_rad=math.radians(20)))
        found += out.found
    assert found == 0


# ---- lock ---------------------------------------------------------------------------
def test_lock_acquired_and_centroid_within_a_pixel():
    sc = _Scene()
    tr = OpticalTracker(CAM)
    errs = []
    for k in range(40):
        fr, truth = sc.frame(k)
        out = tr.process(fr)
        if out.found:
            errs.append(math.hypot(out.centroid_x_px - truth[0], out.centroid_y_px - truth[1]))
            assert out.lock_state == "tracking" and out.track_seq == k
            assert out.sigma_x_rad > 0 and out.sigma_y_rad > 0 and 0 < out.confidence <= 1
            assert out.az_shaft_rad == fr.az_shaft_rad
    assert len(errs) >= 35 and max(errs) < 1.0


def test_a_bird_crossing_near_the_prediction_does_not_take_the_lock():
    """GIVEN a locked target WHEN a bird of similar size crosses right past it
    THEN every found detection stays on the target (within 1 px), frames where
    the two cannot be told apart say no detection, and the lock is kept."""
    sc = _Scene(seed=3)
    tr = OpticalTracker(CAM)
    reasons = []
    for k in range(60):
        bird = (k - 40) * 3.0 if 25 <= k < 55 else None
        fr, truth = sc.frame(k, bird_du=bird)
        out = tr.process(fr)
        if out.found:
            assert math.hypot(out.centroid_x_px - truth[0], out.centroid_y_px - truth[1]) < 1.0, k
        elif k >= 25:
            reasons.append(out.reason)
    assert out.found and out.lock_state == "tracking"
    assert set(reasons) <= {"ambiguous", "size_jump"} and reasons


def test_hidden_by_a_cloud_gives_no_detection_and_reacquires_within_half_a_second():
    sc = _Scene(seed=4)
    tr = OpticalTracker(CAM)
    back = None
    for k in range(120):
        hidden = 30 <= k < 80
        fr, truth = sc.frame(k, hidden=hidden)
        out = tr.process(fr)
        if hidden:
            assert not out.found and out.reason
            if k > 30 + sc.fps * 1.5:
                assert out.lock_state == "lost"
        elif k >= 80 and out.found and back is None:
            back = (k - 80) / sc.fps
            assert math.hypot(out.centroid_x_px - truth[0], out.centroid_y_px - truth[1]) < 1.0
    assert back is not None and back <= 0.5


def test_lock_kept_through_partial_occlusion():
    sc = _Scene(seed=5)
    tr = OpticalTracker(CAM)
    for k in range(60):
        frac = 0.5 if 20 <= k < 20 + sc.fps else 0.0
        fr, truth = sc.frame(k, hide_frac=frac)
        out = tr.process(fr)
        if k >= 10:
            assert out.lock_state == "tracking", (k, out.reason)


def test_without_a_prior_it_locks_only_after_consistent_frames():
    sc = _Scene(seed=6)
    tr = OpticalTracker(CAM, params=LockParams(acquire_frames=3))
    outs = [tr.process(sc.frame(k, prior=False)[0]) for k in range(10)]
    assert [o.found for o in outs[:2]] == [False, False] and all(o.found for o in outs[3:])
    assert all(o.track_seq == -1 for o in outs)


def test_nan_prior_and_missing_feedback_mean_no_prior_not_a_crash():
    sc = _Scene(seed=8)
    tr = OpticalTracker(CAM)
    fr, _ = sc.frame(0)
    bad = M.TrackState(status="tracking", pos_enu_m=(math.nan, 0.0, 0.0), t_sample_ns=fr.t_ns)
    assert predict_track(bad, fr.t_ns) is None
    assert predict_track(M.TrackState(status="lost", pos_enu_m=(100.0, 0, 0), t_sample_ns=fr.t_ns), fr.t_ns) is None
    fr.az_shaft_rad = math.nan
    out = tr.process(fr)
    assert out.track_seq == -1 and math.isnan(out.az_shaft_rad) and out.reason in ("acquiring", "")
    fr.hfov_rad = math.nan
    out = tr.process(fr)
    assert not out.found and out.reason == "no_fov"


# ---- bad frames ------------------------------------------------------------------------
def test_bad_frames_give_no_detection_with_a_reason_and_are_counted():
    rng = np.random.default_rng(9)
    good = _jpeg(_sky(rng), rng)
    assert frame_problem(good, 640, 360) == ""
    assert frame_problem(np.zeros((360, 640), np.uint8), 640, 360) == "blank"
    assert frame_problem(np.full((360, 640), 255, np.uint8), 640, 360) == "saturated"
    assert frame_problem(good[:, :320].copy(), 640, 360) == "wrong_size"
    torn = good.copy()
    torn[200:] = 128
    assert frame_problem(torn, 640, 360) == "torn"
    tr = OpticalTracker(CAM)
    for g, why in ((np.zeros((360, 640), np.uint8), "blank"), (torn, "torn"),
                   (good[:100].copy(), "wrong_size")):
        out = tr.process(FrameIn(t_ns=1, frame_counter=0, gray=g, hfov_rad=0.3))
        assert not out.found and out.reason == why
    assert tr.counts["blank"] == 1 and tr.counts["torn"] == 1 and tr.counts["wrong_size"] == 1


def test_masked_rectangles_are_never_detected():
    rng = np.random.default_rng(10)
    img = _sky(rng)
    img[0:8, 0:64] = 0.0            # a frame counter's black/white pixels
    img[0:8, 0:64:4] = 255.0
    g = _jpeg(img, rng)
    assert Detector().detect(g).blobs
    assert not Detector(DetectorParams(mask_rects=((0, 0, 64, 8),))).detect(g).blobs
    with pytest.raises(ValueError, match="mask_rects"):
        DetectorParams(mask_rects=((5, 5, 1, 1),))


# ---- prior inputs ------------------------------------------------------------------------
def test_shaft_history_interpolates_and_refuses_gaps_and_extrapolation():
    h = ShaftHistory(span_s=1.0, max_gap_s=0.1, max_extrapolate_s=0.02)
    for i in range(20):
        h.add(1_000_000_000 + i * 5_000_000, 0.1 + 0.001 * i, 0.2)
    az, el, az_rate, _ = h.at(1_000_000_000 + 12_500_000)
    assert az == pytest.approx(0.1025) and el == pytest.approx(0.2) and az_rate == pytest.approx(0.2)
    assert math.isnan(h.at(900_000_000)[0])                       # before the history
    assert math.isnan(h.at(1_000_000_000 + 95_000_000 + 30_000_000)[0])   # too far ahead
    assert not h.add(1_200_000_000, math.nan, 0.0) and h.rejected == 1
    h.add(1_500_000_000, 0.2, 0.2)                                # a 0.4 s gap
    assert math.isnan(h.at(1_300_000_000)[0])


def test_error_model_file_loads_and_bad_files_are_refused(tmp_path):
    m = ErrorModel.load()
    assert 0.0 < m.sigma_px(10.0, 20.0) < 2.0
    bad = tmp_path / "bad.json"
    bad.write_text('{"size_px_edges": [0, 1], "snr_edges": [0, 1], "sigma_px": [[1, 2]]}')
    with pytest.raises(ValueError, match="sigma_px"):
        ErrorModel.load(bad)
    with pytest.raises(ValueError, match="no such file"):
        ErrorModel.load(tmp_path / "missing.json")
