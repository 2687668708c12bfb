"""Lost-link behaviour (common/pointing/scan.py) in simulated time: hold, or
scan along the predicted path and then a pattern, and reacquire with no
jump beyond the rate limit. The loop below composes the cores exactly as
services/pointing/service.py does (law -> scan -> manual)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.params import replace_param
from common.pointing import MountModel, PointingLaw, PointingParams, TrackSample, TravelLimits
from common.pointing.manual import ManualOverride
from common.pointing.scan import LostLinkScan, ScanParams, pattern_waypoints

TICK_S = 0.005


class Req:
    def __init__(self, action, az=math.nan, el=math.nan, frame="world", d_az=0.0, d_el=0.0):
        self.action, self.az_rad, self.el_rad, self.frame = action, az, el, frame
        self.d_az_rad, self.d_el_rad, self.by = d_az, d_el, "test"


class Station:
    """law + scan + manual, stepped like the pointing service."""

    def __init__(self, scan_params: ScanParams, limits: TravelLimits | None = None):
        self.limits = limits or TravelLimits()
        self.law = PointingLaw(PointingParams(), MountModel(), self.limits)
        self.scan = LostLinkScan(scan_params, MountModel(), self.limits)
        self.manual = ManualOverride(self.limits, MountModel())
        self.out = []
        self.last = None

    def step(self, t, sample=None, req=None):
        if req is not None:
            self.manual.request(req, t, self.last or self.law.last_setpoint)
        if sample is not None:
            self.scan.on_track(sample)
            sp = self.law.on_track(sample, t)
        else:
            sp = self.law.tick(t)
        if sp is None:
            return None
        ext = self.manual.active or self.manual.release_pending
        if not ext:
            sp = self.scan.apply(sp, t, self.law)
        sp = self.manual.apply(sp, t, self.law)
        self.scan.note_output(sp, t, external=ext)
        self.last = sp
        self.out.append(sp)
        return sp


def target(t):
    """10 m/s eastwards, 300 m north, 60 m up."""
    return (-100.0 + 10.0 * t, 300.0, 60.0), (10.0, 0.0, 0.0)


def run(st: Station, t0, t1, status_at, truth=target, sample_every=2):
    """Ticks at 200 Hz; a track sample every `sample_every` ticks with
    status_at(t) (None: no sample at all, i.e. stale)."""
    n = int(round((t1 - t0) / TICK_S))
    for k in range(n):
        t = t0 + k * TICK_S
        status = status_at(t)
        s = None
        if status is not None and k % sample_every == 0:
            pos, vel = truth(t)
            s = TrackSample(k, t, pos, vel, status)
        st.step(t, s)


def max_rates(sps):
    el = np.array([s.el_shaft_rad for s in sps])
    az = np.array([s.az_shaft_rad for s in sps])
    t = np.array([s.t_s for s in sps])
    dt = np.diff(t)
    ok = dt > 0
    return (float(np.max(np.abs(np.diff(el))[ok] / dt[ok])),
            float(np.max(np.abs(np.diff(az))[ok] / dt[ok])))


def test_hold_mode_holds_at_the_last_track():
    st = Station(ScanParams(mode="hold"))
    run(st, 0.0, 5.0, lambda t: "tracking")
    last = st.out[-1]
    run(st, 5.0, 20.0, lambda t: "lost")
    held = [s for s in st.out if s.t_s >= 5.0]
    assert all(s.mode == "hold-lost" for s in held)
    assert {(s.el_shaft_rad, s.az_shaft_rad) for s in held} == {(last.el_shaft_rad, last.az_shaft_rad)}


def test_scan_follows_the_predicted_path_then_the_pattern_then_reacquires():
    p = ScanParams(mode="scan", timeout_s=1.0, predict_s=6.0, pattern="sweep",
                   sweep_width_start_rad=math.radians(10), sweep_width_step_rad=math.radians(10),
                   sweep_width_max_rad=math.radians(30), sweep_rows=3, scan_rate_rad_s=0.4)
    st = Station(p)
    # GIVEN a target tracked for 5 s
    run(st, 0.0, 5.0, lambda t: "tracking")
    sp_last = st.out[-1]
    assert sp_last.mode == "tracking"
    # WHEN the track is lost (the estimator keeps publishing status "lost")
    run(st, 5.0, 30.0, lambda t: "lost")
    sps = [s for s in st.out if s.t_s >= 5.0]
    # THEN it holds for timeout_s ...
    early = [s for s in sps if s.t_s < 5.0 + 1.0 - 1e-9]
    assert early and all(s.mode == "hold-lost" for s in early)
    assert all((s.el_shaft_rad, s.az_shaft_rad) == (sp_last.el_shaft_rad, sp_last.az_shaft_rad)
               for s in early)
    # ... then follows the predicted path (the target keeps moving east: azimuth grows)
    path = [s for s in sps if "scan-path" in s.notes]
    assert path and all(s.mode == "scan" and "predicted path" in s.reason for s in path)
    assert path[0].t_s == pytest.approx(6.0, abs=0.01)
    assert path[-1].t_s == pytest.approx(12.0, abs=0.01)
    assert path[-1].az_shaft_rad > path[0].az_shaft_rad + 0.1
    # and points at the extrapolated position once it has caught up
    t_end = path[-1].t_s
    pos, _ = target(t_end)
    want_az = math.atan2(pos[0], pos[1])
    want_el = math.atan2(pos[2], math.hypot(pos[0], pos[1]))
    assert path[-1].az_shaft_rad == pytest.approx(want_az, abs=0.02)
    assert path[-1].el_shaft_rad == pytest.approx(want_el, abs=0.02)
    assert path[-1].track_seq == sp_last.track_seq   # no new track data behind it
    # ... then the sweep around the last known position
    pat = [s for s in sps if "scan-pattern" in s.notes]
    assert pat and pat[0].t_s == pytest.approx(12.0, abs=0.01)
    assert all(s.mode == "scan" and "sweep around the last known position" in s.reason for s in pat)
    g = st.scan._good
    c_az = math.atan2(g.pos_enu_m[0], g.pos_enu_m[1])
    c_el = math.atan2(g.pos_enu_m[2], math.hypot(g.pos_enu_m[0], g.pos_enu_m[1]))
    az = np.array([s.az_shaft_rad for s in pat])
    el = np.array([s.el_shaft_rad for s in pat])
    # the widest pass reaches +-30 deg of azimuth around the centre, rows at 0, +-5 deg
    assert az.max() == pytest.approx(c_az + math.radians(30), abs=1e-6)
    assert az.min() == pytest.approx(c_az - math.radians(30), abs=1e-6)
    assert el.max() == pytest.approx(c_el + math.radians(5), abs=1e-6)
    assert el.min() == pytest.approx(c_el - math.radians(5), abs=1e-6)
    # the scan never exceeds its rate limits
    r_el, r_az = max_rates(sps)
    assert r_el <= p.max_rate_el_rad_s + 1e-9 and r_az <= p.max_rate_az_rad_s + 1e-9
    # WHEN fixes return (3 samples initialising, then tracking) far from the scan position
    n_before = len(st.out)
    run(st, 30.0, 31.0, lambda t: "initialising" if t < 30.1 else "tracking")
    run(st, 31.0, 40.0, lambda t: "tracking")
    back = st.out[n_before - 1:]
    assert any("scan-reacquire" in s.notes and "initialising" in s.reason for s in back)
    assert back[-1].mode == "tracking" and back[-1].reason == ""
    assert st.scan.phase == "idle"
    # THEN no jump beyond the rate limit on the way back, and on the track afterwards
    r_el, r_az = max_rates(back)
    assert r_el <= p.max_rate_el_rad_s + 1e-9 and r_az <= p.max_rate_az_rad_s + 1e-9
    pos, _ = target(40.0 + 0.4)
    assert back[-1].az_shaft_rad == pytest.approx(math.atan2(pos[0], pos[1]), abs=0.02)
    # the first tracking setpoint came ~as soon as the law followed (within 3 s)
    t_track = next(s.t_s for s in back if s.mode == "tracking")
    assert t_track < 33.0


def test_stale_track_scans_too_and_spiral_pattern():
    p = ScanParams(mode="scan", timeout_s=0.5, predict_s=0.0, pattern="spiral",
                   spiral_max_rad=math.radians(20), scan_rate_rad_s=0.5)
    st = Station(p)
    run(st, 0.0, 3.0, lambda t: "tracking")
    # no sample at all: the law's staleness limit (0.3 s), then the scan's timeout
    run(st, 3.0, 20.0, lambda t: None)
    sps = [s for s in st.out if s.t_s >= 3.0]
    assert any(s.mode == "hold-stale" for s in sps)
    pat = [s for s in sps if s.mode == "scan"]
    assert pat and pat[0].t_s == pytest.approx(3.3 + 0.5, abs=0.02)
    assert all("scan-pattern" in s.notes for s in pat)         # predict_s = 0: straight to the pattern
    g = st.scan._good
    c = (math.atan2(g.pos_enu_m[2], math.hypot(g.pos_enu_m[0], g.pos_enu_m[1])),
         math.atan2(g.pos_enu_m[0], g.pos_enu_m[1]))
    r_sky = [math.hypot(s.el_shaft_rad - c[0], (s.az_shaft_rad - c[1]) * math.cos(c[0])) for s in pat]
    assert max(r_sky) == pytest.approx(math.radians(20), abs=math.radians(1.0))
    # when samples resume (tracking), it hands back with no jump
    n = len(st.out)
    run(st, 20.0, 26.0, lambda t: "tracking")
    back = st.out[n - 1:]
    assert back[-1].mode == "tracking"
    r_el, r_az = max_rates(back)
    assert r_el <= p.max_rate_el_rad_s + 1e-9 and r_az <= p.max_rate_az_rad_s + 1e-9


def test_pattern_stays_within_travel_and_above_el_min():
    lim = TravelLimits(el_min_rad=-0.1, el_max_rad=0.5, az_min_rad=-0.3, az_max_rad=0.3)
    p = ScanParams(mode="scan", sweep_width_max_rad=math.radians(90), el_min_rad=0.05, sweep_rows=5)
    wps = pattern_waypoints(p, 0.06, 0.2, lim)
    el = [w[0] for w in wps]
    az = [w[1] for w in wps]
    assert min(el) >= 0.05 and max(el) <= 0.5
    assert min(az) == pytest.approx(-0.3) and max(az) == pytest.approx(0.3)
    # widths grow pass by pass: 10, 20, ... 90 deg half-widths (before clamping)
    wide = pattern_waypoints(p, 0.2, 0.0, TravelLimits())
    half = sorted({round(abs(w[1]), 9) for w in wide})
    assert half == pytest.approx([math.radians(d) for d in range(10, 91, 10)])


def test_every_hold_holds_where_the_gimbal_was_last_sent():
    # GIVEN the operator points manually while the track is lost (mode hold) ...
    st = Station(ScanParams(mode="hold"))
    run(st, 0.0, 2.0, lambda t: "tracking")
    run(st, 2.0, 3.0, lambda t: "lost")
    st.step(3.0, None, Req("point", az=math.radians(120), el=math.radians(30)))
    for k in range(1, 100):
        st.step(3.0 + k * TICK_S)
    assert st.out[-1].mode == "manual"
    # WHEN they release with the track still lost
    st.step(3.5, None, Req("release"))
    for k in range(1, 200):
        st.step(3.5 + k * TICK_S)
    # THEN it holds where the manual pointing left it (the law's own last setpoint is elsewhere)
    after = [s for s in st.out if s.t_s > 3.5]
    assert all(s.mode in ("hold-lost", "hold-stale") for s in after)
    assert all(s.az_shaft_rad == pytest.approx(math.radians(120)) for s in after)
    # and when the track returns the law restarts from there: no jump
    n = len(st.out)
    run(st, 4.5, 8.0, lambda t: "tracking")
    back = st.out[n - 1:]
    assert back[-1].mode == "tracking"
    r_el, r_az = max_rates(back)
    p = ScanParams()
    assert r_el <= p.max_rate_el_rad_s + 1e-9 and r_az <= p.max_rate_az_rad_s + 1e-9


def test_a_hold_during_the_hand_back_keeps_it_rate_limited():
    # GIVEN a scan far from the target (a wide sweep)
    p = ScanParams(mode="scan", timeout_s=0.5, predict_s=0.0, scan_rate_rad_s=1.0,
                   sweep_width_start_rad=math.radians(90), sweep_rows=1)
    st = Station(p)
    run(st, 0.0, 2.0, lambda t: "tracking")
    run(st, 2.0, 4.0, lambda t: "lost")
    assert st.out[-1].mode == "scan"
    n = len(st.out)
    # WHEN the track returns for one sample (the hand-back starts: the law is
    # restarted at the scan position), is lost again at once for less than
    # timeout_s (a hold right after the restart), and then returns for good
    run(st, 4.0, 4.005, lambda t: "tracking")
    run(st, 4.005, 4.3, lambda t: "lost")
    run(st, 4.3, 12.0, lambda t: "tracking")
    back = st.out[n - 1:]
    # THEN it held where the gimbal was, and handed back within the rate limits
    assert any(s.mode == "hold-lost" for s in back)
    assert back[-1].mode == "tracking"
    assert abs(back[-1].az_shaft_rad - st.out[n - 1].az_shaft_rad) > math.radians(60)  # a long way back
    r_el, r_az = max_rates(back)
    assert r_el <= p.max_rate_el_rad_s + 1e-9 and r_az <= p.max_rate_az_rad_s + 1e-9


def test_params_validate_and_set_live():
    p = ScanParams()
    assert p.mode == "hold"
    q = replace_param(p, "mode", "scan")
    assert q.mode == "scan"
    with pytest.raises(ValueError, match="mode"):
        replace_param(p, "mode", "spin")
    with pytest.raises(ValueError, match="sweep_width_max_rad"):
        ScanParams(sweep_width_start_rad=1.0, sweep_width_max_rad=0.5)
    with pytest.raises(ValueError, match="sweep_rows"):
        ScanParams(sweep_rows=2.5)
    # switching to hold while scanning stops the scan where it is
    st = Station(ScanParams(mode="scan", timeout_s=0.0, predict_s=0.0))
    run(st, 0.0, 2.0, lambda t: "tracking")
    run(st, 2.0, 4.0, lambda t: "lost")
    assert st.out[-1].mode == "scan"
    here = (st.out[-1].el_shaft_rad, st.out[-1].az_shaft_rad)
    st.scan.set_params(replace_param(st.scan.params, "mode", "hold"))
    run(st, 4.0, 5.0, lambda t: "lost")
    assert st.out[-1].mode == "hold-lost"
    assert (st.out[-1].el_shaft_rad, st.out[-1].az_shaft_rad) == pytest.approx(here, abs=0.01)
