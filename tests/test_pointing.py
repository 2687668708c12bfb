"""Geometry, mount model, pointing law, CDF and gimbal safety gate, in simulated time."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.estimation import FixInput, TrackFilter, replace_param
from common.filters import CriticallyDampedFilter
from common.geodesy import Site, enu_to_az_el_range
from common.pointing import (
    MountModel,
    MountParams,
    PointingLaw,
    PointingParams,
    SafetyGate,
    SafetyParams,
    TrackSample,
    TravelLimits,
    unwrap_within,
    wrap_pi,
)

TICK_S = 0.005  # 200 Hz


def sample(pos, vel=(0.0, 0.0, 0.0), t=0.0, seq=0, status="tracking"):
    return TrackSample(seq, t, tuple(pos), tuple(vel), status)


def run_law(law, traj, t0, t1, track_dt=0.01):
    """Drive `law` at 200 Hz with track samples of traj(t) -> (pos, vel) every track_dt."""
    out = []
    n = int(round((t1 - t0) / TICK_S))
    every = int(round(track_dt / TICK_S))
    for k in range(n + 1):
        t = t0 + k * TICK_S
        if k % every == 0:
            pos, vel = traj(t)
            sp = law.on_track(sample(pos, vel, t, k), t)
        else:
            sp = law.tick(t)
        out.append(sp)
    return out


# -- geometry against known values ------------------------------------------------


def test_a_target_10_km_away_matches_pymap3d():
    # GIVEN a site and a target 10 km away at az 37 deg, el 3 deg (from pymap3d)
    site = Site(47.3977, 8.5456, 420.0)
    lat, lon, h = pymap3d.aer2geodetic(37.0, 3.0, 10_000.0, site.lat_deg, site.lon_deg, 420.0)
    # WHEN it is converted to ENU and pointed at (identity mount, no lead)
    enu = site.geodetic_to_enu(lat, lon, h)
    np.testing.assert_allclose(enu, pymap3d.geodetic2enu(lat, lon, h, site.lat_deg,
                                                         site.lon_deg, 420.0), atol=1e-6)
    az, el, rng = enu_to_az_el_range(enu)
    law = PointingLaw(PointingParams(latency_s=0.0))
    sp = law.on_track(sample(enu), 0.0)
    # THEN azimuth, elevation and range are pymap3d's
    assert math.degrees(float(az)) == pytest.approx(37.0, abs=1e-9)
    assert math.degrees(float(el)) == pytest.approx(3.0, abs=1e-9)
    assert float(rng) == pytest.approx(10_000.0, abs=1e-6)
    assert sp.target_az_shaft_rad == pytest.approx(math.radians(37.0), abs=1e-12)
    assert sp.target_el_shaft_rad == pytest.approx(math.radians(3.0), abs=1e-12)
    assert sp.slant_range_m == pytest.approx(10_000.0, abs=1e-6)


def test_a_site_at_1500m_msl_with_a_geoid_separation():
    # GIVEN a site 1500 m above MSL where the geoid is 17 m below the ellipsoid
    n_m = -17.0
    site = Site(39.74, -104.99, 1500.0, height_datum="msl", geoid_sep_m=n_m)
    assert site.alt_hae_m == pytest.approx(1483.0)
    # AND a target 3 km north-east at 1650 m MSL (the same N applies there)
    lat, lon = 39.76, -104.97
    tgt_hae = site.msl_to_hae(1650.0)
    # WHEN its direction is computed
    enu = site.geodetic_to_enu(lat, lon, tgt_hae)
    az, el, rng = enu_to_az_el_range(enu)
    # THEN it agrees with pymap3d given both heights above the ellipsoid
    az_r, el_r, rng_r = pymap3d.geodetic2aer(lat, lon, 1650.0 + n_m, site.lat_deg, site.lon_deg,
                                             1500.0 + n_m)
    assert math.degrees(float(az)) == pytest.approx(az_r, abs=1e-9)
    assert math.degrees(float(el)) == pytest.approx(el_r, abs=1e-9)
    assert float(rng) == pytest.approx(rng_r, abs=1e-6)
    # AND mixing datums (site MSL taken as HAE) would be visibly wrong
    _, el_wrong, _ = pymap3d.geodetic2aer(lat, lon, 1650.0 + n_m, site.lat_deg, site.lon_deg, 1500.0)
    assert abs(el_wrong - el_r) > 0.2  # degrees


def test_an_azimuth_sweep_through_north_is_continuous():
    # GIVEN a target circling the site anticlockwise seen from above, crossing north
    r, w = 800.0, -0.2  # rad/s of azimuth (negative: north-west -> north -> ...)

    def traj(t):
        az = math.radians(20.0) + w * t  # 20 deg -> -20 deg through 0 (north)
        return ((r * math.sin(az), r * math.cos(az), 150.0),
                (r * w * math.cos(az), -r * w * math.sin(az), 0.0))

    law = PointingLaw(PointingParams(latency_s=0.0))
    sps = run_law(law, traj, 0.0, 3.5)
    tgt = np.array([s.target_az_shaft_rad for s in sps])
    out = np.array([s.az_shaft_rad for s in sps])
    # THEN the azimuth is continuous through north
    assert np.max(np.abs(np.diff(tgt))) < 0.0021  # 0.2 rad/s x 10 ms per track sample
    assert np.max(np.abs(np.diff(out))) < 0.01
    assert tgt[0] == pytest.approx(math.radians(20.0), abs=1e-9)
    assert tgt[-1] < math.radians(-19.0)


def test_an_azimuth_sweep_through_south_never_jumps_at_180_deg():
    r, w = 800.0, 0.2

    def traj(t):
        az = math.radians(170.0) + w * t  # 170 deg -> 210 deg (= -150 deg)
        return ((r * math.sin(az), r * math.cos(az), 150.0),
                (r * w * math.cos(az), -r * w * math.sin(az), 0.0))

    law = PointingLaw(PointingParams(latency_s=0.0))
    sps = run_law(law, traj, 0.0, 3.5)
    tgt = np.array([s.target_az_shaft_rad for s in sps])
    assert np.max(np.abs(np.diff(tgt))) < 0.0021  # 0.2 rad/s x 10 ms per track sample
    assert tgt[-1] > math.pi  # unwrapped beyond +180 deg, no wrap to -180
    assert all(s.notes == () for s in sps)


def test_azimuth_unwinds_only_when_the_travel_limit_forces_it():
    # GIVEN a target circling several times (1 rad/s) and +-270 deg of travel
    lim = TravelLimits(az_min_rad=-1.5 * math.pi, az_max_rad=1.5 * math.pi)
    r, w = 800.0, 1.0

    def traj(t):
        az = w * t
        return ((r * math.sin(az), r * math.cos(az), 150.0),
                (r * w * math.cos(az), -r * w * math.sin(az), 0.0))

    law = PointingLaw(PointingParams(latency_s=0.0), limits=lim)
    sps = run_law(law, traj, 0.0, 9.0)
    tgt = np.array([s.target_az_shaft_rad for s in sps])
    jumps = np.flatnonzero(np.abs(np.diff(tgt)) > 0.1)
    # THEN the target grows continuously to +270 deg, unwinds once by one turn, ...
    assert len(jumps) == 1
    k = jumps[0]
    assert tgt[k] == pytest.approx(lim.az_max_rad, abs=0.01)
    assert tgt[k + 1] - tgt[k] == pytest.approx(-2 * math.pi, abs=0.01)
    assert "az_unwind" in sps[k + 1].notes
    # ... and neither target nor output ever leaves travel
    out = np.array([s.az_shaft_rad for s in sps])
    assert np.all((out >= lim.az_min_rad) & (out <= lim.az_max_rad))
    assert np.all((tgt >= lim.az_min_rad) & (tgt <= lim.az_max_rad))


def test_unwrap_within_known_values():
    tau = 2 * math.pi
    assert unwrap_within(-3.1, 3.1, tau, -4.7, 4.7) == (pytest.approx(-3.1 + tau), False, False)
    a, unwound, _ = unwrap_within(-1.5, 4.6, tau, -4.7, 4.7)  # nearest 4.78 is outside
    assert a == pytest.approx(-1.5) and unwound
    a, _, clamped = unwrap_within(3.0, 0.0, tau, -1.0, 1.0)  # travel < one turn
    assert a == 1.0 and clamped


# -- mount model -------------------------------------------------------------------


def test_mount_known_values():
    # tilt about east (north edge up): a target on the north horizon is below the base horizon
    m = MountModel(MountParams(tilt_east_rad=0.05))
    el, az = m.direction_to_shafts((0.0, 1.0, 0.0))
    assert (el, az) == (pytest.approx(-0.05), pytest.approx(0.0))
    # tilt about north (east edge down): a target on the east horizon is above it
    m = MountModel(MountParams(tilt_north_rad=0.05))
    el, az = m.direction_to_shafts((1.0, 0.0, 0.0))
    assert (el, az) == (pytest.approx(0.05), pytest.approx(math.pi / 2))
    # offsets, signs and scale
    d = (math.cos(0.3), 0.0, math.sin(0.3))  # az 90 deg, el 0.3 rad
    m = MountModel(MountParams(az_offset_rad=0.5, el_offset_rad=0.1))
    assert m.direction_to_shafts(d) == (pytest.approx(0.2), pytest.approx(math.pi / 2 - 0.5))
    m = MountModel(MountParams(az_offset_rad=0.5, el_offset_rad=0.1, az_sign=-1, el_sign=-1,
                               el_scale=2.0))
    assert m.direction_to_shafts(d) == (pytest.approx(-0.4), pytest.approx(-(math.pi / 2 - 0.5)))


mount_params = st.builds(
    MountParams,
    az_offset_rad=st.floats(-math.pi, math.pi),
    el_offset_rad=st.floats(-0.3, 0.3),
    tilt_east_rad=st.floats(-0.2, 0.2),
    tilt_north_rad=st.floats(-0.2, 0.2),
    az_sign=st.sampled_from([-1, 1]),
    el_sign=st.sampled_from([-1, 1]),
    az_scale=st.floats(0.5, 2.0),
    el_scale=st.floats(0.5, 2.0),
)


@given(mp=mount_params, az=st.floats(-math.pi, math.pi), el=st.floats(-1.4, 1.4))
@settings(max_examples=200, deadline=None)
def test_mount_round_trip_direction_shafts_direction(mp, az, el):
    m = MountModel(mp)
    d = (math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el))
    e_s, a_s = m.direction_to_shafts(d)
    np.testing.assert_allclose(m.shafts_to_direction(e_s, a_s), d, atol=1e-12)


@given(mp=mount_params, u=st.floats(-0.999, 0.999), v=st.floats(-0.99, 0.99))
@settings(max_examples=200, deadline=None)
def test_mount_round_trip_shafts_direction_shafts(mp, u, v):
    m = MountModel(mp)
    # shaft angles whose base elevation lies within (-pi/2, pi/2), azimuth within one turn
    el_b = v * math.pi / 2
    el_s = mp.el_sign * mp.el_scale * (el_b - mp.el_offset_rad)
    az_s = u * math.pi * mp.az_scale
    d = m.shafts_to_direction(el_s, az_s)
    e3, a3 = m.direction_to_shafts(d)
    assert e3 == pytest.approx(el_s, abs=1e-9)
    period = m.az_period_rad
    assert math.remainder(a3 - az_s, period) == pytest.approx(0.0, abs=1e-9)


def test_wrap_pi():
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_travel_limits_validate():
    with pytest.raises(ValueError, match="el_min_rad"):
        TravelLimits(el_min_rad=1.0, el_max_rad=0.5)
    with pytest.raises(ValueError, match=r"az_max_rad=20.*-12\.56"):
        TravelLimits(az_max_rad=20.0)


# -- CDF (paper Table 2) ---------------------------------------------------------------


def rise_0_90_s(xs, dt_s, x0, x1):
    """0->90 % rise from a sampled step response, linearly interpolated."""
    thr = x0 + 0.9 * (x1 - x0)
    sgn = 1.0 if x1 > x0 else -1.0
    prev = x0
    for k, x in enumerate(xs):
        if sgn * (x - thr) >= 0.0:
            return (k + (thr - prev) / (x - prev)) * dt_s
        prev = x
    return math.inf


@pytest.mark.parametrize("wn, paper_s", [(3.0, 1.3), (6.0, 0.650), (10.0, 0.390), (20.0, 0.195)])
def test_cdf_step_rise_matches_the_paper_table_2(wn, paper_s):
    f = CriticallyDampedFilter(wn)
    xs = [f.step(1.0, TICK_S) for _ in range(int(3.0 / TICK_S))]
    assert rise_0_90_s(xs, TICK_S, 0.0, 1.0) == pytest.approx(paper_s, rel=0.05)
    assert max(xs) <= 1.0 + 1e-12  # critically damped: no overshoot


@pytest.mark.parametrize("wn, paper_s", [(3.0, 1.3), (6.0, 0.650), (20.0, 0.195)])
def test_the_pointing_law_step_response_is_the_cdf(wn, paper_s):
    # GIVEN a settled law, WHEN the target jumps 0.5 rad in azimuth at 200 Hz
    law = PointingLaw(PointingParams(latency_s=0.0, wn_rad_s=wn, staleness_s=10.0))
    law.on_track(sample((0.0, 1000.0, 0.0)), 0.0)
    new = (1000.0 * math.sin(0.5), 1000.0 * math.cos(0.5), 0.0)
    law.on_track(sample(new, t=0.0, seq=1), 0.0)
    xs = [law.tick(k * TICK_S).az_shaft_rad for k in range(1, int(3.0 / TICK_S))]
    # THEN the setpoint rises as the paper's Table 2 says
    assert rise_0_90_s(xs, TICK_S, 0.0, 0.5) == pytest.approx(paper_s, rel=0.05)


# -- lead and status ---------------------------------------------------------------------


def test_lead_point_fixed_and_measured_age():
    pos, vel = (1000.0, 0.0, 100.0), (0.0, 20.0, 0.0)
    law = PointingLaw(PointingParams(latency_s=0.5, lead_mode="fixed"))
    sp = law.on_track(sample(pos, vel, t=0.0), 0.1)
    assert sp.lead_enu_m == pytest.approx((1000.0, 10.0, 100.0))
    assert sp.lead_time_s == 0.5
    law = PointingLaw(PointingParams(latency_s=0.5, lead_mode="measured_age"))
    sp = law.on_track(sample(pos, vel, t=0.0), 0.1)
    assert sp.lead_enu_m == pytest.approx((1000.0, 12.0, 100.0))
    assert sp.lead_time_s == pytest.approx(0.6)
    assert sp.track_seq == 0 and sp.track_t_s == 0.0


def test_pivot_offset_is_applied():
    law = PointingLaw(PointingParams(latency_s=0.0, pivot_u_m=10.0))
    sp = law.on_track(sample((0.0, 100.0, 10.0)), 0.0)
    assert sp.target_el_shaft_rad == pytest.approx(0.0, abs=1e-12)
    assert sp.slant_range_m == pytest.approx(100.0)


def test_coasting_keeps_following_lost_holds_and_says_so():
    law = PointingLaw(PointingParams(latency_s=0.4))
    traj = lambda t: ((500.0 + 20.0 * t, 500.0, 100.0), (20.0, 0.0, 0.0))  # noqa: E731
    run_law(law, traj, 0.0, 1.0)
    # WHEN the track coasts, the law keeps pointing (mode coasting)
    pos, vel = traj(1.01)
    sp_c = law.on_track(sample(pos, vel, 1.01, 999, "coasting"), 1.01)
    assert sp_c.mode == "coasting" and not sp_c.holding
    sp_c2 = law.tick(1.2)
    assert sp_c2.az_shaft_rad != sp_c.az_shaft_rad
    # WHEN the track is lost, it holds the last setpoint, rates zero, and says so
    sp_l = law.on_track(sample(traj(1.21)[0], (20.0, 0.0, 0.0), 1.21, 1000, "lost"), 1.21)
    assert sp_l.mode == "hold-lost" and sp_l.holding and "lost" in sp_l.reason
    assert (sp_l.el_shaft_rad, sp_l.az_shaft_rad) == (sp_c2.el_shaft_rad, sp_c2.az_shaft_rad)
    assert (sp_l.el_rate_rad_s, sp_l.az_rate_rad_s) == (0.0, 0.0)
    assert law.tick(1.5).az_shaft_rad == sp_c2.az_shaft_rad


@pytest.mark.parametrize("reseed", [True, False])
def test_stale_track_holds_then_reacquires(reseed):
    # GIVEN a law following a track (re-seeding on reacquisition, the default, or not)
    law = PointingLaw(PointingParams(latency_s=0.0, staleness_s=0.3, reacquire_reseed=reseed))
    traj = lambda t: ((500.0 * math.sin(0.1 * t), 500.0 * math.cos(0.1 * t), 80.0),  # noqa: E731
                      (50.0 * math.cos(0.1 * t), -50.0 * math.sin(0.1 * t), 0.0))
    sps = run_law(law, traj, 0.0, 2.0)
    last = sps[-1]
    # WHEN no track sample comes for longer than the staleness limit
    assert law.tick(2.25).mode == "tracking"
    sp = law.tick(2.35)
    # THEN it holds the last setpoint and says why
    assert sp.mode == "hold-stale" and "stale" in sp.reason and "0.35 s" in sp.reason
    assert law.tick(3.0).az_shaft_rad == sp.az_shaft_rad
    assert sp.track_seq == last.track_seq  # nothing new was derived
    pos, vel = traj(3.0)
    sp2 = law.on_track(sample(pos, vel, 3.0, 7), 3.0)
    sp3 = law.tick(3.005)
    assert sp2.mode == "tracking"
    if reseed:
        # WHEN samples return (a partition ended), THEN the filter is re-seeded: from
        # where it held (no jump), with the target's rate and the reacquisition bandwidth
        assert "reacquired" in sp2.notes and law.reacquisitions == 1
        assert abs(sp2.az_shaft_rad - sp.az_shaft_rad) < 0.001
        assert sp2.az_rate_rad_s == pytest.approx(0.1, rel=1e-2)   # the target's azimuth rate
        assert "reacquired" not in sp3.notes
        # and it is on the target (within 2 % of the 4.1 deg it was off) 0.5 s later, without
        # overshoot, where the tracking bandwidth (wn 3) would still be 56 % off
        e0 = sp2.target_az_shaft_rad - sp2.az_shaft_rad
        out = run_law(law, traj, 3.01, 3.5)
        e = [o.target_az_shaft_rad - o.az_shaft_rad for o in out]
        assert abs(e[-1]) < 0.02 * abs(e0) and min(x * e0 for x in e) > -1e-6
    else:
        # WHEN samples return, it follows again from where it held, without a jump
        assert "reacquired" not in sp2.notes and law.reacquisitions == 0
        assert abs(sp3.az_shaft_rad - sp.az_shaft_rad) < 0.001


def test_initialising_track_holds_by_default():
    law = PointingLaw()
    assert law.on_track(sample((100.0, 100.0, 50.0), status="initialising"), 0.0) is None
    assert law.mode == "hold-initialising"
    law = PointingLaw(PointingParams(follow_initialising=True))
    assert law.on_track(sample((100.0, 100.0, 50.0), status="initialising"), 0.0).mode == "initialising"


def test_starts_from_the_measured_gimbal_position():
    # GIVEN the gimbal measured at el 0.2, az 4.0 (unwrapped, past +180 deg)
    law = PointingLaw(PointingParams(latency_s=0.0))
    law.set_measured_position(0.2, 4.0)
    # WHEN the first target is at azimuth -2.0 rad (= 4.28 rad, one turn on)
    d = (1000.0 * math.sin(-2.0), 1000.0 * math.cos(-2.0), 0.0)
    sp = law.on_track(sample(d), 0.0)
    # THEN the filter starts at the measured position, and the target is the
    # equivalent azimuth nearest it within travel
    assert (sp.el_shaft_rad, sp.az_shaft_rad) == (0.2, 4.0)
    assert sp.target_az_shaft_rad == pytest.approx(-2.0 + 2 * math.pi)


def test_reset_output_moves_the_last_setpoint_so_a_hold_holds_there():
    # GIVEN a law following a track
    law = PointingLaw(PointingParams(latency_s=0.0, staleness_s=0.3))
    traj = lambda t: ((500.0, 500.0, 80.0), (0.0, 0.0, 0.0))  # noqa: E731
    before = run_law(law, traj, 0.0, 1.0)[-1]
    # WHEN its output is restarted elsewhere (hand-back from manual pointing or a scan)
    law.reset_output(0.3, 2.0, 1.0)
    last = law.last_setpoint
    assert (last.el_shaft_rad, last.az_shaft_rad) == (0.3, 2.0)
    assert (last.el_rate_rad_s, last.az_rate_rad_s) == (0.0, 0.0)
    assert last.t_s == 1.0 and last.mode == before.mode and last.track_seq == before.track_seq
    # and the track goes stale before the law steps again
    sp = law.tick(1.5)
    # THEN it holds at the restarted output, not where the law was before the restart
    assert sp.mode == "hold-stale"
    assert (sp.el_shaft_rad, sp.az_shaft_rad) == (0.3, 2.0)
    assert (before.el_shaft_rad, before.az_shaft_rad) != pytest.approx((0.3, 2.0), abs=0.1)
    # and when samples return it moves on from there (a filter from rest, 0.1 s on), no jump
    sp2 = law.on_track(sample((500.0, 500.0, 80.0), t=1.6, seq=99), 1.6)
    assert sp2.mode == "tracking"
    assert abs(sp2.az_shaft_rad - 2.0) < 0.1 and abs(sp2.el_shaft_rad - 0.3) < 0.1
    # a law that never produced a setpoint has none to move
    fresh = PointingLaw()
    fresh.reset_output(0.1, 0.2, 0.0)
    assert fresh.last_setpoint is None


def test_a_pass_over_the_zenith_rate_limits_the_azimuth():
    # GIVEN a target flying north straight over the site at 100 m, 20 m/s
    p = PointingParams(latency_s=0.0, zenith_az_rate_rad_s=1.0)
    law = PointingLaw(p)
    traj = lambda t: ((0.5, -300.0 + 20.0 * t, 100.0), (0.0, 20.0, 0.0))  # noqa: E731
    sps = run_law(law, traj, 0.0, 30.0)
    tgt = np.array([s.target_az_shaft_rad for s in sps])
    el = np.array([s.target_el_shaft_rad for s in sps])
    zen = np.array(["zenith" in s.notes for s in sps])
    # THEN near the zenith the azimuth target moves at <= 1 rad/s, ...
    assert zen.any() and el.max() > p.el_zenith_rad
    assert np.max(np.abs(np.diff(tgt))) <= 1.0 * TICK_S + 1e-9
    # ... elevation keeps following, and the azimuth ends up pointing north (az 0 or 2 pi)
    assert math.remainder(tgt[-1], 2 * math.pi) == pytest.approx(0.0, abs=0.01)
    assert el[-1] == pytest.approx(math.atan2(100.0, 300.0), abs=0.01)


def test_elevation_below_travel_is_clamped():
    law = PointingLaw(PointingParams(latency_s=0.0))
    sp = law.on_track(sample((0.0, 1000.0, -600.0)), 0.0)
    assert "el_clamped" in sp.notes
    assert sp.target_el_shaft_rad == TravelLimits().el_min_rad


def test_rate_feedforward_removes_the_ramp_lag():
    # a target crossing at constant angular rate: with feed-forward the CDF has no lag
    r, w = 1000.0, 0.1

    def traj(t):
        az = w * t
        return ((r * math.sin(az), r * math.cos(az), 0.0),
                (r * w * math.cos(az), -r * w * math.sin(az), 0.0))

    lags = {}
    for ff in (False, True):
        law = PointingLaw(PointingParams(latency_s=0.0, wn_rad_s=6.0, rate_feedforward=ff))
        sps = run_law(law, traj, 0.0, 5.0)
        lags[ff] = sps[-1].target_az_shaft_rad - sps[-1].az_shaft_rad
    assert lags[False] == pytest.approx(w * 2 / 6.0, rel=0.05)  # 2 / wn s of lag
    assert abs(lags[True]) < 0.05 * lags[False]


def test_pointing_params_validate():
    with pytest.raises(ValueError, match=r"latency_s=1\.5.*0\.0\.\.1\.0 s"):
        PointingParams(latency_s=1.5)
    with pytest.raises(ValueError, match="wn_rad_s"):
        PointingParams(wn_rad_s=31.0)
    with pytest.raises(ValueError, match="lead_mode"):
        PointingParams(lead_mode="magic")
    p = replace_param(PointingParams(), "latency_s", 1.0)  # the original capped it at 0.3
    assert p.latency_s == 1.0
    law = PointingLaw()
    law.set_params(replace_param(law.params, "wn_rad_s", 10.0))
    assert law._cdf_az.wn_rad_s == 10.0


def test_estimator_to_pointing_composition():
    # the cores compose in one process: TrackFilter -> TrackSample -> PointingLaw
    f = TrackFilter()
    law = PointingLaw(PointingParams(latency_s=0.0))
    for i in range(10):
        t = 0.1 * i
        f.update_fix(FixInput(t, (100.0, 200.0, 50.0), (0.0, 0.0, 0.0), fix_id=i,
                              gps_time_known=True), t)
    s = f.predict_to(1.0)
    sp = law.on_track(TrackSample.from_track_state(s, seq=42), 1.0)
    assert sp.mode == "tracking" and sp.track_seq == 42
    assert sp.target_az_shaft_rad == pytest.approx(math.atan2(100.0, 200.0), abs=1e-6)


# -- safety gate --------------------------------------------------------------------------


def sp_(el, az):
    return SimpleNamespace(el_shaft_rad=el, az_shaft_rad=az)


def armed_following_gate(params=None, el=0.0, az=0.0):
    """A gate armed at t=0 with feedback at (el, az), following a steady setpoint there."""
    g = SafetyGate(params or SafetyParams(soft_start_s=0.5))
    g.on_feedback(0.0, el, az)
    g.arm(0.0)
    for k in range(200):
        t = k * TICK_S
        g.on_feedback(t, el, az)
        g.on_setpoint(t, sp_(el, az))
        g.tick(t)
    assert g.state == "following"
    return g, t  # the time of the last tick


def test_gate_refuses_non_finite_and_out_of_travel_setpoints():
    g, t = armed_following_gate()
    ok, why = g.on_setpoint(t, sp_(float("nan"), 0.0))
    assert not ok and why.startswith("refused: non-finite")
    ok, why = g.on_setpoint(t, sp_(0.1, 13.1))
    assert not ok and why == "refused: az 13.1 rad outside travel -12.57..12.57"
    assert "refused: az 13.1 rad outside travel -12.57..12.57" in g.reason
    ok, why = g.on_setpoint(t, sp_(2.0, 0.0))
    assert not ok and "el 2" in why
    assert g.refusals == 3
    assert [e.kind for e in g.drain_events()].count("refused") == 3
    # the refused values never reach a command
    cmd = g.tick(t)
    assert (cmd.el_rad, cmd.az_rad) == (0.0, 0.0)


def test_gate_limits_slew_rate_per_axis():
    g, t = armed_following_gate(SafetyParams(slew_el_rad_s=1.0, slew_az_rad_s=2.0,
                                             soft_start_s=0.5))
    cmds = []
    for _ in range(100):
        t += TICK_S
        g.on_setpoint(t, sp_(0.5, -3.0))
        cmds.append(g.tick(t))
    el = np.array([0.0] + [c.el_rad for c in cmds])
    az = np.array([0.0] + [c.az_rad for c in cmds])
    assert np.max(np.abs(np.diff(el))) == pytest.approx(1.0 * TICK_S)
    assert np.max(np.abs(np.diff(az))) == pytest.approx(2.0 * TICK_S)
    assert cmds[0].limited and cmds[0].source.el_shaft_rad == 0.5
    assert el[-1] == pytest.approx(0.5)  # reached in 0.5 s at 1 rad/s
    assert az[-1] == pytest.approx(-1.0)  # still on its way at 2 rad/s


def test_gate_dead_man_holds_the_last_commanded_position():
    # GIVEN a gate following a moving setpoint
    g, t = armed_following_gate()
    for k in range(1, 21):
        t += TICK_S
        g.on_setpoint(t, sp_(0.0, 0.002 * k))  # 0.4 rad/s
        last = g.tick(t)
    t_last = t
    # WHEN setpoints stop for longer than 250 ms
    assert g.tick(t_last + 0.2).state == "following"
    cmd = g.tick(t_last + 0.31)
    # THEN it holds the last commanded position and says why
    assert g.state == "holding"
    assert g.reason == "dead-man: no setpoint for 0.31 s"
    assert cmd.hold and cmd.source is None
    assert (cmd.el_rad, cmd.az_rad) == (last.el_rad, last.az_rad)
    held = (cmd.el_rad, cmd.az_rad)
    assert (g.tick(t_last + 1.0).el_rad, g.tick(t_last + 1.0).az_rad) == held
    assert any(e.state == "holding" for e in g.drain_events())
    # AND NaN setpoints do not revive it
    g.on_setpoint(t_last + 1.1, sp_(float("nan"), 0.0))
    assert g.tick(t_last + 1.1).hold
    # WHEN setpoints resume, it soft-starts from the measured position
    g.on_feedback(t_last + 1.2, 0.0, held[1] - 0.01)
    g.on_setpoint(t_last + 1.2, sp_(0.0, 0.5))
    c = g.tick(t_last + 1.2)
    assert g.state == "soft_start" and c.az_rad == pytest.approx(held[1] - 0.01)


def test_disarmed_gate_emits_nothing():
    g = SafetyGate()
    assert g.state == "disarmed" and g.reason == "disarmed"
    for k in range(50):
        t = k * TICK_S
        g.on_feedback(t, 0.0, 0.0)
        g.on_setpoint(t, sp_(0.1, 0.2))
        assert g.tick(t) is None
    g, t = armed_following_gate()
    g.disarm(t)
    g.on_setpoint(t, sp_(0.1, 0.2))
    assert g.tick(t + TICK_S) is None and g.state == "disarmed"


def test_gate_waits_for_feedback_then_soft_starts_from_the_measured_position():
    # GIVEN a gate armed with no feedback yet
    g = SafetyGate(SafetyParams(start_armed=True, slew_az_rad_s=3.0, soft_start_s=1.0))
    g.on_setpoint(0.0, sp_(0.5, 1.0))
    assert g.tick(0.0) is None and g.state == "waiting" and "feedback" in g.reason
    # WHEN feedback reports the gimbal at (0.2, -1.0)
    g.on_feedback(0.01, 0.2, -1.0)
    cmds = []
    t = 0.01
    while t < 2.0:
        g.on_setpoint(t, sp_(0.5, 1.0))
        cmds.append(g.tick(t))
        t += TICK_S
    # THEN the first command is the measured position, the ramp starts gently ...
    assert (cmds[0].el_rad, cmds[0].az_rad) == (0.2, -1.0) and cmds[0].state == "soft_start"
    steps = np.abs(np.diff([c.az_rad for c in cmds]))
    assert steps[0] == pytest.approx(0.1 * 3.0 * TICK_S)
    assert steps[100] > steps[10]
    # ... and after the soft start it follows at the full slew limit, reaching the setpoint
    assert cmds[-1].state == "following"
    assert cmds[-1].az_rad == pytest.approx(1.0) and cmds[-1].el_rad == pytest.approx(0.5)


def test_safety_params_validate():
    with pytest.raises(ValueError, match=r"dead_man_s=0.*0\.02\.\.5\.0 s"):
        SafetyParams(dead_man_s=0.0)
