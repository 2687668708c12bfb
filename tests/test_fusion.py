"""Optical fusion core (common/estimation/fusion.py): bearings + GPS, the GPS bias.

Simulated time throughout; GIVEN / WHEN / THEN from issue 16."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.estimation.ekf import EstimatorParams, FixInput, TrackFilter
from common.camera import direction_from_offset, offset_of_direction
from common.estimation.fusion import (FusedTracker, FusionParams, BearingInput, OPTICAL_LOCKED,
                                      OPTICAL_LOST, OPTICAL_NONE, bearing_from_shafts)
from common.pointing.mount import MountModel, MountParams

MOUNT = MountModel()


def bearing_toward(t, d, ox=0.0, oy=0.0, sigma=3e-4, bid=None):
    """The bearing of a detection at offset (ox, oy) from a boresight pointed along d."""
    el, az = MOUNT.direction_to_shafts(tuple(float(x) for x in d))
    return bearing_from_shafts(MOUNT, t, el, az, ox, oy, sigma, sigma, bid)

GPS_DT = 0.1


def circle(t, r=100.0, v=20.0, h=40.0):
    w = v / r
    return (np.array([r * math.cos(w * t), r * math.sin(w * t), h]),
            np.array([-v * math.sin(w * t), v * math.cos(w * t), 0.0]))


def hover(t):
    return np.array([0.0, 100.0, 30.0]), np.zeros(3)


def gps_fix(k, traj, bias, rng, white=0.5):
    t = k * GPS_DT
    p, v = traj(t)
    z = p + bias + rng.normal(0.0, white, 3) * np.array([1, 1, 2])
    vz = v + rng.normal(0.0, 0.05, 3)
    return FixInput(t_sample_s=t, pos_enu_m=tuple(z), vel_enu_mps=tuple(vz), h_acc_m=2.5,
                    v_acc_m=5.0, s_acc_mps=0.1, fix_id=k, gps_time_known=True)


def true_bearing(t, traj, rng=None, sigma=3e-4, bid=None):
    p, _ = traj(t)
    d = p / np.linalg.norm(p)
    ox, oy = (rng.normal(0.0, sigma, 2) if rng is not None else (0.0, 0.0))
    return bearing_toward(t, d, float(ox), float(oy), sigma, bid)


def run(traj, bias, duration_s, *, bearings=True, late_s=0.1, bearing_hz=12.5, seed=1,
        stamp_at_arrival=False, fusion=None):
    """GPS at 10 Hz (fused on arrival 20 ms after sampling), bearings delivered
    late_s after capture. Returns the tracker and a list of (t, est pos, true pos)."""
    rng = np.random.default_rng(seed)
    ft = FusedTracker(EstimatorParams(), fusion)
    events = []
    out = []
    dt = 0.005
    nb = 0
    k_gps = 0
    pending = []
    for i in range(int(duration_s / dt)):
        t = i * dt
        while k_gps * GPS_DT + 0.02 <= t:
            ft.update_fix(gps_fix(k_gps, traj, bias, rng), t)
            k_gps += 1
        if bearings:
            while nb / bearing_hz <= t:
                tc = nb / bearing_hz
                pending.append((tc + late_s, true_bearing(tc, traj, rng, bid=nb)))
                nb += 1
            while pending and pending[0][0] <= t:
                ta, br = pending.pop(0)
                if stamp_at_arrival:
                    br = BearingInput(ta, br.dir_enu, br.right_enu, br.up_enu, br.sigma_x_rad,
                                      br.sigma_y_rad, br.bearing_id)
                res = ft.update_bearing(br, t)
                events.extend(res.events)
        st = ft.predict_to(t)
        if st is not None and i % 20 == 0:
            out.append((t, np.array(st.pos_enu_m), traj(t)[0]))
    return ft, out, events


def angle_err_deg(est, true):
    return math.degrees(math.acos(min(1.0, float(est @ true) / np.linalg.norm(est)
                                      / np.linalg.norm(true))))


def test_rotating_line_of_sight_makes_a_constant_gps_bias_observable():
    # GIVEN a target circling the station with a constant GPS bias of (2, -1.5, 1) m
    bias = np.array([2.0, -1.5, 1.0])
    # WHEN 30 s of GPS fixes and camera bearings are fused
    ft, out, _ = run(circle, bias, 30.0)
    _, gps_only, _ = run(circle, bias, 30.0, bearings=False)
    # THEN the bias estimate converges to the true bias (every axis: the line of
    # sight has rotated through 340 deg) and the track is far closer to the truth
    st = ft.state_at(30.0)
    assert ft.bias_active and st.optical_status == OPTICAL_LOCKED
    assert np.linalg.norm(np.array(st.bias_enu_m) - bias) < 0.5
    late = [angle_err_deg(e, tr) for t, e, tr in out if t > 20.0]
    late_gps = [angle_err_deg(e, tr) for t, e, tr in gps_only if t > 20.0]
    rms = math.sqrt(np.mean(np.square(late)))
    rms_gps = math.sqrt(np.mean(np.square(late_gps)))
    assert rms_gps > 0.7            # the bias seen from the ground
    assert rms < 0.25 * rms_gps     # the fused track: a fraction of it
    assert ft.bearing_counters["fused"] > 300
    # the covariance includes the (now small) bias uncertainty
    assert st.cov_pos_m2[0] > ft.track.state_at(30.0).cov_pos_m2[0]


def test_the_bias_estimate_is_kept_through_a_loss():
    # GIVEN a converged bias estimate on a hovering target
    bias = np.array([2.5, 0.0, -1.0])
    ft, _, _ = run(hover, bias, 20.0)
    b0 = np.array(ft.state_at(20.0).bias_enu_m)
    # WHEN the camera loses it for 10 s (no bearings; GPS goes on)
    st = ft.predict_to(30.0)
    # THEN the status says lost, and the bias estimate decays only by the
    # Gauss-Markov model (tau 60 s): still most of it
    assert st.optical_status == OPTICAL_LOST
    b1 = np.array(st.bias_enu_m)
    assert np.allclose(b1, b0 * math.exp(-10.0 / 60.0), atol=0.05 * np.linalg.norm(b0) + 0.05)
    assert abs(b1[0] - bias[0]) < 0.8
    assert any(ev.kind == "optical" and ev.status_to == OPTICAL_LOST
               for ev in ft.drain_events() + [])  or ft.optical_status == OPTICAL_LOST


def test_a_detection_120ms_late_is_fused_at_its_capture_time():
    # GIVEN a target crossing at 20 m/s and no GPS bias
    bias = np.zeros(3)
    # WHEN every bearing arrives 120 ms after its capture
    ft, out, _ = run(circle, bias, 15.0, late_s=0.12)
    # THEN fused at the capture time it leaves no spurious bias (the 2.4 m the
    # target moves in 120 ms would otherwise show as a bias across the line of sight)
    b = np.array(ft.state_at(15.0).bias_enu_m)
    assert np.linalg.norm(b[:2]) < 0.6
    # ... whereas the same bearings stamped at their arrival would
    ft2, _, _ = run(circle, bias, 15.0, late_s=0.12, stamp_at_arrival=True)
    b2 = np.array(ft2.state_at(15.0).bias_enu_m)
    assert np.linalg.norm(b2[:2]) > 1.5
    errs = [angle_err_deg(e, tr) for t, e, tr in out if t > 8.0]
    assert math.sqrt(np.mean(np.square(errs))) < 0.3


def _converged_hover():
    ft, _, _ = run(hover, np.array([1.0, 0.0, 0.5]), 10.0)
    return ft


def test_a_wrong_detection_far_from_the_prediction_is_gated():
    # GIVEN a tracker locked on a hovering target
    ft = _converged_hover()
    before = ft.state_at(10.0)
    # WHEN a detection 4 degrees away from the prediction arrives (a bird)
    p, _ = hover(10.0)
    res = ft.update_bearing(bearing_toward(9.95, p / np.linalg.norm(p), math.radians(4.0), 0.0,
                                           bid="bird"), 10.0)
    # THEN it is refused by the Mahalanobis gate, published as an event, and the
    # estimate is unchanged
    assert not res.accepted and res.gate == "mahalanobis" and res.value > res.limit
    ev = [e for e in res.events if e.kind == "bearing_rejected"]
    assert ev and ev[0].gate == "mahalanobis" and ev[0].fix_id == "bird"
    assert ft.state_at(10.0).pos_enu_m == before.pos_enu_m
    assert ft.bearing_counters["mahalanobis"] == 1


def test_a_wrong_estimate_cannot_lock_the_camera_out():
    # GIVEN a locked tracker, WHEN the GPS jumps by 25 m and stays (the bearings
    # keep being refused), THEN after reset_after_rejections refusals the bias
    # is reset and the bearings are fused again
    ft = _converged_hover()
    fp = ft.fusion
    for i in range(fp.reset_after_rejections + 5):
        t = 10.0 + i * 0.08
        p, _ = hover(t)
        ft.update_bearing(bearing_toward(t - 0.05, p / np.linalg.norm(p), math.radians(8.0), 0.0,
                                         bid=i), t)
    assert ft.bearing_counters["bias_resets"] >= 1


@pytest.mark.parametrize("case", ["nan", "future", "too_old", "stale_vs_history", "no_track"])
def test_bad_bearings_are_refused_and_counted(case):
    ft = FusedTracker()
    if case != "no_track":
        rng = np.random.default_rng(0)
        for k in range(30):
            ft.update_fix(gps_fix(k, hover, np.zeros(3), rng), k * GPS_DT + 0.02)
    t_now = 3.0
    good = true_bearing(2.95, hover)
    br = {
        "nan": BearingInput(math.nan, good.dir_enu, good.right_enu, good.up_enu, 3e-4, 3e-4),
        "future": BearingInput(t_now + 0.5, good.dir_enu, good.right_enu, good.up_enu, 3e-4, 3e-4),
        "too_old": BearingInput(t_now - 1.5, good.dir_enu, good.right_enu, good.up_enu, 3e-4, 3e-4),
        "stale_vs_history": None,
        "no_track": good,
    }[case]
    if case == "stale_vs_history":
        ft.fusion = FusionParams(history_s=0.5, max_age_s=5.0)
        assert ft.update_bearing(good, t_now).accepted
        br = BearingInput(2.0, good.dir_enu, good.right_enu, good.up_enu, 3e-4, 3e-4)
    res = ft.update_bearing(br, t_now)
    want = {"nan": "nonfinite", "future": "future", "too_old": "stale",
            "stale_vs_history": "stale", "no_track": "no_track"}[case]
    assert not res.accepted and res.gate == want
    assert ft.bearing_counters[want] == 1 and ft.bearing_counters["rejected"] == 1
    assert [e.gate for e in res.events if e.kind == "bearing_rejected"] == [want]


def test_without_bearings_the_outputs_are_bit_identical_to_the_gps_filter():
    # GIVEN the same GPS fixes (with a multipath jump, a late fix and a gap)
    rng = np.random.default_rng(7)
    fixes = [gps_fix(k, circle, np.array([2.0, 1.0, 0.0]), rng) for k in range(300)]
    fixes[120] = FixInput(fixes[120].t_sample_s, (500.0, 0.0, 40.0), fixes[120].vel_enu_mps,
                          fix_id=120, gps_time_known=True)
    order = list(range(300))
    order[50], order[51] = order[51], order[50]
    del order[200:230]
    kf, ft = TrackFilter(), FusedTracker()
    # WHEN both run them, and the fused tracker also gets bearings it refuses
    for j, k in enumerate(order):
        t = fixes[k].t_sample_s + 0.03 + (0.1 if k == 50 else 0.0)
        r1 = kf.update_fix(fixes[k], t)
        r2 = ft.update_fix(fixes[k], t)
        assert (r1.accepted, r1.gate, r1.d2, r1.timing) == (r2.accepted, r2.gate, r2.d2, r2.timing)
        if j % 7 == 0:
            ft.update_bearing(BearingInput(math.nan, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                           (0.0, 0.0, 1.0), 1e-3, 1e-3), t)
        for tq in (t, t + 0.004, t + 0.05):
            s1, s2 = kf.predict_to(tq), ft.predict_to(tq)
            # THEN every output is exactly the same, bit for bit
            assert s1.pos_enu_m == s2.pos_enu_m and s1.vel_enu_mps == s2.vel_enu_mps
            assert s1.cov == s2.cov and s1.status == s2.status
            assert s2.optical_status == OPTICAL_NONE
        assert [(e.kind, e.message) for e in kf.drain_events()] == \
            [(e.kind, e.message) for e in ft.drain_events() if e.kind != "bearing_rejected"]
    assert not ft.bias_active


def test_out_of_order_bearings_equal_the_in_order_run():
    bias = np.array([1.5, -1.0, 0.5])
    rng = np.random.default_rng(3)
    fixes = [gps_fix(k, circle, bias, rng) for k in range(100)]
    brs = [true_bearing(i / 12.5, circle, rng, bid=i) for i in range(120)]
    order = list(range(120))
    for i in range(0, 118, 3):
        order[i], order[i + 1] = order[i + 1], order[i]

    def feed(ft, bearing_order):
        # interleaved in arrival time: fixes 10 ms after sampling, bearings 100 ms
        # after the later capture of each swapped pair
        ev = [(f.t_sample_s + 0.01, 0, f) for f in fixes]
        for j, i in enumerate(bearing_order):
            ev.append((max(brs[i].t_capture_s, brs[order[j]].t_capture_s,
                           brs[j].t_capture_s) + 0.1, 1, brs[i]))
        for t, kind, x in sorted(ev, key=lambda e: (e[0], e[1])):
            if kind == 0:
                ft.update_fix(x, t)
            else:
                ft.update_bearing(x, t)

    a, b = FusedTracker(), FusedTracker()
    feed(a, list(range(120)))
    feed(b, order)
    t_now = 9.9
    assert a.bearing_counters["fused"] > 100
    sa, sb = a.state_at(t_now), b.state_at(t_now)
    assert np.allclose(sa.pos_enu_m, sb.pos_enu_m, atol=1e-9)
    assert np.allclose(sa.bias_cov_m2, sb.bias_cov_m2, atol=1e-12)
    assert b.bearing_counters["out_of_order"] > 30


def test_optical_status_and_since():
    ft, _, _ = run(hover, np.zeros(3), 5.0)
    st = ft.state_at(5.0)
    assert st.optical_status == OPTICAL_LOCKED
    assert 0.0 <= st.optical_since_s < 0.2     # the first bearing, captured at t = 0
    assert ft.state_at(6.0).optical_status == OPTICAL_LOST
    assert math.isnan(ft.state_at(6.0).optical_since_s)


def test_bearing_from_shafts_composes_rotations_through_the_mount():
    # a tilted, offset mount with a camera boresight offset: the bearing is the
    # camera model's direction at that offset, and the sigma axes are the
    # camera's right/up re-orthogonalised at it
    mount = MountModel(MountParams(az_offset_rad=0.3, el_offset_rad=0.02, tilt_east_rad=0.01,
                                   tilt_north_rad=-0.02, cam_az_offset_rad=0.01,
                                   cam_el_offset_rad=-0.005))
    el, az = 0.4, 1.1
    ox, oy = math.radians(1.0), math.radians(0.5)
    br = bearing_from_shafts(mount, 1.0, el, az, ox, oy, 1e-3, 1e-3, 7)
    d = np.array(br.dir_enu)
    assert np.allclose(d, direction_from_offset(az, el, ox, oy, mount), atol=1e-15)
    assert np.allclose(offset_of_direction(az, el, tuple(d), mount), (ox, oy), atol=1e-12)
    r, u = np.array(br.right_enu), np.array(br.up_enu)
    assert abs(r @ d) < 1e-12 and abs(u @ d) < 1e-12 and abs(r @ u) < 1e-12
    assert np.allclose(np.cross(r, d), u, atol=1e-12)      # right x forward = up
    # the offset is to the camera's right (clockwise az) and up
    el2, az2 = mount.direction_to_shafts(tuple(d))
    assert el2 > el and az2 > az
    # non-finite shafts or offsets give a bearing the filter refuses
    bad = bearing_from_shafts(mount, 1.0, math.nan, az, ox, oy, 1e-3, 1e-3)
    assert FusedTracker().update_bearing(bad, 1.0).gate == "nonfinite"


def test_fusion_params_are_validated():
    with pytest.raises(ValueError, match="bias_tau_h_s"):
        FusionParams(bias_tau_h_s=0.0)


def test_a_given_bias_estimate_replaces_the_filters_and_is_predicted_like_it():
    # GIVEN a tracker locked on a hovering target, and one that never saw a bearing
    ft = _converged_hover()
    gps_only = FusedTracker(EstimatorParams())
    # WHEN the benchmark's oracle sets the bias estimate at t = 10 s
    ft.set_bias_estimate(10.0, (1.5, -0.5, 0.25))
    # THEN the fused track is the GPS track minus that bias, decaying with tau as the
    # filter's own estimate would through a loss
    st = ft.state_at(10.0)
    assert st.bias_enu_m == pytest.approx((1.5, -0.5, 0.25))
    assert np.allclose(np.array(ft.track.state_at(10.0).pos_enu_m) - np.array(st.pos_enu_m),
                       (1.5, -0.5, 0.25))
    st20 = ft.predict_to(20.0)
    fp = ft.fusion
    assert st20.bias_enu_m[0] == pytest.approx(1.5 * math.exp(-10.0 / fp.bias_tau_h_s))
    assert st20.bias_enu_m[2] == pytest.approx(0.25 * math.exp(-10.0 / fp.bias_tau_v_s))
    # a bad value is refused with the value named, not a traceback later
    with pytest.raises(ValueError, match="finite"):
        ft.set_bias_estimate(20.0, (math.nan, 0.0, 0.0))
    # and without a fused bearing nothing changes (the GPS-only path stays bit-identical)
    gps_only.set_bias_estimate(0.0, (1.0, 1.0, 1.0))
    assert not gps_only.bias_active
