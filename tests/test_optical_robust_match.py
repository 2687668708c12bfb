"""The robust appearance match (common/optical/detect.py
`match_appearance_robust`) computed by correlations and a list of the
clamped pixel pairs gives the same answer as the straightforward search it
replaced (every pixel of the look at every shift, kept here as the
reference), on rendered frames: a large target at tight zoom matched from
predictions off by up to its search radius (its own displaced pixels are
"foreign" there), bars and rendered birds merged into its blob."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.optical import detect
from common.optical import lock as lock_mod
from bench.bench_optical import full_search_robust_match
from common.optical.detect import Detector, appearance_of, match_appearance_robust
from tests.test_optical_core import MASK, _Scene


def _compare(calls) -> dict:
    """Both matches on every call: the same None-ness, (u, v) within 1e-3
    px, mismatch and excluded within 1e-5 (relative to 1), foreign equal.
    -> counts of the kinds of answers seen."""
    seen = {"none": 0, "plain": 0, "robust": 0}
    for args, kw in calls:
        ref = full_search_robust_match(*args, **kw)
        new = match_appearance_robust(*args, **kw)
        assert (ref is None) == (new is None), (ref, new, args[3:], kw)
        if ref is None:
            seen["none"] += 1
            continue
        assert abs(new[0] - ref[0]) <= 1e-3 and abs(new[1] - ref[1]) <= 1e-3, (ref, new)
        assert abs(new[2] - ref[2]) <= 1e-5 * max(1.0, abs(ref[2])), (ref, new)
        assert abs(new[3] - ref[3]) <= 1e-5, (ref, new)
        assert new[4] == ref[4], (ref, new)
        seen["robust" if ref[4] or ref[3] else "plain"] += 1
    return seen


def _large_target(span_px=110.0, seed=21):
    """A large target at tight zoom: its look from frame 0, frames 1.. later
    (moved, its silhouette turned a little) with their detector results."""
    sc = _Scene(seed=seed, hfov_deg=10.0, span_px=span_px)
    det = Detector(MASK)
    fr, tr = sc.frame(0)
    res = det.detect(fr.gray, size_hint_px=span_px)
    b = min(res.blobs, key=lambda b: math.hypot(b.x_px - tr.centroid_u_px, b.y_px - tr.centroid_v_px))
    app = appearance_of(res, b, sc.cam.focal_px(sc.hfov))
    later = []
    for k in (2, 5):
        fr, tr = sc.frame(k)
        later.append((det.detect(fr.gray, size_hint_px=span_px), tr))
    return sc, app, later


def test_same_answer_as_the_full_search_on_a_large_target_predicted_off_by_up_to_its_radius():
    """GIVEN a large rendered target's look (60-90 px across) and later frames
    WHEN it is matched from predictions off the truth by up to the search
    radius the lock uses at that size (a quarter of it: the displaced
    target's own pixels are foreign at the prediction, the robust path
    proper) THEN the answer is the reference search's, call for call, and
    both the robust and the plain path were exercised."""
    sc, app, later = _large_target()
    assert app is not None and app.size_px >= 60, app and app.size_px
    radius = 0.25 * app.size_px
    rng = np.random.default_rng(5)
    calls = []
    for res, tr in later:
        for _ in range(9):
            ox, oy = rng.uniform(-radius, radius), rng.uniform(-0.4 * radius, 0.4 * radius)
            calls.append(((res, app, 1, tr.centroid_u_px + ox, tr.centroid_v_px + oy, radius), {}))
        calls.append(((res, app, 1, tr.centroid_u_px + 0.3, tr.centroid_v_px - 0.2, 3.0), {}))
        calls.append(((res, app, 1, tr.centroid_u_px + 4.0, tr.centroid_v_px + 1.0, radius),
                      {"extent_px": 0.5 * app.size_px + 1.0}))
    seen = _compare(calls)
    assert seen["robust"] >= 5, seen


@pytest.mark.parametrize("pairs_per_chunk", [None, 64])
def test_same_answer_on_a_bar_merged_into_the_large_targets_blob(pairs_per_chunk, monkeypatch):
    """GIVEN the large target WHEN a dark bar (a bird's body) crosses its
    outline and a second one touches a wing tip THEN the match is the
    reference's from a few predictions and search radii (also with the
    clamped pairs listed in many small chunks)."""
    if pairs_per_chunk:
        monkeypatch.setattr(detect, "_PAIRS_PER_CHUNK", pairs_per_chunk)
    sc, app, later = _large_target(span_px=100.0, seed=22)
    res0, tr = later[0]
    fr, _ = sc.frame(2)
    g = fr.gray.copy()
    xc, yc = int(round(tr.centroid_u_px)), int(round(tr.centroid_v_px))
    g[yc - 14:yc + 14, xc + 6:xc + 9] = 40
    g[yc - 2:yc + 1, xc - int(0.5 * tr.size_px) - 10:xc - int(0.5 * tr.size_px) + 3] = 60
    res = Detector(MASK).detect(g, size_hint_px=100.0)
    calls = [((res, app, 1, tr.centroid_u_px + dx, tr.centroid_v_px + dy, rad), {})
             for dx, dy in ((0.3, -0.2), (2.6, 1.1), (-5.0, 0.5)) for rad in (2.0, 6.0, 0.25 * app.size_px)]
    seen = _compare(calls)
    assert seen["robust"] >= 5, seen


@pytest.mark.parametrize("direct_max", [None, 0])
def test_same_answer_on_every_robust_match_the_lock_makes_while_birds_merge(direct_max, monkeypatch):
    """GIVEN the lock tracking a target that rendered birds cross (their
    blobs merge with its own) WHEN every call the lock makes to the robust
    match is replayed through the reference THEN each answer is the same
    (also with the correlations used for these small looks, where the
    direct sum is the cheaper and taken by default)."""
    if direct_max is not None:
        monkeypatch.setattr(detect, "_DIRECT_MAX", direct_max)
    birds = [[2.0, 3.0, -0.9, 0.12, 0.6, 0.0, 40.0, 0.35], [2.5, 3.0, 0.9, -0.1, -0.6, 0.05, 30.0, 0.3]]
    sc = _Scene(seed=3, bird_list=birds)
    trk = sc.tracker()
    calls = []
    orig = lock_mod.match_appearance_robust

    def recording(*args, **kw):
        calls.append((args, kw))
        return orig(*args, **kw)
    mp = pytest.MonkeyPatch()
    mp.setattr(lock_mod, "match_appearance_robust", recording)
    try:
        for k in range(int(4.5 * sc.fps)):
            fr, _ = sc.frame(k)
            trk.process(fr)
    finally:
        mp.undo()
    assert trk.counts.get("split", 0) >= 1, trk.counts     # the merge happened and was split
    seen = _compare(calls)
    assert seen["robust"] >= 1, seen
