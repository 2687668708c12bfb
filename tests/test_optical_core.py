"""The optical service's cores in simulated time: detector, lock tracker,
prior inputs, bad frames (docs/optical.md)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from common import messages as M
from common.camera import CameraModel, offset_of_direction
from common.optical.detect import (Detector, DetectorParams, appearance_of, frame_problem, match_appearance,
                                   match_appearance_robust, unexplained_px)
from common.optical.error_model import ErrorModel
from common.optical.lock import FrameIn, LockParams, OpticalTracker
from common.optical.prior import ShaftHistory, predict_track
from common.models.camera_render import CameraRenderer, OpticalConfig, encode_jpeg



# ---- rendered scenes (common/models/camera_render.py) --------------------------------
def _dir(az, el):
    ce = math.cos(el)
    return np.array([ce * math.sin(az), ce * math.cos(az), math.sin(el)])


MASK = DetectorParams(mask_rects=((0, 0, 66, 10),))     # the frame counter's corner


class _Scene:
    """A target crossing the sky at a fixed range, seen by a gimbal that
    follows it loosely (the target wanders in the frame), rendered; and a
    track/state prior with a GPS-like bias."""

    def __init__(self, seed=1, hfov_deg=15.0, span_px=14.0, fps=12.5, w=640, h=360,
                 bias_m=(4.0, -3.0, 2.0), **optical):
        self.cam = CameraModel(w, h)
        self.hfov = math.radians(hfov_deg)
        self.fps = fps
        self.range_m = self.cam.focal_px(self.hfov) * 2.0 / span_px
        self.az0, self.el0, self.w_az = math.radians(40.0), math.radians(20.0), math.radians(1.5)
        kw = dict(width_px=w, height_px=h, fps=fps, cloud_count=0, noise_sigma=2.0, latency_s=0.0,
                  latency_jitter_s=0.0)
        kw.update(optical)
        self.ren = CameraRenderer(OpticalConfig(**kw), seed=seed)
        self.bias = np.array(bias_m)

    def target_dir(self, t):
        return self.az0 + self.w_az * t, self.el0 + math.radians(0.8) * math.sin(0.4 * t)

    def frame(self, k, *, prior=True, target=True):
        t = k / self.fps
        az, el = self.target_dir(t)
        pos = _dir(az, el) * self.range_m if target else -_dir(az, el) * self.range_m
        a2, e2 = self.target_dir(t + 0.01)
        vel = (_dir(a2, e2) - _dir(az, el)) * self.range_m / 0.01
        e_az, e_el = 0.2 * self.hfov * math.sin(0.7 * t), 0.1 * self.hfov * math.sin(0.5 * t)
        el_s, az_s = self.ren.shafts_at(_dir(az + e_az / math.cos(el), el + e_el))
        yaw = math.atan2(vel[0], vel[1])
        img, tr = self.ren.render(t, el_s, az_s, pos, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
                                  self.hfov, frame_counter=k, target_vel_enu_mps=vel)
        g = cv2.imdecode(np.frombuffer(encode_jpeg(img, 85), np.uint8), cv2.IMREAD_GRAYSCALE)
        t_ns = int(1e9 + t * 1e9)
        pr = None
        if prior:
            ts = M.TrackState(status="tracking", pos_enu_m=tuple(_dir(az, el) * self.range_m + self.bias),
                              vel_enu_mps=tuple(vel), cov_m=[4.0 if i % 7 == 0 else 0.0 for i in range(36)],
                              t_sample_ns=t_ns - 20_000_000, seq=k + 1)
            pr = predict_track(ts, t_ns)
        return FrameIn(t_ns=t_ns, frame_counter=k, gray=g, az_shaft_rad=az_s, el_shaft_rad=el_s,
                       hfov_rad=self.hfov, prior=pr), tr

    def tracker(self, **lock):
        return OpticalTracker(self.cam, detector=MASK, params=LockParams(**lock) if lock else None)


def _err(out, tr):
    return math.hypot(out.centroid_x_px - tr.centroid_u_px, out.centroid_y_px - tr.centroid_v_px)


# ---- detector -----------------------------------------------------------------------
@pytest.mark.parametrize("span", [4, 6, 10, 20, 40, 80, 140, 200])
def test_detected_at_the_visible_silhouettes_centroid_from_4_to_200_px(span):
    """GIVEN a rendered aircraft 4..200 px across (sky gradient, noise, motion
    blur, JPEG) and a biased track prior WHEN the tracker runs a few frames
    THEN it locks and every detection is within 1 px of the truth centroid
    of the visible silhouette."""
    sc = _Scene(seed=span, hfov_deg=10.0 if span < 100 else 20.0, span_px=span)
    tr_ = sc.tracker()
    found = 0
    for k in range(12):
        fr, tr = sc.frame(k)
        out = tr_.process(fr)
        if out.found:
            found += 1
            assert _err(out, tr) < 1.0, (span, k, _err(out, tr), tr.size_px)
    assert found >= 8, (span, found, out.reason)


def test_nothing_detected_in_1000_frames_of_empty_sky_with_clouds_and_noise():
    """GIVEN 1000 rendered frames of sky with drifting clouds and noise and no
    aircraft in them WHEN the tracker runs (half without a prior, half with a
    track prior pointing into the empty frame) THEN no frame has a detection."""
    sc = _Scene(seed=11, hfov_deg=25.0, w=320, h=180, cloud_count=40, noise_sigma=3.0, wind_deg_s=0.5,
                clouds=[[40.0 + 3 * i, 18.0 + (i % 3), 2.0 + i % 2, 1.0] for i in range(6)])
    tr_ = sc.tracker()
    found = cloudy = 0
    reasons = {}
    for k in range(1000):
        fr, tr = sc.frame(k, prior=k >= 500, target=False)
        assert not tr.in_frame
        if fr.prior is not None:    # the track says: here, in the middle of the frame
            fr.prior = predict_track(M.TrackState(
                status="tracking", pos_enu_m=tuple(300.0 * np.array(
                    sc.ren.mount.shafts_to_direction(fr.el_shaft_rad, fr.az_shaft_rad))),
                cov_m=[4.0 if i % 7 == 0 else 0.0 for i in range(36)], t_sample_ns=fr.t_ns, seq=k), fr.t_ns)
        out = tr_.process(fr)
        found += out.found
        reasons[out.reason] = reasons.get(out.reason, 0) + 1
        cloudy += float(fr.gray[10:].std()) > 6.0
    assert found == 0, reasons
    assert cloudy >= 200, cloudy     # clouds were in view
    assert tr_.state in ("searching", "lost")


def test_a_separate_object_beside_the_target_stays_a_blob_a_fragment_joined_to_it_does_not():
    """GIVEN a rendered target (40 px) WHEN a small dark object (a bird, a
    tenth of its support) sits 4 px beyond its box with sky between them
    THEN it is a blob of its own (before, it was swallowed as a fragment of
    the target: the lock did not see it coming until it had merged into the
    target's blob and pulled its centroid); WHEN the same object is joined
    to the target by a faint bridge (above the support level, below the
    detection level: a thin tail split off by the threshold) THEN it is part
    of the target's blob, not a candidate."""
    g, det, res, b, app, tr = _look_and_frame(span=40.0)
    sky = int(np.median(g))
    x1, yc = b.bbox[2], int(round(b.y_px))
    g2 = g.copy()
    g2[yc - 3:yc + 4, x1 + 4:x1 + 10] = max(sky - 60, 0)             # the bird: 6 x 7 px, 4 px of sky away
    res2 = Detector(MASK).detect(g2)
    near = [o for o in res2.blobs if o.bbox[0] < x1 + 20 and o.bbox[2] > b.bbox[0] - 10
            and o.bbox[1] < b.bbox[3] + 10 and o.bbox[3] > b.bbox[1] - 10]
    assert len(near) == 2, [(o.x_px, o.y_px, o.support_px) for o in near]
    bird = min(near, key=lambda o: o.support_px)
    assert bird.x_px > x1 + 4 and bird.support_px < 0.25 * b.support_px
    tgt = max(near, key=lambda o: o.support_px)
    assert math.hypot(tgt.x_px - b.x_px, tgt.y_px - b.y_px) < 0.1
    # joined at the support level (k_sigma_low < bridge < k_sigma noise sigmas): one object
    bridge = int(round(3.5 * res.noise_dn))
    g3 = g2.copy()
    g3[yc - 1:yc + 1, x1 - 2:x1 + 5] = np.minimum(g3[yc - 1:yc + 1, x1 - 2:x1 + 5], sky - bridge)
    res3 = Detector(MASK).detect(g3)
    near3 = [o for o in res3.blobs if o.bbox[0] < x1 + 20 and o.bbox[2] > b.bbox[0] - 10
             and o.bbox[1] < b.bbox[3] + 10 and o.bbox[3] > b.bbox[1] - 10]
    assert len(near3) == 1, [(o.x_px, o.y_px, o.support_px) for o in near3]


# ---- lock ---------------------------------------------------------------------------
def test_lock_acquired_with_sigma_confidence_and_the_boresight_used():
    sc = _Scene(seed=2)
    tr_ = sc.tracker()
    n = 0
    for k in range(25):
        fr, tr = sc.frame(k)
        out = tr_.process(fr)
        if out.found:
            n += 1
            assert out.lock_state == "tracking" and out.track_seq == k + 1
            assert out.sigma_x_rad > 0 and out.sigma_y_rad > 0 and 0 < out.confidence <= 1
            assert (out.az_shaft_rad, out.el_shaft_rad) == (fr.az_shaft_rad, fr.el_shaft_rad)
            assert abs(out.offset_x_rad - tr.target_offset_x_rad) < 3 * max(tr.size_px, 4) / sc.cam.focal_px(sc.hfov)
    assert n >= 20


def test_a_bird_crossing_near_the_prediction_does_not_take_the_lock():
    """GIVEN a locked target WHEN a bird crosses right past its line of sight
    THEN no found detection is on the bird (all within 1 px of the target),
    and the lock is held (or retaken on the target) after it has passed."""
    birds = [[2.0, 3.0, -0.9, 0.12, 0.6, 0.0, 40.0, 0.35], [2.5, 3.0, 0.9, -0.1, -0.6, 0.05, 30.0, 0.3]]
    sc = _Scene(seed=3, bird_list=birds)
    tr_ = sc.tracker()
    near = 0
    for k in range(int(6.5 * sc.fps)):
        fr, tr = sc.frame(k)
        out = tr_.process(fr)
        d = tr.distractors_uv_px
        if any(math.hypot(d[2 * i] - tr.centroid_u_px, d[2 * i + 1] - tr.centroid_v_px) < 3 * tr.size_px
               for i in range(len(d) // 2)):
            near += 1
        if out.found:
            assert _err(out, tr) < 1.0, (k, _err(out, tr), d)
    assert near >= 3
    assert out.found and out.lock_state == "tracking"


def test_a_bird_merged_into_the_targets_blob_is_split_off_at_the_target_never_the_bird():
    """GIVEN a locked target WHEN a bird crosses so close that their blobs
    merge into one (its centroid pulled toward the bird, its size jumping)
    THEN the tracker splits the target off at its last clean appearance on
    the predicted path: those detections (reason "split") are within 1 px of
    the target's own centroid and never nearer the bird; with splitting off
    (split_max_mismatch=0) the same frames give no detection."""
    birds = [[2.0, 3.0, -0.9, 0.12, 0.6, 0.0, 40.0, 0.35], [2.5, 3.0, 0.9, -0.1, -0.6, 0.05, 30.0, 0.3]]

    def run(**lock):
        sc = _Scene(seed=3, bird_list=birds)
        trk = sc.tracker(**lock)
        splits = []
        for k in range(int(4.5 * sc.fps)):
            fr, tr = sc.frame(k)
            out = trk.process(fr)
            if out.found and out.reason == "split":
                d = tr.distractors_uv_px
                # only where something merged with the target: a bird near it
                assert any(math.hypot(d[2 * i] - tr.centroid_u_px, d[2 * i + 1] - tr.centroid_v_px)
                           < 2 * tr.size_px for i in range(len(d) // 2)), (k, d)
                e = _err(out, tr)
                assert e < 1.0, (k, e)
                assert all(math.hypot(out.centroid_x_px - d[2 * i], out.centroid_y_px - d[2 * i + 1]) > e
                                 for i in range(len(d) // 2))
                # the merged blob's size, not the target's, would have been reported
                assert out.size_px <= 1.5 * tr.size_px + 3.0
                splits.append(k)
        return splits, trk.counts

    splits, counts = run()
    assert len(splits) >= 1 and counts.get("split", 0) == len(splits), (splits, counts)
    none, counts_off = run(split_max_mismatch=0.0)
    assert none == [] and "split" not in counts_off


def test_birds_crossing_a_large_target_at_tight_zoom_never_bias_the_lock():
    """GIVEN the optical benchmark's `large` sequence, seed 1 (640x360, the
    target ~50 px of silhouette at tight zoom, birds crossing it) WHEN the
    tracker runs THEN every visible frame has a detection within 2 px and
    none is more than 1 px off (centroid RMS <= 0.5 px). With the renderer
    before its motion-blur fix, a bird closing in was swallowed by the
    detector as a fragment of the target, the lock took the merged blob
    (2.7 px off) as clean and its look from it, and every later frame was a
    split 2-2.7 px off (1.53 px RMS). With the bird seen as a blob of its
    own but a stale look taken for something attached (the second after a
    merge re-armed by each refusal) the same sequence gives 77 % recall and
    a frame on a bird: this test guards the detector's fragment rule and
    the lock's stale-look escape together."""
    truths, outs, trk = _run_bench_sequence("large", 1, 640, 360)
    hit, vis, rms = _recall_and_rms(truths, outs, hit_px=2.0)
    _assert_every_detection_within(truths, outs, 1.0)
    assert vis >= 190 and hit >= 0.99 * vis, (hit, vis, trk.counts)
    assert rms <= 0.5, rms
    assert trk.counts.get("split", 0) >= 5, trk.counts     # the birds did merge into the target's blob


@pytest.mark.parametrize("seed", [1, 2])
def test_a_large_target_at_1280x720_is_followed_through_long_merges_with_birds(seed):
    """GIVEN the optical benchmark's `large` sequence at 1280x720 (the
    target ~100 px of silhouette at tight zoom, birds crossing it and merged
    with its blob for 20-40 frames at a time), seeds 1 and 2 WHEN the
    tracker runs THEN it is found within 1 px in at least 99 % of the
    frames it is visible, the first ones included, and at most 0.5 px RMS.
    Before, the splits carried the position but not the rate through a
    long merge: the path fell 0.7 px a frame behind as the target's own
    rate changed, the split's 1 px search found no minimum and the lock was
    lost (seed 1: 72 %, then retaken on a blob merged with a bird, 5.6 px
    off, 1.97 px RMS; seed 2: 91 %); and its lone blob at the track prior,
    a crossing aircraft seen side-on (104 px against a 165 px span), was
    refused as too small for a one-frame lock (3 frames acquiring)."""
    truths, outs, trk = _run_bench_sequence("large", seed, 1280, 720)
    hit, vis, rms = _recall_and_rms(truths, outs, hit_px=1.0)
    assert vis >= 95 and hit >= 0.99 * vis, (hit, vis, trk.counts)
    assert rms <= 0.5, rms
    assert trk.counts.get("split", 0) >= 20, trk.counts     # the birds did merge into the target's blob


def _look_and_frame(seed=13, span=16.0):
    """A rendered target, its detector result and its look (appearance)."""
    sc = _Scene(seed=seed, span_px=span)
    fr, tr = sc.frame(0)
    det = Detector(MASK)
    res = det.detect(fr.gray)
    b = min(res.blobs, key=lambda b: math.hypot(b.x_px - tr.centroid_u_px, b.y_px - tr.centroid_v_px))
    return fr.gray, det, res, b, appearance_of(res, b, sc.cam.focal_px(sc.hfov)), tr


def test_the_targets_look_explains_its_own_blob_but_not_a_bird_touching_it():
    """GIVEN the target's look (its residual patch) WHEN it is placed near the
    same target's blob THEN every dark pixel is explained (0); WHEN a dark
    bar (a bird's wing) touches the target THEN its pixels are not (well
    over attach_min_px), and they are outside the target's box."""
    g, det, res, b, app, tr = _look_and_frame()
    assert unexplained_px(res, app, 1, b.x_px, b.y_px, 3.0, 0.0) == 0
    g2 = g.copy()
    x1, yc = b.bbox[2], int(round(b.y_px))
    g2[yc - 1:yc + 1, x1 - 4:x1 + 12] = 40            # a wing from the target's right edge outwards
    res2 = Detector(MASK).detect(g2)
    b2 = min(res2.blobs, key=lambda o: math.hypot(o.x_px - b.x_px, o.y_px - b.y_px))
    assert b2.bbox[2] > b.bbox[2] + 8                  # one merged blob
    n = unexplained_px(res2, app, 1, b2.x_px, b2.y_px, 3.0, 0.0, b2.bbox)
    assert n >= LockParams().attach_min_px, n


def test_the_robust_match_finds_the_target_under_a_bird_crossing_its_outline():
    """GIVEN the target's look WHEN a dark bar crosses its outline (a bird
    merged into its blob, covering part of it) THEN the robust match (the
    pixels darker than the look left out, a darker frame counted at most
    thr) finds the target within 0.35 px of its true centroid and reports
    the foreign pixels, matching well enough to split; the plain SSD match's
    mismatch is too large to split at all."""
    g, det, res, b, app, tr = _look_and_frame()
    g2 = g.copy()
    xc, y0 = int(round(b.x_px)), b.bbox[1]
    g2[y0 - 6:b.bbox[3] + 6, xc + 3:xc + 5] = 40       # a bird's body across the target, beside its centre
    res2 = Detector(MASK).detect(g2)
    m = match_appearance_robust(res2, app, 1, b.x_px + 0.3, b.y_px - 0.3, 2.0)
    lp = LockParams()
    assert m is not None and m[4] > 0 and m[2] <= lp.split_max_mismatch and m[3] <= lp.split_max_excluded, m
    assert math.hypot(m[0] - b.x_px, m[1] - b.y_px) < 0.35, m
    # the plain SSD match cannot tell the bar from the target: refused
    plain = match_appearance(res2, app, 1, b.x_px + 0.3, b.y_px - 0.3, 2.0)
    assert plain is None or plain[2] > lp.split_max_mismatch, plain


def test_an_aircraft_crossing_the_targets_outline_never_pulls_the_detection():
    """GIVEN a locked target WHEN a second (fainter, farther) aircraft crosses
    right over it THEN every detection stays within 0.8 px of the target's
    centroid and nearer to it than to the other aircraft (the pull test
    and the split, not the merged blob's centroid; while their centres are
    within a pixel either is as near) and most of the crossing frames still
    give a detection."""
    sc = _Scene(seed=14, fps=25.0, span_px=18.0, second_aircraft_list=[[0.6, 2.4, -1.0, 0.35, 0.8, -0.3, 700.0, 2.0]])
    trk = sc.tracker()
    near = found_near = 0
    for k in range(int(3.2 * sc.fps)):
        fr, tr = sc.frame(k)
        out = trk.process(fr)
        d = tr.distractors_uv_px
        close = any(math.hypot(d[2 * i] - tr.centroid_u_px, d[2 * i + 1] - tr.centroid_v_px) < tr.size_px
                    for i in range(len(d) // 2))
        near += close
        if out.found:
            e = _err(out, tr)
            assert e < 0.8, (k, e, out.reason, d)
            assert all(math.hypot(out.centroid_x_px - d[2 * i], out.centroid_y_px - d[2 * i + 1]) > e
                       for i in range(len(d) // 2)
                       if math.hypot(d[2 * i] - tr.centroid_u_px, d[2 * i + 1] - tr.centroid_v_px) > 1.0), (k, e, d)
            found_near += close
    assert near >= 8 and found_near >= 0.8 * near, (near, found_near)


class _Receding(_Scene):
    """The target flying away fast: its range grows a fixed factor a frame
    (the benchmark's 1280x720 size sweep: about 8 % a frame)."""

    def __init__(self, span0_px, growth, **kw):
        super().__init__(**kw)
        self.r0, self.growth = self.range_m * 14.0 / span0_px, growth

    def frame(self, k, **kw):
        self.range_m = self.r0 * self.growth ** k
        return super().frame(k, **kw)


def test_a_target_shrinking_fast_with_range_keeps_the_lock():
    # 130 -> 5 px across in 40 frames at 1280x720: the blob's border (blur,
    # JPEG, the threshold) does not shrink with the range the locked area is
    # scaled by; the shrinking target must not be taken for a merged one
    sc = _Receding(180.0, 1.088, seed=3, w=1280, h=720, hfov_deg=10.0, fps=25.0)
    trk = sc.tracker()
    found, reasons = 0, []
    n = 40
    for k in range(n):
        fr, tr = sc.frame(k)
        out = trk.process(fr)
        assert tr.hidden_fraction == 0.0 and tr.size_px >= 5, (k, tr.size_px)
        if out.found:
            found += 1
            assert _err(out, tr) < 1.0, (k, out, tr)
        else:
            reasons.append((k, out.reason, round(tr.size_px)))
    assert found >= n - 2, reasons     # the first frame may only start the lock
    assert trk.counts.get("lock_lost", 0) == 0 and trk.state == "tracking", reasons


def test_hidden_by_a_cloud_gives_no_detection_and_is_reacquired_within_half_a_second():
    sc = _Scene(seed=4)
    t_c = 2.5
    az, el = sc.target_dir(t_c)
    sc = _Scene(seed=4, clouds=[[math.degrees(az), math.degrees(el), 0.9, 1.6]], wind_deg_s=0.0)
    tr_ = sc.tracker()
    hidden_seen, t_out, t_back = False, None, None
    for k in range(int(6 * sc.fps)):
        fr, tr = sc.frame(k)
        out = tr_.process(fr)
        t = k / sc.fps
        if tr.hidden_fraction >= 0.95:
            hidden_seen = True
            assert not out.found and out.reason, (k, out)
        elif hidden_seen and tr.hidden_fraction <= 0.5 and t_out is None:
            t_out = t
        if t_out is not None and t_back is None and out.found:
            assert _err(out, tr) < 1.0
            t_back = t
    assert hidden_seen and t_out is not None and t_back is not None
    assert t_back - t_out <= 0.5, (t_out, t_back)


@pytest.mark.parametrize("seed", [4, 5])
def test_a_target_coming_out_of_a_cloud_is_retaken_at_its_clean_size(seed):
    # 1280x720, a cloud grazing the path: the target is retaken while still
    # partly hidden (a small blob) and its blob grows back to the size it
    # had before the cloud; that must not be refused (merged, size_jump)
    # against the partly hidden size or look it was retaken with
    sc = _Scene(seed=seed, w=1280, h=720, span_px=36.0, fps=25.0)
    az, el = sc.target_dir(2.0)
    sc = _Scene(seed=seed, w=1280, h=720, span_px=36.0, fps=25.0,
                clouds=[[math.degrees(az), math.degrees(el) + 0.25, 0.6, 1.0]], wind_deg_s=0.0)
    trk = sc.tracker()
    hidden_seen, missed, out_frames = False, [], 0
    for k in range(int(4.5 * sc.fps)):
        fr, tr = sc.frame(k)
        out = trk.process(fr)
        if tr.hidden_fraction >= 0.6:
            hidden_seen = True
        if hidden_seen and tr.hidden_fraction <= 0.3:
            # coming out and out of the cloud: found, at the target
            out_frames += 1
            if not (out.found and _err(out, tr) <= 1.0):
                missed.append((k, out.reason, round(tr.hidden_fraction, 2)))
    assert hidden_seen and out_frames >= 40, out_frames
    assert len(missed) <= 2, missed


def _cloud_gap_scene(**optical):
    """1280x720: the target goes behind a cloud for over a second (the lock
    is lost), then comes out into the gap between two clouds above and below
    its path, narrower than the detector's closing: the gap and the target
    are one blob there, far larger than the target."""
    sc = _Scene(seed=4, w=1280, h=720, span_px=36.0, fps=25.0)
    (az_a, el_a), (az_b, el_b) = sc.target_dir(1.2), sc.target_dir(2.4)
    clouds = [[math.degrees(az_a), math.degrees(el_a), 0.9, 1.6],
              [math.degrees(az_b), math.degrees(el_b) + 0.55, 0.6, 1.0],
              [math.degrees(az_b), math.degrees(el_b) - 0.55, 0.6, 1.0]]
    return _Scene(seed=4, w=1280, h=720, span_px=36.0, fps=25.0, clouds=clouds, wind_deg_s=0.0, **optical)


def test_the_detectors_second_look_with_a_thin_closing_separates_the_target_from_a_cloud_gap():
    """GIVEN a frame with the target in the gap between two clouds WHEN the
    detector looks with the closing its expected size asks for THEN the gap
    and the target are one blob far larger than the target; WHEN it looks
    again with a closing just wider than the target's thickness (kernel_px)
    THEN the target is a blob of its own, its centroid within 0.3 px of the
    truth, and the first look's noise refresh is not disturbed."""
    sc = _cloud_gap_scene()
    fr, tr = sc.frame(60)
    assert tr.hidden_fraction < 0.05
    u, v, exp = tr.centroid_u_px, tr.centroid_v_px, tr.size_px + 3.0
    det = Detector(MASK)
    roi = (int(u - 80), int(v - 80), int(u + 80), int(v + 80))
    first = det.detect(fr.gray, roi=roi, size_hint_px=exp)
    big = [b for b in first.blobs if b.bbox[0] <= u <= b.bbox[2] and b.bbox[1] <= v <= b.bbox[3]]
    assert big and big[0].support_px > 5 * tr.area_px and big[0].size_px > 1.6 * exp, first.blobs
    n, noise = det._n, dict(det._noise)
    second = det.detect(fr.gray, roi=roi, size_hint_px=exp, kernel_px=0.3 * exp + 8.0)
    assert det._n == n and det._noise == noise
    near = [b for b in second.blobs if math.hypot(b.x_px - u, b.y_px - v) < 0.3]
    assert near and near[0].size_px <= 1.4 * exp, second.blobs


def test_a_target_coming_out_of_a_cloud_into_a_gap_between_two_clouds_is_found():
    """GIVEN the target out of a long cloud occlusion into a gap between two
    clouds that the background's closing fills (gap + target one large blob)
    WHEN the tracker runs THEN it is found at the target (within 1 px) in
    every visible frame from the cloud's exit on but one, by the thin second
    look, and never anywhere else (before: refused for its size until it
    left the gap)."""
    sc = _cloud_gap_scene()
    trk = sc.tracker()
    missed, visible = [], 0
    for k in range(int(3.5 * sc.fps)):
        fr, tr = sc.frame(k)
        out = trk.process(fr)
        if out.found:
            assert math.isfinite(tr.centroid_u_px) and _err(out, tr) < 3.0, (k, out.reason, tr.hidden_fraction)
        if k >= 30 and tr.in_frame and tr.hidden_fraction <= 0.5:
            visible += 1
            if not (out.found and _err(out, tr) <= 1.0):
                missed.append((k, out.reason, round(tr.hidden_fraction, 2)))
    assert visible >= 40 and trk.counts.get("thin", 0) >= 5, (visible, trk.counts)
    assert len(missed) <= 1, missed


def test_a_bird_crossing_the_cloud_gap_never_takes_the_thin_look():
    """GIVEN the cloud-gap scene and a large bird (40 m, 0.35 m span) crossing
    the target's path in the gap, once over it and once just above and below
    WHEN the tracker runs THEN no detection is nearer the bird than the
    target or off the target: the thin look's blobs must match the target's
    stored look (a bird's does not)."""
    for y0_deg in (0.0, 0.15, -0.2):
        sc = _cloud_gap_scene(bird_list=[[1.9, 1.6, -0.8, y0_deg, 1.0, 0.0, 40.0, 0.35]])
        trk = sc.tracker()
        bird_frames = 0
        for k in range(int(3.5 * sc.fps)):
            fr, tr = sc.frame(k)
            out = trk.process(fr)
            d = tr.distractors_uv_px
            bird_frames += bool(d)
            if out.found:
                e = _err(out, tr)
                assert e < 3.0, (y0_deg, k, e, out.reason)
                if d:
                    assert e <= math.hypot(out.centroid_x_px - d[0], out.centroid_y_px - d[1]), (y0_deg, k, out.reason)
        assert bird_frames >= 30 and trk.counts.get("thin_look", 0) >= 10, (bird_frames, trk.counts)


def test_after_a_second_aircraft_crosses_the_clean_target_is_not_refused_as_pulled():
    """GIVEN the optical benchmark's second-aircraft sequence (640x360, seed
    0: a second aircraft crosses the target's line of sight) WHEN the
    tracker runs THEN the target is found within 2 px in at least 98 % of
    the frames it is visible and no detection is on the other aircraft (a
    look match that leaves out most of the look, the other aircraft's
    pixels near, says nothing about a pull: before, 16 clean frames after
    the crossing were refused as `merged`, 91 %)."""
    truths, outs, trk = _run_bench_sequence("second", 0, 640, 360)
    hit, vis, rms = _recall_and_rms(truths, outs, hit_px=2.0)
    _assert_never_nearer_a_distractor(truths, outs)
    assert vis >= 150 and hit >= 0.98 * vis, (hit, vis)


@pytest.mark.parametrize("seed", [1, 2])
def test_a_bird_beside_the_target_as_a_blob_of_its_own_neither_refuses_it_nor_pulls_it(seed):
    """GIVEN the optical benchmark's birds sequence (640x360, seeds 1 and 2:
    birds cross near the target, some frames a separate blob a few pixels
    beside it, some merged with it) WHEN the tracker runs THEN the target is
    found within 2 px in at least 99 % of the frames it is visible, never
    nearer a bird than the target (beyond 1 px), and the centroid error is
    at most 0.5 px RMS. Before, the bird's own blob inside the attach
    test's margin made the clean target "merged" (97.0 / 97.5 %), and on
    seed 2 the lock, its look gone stale over those frames, then took the
    merged bird + target blob as clean: 20 frames 1.3-2.1 px off toward
    the bird (0.62 px RMS)."""
    truths, outs, trk = _run_bench_sequence("birds", seed, 640, 360)
    hit, vis, rms = _recall_and_rms(truths, outs, hit_px=2.0)
    _assert_never_nearer_a_distractor(truths, outs)
    assert vis >= 150 and hit >= 0.99 * vis, (hit, vis)
    assert rms <= 0.5, rms


def test_one_compact_blob_alone_at_the_track_prior_takes_the_lock_on_its_first_frame():
    """GIVEN a track prior and, in its gate, only the aircraft (compact, of
    the size its wingspan has at the track's range) WHEN the first frame
    comes THEN it is a detection with the lock taken (no frames lost to
    acquisition); with sole_acquire_frames=3 the first two frames are
    'acquiring' as without the rule."""
    sc = _Scene(seed=2)
    fr, tr = sc.frame(0)
    out = sc.tracker().process(fr)
    assert out.found and out.lock_state == "tracking" and _err(out, tr) < 1.0, out
    slow = sc.tracker(sole_acquire_frames=3)
    outs = [slow.process(sc.frame(k)[0]) for k in range(4)]
    assert [o.found for o in outs] == [False, False, True, True] and outs[0].reason == "acquiring"


def test_a_second_blob_in_the_prior_gate_makes_the_lock_wait_for_consistent_frames():
    """GIVEN a track prior and a bird in its gate beside the aircraft from
    the first frame WHEN the tracker starts THEN the first frame gives no
    detection (two blobs: neither is taken on one frame's evidence), and no
    detection in the run is on the bird."""
    birds = [[0.0, 3.0, -1.2, 0.3, 0.2, 0.0, 40.0, 0.35]]
    sc = _Scene(seed=5, bird_list=birds)
    trk = sc.tracker()
    for k in range(12):
        fr, tr = sc.frame(k)
        out = trk.process(fr)
        if k == 0:
            d = tr.distractors_uv_px
            assert len(d) == 2 and math.hypot(d[0] - tr.centroid_u_px, d[1] - tr.centroid_v_px) > 20
            assert not out.found and out.n_candidates >= 2, out
        if out.found:
            assert _err(out, tr) < 1.0, (k, _err(out, tr))


def test_the_track_velocity_gives_a_new_lock_its_angular_rate():
    """GIVEN a fast crossing (the aircraft moves many pixels a frame) WHEN the
    lock is taken on the first frame THEN the next frames are found (the new
    lock's path starts at the track velocity's angular rate, not at rest)."""
    sc = _Scene(seed=7, span_px=16.0)
    sc.w_az = math.radians(12.0)
    trk = sc.tracker()
    outs = []
    for k in range(6):
        fr, tr = sc.frame(k)
        outs.append(trk.process(fr))
        assert outs[-1].found and _err(outs[-1], tr) < 1.0, (k, outs[-1].reason)
    assert trk.counts.get("lock_acquired") == 1


def test_without_a_prior_it_locks_only_after_consistent_frames():
    sc = _Scene(seed=6)
    tr_ = sc.tracker(acquire_frames=3)
    outs = [tr_.process(sc.frame(k, prior=False)[0]) for k in range(10)]
    assert [o.found for o in outs[:2]] == [False, False] and all(o.found for o in outs[3:])
    assert all(o.track_seq == -1 for o in outs)


def test_nan_prior_and_missing_feedback_mean_no_prior_not_a_crash():
    sc = _Scene(seed=8)
    tr_ = sc.tracker()
    fr, _ = sc.frame(0)
    bad = M.TrackState(status="tracking", pos_enu_m=(math.nan, 0.0, 0.0), t_sample_ns=fr.t_ns)
    assert predict_track(bad, fr.t_ns) is None
    assert predict_track(M.TrackState(status="lost", pos_enu_m=(100.0, 0, 0), t_sample_ns=fr.t_ns), fr.t_ns) is None
    fr.az_shaft_rad = math.nan
    out = tr_.process(fr)
    assert out.track_seq == -1 and math.isnan(out.az_shaft_rad) and out.reason in ("acquiring", "")
    fr.hfov_rad = math.nan
    out = tr_.process(fr)
    assert not out.found and out.reason == "no_fov"


# ---- bad frames ------------------------------------------------------------------------
def test_bad_frames_give_no_detection_with_a_reason_and_are_counted():
    good = _Scene(seed=9).frame(0, target=False)[0].gray
    assert frame_problem(good, 640, 360) == ""
    assert frame_problem(np.zeros((360, 640), np.uint8), 640, 360) == "blank"
    assert frame_problem(np.full((360, 640), 255, np.uint8), 640, 360) == "saturated"
    assert frame_problem(good[:, :320].copy(), 640, 360) == "wrong_size"
    torn = good.copy()
    torn[200:] = 128
    assert frame_problem(torn, 640, 360) == "torn"
    tr = OpticalTracker(CameraModel(640, 360))
    for g, why in ((np.zeros((360, 640), np.uint8), "blank"), (torn, "torn"),
                   (good[:100].copy(), "wrong_size")):
        out = tr.process(FrameIn(t_ns=1, frame_counter=0, gray=g, hfov_rad=0.3))
        assert not out.found and out.reason == why
    assert tr.counts["blank"] == 1 and tr.counts["torn"] == 1 and tr.counts["wrong_size"] == 1


def test_masked_rectangles_are_never_detected():
    g = _Scene(seed=10).frame(123456, target=False)[0].gray     # the counter's cells in the corner
    assert any(b.x_px < 66 and b.y_px < 10 for b in Detector().detect(g).blobs)
    assert not Detector(MASK).detect(g).blobs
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


def test_while_zooming_the_sigma_grows_with_the_offset():
    """GIVEN the same frames WHEN the lens is zooming (relative FOV uncertainty)
    THEN the reported sigma of an off-centre target is larger, by about the
    FOV uncertainty times its offset."""
    sc = _Scene(seed=12)
    a, b = sc.tracker(), sc.tracker()
    for k in range(8):
        fr, _ = sc.frame(k)
        oa = a.process(fr)
        fr.zooming, fr.fov_rel_sigma = True, 0.05
        ob = b.process(fr)
    assert oa.found and ob.found and ob.zooming and not oa.zooming
    assert ob.sigma_x_rad > oa.sigma_x_rad
    assert ob.sigma_x_rad == pytest.approx(math.hypot(oa.sigma_x_rad, 0.05 * abs(ob.offset_x_rad)), rel=0.05)


def _run_bench_sequence(kind: str, seed: int, w: int, h: int):
    """The optical benchmark's sequence run through the lock as the bench
    does -> (the sequence's truths, the lock's outputs, the tracker)."""
    from bench.bench_optical import counter_mask, make_sequence
    seq = make_sequence(kind, seed, 200 if w == 640 else 100, w, h)
    trk = OpticalTracker(CameraModel(w, h), detector=DetectorParams(mask_rects=counter_mask()))
    outs = []
    for k, (jpg, (t_ns, az, el, azr, elr, hfov, ts)) in enumerate(zip(seq.jpegs, seq.inputs)):
        g = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_GRAYSCALE)
        outs.append(trk.process(FrameIn(t_ns=t_ns, frame_counter=k, gray=g, az_shaft_rad=az, el_shaft_rad=el,
                                        az_rate_rad_s=azr, el_rate_rad_s=elr, hfov_rad=hfov,
                                        prior=predict_track(ts, t_ns))))
    return seq.truth, outs, trk


def _recall_and_rms(truths, outs, hit_px: float = 2.0) -> tuple:
    vis = hit = 0
    errs = []
    for tr, out in zip(truths, outs):
        if out.found:
            errs.append(_err(out, tr))
        if tr.in_frame and tr.hidden_fraction <= 0.5 and tr.size_px >= 4:
            vis += 1
            hit += bool(out.found and _err(out, tr) <= hit_px)
    return hit, vis, math.sqrt(sum(e * e for e in errs) / max(len(errs), 1))


def _assert_never_nearer_a_distractor(truths, outs) -> None:
    """No detection more than 1 px off the target and nearer a distractor's centre."""
    for k, (tr, out) in enumerate(zip(truths, outs)):
        if out.found:
            e = _err(out, tr)
            d = tr.distractors_uv_px
            assert not d or e <= 1.0 or e <= min(math.hypot(out.centroid_x_px - d[2 * i], out.centroid_y_px - d[2 * i + 1])
                                                 for i in range(len(d) // 2)), (k, e, out.reason)


def _assert_every_detection_within(truths, outs, max_err_px: float) -> None:
    for k, (tr, out) in enumerate(zip(truths, outs)):
        if out.found:
            e = _err(out, tr)
            assert e <= max_err_px, (k, e, out.reason)


def test_after_a_second_aircraft_leaves_the_target_a_look_it_spoilt_is_not_kept_by_splits():
    """GIVEN the optical benchmark's second-aircraft sequence (640x360, seed
    4) WHEN the tracker runs THEN the centroid error is at most 0.4 px RMS.
    Before, the look taken from blobs the leaving aircraft was still part
    of made the clean target, alone again, "pulled" every frame after the
    crossing, and the splits on that look, 1.0-1.4 px off, ran to the end
    of the sequence (0.83 px RMS): a blob alone, its core and support no
    larger than the look's, has nothing that could pull it."""
    truths, outs, trk = _run_bench_sequence("second", 4, 640, 360)
    hit, vis, rms = _recall_and_rms(truths, outs)
    assert vis >= 150 and hit >= 0.99 * vis, (hit, vis)
    assert rms <= 0.4, rms
    assert trk.counts.get("stale_look", 0) >= 1, trk.counts


def test_a_second_aircraft_joining_the_targets_blob_never_becomes_its_look():
    """GIVEN the optical benchmark's second-aircraft sequence (640x360, seed
    0: the other aircraft passes over the target and out again, one blob
    with it for ~10 frames, its support growing 55 -> 91 px) WHEN the
    tracker runs THEN the centroid error is at most 0.4 px RMS, never 1.5
    px. Before, each of those blobs became the target's look, the look
    then explained the other aircraft, the attach and pull tests let the
    next blob through (0.8-1.4 px off) and 40 frames of splits on that look
    followed, 1.2-1.6 px off (0.67 px RMS)."""
    truths, outs, trk = _run_bench_sequence("second", 0, 640, 360)
    hit, vis, rms = _recall_and_rms(truths, outs)
    assert vis >= 150 and hit >= 0.98 * vis, (hit, vis)
    assert rms <= 0.4, rms
    assert max(_err(o, tr) for tr, o in zip(truths, outs) if o.found) < 1.5


@pytest.mark.parametrize("seed", [0, 3])
def test_a_small_target_whose_support_grows_at_the_fringe_only_is_not_merged(seed):
    """GIVEN the optical benchmark's size sweep at 1280x720 (seeds 0 and 3:
    the target shrinking through 10 px and 4 px, alone in the sky) WHEN the
    tracker runs THEN it is found in every frame it is visible. Before, a
    frame whose support (above the low threshold) grew by noise at its
    fringe, 55 -> 69 px with its core 45 -> 44 px, was refused as `merged`
    (98.99 / 97.98 %)."""
    truths, outs, trk = _run_bench_sequence("sizes", seed, 1280, 720)
    hit, vis, rms = _recall_and_rms(truths, outs)
    assert vis >= 90 and hit == vis, (hit, vis, [k for k, o in enumerate(outs) if not o.found])
    assert rms <= 0.2, rms


@pytest.mark.parametrize("w,h", [(640, 360), (1280, 720)])
def test_a_target_coming_out_of_a_cloud_edge_is_retaken_on_its_look(w, h):
    """GIVEN the optical benchmark's clouds sequence, seed 2 (the target out
    of a full occlusion past a cloud's edge) WHEN the tracker runs THEN it
    is found in at least 99 % of the frames it is visible, within 2 px,
    at most 0.3 px RMS, and no frame is a detection away from it. Before,
    the lock coasting after the occlusion, the target's blob 28-48 % hidden
    on the cloud's edge was refused as `cloud_edge` (98.9 / 97.4 %); the
    target's look now takes it back there, its visible centroid not held
    against the whole look (pulled) while it grows back."""
    truths, outs, trk = _run_bench_sequence("clouds", 2, w, h)
    hit, vis, rms = _recall_and_rms(truths, outs)
    assert hit >= 0.99 * vis, (hit, vis, [k for k, o in enumerate(outs) if not o.found])
    assert rms <= 0.3, rms
    assert all(_err(o, tr) <= max(3.0, tr.size_px) for tr, o in zip(truths, outs) if o.found)
