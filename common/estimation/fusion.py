"""Optical fusion: camera bearings and GPS fixes in one estimate (pure core).

The GPS error that dominates pointing is not white: it is a slowly varying
bias (a first-order Gauss-Markov process per axis with a correlation time of
a minute or more, ~2 m per horizontal axis for a single-frequency receiver).
The GPS track filter (`TrackFilter`, common/estimation/ekf.py) follows the
GPS solution, bias included: its estimate is the true position plus the
bias. A camera bearing - the direction of the target from the gimbal pivot
at the capture time, with a 2-D angular sigma across the line of sight -
sees the true position. The difference is the bias across the line of
sight; as the line of sight rotates, the bearings make the bias observable
on more than one axis; range (along the line of sight) still comes from GPS.

Design (after PX4's vision target estimator, PX4-Autopilot PR 23726, which
fuses target GNSS and vision and estimates the GNSS bias from vision to ride
through vision losses): a separate 3-state bias filter beside the GPS track
filter,

    b' = -b / tau + w          per axis (tau_h east/north, tau_v up),
                               stationary sigma bias_sigma_{h,v}_m, plus a small
                               random walk q_wander_m2_s for the track
                               filter's own slow wander
    bearing at t_c:  u_meas = unit(x_gps(t_c) - b(t_c) - pivot) + noise

x_gps(t_c) is the GPS track predicted to the capture time (so a detection
that arrives 50-150 ms late is fused at its capture time, as late GPS fixes
are). The measurement is the 2-vector of the predicted direction's
components on the camera's right and up axes at the measured direction (0
when the prediction agrees); its noise is the detector's (sigma_x,
sigma_y) plus the track filter's own position covariance projected across
the line of sight. The bias covariance is a full 3x3: bearings couple the
axes. The fused track is ``x_gps - b`` with covariance ``P_gps + P_b``.

Bit-identity: until the first bearing is fused the bias filter is not
active and every output is exactly the GPS track filter's (the same
objects); the GPS-only path is today's filter. A bearing refused before
that changes nothing either.

Through a loss the bias estimate is kept and decays with the Gauss-Markov
model (as the real bias decorrelates), so pointing stays better than
GPS-only for a good part of tau after the target leaves the frame.

Gates and refusals, in order (each is counted and raises a `TrackEvent`
with kind "bearing_rejected" naming the gate): ``nonfinite`` (NaN/inf time,
direction or sigma), ``future`` (capture time after t_now + max_future_s),
``stale`` (older than the newest bearing by more than history_s, or older
than t_now by more than max_age_s), ``no_track`` (no GPS track to project
from), ``mahalanobis`` (d^2 of the 2-D innovation over bearing_d2_max, chi^2
with 2 dof). After reset_after_rejections consecutive Mahalanobis
refusals the bias is reset to its prior (event "bias_reset"), so a wrong
estimate cannot lock the camera out.

A bearing older than the newest one already fused (out of order) but within
history_s is inserted in time order and the later bearings re-filtered from
a stored snapshot, like late GPS fixes.

Optical status (on every fused-track output): "none" (no bearing ever
fused), "locked" (a bearing fused within lock_timeout_s), "lost"; with the
time the current lock started (`optical_since_s`). Transitions are
`TrackEvent(kind="optical")`.

No I/O, no clock, no threads.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from common.estimation.ekf import (NAN, EstimatorParams, FixInput, TrackEvent, TrackFilter,
                                   TrackState, UpdateResult)
from common.camera import direction_from_offset
from common.params import declared, param
from common.pointing.mount import MountModel

OPTICAL_NONE = "none"
OPTICAL_LOCKED = "locked"
OPTICAL_LOST = "lost"


@declared
@dataclass(frozen=True)
class FusionParams:
    """Configuration of the bias filter: each field live, declared with its range and unit."""

    bias_sigma_h_m: float = param(2.0, 0.01, 100.0, "m",
        "stationary sigma of the GPS bias per horizontal axis (Gauss-Markov)", live=True)
    bias_sigma_v_m: float = param(4.0, 0.01, 100.0, "m",
        "stationary sigma of the GPS bias, up", live=True)
    bias_tau_h_s: float = param(60.0, 1.0, 1e5, "s",
        "correlation time of the horizontal GPS bias", live=True)
    bias_tau_v_s: float = param(90.0, 1.0, 1e5, "s",
        "correlation time of the vertical GPS bias", live=True)
    q_wander_m2_s: float = param(0.02, 0.0, 100.0, "m^2/s",
        "extra random walk of the bias state (the GPS track's own slow wander)", live=True)
    bearing_d2_max: float = param(11.83, 1.0, 1e4, "",
        "bearing innovation gate, chi-squared 2 dof (11.83 = 3-sigma equivalent)", live=True)
    sigma_min_rad: float = param(1e-4, 1e-6, 0.1, "rad",
        "floor on a bearing's 1-sigma per axis", live=True)
    history_s: float = param(2.0, 0.0, 30.0, "s",
        "how far behind the newest bearing a late one is still fused (re-filtered)", live=True)
    max_age_s: float = param(1.0, 0.01, 30.0, "s",
        "a bearing captured longer ago than this (vs t_now) is refused", live=True)
    max_future_s: float = param(0.2, 0.0, 10.0, "s",
        "a bearing stamped later than t_now by more than this is refused", live=True)
    lock_timeout_s: float = param(0.5, 0.05, 60.0, "s",
        "no bearing fused for this long: optical status lost", live=True)
    reset_after_rejections: int = param(25, 1, 10000, "bearings",
        "consecutive gate refusals after which the bias is reset to its prior", "int", live=True)
    pivot_e_m: float = param(0.0, -100.0, 100.0, "m",
        "gimbal pivot east of the site origin (the pointing service's pivot)", live=True)
    pivot_n_m: float = param(0.0, -100.0, 100.0, "m",
        "gimbal pivot north of the site origin", live=True)
    pivot_u_m: float = param(0.0, -100.0, 100.0, "m",
        "gimbal pivot above the site origin", live=True)


@dataclass(frozen=True, slots=True)
class BearingInput:
    """One camera bearing: the direction of the target from the gimbal pivot.

    t_capture_s: the frame's capture time (station clock); dir_enu: unit
    direction (ENU); right_enu / up_enu: the camera's right and up axes at
    that direction (unit, orthogonal to dir_enu), along which sigma_x_rad /
    sigma_y_rad (1-sigma, rad) apply; bearing_id: provenance (e.g. the
    frame counter)."""

    t_capture_s: float
    dir_enu: tuple
    right_enu: tuple
    up_enu: tuple
    sigma_x_rad: float
    sigma_y_rad: float
    bearing_id: Any = None


@dataclass(slots=True)
class BearingResult:
    """What `FusedTracker.update_bearing` did with one bearing.

    gate: "" when fused, else the refusal ("nonfinite", "future", "stale",
    "no_track", "mahalanobis"); value/limit: its measured value and limit;
    d2: the innovation's Mahalanobis distance (NaN if not evaluated);
    residual_rad: (x, y) innovation on the camera axes; refiltered: later
    bearings re-filtered (out of order); events: raised during the call."""

    accepted: bool
    gate: str
    value: float
    limit: float
    d2: float
    residual_rad: tuple
    refiltered: int
    events: list


class FusedTrackState(TrackState):
    """A TrackState with the GPS bias taken out (pos = GPS track - bias).

    cov / cov_pos_m2 include the bias covariance (full 3x3 position block);
    optical_status, optical_since_s, bias_enu_m and bias_cov_m2 (row-major
    3x3) report the optical part."""

    __slots__ = ("optical_status", "optical_since_s", "bias_enu_m", "bias_cov_m2")

    @property
    def cov(self) -> list:
        c = TrackState.cov.fget(self)
        pb = self.bias_cov_m2
        for i in range(3):
            for j in range(3):
                c[i * 6 + j] += pb[3 * i + j]
        return c

    @property
    def cov_pos_m2(self) -> list:
        c = TrackState.cov_pos_m2.fget(self)
        pb = self.bias_cov_m2
        return [c[k] + pb[k] for k in range(9)]


def sigma_axes(direction_enu, right_enu) -> tuple:
    """The camera's right axis re-orthogonalised about a direction, and the up
    axis completing the right-handed (right, up, forward) triple: the axes the
    detector's sigma applies along at the target's direction."""
    d, r = direction_enu, right_enu
    k = r[0] * d[0] + r[1] * d[1] + r[2] * d[2]
    rr = (r[0] - k * d[0], r[1] - k * d[1], r[2] - k * d[2])
    m = math.sqrt(rr[0] * rr[0] + rr[1] * rr[1] + rr[2] * rr[2])
    rr = (rr[0] / m, rr[1] / m, rr[2] / m)
    # up = right x forward
    uu = (rr[1] * d[2] - rr[2] * d[1], rr[2] * d[0] - rr[0] * d[2], rr[0] * d[1] - rr[1] * d[0])
    return rr, uu


def bearing_from_shafts(mount: MountModel, t_capture_s: float, el_shaft_rad: float,
                        az_shaft_rad: float, offset_x_rad: float, offset_y_rad: float,
                        sigma_x_rad: float, sigma_y_rad: float, bearing_id: Any = None) -> BearingInput:
    """A detection (the measured shaft angles at capture time = the boresight,
    and the target's offset from it in camera axes) -> a BearingInput, through
    the camera model (common/camera.py `direction_from_offset`: the mount model
    with its camera boresight offset, the offset composed as a rotation).
    Non-finite inputs give a non-finite bearing, which update_bearing refuses."""
    vals = (el_shaft_rad, az_shaft_rad, offset_x_rad, offset_y_rad)
    if any(v != v or v in (math.inf, -math.inf) for v in vals) \
            or abs(offset_x_rad) >= 1.5 or abs(offset_y_rad) >= 1.5:
        nan3 = (NAN, NAN, NAN)
        return BearingInput(t_capture_s, nan3, nan3, nan3, sigma_x_rad, sigma_y_rad, bearing_id)
    d = direction_from_offset(az_shaft_rad, el_shaft_rad, offset_x_rad, offset_y_rad, mount)
    r_cam, _u, _f = mount.camera_axes(el_shaft_rad, az_shaft_rad)
    r, u = sigma_axes(d, r_cam)
    return BearingInput(t_capture_s, d, r, u, sigma_x_rad, sigma_y_rad, bearing_id)


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class FusedTracker:
    """The GPS track filter with a GPS-bias filter fed by camera bearings.

    The same API as TrackFilter (update_fix, predict_to, state_at,
    status_at, drain_events, set_params, status, has_state, last_fix_id,
    counters) plus update_bearing / set_fusion_params / bias_active /
    optical_status_at. Until a bearing is fused, every output is exactly
    TrackFilter's."""

    def __init__(self, params: EstimatorParams | None = None,
                 fusion: FusionParams | None = None):
        self.track = TrackFilter(params)
        self.fusion = fusion or FusionParams()
        self._events: list = []
        self._active = False
        self._tb = NAN                   # bias anchor: capture time of the newest processed bearing
        self._b = (0.0, 0.0, 0.0)
        self._P = self._prior_cov()
        self._t_newest = -math.inf
        self._hist: deque = deque()      # [t_c, bearing, snapshot_before, accepted]
        self._t_last_fused = -math.inf   # capture time of the newest fused bearing
        self._lock_since = NAN
        self._optical = OPTICAL_NONE
        self._n_reject_run = 0
        self.bearing_counters = {"bearings": 0, "fused": 0, "rejected": 0, "nonfinite": 0,
                                 "future": 0, "stale": 0, "no_track": 0, "mahalanobis": 0,
                                 "out_of_order": 0, "bias_resets": 0}

    # -- TrackFilter's API ----------------------------------------------------
    @property
    def params(self) -> EstimatorParams:
        return self.track.params

    def set_params(self, params: EstimatorParams) -> None:
        self.track.set_params(params)

    def set_fusion_params(self, fusion: FusionParams) -> None:
        self.fusion = fusion

    @property
    def status(self) -> str:
        return self.track.status

    @property
    def has_state(self) -> bool:
        return self.track.has_state

    @property
    def last_fix_id(self):
        return self.track.last_fix_id

    @property
    def counters(self) -> dict:
        return self.track.counters

    @property
    def bias_active(self) -> bool:
        """A bearing has been fused: outputs carry the bias correction."""
        return self._active

    @property
    def optical_status(self) -> str:
        return self._optical

    def status_at(self, t_s: float) -> str:
        return self.track.status_at(t_s)

    def update_fix(self, fix: FixInput, t_now_s: float) -> UpdateResult:
        res = self.track.update_fix(fix, t_now_s)
        if self._active:
            self._advance_optical(t_now_s)
            if self._events:
                res.events.extend(self._drain_own())
        return res

    def predict_to(self, t_s: float):
        self.track._advance_clock(t_s)
        if self._active:
            self._advance_optical(t_s)
        return self.state_at(t_s)

    def drain_events(self) -> list:
        ev = self.track.drain_events()
        if self._events:
            ev.extend(self._drain_own())
        return ev

    def state_at(self, t_s: float):
        st = self.track.state_at(t_s)
        if st is None or not self._active:
            return st
        b, pb = self._bias_at(t_s)
        out = FusedTrackState(st.t_s, (st.pos_enu_m[0] - b[0], st.pos_enu_m[1] - b[1],
                                       st.pos_enu_m[2] - b[2]),
                              st.vel_enu_mps, st._p, st.status, st.last_fix_id, st.t_last_fix_s)
        out.bias_enu_m = b
        out.bias_cov_m2 = pb
        out.optical_status = self.optical_status_at(t_s)
        out.optical_since_s = self._lock_since if out.optical_status == OPTICAL_LOCKED else NAN
        return out

    def optical_status_at(self, t_s: float) -> str:
        if not self._active:
            return OPTICAL_NONE
        return OPTICAL_LOCKED if t_s - self._t_last_fused <= self.fusion.lock_timeout_s \
            else OPTICAL_LOST

    # -- bearings ---------------------------------------------------------------
    def update_bearing(self, br: BearingInput, t_now_s: float) -> BearingResult:
        """Gate and fuse one bearing at its capture time; t_now_s: station time now."""
        c = self.bearing_counters
        c["bearings"] += 1
        fp = self.fusion
        t = br.t_capture_s
        d, r, u = br.dir_enu, br.right_enu, br.up_enu
        chk = t + br.sigma_x_rad + br.sigma_y_rad + sum(d) + sum(r) + sum(u)
        if chk - chk != 0.0 or not (br.sigma_x_rad > 0.0 and br.sigma_y_rad > 0.0):
            return self._refuse(br, t_now_s, "nonfinite", NAN, NAN,
                                "non-finite time, direction or sigma (or sigma <= 0)")
        if abs(_dot(d, d) - 1.0) > 1e-6:
            return self._refuse(br, t_now_s, "nonfinite", math.sqrt(_dot(d, d)), 1.0,
                                "direction is not a unit vector")
        if t > t_now_s + fp.max_future_s:
            return self._refuse(br, t_now_s, "future", t - t_now_s, fp.max_future_s,
                                f"capture time {t - t_now_s:.3f} s in the future")
        if t_now_s - t > fp.max_age_s:
            return self._refuse(br, t_now_s, "stale", t_now_s - t, fp.max_age_s,
                                f"captured {t_now_s - t:.3f} s ago (limit {fp.max_age_s:.3f} s)")
        if t < self._t_newest - fp.history_s:
            return self._refuse(br, t_now_s, "stale", self._t_newest - t, fp.history_s,
                                f"{self._t_newest - t:.3f} s older than the newest bearing "
                                f"(history {fp.history_s:.3f} s)")
        if not self.track.has_state:
            return self._refuse(br, t_now_s, "no_track", NAN, NAN, "no GPS track to project from")
        refiltered = 0
        if t >= self._t_newest:
            res = self._process(br)
            self._hist.append([t, br, res[5], res[0]])
            self._t_newest = t
            lim = t - fp.history_s
            while self._hist and self._hist[0][0] < lim:
                self._hist.popleft()
        else:
            res, refiltered = self._insert_and_refilter(br)
            c["out_of_order"] += 1
        accepted, gate, value, limit, d2, _snap, resid = res
        if accepted:
            c["fused"] += 1
            self._n_reject_run = 0
        else:
            c["rejected"] += 1
            c[gate] += 1
            self._n_reject_run += 1
            self._events.append(TrackEvent(
                t_now_s, "bearing_rejected",
                f"bearing {br.bearing_id!r} refused by {gate} gate: {value:.4g} > {limit:.4g}",
                br.bearing_id, gate, value, limit))
            if self._n_reject_run >= fp.reset_after_rejections and self._active:
                self._reset_bias(t_now_s)
        self._advance_optical(t_now_s)
        return BearingResult(accepted, gate, value, limit, d2, resid, refiltered,
                             self._drain_own() + self.track.drain_events())

    # -- internals ----------------------------------------------------------------
    def set_bias_estimate(self, t_s: float, bias_enu_m, var_m2: float = 1e-4) -> None:
        """Replace the bias estimate (anchored at t_s) with a given one of variance
        var_m2 per axis, e.g. the benchmark's oracle floor (the exact GPS track error
        at a cloud's start); the services never call it. Only while active (after a
        bearing was fused); later bearings are fused on top of it."""
        if not self._active:
            return
        b = tuple(float(x) for x in bias_enu_m)
        if not all(math.isfinite(x) for x in b) or not (math.isfinite(t_s) and var_m2 >= 0.0):
            raise ValueError(f"set_bias_estimate({t_s!r}, {bias_enu_m!r}, {var_m2!r}): "
                             "need a finite time, a finite 3-vector and var_m2 >= 0")
        self._b = b
        self._P = [var_m2, 0.0, 0.0, 0.0, var_m2, 0.0, 0.0, 0.0, var_m2]
        self._tb = float(t_s)
        self._hist.clear()

    def _drain_own(self) -> list:
        ev, self._events = self._events, []
        return ev

    def _prior_cov(self) -> list:
        fp = self.fusion
        h, v = fp.bias_sigma_h_m ** 2, fp.bias_sigma_v_m ** 2
        return [h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0, v]

    def _reset_bias(self, t_now_s: float) -> None:
        self.bearing_counters["bias_resets"] += 1
        self._events.append(TrackEvent(
            t_now_s, "bias_reset",
            f"{self._n_reject_run} bearings refused in a row: GPS bias estimate "
            f"({self._b[0]:.2f}, {self._b[1]:.2f}, {self._b[2]:.2f}) m reset to its prior",
            gate="mahalanobis", value=float(self._n_reject_run),
            limit=float(self.fusion.reset_after_rejections)))
        self._b = (0.0, 0.0, 0.0)
        self._P = self._prior_cov()
        self._n_reject_run = 0
        self._hist.clear()

    def _advance_optical(self, t_now_s: float) -> None:
        st = self.optical_status_at(t_now_s)
        if st != self._optical:
            self._events.append(TrackEvent(
                t_now_s, "optical", f"optical {self._optical} -> {st}",
                status_from=self._optical, status_to=st))
            self._optical = st

    def _phis(self, dt: float) -> tuple:
        fp = self.fusion
        ph = math.exp(-dt / fp.bias_tau_h_s)
        pv = math.exp(-dt / fp.bias_tau_v_s)
        return ph, ph, pv

    def _bias_at(self, t_s: float) -> tuple:
        """The bias and its covariance predicted to t_s (forward only; before the
        anchor the anchor's values)."""
        dt = t_s - self._tb
        if not dt > 0.0:
            return self._b, tuple(self._P)
        return self._predicted(dt)

    def _predicted(self, dt: float) -> tuple:
        fp = self.fusion
        phi = self._phis(dt)
        b = (self._b[0] * phi[0], self._b[1] * phi[1], self._b[2] * phi[2])
        P = self._P
        sig2 = (fp.bias_sigma_h_m ** 2, fp.bias_sigma_h_m ** 2, fp.bias_sigma_v_m ** 2)
        qw = fp.q_wander_m2_s * dt
        out = [0.0] * 9
        for i in range(3):
            for j in range(3):
                out[3 * i + j] = phi[i] * phi[j] * P[3 * i + j]
            out[4 * i] += sig2[i] * (1.0 - phi[i] * phi[i]) + qw
        return b, tuple(out)

    def _snapshot(self):
        return (self._active, self._tb, self._b, tuple(self._P), self._t_last_fused,
                self._lock_since)

    def _restore(self, s) -> None:
        (self._active, self._tb, self._b, P, self._t_last_fused, self._lock_since) = s
        self._P = list(P)

    def _insert_and_refilter(self, br):
        hist = self._hist
        t = br.t_capture_s
        j = 0
        n = len(hist)
        while j < n and hist[j][0] <= t:
            j += 1
        self._restore(hist[j][2])
        res = self._process(br)
        hist.insert(j, [t, br, res[5], res[0]])
        refiltered = 0
        for k in range(j + 1, n + 1):
            h = hist[k]
            h[2] = self._snapshot()
            r2 = self._process(h[1])
            h[3] = r2[0]
            refiltered += 1
        return res, refiltered

    def _process(self, br):
        """Gate and fuse one bearing at its capture time.

        Returns (accepted, gate, value, limit, d2, snapshot_before, residual)."""
        snap = self._snapshot()
        fp = self.fusion
        t = br.t_capture_s
        st = self.track.state_at(t)
        # the bias predicted to the capture time
        if self._tb == self._tb and t > self._tb:
            b, P = self._predicted(t - self._tb)
        else:
            b, P = self._b, tuple(self._P)
        pv = fp.pivot_e_m, fp.pivot_n_m, fp.pivot_u_m
        x = st.pos_enu_m
        los = (x[0] - b[0] - pv[0], x[1] - b[1] - pv[1], x[2] - b[2] - pv[2])
        rng = math.sqrt(_dot(los, los))
        if rng < 1.0:
            return (False, "no_track", rng, 1.0, NAN, snap, (NAN, NAN))
        w = (los[0] / rng, los[1] / rng, los[2] / rng)
        r_ax, u_ax = br.right_enu, br.up_enu
        # h(b) = [r . w, u . w]; innovation y = 0 - h
        y = (-_dot(r_ax, w), -_dot(u_ax, w))
        # Jacobian of h wrt b: -(1/rng) (a - (a.w) w) for each axis a
        hr = tuple(-(r_ax[i] - _dot(r_ax, w) * w[i]) / rng for i in range(3))
        hu = tuple(-(u_ax[i] - _dot(u_ax, w) * w[i]) / rng for i in range(3))
        H = (hr, hu)
        # measurement noise: the detector's sigma (floored) + the GPS track's
        # own position covariance across the line of sight (H_x = -H_b)
        sx = max(br.sigma_x_rad, fp.sigma_min_rad)
        sy = max(br.sigma_y_rad, fp.sigma_min_rad)
        pt = st._p
        dpt = (pt[0], pt[3], pt[6])   # per-axis position variances of the GPS track
        R = [[sx * sx, 0.0], [0.0, sy * sy]]
        for a in range(2):
            for c in range(2):
                R[a][c] += sum(H[a][i] * H[c][i] * dpt[i] for i in range(3))
        # S = H P H' + R
        PH = [[sum(P[3 * i + k] * H[a][k] for k in range(3)) for a in range(2)] for i in range(3)]
        S = [[sum(H[a][i] * PH[i][c] for i in range(3)) + R[a][c] for c in range(2)]
             for a in range(2)]
        det = S[0][0] * S[1][1] - S[0][1] * S[1][0]
        if not det > 0.0:
            return (False, "nonfinite", det, NAN, NAN, snap, y)
        Si = [[S[1][1] / det, -S[0][1] / det], [-S[1][0] / det, S[0][0] / det]]
        d2 = (y[0] * (Si[0][0] * y[0] + Si[0][1] * y[1]) + y[1] * (Si[1][0] * y[0] + Si[1][1] * y[1]))
        if d2 > fp.bearing_d2_max:
            return (False, "mahalanobis", d2, fp.bearing_d2_max, d2, snap, y)
        # K = P H' S^-1 (3x2)
        K = [[PH[i][0] * Si[0][c] + PH[i][1] * Si[1][c] for c in range(2)] for i in range(3)]
        nb = tuple(b[i] + K[i][0] * y[0] + K[i][1] * y[1] for i in range(3))
        # Joseph form: (I - K H) P (I - K H)' + K R K'
        IKH = [[(1.0 if i == j else 0.0) - K[i][0] * H[0][j] - K[i][1] * H[1][j] for j in range(3)]
               for i in range(3)]
        A = [[sum(IKH[i][k] * P[3 * k + j] for k in range(3)) for j in range(3)] for i in range(3)]
        nP = [0.0] * 9
        for i in range(3):
            for j in range(3):
                v = sum(A[i][k] * IKH[j][k] for k in range(3))
                v += sum(K[i][a] * R[a][c] * K[j][c] for a in range(2) for c in range(2))
                nP[3 * i + j] = v
        for i in range(3):   # symmetric
            for j in range(i + 1, 3):
                m = 0.5 * (nP[3 * i + j] + nP[3 * j + i])
                nP[3 * i + j] = nP[3 * j + i] = m
        self._b = nb
        self._P = nP
        self._tb = t
        if not self._active or t - self._t_last_fused > fp.lock_timeout_s:
            self._lock_since = t
        self._active = True
        if t > self._t_last_fused:
            self._t_last_fused = t
        return (True, "", NAN, NAN, d2, snap, y)

    def _refuse(self, br, t_now_s, gate, value, limit, msg) -> BearingResult:
        c = self.bearing_counters
        c["rejected"] += 1
        c[gate] += 1
        self._events.append(TrackEvent(t_now_s, "bearing_rejected",
                                       f"bearing {br.bearing_id!r}: {msg}", br.bearing_id, gate,
                                       value, limit))
        if self._active:
            self._advance_optical(t_now_s)
        return BearingResult(False, gate, value, limit, NAN, (NAN, NAN), 0,
                             self._drain_own() + self.track.drain_events())
