"""Simulator model cores in simulated time: scenarios, trajectories, GPS error,
radio link, camera zoom, IMU. (Gimbal plant: test_models_gimbal.py; fault
machine: test_models_faults.py.)"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from common.config import ConfigError
from common.models import rng_stream
from common.models.camera_zoom import (
    MAKI_ULTRA_20X,
    ZOOM_TELE,
    ZoomCamera,
    fov_for_position,
    position_for_fov,
    vfov_for_position,
)
from common.models.gps_error import NO_FIX_ACC_M, GpsErrorConfig, GpsErrorModel
from common.models.imu import CSV_COLUMNS, ImuConfig, generate_imu_trace, write_imu_csv
from common.models.radio_link import LinkConfig, RadioLink, SerialPacer, wire_time_s
from common.models.scenario import (
    DEFAULT_SCENARIO,
    list_scenarios,
    load_scenario,
    scenario_from_table,
)
from common.models.trajectory import (
    TRAJECTORY_KINDS,
    Circle,
    ClimbDive,
    Figure8,
    Flyby,
    Hover,
    Waypoints,
    make_trajectory,
    quat_to_dcm,
)

BUNDLED = ("hover", "flyby", "circle", "figure8", "climb_dive", "waypoints", "crossing_fast",
           "degraded_link", "gps_trouble", "high_site")


# --- scenarios ------------------------------------------------------------------


def test_all_bundled_scenarios_load():
    assert set(BUNDLED) <= set(list_scenarios())
    assert DEFAULT_SCENARIO == "circle"
    for name in BUNDLED:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.truth_rate_hz >= 100
        sc.make_trajectory().state(np.linspace(0, sc.duration_s, 11))


def test_scenario_by_path_and_overrides(tmp_path):
    sc = load_scenario("circle", ["link.loss_good=0.25", "frames.version=1"])
    assert sc.link.loss_good == 0.25 and sc.frames.version == 1
    p = tmp_path / "mine.toml"
    p.write_text('seed = 3\nduration_s = 10\n[site]\nlat_deg = 10\nlon_deg = 20\nheight_m = 5\n'
                 '[trajectory]\nkind = "hover"\n')
    sc = load_scenario(str(p))
    assert sc.name == "mine" and sc.seed == 3 and sc.frames.pattern == "10hz"
    assert sc.site_obj.alt_hae_m == 5.0


def _table(**changes):
    t = {"seed": 1, "duration_s": 10.0,
         "site": {"lat_deg": 52.0, "lon_deg": 5.0, "height_m": 2.0},
         "trajectory": {"kind": "circle", "radius_m": 100.0}}
    for k, v in changes.items():
        sec, _, key = k.partition("__")
        if key:
            t.setdefault(sec, {})
            t[sec] = dict(t[sec], **{key: v})
        else:
            t[sec] = v
    return t


@pytest.mark.parametrize("changes,key,value,allowed", [
    ({"gps__cep_m": -1.0}, "gps.cep_m", "-1.0", "allowed"),
    ({"frames__pattern": "50hz"}, "frames.pattern", "'50hz'", "10hz, 112hz"),
    ({"frames__version": 3}, "frames.version", "3", "1, 2"),
    ({"trajectory__radius_m": -5.0}, "trajectory.radius_m", "-5.0", "> 0"),
    ({"trajectory__kind": "spiral"}, "trajectory.kind", "'spiral'", "circle"),
    ({"trajectory__wobble": 1.0}, "trajectory.wobble", "unknown key", "radius_m"),
    ({"link__loss_bad": 1.5}, "link.loss_bad", "1.5", "0..1"),
    ({"link__colour": "red"}, "link.colour", "unknown key", "loss_good"),
    ({"truth_rate_hz": 50.0}, "truth_rate_hz", "50.0", "100..2000"),
    ({"site__height_datum": "agl"}, "site.height_datum", "'agl'", "hae, msl"),
    ({"gimbal__fit": "medium"}, "gimbal.fit", "'medium'", "fast, slow"),
    ({"bogus": 1}, "bogus", "unknown key", "duration_s"),
    ({"gps__dropouts": [{"start_s": 1.0, "duration_s": -2.0}]}, "duration_s", "-2.0", "allowed"),
])
def test_scenario_errors_name_key_value_and_allowed(changes, key, value, allowed):
    with pytest.raises(ValueError) as ei:
        scenario_from_table(_table(**changes))
    msg = str(ei.value)
    assert isinstance(ei.value, ConfigError)
    assert key in msg and value in msg and allowed in msg, msg


def test_scenario_file_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text('seed = 1\nduration_s = 5\n[site]\nlat_deg = 95\nlon_deg = 0\nheight_m = 0\n'
                 '[trajectory]\nkind = "hover"\n')
    with pytest.raises(ValueError, match=r"broken\.toml.*lat_deg=95"):
        load_scenario(p)
    with pytest.raises(ValueError, match="no such scenario.*circle"):
        load_scenario("no_such_thing")


def test_high_site_saturates_v1_altitude():
    sc = load_scenario("high_site")
    truth = sc.truth()
    assert sc.frames.version == 1
    assert sc.site_obj.alt_msl_m == 1500.0 and sc.site_obj.alt_hae_m == 1549.0
    assert np.all(truth.alt_msl_m > 327.67)
    assert np.allclose(truth.alt_hae_m - truth.alt_msl_m, 49.0)


def test_frame_schedules():
    sc = load_scenario("circle")
    t, fresh, idx = sc.frames.schedule(10.0)
    assert len(t) == 100 and fresh.all()
    assert np.allclose(np.diff(t), 0.1) and np.array_equal(idx, np.arange(100))
    t, fresh, idx = load_scenario("waypoints").frames.schedule(10.0)  # ours, 112 Hz
    assert len(t) == 1120 and np.allclose(np.diff(t), 1 / 112)
    f = np.flatnonzero(fresh)
    assert f.size == 100 and f[0] == 4  # the first frame after the first fix (30 ms)
    assert np.all(np.diff(idx[f]) == 1)  # each fresh frame carries the next fix
    assert np.all(idx[f] / 10.0 <= t[f] - 0.03 + 1e-9)  # never a fix from the future
    assert np.all(idx[f[0]:f[1]] == idx[f[0]])  # attitude frames repeat it
    t, fresh, idx = load_scenario("hover").frames.schedule(10.0)  # the original's two streams
    assert (~fresh).sum() == 1120 and fresh.sum() == 100
    assert np.allclose(t[fresh], np.arange(100) * 0.1)
    assert np.all(idx[fresh][1:] / 10.0 <= t[fresh][1:] - 0.03 + 1e-9) and idx[fresh][0] == -1


def test_same_seed_identical_truth_and_gps_link_seed_does_not_touch_gps():
    a = load_scenario("gps_trouble")
    b = load_scenario("gps_trouble")
    c = load_scenario("gps_trouble", ["link.seed=999", "link.loss_good=0.3"])
    ta, tb, tc = a.truth(), b.truth(), c.truth()
    assert np.array_equal(ta.pos_enu_m, tb.pos_enu_m) and np.array_equal(ta.lat_deg, tc.lat_deg)
    n = int(a.duration_s * 10)
    ea, eb, ec = (s.make_gps().errors(n) for s in (a, b, c))
    assert np.array_equal(ea.error_enu_m, eb.error_enu_m)
    assert np.array_equal(ea.error_enu_m, ec.error_enu_m)
    assert np.array_equal(ea.dropout, ec.dropout)
    # but the link did change
    la, lc = a.make_link(), c.make_link()
    da = [la.transmit(k * 0.1, b"x" * 34) for k in range(200)]
    dc = [lc.transmit(k * 0.1, b"x" * 34) for k in range(200)]
    assert da != dc
    # and another scenario seed changes the GPS errors
    d = load_scenario("gps_trouble", ["seed=10"])
    assert not np.array_equal(ea.bias_enu_m, d.make_gps().errors(n).bias_enu_m)


def test_rng_streams_are_named_and_independent():
    a = rng_stream(5, "gps.bias").standard_normal(4)
    assert np.array_equal(a, rng_stream(5, "gps.bias").standard_normal(4))
    assert not np.array_equal(a, rng_stream(5, "gps.white").standard_normal(4))
    assert not np.array_equal(a, rng_stream(6, "gps.bias").standard_normal(4))


# --- trajectories ---------------------------------------------------------------


ALL_TRAJ = [Hover(drift_m=2.0), Flyby(), Circle(), Circle(clockwise=True, phase_deg=40), Figure8(),
            ClimbDive(), Waypoints(), Waypoints(loop=False)]


@pytest.mark.parametrize("traj", ALL_TRAJ, ids=lambda tr: tr.kind)
def test_trajectory_derivatives_are_consistent(traj):
    t = np.arange(0.0, 90.0, 0.005)
    s = traj.state(t)
    assert s.pos_enu_m.shape == (t.size, 3)
    dv = np.gradient(s.pos_enu_m, t, axis=0)[2:-2]
    assert np.max(np.abs(dv - s.vel_enu_mps[2:-2])) < 2e-3
    da = np.gradient(s.vel_enu_mps, t, axis=0)[2:-2]
    # Catmull-Rom acceleration steps at the waypoints: compare away from them
    ok = np.abs(da - s.acc_enu_mps2[2:-2]).max(axis=1) < 1e-2
    assert ok.mean() > 0.99
    one = traj.state(12.3)
    assert one.pos_enu_m.shape == (3,)
    assert np.allclose(one.pos_enu_m, traj.state(np.array([12.3])).pos_enu_m[0])
    q = traj.attitude_quat(t)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and np.all(q[:, 0] >= 0)


def test_trajectory_figures():
    c = Circle(radius_m=100.0, speed_mps=20.0, center_enu_m=(0, 0, 40))
    s = c.state(np.linspace(0, 60, 601))
    assert np.allclose(np.hypot(s.pos_enu_m[:, 0], s.pos_enu_m[:, 1]), 100.0)
    assert np.allclose(np.linalg.norm(s.vel_enu_mps, axis=1), 20.0)
    assert np.allclose(np.linalg.norm(s.acc_enu_mps2, axis=1), 4.0)
    f = Flyby(speed_mps=15.0, abeam_m=50.0, course_deg=90.0, up_m=30.0, t_cpa_s=30.0)
    p = f.state(np.linspace(0, 60, 6001)).pos_enu_m
    h = np.hypot(p[:, 0], p[:, 1])
    assert h.min() == pytest.approx(50.0) and np.argmin(h) == 3000
    assert f.state(30.0).pos_enu_m[1] == pytest.approx(-50.0)  # course + 90 deg = south
    f8 = Figure8(peak_lateral_accel_mps2=3.0)
    s = f8.state(np.linspace(0, f8.period_s, 20001))
    v, a = s.vel_enu_mps, s.acc_enu_mps2
    lat = np.linalg.norm(np.cross(v, a), axis=1) / np.linalg.norm(v, axis=1)
    assert lat.max() == pytest.approx(3.0, rel=1e-3)
    cd = ClimbDive(up_min_m=20.0, up_max_m=120.0, vertical_period_s=40.0)
    z = cd.state(np.linspace(0, 80, 8001)).pos_enu_m[:, 2]
    assert z.min() == pytest.approx(20.0) and z.max() == pytest.approx(120.0)
    wp = Waypoints()
    s = wp.state(np.linspace(0, wp.lap_time_s, 20001))
    assert np.allclose(np.linalg.norm(s.vel_enu_mps, axis=1), wp.speed_mps)
    for w in wp.waypoints_enu_m:  # the path goes through every waypoint
        assert np.min(np.linalg.norm(s.pos_enu_m - np.array(w), axis=1)) < 0.05
    assert np.allclose(wp.state(0.0).pos_enu_m, wp.state(wp.lap_time_s).pos_enu_m, atol=1e-6)


def test_attitude_is_coordinated_flight():
    c = Circle(radius_m=100.0, speed_mps=20.0)  # counter-clockwise: a left turn
    q = c.attitude_quat(np.array([0.0, 10.0]))
    R = quat_to_dcm(q)
    nose_ned = R[..., :, 0]
    v = c.state(np.array([0.0, 10.0])).vel_enu_mps
    assert np.allclose(nose_ned[:, :2], np.stack([v[:, 1], v[:, 0]], 1) / 20.0, atol=1e-9)
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    assert np.allclose(roll, -math.atan2(4.0, 9.80665))  # left wing down


def test_trajectory_validation_names_keys():
    with pytest.raises(ValueError, match=r"radius_m=0"):
        Circle(radius_m=0)
    with pytest.raises(ValueError, match=r"kind='x'.*hover"):
        make_trajectory("x")
    with pytest.raises(ValueError, match=r"speed: unknown key.*speed_mps"):
        make_trajectory("circle", speed=3)
    with pytest.raises(ValueError, match=r"waypoints_enu_m\[1\]"):
        Waypoints(waypoints_enu_m=[[0, 0, 0], [1, 2], [3, 4, 5]])
    assert set(TRAJECTORY_KINDS) == {"hover", "flyby", "circle", "figure8", "climb_dive", "waypoints"}


# --- GPS error ------------------------------------------------------------------


def test_gps_cep_and_vertical_over_many_correlation_times():
    m = GpsErrorModel(GpsErrorConfig(cep_m=2.5, bias_tau_s=60.0), seed=7)
    e = m.errors(4 * 3600 * 10)  # 4 h: 240 horizontal correlation times
    err = e.error_enu_m
    cep = float(np.median(np.hypot(err[:, 0], err[:, 1])))
    assert 2.0 <= cep <= 3.0
    assert cep == pytest.approx(2.5, rel=0.1)
    ratio = err[:, 2].std() / err[:, :2].std()
    assert ratio == pytest.approx(2.0, rel=0.2)
    # the bias is the slow part: it barely moves fix to fix, the white part does
    b = e.bias_enu_m[:, 0]
    assert np.corrcoef(b[:-1], b[1:])[0, 1] > 0.99
    assert abs(np.corrcoef(e.white_enu_m[:-1, 0], e.white_enu_m[1:, 0])[0, 1]) < 0.02


def test_gps_sources_have_separate_streams():
    base = GpsErrorModel(GpsErrorConfig(), seed=3).errors(5000)
    other = GpsErrorModel(GpsErrorConfig(outlier_prob=0.02, dropout_per_min=2.0,
                                         hdop_spikes=[{"start_s": 100.0, "duration_s": 5.0, "hdop": 3.0}]),
                          seed=3).errors(5000)
    quiet = ~(other.hdop > base.hdop)
    assert np.array_equal(base.white_enu_m[quiet], other.white_enu_m[quiet])
    assert np.array_equal(base.bias_enu_m[quiet], other.bias_enu_m[quiet])
    assert np.array_equal(base.vel_err_enu_mps[quiet], other.vel_err_enu_mps[quiet])
    assert other.outlier.any() and other.dropout.any() and not base.outlier.any()


def test_gps_outliers_dropouts_and_hdop_spikes():
    cfg = GpsErrorConfig(outlier_prob=0.01, outlier_min_m=10.0, outlier_max_m=40.0, outlier_max_fixes=3,
                         dropouts=[{"start_s": 50.0, "duration_s": 3.0}],
                         hdop_spikes=[{"start_s": 30.0, "duration_s": 5.0, "hdop": 4.0}],
                         outliers=[{"start_s": 20.0, "duration_s": 0.2, "offset_enu_m": [35.0, -10.0, 5.0]}])
    m = GpsErrorModel(cfg, seed=4)
    e = m.errors(36000)
    # random jumps: events of 1..3 fixes, each one constant offset of 10..40 m horizontally
    rnd = e.outlier.copy()
    rnd[200:202] = False  # the scheduled one
    off = e.outlier_enu_m
    new_event = rnd & np.r_[True, np.any(off[1:] != off[:-1], axis=1) | ~rnd[:-1]]
    events = np.flatnonzero(new_event)
    lengths = [int(np.argmax(~np.r_[np.all(off[i:i + 5] == off[i], axis=1) & rnd[i:i + 5], False]))
               for i in events]
    assert set(lengths) == {1, 2, 3}
    mag = np.hypot(off[events, 0], off[events, 1])
    assert mag.min() >= 10.0 and mag.max() <= 40.0
    assert np.all(np.abs(off[events, 2]) <= 0.5 * mag + 1e-9)
    # ~outlier_prob events per clean fix
    assert events.size / (36000 - rnd.sum()) == pytest.approx(0.01, rel=0.15)
    assert np.all(e.hdop[300:350] >= 4.0)
    # step through the truth: a dropout repeats the last valid fix, flagged invalid
    fixes = [m.fix(k * 0.1, np.array([k * 1.0, 0.0, 40.0]), np.array([10.0, 0.0, 0.0]))
             for k in range(600)]
    f20 = fixes[200]
    assert f20.outlier and np.allclose(f20.error_enu_m - (f20.pos_enu_m - [200.0, 0, 40.0]), 0)
    assert np.allclose(f20.error_enu_m - e.bias_enu_m[200] - e.white_enu_m[200], [35.0, -10.0, 5.0])
    last_valid = fixes[499]
    for f in fixes[500:530]:
        assert f.dropout and f.fix_type == 0 and not f.gnss_fix_ok and f.h_acc_m == NO_FIX_ACC_M
        assert np.array_equal(f.pos_enu_m, last_valid.pos_enu_m)
    assert fixes[530].fix_type == 3 and fixes[530].gnss_fix_ok
    f = fixes[320]
    assert f.hdop >= 4.0 and f.h_acc_m == pytest.approx(3.0 * f.hdop) and f.v_acc_m == pytest.approx(2 * f.h_acc_m)
    assert f.num_sv < fixes[100].num_sv
    with pytest.raises(ValueError, match="not a fix epoch"):
        m.fix(0.05, np.zeros(3), np.zeros(3))


def test_gps_velocity_noise():
    e = GpsErrorModel(GpsErrorConfig(vel_sigma_mps=0.05, hdop_wander=0.0), seed=2).errors(20000)
    assert e.vel_err_enu_mps[:, 0].std() == pytest.approx(0.05, rel=0.05)
    assert e.vel_err_enu_mps[:, 2].std() == pytest.approx(0.10, rel=0.05)


# --- radio link -----------------------------------------------------------------


def test_link_loss_rate_over_many_bursts():
    cfg = LinkConfig(loss_good=0.02, loss_bad=0.9, bad_fraction=0.2, bad_mean_s=1.0)
    link = RadioLink(cfg, seed=5)
    n = 40000  # 4000 s at 10 Hz: ~800 bursts
    lost = np.array([not link.transmit(k * 0.1, b"\xaa" * 34) for k in range(n)])
    assert lost.mean() == pytest.approx(cfg.mean_loss_rate, rel=0.1)
    assert cfg.mean_loss_rate == pytest.approx(0.196)
    # bursty: a loss is far more likely right after a loss
    p_after_loss = lost[1:][lost[:-1]].mean()
    assert p_after_loss > 2.5 * lost.mean()
    assert link.stats.lost == lost.sum() and link.stats.sent == n


def test_link_latency_and_jitter():
    link = RadioLink(LinkConfig(loss_good=0.0, duplicate_prob=0.0, corrupt_prob=0.0), seed=1)
    lat = np.array([link.transmit(k * 0.01, b"x" * 34)[0][0] - k * 0.01 for k in range(20000)])
    assert lat.min() >= 0.007 - 0.003 - 1e-12 and lat.max() <= 0.012 + 0.003 + 1e-12
    assert lat.mean() == pytest.approx(0.0095, abs=0.001)
    assert lat.std() > 0.001  # jitter is there
    slow = RadioLink(LinkConfig(loss_good=0.0, extra_jitter_s=0.1), seed=1)
    lat2 = np.array([slow.transmit(k * 0.1, b"x" * 34)[0][0] - k * 0.1 for k in range(5000)])
    assert lat2.mean() == pytest.approx(0.0095 + 0.05, abs=0.005)


def test_link_duplicates_late_reordering_and_corruption():
    cfg = LinkConfig(loss_good=0.0, duplicate_prob=0.05, late_prob=0.05, late_min_s=0.1, late_max_s=0.3,
                     corrupt_prob=0.05, corrupt_max_bits=3)
    link = RadioLink(cfg, seed=9)
    frame = bytes(range(34))
    arrivals, dup, corrupt = [], 0, 0
    for k in range(10000):
        d = link.transmit(k * 0.1, frame)
        assert 1 <= len(d) <= 2 and d == sorted(d, key=lambda x: x[0])
        dup += len(d) == 2
        for t_arr, data in d:
            assert len(data) == len(frame) and t_arr > k * 0.1
            bits = sum(bin(a ^ b).count("1") for a, b in zip(data, frame))
            assert bits <= 3
            corrupt += bits > 0
            arrivals.append((t_arr, k))
    assert dup / 10000 == pytest.approx(0.05, rel=0.2)
    assert corrupt / (10000 + dup) == pytest.approx(0.05, rel=0.2)
    order = [k for _, k in sorted(arrivals)]
    assert any(b < a for a, b in zip(order, order[1:]))  # some frames overtaken
    assert link.stats.late == pytest.approx(500, rel=0.2)


def test_link_is_deterministic_per_seed():
    def deliveries(seed):
        link = RadioLink(LinkConfig(loss_good=0.1, duplicate_prob=0.1, corrupt_prob=0.1), seed=seed)
        return [link.transmit(k * 0.05, b"abc" * 10) for k in range(500)]

    assert deliveries(4) == deliveries(4)
    assert deliveries(4) != deliveries(5)


def test_wire_time_and_pacer():
    assert wire_time_s(34, 230400) == pytest.approx(34 * 10 / 230400)
    assert wire_time_s(21, 115200) == pytest.approx(21 * 10 / 115200)
    p = SerialPacer(230400)
    s1, e1 = p.schedule(1.0, 34)
    s2, e2 = p.schedule(1.0, 56)  # queued behind the first
    assert s1 == 1.0 and s2 == pytest.approx(e1) and e2 == pytest.approx(e1 + 56 * 10 / 230400)
    s3, _ = p.schedule(2.0, 34)  # line idle again
    assert s3 == 2.0
    with pytest.raises(ValueError, match="loss_good"):
        LinkConfig(loss_good=2.0)


# --- camera zoom -----------------------------------------------------------------


def test_zoom_table_fov_and_inverse():
    assert math.degrees(fov_for_position(0)) == pytest.approx(60.0)
    assert math.degrees(fov_for_position(ZOOM_TELE)) == pytest.approx(3.3, abs=0.1)
    pos = np.arange(0, ZOOM_TELE + 1, 64)
    fov = fov_for_position(pos)
    assert np.all(np.diff(fov) < 0)  # monotone: more zoom, narrower
    assert np.allclose(position_for_fov(fov), pos, atol=1e-6)
    # non-linear: half-way in position is far from half-way in magnification
    mag_half = math.tan(fov_for_position(0) / 2) / math.tan(fov_for_position(ZOOM_TELE // 2) / 2)
    assert mag_half < 4.0
    assert vfov_for_position(0) < fov_for_position(0)
    assert position_for_fov(math.radians(90.0)) == 0.0  # clamped


def test_zoom_motion_takes_time_by_distance():
    cam = ZoomCamera(MAKI_ULTRA_20X)
    done = cam.command(1.0, ZOOM_TELE)
    assert done - 1.0 == pytest.approx(3.0 + MAKI_ULTRA_20X.start_delay_s)
    assert cam.position_at(1.0) == 0
    mid = cam.position_at(1.0 + 0.05 + 1.5)
    assert mid == pytest.approx(ZOOM_TELE / 2, abs=2)
    assert cam.moving(2.0) and not cam.moving(done)
    assert cam.position_at(done + 1) == ZOOM_TELE
    # a shorter move is quicker; a retarget starts from where the zoom is
    cam2 = ZoomCamera()
    assert cam2.command(0.0, 0x1000) - 0.0 < done - 1.0
    cam.command(10.0, 0x2000)
    here = cam.position_at(10.0)
    assert here == ZOOM_TELE
    assert cam.busy_until == pytest.approx(10.0 + 0.05 + 1.5)
    cam.command(10.5, 0x3000)  # reverse mid-move
    p_rev = cam.position_at(10.5)
    assert ZOOM_TELE > p_rev > 0x2000 and cam.target == 0x3000
    stopped = cam.cancel(11.0)
    assert cam.position_at(20.0) == stopped and not cam.moving(11.0)
    assert cam.command(30.0, 0x9999) and cam.target == ZOOM_TELE  # clamped to the optical range


# --- IMU --------------------------------------------------------------------------


def test_imu_specific_force_dmp_accel_and_baro():
    sc = load_scenario("circle")
    quiet = ImuConfig(accel_noise_mps2=0.0, accel_bias_sigma_mps2=0.0, baro_noise_m=0.0)
    tr = generate_imu_trace(Hover(), sc.site_obj, 2.0, quiet)
    assert len(tr.t_s) == 224 and np.allclose(np.diff(tr.t_s), 1 / 112)
    assert np.allclose(tr.specific_force_body_mps2, [0.0, 0.0, -9.80665])
    assert np.allclose(tr.baro_alt_msl_m, sc.site_obj.alt_msl_m + 34.2, atol=0.01)
    tr = generate_imu_trace(Circle(), sc.site_obj, 5.0, quiet)
    f = tr.specific_force_body_mps2
    assert np.allclose(f[:, 1], 0.0, atol=1e-9)  # coordinated: no side force
    assert np.allclose(np.linalg.norm(f, axis=1), math.hypot(4.0, 9.80665))
    assert np.allclose(tr.accel_ned_mps2, tr.acc_ned_mps2, atol=1e-9)
    noisy = generate_imu_trace(Circle(), sc.site_obj, 60.0,
                               ImuConfig(accel_bias_mps2=(0.1, -0.2, 0.05), accel_noise_mps2=0.03), seed=3)
    resid = noisy.specific_force_body_mps2 - generate_imu_trace(Circle(), sc.site_obj, 60.0, quiet) \
        .specific_force_body_mps2
    assert np.allclose(resid.mean(axis=0), [0.1, -0.2, 0.05], atol=0.005)
    assert resid.std(axis=0) == pytest.approx([0.03] * 3, rel=0.05)
    again = generate_imu_trace(Circle(), sc.site_obj, 60.0,
                               ImuConfig(accel_bias_mps2=(0.1, -0.2, 0.05), accel_noise_mps2=0.03), seed=3)
    assert np.array_equal(noisy.specific_force_body_mps2, again.specific_force_body_mps2)


def test_imu_csv_writer(tmp_path):
    sc = load_scenario("circle")
    tr = generate_imu_trace(Figure8(), sc.site_obj, 1.0, seed=1)
    p = tmp_path / "imu.csv"
    write_imu_csv(p, tr)
    rows = list(csv.reader(p.open()))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 1 + 112
    back = np.array(rows[1:], dtype=float)
    assert np.allclose(back[:, 0], tr.t_s) and np.allclose(back[:, 5:8], tr.specific_force_body_mps2, rtol=1e-8)
