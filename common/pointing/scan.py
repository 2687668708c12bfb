"""Lost-link behaviour (pure core): hold at the last track, or scan for the target.

Sits between the pointing law (common/pointing/law.py) and the manual
override (common/pointing/manual.py) and sees every setpoint the law
produces, with the track samples the law was given:

    sp = law.on_track(sample, t) / law.tick(t)
    scan.on_track(sample)                  # the same samples
    sp = scan.apply(sp, t, law)            # may replace a hold with a scan
    sp = manual.apply(sp, t, law)
    scan.note_output(sp, t, external=...)  # what was published

`mode = "hold"` (default) keeps the law's behaviour: a lost (`hold-lost`)
or stale (`hold-stale`) track holds. `mode = "scan"`: when the law has
held for `timeout_s` because the track is lost or stale, the core takes
over, in shaft angles (after the mount model), always within the travel
limits and never faster than `max_rate_el_rad_s` / `max_rate_az_rad_s`
(keep them at or below the gimbal's slew limits):

1. *predicted path* (`predict_s`, 0 to skip): it points along the last good
   track sample (tracking or coasting) extrapolated at constant velocity,
   `pos + vel * (t - t_sample)`, for at most `predict_s` after the scan
   starts (so the extrapolation is bounded), elevation no lower than
   `el_min_rad`;
2. *pattern* around the last known position (`pattern_center = "last"`, the
   position of the last good sample) or the end of the predicted path
   (`"predicted"`), traversed at `scan_rate_rad_s` along a polyline, and
   repeated until the track returns:
     - `sweep`: an expanding azimuth sweep, like an antenna tracker's SCAN
       mode: passes of half-width `sweep_width_start_rad`, growing by
       `sweep_width_step_rad` per pass up to `sweep_width_max_rad`, each
       over `sweep_rows` elevation rows `sweep_row_step_rad` apart
       (0, +d, -d, +2d, ...), boustrophedon;
     - `spiral`: an Archimedean spiral out to `spiral_max_rad` with
       `spiral_pitch_rad` between turns (azimuth offsets divided by
       cos(elevation), at most 1/0.3, so it is round on the sky);
3. *reacquire*: when fixes return the estimator re-initialises the track;
   while it is `initialising` the scan steers towards it (rate-limited;
   `follow_initialising`, else it stops where it is). As soon as the law
   follows a track again, the law's filter is restarted at rest at the
   current scan position (`law.reset_output`) and its output is followed
   through the same rate limiter until it is caught up and the rest of
   the law's move from there cannot exceed the limit (bound for a
   critically damped filter from state (x, v) towards a target at e:
   |v| (1 + 1/e) + wn |e| / e, kept below 80 % of the limit), and has stayed
   so for `handback_settle_s` (the lead of a re-initialised track settles
   in a few fixes); no jump, at most the rate limit. Until then the output
   is the law's wherever the law stays within the limit.

Setpoints while scanning carry mode "scan", a reason ("lost link:
following the predicted path (3.2 of 10 s)", "lost link: sweep around the
last known position, pass 2", "fixes returned: steering to the
initialising track") and a note "scan-path" / "scan-pattern" /
"scan-reacquire"; the hand-back carries the law's mode with the reason
"reacquired: rate-limited hand-back from the scan".

In both modes the core also makes every hold hold where the gimbal was last
*sent* (`note_output`), not where the law last was: after a manual
release or a scan the law's own last setpoint is elsewhere, and holding
there would be a jump. A hold that comes while the law's output has not
been handed back yet (during the hand-back, or right after a manual
release) keeps the hand-back pending: when the law follows a track again
it is handed back through the rate limiter from wherever the output is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from common.params import declared, param
from common.pointing.law import Setpoint, TrackSample, unwrap_within
from common.pointing.mount import MountModel, TravelLimits

SCAN_MODES = ("hold", "scan")
PATTERNS = ("sweep", "spiral")
CENTERS = ("last", "predicted")
LOST_MODES = ("hold-lost", "hold-stale")
HANDBACK_MARGIN = 0.8   # of the rate limit, for the bound on the law's remaining move
GOOD_STATUSES = ("tracking", "coasting")

# phases
IDLE, WAITING, PATH, PATTERN, REACQUIRE, HANDBACK = (
    "idle", "waiting", "path", "pattern", "reacquire", "handback")


@declared
@dataclass(frozen=True)
class ScanParams:
    """Lost-link behaviour: each field declared with its range and unit."""

    mode: str = param("hold", 0, 0, "",
        "lost link: hold at the last track, or scan (path, then pattern)", "choice", SCAN_MODES, live=True)
    timeout_s: float = param(2.0, 0.0, 120.0, "s",
        "hold this long on a lost/stale track before scanning", live=True)
    predict_s: float = param(10.0, 0.0, 120.0, "s",
        "follow the extrapolated track this long, then the pattern", live=True)
    pattern: str = param("sweep", 0, 0, "", "scan pattern", "choice", PATTERNS, live=True)
    pattern_center: str = param("last", 0, 0, "",
        "pattern around the last known position or the predicted one", "choice", CENTERS, live=True)
    scan_rate_rad_s: float = param(0.25, 0.01, 2.0, "rad/s", "speed along the pattern", live=True)
    max_rate_el_rad_s: float = param(1.0, 0.01, 10.0, "rad/s",
        "elevation rate limit while scanning and handing back", live=True)
    max_rate_az_rad_s: float = param(1.5, 0.01, 15.0, "rad/s",
        "azimuth rate limit while scanning and handing back", live=True)
    sweep_width_start_rad: float = param(math.radians(10.0), 0.0, math.pi, "rad",
        "half-width of the first azimuth sweep", live=True)
    sweep_width_step_rad: float = param(math.radians(10.0), 0.0, math.pi, "rad",
        "half-width added per sweep", live=True)
    sweep_width_max_rad: float = param(math.radians(90.0), 0.01, 2 * math.pi, "rad",
        "largest sweep half-width", live=True)
    sweep_rows: int = param(3, 1, 9, "",
        "elevation rows per sweep (0, +d, -d, +2d, ...)", "int", live=True)
    sweep_row_step_rad: float = param(math.radians(5.0), 0.0, 0.5, "rad",
        "elevation between sweep rows", live=True)
    spiral_pitch_rad: float = param(math.radians(5.0), 0.005, 0.5, "rad",
        "radial distance between spiral turns", live=True)
    spiral_max_rad: float = param(math.radians(30.0), 0.01, 1.5, "rad",
        "outer radius of the spiral", live=True)
    el_min_rad: float = param(0.0, -math.pi / 2, math.pi / 2, "rad",
        "lowest shaft elevation the scan goes to", live=True)
    follow_initialising: bool = param(True, 0, 1, "",
        "steer to an initialising track while reacquiring", "bool", live=True)
    max_tick_dt_s: float = param(0.05, 0.001, 1.0, "s",
        "longest interval one step may move over", live=True)
    handback_settle_s: float = param(1.0, 0.0, 30.0, "s",
        "the hand-back rate limit stays on until the law has "
                                    "been within it this long", live=True)

    def __post_init__(self) -> None:
        if self.sweep_width_max_rad < self.sweep_width_start_rad:
            raise ValueError(f"sweep_width_max_rad={self.sweep_width_max_rad!r}: must be >= "
                             f"sweep_width_start_rad={self.sweep_width_start_rad!r}")


def pattern_waypoints(p: ScanParams, el_c: float, az_c: float, limits: TravelLimits) -> list:
    """The pattern's polyline, (el, az) shaft radians around the centre
    (el_c, az_c), clamped to travel and el_min_rad. Pure; used by the core
    and the tests."""
    el_lo = max(limits.el_min_rad, p.el_min_rad)
    el_hi = limits.el_max_rad
    if el_lo > el_hi:
        el_lo = el_hi
    pts = []
    if p.pattern == "sweep":
        rows = [0.0]
        for j in range(1, p.sweep_rows):
            k = (j + 1) // 2
            rows.append(k * p.sweep_row_step_rad * (1 if j % 2 else -1))
        widths = []
        w = p.sweep_width_start_rad
        while True:
            widths.append(min(w, p.sweep_width_max_rad))
            if w >= p.sweep_width_max_rad or p.sweep_width_step_rad <= 0.0:
                break
            w += p.sweep_width_step_rad
        s = 1.0
        for w in widths:
            for r in rows:
                pts.append((el_c + r, az_c - s * w))
                pts.append((el_c + r, az_c + s * w))
                s = -s
    else:
        k_az = 1.0 / max(math.cos(el_c), 0.3)
        step = math.radians(15.0)
        th = 0.0
        while True:
            r = p.spiral_pitch_rad * th / (2.0 * math.pi)
            if r > p.spiral_max_rad:
                break
            pts.append((el_c + r * math.sin(th), az_c + k_az * r * math.cos(th)))
            th += step
    out = []
    for el, az in pts:
        q = (min(max(el, el_lo), el_hi), limits.clamp_az(az))
        if not out or q != out[-1]:
            out.append(q)
    return out or [(min(max(el_c, el_lo), el_hi), limits.clamp_az(az_c))]


def _clamp(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


class LostLinkScan:
    """The lost-link core (see the module docstring)."""

    def __init__(self, params: ScanParams | None = None, mount: MountModel | None = None,
                 limits: TravelLimits | None = None, pivot_enu_m=(0.0, 0.0, 0.0)):
        self.params = params or ScanParams()
        self.mount = mount or MountModel()
        self.limits = limits or TravelLimits()
        self.pivot = tuple(float(x) for x in pivot_enu_m)
        self.phase = IDLE
        self.reason = ""
        self._good: TrackSample | None = None      # last tracking/coasting sample
        self._latest: TrackSample | None = None
        self._cur: tuple | None = None              # last output (el, az)
        self._t_prev = math.nan
        self._diverged = False                      # output != the law's own output
        self._after_external = False
        self._t_hold = math.nan
        self._t_scan = math.nan
        self._wps: list = []
        self._wp_i = 0
        self._passes = 0
        self._settle_since = math.nan
        self._center_name = ""
        self.scans = 0                              # scans started (status)

    # -- configuration ---------------------------------------------------------
    def set_params(self, params: ScanParams) -> None:
        self.params = params
        if self.phase == PATTERN:
            self._start_pattern()

    def set_mount(self, mount: MountModel) -> None:
        self.mount = mount

    def set_limits(self, limits: TravelLimits) -> None:
        self.limits = limits

    def set_pivot(self, pivot_enu_m) -> None:
        self.pivot = tuple(float(x) for x in pivot_enu_m)

    @property
    def active(self) -> bool:
        """True while the core, not the law, decides the output."""
        return self.phase in (PATH, PATTERN, REACQUIRE, HANDBACK)

    # -- inputs ------------------------------------------------------------------
    def on_track(self, sample: TrackSample) -> None:
        if self._latest is None or sample.t_s >= self._latest.t_s:
            self._latest = sample
        if sample.status in GOOD_STATUSES and (self._good is None or sample.t_s >= self._good.t_s):
            self._good = sample

    def note_output(self, sp, t_s: float, external: bool = False) -> None:
        """The setpoint actually published this step. `external`: it came
        from someone else (manual pointing), who owns the law meanwhile."""
        if sp is None:
            return
        self._cur = (sp.el_shaft_rad, sp.az_shaft_rad)
        self._t_prev = t_s
        if external:
            self._after_external = True
            self._diverged = False
            if self.phase == HANDBACK:
                self.phase = IDLE

    # -- geometry ----------------------------------------------------------------
    def _shafts_toward(self, pos, ref_az: float) -> tuple | None:
        d = (pos[0] - self.pivot[0], pos[1] - self.pivot[1], pos[2] - self.pivot[2])
        if not all(math.isfinite(x) for x in d) or (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) < 1e-6:
            return None
        el, az_p = self.mount.direction_to_shafts(d)
        lim = self.limits
        el = min(max(el, max(lim.el_min_rad, self.params.el_min_rad)), lim.el_max_rad)
        az = unwrap_within(az_p, ref_az, self.mount.az_period_rad, lim.az_min_rad, lim.az_max_rad)[0]
        return el, az

    def _predicted(self, t: float):
        g = self._good
        tau = max(0.0, t - g.t_s)
        return tuple(g.pos_enu_m[i] + g.vel_enu_mps[i] * tau for i in range(3))

    def _rate_limit(self, cur: tuple, tgt: tuple, dt: float) -> tuple:
        p = self.params
        return (cur[0] + _clamp(tgt[0] - cur[0], p.max_rate_el_rad_s * dt),
                cur[1] + _clamp(tgt[1] - cur[1], p.max_rate_az_rad_s * dt))

    def _start_pattern(self) -> None:
        p = self.params
        cur = self._cur
        if p.pattern_center == "predicted":
            t_end = self._t_scan + p.predict_s
            c = self._shafts_toward(self._predicted(t_end), cur[1])
            self._center_name = "predicted position"
        else:
            c = self._shafts_toward(self._good.pos_enu_m, cur[1])
            self._center_name = "last known position"
        if c is None:
            c = cur
        self._wps = pattern_waypoints(p, c[0], c[1], self.limits)
        self._wp_i = 0
        self._passes = 1

    def _traverse(self, cur: tuple, dt: float) -> tuple:
        budget = self.params.scan_rate_rad_s * dt
        el, az = cur
        n = len(self._wps)
        for _ in range(4 * n + 4):
            if budget <= 0.0:
                break
            we, wa = self._wps[self._wp_i]
            de, da = we - el, wa - az
            dist = math.hypot(de, da)
            if dist <= budget:
                el, az = we, wa
                budget -= dist
                self._wp_i += 1
                if self._wp_i >= n:
                    self._wp_i = 0
                    self._passes += 1
            else:
                el += de / dist * budget
                az += da / dist * budget
                budget = 0.0
        return self._rate_limit(cur, (el, az), dt)

    def _handback_done(self, out: tuple, sp, law) -> bool:
        if abs(out[0] - sp.el_shaft_rad) > 1e-6 or abs(out[1] - sp.az_shaft_rad) > 1e-6:
            return False
        wn = law.params.wn_rad_s if law is not None else 6.0
        p = self.params
        k = 1.0 + 1.0 / math.e
        for v, e, lim in ((sp.el_rate_rad_s, sp.target_el_shaft_rad - sp.el_shaft_rad, p.max_rate_el_rad_s),
                          (sp.az_rate_rad_s, sp.target_az_shaft_rad - sp.az_shaft_rad, p.max_rate_az_rad_s)):
            if not (math.isfinite(v) and math.isfinite(e)):
                continue
            if abs(v) * k + wn * abs(e) / math.e > HANDBACK_MARGIN * lim:
                return False
        return True

    # -- the step -----------------------------------------------------------------
    def _out(self, sp, pos: tuple, dt: float, **kw) -> Setpoint:
        cur = self._cur
        if cur is not None and dt > 0.0:
            r_el, r_az = (pos[0] - cur[0]) / dt, (pos[1] - cur[1]) / dt
        else:
            r_el = r_az = 0.0
        return replace(sp, el_shaft_rad=pos[0], az_shaft_rad=pos[1], el_rate_rad_s=r_el,
                       az_rate_rad_s=r_az, **kw)

    def apply(self, sp, t_s: float, law=None):
        """The setpoint to publish instead of the law's `sp` (see the module
        docstring). Pass the law so the hand-back can restart it."""
        if sp is None:
            return None
        p = self.params
        if self._cur is None:
            self._cur = (sp.el_shaft_rad, sp.az_shaft_rad)
        dt = t_s - self._t_prev if math.isfinite(self._t_prev) else 0.0
        dt = min(max(dt, 0.0), p.max_tick_dt_s)
        self._t_prev = t_s
        after_external = self._after_external
        self._after_external = False
        cur = self._cur
        out = self._step(sp, t_s, dt, cur, law, after_external)
        self._cur = (out.el_shaft_rad, out.az_shaft_rad)
        return out

    def _hold_at_cur(self, sp, dt: float):
        cur = self._cur
        if (sp.el_shaft_rad, sp.az_shaft_rad) != cur:
            self._diverged = True
        return self._out(sp, cur, 0.0)

    def _step(self, sp, t: float, dt: float, cur: tuple, law, after_external: bool):
        p = self.params
        scanning = self.phase in (PATH, PATTERN, REACQUIRE)
        if sp.holding:
            if self.phase == HANDBACK or after_external:
                # the law was restarted (by the hand-back or by the manual owner) and its
                # move from there is not handed back yet: when it follows a track again,
                # hand back through the rate limiter from wherever the output is then
                self._diverged = True
            can_scan = p.mode == "scan" and self._good is not None
            if can_scan and sp.mode in LOST_MODES:
                if self.phase == REACQUIRE:      # lost again before the track came back
                    self.phase = PATTERN
                    self._start_pattern()
                elif self.phase not in (WAITING, PATH, PATTERN):
                    self.phase = WAITING
                    self._t_hold = t
                if self.phase == WAITING and t - self._t_hold >= p.timeout_s:
                    self.scans += 1
                    self._t_scan = t
                    self.phase = PATH
                if self.phase == PATH and t - self._t_scan >= p.predict_s:
                    self.phase = PATTERN
                    self._start_pattern()
                if self.phase == WAITING:
                    self.reason = sp.reason
                    return self._hold_at_cur(sp, dt)
                self._diverged = True
                if self.phase == PATH:
                    pred = self._predicted(t)
                    tgt = self._shafts_toward(pred, cur[1]) or cur
                    pos = self._rate_limit(cur, tgt, dt)
                    self.reason = (f"lost link: following the predicted path "
                                   f"({t - self._t_scan:.1f} of {p.predict_s:g} s)")
                    rng = math.dist(pred, self.pivot)
                    return self._out(sp, pos, dt, mode="scan", reason=self.reason, notes=("scan-path",),
                                     target_el_shaft_rad=tgt[0], target_az_shaft_rad=tgt[1],
                                     lead_enu_m=pred, slant_range_m=rng)
                pos = self._traverse(cur, dt)
                wp = self._wps[self._wp_i]
                self.reason = f"lost link: {p.pattern} around the {self._center_name}, pass {self._passes}"
                return self._out(sp, pos, dt, mode="scan", reason=self.reason, notes=("scan-pattern",),
                                 target_el_shaft_rad=wp[0], target_az_shaft_rad=wp[1])
            if can_scan and sp.mode == "hold-initialising" and scanning:
                self.phase = REACQUIRE
                self._diverged = True
                lt = self._latest
                tgt = None
                if p.follow_initialising and lt is not None and lt.status == "initialising":
                    tgt = self._shafts_toward(lt.pos_enu_m, cur[1])
                if tgt is None:
                    tgt = cur
                    self.reason = "fixes returned: track initialising, waiting for it"
                else:
                    self.reason = "fixes returned: steering to the initialising track"
                pos = self._rate_limit(cur, tgt, dt)
                return self._out(sp, pos, dt, mode="scan", reason=self.reason, notes=("scan-reacquire",),
                                 target_el_shaft_rad=tgt[0], target_az_shaft_rad=tgt[1])
            # any other hold (or mode "hold"): hold where the gimbal was last sent
            self.phase = IDLE
            self.reason = sp.reason
            return self._hold_at_cur(sp, dt)
        # the law follows a track --------------------------------------------------
        if self.phase == HANDBACK or (after_external and not scanning):
            if after_external and self.phase != HANDBACK:
                # the owner (manual) restarted the law at this position already
                self.phase = HANDBACK
                self._settle_since = math.nan
            pos = self._rate_limit(cur, (sp.el_shaft_rad, sp.az_shaft_rad), dt)
            if self._handback_done(pos, sp, law):
                # caught up and the rest of the law's move stays within the limit: keep the
                # limiter on for handback_settle_s (a re-initialised track's lead settles)
                if math.isnan(self._settle_since):
                    self._settle_since = t
                if t - self._settle_since >= self.params.handback_settle_s:
                    self.phase = IDLE
                    self._diverged = False
                    self.reason = ""
                    self._settle_since = math.nan
                    return sp
            else:
                self._settle_since = math.nan
            self.reason = "reacquired: rate-limited hand-back from the scan"
            return self._out(sp, pos, dt, reason=self.reason)
        if scanning or self._diverged:
            was_scan = scanning
            self._diverged = False
            if law is not None:
                law.reset_output(cur[0], cur[1], t)
            self.phase = HANDBACK
            self._settle_since = math.nan
            self.reason = ("reacquired: handing back to the track from the scan position" if was_scan
                           else "handing back to the track from the held position")
            return self._out(sp, cur, 0.0, mode="scan" if was_scan else sp.mode, reason=self.reason,
                             notes=("scan-handback",) if was_scan else sp.notes)
        self.phase = IDLE
        self.reason = ""
        return sp
