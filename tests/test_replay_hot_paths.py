"""The replay hot paths against the formulations they replace, on random inputs.

* PointingLaw._step is written flat (mount chain, unwrap_within, travel
  clamps and the CDF's sub-step inlined, constants cached): compared step
  by step, every Setpoint field, with the composed formulation
  (`ReferenceLaw` below: the law as it was, built from MountModel,
  unwrap_within, TravelLimits and CriticallyDampedFilter) over random
  params, mounts, travel limits, trajectories, statuses and timing. Same
  arithmetic in the same order, so equal to the bit.
* The Setpoint / TrackSample builders against the dataclass constructors.
* Site.geodetic_to_enu_tuple / ned_to_enu_vector_at_tuple (pure math)
  against the numpy array path, and FixConverter against the conversion
  through the array path (to 1e-9 relative or a few nanometres).
* TrackFilter.state_at's inlined status against status_at.
"""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

from common import messages as M
from common import topics as T
from common.freshness import FreshnessMonitor
from common.estimation import FixInput, TrackFilter
from common.estimation.fixes import SATURATED_V_ACC_M, FixConverter
from common.geodesy import Site
from common.pointing import (
    MountModel,
    MountParams,
    PointingLaw,
    PointingParams,
    Setpoint,
    TrackSample,
    TravelLimits,
    unwrap_within,
)
from common.pointing.law import new_setpoint, new_track_sample

# -- the pointing law ---------------------------------------------------------------


class ReferenceLaw(PointingLaw):
    """The law's step as composed from the mount model, unwrap_within, the
    travel limits and the filter objects (the formulation before the flat one)."""

    def _hold(self, t, mode, reason):
        self.mode = mode
        self.reason = reason
        last = self._last
        if last is None:
            return None
        if not last.holding:
            self._cdf_el.reset(last.el_shaft_rad, 0.0)
            self._cdf_az.reset(last.az_shaft_rad, 0.0)
            if not self._external:
                self._reseed_due = 1
            self._end_reacquisition()
        self._t_step = t
        sp = Setpoint(t, last.el_shaft_rad, last.az_shaft_rad, 0.0, 0.0, last.lead_enu_m,
                      last.slant_range_m, mode, reason, (), last.track_seq, last.track_t_s,
                      last.target_el_shaft_rad, last.target_az_shaft_rad, last.lead_time_s)
        self._last = sp
        return sp

    def _step(self, t, verdict=None):   # judges the sample's age itself, as before the monitor
        p = self.params
        s = self._sample
        if s is None:
            return self._hold(t, "hold-no-track", "no track sample yet")
        age = t - s.t_s
        st = s.status
        if age > p.staleness_s:
            return self._hold(t, "hold-stale", f"track stale: no sample for {age:.2f} s "
                                              f"(limit {p.staleness_s:.2f} s)")
        reason = ""
        if st == "lost":
            fa = s.fix_age_s + age
            if not fa <= p.follow_lost_s:
                return self._hold(t, "hold-lost", "track lost")
            st = "predicting"
            reason = (f"track lost: following the prediction, last fix {fa:.1f} s ago "
                      f"(up to {p.follow_lost_s:.1f} s)")
        elif st == "initialising":
            if not p.follow_initialising:
                return self._hold(t, "hold-initialising", "track initialising")
        elif st != "tracking" and st != "coasting":
            return self._hold(t, "hold-status", f"unknown track status {st!r}")
        tau = p.latency_s if p.lead_mode == "fixed" else p.latency_s + age
        pos = s.pos_enu_m
        vel = s.vel_enu_mps
        lead = (pos[0] + vel[0] * tau, pos[1] + vel[1] * tau, pos[2] + vel[2] * tau)
        d = (lead[0] - p.pivot_e_m, lead[1] - p.pivot_n_m, lead[2] - p.pivot_u_m)
        rng = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if not rng >= p.min_range_m:
            return self._hold(t, "hold-too-close",
                              f"lead point {rng:.2f} m from the pivot (min {p.min_range_m} m)")
        mount = self.mount
        lim = self.limits
        el_b, az_b, el_b_rate, az_b_rate = mount.base_el_az_and_rates(d, vel)
        el_t, az_p = mount.base_to_shafts(el_b, az_b)
        el_rate_t, az_rate_t = mount.base_rates_to_shaft_rates(el_b_rate, az_b_rate)
        notes = []
        prev = self._tgt_az
        if prev is None:
            prev = self._meas[1] if self._meas is not None else 0.0
        az_t, unwound, clamped = unwrap_within(az_p, prev, mount.az_period_rad,
                                              lim.az_min_rad, lim.az_max_rad)
        if unwound:
            notes.append("az_unwind")
        if clamped:
            notes.append("az_clamped")
            az_rate_t = 0.0
        if el_b > p.el_zenith_rad and self._tgt_az is not None:
            self._zenith = True
        if self._zenith:
            notes.append("zenith")
            dt_t = t - self._t_tgt
            max_step = p.zenith_az_rate_rad_s * (dt_t if dt_t > 0.0 else 0.0)
            step = az_t - self._tgt_az
            if step > max_step:
                az_t = self._tgt_az + max_step
            elif step < -max_step:
                az_t = self._tgt_az - max_step
            elif el_b <= p.el_zenith_rad:
                self._zenith = False
            zr = p.zenith_az_rate_rad_s
            az_rate_t = min(max(az_rate_t, -zr), zr)
        el_c = lim.clamp_el(el_t)
        if el_c != el_t:
            notes.append("el_clamped")
            el_rate_t = 0.0
        self._tgt_az = az_t
        self._t_tgt = t
        cel, caz = self._cdf_el, self._cdf_az
        if not self._cdf_ready:
            if self._meas is not None:
                cel.reset(self._meas[0], 0.0)
                caz.reset(self._meas[1], 0.0)
            else:
                cel.reset(el_c, 0.0)
                caz.reset(az_t, 0.0)
            self._cdf_ready = True
            self._t_step = t
        elif st == "predicting":
            self._reseed_due = 1
        elif st == "coasting":
            if not self._reseed_due and s.fix_age_s + age > p.reacquire_coast_s and not self._external:
                self._reseed_due = 2
        if st != "predicting" and (self._reseed_due == 1 or (self._reseed_due == 2 and st == "tracking")):
            off_rad = math.hypot(el_c - cel.x, (az_t - caz.x) * math.cos(el_c))
            if p.reacquire_reseed and (self._reseed_due == 1 or off_rad > p.reacquire_coast_min_error_rad):
                self._reseed(t, el_c, az_t, el_rate_t if p.rate_feedforward else 0.0,
                             az_rate_t if p.rate_feedforward else 0.0)
                notes.append("reacquired")
            self._reseed_due = 0
        elif self._t_reacq_end <= t:
            self._end_reacquisition()
        dt = t - self._t_step
        if dt > 0.0:
            if p.rate_feedforward:
                cel.step(el_c, dt, el_rate_t)
                caz.step(az_t, dt, az_rate_t)
            else:
                cel.step(el_c, dt)
                caz.step(az_t, dt)
            self._t_step = t
        el_o, az_o = cel.x, caz.x
        el_v, az_v = cel.v, caz.v
        if p.gimbal_lag_s > 0.0:
            el_o += el_v * p.gimbal_lag_s
            az_o += az_v * p.gimbal_lag_s
        el_o = lim.clamp_el(el_o)
        az_o = lim.clamp_az(az_o)
        self.mode = st
        self.reason = reason
        self._external = False
        sp = Setpoint(t, el_o, az_o, el_v, az_v, lead, rng, st, reason, tuple(notes), s.seq, s.t_s,
                      el_c, az_t, tau, s.pos_sigma_m / rng)
        self._last = sp
        return sp


def _bits(x):
    """A value as compared to the bit: floats by repr (NaN == NaN, -0.0 != 0.0)."""
    if isinstance(x, float):
        return ("f", repr(x))
    if isinstance(x, tuple):
        return tuple(_bits(v) for v in x)
    return (type(x).__name__, x)


def _fields(sp):
    return None if sp is None else tuple(_bits(getattr(sp, f.name)) for f in dataclasses.fields(sp))


def _random_setup(rng: random.Random):
    params = PointingParams(
        latency_s=rng.uniform(0.0, 1.0), lead_mode=rng.choice(["fixed", "measured_age"]),
        wn_rad_s=rng.uniform(1.0, 30.0), pivot_e_m=rng.uniform(-5, 5), pivot_n_m=rng.uniform(-5, 5),
        pivot_u_m=rng.uniform(-5, 5), el_zenith_rad=rng.uniform(1.2, math.pi / 2),
        zenith_az_rate_rad_s=rng.choice([0.0, rng.uniform(0.0, 5.0)]),
        staleness_s=rng.uniform(0.05, 1.0), follow_initialising=rng.random() < 0.5,
        rate_feedforward=rng.random() < 0.7, gimbal_lag_s=rng.choice([0.0, rng.uniform(0.0, 0.3)]),
        min_range_m=rng.uniform(0.01, 20.0), reacquire_reseed=rng.random() < 0.7,
        reacquire_coast_s=rng.uniform(0.0, 3.0), reacquire_coast_min_error_rad=rng.choice([0.0, rng.uniform(0.0, 0.1)]),
        reacquire_wn_rad_s=rng.uniform(1.0, 30.0),
        reacquire_rate_el_rad_s=rng.uniform(0.1, 3.0), reacquire_rate_az_rad_s=rng.uniform(0.1, 4.0), follow_lost_s=rng.choice([0.0, rng.uniform(0.0, 12.0)]))
    if rng.random() < 0.7:
        mp = MountParams(az_offset_rad=rng.uniform(-math.pi, math.pi), el_offset_rad=rng.uniform(-0.5, 0.5),
                         tilt_east_rad=rng.uniform(-0.2, 0.2), tilt_north_rad=rng.uniform(-0.2, 0.2),
                         az_sign=rng.choice([-1, 1]), el_sign=rng.choice([-1, 1]),
                         az_scale=rng.uniform(0.5, 2.0), el_scale=rng.uniform(0.5, 2.0))
    else:
        mp = MountParams()
    if rng.random() < 0.3:  # narrow travel: clamps, unwinds, less than one turn
        lo = rng.uniform(-4.0, 0.0)
        limits = TravelLimits(el_min_rad=rng.uniform(-1.0, 0.0), el_max_rad=rng.uniform(0.2, 1.6),
                              az_min_rad=lo, az_max_rad=lo + rng.uniform(0.5, 8.0))
    else:
        limits = TravelLimits()
    return params, mp, limits


def _trajectory(rng: random.Random):
    kind = rng.choice(["circle", "overhead", "line", "close", "random"])
    r, w, h = rng.uniform(5.0, 2000.0), rng.uniform(-0.5, 0.5), rng.uniform(-100.0, 500.0)

    def at(t):
        if kind == "circle":
            return ((r * math.sin(w * t), r * math.cos(w * t), h),
                    (r * w * math.cos(w * t), -r * w * math.sin(w * t), 0.0))
        if kind == "overhead":
            return (0.3, -300.0 + 20.0 * t, 100.0), (0.0, 20.0, 0.0)
        if kind == "line":
            return (-500.0 + 30.0 * t, 200.0, 50.0), (30.0, 0.0, 1.0)
        if kind == "close":
            return (tuple(rng.uniform(-3.0, 3.0) for _ in range(3)),
                    tuple(rng.gauss(0.0, 5.0) for _ in range(3)))
        return (tuple(rng.uniform(-3000.0, 3000.0) for _ in range(3)),
                tuple(rng.gauss(0.0, 30.0) for _ in range(3)))
    return at


@pytest.mark.parametrize("seed", range(40))
def test_flat_law_step_equals_the_composed_formulation_to_the_bit(seed):
    """GIVEN random params, mounts, limits, trajectories and timing
    WHEN the flat law is stepped on its own (judging staleness by the monitor's
    rule itself) and, beside it, fed the verdict of a FreshnessMonitor as the
    pointing service feeds it
    THEN both equal the composed formulation, every field to the bit."""
    rng = random.Random(seed)
    params, mp, limits = _random_setup(rng)
    fast = PointingLaw(params, MountModel(mp), limits)
    fed = PointingLaw(params, MountModel(mp), limits)
    ref = ReferenceLaw(params, MountModel(mp), limits)
    monitor = FreshnessMonitor([T.TRACK_STATE], sample_age_limits={T.TRACK_STATE.name: params.staleness_s})
    if rng.random() < 0.5:
        m = (rng.uniform(-0.3, 1.5), rng.uniform(-10.0, 10.0))
        fast.set_measured_position(*m)
        fed.set_measured_position(*m)
        ref.set_measured_position(*m)
    traj = _trajectory(rng)
    t, seq, status = 0.0, 0, "tracking"
    for _ in range(1500):
        # mostly 200 Hz; repeats, small steps back, and gaps (filter sub-steps, staleness)
        t += rng.choice([0.005] * 20 + [0.0, -0.001, 0.02, 0.05, 0.3, 1.5])
        u = rng.random()
        if u < 0.005:
            status = rng.choice(["lost", "coasting", "initialising", "weird", "tracking"])
        elif u > 0.995:
            status = "tracking"
        if rng.random() < 0.003:
            el, az = rng.uniform(0.0, 1.0), rng.uniform(-10.0, 10.0)
            for x in (fast, fed, ref):
                x.reset_output(el, az, t)
        if rng.random() < 0.002:
            q = dataclasses.replace(params, wn_rad_s=rng.uniform(1.0, 30.0), latency_s=rng.uniform(0.0, 1.0),
                                    staleness_s=rng.uniform(0.05, 1.0))
            for x in (fast, fed, ref):
                x.set_params(q)
            monitor.set_sample_age_limit(T.TRACK_STATE, q.staleness_s)
        if rng.random() < 0.002:
            mp2, lim2 = _random_setup(rng)[1:]
            for x in (fast, fed, ref):
                x.set_mount(MountModel(mp2))
                x.set_limits(lim2)
        if rng.random() < 0.5:
            pos, vel = traj(t)
            ts = t - rng.choice([0.0, 0.0, 0.01, 0.2, 2.0])
            seq += 1
            fa = rng.choice([math.nan, 0.0, rng.uniform(0.0, 15.0)])
            sig = rng.choice([math.nan, rng.uniform(0.0, 50.0)])
            a = fast.on_track(TrackSample(seq, ts, pos, vel, status, fa, sig), t)
            b = ref.on_track(TrackSample(seq, ts, pos, vel, status, fa, sig), t)
            monitor.seen(T.TRACK_STATE, t, t_sample_s=ts)
            c = fed.on_track(TrackSample(seq, ts, pos, vel, status, fa, sig), t,
                             monitor.sample_verdict(T.TRACK_STATE, t))
        else:
            a, b = fast.tick(t), ref.tick(t)
            c = fed.tick(t, monitor.sample_verdict(T.TRACK_STATE, t))
        assert _fields(a) == _fields(b) == _fields(c)
        assert (fed.mode, fed.reason) == (ref.mode, ref.reason)
        assert type(a) is type(b)
        assert (fast.mode, fast.reason) == (ref.mode, ref.reason)
        assert fast.reacquisitions == ref.reacquisitions


def test_law_params_mount_and_limits_assigned_directly_are_used():
    # the cached constants follow plain attribute assignment too
    law, ref = PointingLaw(), ReferenceLaw()
    for x in (law, ref):
        x.params = PointingParams(latency_s=0.0, pivot_u_m=3.0)
        x.mount = MountModel(MountParams(az_offset_rad=0.3, tilt_east_rad=0.05))
        x.limits = TravelLimits(el_min_rad=0.1)
    s = TrackSample(1, 0.0, (100.0, 200.0, 4.0), (1.0, 2.0, 0.0))
    assert _fields(law.on_track(s, 0.0)) == _fields(ref.on_track(s, 0.0))
    assert _fields(law.tick(0.005)) == _fields(ref.tick(0.005))


def test_the_setpoint_and_track_sample_builders_make_the_frozen_dataclasses():
    vals = (1.5, 0.2, -3.0, 0.01, -0.02, (1.0, 2.0, 3.0), 5.0, "tracking", "", ("zenith",), 7, 1.4,
            0.21, -2.9, 0.1, 0.003)
    sp = new_setpoint(*vals)
    ref = Setpoint(*vals)
    assert type(sp) is Setpoint
    assert sp == ref and hash(sp) == hash(ref) and repr(sp) == repr(ref)
    assert tuple(getattr(sp, f.name) for f in dataclasses.fields(Setpoint)) == vals
    with pytest.raises(dataclasses.FrozenInstanceError):
        sp.az_shaft_rad = 0.0
    assert dataclasses.replace(sp, mode="hold-lost").holding
    ts = new_track_sample(3, 0.5, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), "coasting", 0.7, 2.5)
    assert type(ts) is TrackSample and ts == TrackSample(3, 0.5, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), "coasting",
                                                         0.7, 2.5)
    assert new_setpoint(*vals[:-1]) == Setpoint(*vals[:-1])   # sigma_rad defaults to NaN in both
    with pytest.raises(dataclasses.FrozenInstanceError):
        ts.t_s = 0.0
    f = TrackFilter()
    f.update_fix(FixInput(0.0, (10.0, 20.0, 30.0), (1.0, 0.0, 0.0), fix_id=1, gps_time_known=True), 0.0)
    st = f.state_at(0.25)
    a = TrackSample.from_track_state(st, 9)
    assert type(a) is TrackSample and a == TrackSample(9, st.t_s, st.pos_enu_m, st.vel_enu_mps, st.status,
                                                       0.25, math.sqrt(st.var_axes[0]))


# -- geodesy and the fix conversion ----------------------------------------------------


def _random_site(rng):
    return Site(rng.uniform(-89.0, 89.0), rng.uniform(-180.0, 180.0), rng.uniform(-500.0, 5000.0))


def _near(rng, site):
    s = rng.choice([1e-6, 1e-3, 0.05, 0.3])
    lat = min(90.0, max(-90.0, site.lat_deg + rng.uniform(-1.0, 1.0) * s))
    return lat, site.lon_deg + rng.uniform(-1.0, 1.0) * s, site.alt_hae_m + rng.uniform(-1000.0, 10000.0)


def _ned_numpy(site, lat_deg, lon_deg, vn, ve, vd):
    """The array formulation of Site.ned_to_enu_vector_at."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    e_loc = np.array([-so, co, 0.0])
    n_loc = np.array([-sl * co, -sl * so, cl])
    u_loc = np.array([cl * co, cl * so, sl])
    return site._rot @ (ve * e_loc + vn * n_loc - vd * u_loc)


def test_geodetic_to_enu_scalar_path_equals_the_array_path():
    rng = random.Random(11)
    for i in range(3000):
        if i % 50 == 0:
            site = _random_site(rng)
        lat, lon, h = _near(rng, site)
        got = np.array(site.geodetic_to_enu_tuple(lat, lon, h))
        want = site.geodetic_to_enu(np.array([lat]), np.array([lon]), np.array([h]))[0]
        # ECEF differences cancel ~6.4e6 m: a few ULP of that (~4 nm) is the floor
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-8)
        assert np.array_equal(site.geodetic_to_enu(lat, lon, h), got)  # scalars take the fast path
        assert site.geodetic_to_enu(lat, lon, h).shape == (3,)
        v = (rng.gauss(0.0, 50.0), rng.gauss(0.0, 50.0), rng.gauss(0.0, 10.0))
        got_v = np.array(site.ned_to_enu_vector_at_tuple(lat, lon, *v))
        np.testing.assert_allclose(got_v, _ned_numpy(site, lat, lon, *v), rtol=1e-9, atol=1e-12)
        assert np.array_equal(site.ned_to_enu_vector_at(lat, lon, *v), got_v)
    # arrays keep the vectorised path and its shape
    lat = np.array([46.95, 46.96]), np.array([7.45, 7.44]), np.array([600.0, 700.0])
    assert Site(46.95, 7.45, 560.0).geodetic_to_enu(*lat).shape == (2, 3)


def test_geodetic_to_enu_scalar_path_non_finite_like_numpy():
    site = Site(46.95, 7.45, 560.0)
    with np.errstate(all="ignore"):
        for bad in [(math.inf, 7.4, 100.0), (46.9, -math.inf, 100.0), (math.nan, 7.4, 1.0),
                    (46.9, 7.4, math.inf), (46.9, 7.4, math.nan)]:
            want = site.geodetic_to_enu(*(np.array([x]) for x in bad))[0]
            np.testing.assert_array_equal(np.array(site.geodetic_to_enu_tuple(*bad)), want)


def _reference_convert(site, v1_latency_s, m, predicted_up_m):
    """FixConverter.convert through the array paths (the formulation it replaced)."""
    v_acc = m.v_acc_m
    if not math.isnan(m.alt_hae_m):
        alt = m.alt_hae_m
    elif not math.isnan(m.alt_msl_m):
        alt = site.msl_to_hae(m.alt_msl_m)
    else:
        alt = None

    def arr(lat, lon, h):
        return site.geodetic_to_enu(np.array([lat]), np.array([lon]), np.array([h]))[0]

    if alt is None:
        e, n, _ = arr(m.lat_deg, m.lon_deg, site.alt_hae_m)
        u = predicted_up_m if predicted_up_m is not None else 0.0
        v_acc = SATURATED_V_ACC_M
    else:
        e, n, u = arr(m.lat_deg, m.lon_deg, alt)
    t_s = m.t_sample_ns * 1e-9 if m.time_source == "gps" else m.t_rx_ns * 1e-9 - v1_latency_s
    ve, vn, vu = m.vel_enu_mps
    vel = tuple(float(x) for x in _ned_numpy(site, m.lat_deg, m.lon_deg, vn, ve, -vu))
    return FixInput(t_s, (float(e), float(n), float(u)), vel, m.hdop, m.h_acc_m, v_acc, m.s_acc_mps,
                    (m.seq, m.frame_id, m.t_rx_ns, m.t_sample_ns), m.time_source == "gps")


def test_fix_converter_equals_the_array_formulation():
    rng = random.Random(5)
    site = Site(46.95, 7.45, 560.0, height_datum="msl", geoid_sep_m=49.5)
    conv = FixConverter(site, 0.010)
    nan = math.nan
    for i in range(2000):
        lat, lon, h = _near(rng, site)
        kind = i % 4
        m = M.BeaconFix(seq=i, t_sample_ns=1_700_000_000_000_000_000 + i * 100_000_000,
                        t_rx_ns=1_700_000_000_015_000_000 + i * 100_000_000, frame_id=i & 0xFFFF,
                        time_source="gps" if kind < 2 else "arrival", lat_deg=lat, lon_deg=lon,
                        alt_hae_m=h if kind == 0 else nan,
                        alt_msl_m=h - 49.5 if kind in (1, 2) else nan,
                        vel_enu_mps=(rng.gauss(0, 20), rng.gauss(0, 20), rng.gauss(0, 3)),
                        hdop=rng.uniform(0.5, 5.0), h_acc_m=rng.choice([nan, 1.5]))
        up = rng.choice([None, 42.0])
        got, want = conv.convert(m, up), _reference_convert(site, 0.010, m, up)
        np.testing.assert_allclose(got.pos_enu_m, want.pos_enu_m, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(got.vel_enu_mps, want.vel_enu_mps, rtol=1e-9, atol=1e-12)
        assert all(type(x) is float for x in got.pos_enu_m + got.vel_enu_mps)
        for f in ("t_sample_s", "hdop", "h_acc_m", "v_acc_m", "s_acc_mps", "fix_id", "gps_time_known"):
            assert _bits(getattr(got, f)) == _bits(getattr(want, f)), f


def test_fix_converter_takes_a_site_with_only_the_array_methods():
    # the tracking benchmark's flat earth has geodetic_to_enu / ned_to_enu_vector_at only
    site = Site(46.95, 7.45, 560.0)

    class ArrayOnly:
        alt_hae_m = site.alt_hae_m
        msl_to_hae = site.msl_to_hae

        def geodetic_to_enu(self, lat, lon, h):
            return site.geodetic_to_enu(np.array([lat]), np.array([lon]), np.array([h]))[0]

        def ned_to_enu_vector_at(self, lat, lon, vn, ve, vd):
            return _ned_numpy(site, lat, lon, vn, ve, vd)

    m = M.BeaconFix(seq=1, t_sample_ns=10**18, time_source="gps", lat_deg=46.951, lon_deg=7.452,
                    alt_hae_m=600.0, vel_enu_mps=(3.0, 4.0, 0.5))
    a = FixConverter(ArrayOnly(), 0.01).convert(m, None)
    b = FixConverter(site, 0.01).convert(m, None)
    np.testing.assert_allclose(a.pos_enu_m, b.pos_enu_m, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(a.vel_enu_mps, b.vel_enu_mps, rtol=1e-9, atol=1e-12)
    conv = FixConverter(ArrayOnly(), 0.01)
    conv.site = site  # re-pointing the converter picks the site's fast path
    assert conv.convert(m, None) == b


# -- the estimator's prediction ---------------------------------------------------------


def test_ekf_state_at_status_equals_status_at():
    rng = random.Random(2)
    f = TrackFilter()
    t = 0.0
    for i in range(400):
        t += rng.choice([0.1, 0.1, 0.1, 0.7, 6.0])
        f.update_fix(FixInput(t, (rng.gauss(100, 2), rng.gauss(50, 2), rng.gauss(40, 3)),
                              (rng.gauss(0, 1), rng.gauss(0, 1), 0.0), fix_id=i, gps_time_known=True), t)
        for dt in (-0.05, 0.0, 0.01, 0.4, 0.6, 4.9, 5.1, 30.0):
            assert f.state_at(t + dt).status == f.status_at(t + dt)


def test_the_fix_input_and_gate_command_builders_make_the_frozen_dataclasses():
    from common.estimation.ekf import new_fix_input
    from common.pointing.safety_gate import Command, _CommandBuilder
    vals = (1.25, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), 0.9, 1.5, 2.5, 0.3, (4, 5, 6, 7), True)
    fx = new_fix_input(*vals)
    assert type(fx) is FixInput and fx == FixInput(*vals) and repr(fx) == repr(FixInput(*vals))
    assert tuple(getattr(fx, f.name) for f in dataclasses.fields(FixInput)) == vals
    short = new_fix_input(1.0, (0.0, 0.0, 0.0))
    assert repr(short) == repr(FixInput(1.0, (0.0, 0.0, 0.0)))          # the defaults (NaN) alike
    with pytest.raises(dataclasses.FrozenInstanceError):
        fx.hdop = 1.0
    cvals = (2.0, 0.1, -0.2, "following", False, True, object())
    c = _CommandBuilder(*cvals)
    assert type(c) is Command and c == Command(*cvals) and hash(c) == hash(Command(*cvals))
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.el_rad = 0.0
