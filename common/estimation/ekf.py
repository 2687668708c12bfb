"""Ground-station track filter: a 6-state constant-velocity Kalman filter (pure core).

Frame and units: ENU at the ground station (x east, y north, z up), metres,
metres per second, seconds on one station clock (`t_s`, float seconds; the
service converts `t_*_ns` and GPS time onto it). Docs:
docs/estimation-and-pointing.md.

State ``x = [e, n, u, ve, vn, vu]``; model: constant velocity driven by
white acceleration with spectral density ``q`` (m^2/s^3), horizontal ``q_h``
for east/north and vertical ``q_v`` for up. Discretisation is Van Loan's
(``van_loan_discretise``); for this model it has the closed form

    F = [[1, dt], [0, 1]],  Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]   per axis,

which ``tests/test_estimation.py`` checks against ``scipy.linalg.expm``.

Decoupling (exact, not an approximation). With F, Q block-diagonal per axis,
an initial covariance with no cross-axis terms and a diagonal measurement
noise R (position and velocity, per axis), no step ever creates a cross-axis
covariance, so the 6-state filter *is* three independent 2-state filters
[p, v]. The innovation covariance of the 3-D position innovation,
S = P_pos + R_pos, is then diagonal, so the joint Mahalanobis distance
y' S^-1 y equals the sum of the per-axis terms y_i^2 / S_ii. R is diagonal
in ENU by construction: hAcc gives one sigma for east and north (NAV-PVT
reports no east/north correlation), vAcc one for up; the < 0.2 deg rotation
between the beacon's local frame and the site's ENU within 20 km is
neglected. The test suite compares this filter with a general joint 6x6
filter on random inputs to 1e-9.

Gates, in order, before each GPS update (each rejection names the gate and
reports the measured value and the limit):
  ``nonfinite``    a non-finite time, position or velocity;
  ``future``       sample time later than t_now + max_future_s;
  ``range``        fix farther than range_max_m from the site (value: m);
  ``accel``        implied acceleration |v_fix - v_ref| / dt over
                   accel_max_mps2 (value: m/s^2); v_ref is the measured
                   velocity of the last accepted fix, dt the sample-time
                   interval to it (floored at accel_min_dt_s). Evaluated
                   when both fixes carry a velocity (a position-implied
                   velocity at 10 Hz is far too noisy for a 5 g test:
                   2 m noise over 0.1 s is 28 m/s); position-only fixes rely
                   on the Mahalanobis gate;
  ``mahalanobis``  d^2 of the 3-D position innovation over
                   mahalanobis_d2_max (value: d^2).
Timing checks (the fix is not fused): ``stale`` (older than the history),
``repeated`` (same GPS time as a fix already seen).

Measurement time: every fix is fused at its own sample time. The filter
keeps the posterior at the newest fused fix (the *anchor*); prediction to
any later time is a pure function of it (the CV model's Van Loan
discretisation composes exactly, so one step of 0.3 s equals thirty of
10 ms). A fix older than the newest fix already processed (out of order)
but within ``history_s`` is inserted in time order and the later fixes are
re-filtered from a stored snapshot, gates included, so the result is the
one an in-order run would give.

Track status (a function of the newest accepted fix's sample time and the
station clock): ``initialising`` until init_fixes accepted fixes,
``tracking``, ``coasting`` after coast_after_s without an accepted fix,
``lost`` after lost_after_s. A fix more than lost_after_s (but at most
outage_memory_s) after the previous accepted one is gated against the
prediction over the gap and, if it agrees, fused as an ordinary update
(velocity and acceleration kept, ``tracking`` at once, event
``reacquired``); if it disagrees the track restarts from it one fix short
of init_fixes (``tracking`` from the second fix). After a reacquisition whose
fix agreed within reacquire_cov_d2_max, once reacquire_cov_fixes fixes with a
velocity are fused, the position covariance returns to the anchor's before
the gap (`_reacquiring`: the fixes share their slowly varying GPS error).
Beyond outage_memory_s
(or with it 0) the fix re-initialises the track; so does a gate rejection
while initialising (a bad first fix must not lock the track out).

No I/O, no wall clock, no threads.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from common.params import ParamRange, coerce_param, declared, param, replace_param, validate_params  # noqa: F401

G0_MPS2 = 9.80665
NAN = float("nan")

# -- parameter tables ----------------------------------------------------


# ParamRange, coerce_param, validate_params, replace_param: common/params.py


# -- configuration ---------------------------------------------------------


@declared
@dataclass(frozen=True)
class EstimatorParams:
    """Configuration of `TrackFilter`: every field live, declared with its range and unit."""

    q_accel_h_m2_s3: float = param(1.0, 1e-4, 1e3, "m^2/s^3",
        "white-acceleration spectral density, east and north", live=True)
    q_accel_v_m2_s3: float = param(0.5, 1e-4, 1e3, "m^2/s^3",
        "white-acceleration spectral density, up", live=True)
    r_pos_h_m2: float = param(4.0, 1e-2, 1e4, "m^2",
        "position variance per horizontal axis at HDOP <= hdop_threshold", live=True)
    r_pos_v_m2: float = param(16.0, 1e-2, 1e4, "m^2",
        "vertical position variance at HDOP <= hdop_threshold", live=True)
    r_vel_h_m2_s2: float = param(0.04, 1e-4, 1e2, "m^2/s^2",
        "velocity variance per horizontal axis", live=True)
    r_vel_v_m2_s2: float = param(0.09, 1e-4, 1e2, "m^2/s^2",
        "vertical velocity variance", live=True)
    hdop_threshold: float = param(2.0, 0.5, 20.0, "",
        "HDOP above which position R is inflated", live=True)
    hdop_exponent: float = param(2.0, 0.0, 3.0, "",
        "R scale = (hdop / hdop_threshold) ** hdop_exponent above the threshold", live=True)
    use_reported_accuracy: bool = param(True, 0, 1, "",
        "use h_acc/v_acc/s_acc from the fix when present", "bool", live=True)
    r_pos_min_m2: float = param(0.25, 1e-4, 1e2, "m^2",
        "floor on position variance from reported accuracy", live=True)
    r_vel_min_m2_s2: float = param(0.0025, 1e-6, 1e1, "m^2/s^2",
        "floor on velocity variance from reported accuracy", live=True)
    mahalanobis_d2_max: float = param(14.16, 1.0, 1e4, "",
        "position-innovation gate, chi-squared 3 dof (14.16 = 3-sigma equivalent)", live=True)
    accel_max_mps2: float = param(5.0 * G0_MPS2, 1.0, 1e3, "m/s^2",
        "acceleration plausibility gate", live=True)
    accel_min_dt_s: float = param(0.05, 1e-3, 1.0, "s",
        "floor on the interval in the acceleration gate", live=True)
    range_max_m: float = param(20_000.0, 1e2, 1e6, "m",
        "range gate: fixes farther from the site are refused", live=True)
    init_fixes: int = param(3, 1, 100, "fixes",
        "accepted fixes before the status becomes tracking", "int", live=True)
    init_vel_var_m2_s2: float = param(100.0, 1e-2, 1e5, "m^2/s^2",
        "initial velocity variance when the first fix has no velocity", live=True)
    coast_after_s: float = param(0.5, 0.05, 60.0, "s",
        "no accepted fix for this long -> coasting", live=True)
    lost_after_s: float = param(5.0, 0.1, 600.0, "s",
        "no accepted fix for this long -> lost (the next fix is gated against the prediction, outage_memory_s)", live=True)
    history_s: float = param(2.0, 0.0, 30.0, "s",
        "how far back a late fix is still fused (re-filtered)", live=True)
    max_future_s: float = param(0.2, 0.0, 10.0, "s",
        "a fix stamped later than t_now by more than this is refused", live=True)
    repeat_tol_s: float = param(0.0005, 0.0, 0.05, "s",
        "GPS sample times this close are the same fix (repeated)", live=True)
    accel_tau_s: float = param(0.7, 0.0, 10.0, "s",
        "time constant of the horizontal acceleration estimate from the fused velocities (0 = constant-velocity prediction)", live=True)  # tracking benchmark: manoeuvre-aware prediction through link gaps
    accel_horizon_s: float = param(2.0, 0.0, 10.0, "s",
        "a prediction applies the estimated acceleration for at most this long, then turns (turn_horizon_s) or goes on at constant velocity", live=True)
    turn_horizon_s: float = param(10.0, 0.0, 60.0, "s",
        "past accel_horizon_s a prediction of a steady turn (turn_steady_rel) turns at the estimated turn rate (the acceleration across the velocity) until this long after the last fix, then goes on straight; <= accel_horizon_s: straight at once", live=True)  # outages (issue 27): docs/tracking-benchmark.md 4b
    turn_steady_tau_s: float = param(3.0, 0.1, 60.0, "s",
        "time constant of the slow average of the turn rate that the steadiness test compares the turn rate with", live=True)
    turn_steady_rel: float = param(0.2, 0.0, 1e9, "",
        "the prediction turns (turn_horizon_s) only while the turn rate is within this fraction of its slow average (turn_steady_tau_s): a steady turn (a loiter circle), not one that is changing (a figure-8's reversal); 1e9: any turn", live=True)
    turn_q_scale: float = param(0.1, 0.0, 1.0, "",
        "while a prediction turns (accel_horizon_s to turn_horizon_s after the last fix, a steady turn) its covariance grows with the process noise times this: the turn explains the acceleration the constant-velocity noise stands for, so the fixes after a gap do not pull the track off what it had learnt", live=True)
    outage_memory_s: float = param(30.0, 0.0, 600.0, "s",
        "a fix up to this long after the previous accepted one (and more than lost_after_s) is gated against the prediction and fused, keeping velocity and acceleration, instead of restarting the track; 0 = always restart", live=True)  # outages (issue 27): memory across gaps longer than lost_after_s
    reacquire_cov_fixes: int = param(2, 0, 100, "fixes",
        "after a reacquisition (outage_memory_s) the position covariance returns to the anchor's before the gap once this many fixes with a velocity are fused: they correct the prediction; the fixes after them share their slowly varying GPS error and cannot tell the track more than the fixes before the gap did; 0 = off", "int", live=True)  # outages (issue 27): docs/estimation-and-pointing.md "Memory across an outage"
    reacquire_cov_d2_max: float = param(7.81, 0.0, 1e4, "",
        "the covariance returns (reacquire_cov_fixes) only if the reacquiring fix agreed with the prediction within this d^2 (7.81: chi-squared 3 dof, 95 %): one that agreed only marginally says the prediction was off, and the fixes after it must take that up", live=True)

    def __post_init__(self) -> None:
        if not self.lost_after_s > self.coast_after_s:
            raise ValueError(
                f"lost_after_s={self.lost_after_s!r}: must be greater than "
                f"coast_after_s={self.coast_after_s!r}"
            )


# -- inputs and outputs ------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FixInput:
    """One GPS fix, already in the site's ENU frame.

    t_sample_s: when the fix was true (GPS time mapped to the station clock
    for v2 frames, arrival minus link latency for v1); pos_enu_m: (e, n, u)
    m; vel_enu_mps: (ve, vn, vu) m/s or None; hdop: NaN if unknown;
    h_acc_m / v_acc_m / s_acc_mps: reported 1-sigma accuracies (NaN if the
    frame has none); fix_id: provenance, echoed in the track state;
    gps_time_known: the sample time is a GPS time (v2), so repeats and
    reordering are detectable."""

    t_sample_s: float
    pos_enu_m: tuple
    vel_enu_mps: tuple | None = None
    hdop: float = NAN
    h_acc_m: float = NAN
    v_acc_m: float = NAN
    s_acc_mps: float = NAN
    fix_id: Any = None
    gps_time_known: bool = False


class _FixInputBuilder:
    """A FixInput built with plain slot stores (a frozen dataclass's __init__
    sets each field through object.__setattr__), then made the frozen class:
    the result *is* a FixInput (type, equality, repr, immutability), as
    common/pointing/law.py builds its records. Positional, in field order."""

    __slots__ = FixInput.__slots__

    def __init__(self, t_sample_s, pos_enu_m, vel_enu_mps=None, hdop=NAN, h_acc_m=NAN,
                 v_acc_m=NAN, s_acc_mps=NAN, fix_id=None, gps_time_known=False):
        self.t_sample_s = t_sample_s
        self.pos_enu_m = pos_enu_m
        self.vel_enu_mps = vel_enu_mps
        self.hdop = hdop
        self.h_acc_m = h_acc_m
        self.v_acc_m = v_acc_m
        self.s_acc_mps = s_acc_mps
        self.fix_id = fix_id
        self.gps_time_known = gps_time_known
        self.__class__ = FixInput


new_fix_input = _FixInputBuilder   # new_fix_input(t_sample_s, pos_enu_m, vel_enu_mps, ...)


@dataclass(frozen=True, slots=True)
class TrackEvent:
    """A status transition or a refused/re-ordered fix.

    kind: "status" | "rejected" | "stale" | "repeated" | "out_of_order" |
    "initialised" | "reacquired" | "refilter_changed". t_s: station time it was raised."""

    t_s: float
    kind: str
    message: str
    fix_id: Any = None
    gate: str = ""
    value: float = NAN
    limit: float = NAN
    status_from: str = ""
    status_to: str = ""


@dataclass(slots=True)
class UpdateResult:
    """What `TrackFilter.update_fix` did with one fix.

    gate: "" when fused, else the gate or timing check that refused it
    ("nonfinite", "future", "range", "accel", "mahalanobis", "stale",
    "repeated"; for a re-initialisation while initialising, the gate that
    triggered it, with accepted True). value/limit: the measured value of
    that gate and its limit (d^2, m/s^2, m or s). timing: "in_order",
    "out_of_order", "stale" or "repeated". d2: the Mahalanobis distance
    (NaN if not evaluated). r_pos_m2: the position variances (e, n, u)
    used. events: every event raised during the call (status transitions
    included)."""

    accepted: bool
    gate: str
    value: float
    limit: float
    fix_id: Any
    timing: str
    lateness_s: float
    d2: float
    r_pos_m2: tuple
    reinitialised: bool
    refiltered: int
    events: list


_new = object.__new__


class TrackState:
    """The track at time `t_s`: ENU at the site.

    pos_enu_m (e, n, u) m; vel_enu_mps (ve, vn, vu) m/s; cov: 6x6 row-major
    list over [e, n, u, ve, vn, vu] (m^2, m^2/s, m^2/s^2); cov_pos_m2: its
    3x3 position block; status; last_fix_id: the newest fix fused;
    t_last_fix_s: its sample time; fix_age_s = t_s - t_last_fix_s."""

    __slots__ = ("t_s", "pos_enu_m", "vel_enu_mps", "status", "last_fix_id", "t_last_fix_s",
                 "_p")

    # the optical part (common/estimation/fusion.py FusedTrackState); a GPS-only
    # track has none
    optical_status = "none"
    optical_since_s = NAN
    bias_enu_m = (0.0, 0.0, 0.0)
    bias_cov_m2 = (0.0,) * 9

    def __init__(self, t_s, pos, vel, p9, status, last_fix_id, t_last_fix_s):
        self.t_s = t_s
        self.pos_enu_m = pos
        self.vel_enu_mps = vel
        self._p = p9
        self.status = status
        self.last_fix_id = last_fix_id
        self.t_last_fix_s = t_last_fix_s

    @property
    def fix_age_s(self) -> float:
        return self.t_s - self.t_last_fix_s

    @property
    def var_axes(self) -> tuple:
        """Per-axis (pp, pv, vv) covariance triples (e, n, u), flat 9-tuple."""
        return self._p

    @property
    def cov(self) -> list:
        """6x6 row-major covariance over [e, n, u, ve, vn, vu]."""
        ae, be, de, an, bn, dn, au, bu, du = self._p     # per axis (pp, pv, vv)
        z = 0.0
        return [ae, z, z, be, z, z,
                z, an, z, z, bn, z,
                z, z, au, z, z, bu,
                be, z, z, de, z, z,
                z, bn, z, z, dn, z,
                z, z, bu, z, z, du]

    @property
    def cov_pos_m2(self) -> list:
        """3x3 row-major position covariance, m^2."""
        p = self._p
        return [p[0], 0.0, 0.0, 0.0, p[3], 0.0, 0.0, 0.0, p[6]]

    def __repr__(self) -> str:
        return (f"TrackState(t_s={self.t_s:.3f}, pos_enu_m={self.pos_enu_m}, "
                f"vel_enu_mps={self.vel_enu_mps}, status={self.status!r}, "
                f"last_fix_id={self.last_fix_id!r})")


# -- process noise ----------------------------------------------------------


def cv_process_noise(q: float, dt_s: float) -> tuple:
    """Closed-form Van Loan Q of one CV axis: (q11 m^2, q12 m^2/s, q22 m^2/s^2)."""
    dt2 = dt_s * dt_s
    return (q * dt2 * dt_s / 3.0, q * dt2 / 2.0, q * dt_s)


def van_loan_discretise(a_mat, g_mat, qc_mat, dt_s: float):
    """Van Loan (1978): discretise x' = A x + G w, E[w w'] = Qc delta(t).

    Returns (F, Q) as numpy arrays: F = exp(A dt), Q = int_0^dt e^{A s} G Qc G' e^{A' s} ds,
    from one matrix exponential of [[-A, G Qc G'], [0, A']] dt."""
    import numpy as np
    from scipy.linalg import expm

    a = np.asarray(a_mat, dtype=float)
    g = np.asarray(g_mat, dtype=float)
    qc = np.asarray(qc_mat, dtype=float)
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = g @ qc @ g.T
    m[n:, n:] = a.T
    e = expm(m * dt_s)
    f = e[n:, n:].T
    q = f @ e[:n, n:]
    return f, q


# -- the filter ----------------------------------------------------------------

STATUS_INITIALISING = "initialising"
STATUS_TRACKING = "tracking"
STATUS_COASTING = "coasting"
STATUS_LOST = "lost"

_EMPTY_R = (NAN, NAN, NAN)


class TrackFilter:
    """The ground EKF with gates, measurement-time handling and track status.

    Usage (one station clock, float seconds)::

        f = TrackFilter(EstimatorParams())
        res = f.update_fix(FixInput(t_sample_s=..., pos_enu_m=..., ...), t_now_s)
        state = f.predict_to(t_now_s)      # TrackState, or None before any fix
        for ev in f.drain_events(): ...    # status transitions seen by predict_to

    Every event is delivered exactly once: in the `UpdateResult` of the call
    that raised it, or by `drain_events()` for those raised by `predict_to`.
    """

    def __init__(self, params: EstimatorParams | None = None):
        self.params = params or EstimatorParams()
        self._apply_params()
        # measurement chain (a function of the fixes in sample-time order)
        self._has = False
        self._t = NAN          # anchor time: sample time of the newest accepted fix
        self._x = (0.0,) * 6   # (pe, ve, pn, vn, pu, vu)
        self._P = (0.0,) * 9   # (pp, pv, vv) per axis e, n, u
        self._ref_v = None     # measured velocity of the newest accepted fix, or None
        self._acc = (0.0, 0.0)  # horizontal acceleration estimate (e, n), m/s^2 (accel_tau_s > 0)
        self._wbar = NAN       # slow average of the turn rate, rad/s (turn_steady_tau_s)
        self._n_acc = 0        # accepted fixes since (re)initialisation
        # a reacquisition under way (reacquire_cov_fixes): the anchor's covariance before
        # the gap and the fixes with a velocity fused since (None, 0: none under way)
        self._gap_P = None
        self._gap_n = 0
        self._last_id = None
        # history of processed fixes: [t_sample, fix, snapshot_before, accepted]
        self._hist: deque = deque()
        self._t_newest = -math.inf
        # station clock and reported status
        self._t_now = -math.inf
        self._status = STATUS_INITIALISING
        self._events: list = []
        self.counters = {"fixes": 0, "accepted": 0, "rejected": 0, "stale": 0,
                         "repeated": 0, "out_of_order": 0, "initialised": 0, "reacquired": 0}

    # -- configuration ---------------------------------------------------
    def set_params(self, params: EstimatorParams) -> None:
        """Apply new parameters at once (live tuning). The state is kept."""
        self.params = params
        self._apply_params()

    def _apply_params(self) -> None:
        p = self.params
        self._qh = p.q_accel_h_m2_s3
        self._qv = p.q_accel_v_m2_s3
        self._d2max = p.mahalanobis_d2_max
        self._amax = p.accel_max_mps2
        self._amin_dt = p.accel_min_dt_s
        self._rmax2 = p.range_max_m * p.range_max_m
        self._lost = p.lost_after_s
        self._coast = p.coast_after_s
        self._ninit = p.init_fixes
        self._hist_s = p.history_s
        self._use_acc = p.use_reported_accuracy
        self._hdop_thr = p.hdop_threshold
        self._atau = p.accel_tau_s
        self._ahor = p.accel_horizon_s
        self._thor = p.turn_horizon_s
        self._wtau = p.turn_steady_tau_s
        self._wrel = p.turn_steady_rel
        self._tq = p.turn_q_scale
        self._memory_s = p.outage_memory_s if p.outage_memory_s > p.lost_after_s else 0.0
        self._rcf = p.reacquire_cov_fixes
        self._rcd2 = p.reacquire_cov_d2_max

    # -- public API --------------------------------------------------------
    @property
    def status(self) -> str:
        """The status last reported (as of the latest t_now seen)."""
        return self._status

    @property
    def has_state(self) -> bool:
        return self._has

    @property
    def last_fix_id(self):
        return self._last_id

    def drain_events(self) -> list:
        """Events raised since the last drain (status transitions from predict_to)."""
        ev, self._events = self._events, []
        return ev

    def status_at(self, t_s: float) -> str:
        """Track status at station time t_s (no side effects)."""
        if not self._has:
            return STATUS_INITIALISING
        age = t_s - self._t
        if age > self._lost:
            return STATUS_LOST
        if self._n_acc < self._ninit:
            return STATUS_INITIALISING
        if age > self._coast:
            return STATUS_COASTING
        return STATUS_TRACKING

    def state_at(self, t_s: float) -> TrackState | None:
        """The track predicted to t_s, without changing the filter.

        For t_s before the newest fused fix (possible only for a fix stamped
        up to max_future_s after t_now) the mean is extrapolated backwards and
        the covariance grown by Q(|dt|), a conservative choice."""
        if not self._has:
            return None
        dt = t_s - self._t
        adt = dt if dt >= 0.0 else -dt
        x = self._x
        pe, ve, pn, vn, pu, vu = x
        P = self._P
        dt2 = adt * adt
        c1 = dt2 * adt / 3.0
        c2 = dt2 * 0.5
        qh, qv = self._qh, self._qv
        a, b, d = P[0], P[1], P[2]
        bd = b + d * dt
        p0 = a + (b + bd) * dt + qh * c1
        p1 = bd + qh * c2
        p2 = d + qh * adt
        a, b, d = P[3], P[4], P[5]
        bd = b + d * dt
        p3 = a + (b + bd) * dt + qh * c1
        p4 = bd + qh * c2
        p5 = d + qh * adt
        a, b, d = P[6], P[7], P[8]
        bd = b + d * dt
        p6 = a + (b + bd) * dt + qv * c1
        p7 = bd + qv * c2
        p8 = d + qv * adt
        # status_at(t_s), inline (this runs at the pointing rate)
        if dt > self._lost:
            status = STATUS_LOST
        elif self._n_acc < self._ninit:
            status = STATUS_INITIALISING
        elif dt > self._coast:
            status = STATUS_COASTING
        else:
            status = STATUS_TRACKING
        if self._atau > 0.0 and dt > 0.0:
            # manoeuvre-aware mean: the estimated acceleration over at most the horizon
            h = dt if dt < self._ahor else self._ahor
            if dt > h and self._thor > h:
                pe, ve, pn, vn = self._turn_mean(pe, ve, pn, vn, dt, h)
                if self._tq != 1.0 and self._turn_rate() != 0.0:
                    p0, p1, p2, p3, p4, p5, p6, p7, p8 = self._turn_cov(dt, h)
                return TrackState(t_s, (pe, pn, pu + vu * dt), (ve, vn, vu),
                                  (p0, p1, p2, p3, p4, p5, p6, p7, p8), status,
                                  self._last_id, self._t)
            ae, an = self._acc
            kp = h * (dt - 0.5 * h)
            return TrackState(t_s, (pe + ve * dt + ae * kp, pn + vn * dt + an * kp, pu + vu * dt),
                              (ve + ae * h, vn + an * h, vu),
                              (p0, p1, p2, p3, p4, p5, p6, p7, p8), status,
                              self._last_id, self._t)
        return TrackState(t_s, (pe + ve * dt, pn + vn * dt, pu + vu * dt), (ve, vn, vu),
                          (p0, p1, p2, p3, p4, p5, p6, p7, p8), status,
                          self._last_id, self._t)

    def _turn_rate(self) -> float:
        """The anchor's turn rate w = (v x a) / |v|^2 (rad/s) if the turn is steady
        (within turn_steady_rel of its slow average), else 0."""
        x = self._x
        ve, vn = x[1], x[3]
        ae, an = self._acc
        v2 = ve * ve + vn * vn
        w = (ve * an - vn * ae) / v2 if v2 > 1.0 else 0.0   # below 1 m/s: no heading to turn
        d = w - self._wbar
        if not (d if d >= 0.0 else -d) <= self._wrel * (w if w >= 0.0 else -w):
            return 0.0      # not a steady turn (or no average yet): straight on
        return w

    def _turn_cov(self, dt, h) -> tuple:
        """The covariance dt > h after the anchor while the prediction turns: per
        axis, process noise q for h, q * turn_q_scale until turn_horizon_s, q
        after (Q composes: three CV steps). Returns the (pp, pv, vv) 9-tuple (e, n, u)."""
        te = dt if dt < self._thor else self._thor
        out = []
        P = self._P
        for i, q in ((0, self._qh), (3, self._qh), (6, self._qv)):
            a, b, d = P[i], P[i + 1], P[i + 2]
            for tau, qq in ((h, q), (te - h, q * self._tq), (dt - te, q)):
                if tau > 0.0:
                    t2 = tau * tau
                    a = a + 2.0 * b * tau + d * t2 + qq * t2 * tau / 3.0
                    b = b + d * tau + qq * t2 * 0.5
                    d = d + qq * tau
            out += (a, b, d)
        return tuple(out)

    def _turn_mean(self, pe, ve, pn, vn, dt, h) -> tuple:
        """The horizontal mean dt after the anchor (dt > h = accel_horizon_s).

        Without a steady turn: the estimated acceleration for h, then straight
        on (the same mean as without turn_horizon_s). With one (the turn rate
        w = (v x a) / |v|^2, the acceleration's component across the velocity,
        within turn_steady_rel of its slow average): a coordinated turn from
        the anchor, its velocity rotating at w at its own speed until
        turn_horizon_s, then straight on; blended from the straight-on mean at
        h into the turn over the next h (weight (dt - h) / h), so position and
        velocity are continuous in dt and a fix just past h (a 2.1 s gap) sees
        nearly the mean it saw before. A steady circle is predicted near the
        circle, where a straight line leaves it (a 20 m/s, 100 m loiter
        around the site: 33 deg off after 10 s straight on). Continuing the
        acceleration mean at h into the turn instead (its speed at h 5-10 %
        high: a rotating acceleration extrapolated in a straight line, and the
        low-passed acceleration lags the turn) was 11 m off the circle after
        5 s and 24 m after 10 s, the turn from the anchor 2.7 m and 5 m (the
        anchor's own GPS error ~2.3 m). Returns (pe, ve, pn, vn)."""
        ae, an = self._acc
        w = self._turn_rate()
        # the acceleration for h, then straight on
        r = dt - h
        veh = ve + ae * h
        vnh = vn + an * h
        po_e = pe + ve * h + 0.5 * ae * h * h + veh * r
        po_n = pn + vn * h + 0.5 * an * h * h + vnh * r
        if w == 0.0:
            return po_e, veh, po_n, vnh
        # the coordinated turn from the anchor, until turn_horizon_s
        te = dt if dt < self._thor else self._thor
        wt = w * te
        c, sn = math.cos(wt), math.sin(wt)
        ks, kc = sn / w, (1.0 - c) / w
        vc_e = c * ve - sn * vn
        vc_n = sn * ve + c * vn
        rest = dt - te
        pc_e = pe + ks * ve - kc * vn + vc_e * rest
        pc_n = pn + ks * vn + kc * ve + vc_n * rest
        b = r / h if h > 0.0 and r < h else 1.0
        return (po_e + b * (pc_e - po_e), veh + b * (vc_e - veh),
                po_n + b * (pc_n - po_n), vnh + b * (vc_n - vnh))

    def predict_to(self, t_s: float) -> TrackState | None:
        """Advance the station clock to t_s and return the predicted track.

        Status transitions found are queued for `drain_events()`. The
        posterior anchor is not moved: prediction from it is exact at any
        horizon, and keeping it lets a fix measured before t_s still be
        fused at its own time."""
        self._advance_clock(t_s)
        return self.state_at(t_s)

    def update_fix(self, fix: FixInput, t_now_s: float) -> UpdateResult:
        """Gate and fuse one fix at its sample time; t_now_s is the station time now."""
        self.counters["fixes"] += 1
        t = fix.t_sample_s
        pos = fix.pos_enu_m
        vel = fix.vel_enu_mps
        chk = t + pos[0] + pos[1] + pos[2]
        if vel is not None:
            chk += vel[0] + vel[1] + vel[2]
        if chk - chk != 0.0:  # NaN or inf somewhere
            return self._refuse(fix, t_now_s, "nonfinite", NAN, NAN, "in_order",
                                "fix has a non-finite time, position or velocity")
        if t > t_now_s + self.params.max_future_s:
            return self._refuse(fix, t_now_s, "future", t - t_now_s, self.params.max_future_s,
                                "in_order", f"fix time {t - t_now_s:.3f} s in the future")
        tn = self._t_newest
        if t > tn or (t == tn and not fix.gps_time_known):
            if fix.gps_time_known and t - tn <= self.params.repeat_tol_s:
                return self._repeated(fix, t_now_s)
            res = self._process(fix)
            hist = self._hist
            hist.append([t, fix, res[6], res[0]])
            self._t_newest = t
            lim = t - self._hist_s
            while hist[0][0] < lim:
                hist.popleft()
            timing = "in_order"
            refiltered = 0
        else:
            # at or before the newest processed fix
            if t < tn - self._hist_s:
                return self._stale(fix, t_now_s, tn)
            if fix.gps_time_known:
                for h in self._hist:
                    if abs(h[0] - t) <= self.params.repeat_tol_s:
                        return self._repeated(fix, t_now_s)
            if not self._hist:
                return self._stale(fix, t_now_s, tn)
            res, refiltered = self._insert_and_refilter(fix, t_now_s)
            timing = "out_of_order"
            self.counters["out_of_order"] += 1
            self._events.append(TrackEvent(
                t_now_s, "out_of_order",
                f"fix {fix.fix_id!r} {tn - t:.3f} s older than the newest; re-filtered {refiltered}",
                fix.fix_id, value=tn - t))
        accepted, gate, value, limit, d2, r, _snap, reinit = res
        if accepted:
            self.counters["accepted"] += 1
        else:
            self.counters["rejected"] += 1
        if gate:
            if reinit:
                self.counters["initialised"] += 1
                self._events.append(TrackEvent(
                    t_now_s, "initialised",
                    f"fix {fix.fix_id!r}: {gate} {value:.4g} (limit {limit:.4g}) while "
                    f"initialising: track restarted from this fix",
                    fix.fix_id, gate, value, limit))
            else:
                self._events.append(TrackEvent(
                    t_now_s, "rejected",
                    f"fix {fix.fix_id!r} refused by {gate} gate: {value:.4g} > {limit:.4g}",
                    fix.fix_id, gate, value, limit))
        elif reinit:
            self.counters["initialised"] += 1
            msg = (f"track started from fix {fix.fix_id!r}" if value != value else
                   f"track restarted from fix {fix.fix_id!r}: {value:.3f} s since the last "
                   f"accepted fix (lost after {limit:.3f} s)")
            if d2 == d2:
                msg += f"; it disagreed with the prediction (d2 {d2:.4g}, gate {self._d2max:.4g})"
            self._events.append(TrackEvent(t_now_s, "initialised", msg, fix.fix_id, "",
                                           value, limit))
        elif value == value:
            # fused after an outage longer than lost_after_s (outage memory)
            self.counters["reacquired"] += 1
            self._events.append(TrackEvent(
                t_now_s, "reacquired",
                f"track reacquired from fix {fix.fix_id!r} after {value:.3f} s: it agrees with "
                f"the prediction (d2 {d2:.4g} <= {self._d2max:.4g}); velocity and acceleration kept",
                fix.fix_id, "", value, limit))
        self._advance_clock(t_now_s)
        ev, self._events = self._events, []
        # the UpdateResult's slots filled in place (its __init__ is one function
        # more per fix on the chain's path; the same fields in the same order)
        u = _new(UpdateResult)
        u.accepted = accepted
        u.gate = gate
        u.value = value
        u.limit = limit
        u.fix_id = fix.fix_id
        u.timing = timing
        u.lateness_s = t_now_s - t
        u.d2 = d2
        u.r_pos_m2 = r
        u.reinitialised = reinit
        u.refiltered = refiltered
        u.events = ev
        return u

    # -- internals ----------------------------------------------------------
    def _advance_clock(self, t_now_s: float) -> None:
        if t_now_s > self._t_now:
            self._t_now = t_now_s
        st = self.status_at(self._t_now)
        if st != self._status:
            self._events.append(TrackEvent(
                self._t_now, "status", f"track {self._status} -> {st}",
                self._last_id, status_from=self._status, status_to=st))
            self._status = st

    def _refuse(self, fix, t_now_s, gate, value, limit, timing, msg) -> UpdateResult:
        self.counters["rejected"] += 1
        self._events.append(TrackEvent(t_now_s, "rejected", f"fix {fix.fix_id!r}: {msg}",
                                       fix.fix_id, gate, value, limit))
        self._advance_clock(t_now_s)
        ev, self._events = self._events, []
        return UpdateResult(False, gate, value, limit, fix.fix_id, timing,
                            t_now_s - fix.t_sample_s, NAN, _EMPTY_R, False, 0, ev)

    def _stale(self, fix, t_now_s, tn) -> UpdateResult:
        self.counters["stale"] += 1
        age = tn - fix.t_sample_s
        self._events.append(TrackEvent(
            t_now_s, "stale",
            f"fix {fix.fix_id!r} is {age:.3f} s older than the newest fix "
            f"(history {self._hist_s:.3f} s): not fused", fix.fix_id, "stale", age, self._hist_s))
        self._advance_clock(t_now_s)
        ev, self._events = self._events, []
        return UpdateResult(False, "stale", age, self._hist_s, fix.fix_id, "stale",
                            t_now_s - fix.t_sample_s, NAN, _EMPTY_R, False, 0, ev)

    def _repeated(self, fix, t_now_s) -> UpdateResult:
        self.counters["repeated"] += 1
        self._events.append(TrackEvent(
            t_now_s, "repeated",
            f"fix {fix.fix_id!r}: GPS time {fix.t_sample_s:.3f} already seen: not fused",
            fix.fix_id, "repeated", fix.t_sample_s, NAN))
        self._advance_clock(t_now_s)
        ev, self._events = self._events, []
        return UpdateResult(False, "repeated", fix.t_sample_s, NAN, fix.fix_id, "repeated",
                            t_now_s - fix.t_sample_s, NAN, _EMPTY_R, False, 0, ev)

    def _snapshot(self):
        return (self._has, self._t, self._x, self._P, self._ref_v, self._n_acc, self._last_id,
                self._acc, self._wbar, self._gap_P, self._gap_n)

    def _restore(self, s) -> None:
        (self._has, self._t, self._x, self._P, self._ref_v, self._n_acc, self._last_id,
         self._acc, self._wbar, self._gap_P, self._gap_n) = s

    def _insert_and_refilter(self, fix, t_now_s):
        hist = self._hist
        t = fix.t_sample_s
        j = 0
        n = len(hist)
        while j < n and hist[j][0] <= t:
            j += 1
        self._restore(hist[j][2])
        res = self._process(fix)
        hist.insert(j, [t, fix, res[6], res[0]])
        refiltered = 0
        for k in range(j + 1, n + 1):
            h = hist[k]
            h[2] = self._snapshot()
            r2 = self._process(h[1])
            refiltered += 1
            if r2[0] != h[3]:
                f2 = h[1]
                self._events.append(TrackEvent(
                    t_now_s, "refilter_changed",
                    f"fix {f2.fix_id!r} now {'accepted' if r2[0] else 'refused by ' + r2[1]} "
                    f"after re-filtering", f2.fix_id, r2[1], r2[2], r2[3]))
                h[3] = r2[0]
        return res, refiltered

    def _process(self, fix):
        """Gate and fuse one fix at its time against the current chain state.

        Returns (accepted, gate, value, limit, d2, r_pos, snapshot_before, reinit)."""
        snap = (self._has, self._t, self._x, self._P, self._ref_v, self._n_acc, self._last_id,
                self._acc, self._wbar, self._gap_P, self._gap_n)
        t = fix.t_sample_s
        ze, zn, zu = fix.pos_enu_m
        vel = fix.vel_enu_mps
        # measurement noise -------------------------------------------
        ha = fix.h_acc_m
        va = fix.v_acc_m
        if self._use_acc and ha > 0.0 and ha < math.inf:  # NaN compares False
            rh = ha * ha
            if rh < self.params.r_pos_min_m2:
                rh = self.params.r_pos_min_m2
            hset = True
        else:
            hset = False
        if self._use_acc and va > 0.0 and va < math.inf:
            rv = va * va
            if rv < self.params.r_pos_min_m2:
                rv = self.params.r_pos_min_m2
            vset = True
        else:
            vset = False
        if not (hset and vset):
            hd = fix.hdop
            s = 1.0
            if hd > self._hdop_thr:
                s = (hd / self._hdop_thr) ** self.params.hdop_exponent
            if not hset:
                rh = self.params.r_pos_h_m2 * s
            if not vset:
                rv = self.params.r_pos_v_m2 * s
        r = (rh, rh, rv)
        # range gate (state independent) -------------------------------
        rng2 = ze * ze + zn * zn + zu * zu
        if rng2 > self._rmax2:
            return (False, "range", math.sqrt(rng2), self.params.range_max_m, NAN, r, snap, False)
        # velocity noise
        if vel is not None:
            sa = fix.s_acc_mps
            if self._use_acc and sa > 0.0 and sa < math.inf:
                rvh = sa * sa
                if rvh < self.params.r_vel_min_m2_s2:
                    rvh = self.params.r_vel_min_m2_s2
                rvv = rvh
            else:
                rvh = self.params.r_vel_h_m2_s2
                rvv = self.params.r_vel_v_m2_s2
        else:
            rvh = rvv = 0.0
        # (re)initialisation -----------------------------------------------
        if not self._has:
            self._init_from(fix, rh, rv, rvh if vel is not None else 0.0,
                            rvv if vel is not None else 0.0)
            return (True, "", NAN, NAN, NAN, r, snap, True)
        gap = t - self._t
        if gap > self._lost:
            if not gap <= self._memory_s:
                self._init_from(fix, rh, rv, rvh if vel is not None else 0.0,
                                rvv if vel is not None else 0.0)
                return (True, "", gap, self._lost, NAN, r, snap, True)
            # outage memory: gate this fix against the prediction (its covariance
            # grown over the gap) and fuse it if it agrees (below); else restart
            # from it, one fix short of init_fixes
            res = self._fuse(fix, t, r, rh, rv, rvh, rvv, snap, True)
            if res[0] and not res[1]:
                if self._rcf > 0 and vel is not None and res[4] <= self._rcd2:
                    # a reacquisition: after reacquire_cov_fixes fixes the position
                    # covariance returns to the anchor's before the gap (_reacquiring)
                    self._gap_P = snap[3]
                    self._gap_n = 0
                    self._reacquiring()
                return (True, "", gap, self._lost, res[4], r, snap, False)
            self._init_from(fix, rh, rv, rvh if vel is not None else 0.0,
                            rvv if vel is not None else 0.0)
            self._n_acc = self._ninit - 1 if self._ninit > 1 else 1
            return (True, "", gap, self._lost, res[4], r, snap, True)
        return self._fuse(fix, t, r, rh, rv, rvh, rvv, snap, False)

    def _fuse(self, fix, t, r, rh, rv, rvh, rvv, snap, after_outage):
        """Predict to the fix time, gate and update (the chain's in-order step)."""
        ze, zn, zu = fix.pos_enu_m
        vel = fix.vel_enu_mps
        # predict to the fix time ------------------------------------------
        dt = t - self._t
        pe, ve, pn, vn, pu, vu = self._x
        P = self._P
        dt2 = dt * dt
        c1 = dt2 * dt / 3.0
        c2 = dt2 * 0.5
        qh, qv = self._qh, self._qv
        a, b, d = P[0], P[1], P[2]
        bd = b + d * dt
        ae = a + (b + bd) * dt + qh * c1
        be = bd + qh * c2
        de = d + qh * dt
        a, b, d = P[3], P[4], P[5]
        bd = b + d * dt
        an = a + (b + bd) * dt + qh * c1
        bn = bd + qh * c2
        dn = d + qh * dt
        a, b, d = P[6], P[7], P[8]
        bd = b + d * dt
        au = a + (b + bd) * dt + qv * c1
        bu = bd + qv * c2
        du = d + qv * dt
        atau = self._atau
        h = dt if dt < self._ahor else self._ahor
        if atau > 0.0 and dt > h and self._thor > h:
            # a long gap: the prediction turns past the acceleration horizon (state_at)
            ve0, vn0 = ve, vn
            pe, ve, pn, vn = self._turn_mean(pe, ve, pn, vn, dt, h)
            pu += vu * dt
            if self._tq != 1.0 and self._turn_rate() != 0.0:
                ae, be, de, an, bn, dn, au, bu, du = self._turn_cov(dt, h)
        else:
            pe += ve * dt
            pn += vn * dt
            pu += vu * dt
        if atau > 0.0 and not (dt > h and self._thor > h):
            # manoeuvre-aware prediction of the mean (the covariance stays the CV one)
            a_e, a_n = self._acc
            kp = h * (dt - 0.5 * h)
            pe += a_e * kp
            pn += a_n * kp
            ve += a_e * h
            vn += a_n * h
            ve0, vn0 = self._x[1], self._x[3]
        ye = ze - pe
        yn = zn - pn
        yu = zu - pu
        se = ae + rh
        sn = an + rh
        su = au + rv
        d2 = ye * ye / se + yn * yn / sn + yu * yu / su
        # acceleration gate -------------------------------------------------
        rvel = self._ref_v
        if vel is not None and rvel is not None:
            dve = vel[0] - rvel[0]
            dvn = vel[1] - rvel[1]
            dvu = vel[2] - rvel[2]
            acc = math.sqrt(dve * dve + dvn * dvn + dvu * dvu) / (
                dt if dt > self._amin_dt else self._amin_dt)
            if acc > self._amax:
                if after_outage:
                    return (False, "accel", acc, self._amax, d2, r, snap, False)
                return self._reject_or_reinit(fix, "accel", acc, self._amax, d2, r, snap,
                                              rh, rv, rvh, rvv)
        if d2 > self._d2max:
            if after_outage:
                return (False, "mahalanobis", d2, self._d2max, d2, r, snap, False)
            return self._reject_or_reinit(fix, "mahalanobis", d2, self._d2max, d2, r, snap,
                                          rh, rv, rvh if vel is not None else 0.0,
                                          rvv if vel is not None else 0.0)
        # update ---------------------------------------------------------------
        if vel is None:
            # position only: S = a + r (scalar per axis)
            ke, kve = ae / se, be / se
            kn, kvn = an / sn, bn / sn
            ku, kvu = au / su, bu / su
            self._x = (pe + ke * ye, ve + kve * ye, pn + kn * yn, vn + kvn * yn,
                       pu + ku * yu, vu + kvu * yu)
            self._P = (ke * rh, kve * rh, de - kve * be,
                       kn * rh, kvn * rh, dn - kvn * bn,
                       ku * rv, kvu * rv, du - kvu * bu)
            self._ref_v = None
        else:
            # position and velocity: 2x2 S per axis; posterior P = K R.
            zve, zvn, zvu = vel
            # east
            wv = de + rvh
            det = se * wv - be * be
            k11 = (ae * wv - be * be) / det
            k12 = be * rh / det
            k21 = be * rvh / det
            k22 = (de * se - be * be) / det
            yv = zve - ve
            x0 = pe + k11 * ye + k12 * yv
            x1 = ve + k21 * ye + k22 * yv
            q0, q1, q2 = k11 * rh, k12 * rvh, k22 * rvh
            # north
            wv = dn + rvh
            det = sn * wv - bn * bn
            k11 = (an * wv - bn * bn) / det
            k12 = bn * rh / det
            k21 = bn * rvh / det
            k22 = (dn * sn - bn * bn) / det
            yv = zvn - vn
            x2 = pn + k11 * yn + k12 * yv
            x3 = vn + k21 * yn + k22 * yv
            q3, q4, q5 = k11 * rh, k12 * rvh, k22 * rvh
            # up
            wv = du + rvv
            det = su * wv - bu * bu
            k11 = (au * wv - bu * bu) / det
            k12 = bu * rv / det
            k21 = bu * rvv / det
            k22 = (du * su - bu * bu) / det
            yv = zvu - vu
            x4 = pu + k11 * yu + k12 * yv
            x5 = vu + k21 * yu + k22 * yv
            q6, q7, q8 = k11 * rv, k12 * rvv, k22 * rvv
            self._x = (x0, x1, x2, x3, x4, x5)
            self._P = (q0, q1, q2, q3, q4, q5, q6, q7, q8)
            self._ref_v = vel
            if self._gap_P is not None and not after_outage:
                self._reacquiring()
            if atau > 0.0 and dt > 1e-3:
                # acceleration from successive fused velocities, low-passed (tau = accel_tau_s)
                g = dt / (atau + dt)
                a_e, a_n = self._acc
                a_e += g * ((x1 - ve0) / dt - a_e)
                a_n += g * ((x3 - vn0) / dt - a_n)
                amax = self._amax
                m2 = a_e * a_e + a_n * a_n
                if m2 > amax * amax:
                    sc = amax / math.sqrt(m2)
                    a_e, a_n = a_e * sc, a_n * sc
                self._acc = (a_e, a_n)
                # the turn rate's slow average (the turning prediction's steadiness test)
                v2 = x1 * x1 + x3 * x3
                w = (x1 * a_n - x3 * a_e) / v2 if v2 > 1.0 else 0.0
                wb = self._wbar
                self._wbar = w if wb != wb else wb + dt / (self._wtau + dt) * (w - wb)
        self._t = t
        self._n_acc += 1
        self._last_id = fix.fix_id
        return (True, "", NAN, NAN, d2, r, snap, False)

    def _reacquiring(self) -> None:
        """One more fix with a velocity fused after a reacquisition; at
        reacquire_cov_fixes of them the position variance of each axis returns
        to the anchor's before the gap (where it is larger now), its
        position-velocity covariance scaled with it (the same correlation: the
        covariance stays positive definite), the velocity variance kept.

        Why: the GPS error is mostly a slowly varying offset (~2 m, 60-90 s
        correlation), not the white noise the fixes' variance stands for. The
        fixes before the gap had been averaged into the track; after a gap the
        covariance grown over it lets the first fixes correct the prediction,
        but fused as independent they would pull the track onto the GPS offset
        of the moment within a second (what the track without the gap had not
        taken up): on the radio-outage benchmark's figure-8 (seed 4) the height
        1.7 m and the horizontal position 1 m off the track without the outage
        for the 10 s after, +0.49 deg of excess RMS (docs/tracking-benchmark.md
        section 4b)."""
        self._gap_n += 1
        if self._gap_n < self._rcf:
            return
        P0 = self._gap_P
        self._gap_P = None
        P = list(self._P)
        for i in (0, 3, 6):
            if P0[i] < P[i]:
                sc = math.sqrt(P0[i] / P[i])
                P[i] = P0[i]
                P[i + 1] *= sc
        self._P = tuple(P)

    def _reject_or_reinit(self, fix, gate, value, limit, d2, r, snap, rh, rv, rvh, rvv):
        if self._n_acc < self._ninit:
            # still initialising: the earlier fixes are as suspect as this one;
            # restart from the newest rather than lock the track out.
            self._init_from(fix, rh, rv, rvh, rvv)
            return (True, gate, value, limit, d2, r, snap, True)
        return (False, gate, value, limit, d2, r, snap, False)

    def _init_from(self, fix, rh, rv, rvh, rvv) -> None:
        self._acc = (0.0, 0.0)
        self._gap_P = None
        self._gap_n = 0
        self._wbar = NAN
        ze, zn, zu = fix.pos_enu_m
        vel = fix.vel_enu_mps
        if vel is None:
            vv = self.params.init_vel_var_m2_s2
            self._x = (ze, 0.0, zn, 0.0, zu, 0.0)
            self._P = (rh, 0.0, vv, rh, 0.0, vv, rv, 0.0, vv)
            self._ref_v = None
        else:
            self._x = (ze, vel[0], zn, vel[1], zu, vel[2])
            self._P = (rh, 0.0, rvh, rh, 0.0, rvh, rv, 0.0, rvv)
            self._ref_v = vel
        self._has = True
        self._t = fix.t_sample_s
        self._n_acc = 1
        self._last_id = fix.fix_id
