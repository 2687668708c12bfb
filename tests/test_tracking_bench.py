"""The tracking benchmark's composer and scoring (bench/tracking/): determinism,
common random numbers, floors, and the scoring geometry. Small and fast:
short scenarios, one seed; no timing is asserted (the benchmark itself
prints figures, docs/tracking-benchmark.md)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from bench.tracking import cache
from bench.tracking import composer as C
from bench.tracking import scoring as S
from bench.tracking import suite as U
from bench.tracking.configs import FlatEarthSite, gimbal_floor, original, ours
from common.estimation.fixes import FixConverter
from common.models.scenario import load_scenario


def _short(name="circle", duration_s=20.0, seed=None):
    sc = replace(load_scenario(name), duration_s=duration_s)
    return C.with_seed_fit(sc, seed=seed) if seed is not None else sc


def _run(sc, cfg, fit="fast", stream=None):
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    if stream is None and cfg.kind == "tracker":
        stream = C.beacon_stream(sc, cfg.frames_version or sc.frames.version)
    ch = C.run_chain(sc, cfg, stream, truth_pos=pos)
    el, az = C.run_plant(sc, fit, ch)
    r = S.score(t, pos, el, az, ch.cmd_el_rad, ch.cmd_az_rad, C.hfov_rad(ch.zoom_pos),
                dt=1.0 / C.TICK_HZ)
    return r, ch, (el, az)


def test_composer_is_deterministic():
    sc = _short()
    r1, ch1, p1 = _run(sc, ours())
    r2, ch2, p2 = _run(sc, ours())
    assert r1 == r2
    assert np.array_equal(ch1.cmd_el_rad, ch2.cmd_el_rad) and np.array_equal(ch1.cmd_az_rad, ch2.cmd_az_rad)
    assert np.array_equal(p1[0], p2[0]) and np.array_equal(p1[1], p2[1])
    assert ch1.counters["fixes_accepted"] > 150  # 10 Hz for ~20 s, all through the real ingest core


def _enu_fixes(sc, stream, site):
    conv = FixConverter(site, 0.0)
    return {m.frame_id: np.asarray(conv.convert(m, None).pos_enu_m) for m in stream.fixes}


def test_common_random_numbers_ours_and_original_see_the_same_gps_errors_and_link():
    sc = _short("degraded_link", 30.0)
    s1 = C.beacon_stream(sc, 1)   # the original's v1 frames
    s2 = C.beacon_stream(sc, 2)   # our v2 frames
    # the same frames were lost, duplicated and delayed: the link draws per frame, not per byte
    assert {k: v for k, v in s1.link_stats.items()} == {k: v for k, v in s2.link_stats.items()}
    a, b = _enu_fixes(sc, s1, sc.site_obj), _enu_fixes(sc, s2, sc.site_obj)
    common = sorted(set(a) & set(b))
    assert len(common) > 0.9 * min(len(a), len(b))
    d = np.array([a[k] - b[k] for k in common])
    # identical GPS errors: the positions differ only by the v1 quantisation (1e-7 deg, 1 cm)
    assert np.max(np.abs(d)) < 0.02
    # and a different seed gives different errors
    s3 = C.beacon_stream(C.with_seed_fit(sc, seed=sc.seed + 1), 2)
    c = _enu_fixes(sc, s3, sc.site_obj)
    k = sorted(set(b) & set(c))
    assert np.max(np.abs(np.array([b[i] - c[i] for i in k]))) > 0.5


def test_the_gps_bias_is_shared_and_config_independent():
    sc = _short()
    t = np.arange(C.n_ticks(sc)) / C.TICK_HZ
    assert np.array_equal(C.gps_bias_at(sc, t), C.gps_bias_at(sc, t))
    assert np.array_equal(C.gps_bias_at(C.with_seed_fit(sc, fit="slow"), t), C.gps_bias_at(sc, t))


def test_floors_are_below_the_configurations():
    sc = _short("circle", 30.0)
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    gps = S.gps_floor_deg(pos, C.gps_bias_at(sc, t))[t >= S.WARMUP_S]
    gps_rms = float(np.sqrt(np.mean(gps**2)))
    floor, _, _ = _run(sc, gimbal_floor())
    for cfg in (ours(), original(0.3), original(0.5)):
        r, _, _ = _run(sc, cfg)
        assert floor["rms_deg"] < r["rms_deg"], cfg.name
        assert gps_rms < r["rms_deg"], cfg.name
    # the gimbal floor is the plant's hold error and lag only: well under a degree here
    assert floor["rms_deg"] < 1.5 and floor["in_fov"] > 0.99


def test_flat_earth_matches_wgs84_within_centimetres_at_suite_ranges():
    sc = _short()
    site = sc.site_obj
    flat = FlatEarthSite(site)
    for enu in ((100.0, 50.0, 40.0), (-450.0, 80.0, 30.0), (0.0, 600.0, 100.0)):
        lat, lon, hae = site.enu_to_geodetic(np.array(enu))
        e = flat.geodetic_to_enu(float(lat), float(lon), float(hae))
        assert np.allclose(e, enu, atol=0.05)


def test_original_config_is_pinned_and_differs_from_ours_where_it_should():
    from dataclasses import fields

    from bench.tracking.configs import ORIGINAL_ESTIMATOR_VALUES, original_pointing_values
    from common.estimation.ekf import EstimatorParams
    from common.pointing.law import PointingParams
    # every field named: a new parameter of ours cannot leak into the baseline unnoticed
    assert set(ORIGINAL_ESTIMATOR_VALUES) == {f.name for f in fields(EstimatorParams)}
    assert set(original_pointing_values(0.3)) == {f.name for f in fields(PointingParams)}
    o = original(0.3)
    assert o.estimator.accel_tau_s == 0.0  # the original predicts at constant velocity
    assert o.frames_version == 1 and o.geometry == "flat" and o.v1_latency_s == 0.0
    assert o.pointing.lead_mode == "fixed" and o.pointing.wn_rad_s == 6.0
    assert not o.pointing.rate_feedforward and o.pointing.latency_s == 0.3
    assert ours().frames_version == 2 and ours().geometry == "wgs84"
    assert cache.entry_key("c", _short(), 1, o.key(), "fast") != cache.entry_key("c", _short(), 1,
                                                                                ours().key(), "fast")
    assert cache.entry_key("c", _short(), 1, o.key(), "fast") != cache.entry_key("c", _short(), 1,
                                                                                o.key(), "slow")


def test_in_fov_geometry():
    az, el = np.array([0.3]), np.array([0.2])
    hfov = np.array([math.radians(10.0)])
    vfov = 2 * math.atan(math.tan(math.radians(5.0)) * 9 / 16)
    from common.geodesy import az_el_to_unit_enu
    inside = az_el_to_unit_enu(az + math.radians(4.9) / math.cos(0.2), el)
    outside_h = az_el_to_unit_enu(az + math.radians(5.5) / math.cos(0.2), el)
    inside_v = az_el_to_unit_enu(az, el + vfov / 2 * 0.95)
    outside_v = az_el_to_unit_enu(az, el + vfov / 2 * 1.05)
    assert S.in_fov(az, el, inside, hfov)[0]
    assert not S.in_fov(az, el, outside_h, hfov)[0]
    assert S.in_fov(az, el, inside_v, hfov)[0]
    assert not S.in_fov(az, el, outside_v, hfov)[0]
    assert not S.in_fov(az, el, -az_el_to_unit_enu(az, el), hfov)[0]  # behind the camera


def test_narrowest_hfov_is_the_in_fov_boundary():
    from common.geodesy import az_el_to_unit_enu
    rng = np.random.default_rng(3)
    az = rng.uniform(-3, 3, 200)
    el = rng.uniform(0.0, 1.2, 200)
    d = az_el_to_unit_enu(az + rng.normal(0, 0.03, 200), el + rng.normal(0, 0.03, 200))
    h = S.narrowest_hfov(az, el, d)
    # GIVEN each tick's narrowest FOV: a hair wider holds the target, a hair narrower does not
    assert S.in_fov(az, el, d, h * (1 + 1e-9)).all()
    assert not S.in_fov(az, el, d, h * (1 - 1e-6)).any()
    # behind the camera no FOV holds it
    assert np.isinf(S.narrowest_hfov(az[:1], el[:1], -az_el_to_unit_enu(az[:1], el[:1])))[0]


def test_hindsight_zoom_bound_gives_up_the_ticks_that_gain_the_most():
    tele, wide = math.radians(3.3), math.radians(60.0)
    n = 1000
    r = np.full(n, 200.0)
    size = lambda h: 2.0 / (2.0 * r[0] * math.tan(h / 2.0))
    # GIVEN errors that fit the tele end on 97 % of the ticks and need 6 deg on 3 %
    h = np.full(n, math.radians(2.0))
    h[:30] = math.radians(6.0)
    b = S.hindsight_zoom_bound(h, r, tele, wide, in_frame=0.99)
    # THEN 1 % (10 ticks) is given up at the tele end, the other 20 framed at 6 deg,
    # the rest at the tele end (the largest size that frames them)
    assert b["feasible"] and b["budget"] == 10
    assert b["in_frame"] == pytest.approx(0.99)
    assert b["apparent_mean"] == pytest.approx((980 * size(tele) + 20 * size(math.radians(6.0))) / n)
    # a tick of 30 deg gains more than one of 6 deg: it is given up first
    h2 = h.copy()
    h2[0] = math.radians(30.0)
    b2 = S.hindsight_zoom_bound(h2, r, tele, wide, in_frame=0.99)
    assert b2["apparent_mean"] == pytest.approx(b["apparent_mean"])
    # all in frame asked: nothing given up, every tick at its own size
    b3 = S.hindsight_zoom_bound(h, r, tele, wide, in_frame=1.0)
    assert b3["apparent_mean"] == pytest.approx((970 * size(tele) + 30 * size(math.radians(6.0))) / n)
    # no causal or any other schedule at >= 99 % beats it: e.g. a constant 6 deg frame
    assert b["apparent_mean"] > size(math.radians(6.0))
    # ticks no FOV holds (behind the camera, wider than the wide end) use the budget up first
    h4 = h.copy()
    h4[-11:] = np.inf
    assert not S.hindsight_zoom_bound(h4, r, tele, wide, in_frame=0.99)["feasible"]
    h4[-11] = math.radians(2.0)
    b4 = S.hindsight_zoom_bound(h4, r, tele, wide, in_frame=0.99)
    assert b4["feasible"] and b4["unframeable"] == 10
    assert b4["apparent_mean"] == pytest.approx((970 * size(tele) + 30 * size(math.radians(6.0))) / n)


def test_best_lag_finds_a_known_delay():
    dt = 1.0 / 200
    t = np.arange(4000) * dt
    from common.geodesy import az_el_to_unit_enu
    truth = az_el_to_unit_enu(0.3 * t, 0.2 + 0.05 * np.sin(0.5 * t))
    late = az_el_to_unit_enu(0.3 * (t - 0.137), 0.2 + 0.05 * np.sin(0.5 * (t - 0.137)))
    assert S.best_lag_s(late, truth, dt) == pytest.approx(0.137, abs=0.003)
    assert S.best_lag_s(truth, truth, dt) == pytest.approx(0.0, abs=1e-9)


def test_command_smoothness_of_a_ramp_is_zero_and_of_noise_is_not():
    dt = 1.0 / 200
    t = np.arange(1000) * dt
    el = np.full_like(t, 0.3)
    assert S.command_accel_rms(el, 0.2 * t, dt) == pytest.approx(0.0, abs=1e-6)
    noisy = 0.2 * t + 1e-4 * np.random.default_rng(1).standard_normal(t.size)
    assert S.command_accel_rms(el, noisy, dt) > 1.0


def test_suite_matches_the_issue():
    names = [s.name for s in U.SUITE]
    assert names == ["hover", "flyby", "circle", "figure8", "crossing_fast", "degraded_link", "gps_trouble"]
    assert set(U.DYNAMIC) == {"flyby", "circle", "figure8", "crossing_fast"}
    assert U.N_SEEDS >= 5 and U.FITS == ("fast", "slow")
    seeds = U.seeds_for(load_scenario("circle"))
    assert len(set(seeds)) == len(seeds) == U.N_SEEDS


def test_pointing_defaults_follow_a_constant_rate_target_without_the_filter_lag():
    """The defaults the benchmark chose (rate feed-forward, measured age, 0.1 s lead,
    wn 3): on a constant-rate azimuth target the CDF's output sits on its input (no
    2/wn ramp lag), and the input leads the sampled target by latency + age."""
    from common.pointing.law import PointingLaw, PointingParams, TrackSample
    p = PointingParams()
    assert p.rate_feedforward and p.lead_mode == "measured_age"
    assert p.latency_s == pytest.approx(0.1) and p.wn_rad_s == pytest.approx(3.0)
    law = PointingLaw(p)
    r, w = 500.0, 0.1
    sp = None
    for k in range(2000):
        t = k / 200.0
        az = w * t
        s = TrackSample(k, t, (r * math.sin(az), r * math.cos(az), 50.0),
                        (r * w * math.cos(az), -r * w * math.sin(az), 0.0), "tracking")
        sp = law.on_track(s, t)
    assert abs(sp.target_az_shaft_rad - sp.az_shaft_rad) < 0.02 * w * 2 / p.wn_rad_s
    assert sp.lead_time_s == pytest.approx(0.1)


def test_estimator_defaults_have_the_manoeuvre_aware_prediction():
    from common.estimation.ekf import EstimatorParams
    e = EstimatorParams()
    assert e.accel_tau_s > 0


# -- the optical configuration (issue 16) -------------------------------------------------
def _run_optical(sc, cfg, fit="fast", scene=None, seed_pos=None):
    from bench.tracking import optical as O
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    stream = C.beacon_stream(sc, cfg.frames_version or sc.frames.version)
    ch = O.run_chain_optical(sc, cfg, stream, fit, pos, scene or O.OpticalScene(),
                             O.PROVISIONAL_ERROR_MODEL)
    r = S.score(t, pos, ch.el_true, ch.az_true, ch.cmd_el_rad, ch.cmd_az_rad,
                C.hfov_rad(ch.zoom_pos), dt=1.0 / C.TICK_HZ)
    return r, ch


def test_optical_configuration_removes_the_gps_bias_and_is_deterministic():
    from bench.tracking.configs import optical
    # GIVEN the circle (its GPS bias is ~1.7 deg seen from the ground)
    sc = _short(duration_s=25.0)
    r_gps, _, _ = _run(sc, ours())
    # WHEN the camera is in the loop
    r_opt, ch = _run_optical(sc, optical())
    r_opt2, ch2 = _run_optical(sc, optical())
    # THEN the boresight error is near the gimbal's floor, far below GPS-only,
    # with bearings fused at 25 Hz and the same numbers on a second run
    assert r_opt["rms_deg"] < 0.6 * r_gps["rms_deg"]
    assert r_opt["rms_deg"] < 1.0
    assert ch.counters["bearings_fused"] > 400
    assert r_opt == r_opt2 and np.array_equal(ch.cmd_az_rad, ch2.cmd_az_rad)
    # the plant ran in the loop: the true angles are the plant's, not the command
    assert not np.array_equal(ch.el_true, ch.cmd_el_rad)


def test_optical_figures_bound_the_locked_zoom_by_hindsight():
    from bench.tracking import optical as O
    from bench.tracking.configs import optical
    # GIVEN an optical run on the circle
    sc = _short(duration_s=25.0)
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    r, ch = _run_optical(sc, optical())
    f = U._optical_figures(t, pos, ch.el_true, ch.az_true, ch, O.PROVISIONAL_ERROR_MODEL, O.OpticalScene())
    # THEN the hindsight bound keeps >= 99 % in frame and is at least what the locked
    # zoom reached (when it kept >= 99 % in frame with the same boresight), and at
    # most the tele end throughout
    assert f["in_fov_hindsight"] >= 0.99
    if r["in_fov"] >= 0.99:
        assert f["apparent_ratio_hindsight"] >= f["apparent_ratio"] - 1e-9
    assert f["apparent_ratio_hindsight"] <= f["apparent_ratio_tele"] + 1e-9


def test_optical_cloud_hides_the_target_and_the_lock_comes_back():
    from bench.tracking import optical as O
    from bench.tracking.configs import optical
    sc = _short(duration_s=30.0)
    scene = O.OpticalScene(clouds=((18.0, 8.0),))
    r, ch = _run_optical(sc, optical(), scene=scene)
    # no detection while hidden (1 frame in 8 ticks, 25 fps): 200 frames hidden
    assert ch.counters["hidden"] >= 190
    m = (ch.t_s >= 19.0) & (ch.t_s < 26.0)   # latency <= 0.15 s + the 0.5 s lock timeout
    assert not ch.locked[m].any()            # the zoom let go of the lock
    assert ch.locked[ch.t_s > 28.0].all()   # and took it again after the cloud


def test_optical_merged_detections_are_pulled_as_measured_and_stay_on_the_target():
    from bench.tracking import optical as O
    from bench.tracking.configs import optical
    # GIVEN the circle with birds beside the target in half the frames, pulling the
    # detection by up to 0.72 px, and the same with a 20 px pull
    sc = _short(duration_s=12.0)
    _, ch = _run_optical(sc, optical(), scene=O.OpticalScene(birds_p=0.5))
    _, ch_far = _run_optical(sc, optical(), scene=O.OpticalScene(birds_p=0.5, birds_pull_px=20.0))
    _, ch_none = _run_optical(sc, optical(), scene=O.OpticalScene())
    # THEN about half the detections are merged, none counted on a distractor (a bird's
    # pull leaves the detection on the target), and they are fused
    c = ch.counters
    assert 0.4 * c["detections"] < c["merged"] < 0.6 * c["detections"]
    assert c["distractor"] == 0 and c["merged_fused"] > 0
    assert ch_none.counters["merged"] == 0 and "merged_max_err_px" not in ch_none.counters
    # and the pull is what moves them off the target: a 20 px pull takes them further
    assert ch_far.counters["merged_max_err_px"] > c["merged_max_err_px"] + 5.0


def test_optical_second_aircraft_pulls_only_within_its_near_distance():
    from bench.tracking import optical as O
    from bench.tracking.configs import optical
    # GIVEN a second aircraft crossing through the target's image at t = 8 s
    sc = _short(duration_s=12.0)
    scene = O.OpticalScene(second_t_s=8.0, second_miss_deg=0.02)
    _, ch = _run_optical(sc, optical(), scene=scene)
    _, ch_all = _run_optical(sc, optical(), scene=replace(scene, second_p=1.0))
    # THEN only frames near the crossing are pulled (within 2 target sizes at 2 deg/s:
    # a few seconds of the 12 s), about the measured share of them (65 of 191), and at
    # most one is nearer the other aircraft than the target by more than 1 px
    n_all = ch_all.counters["merged"] + ch_all.counters["distractor"]
    assert 0 < n_all < 0.4 * ch_all.counters["detections"]
    assert 0.15 * n_all < ch.counters["merged"] + ch.counters["distractor"] < 0.6 * n_all
    assert ch_all.counters["distractor"] <= 1


def test_optical_real_detector_with_birds_stays_on_the_target():
    pytest.importorskip("cv2")
    from bench.tracking import optical as O
    from bench.tracking.configs import optical
    # GIVEN the circle seen by the real detector on rendered frames, with and without
    # random birds crossing near the line of sight
    sc = _short(duration_s=12.0)
    scene = O.OpticalScene(detector="real", frame_rate_hz=12.5)
    _, ch = _run_optical(sc, optical(), scene=replace(scene, real_birds=8))
    _, ch0 = _run_optical(sc, optical(), scene=scene)
    c = ch.counters
    # THEN it finds the target in most frames and never off it; the frames a bird pulls
    # (> 3 sigma toward it) are counted apart from the clean ones, and only with birds
    assert c["real_found"] > 0.6 * c["real_frames"]
    assert c["real_off_target"] == 0 and c["distractor_fused"] == 0
    assert c["real_merged"] == c["merged"] > 0
    assert ch0.counters["real_merged"] == 0 and ch0.counters["real_off_target"] == 0


def test_optical_real_detector_never_follows_a_target_sized_bird_out_of_a_crossing():
    """GIVEN the tracking benchmark's real detector with 20 random bird
    crossings (REAL_BIRDS), circle seed 2001, fast fit: at t = 6.3-6.6 s a bird
    of the aircraft's own size (33-35 px) crosses it, one detection is pulled
    9 px toward the bird, the path predictor carries that motion, and as the
    two separate the bird was the path's nearer blob (7 px vs 19 px) while the
    track's predictor (track + learned offset) had the aircraft at 5 px and the
    bird at 21 px. WHEN it runs THEN no found detection is off the target.
    Before (main 3d91339): the lock followed the bird from 6.56 s, 55 frames
    off the target (on birds), 519 found; after: 0 off, 611 found."""
    pytest.importorskip("cv2")
    from bench.tracking import optical as O
    from bench.tracking.optical_report import REAL_BIRDS
    spec = next(s for s in U.OPTICAL_SUITE if s.name == "circle")
    sc = C.with_seed_fit(spec.load(), seed=2001)
    t = np.arange(C.n_ticks(sc)) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    ch = O.run_chain_optical(sc, REAL_BIRDS, C.source_stream(sc, REAL_BIRDS), "fast", pos,
                             U._scene(spec, sc, pos, REAL_BIRDS), O.load_error_model())
    c = ch.counters
    assert c["real_off_target"] == 0, c
    assert c["real_found"] > 0.75 * c["real_frames"], c


def test_optical_error_model_reads_the_optical_services_file(tmp_path):
    import json
    from bench.tracking import optical as O
    p = tmp_path / "error_model.json"
    p.write_text(json.dumps({
        "version": 1, "size_px_edges": [3, 6, 20, 400], "snr_edges": [0, 10, 1000],
        "sigma_px": [[0.9, 0.5], [None, 0.3], [0.4, 0.2]], "n": [[10, 30], [0, 50], [5, 5]],
        "recall": [0.9, 0.99, 1.0], "false_detection_rate": 0.0005}))
    em = O.load_error_model(p)
    assert em.name.startswith("calibrated")
    assert em.sigma_at(4.0) == pytest.approx(math.sqrt((0.81 * 10 + 0.25 * 30) / 40))
    assert em.sigma_at(10.0) == pytest.approx(0.3)
    assert em.p_miss_at(50.0) == pytest.approx(0.0) and em.p_miss_at(4.0) == pytest.approx(0.1)
    assert em.p_false == pytest.approx(0.0005)
    # a missing file: the provisional model, said so by its name
    assert O.load_error_model(tmp_path / "none.json").name == "provisional"


def test_optical_floors_a_perfect_estimate_and_the_exact_bias_at_a_clouds_start():
    from bench.tracking import optical as O
    from bench.tracking.configs import optical
    # GIVEN the circle with a cloud from 15 to 25 s
    sc = _short(duration_s=26.0)
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, vel = C.truth_at(sc, t)
    cloud = ((15.0, 10.0),)
    # WHEN the in-frame floor runs the same law and plant on the true state
    el_p, az_p = O.run_perfect_estimate(sc, optical(), "fast", pos, vel)
    r_p = S.score(t, pos, el_p, az_p, el_p, az_p, np.full(n, 0.2), dt=1.0 / C.TICK_HZ)
    r_gps, _, _ = _run(sc, ours())
    # THEN its error is the gimbal's own (~0.65 deg hold error), far below GPS-only
    assert 0.4 < r_p["rms_deg"] < 0.9 < r_gps["rms_deg"]
    # WHEN the oracle sets the bias estimate to the exact GPS-track error at the cloud's start
    _, ch_o = _run_optical(sc, optical(), scene=O.OpticalScene(clouds=cloud, oracle_bias_at_s=15.0))
    _, ch_r = _run_optical(sc, optical(), scene=O.OpticalScene(clouds=cloud))
    # THEN the command matches the real run's up to the cloud and differs after it,
    # and in the cloud's first seconds the boresight stays at the gimbal's floor,
    # far below the GPS-only error
    k0 = int(15.0 * C.TICK_HZ)
    assert np.array_equal(ch_o.cmd_az_rad[:k0], ch_r.cmd_az_rad[:k0])
    assert not np.array_equal(ch_o.cmd_az_rad[k0 + 10:], ch_r.cmd_az_rad[k0 + 10:])
    u = pos / np.linalg.norm(pos, axis=-1, keepdims=True)
    w = slice(k0, k0 + 400)
    b = S.shafts_to_dirs(ch_o.el_true[w], ch_o.az_true[w])
    e = np.degrees(np.arccos(np.clip(np.sum(b * u[w], -1), -1, 1)))
    assert math.sqrt(np.mean(e * e)) < min(1.0, 0.7 * r_gps["rms_deg"])


def test_the_plants_reacquisition_floor_knows_slew_limits_and_plant_fits():
    """bench/tracking/floor.py: the earliest a plant fit can be settled on target
    with any command the gate passes, from a held command (the run's own)."""
    import math

    import numpy as np

    from bench.tracking.floor import axis_floor_ticks
    dt, n, k0 = 0.005, 900, 100
    held = np.zeros(n)                               # the run held its command (and the plant) at 0
    thr = np.full(n, math.radians(2.0))

    def floor_s(fit, gap_rad, slew):
        k = axis_floor_ticks(fit, "el", dt, 1, held, held, np.full(n, gap_rad), thr, k0, slew)
        return None if k is None else k * dt
    # GIVEN the target where the plant already is THEN the floor is 0
    assert floor_s("fast", 0.0, 2.0) == 0.0
    # GIVEN a 5.7 deg gap THEN it takes time, at least the command's ramp at the slew limit
    fast, slow = floor_s("fast", 0.1, 2.0), floor_s("slow", 0.1, 2.0)
    assert fast is not None and slow is not None
    assert fast >= (0.1 - math.radians(2.0)) / 2.0
    # AND the slow fit needs longer than the fast one, a lower slew limit longer still
    assert slow > fast
    assert floor_s("fast", 0.1, 0.5) > fast


def test_estimate_from_switches_pointing_to_the_other_runs_estimate_at_the_given_time():
    # GIVEN a 20 s circle, its beacon stream and the same stream with the radio silent 10-13 s
    from bench.tracking import outages as OUT
    sc = _short()
    cfg = ours()
    n = C.n_ticks(sc)
    pos, _ = C.truth_at(sc, np.arange(n) / C.TICK_HZ)
    stream = C.beacon_stream(sc, sc.frames.version)
    silent, t_first = OUT.silence(stream, 10.0, 3.0)
    # WHEN pointing switches to an estimator on the same stream: nothing changes, bit for bit
    plain = C.run_chain(sc, cfg, stream, truth_pos=pos)
    same = C.run_chain(sc, cfg, stream, truth_pos=pos, estimate_from=(12.0, stream))
    assert np.array_equal(plain.cmd_el_rad, same.cmd_el_rad)
    assert np.array_equal(plain.cmd_az_rad, same.cmd_az_rad)
    # WHEN the silenced run's pointing is fed the unbroken estimate from the first frame after
    out = C.run_chain(sc, cfg, silent, truth_pos=pos)
    mixed = C.run_chain(sc, cfg, silent, truth_pos=pos, estimate_from=(t_first, stream))
    k = int(np.searchsorted(plain.t_s, t_first))
    # THEN it is the silenced run until then, and after it no longer is
    assert np.array_equal(mixed.cmd_el_rad[:k], out.cmd_el_rad[:k])
    assert np.array_equal(mixed.cmd_az_rad[:k], out.cmd_az_rad[:k])
    assert not np.array_equal(mixed.cmd_az_rad[k:], out.cmd_az_rad[k:])
    # and, its law having caught up, it points where the unbroken run does 5 s later
    k5 = int(np.searchsorted(plain.t_s, t_first + 5.0))
    assert np.max(np.abs(mixed.cmd_az_rad[k5:] - plain.cmd_az_rad[k5:])) < np.radians(0.5)
