"""The pointing law: track sample -> lead point -> shaft angles -> CDF -> setpoint (pure core).

Frames: track positions/velocities in ENU at the site (m, m/s); the gimbal
pivot sits at the site plus `pivot_*_m` (ENU); shaft angles after the
mount model (common.pointing.mount), radians, azimuth unwrapped.

Per call (`on_track` for a new track sample, `tick` at >= 200 Hz), with
station time t_now (float s):

1. Track status and staleness: ``tracking`` / ``coasting`` follow
   (coasting: the estimator keeps predicting, so does the lead);
   ``lost``, ``initialising`` (unless follow_initialising), an unknown
   status, or no sample newer than staleness_s (age = t_now - sample.t_s)
   -> *hold*. The staleness verdict is the freshness monitor's
   (common/freshness.py `sample_age_verdict`): the service passes its
   monitor's `sample_verdict` of track/state as `verdict`; without one the
   law applies the same rule to its sample with staleness_s. Hold: the last setpoint is repeated with zero rates, and mode and
   reason say why. Nothing is derived from a stale or lost track, except:
   a ``lost`` sample whose newest fix is at most follow_lost_s old
   (sample.fix_age_s + age) is followed as the estimator's prediction, mode
   ``predicting`` (a fresh sample of the prediction, not stale data).
   Reacquisition: when a track returns after a hold, a followed prediction
   or a coast longer than reacquire_coast_s, the CDF is re-seeded (its
   velocity at the target's rate, its bandwidth reacquire_wn_rad_s lowered
   per axis to the reacquisition rates until 6 / wn later): critically
   damped onto the target at about the gate's slew limits, note
   "reacquired". setpoint.sigma_rad = pos_sigma_m / slant range.
2. Lead: lead = pos + vel * tau, with tau = latency_s (lead_mode "fixed",
   the original's behaviour) or tau = latency_s + (t_now - sample.t_s)
   (lead_mode "measured_age": the sample is first carried to now with its
   measured age, then latency_s covers only what lies downstream).
3. Direction from the pivot to the lead point, through the mount model to
   (elevation, principal azimuth) shaft angles.
4. Azimuth unwrapping: the equivalent angle (modulo one shaft turn) nearest
   the previous azimuth target that lies within travel; when the nearest
   one is outside, the nearest one inside (an *unwind*, note "az_unwind").
   So the target never jumps at +-180 deg, and jumps by one turn only when
   the travel limit forces it.
5. Zenith: above el_zenith_rad of base elevation the azimuth target moves
   towards the geometric azimuth at no more than zenith_az_rate_rad_s
   (0 holds it), note "zenith", and stays rate-limited after the target
   leaves the cone until it has caught up, so it never jumps; elevation
   keeps following. (An az-over-el mount cannot follow an overhead pass:
   the azimuth flips by pi at the zenith. At 85 deg elevation an azimuth
   error of d costs at most 2 cos(85 deg) sin(d / 2) <= 10 deg of pointing.)
6. Elevation clamped to travel (note "el_clamped").
7. The critically-damped filter (zeta = 1, semi-implicit Euler, wn_rad_s)
   per axis, with feed-forward of the target's angular rate
   (rate_feedforward, on by default: no ramp lag) and optional gimbal-lag
   compensation (output = x + x' * gimbal_lag_s, off by default: it
   amplifies the filter's velocity noise). Output clamped to travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from common.freshness import sample_age_verdict
from common.params import declared, param
from common.filters import WN_DT_MAX_PER_STEP, WN_MAX_RAD_S, WN_MIN_RAD_S, CriticallyDampedFilter
from common.pointing.mount import TWO_PI as _TWO_PI
from common.pointing.mount import MountModel, TravelLimits, camera_to_gimbal_base

NAN = float("nan")
_PI = math.pi

LEAD_MODES = ("fixed", "measured_age")


@declared
@dataclass(frozen=True)
class PointingParams:
    """Configuration of `PointingLaw`: every field live-tunable, declared with its range and unit."""

    # Defaults chosen by the tracking benchmark (docs/tracking-benchmark.md):
    # the sample carried to now with its measured age, the CDF's ramp lag
    # removed by feeding the target's angular rate through it (so the filter
    # can be slow, wn 3, and quiet), and 0.1 s of lead for the gimbal's own
    # closed-loop lag (~0.08-0.12 s on azimuth for both plant fits).
    latency_s: float = param(0.10, 0.0, 1.0, "s",
        "lead time: lead = pos + vel * latency_s", live=True)
    lead_mode: str = param("measured_age", 0, 0, "",
        "fixed: tau = latency_s; measured_age: tau = latency_s + sample age", "choice", LEAD_MODES, live=True)
    wn_rad_s: float = param(3.0, WN_MIN_RAD_S, WN_MAX_RAD_S, "rad/s",
        "CDF natural frequency (0->90 % rise ~3.89/wn s)", live=True)
    pivot_e_m: float = param(0.0, -100.0, 100.0, "m",
        "gimbal pivot east of the site origin", live=True)
    pivot_n_m: float = param(0.0, -100.0, 100.0, "m",
        "gimbal pivot north of the site origin", live=True)
    pivot_u_m: float = param(0.0, -100.0, 100.0, "m",
        "gimbal pivot above the site origin", live=True)
    el_zenith_rad: float = param(math.radians(85.0), 1.0, math.pi / 2, "rad",
        "base elevation above which the azimuth target is rate-limited", live=True)
    zenith_az_rate_rad_s: float = param(1.0, 0.0, 20.0, "rad/s",
        "azimuth target rate limit above el_zenith_rad (0 = hold)", live=True)
    staleness_s: float = param(0.3, 0.02, 10.0, "s",
        "a track sample older than this is stale: hold", live=True)
    follow_initialising: bool = param(False, 0, 1, "",
        "point at an initialising track (else hold)", "bool", live=True)
    rate_feedforward: bool = param(True, 0, 1, "",
        "feed the target's angular rate through the CDF", "bool", live=True)
    gimbal_lag_s: float = param(0.0, 0.0, 0.5, "s",
        "gimbal-lag compensation: output = x + x' * gimbal_lag_s", live=True)
    min_range_m: float = param(1.0, 0.01, 1000.0, "m",
        "a lead point closer to the pivot than this holds", live=True)
    # outages (issue 27; docs/estimation-and-pointing.md section 3)
    reacquire_reseed: bool = param(True, 0, 1, "",
        "a track returning after a hold, a followed prediction or a long coast: re-seed the CDF "
        "(critically damped onto the target within the reacquisition rates)", "bool", live=True)
    reacquire_wn_rad_s: float = param(12.0, WN_MIN_RAD_S, WN_MAX_RAD_S, "rad/s",
        "CDF natural frequency of a reacquisition, lowered per axis to keep within the rates below", live=True)
    reacquire_rate_el_rad_s: float = param(1.8, 0.01, 10.0, "rad/s",
        "peak elevation rate of a reacquisition (keep below the gate's slew limit)", live=True)
    reacquire_rate_az_rad_s: float = param(2.7, 0.01, 15.0, "rad/s",
        "peak azimuth rate of a reacquisition (keep below the gate's slew limit)", live=True)
    reacquire_coast_s: float = param(1.0, 0.0, 60.0, "s",
        "a coast longer than this (fix age) is re-seeded when the track is tracking again", live=True)
    reacquire_coast_min_error_rad: float = param(math.radians(1.0), 0.0, math.pi, "rad",
        "a long coast is re-seeded only if the output is then further than this from the target "
        "(closer, the tracking bandwidth takes it up without the reacquisition's jerk); 0 = always",
        live=True)
    follow_lost_s: float = param(10.0, 0.0, 60.0, "s",
        "follow a lost track's prediction while its last fix is at most this old (mode predicting), "
        "then hold; 0 = hold as soon as lost", live=True)


@dataclass(frozen=True, slots=True)
class TrackSample:
    """What the law needs of one track sample (ENU at the site).

    seq: the estimator's sequence number (provenance); t_s: the time the
    state is valid, station clock; status: the estimator's track status;
    fix_age_s: t_s minus the sample time of the newest fused fix (NaN:
    unknown); pos_sigma_m: the larger horizontal (east, north) 1-sigma of
    the position (NaN: unknown)."""

    seq: int
    t_s: float
    pos_enu_m: tuple
    vel_enu_mps: tuple
    status: str = "tracking"
    fix_age_s: float = NAN
    pos_sigma_m: float = NAN

    @classmethod
    def from_track_state(cls, state, seq: int) -> "TrackSample":
        """From a common.estimation.TrackState."""
        p = state.var_axes
        m = p[0] if p[0] > p[3] else p[3]
        sig = math.sqrt(m) if m >= 0.0 else NAN
        if cls is TrackSample:  # the hot path (100 Hz): the fast builder below
            return _TrackSampleBuilder(seq, state.t_s, tuple(state.pos_enu_m),
                                       tuple(state.vel_enu_mps), state.status,
                                       state.t_s - state.t_last_fix_s, sig)
        return cls(seq, state.t_s, tuple(state.pos_enu_m), tuple(state.vel_enu_mps), state.status,
                   state.t_s - state.t_last_fix_s, sig)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A gimbal setpoint: shaft angles (rad, azimuth unwrapped) and rates (rad/s).

    lead_enu_m: the point aimed at (ENU, m); slant_range_m: pivot to lead
    point; mode: "tracking" | "coasting" | "initialising" | "predicting" (a
    lost track's prediction followed, up to follow_lost_s) | "hold-no-track" |
    "hold-stale" | "hold-lost" | "hold-initialising" | "hold-status" |
    "hold-too-close"; reason: human text; notes: flags ("az_unwind",
    "az_clamped", "zenith", "el_clamped"); track_seq / track_t_s: the track
    sample it came from; target_*: the CDF input; lead_time_s: tau used;
    sigma_rad: the track's position uncertainty seen from the pivot
    (pos_sigma_m / slant range; NaN when unknown or holding): the zoom backs
    off as it grows."""

    t_s: float
    el_shaft_rad: float
    az_shaft_rad: float
    el_rate_rad_s: float
    az_rate_rad_s: float
    lead_enu_m: tuple
    slant_range_m: float
    mode: str
    reason: str
    notes: tuple
    track_seq: int
    track_t_s: float
    target_el_shaft_rad: float
    target_az_shaft_rad: float
    lead_time_s: float
    sigma_rad: float = NAN

    @property
    def holding(self) -> bool:
        return self.mode.startswith("hold")


# -- fast construction of the frozen records (the 200 Hz hot path) ----------------------
#
# A frozen dataclass's generated __init__ sets every field through
# object.__setattr__ (~2-4 us for Setpoint's 15 fields, as much as the rest
# of the law's step). These builders have the same slots, hence the same
# layout, set them with plain slot stores and then make the object the
# frozen class: the result *is* a Setpoint / TrackSample (type, equality,
# hash, repr, replace(), immutability) at a fraction of the cost.
# Positional arguments in field order; tests/test_replay_hot_paths.py
# checks them against the dataclass constructors.


class _SetpointBuilder:
    __slots__ = Setpoint.__slots__

    def __init__(self, t_s, el_shaft_rad, az_shaft_rad, el_rate_rad_s, az_rate_rad_s, lead_enu_m,
                 slant_range_m, mode, reason, notes, track_seq, track_t_s, target_el_shaft_rad,
                 target_az_shaft_rad, lead_time_s, sigma_rad=NAN):
        self.t_s = t_s
        self.el_shaft_rad = el_shaft_rad
        self.az_shaft_rad = az_shaft_rad
        self.el_rate_rad_s = el_rate_rad_s
        self.az_rate_rad_s = az_rate_rad_s
        self.lead_enu_m = lead_enu_m
        self.slant_range_m = slant_range_m
        self.mode = mode
        self.reason = reason
        self.notes = notes
        self.track_seq = track_seq
        self.track_t_s = track_t_s
        self.target_el_shaft_rad = target_el_shaft_rad
        self.target_az_shaft_rad = target_az_shaft_rad
        self.lead_time_s = lead_time_s
        self.sigma_rad = sigma_rad
        self.__class__ = Setpoint


class _TrackSampleBuilder:
    __slots__ = TrackSample.__slots__

    def __init__(self, seq, t_s, pos_enu_m, vel_enu_mps, status, fix_age_s=NAN, pos_sigma_m=NAN):
        self.seq = seq
        self.t_s = t_s
        self.pos_enu_m = pos_enu_m
        self.vel_enu_mps = vel_enu_mps
        self.status = status
        self.fix_age_s = fix_age_s
        self.pos_sigma_m = pos_sigma_m
        self.__class__ = TrackSample


new_setpoint = _SetpointBuilder        # new_setpoint(t_s, ..., lead_time_s)
new_track_sample = _TrackSampleBuilder  # new_track_sample(seq, t_s, pos, vel, status)


def unwrap_within(a_rad: float, ref_rad: float, period_rad: float, lo_rad: float,
                  hi_rad: float) -> tuple:
    """The angle a + k * period nearest ref within [lo, hi].

    Returns (angle, unwound, clamped): unwound when the travel limit forced
    a different k than the nearest; clamped when no equivalent angle lies
    within [lo, hi] (the travel spans less than one turn) and the nearest
    limit is returned."""
    k0 = round((ref_rad - a_rad) / period_rad)
    klo = math.ceil((lo_rad - a_rad) / period_rad - 1e-12)
    khi = math.floor((hi_rad - a_rad) / period_rad + 1e-12)
    if klo > khi:
        c = a_rad + k0 * period_rad
        return min(max(c, lo_rad), hi_rad), False, True
    k = min(max(k0, klo), khi)
    return min(max(a_rad + k * period_rad, lo_rad), hi_rad), k != k0, False


class PointingLaw:
    """Track samples in, setpoints out; see the module docstring for the steps.

    The step runs at >= 200 Hz, so it is written flat: the mount model's
    chain (MountModel.base_el_az_and_rates, base_to_shafts,
    base_rates_to_shaft_rates), `unwrap_within`, the travel clamps and the
    filter's single sub-step (CriticallyDampedFilter.step) are inlined with
    the same arithmetic in the same order, on constants cached whenever the
    params, mount or limits are set (tests/test_replay_hot_paths.py compares
    it with the composed formulation on random inputs, to the bit)."""

    def __init__(self, params: PointingParams | None = None, mount: MountModel | None = None,
                 limits: TravelLimits | None = None):
        self._params = params or PointingParams()
        self._mount = mount or MountModel()
        self._limits = limits or TravelLimits()
        self._cache()
        self._cdf_el = CriticallyDampedFilter(self._params.wn_rad_s)
        self._cdf_az = CriticallyDampedFilter(self._params.wn_rad_s)
        self._cdf_ready = False
        self._t_step = NAN
        self._sample: TrackSample | None = None
        self._tgt_az = None
        self._t_tgt = NAN
        self._zenith = False
        self._meas = None
        self._last: Setpoint | None = None
        # outages: a re-seed is due when a track returns (after a hold, a followed
        # prediction or a long coast); not after an external reset_output
        self._reseed_due = 0    # 1: at the next followed sample; 2: at the next tracking one
        self._t_reacq_end = NAN  # when a reacquisition's bandwidth ends (NaN: none on)
        self._external = False
        self.reacquisitions = 0
        self.mode = "hold-no-track"
        self.reason = "no track sample yet"

    # -- configuration (live tuning) -----------------------------------------
    @property
    def params(self) -> PointingParams:
        return self._params

    @params.setter
    def params(self, params: PointingParams) -> None:
        self._params = params
        self._cache()

    @property
    def mount(self) -> MountModel:
        return self._mount

    @mount.setter
    def mount(self, mount: MountModel) -> None:
        self._mount = mount
        self._cache()

    @property
    def limits(self) -> TravelLimits:
        return self._limits

    @limits.setter
    def limits(self, limits: TravelLimits) -> None:
        self._limits = limits
        self._cache()

    def _cache(self) -> None:
        """The step's constants, one tuple (read once per step: a consistent snapshot)."""
        p, lim = self._params, self._limits
        r, ks_el, ks_az, el_off, az_off, period = self._mount.coefficients()
        self._k = (p.staleness_s, p.lead_mode == "fixed", p.latency_s,
                   p.pivot_e_m, p.pivot_n_m, p.pivot_u_m, p.min_range_m, p.follow_initialising,
                   *r, ks_el, ks_az, el_off, az_off, period,
                   p.el_zenith_rad, p.zenith_az_rate_rad_s,
                   lim.el_min_rad, lim.el_max_rad, lim.az_min_rad, lim.az_max_rad,
                   bool(p.rate_feedforward), p.gimbal_lag_s, self._mount.camera_offset)
        self._k_out = (bool(p.reacquire_reseed), p.reacquire_coast_s, p.follow_lost_s,
                       p.reacquire_wn_rad_s, p.reacquire_rate_el_rad_s, p.reacquire_rate_az_rad_s,
                       p.reacquire_coast_min_error_rad)

    def set_params(self, params: PointingParams) -> None:
        self.params = params
        self._cdf_el.set_wn(params.wn_rad_s)
        self._cdf_az.set_wn(params.wn_rad_s)
        self._t_reacq_end = NAN

    def set_mount(self, mount: MountModel) -> None:
        self.mount = mount

    def set_limits(self, limits: TravelLimits) -> None:
        self.limits = limits

    def set_measured_position(self, el_shaft_rad: float, az_shaft_rad: float) -> None:
        """Gimbal feedback: where the CDF starts before the first target and
        the azimuth unwrapping reference before the first target."""
        if math.isfinite(el_shaft_rad) and math.isfinite(az_shaft_rad):
            self._meas = (el_shaft_rad, az_shaft_rad)

    def reset_output(self, el_shaft_rad: float, az_shaft_rad: float, t_s: float) -> None:
        """Restart the filter at rest at the given shaft angles (hand-back from
        manual pointing: the track is then approached from there, no jump).

        The last setpoint moves there too (at rest, its other fields kept), so
        a hold that follows holds where the output now is, not where the law
        was before the restart."""
        self._cdf_el.reset(el_shaft_rad, 0.0)
        self._cdf_az.reset(az_shaft_rad, 0.0)
        self._cdf_ready = True
        self._t_step = t_s
        self._tgt_az = az_shaft_rad
        self._t_tgt = t_s
        self._reseed_due = 0
        self._external = True
        self._end_reacquisition()
        last = self._last
        if last is not None:
            self._last = replace(last, t_s=t_s, el_shaft_rad=el_shaft_rad,
                                 az_shaft_rad=az_shaft_rad, el_rate_rad_s=0.0, az_rate_rad_s=0.0)

    @property
    def last_setpoint(self) -> Setpoint | None:
        return self._last

    # -- inputs ------------------------------------------------------------------
    def on_track(self, sample: TrackSample, t_now_s: float,
                 verdict: tuple[float, bool] | None = None) -> Setpoint | None:
        """A new track sample (an older one than held is ignored: latest wins).
        `verdict`: (age_s, stale) of the newest sample at t_now_s, from the
        freshness monitor (None: judged here by the same rule)."""
        if self._sample is None or sample.t_s >= self._sample.t_s:
            self._sample = sample
        return self._step(t_now_s, verdict)

    def tick(self, t_now_s: float, verdict: tuple[float, bool] | None = None) -> Setpoint | None:
        """The periodic step (>= 200 Hz); `verdict` as for on_track."""
        return self._step(t_now_s, verdict)

    # -- reacquisition ------------------------------------------------------------
    def _reseed(self, t: float, el_c: float, az_t: float, el_rate: float, az_rate: float) -> None:
        """Re-seed the CDF for a returning track: from where the output is, with
        the target's rate (so the error starts at rest) and, per axis, the
        reacquisition bandwidth lowered so that the critically damped approach's
        peak rate (wn |e0| / e) stays within the reacquisition rate; the
        tracking bandwidth returns after 6 / wn (the error then below 2 %)."""
        k = self._k_out
        wn_track = self._params.wn_rad_s
        wns = []
        for f, e0, lim in ((self._cdf_el, el_c - self._cdf_el.x, k[4]),
                           (self._cdf_az, az_t - self._cdf_az.x, k[5])):
            wn = k[3]
            a = e0 if e0 >= 0.0 else -e0
            if a * wn > lim * math.e:
                wn = lim * math.e / a
            if wn < wn_track:
                wn = wn_track
            f.set_wn(wn)
            wns.append(wn)
        self._cdf_el.v = el_rate
        self._cdf_az.v = az_rate
        self._t_reacq_end = t + 6.0 / (wns[0] if wns[0] < wns[1] else wns[1])
        self.reacquisitions += 1

    def _end_reacquisition(self) -> None:
        if self._t_reacq_end == self._t_reacq_end:    # not NaN: a reacquisition is on
            wn = self._params.wn_rad_s
            self._cdf_el.set_wn(wn)
            self._cdf_az.set_wn(wn)
            self._t_reacq_end = NAN

    # -- the law -------------------------------------------------------------------
    def _hold(self, t: float, mode: str, reason: str) -> Setpoint | None:
        self.mode = mode
        self.reason = reason
        last = self._last
        if last is None:
            return None
        if not last.holding:
            # freeze the filter where the output is: resume from rest there
            self._cdf_el.reset(last.el_shaft_rad, 0.0)
            self._cdf_az.reset(last.az_shaft_rad, 0.0)
            if not self._external:
                self._reseed_due = 1        # the track's return is a reacquisition
            self._end_reacquisition()
        self._t_step = t
        sp = _SetpointBuilder(t, last.el_shaft_rad, last.az_shaft_rad, 0.0, 0.0, last.lead_enu_m,
                              last.slant_range_m, mode, reason, (), last.track_seq, last.track_t_s,
                              last.target_el_shaft_rad, last.target_az_shaft_rad, last.lead_time_s)
        self._last = sp
        return sp

    def _step(self, t: float, verdict: tuple[float, bool] | None = None) -> Setpoint | None:
        s = self._sample
        if s is None:
            return self._hold(t, "hold-no-track", "no track sample yet")
        (stale_s, lead_fixed, latency, piv_e, piv_n, piv_u, min_rng, follow_init,
         r0, r1, r2, r3, r4, r5, r6, r7, r8, ks_el, ks_az, el_off, az_off, period,
         el_zen, zen_rate, el_min, el_max, az_min, az_max, ff, lag, cam) = self._k
        age, stale = sample_age_verdict(s.t_s, t, stale_s) if verdict is None else verdict
        st = s.status
        if stale:
            return self._hold(t, "hold-stale", f"track stale: no sample for {age:.2f} s "
                                              f"(limit {self._params.staleness_s:.2f} s)")
        reason = ""
        if st == "lost":
            # follow the prediction of a recently lost track (not stale: a fresh
            # sample of the estimator's prediction), then hold
            fa = s.fix_age_s + age
            follow_s = self._k_out[2]
            if not fa <= follow_s:      # NaN (unknown fix age) holds too
                return self._hold(t, "hold-lost", "track lost")
            st = "predicting"
            reason = f"track lost: following the prediction, last fix {fa:.1f} s ago (up to {follow_s:.1f} s)"
        elif st == "initialising":
            if not follow_init:
                return self._hold(t, "hold-initialising", "track initialising")
        elif st != "tracking" and st != "coasting":
            return self._hold(t, "hold-status", f"unknown track status {st!r}")
        # lead point -----------------------------------------------------------
        tau = latency if lead_fixed else latency + age
        pos = s.pos_enu_m
        vel = s.vel_enu_mps
        ve, vn, vu = vel[0], vel[1], vel[2]
        lead = (pos[0] + ve * tau, pos[1] + vn * tau, pos[2] + vu * tau)
        x = lead[0] - piv_e
        y = lead[1] - piv_n
        z = lead[2] - piv_u
        rng = math.sqrt(x * x + y * y + z * z)
        if not rng >= min_rng:
            return self._hold(t, "hold-too-close",
                              f"lead point {rng:.2f} m from the pivot (min {self._params.min_range_m} m)")
        # mount model: line of sight and its rate in the base frame (R_eb = R_be')
        bx = r0 * x + r3 * y + r6 * z
        by = r1 * x + r4 * y + r7 * z
        bz = r2 * x + r5 * y + r8 * z
        rx = r0 * ve + r3 * vn + r6 * vu
        ry = r1 * ve + r4 * vn + r7 * vu
        rz = r2 * ve + r5 * vn + r8 * vu
        h2 = bx * bx + by * by
        h = math.sqrt(h2)
        el_b = math.atan2(bz, h)
        az_b = math.atan2(bx, by)
        if h2 > 0.0:
            az_b_rate = (by * rx - bx * ry) / h2
            h_rate = (bx * rx + by * ry) / h
            el_b_rate = (h * rz - bz * h_rate) / (h2 + bz * bz)
        else:
            az_b_rate = 0.0
            el_b_rate = 0.0
        if cam is not None:
            # the camera's boresight offset (mount.py): aim the camera, not the
            # gimbal axis; the offsets are small, the rates are the same to first order
            el_b, az_b = camera_to_gimbal_base(cam, el_b, az_b)
        # shafts (azimuth principal value: wrap_pi)
        el_t = ks_el * (el_b - el_off)
        w = math.fmod(az_b - az_off + _PI, _TWO_PI)
        if w <= 0.0:
            w += _TWO_PI
        az_p = ks_az * (w - _PI)
        el_rate_t = ks_el * el_b_rate
        az_rate_t = ks_az * az_b_rate
        notes = ()
        # azimuth: continuous, within travel (unwrap_within) -----------------------
        tgt_prev = self._tgt_az
        prev = tgt_prev
        if prev is None:
            prev = self._meas[1] if self._meas is not None else 0.0
        k0 = round((prev - az_p) / period)
        klo = math.ceil((az_min - az_p) / period - 1e-12)
        khi = math.floor((az_max - az_p) / period + 1e-12)
        if klo > khi:
            az_t = az_p + k0 * period
            notes = ("az_clamped",)
            az_rate_t = 0.0
        else:
            k = klo if klo > k0 else k0
            if khi < k:
                k = khi
            az_t = az_p + k * period
            if k != k0:
                notes = ("az_unwind",)
        if az_min > az_t:
            az_t = az_min
        if az_max < az_t:
            az_t = az_max
        if el_b > el_zen and tgt_prev is not None:
            self._zenith = True
        if self._zenith:
            # rate-limit the azimuth target; stay limited after leaving the
            # cone until it has caught up (no jump on the way out)
            notes += ("zenith",)
            dt_t = t - self._t_tgt
            max_step = zen_rate * (dt_t if dt_t > 0.0 else 0.0)
            step = az_t - tgt_prev
            if step > max_step:
                az_t = tgt_prev + max_step
            elif step < -max_step:
                az_t = tgt_prev - max_step
            elif el_b <= el_zen:
                self._zenith = False
            az_rate_t = min(max(az_rate_t, -zen_rate), zen_rate)
        # elevation limits ---------------------------------------------------------------
        el_c = el_min if el_min > el_t else el_t
        if el_max < el_c:
            el_c = el_max
        if el_c != el_t:
            notes += ("el_clamped",)
            el_rate_t = 0.0
        self._tgt_az = az_t
        self._t_tgt = t
        # critically-damped filter (CriticallyDampedFilter.step, one sub-step inline) -------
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
            if not self._reseed_due and s.fix_age_s + age > self._k_out[1] and not self._external:
                self._reseed_due = 2    # a long coast: re-seed when it is tracking again
        if st != "predicting" and (self._reseed_due == 1 or (self._reseed_due == 2 and st == "tracking")):
            # after a long coast only if the output is off the target: near it, the
            # re-seed's bandwidth would only pass the returning fixes' jump on as jerk
            if self._k_out[0] and (self._reseed_due == 1 or math.hypot(
                    el_c - cel.x, (az_t - caz.x) * math.cos(el_c)) > self._k_out[6]):
                self._reseed(t, el_c, az_t, el_rate_t if ff else 0.0, az_rate_t if ff else 0.0)
                notes += ("reacquired",)
            self._reseed_due = 0
        elif self._t_reacq_end <= t:
            self._end_reacquisition()
        dt = t - self._t_step
        if dt > 0.0:
            if not ff:
                el_rate_t_ff = az_rate_t_ff = 0.0
            else:
                el_rate_t_ff, az_rate_t_ff = el_rate_t, az_rate_t
            wn = cel.wn_rad_s
            if dt * wn / WN_DT_MAX_PER_STEP <= 1.0:  # one sub-step (CriticallyDampedFilter.step)
                xo, v = cel.x, cel.v
                v = v + (wn * wn * (el_c - xo) + 2.0 * wn * (el_rate_t_ff - v)) * dt
                cel.x, cel.v = xo + v * dt, v
            else:
                cel.step(el_c, dt, el_rate_t_ff)
            wn = caz.wn_rad_s
            if dt * wn / WN_DT_MAX_PER_STEP <= 1.0:  # one sub-step (CriticallyDampedFilter.step)
                xo, v = caz.x, caz.v
                v = v + (wn * wn * (az_t - xo) + 2.0 * wn * (az_rate_t_ff - v)) * dt
                caz.x, caz.v = xo + v * dt, v
            else:
                caz.step(az_t, dt, az_rate_t_ff)
            self._t_step = t
        el_o, az_o = cel.x, caz.x
        el_v, az_v = cel.v, caz.v
        if lag > 0.0:
            el_o += el_v * lag
            az_o += az_v * lag
        if el_min > el_o:
            el_o = el_min
        if el_max < el_o:
            el_o = el_max
        if az_min > az_o:
            az_o = az_min
        if az_max < az_o:
            az_o = az_max
        self.mode = st
        self.reason = reason
        self._external = False
        sp = _SetpointBuilder(t, el_o, az_o, el_v, az_v, lead, rng, st, reason, notes, s.seq, s.t_s,
                              el_c, az_t, tau, s.pos_sigma_m / rng)
        self._last = sp
        return sp
