"""Zoom scheduler core: anchor table validation, smooth-step values, the
apparent-size table, the zoom -> FOV table, rate limit, threshold, manual."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import ConfigError, build
from common.zoom import (
    DEFAULT_20X_FOV_TABLE, ZoomAnchorTable, ZoomFovTable, ZoomScheduler,
    ZoomSchedulerParams, apparent_fraction, apparent_size_anchor_table, required_hfov_rad,
    smoothstep,
)


# ------------------------------------------------------------ anchor table
@pytest.mark.parametrize("pairs,match", [
    ([[50, 0], [40, 100]], r"anchors\[1\]\.range_m=40\.0: must be greater than anchors\[0\]\.range_m=50\.0"),
    ([[50, 0], [50, 100]], r"anchors\[1\]\.range_m=50\.0"),
    ([[10, 0], [50, 2000], [90, 1000]], r"anchors\[2\]\.zoom_pos=1000\.0: must be >= anchors\[1\]\.zoom_pos=2000\.0"),
    ([[10, 0], [50, 0x4001]], r"anchors\[1\]\.zoom_pos=16385\.0: allowed 0x0000\.\.0x4000"),
    ([[10, -1], [50, 10]], r"anchors\[0\]\.zoom_pos=-1\.0"),
    ([[-5, 0], [50, 10]], r"anchors\[0\]\.range_m=-5\.0"),
    ([[10, 0], [float("nan"), 10]], r"anchors\[1\]\.range_m=nan"),
    ([[10, 0]], r"at least 2 anchors"),
    ([[10, 0, 3], [20, 5]], r"anchors\[0\]=\[10, 0, 3\]: expected \[range_m, zoom_pos\]"),
    ([[10, "0xZZ"], [20, 5]], r"anchors\[0\]\.zoom_pos='0xZZ': not a number"),
])
def test_anchor_validation_names_index_and_value(pairs, match):
    with pytest.raises(ValueError, match=match):
        ZoomAnchorTable.from_pairs(pairs)


def test_anchor_validation_through_config_names_the_key():
    with pytest.raises(ConfigError, match=r"zoom: anchors\[1\]\.range_m=40\.0"):
        build(ZoomSchedulerParams, {"anchors": [[50, 0], [40, 100]]}, "zoom")


def test_anchor_table_accepts_digital_zoom_max_and_hex_strings():
    t = ZoomAnchorTable.from_pairs([{"range_m": 10, "zoom_pos": "0x0000"},
                                    {"range_m": 900, "zoom_pos": "0x7AC0"}], max_zoom_pos=0x7AC0)
    assert t.zoom_pos == (0.0, float(0x7AC0))
    with pytest.raises(ValueError, match="0x4000"):
        ZoomAnchorTable.from_pairs([[10, 0], [900, 0x7AC0]])


def test_smoothstep_values():
    assert smoothstep(0.0) == 0.0
    assert smoothstep(1.0) == 1.0
    assert smoothstep(0.5) == 0.5
    assert smoothstep(0.25) == pytest.approx(0.15625)
    assert smoothstep(0.75) == pytest.approx(0.84375)
    assert smoothstep(-1.0) == 0.0 and smoothstep(2.0) == 1.0


def test_smooth_step_interpolation_between_anchors():
    t = ZoomAnchorTable((100.0, 200.0, 400.0), (1000.0, 3000.0, 3000.0))
    assert t.zoom_for_range(50.0) == 1000.0           # clamped below
    assert t.zoom_for_range(100.0) == 1000.0
    assert t.zoom_for_range(125.0) == pytest.approx(1000.0 + 2000.0 * 0.15625)
    assert t.zoom_for_range(150.0) == pytest.approx(2000.0)
    assert t.zoom_for_range(175.0) == pytest.approx(1000.0 + 2000.0 * 0.84375)
    assert t.zoom_for_range(200.0) == 3000.0
    assert t.zoom_for_range(300.0) == 3000.0          # flat segment
    assert t.zoom_for_range(1e6) == 3000.0            # clamped above
    assert math.isnan(t.zoom_for_range(float("nan")))
    # zero slope at every anchor (what smooth-step is for)
    h = 1e-3
    assert abs(t.zoom_for_range(200.0 - h) - 3000.0) < 1e-3


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0, 0x4000), min_size=2, max_size=8), st.floats(0, 1000))
def test_interpolation_is_monotonic_and_bounded(zs, r):
    zs = sorted(zs)
    ranges = [10.0 * (i + 1) for i in range(len(zs))]
    t = ZoomAnchorTable(tuple(ranges), tuple(zs))
    a, b = t.zoom_for_range(r), t.zoom_for_range(r + 1.0)
    assert zs[0] <= a <= zs[-1]
    assert b >= a - 1e-9


# ------------------------------------------------------------ zoom -> FOV
def test_default_fov_table_shape():
    T = DEFAULT_20X_FOV_TABLE
    assert math.degrees(T.fov_for_position(0)) == pytest.approx(60.0)
    assert 2.5 < math.degrees(T.fov_for_position(0x4000)) < 3.5
    assert T.magnification(0x4000) == pytest.approx(20.0, rel=0.01)
    # not linear in position: half the travel is far less than half the magnification
    assert T.magnification(0x2000) < 4.0
    # log-linear between points, clamped outside
    f1, f2 = T.fov_for_position(0x2000), T.fov_for_position(0x2800)
    assert T.fov_for_position(0x2400) == pytest.approx(math.sqrt(f1 * f2))
    assert T.fov_for_position(0x7000) == T.tele_hfov_rad
    assert T.position_for_fov(math.radians(90)) == 0.0
    assert T.position_for_fov(math.radians(1)) == 0x4000


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 0x4000))
def test_fov_position_round_trip(pos):
    T = DEFAULT_20X_FOV_TABLE
    assert T.position_for_fov(T.fov_for_position(pos)) == pytest.approx(pos, abs=1e-6)


def test_fov_table_validation():
    with pytest.raises(ValueError, match=r"zoom_pos\[1\]"):
        ZoomFovTable.from_deg([(0, 60), (0, 30)])
    with pytest.raises(ValueError, match=r"hfov_rad\[1\].*must be less"):
        ZoomFovTable.from_deg([(0, 60), (100, 61)])


# ------------------------------------------------------- apparent size
@pytest.mark.parametrize("span_m,fraction", [(2.0, 0.1), (3.0, 0.1), (1.0, 0.2)])
def test_apparent_size_table_keeps_fraction(span_m, fraction):
    T = DEFAULT_20X_FOV_TABLE
    tab = apparent_size_anchor_table(T, target_span_m=span_m, frame_fraction=fraction)
    lo, hi = tab.range_m[0], tab.range_m[-1]
    # the table spans exactly wide end .. tele end
    assert required_hfov_rad(lo, span_m, fraction) == pytest.approx(T.wide_hfov_rad)
    assert required_hfov_rad(hi, span_m, fraction) == pytest.approx(T.tele_hfov_rad)
    for r in np.geomspace(lo, hi, 400):
        fov = T.fov_for_position(tab.zoom_for_range(float(r)))
        assert apparent_fraction(float(r), span_m, fov) == pytest.approx(fraction, rel=0.05)
    # outside: saturates at the ends (target smaller than wanted far away)
    assert tab.zoom_for_range(lo / 2) == 0.0
    assert tab.zoom_for_range(hi * 3) == pytest.approx(0x4000)


def test_apparent_size_formula():
    # a 2 m target at 100 m should span 10 % of the frame: fov = 2 atan(10 / 100)
    assert required_hfov_rad(100.0, 2.0, 0.1) == pytest.approx(2 * math.atan(0.1))
    assert apparent_fraction(100.0, 2.0, 2 * math.atan(0.1)) == pytest.approx(0.1)


def test_default_params_anchors_are_the_apparent_size_table():
    p = ZoomSchedulerParams()
    t = p.anchor_table()
    assert len(t.range_m) == 16
    r = 100.0
    fov = DEFAULT_20X_FOV_TABLE.fov_for_position(t.zoom_for_range(r))
    assert apparent_fraction(r, 2.0, fov) == pytest.approx(0.1, rel=0.05)


# ------------------------------------------------------------ scheduler
def run(s: ZoomScheduler, times, ranges):
    return [(t, s.update(t, r)) for t, r in zip(times, ranges)]


def test_params_validation_and_ranges():
    for name in ZoomSchedulerParams.PARAM_RANGES:
        assert hasattr(ZoomSchedulerParams(), name)
    with pytest.raises(ValueError, match="max_rate_hz"):
        ZoomSchedulerParams(max_rate_hz=0.0)
    with pytest.raises(ValueError, match="wn_rad_s"):
        ZoomSchedulerParams(wn_rad_s=100.0)
    with pytest.raises(ValueError, match="manual_zoom_pos"):
        ZoomSchedulerParams(manual_zoom_pos=0x5000)
    s = ZoomScheduler()
    with pytest.raises(ValueError, match="unknown parameter .anchors."):
        s.set_param("anchors", 3)
    with pytest.raises(ValueError, match="threshold_pos"):
        s.set_param("threshold_pos", -1)
    s.set_param("threshold_pos", 256)
    assert s.params.threshold_pos == 256


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(1.0, 2000.0), min_size=50, max_size=400),
       st.floats(0.001, 0.05), st.floats(0.5, 5.0))
def test_rate_limit_whatever_the_input(ranges, dt, rate_hz):
    s = ZoomScheduler(ZoomSchedulerParams(max_rate_hz=rate_hz, threshold_pos=0.0, wn_rad_s=30.0))
    times = [k * dt for k in range(len(ranges))]
    sent = [t for t, d in run(s, times, ranges) if d.send]
    gaps = np.diff(sent)
    assert np.all(gaps >= 1.0 / rate_hz - 1e-12)


def test_no_more_than_two_sends_in_any_second_at_200hz():
    s = ZoomScheduler(ZoomSchedulerParams(threshold_pos=1.0, wn_rad_s=30.0))
    rng = np.random.default_rng(1)
    times = np.arange(0, 20, 0.005)
    ranges = rng.uniform(10, 500, size=len(times))       # wild jumps every tick
    sent = np.array([t for t, d in run(s, times, ranges) if d.send])
    assert len(sent) > 20
    for t0 in np.arange(0, 20, 0.05):
        assert np.count_nonzero((sent >= t0) & (sent < t0 + 1.0)) <= 2


def test_threshold_suppresses_small_changes():
    s = ZoomScheduler(ZoomSchedulerParams(threshold_pos=300.0, wn_rad_s=10.0))
    times = np.arange(0, 30, 0.005)
    base = 120.0
    # range jitters by +-0.5 m: zoom target moves far less than the threshold
    ranges = base + 0.5 * np.sin(times * 7.0)
    out = run(s, times, ranges)
    sends = [d for _, d in out if d.send]
    assert len(sends) == 1                                 # the first, then quiet
    # a real range change gets through
    s2 = ZoomScheduler(ZoomSchedulerParams(threshold_pos=300.0, wn_rad_s=10.0))
    out2 = run(s2, times, np.where(times < 10, 50.0, 250.0))
    sent = [d.target_pos for _, d in out2 if d.send]
    assert len(sent) >= 2
    assert all(abs(b - a) >= 300 for a, b in zip(sent, sent[1:]))
    final = s2.table.zoom_for_range(250.0)
    assert abs(sent[-1] - final) < 300


def test_smoothing_follows_a_step_without_jumping():
    s = ZoomScheduler(ZoomSchedulerParams(threshold_pos=1.0, wn_rad_s=2.0))
    times = np.arange(0, 10, 0.005)
    out = run(s, times, np.where(times < 1, 30.0, 300.0))
    sent = [(t, d.target_pos) for t, d in out if d.send]
    z_lo, z_hi = s.table.zoom_for_range(30.0), s.table.zoom_for_range(300.0)
    steps = np.diff([z for _, z in sent])
    assert np.all(steps >= 0)                         # critically damped: no overshoot
    assert max(steps) < 0.5 * (z_hi - z_lo)           # never one big jump
    assert sent[-1][1] == pytest.approx(z_hi, abs=2)


def test_manual_override_and_back():
    s = ZoomScheduler(ZoomSchedulerParams(threshold_pos=200.0))
    s.update(0.0, 100.0)
    s.set_manual(0x2000)
    d = s.update(0.1, 100.0)
    assert (d.mode, d.send) == ("manual", False)      # rate limit still applies
    d = s.update(0.5, 100.0)
    assert (d.mode, d.send, d.target_pos) == ("manual", True, 0x2000)
    for k in range(1, 40):                             # fixed: no further sends
        assert not s.update(0.5 + 0.05 * k, 30.0 + 10 * k).send
    s.set_param("manual_zoom_pos", 0x2080)             # small manual change: sent anyway
    assert s.update(3.0, 100.0).target_pos == 0x2080 and s.sends == 3
    s.set_manual(None)
    out = run(s, np.arange(3.1, 15, 0.005), np.full(2380, 300.0))
    sent = [d.target_pos for _, d in out if d.send]
    z_far = s.table.zoom_for_range(300.0)
    # glides from the manual value (CDF after 0.5 s at wn = 2: ~26 % of the step)
    assert 0x2080 < sent[0] < 0x2080 + 0.4 * (z_far - 0x2080)
    assert abs(sent[-1] - z_far) < 200           # within the threshold
    assert all(d.mode == "auto" for _, d in out)


def test_hold_on_non_finite_range_and_reset_from_camera():
    s = ZoomScheduler()
    d = s.update(0.0, float("nan"))
    assert (d.send, d.mode, d.target_pos) == (False, "hold", -1)
    s.reset(0x1000, t_s=0.0)
    d = s.update(0.5, float("nan"))
    assert (d.send, d.mode, d.target_pos) == (False, "hold", 0x1000)   # holds the camera's position
    s2 = ZoomScheduler(ZoomSchedulerParams(threshold_pos=100.0))
    s2.reset(s2.table.zoom_for_range(150.0), t_s=0.0)
    assert not any(s2.update(0.01 * k, 150.0).send for k in range(1, 300))


def test_time_going_backwards_does_not_block_or_burst():
    s = ZoomScheduler(ZoomSchedulerParams(threshold_pos=1.0, wn_rad_s=30.0))
    assert s.update(100.0, 50.0).send
    assert not s.update(50.0, 300.0).send              # clock stepped back
    sends = [t for t in np.arange(50.0, 52.0, 0.01) if s.update(float(t), 300.0 + t).send]
    assert sends and len(sends) <= 5


def test_params_from_toml_table_forms():
    p = build(ZoomSchedulerParams, {"anchors": [{"range_m": 20, "zoom_pos": "0x0000"},
                                                {"range_m": 300, "zoom_pos": "0x3800"}],
                                    "threshold_pos": 64.0}, "zoom")
    assert p.anchors == ((20.0, 0.0), (300.0, float(0x3800)))
    s = ZoomScheduler(p)
    assert s.table.zoom_for_range(160.0) == pytest.approx(0x3800 / 2)


# ------------------------------------------------------------ zoom while locked
def _locked(err_deg, n=50, t0=0.0, rate_hz=25.0, seed=0):
    import numpy as np
    from common.zoom import LockedZoom
    lz = LockedZoom()
    rng = np.random.default_rng(seed)
    for i in range(n):
        ox, oy = rng.normal(0.0, math.radians(err_deg), 2)
        lz.on_detection(t0 + i / rate_hz, True, True, ox, oy)
    return lz, t0 + (n - 1) / rate_hz


def test_locked_zoom_tightens_as_far_as_the_measured_error_allows():
    from common.zoom import DEFAULT_20X_FOV_TABLE, LockedZoom, required_hfov_rad
    # GIVEN tracked detections with a 0.3 deg RMS pointing error, target at 100 m
    lz, t = _locked(0.3, n=200)
    p = lz.params
    # THEN the floor's FOV keeps k_sigma x the error plus a margin inside the half height
    fl = lz.floor_pos(t, 100.0)
    hfov = DEFAULT_20X_FOV_TABLE.fov_for_position(fl)
    half_h = math.atan(math.tan(hfov / 2) / p.aspect)
    ex, ey = lz.rms_err_rad()
    assert math.degrees(ey) == pytest.approx(0.3, rel=0.25)
    # the half height covers k_sigma x the RMS or peak_margin x the offsets' envelope,
    # whichever is larger (white offsets: their peaks plus lead_s x a noisy rate)
    vx, vy = lz.envelope_rad()
    assert 2.0 * ex < vx < 8.0 * ex and 2.0 * ey < vy < 8.0 * ey
    cover = max(max(p.k_sigma * ex, p.peak_margin * vx) / p.aspect,
                max(p.k_sigma * ey, p.peak_margin * vy))
    assert half_h == pytest.approx(cover + p.span_margin * 1.0 / 100.0, rel=0.08)
    # and it is tighter than the GPS-only rule (a 2 m aircraft a tenth of the frame)
    # (white 25 Hz offsets are the worst case for the lead: their differenced rate is noise)
    assert hfov < 0.7 * required_hfov_rad(100.0, 2.0, 0.1)
    # a larger error zooms in less
    lz2, t2 = _locked(0.8, n=200)
    assert lz2.floor_pos(t2, 100.0) < fl
    # far away the tele end caps it
    lz3, t3 = _locked(0.05, n=200)
    assert lz3.floor_pos(t3, 5000.0) == pytest.approx(DEFAULT_20X_FOV_TABLE.max_zoom_pos)


def test_locked_zoom_needs_a_lock_and_lets_go_on_loss():
    from common.zoom import LockedZoom, ZoomScheduler
    lz = LockedZoom()
    # not locked before min_detections tracked detections; searching ones don't count
    for i in range(lz.params.min_detections - 1):
        lz.on_detection(i * 0.04, True, True, 0.001, 0.001)
        lz.on_detection(i * 0.04 + 0.01, True, False, 0.05, 0.05)
    assert lz.floor_pos(0.4, 100.0) is None
    lz.on_detection(0.4, True, True, 0.001, 0.001)
    assert lz.floor_pos(0.41, 100.0) is not None
    # NaN offsets are ignored, not a crash
    lz.on_detection(0.42, True, True, math.nan, 0.0)
    # the lock ends lock_timeout_s after the last tracked detection
    assert lz.floor_pos(0.4 + lz.params.lock_timeout_s + 0.01, 100.0) is None
    # the scheduler goes in with the floor and glides back without it: no jump
    lz, t = _locked(0.3, n=100)
    s = ZoomScheduler()
    s.reset(s.table.zoom_for_range(100.0), 0.0)
    tgt = []
    for k in range(400):                       # 8 s at 50 Hz: locked for 4 s, then lost
        tk = k * 0.02
        floor = lz.floor_pos(t if tk < 4.0 else t + 10.0, 100.0)
        d = s.update(tk, 100.0, floor)
        tgt.append(d.target_pos)
    table = s.table.zoom_for_range(100.0)
    assert max(tgt[:200]) > table + 2000       # zoomed in beyond the table while locked
    assert abs(tgt[-1] - table) < 300          # back near the table after the loss
    steps = [abs(b - a) for a, b in zip(tgt, tgt[1:])]
    assert max(steps) < 0.1 * (max(tgt) - table)   # smoothly, both ways


def test_locked_zoom_backs_off_as_soon_as_the_error_grows():
    from common.zoom import LockedZoom, LockedZoomParams
    # GIVEN two locked floors, RMS-only and with the envelope (and its lead),
    # after 4 s of a steady 0.05 deg pointing error at 25 detections/s
    rms_only = LockedZoom(LockedZoomParams(peak_margin=0.0, lead_s=0.0))
    env = LockedZoom(LockedZoomParams(peak_margin=1.3, lead_s=1.0))
    e0 = math.radians(0.05)
    t = 0.0
    for i in range(100):
        t = i * 0.04
        for lz in (rms_only, env):
            lz.on_detection(t, True, True, e0, -e0)
    w0 = env.locked_hfov_rad(150.0)
    # WHEN the error starts growing at 1 deg/s (a turn) for 0.2 s
    for i in range(1, 6):
        ti = t + i * 0.04
        o = e0 + math.radians(1.0) * i * 0.04
        for lz in (rms_only, env):
            lz.on_detection(ti, True, True, o, -e0)
    t_end = t + 0.2
    # THEN the envelope already covers the error extrapolated along its rate
    # (0.25 deg now, more along its smoothed rate) while the running mean square lags
    ex_env = env.envelope_rad()[0]
    assert math.degrees(ex_env) > 0.6
    assert env.locked_hfov_rad(150.0) > 1.4 * rms_only.locked_hfov_rad(150.0)
    assert rms_only.locked_hfov_rad(150.0) < 1.1 * w0
    # and once the error is steady again the envelope decays back (slowly, no jump)
    prev = env.locked_hfov_rad(150.0)
    o_end = e0 + math.radians(1.0) * 0.2
    widths = []
    for i in range(1, 500):
        env.on_detection(t_end + i * 0.04, True, True, o_end, -e0)
        widths.append(env.locked_hfov_rad(150.0))
    assert widths[-1] < 0.75 * prev
    assert max(abs(b - a) for a, b in zip([prev] + widths, widths)) < 0.05 * prev
    assert env.floor_pos(t_end + 20.0, 150.0) is not None


def test_locked_zoom_params_are_validated():
    from common.zoom import LockedZoomParams
    with pytest.raises(ValueError, match="k_sigma"):
        LockedZoomParams(k_sigma=-0.1)
    with pytest.raises(ValueError, match="settle_s"):
        LockedZoomParams(settle_s=-1.0)


def test_locked_zoom_widens_beyond_the_table_far_away_and_only_there():
    from common.zoom import DEFAULT_20X_FOV_TABLE, LockedZoom, LockedZoomParams, ZoomScheduler
    # GIVEN a lock whose measured pointing error (0.6 deg RMS per axis, the gimbal's
    # hold error) is larger than the tele end's half height (0.93 deg) allows
    lz, t = _locked(0.6, n=200)
    s = ZoomScheduler()
    far, near = 600.0, 60.0
    table_far, table_near = s.table.zoom_for_range(far), s.table.zoom_for_range(near)
    assert table_far == pytest.approx(DEFAULT_20X_FOV_TABLE.max_zoom_pos)   # the table: tele
    # WHEN asked for a ceiling far away, where the table sits at the tele end
    ceil = lz.ceiling_pos(t, far, table_far)
    # THEN it is the measured error's position, wider than the table, and the
    # scheduler's zoom goes there at once, not through its smoothing
    assert ceil is not None and ceil == pytest.approx(lz.floor_pos(t, far))
    assert ceil < table_far - 1000
    s.reset(table_far, 0.0)
    d = s.update(0.0, far, lz.floor_pos(t, far), ceil)
    assert d.target_pos == round(ceil)
    # near, where the measured error's position is tighter than the table, it is a
    # ceiling too with `follow` (a growing error widens at once), else a floor alone
    assert lz.floor_pos(t, near) > table_near
    assert lz.ceiling_pos(t, near, table_near) == pytest.approx(lz.floor_pos(t, near))
    lz.set_params(LockedZoomParams(follow=False))
    assert lz.ceiling_pos(t, near, table_near) is None
    lz.set_params(LockedZoomParams())
    # nor where the table's frame is wide (the range table > widen_table_hfov_rad):
    # a large measured error there (a lock's acquisition slew) stays a floor only
    big, tb = _locked(3.0, n=200)
    mid = 108.0
    table_mid = s.table.zoom_for_range(mid)
    assert DEFAULT_20X_FOV_TABLE.fov_for_position(table_mid) > big.params.widen_table_hfov_rad
    assert big.floor_pos(tb, mid) < table_mid
    assert big.ceiling_pos(tb, mid, table_mid) is None
    # and none when widening is off or the camera is not locked
    off = LockedZoom(LockedZoomParams(widen=False))
    for i in range(50):
        off.on_detection(i * 0.04, True, True, math.radians(0.6), math.radians(0.6))
    assert off.floor_pos(2.0, far) is not None and off.ceiling_pos(2.0, far, table_far) is None
    assert lz.ceiling_pos(t + 10.0, far, table_far) is None


def test_locked_zoom_forgets_the_acquisition_slew_once_the_lock_settles():
    from common.zoom import LockedZoom, LockedZoomParams
    # GIVEN a lock that starts 20 deg off (the gimbal still slewing onto the aircraft),
    # the offsets falling to the gimbal's ~0.5 deg hold error within 1.5 s
    def offsets(t):
        return math.radians(20.0) * math.exp(-t / 0.3) + math.radians(0.5) * math.sin(math.pi * t)
    new, old = LockedZoom(), LockedZoom(LockedZoomParams(settle_s=0.0))
    for i in range(int(2.6 * 25)):
        t = i / 25.0
        for lz in (new, old):
            lz.on_detection(t, True, True, offsets(t), 0.3 * offsets(t))
    t_end = (int(2.6 * 25) - 1) / 25.0
    # WHEN asked 2.6 s into the lock, far away (the range table at the tele end)
    # THEN the settled lock's statistics are the hold error's (its envelope <= 1 deg,
    # so the zoom goes in), while without the restart the slew's 20 deg still widen
    # the frame far beyond the table (the running mean square and the envelope
    # remember it for many seconds)
    assert math.degrees(new.envelope_rad()[0]) < 1.0
    assert math.degrees(new.rms_err_rad()[0]) < 1.0
    assert math.degrees(old.envelope_rad()[0]) > 5.0
    assert new.floor_pos(t_end, 400.0) > old.floor_pos(t_end, 400.0) + 4000
    # and before the lock is settle_s old the slew still counts (the zoom stays wide
    # while the gimbal is still slewing)
    early = LockedZoom()
    for i in range(25):
        early.on_detection(i / 25.0, True, True, offsets(i / 25.0), 0.0)
    assert math.degrees(early.envelope_rad()[0]) > 5.0


def test_scheduler_widens_to_a_ceiling_fast_and_tightens_at_the_rate_limit():
    from common.zoom import ZoomScheduler, ZoomSchedulerParams
    p = ZoomSchedulerParams(max_rate_hz=2.0, widen_interval_s=0.1, threshold_pos=64.0)
    s = ZoomScheduler(p)
    s.reset(12000, 0.0)
    t_sent = next(t for t in np.arange(0.0, 2.0, 0.02) if s.update(float(t), 100.0, 14000.0).send)
    # GIVEN a command just sent while tightening (the floor above the table)
    # WHEN 0.12 s later a ceiling below it says the frame must widen
    d = s.update(t_sent + 0.12, 100.0, 14000.0, 11000.0)
    # THEN it goes out at once, at the ceiling, not after the 0.5 s rate limit
    assert d.send and d.target_pos == 11000
    # while tightening again waits for the rate limit
    assert not s.update(t_sent + 0.24, 100.0, 14000.0).send
    later = [t for t in np.arange(t_sent + 0.26, t_sent + 1.2, 0.02)
             if s.update(float(t), 100.0, 14000.0).send]
    assert later and later[0] >= t_sent + 0.12 + 0.5 - 1e-9
    # and repeated widening is still paced at widen_interval_s (no command storm)
    s2 = ZoomScheduler(p)
    s2.reset(16000, 0.0)
    sends = [t for t in np.arange(0.0, 1.0, 0.02)
             if s2.update(float(t), 100.0, 16000.0, 16000.0 - 2000.0 * t).send]
    assert len(sends) <= 11 and all(b - a >= 0.1 - 1e-9 for a, b in zip(sends, sends[1:]))


def test_locked_zoom_follows_a_growing_error_at_once_near():
    from common.zoom import DEFAULT_20X_FOV_TABLE, LockedZoom, LockedZoomParams, ZoomScheduler
    # GIVEN a settled lock at 80 m (the range table about 10 deg wide) with a small
    # error: the zoom tight, well past the table
    near = 80.0
    follow, floor_only = LockedZoom(), LockedZoom(LockedZoomParams(follow=False))
    sched = {id(follow): ZoomScheduler(), id(floor_only): ZoomScheduler()}
    t = 0.0
    pos = {}
    for k in range(int(6.0 * 50)):
        t = k * 0.02
        o = math.radians(0.2) * math.sin(math.pi * t)
        if k % 2 == 0:
            for lz in (follow, floor_only):
                lz.on_detection(t, True, True, o, o)
        for lz in (follow, floor_only):
            s = sched[id(lz)]
            tp = s.table.zoom_for_range(near)
            pos[id(lz)] = s.update(t, near, lz.floor_pos(t, near), lz.ceiling_pos(t, near, tp)).target_pos
    table = ZoomScheduler().table.zoom_for_range(near)
    assert pos[id(follow)] > table + 2000 and pos[id(floor_only)] > table + 2000
    # WHEN the error jumps to 1.5 deg (the gimbal lagging in a turn)
    for k in range(1, 16):                       # 0.3 s
        tk = t + k * 0.02
        if k % 2 == 0:
            for lz in (follow, floor_only):
                lz.on_detection(tk, True, True, math.radians(1.5), math.radians(1.5))
        for lz in (follow, floor_only):
            s = sched[id(lz)]
            pos[id(lz)] = s.update(tk, near, lz.floor_pos(tk, near),
                                   lz.ceiling_pos(tk, near, s.table.zoom_for_range(near))).target_pos
    # THEN with follow the zoom is already at the measured error's FOV (a frame that
    # holds 1.5 deg), without it still gliding through the smoothing filter
    need = follow.floor_pos(t + 0.3, near)
    assert DEFAULT_20X_FOV_TABLE.fov_for_position(need) > math.radians(4.5)
    assert pos[id(follow)] <= need + 1
    assert pos[id(floor_only)] > need + 1000


def test_zoom_backs_off_for_the_gps_bias_as_soon_as_the_track_coasts():
    """Radio outages (issue 27): the track covariance lacks the GPS bias, so while the
    track coasts (or a lost track's prediction is followed) the uncertainty ceiling
    adds COAST_UNMODELLED_M to the setpoint's sigma; while tracking it does not."""
    from common.zoom import (COAST_UNMODELLED_M, DEFAULT_20X_FOV_TABLE, ZoomScheduler,
                             ZoomSchedulerParams, apparent_size_anchor_table, uncertainty_ceiling_pos)
    table = apparent_size_anchor_table(DEFAULT_20X_FOV_TABLE, target_span_m=2.0, frame_fraction=0.1)
    rng_m, sigma_rad, span_m = 105.0, math.radians(0.1), 2.0
    fov = DEFAULT_20X_FOV_TABLE

    def run(modes_by_time, t_end_s):
        s = ZoomScheduler(ZoomSchedulerParams(anchors=table.as_pairs()))
        s.reset(table.zoom_for_range(rng_m), 0.0)
        sent = []
        for k in range(int(t_end_s * 50)):          # the zoom service's 50 Hz loop, simulated time
            t = k / 50.0
            mode = [m for t0, m in modes_by_time if t >= t0][-1]
            ceil = uncertainty_ceiling_pos(fov, sigma_rad, rng_m, span_m, mode=mode)
            d = s.update(t, rng_m, None, ceil)
            if d.send:
                sent.append((t, d.target_pos))
        return s, sent

    # GIVEN a track at 105 m whose covariance says 0.1 deg (the table's frame covers it)
    table_pos = table.zoom_for_range(rng_m)
    assert uncertainty_ceiling_pos(fov, sigma_rad, rng_m, span_m, mode="tracking") > table_pos
    # WHEN it keeps tracking for 3 s: THEN the zoom stays on the range table (nothing sent)
    s, sent = run([(0.0, "tracking")], 3.0)
    assert sent == [] and s.last_sent_pos == pytest.approx(table_pos, abs=1)
    for mode in ("coasting", "predicting"):
        # WHEN the track coasts (or a lost one's prediction is followed) from t = 1 s, sigma unchanged
        s, sent = run([(0.0, "tracking"), (1.0, mode)], 3.0)
        # THEN within 0.1 s a zoom-out goes to the camera, to a frame whose half height
        # covers 2 sigma of hypot(sigma, COAST_UNMODELLED_M / range) plus half the span
        assert sent and 1.0 <= sent[0][0] <= 1.1
        half_v = math.atan(math.tan(fov.fov_for_position(sent[0][1]) / 2.0) * 9.0 / 16.0)
        need = 2.0 * math.hypot(sigma_rad, COAST_UNMODELLED_M / rng_m) + math.atan(span_m / 2.0 / rng_m)
        assert half_v >= need - 1e-3
        assert sent[0][1] < table_pos - 1000       # well wider than the table's frame
    # and with coast_unmodelled_m = 0 the ceiling is sigma's alone, as before
    assert (uncertainty_ceiling_pos(fov, sigma_rad, rng_m, span_m, mode="coasting", coast_unmodelled_m=0.0)
            == uncertainty_ceiling_pos(fov, sigma_rad, rng_m, span_m, mode="tracking"))
