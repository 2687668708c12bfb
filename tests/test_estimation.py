"""Ground track filter (common.estimation.ekf), in simulated time, GIVEN/WHEN/THEN."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.estimation import (
    EstimatorParams,
    FixInput,
    TrackFilter,
    coerce_param,
    cv_process_noise,
    replace_param,
    van_loan_discretise,
)

GPS_DT_S = 0.1


def noisy_fix(t_s, pos, vel, rng, fid, sig_h=2.0, sig_v=4.0, sig_vel=0.2, **kw):
    return FixInput(
        t_sample_s=t_s,
        pos_enu_m=(pos[0] + rng.gauss(0, sig_h), pos[1] + rng.gauss(0, sig_h),
                   pos[2] + rng.gauss(0, sig_v)),
        vel_enu_mps=(vel[0] + rng.gauss(0, sig_vel), vel[1] + rng.gauss(0, sig_vel),
                     vel[2] + rng.gauss(0, sig_vel)),
        fix_id=fid, gps_time_known=True, **{"hdop": 1.0, **kw})


def hover_run(n_fixes=300, pos=(300.0, -200.0, 80.0), seed=1, params=None):
    """A filter fed n_fixes 10 Hz fixes of a hovering target (fix latency 50 ms)."""
    rng = random.Random(seed)
    f = TrackFilter(params or EstimatorParams())
    results = []
    for i in range(n_fixes):
        t = i * GPS_DT_S
        results.append(f.update_fix(noisy_fix(t, pos, (0.0, 0.0, 0.0), rng, i), t + 0.05))
    return f, results, (n_fixes - 1) * GPS_DT_S


def circle_fixes(n, seed=3, radius_m=400.0, speed_mps=25.0, dt_s=GPS_DT_S):
    rng = random.Random(seed)
    w = speed_mps / radius_m
    out = []
    for i in range(n):
        t = 10.0 + i * dt_s
        pos = (radius_m * math.cos(w * t), radius_m * math.sin(w * t), 120.0)
        vel = (-speed_mps * math.sin(w * t), speed_mps * math.cos(w * t), 0.0)
        out.append(noisy_fix(t, pos, vel, rng, i))
    return out


# -- convergence and gates ------------------------------------------------------


def test_converges_on_a_hover():
    # GIVEN a target hovering at a known point and 10 Hz fixes with 2 m / 4 m noise
    truth = (300.0, -200.0, 80.0)
    # WHEN 30 s of fixes are fused
    f, results, t_end = hover_run(300, truth)
    state = f.predict_to(t_end + 0.05)
    # THEN the track sits on the target, is confident, and is tracking
    err_h = math.hypot(state.pos_enu_m[0] - truth[0], state.pos_enu_m[1] - truth[1])
    assert err_h < 1.0
    assert abs(state.pos_enu_m[2] - truth[2]) < 2.0
    # q = 1 m^2/s^3 lets velocity wander ~0.3 m/s per epoch (a manoeuvring
    # aircraft), so the velocity follows its 0.2 m/s-noise measurement closely
    assert max(abs(v) for v in state.vel_enu_mps) < 0.4
    assert state.status == "tracking"
    assert state.cov_pos_m2[0] < 1.0 and state.cov_pos_m2[8] < 4.0
    assert state.last_fix_id == 299
    assert sum(r.accepted for r in results) >= 295
    kinds = [(e.kind, e.status_to) for r in results[:3] for e in r.events]
    assert ("initialised", "") in kinds and ("status", "tracking") in kinds


def test_rejects_a_50m_multipath_jump_by_the_mahalanobis_gate():
    # GIVEN a converged hover track
    truth = (300.0, -200.0, 80.0)
    f, _, t_end = hover_run(100, truth)
    before = f.state_at(t_end)
    # WHEN a fix arrives 50 m east of the target with a plausible velocity
    t = t_end + GPS_DT_S
    jump = FixInput(t, (truth[0] + 50.0, truth[1], truth[2]), (0.0, 0.0, 0.0), hdop=1.0,
                    fix_id="mp", gps_time_known=True)
    res = f.update_fix(jump, t + 0.05)
    # THEN it is refused by the Mahalanobis gate, with its d^2 reported, and the track is unmoved
    assert not res.accepted
    assert res.gate == "mahalanobis"
    assert res.value > 14.16 and res.limit == pytest.approx(14.16)
    assert res.value == pytest.approx(res.d2)
    ev = [e for e in res.events if e.kind == "rejected"]
    assert len(ev) == 1 and ev[0].gate == "mahalanobis" and "mahalanobis" in ev[0].message
    after = f.state_at(t_end)
    assert after.pos_enu_m == before.pos_enu_m
    assert f.last_fix_id != "mp"
    # AND the next good fix is fused again
    ok = f.update_fix(FixInput(t + GPS_DT_S, truth, (0.0, 0.0, 0.0), hdop=1.0, fix_id="ok",
                               gps_time_known=True), t + 0.15)
    assert ok.accepted and f.last_fix_id == "ok"


def test_rejects_an_implausible_acceleration():
    # GIVEN a converged hover track
    f, _, t_end = hover_run(100)
    # WHEN a fix reports a 20 m/s velocity change within 0.1 s (about 20 g)
    t = t_end + GPS_DT_S
    res = f.update_fix(FixInput(t, (300.0, -200.0, 80.0), (20.0, 0.0, 0.0), hdop=1.0,
                                fix_id="a", gps_time_known=True), t + 0.05)
    # THEN the acceleration gate refuses it and reports the implied acceleration
    assert (res.accepted, res.gate) == (False, "accel")
    assert res.value == pytest.approx(200.0, rel=0.05)
    assert res.limit == pytest.approx(5 * 9.80665)


def test_rejects_a_fix_beyond_20_km():
    f, _, t_end = hover_run(20)
    t = t_end + GPS_DT_S
    res = f.update_fix(FixInput(t, (20_000.0, 15_000.0, 100.0), (0.0, 0.0, 0.0), fix_id="far",
                                gps_time_known=True), t + 0.05)
    assert (res.accepted, res.gate) == (False, "range")
    assert res.value == pytest.approx(25_000.2, rel=1e-6)
    assert res.limit == 20_000.0


def test_refuses_non_finite_and_future_fixes():
    f, _, t_end = hover_run(20)
    t = t_end + GPS_DT_S
    nan = FixInput(t, (float("nan"), 0.0, 0.0), None, fix_id="nan")
    assert f.update_fix(nan, t).gate == "nonfinite"
    fut = FixInput(t + 1.0, (300.0, -200.0, 80.0), None, fix_id="fut", gps_time_known=True)
    res = f.update_fix(fut, t)
    assert (res.accepted, res.gate) == (False, "future") and res.value == pytest.approx(1.0)


def test_high_hdop_inflates_the_measurement_noise():
    # GIVEN two identical converged tracks
    truth = (300.0, -200.0, 80.0)
    f_lo, _, t_end = hover_run(100, truth)
    f_hi, _, _ = hover_run(100, truth)
    t = t_end + GPS_DT_S
    before_x = f_lo.state_at(t).pos_enu_m[0]
    off = (before_x + 3.0, truth[1], truth[2])
    # WHEN each receives the same 3 m-off fix, at HDOP 1 and at HDOP 8
    r_lo = f_lo.update_fix(FixInput(t, off, (0, 0, 0), hdop=1.0, fix_id=1, gps_time_known=True), t)
    r_hi = f_hi.update_fix(FixInput(t, off, (0, 0, 0), hdop=8.0, fix_id=1, gps_time_known=True), t)
    # THEN the high-HDOP fix is fused (not rejected) with R inflated by (8/2)^2 and pulls less
    assert r_lo.accepted and r_hi.accepted
    p = EstimatorParams()
    assert r_lo.r_pos_m2 == (p.r_pos_h_m2, p.r_pos_h_m2, p.r_pos_v_m2)
    assert r_hi.r_pos_m2 == pytest.approx((16 * p.r_pos_h_m2, 16 * p.r_pos_h_m2, 16 * p.r_pos_v_m2))
    pull_lo = f_lo.state_at(t).pos_enu_m[0] - before_x
    pull_hi = f_hi.state_at(t).pos_enu_m[0] - before_x
    assert 0 < pull_hi < 0.5 * pull_lo
    # AND reported accuracies, when the frame has them, set R directly
    r_acc = f_lo.update_fix(FixInput(t + 0.1, truth, (0, 0, 0), hdop=8.0, h_acc_m=1.5,
                                     v_acc_m=3.0, fix_id=2, gps_time_known=True), t + 0.1)
    assert r_acc.r_pos_m2 == pytest.approx((2.25, 2.25, 9.0))


# -- measurement time ------------------------------------------------------------


def test_fuses_a_fix_arriving_300ms_late_at_its_gps_time():
    # GIVEN a stream of 10 Hz GPS-time-stamped fixes of a circling target
    fixes = circle_fixes(60)
    ref = TrackFilter()
    for fx in fixes:
        ref.update_fix(fx, fx.t_sample_s + 0.03)
    # WHEN fix 40 arrives 300 ms late, after fixes 41..43
    late = TrackFilter()
    order = list(range(40)) + [41, 42, 43, 40] + list(range(44, 60))
    results = {}
    for i in order:
        fx = fixes[i]
        t_arr = fx.t_sample_s + (0.33 if i == 40 else 0.03)
        results[i] = late.update_fix(fx, t_arr)
    # THEN it is fused at its GPS time, the later fixes are re-filtered, and the
    # result is the in-order run's
    r = results[40]
    assert r.accepted and r.timing == "out_of_order" and r.refiltered == 3
    assert r.lateness_s == pytest.approx(0.33)
    assert any(e.kind == "out_of_order" for e in r.events)
    t_end = fixes[-1].t_sample_s + 0.05
    a, b = ref.state_at(t_end), late.state_at(t_end)
    np.testing.assert_allclose(b.pos_enu_m, a.pos_enu_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.vel_enu_mps, a.vel_enu_mps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.cov, a.cov, rtol=1e-9, atol=1e-12)
    assert b.last_fix_id == a.last_fix_id == 59


def test_a_late_but_newest_fix_is_fused_at_its_sample_time():
    # GIVEN fixes that always arrive 300 ms after they were measured, and the
    # state published at 100 Hz in between
    fixes = circle_fixes(40)
    ref, late = TrackFilter(), TrackFilter()
    for fx in fixes:
        ref.update_fix(fx, fx.t_sample_s)
        for k in range(1, 31):
            late.predict_to(fx.t_sample_s + 0.01 * k)
        res = late.update_fix(fx, fx.t_sample_s + 0.3)
        assert res.timing == "in_order"
    # THEN predicting to "now" never got in the way: same track as zero latency
    t = fixes[-1].t_sample_s + 0.3
    np.testing.assert_allclose(late.state_at(t).pos_enu_m, ref.state_at(t).pos_enu_m, atol=1e-9)


def test_recognises_stale_and_repeated_fixes():
    fixes = circle_fixes(50)
    f = TrackFilter()
    for fx in fixes:
        f.update_fix(fx, fx.t_sample_s + 0.03)
    before = f.state_at(20.0)
    t_now = fixes[-1].t_sample_s + 0.05
    # WHEN the newest fix comes again (same GPS time)
    rep = f.update_fix(fixes[-1], t_now)
    # THEN it is recognised as repeated and not fused
    assert (rep.accepted, rep.gate, rep.timing) == (False, "repeated", "repeated")
    assert rep.events[0].kind == "repeated"
    # AND an old one within the history is also a repeat, not re-fused
    assert f.update_fix(fixes[-5], t_now).gate == "repeated"
    # WHEN a fix older than the 2 s history arrives
    st_ = f.update_fix(fixes[10], t_now)
    # THEN it is stale, with its age reported
    assert (st_.accepted, st_.gate, st_.timing) == (False, "stale", "stale")
    assert st_.value == pytest.approx(fixes[-1].t_sample_s - fixes[10].t_sample_s)
    assert st_.events[0].kind == "stale"
    assert f.state_at(20.0).pos_enu_m == before.pos_enu_m
    assert f.counters["repeated"] == 2 and f.counters["stale"] == 1


def test_coasts_then_declares_lost_then_restarts():
    # GIVEN a tracking filter
    f, _, t_end = hover_run(50)
    assert f.status == "tracking"
    f.drain_events()
    # WHEN fixes stop
    f.predict_to(t_end + 0.45)
    assert f.status == "tracking" and f.drain_events() == []
    s = f.predict_to(t_end + 0.55)
    # THEN it coasts after 0.5 s, still predicting, ...
    assert s.status == "coasting"
    ev = f.drain_events()
    assert [(e.status_from, e.status_to) for e in ev] == [("tracking", "coasting")]
    s = f.predict_to(t_end + 5.05)
    # ... and declares the track lost after 5 s
    assert s.status == "lost"
    assert [(e.status_from, e.status_to) for e in f.drain_events()] == [("coasting", "lost")]
    # WHEN a fix arrives again, far from the old track
    t = t_end + 8.0
    res = f.update_fix(FixInput(t, (900.0, 900.0, 50.0), (1.0, 0.0, 0.0), fix_id="new",
                                gps_time_known=True), t + 0.05)
    # THEN the track restarts from it (initialising), saying how long the gap was
    assert res.accepted and res.reinitialised
    kinds = {e.kind: e for e in res.events}
    assert kinds["initialised"].value == pytest.approx(8.0)
    assert kinds["status"].status_to == "initialising"
    assert f.state_at(t).pos_enu_m == (900.0, 900.0, 50.0)


def test_configurable_timeouts():
    p = EstimatorParams(coast_after_s=0.2, lost_after_s=1.0)
    f, _, t_end = hover_run(20, params=p)
    assert f.predict_to(t_end + 0.25).status == "coasting"
    assert f.predict_to(t_end + 1.05).status == "lost"


def test_a_bad_first_fix_does_not_lock_the_track_out():
    # GIVEN an initial fix 80 m off, then good fixes
    rng = random.Random(5)
    f = TrackFilter()
    f.update_fix(FixInput(0.0, (380.0, -200.0, 80.0), (0, 0, 0), fix_id=0, gps_time_known=True), 0.0)
    res = [f.update_fix(noisy_fix(0.1 * i, (300.0, -200.0, 80.0), (0, 0, 0), rng, i), 0.1 * i)
           for i in range(1, 20)]
    # THEN the gate restarts initialisation instead of refusing everything
    assert res[0].reinitialised and res[0].gate == "mahalanobis"
    assert f.status == "tracking"
    assert abs(f.state_at(1.9).pos_enu_m[0] - 300.0) < 3.0


# -- the model ---------------------------------------------------------------------


@given(q=st.floats(1e-3, 100.0), dt=st.floats(1e-3, 10.0))
@settings(max_examples=40, deadline=None)
def test_cv_process_noise_is_van_loan(q, dt):
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    g = np.array([[0.0], [1.0]])
    f_vl, q_vl = van_loan_discretise(a, g, [[q]], dt)
    q11, q12, q22 = cv_process_noise(q, dt)
    np.testing.assert_allclose(f_vl, [[1.0, dt], [0.0, 1.0]], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q_vl, [[q11, q12], [q12, q22]], rtol=1e-9, atol=1e-15)


def test_van_loan_q_composes_over_split_intervals():
    # Q scales correctly with irregular dt: Q(a+b) = F(b) Q(a) F(b)' + Q(b)
    a_m = np.array([[0.0, 1.0], [0.0, 0.0]])
    g = np.array([[0.0], [1.0]])
    fa, qa = van_loan_discretise(a_m, g, [[2.0]], 0.037)
    fb, qb = van_loan_discretise(a_m, g, [[2.0]], 0.263)
    _, qab = van_loan_discretise(a_m, g, [[2.0]], 0.3)
    np.testing.assert_allclose(fb @ qa @ fb.T + qb, qab, rtol=1e-12)


# -- decoupled == joint ------------------------------------------------------------------


class JointReference:
    """A plain joint 6-state filter with the same gates, matrices throughout.

    State [e, n, u, ve, vn, vu]; F, Q from van_loan_discretise (expm)."""

    def __init__(self, p: EstimatorParams):
        self.p = p
        self.x = None
        self.P = None
        self.t = None
        self.ref_v = None
        self.n_acc = 0
        a = np.zeros((6, 6))
        a[0:3, 3:6] = np.eye(3)
        g = np.zeros((6, 3))
        g[3:6, :] = np.eye(3)
        self.a, self.g = a, g
        self.qc = np.diag([p.q_accel_h_m2_s3, p.q_accel_h_m2_s3, p.q_accel_v_m2_s3])
        self.max_offdiag_s = 0.0

    def r_for(self, fx):
        p = self.p
        s = (fx.hdop / p.hdop_threshold) ** p.hdop_exponent if fx.hdop > p.hdop_threshold else 1.0
        rh = max(fx.h_acc_m ** 2, p.r_pos_min_m2) if fx.h_acc_m > 0 else p.r_pos_h_m2 * s
        rv = max(fx.v_acc_m ** 2, p.r_pos_min_m2) if fx.v_acc_m > 0 else p.r_pos_v_m2 * s
        return rh, rv, p.r_vel_h_m2_s2, p.r_vel_v_m2_s2

    def init(self, fx, rh, rv, rvh, rvv):
        z = np.array(fx.pos_enu_m)
        if fx.vel_enu_mps is None:
            vv = self.p.init_vel_var_m2_s2
            self.x = np.concatenate([z, np.zeros(3)])
            self.P = np.diag([rh, rh, rv, vv, vv, vv])
            self.ref_v = None
        else:
            self.x = np.concatenate([z, fx.vel_enu_mps])
            self.P = np.diag([rh, rh, rv, rvh, rvh, rvv])
            self.ref_v = np.array(fx.vel_enu_mps)
        self.t = fx.t_sample_s
        self.n_acc = 1

    def step(self, fx):
        """Returns (accepted, gate, d2)."""
        p = self.p
        rh, rv, rvh, rvv = self.r_for(fx)
        outage = self.x is not None and fx.t_sample_s - self.t > p.lost_after_s
        memory = outage and p.outage_memory_s > p.lost_after_s and fx.t_sample_s - self.t <= p.outage_memory_s
        if self.x is None or (outage and not memory):
            self.init(fx, rh, rv, rvh, rvv)  # first fix, or the track was lost too long
            return True, "", float("nan")
        dt = fx.t_sample_s - self.t
        f, q = van_loan_discretise(self.a, self.g, self.qc, dt)
        x = f @ self.x
        P = f @ self.P @ f.T + q
        hp = np.zeros((3, 6))
        hp[:, 0:3] = np.eye(3)
        rp = np.diag([rh, rh, rv])
        y = np.array(fx.pos_enu_m) - hp @ x
        s = hp @ P @ hp.T + rp
        self.max_offdiag_s = max(self.max_offdiag_s, np.max(np.abs(s - np.diag(np.diag(s)))))
        d2 = float(y @ np.linalg.solve(s, y))
        gate = ""
        if fx.vel_enu_mps is not None and self.ref_v is not None:
            acc = np.linalg.norm(np.array(fx.vel_enu_mps) - self.ref_v) / max(dt, p.accel_min_dt_s)
            if acc > p.accel_max_mps2:
                gate = "accel"
        if not gate and d2 > p.mahalanobis_d2_max:
            gate = "mahalanobis"
        if gate:
            if outage:   # after an outage the prediction disagrees: restart, one fix short
                self.init(fx, rh, rv, rvh, rvv)
                self.n_acc = max(1, p.init_fixes - 1)
                return True, "", d2
            if self.n_acc < p.init_fixes:
                self.init(fx, rh, rv, rvh, rvv)
                return True, gate, d2
            return False, gate, d2
        if fx.vel_enu_mps is None:
            h, r, z = hp, rp, np.array(fx.pos_enu_m)
        else:
            h = np.eye(6)
            r = np.diag([rh, rh, rv, rvh, rvh, rvv])
            z = np.concatenate([fx.pos_enu_m, fx.vel_enu_mps])
        s_full = h @ P @ h.T + r
        k = P @ h.T @ np.linalg.inv(s_full)
        i_kh = np.eye(6) - k @ h
        self.x = x + k @ (z - h @ x)
        self.P = i_kh @ P @ i_kh.T + k @ r @ k.T      # Joseph form
        self.t = fx.t_sample_s
        self.ref_v = None if fx.vel_enu_mps is None else np.array(fx.vel_enu_mps)
        self.n_acc += 1
        return True, "", d2


def random_fixes(seed, n=60):
    rng = random.Random(seed)
    t = 0.0
    pos = [rng.uniform(-2000, 2000), rng.uniform(-2000, 2000), rng.uniform(0, 500)]
    vel = [rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-3, 3)]
    out = []
    for i in range(n):
        dt = rng.uniform(0.01, 1.0)
        t += dt
        for k in range(3):
            pos[k] += vel[k] * dt
        z = [pos[k] + rng.gauss(0, 2.0) for k in range(3)]
        if rng.random() < 0.08:
            z[rng.randrange(3)] += rng.choice([-1, 1]) * rng.uniform(20, 200)  # outlier
        v = None if rng.random() < 0.3 else tuple(vel[k] + rng.gauss(0, 0.2) for k in range(3))
        if v is not None and rng.random() < 0.05:
            v = (v[0] + 80.0, v[1], v[2])  # implausible velocity jump
        hdop = rng.choice([float("nan"), 0.8, 1.5, 2.5, 6.0])
        h_acc = rng.choice([float("nan")] * 3 + [1.2, 4.0])
        v_acc = rng.choice([float("nan")] * 3 + [2.5, 6.0])
        out.append(FixInput(t, tuple(z), v, hdop=hdop, h_acc_m=h_acc, v_acc_m=v_acc, fix_id=i,
                            gps_time_known=True))
    return out


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_decoupled_filter_equals_the_joint_6_state_filter(seed):
    # GIVEN random irregular fixes (with/without velocity, outliers, HDOP, h_acc)
    # the constant-velocity core (accel_tau_s = 0: no manoeuvre-aware mean, which
    # the joint CV reference does not model; that part is tested separately)
    params = EstimatorParams(q_accel_h_m2_s3=2.0, q_accel_v_m2_s3=0.7, accel_tau_s=0.0)
    ours, ref = TrackFilter(params), JointReference(params)
    for fx in random_fixes(seed):
        # WHEN both filters process them
        res = ours.update_fix(fx, fx.t_sample_s)
        acc, gate, d2 = ref.step(fx)
        # THEN decisions, gate distances, states and covariances agree to 1e-9
        assert (res.accepted, res.gate) == (acc, gate)
        if not math.isnan(d2):
            assert res.d2 == pytest.approx(d2, rel=1e-9, abs=1e-9)
        s = ours.state_at(ref.t)  # the reference holds its posterior at the last fused fix
        x = np.concatenate([s.pos_enu_m, s.vel_enu_mps])
        np.testing.assert_allclose(x, ref.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.array(s.cov).reshape(6, 6), ref.P, rtol=1e-9, atol=1e-9)
    # AND the joint innovation covariance really is diagonal, which is what
    # makes the joint Mahalanobis distance the sum of the per-axis terms
    assert ref.max_offdiag_s == 0.0


# -- configuration --------------------------------------------------------------------


def test_params_are_validated_with_the_allowed_range():
    with pytest.raises(ValueError, match=r"mahalanobis_d2_max=0.*1\.0\.\.10000"):
        EstimatorParams(mahalanobis_d2_max=0)
    with pytest.raises(ValueError, match="lost_after_s"):
        EstimatorParams(coast_after_s=2.0, lost_after_s=1.0)
    with pytest.raises(ValueError, match="init_fixes"):
        EstimatorParams(init_fixes=2.5)
    p = replace_param(EstimatorParams(), "mahalanobis_d2_max", "20")
    assert p.mahalanobis_d2_max == 20.0
    with pytest.raises(ValueError, match="unknown parameter"):
        replace_param(p, "nope", 1)
    assert coerce_param(EstimatorParams.PARAM_RANGES, "use_reported_accuracy", "false") is False
    assert isinstance(EstimatorParams(init_fixes=4.0).init_fixes, int)


def test_live_parameter_change_applies_at_once():
    f, _, t_end = hover_run(50)
    f.set_params(replace_param(f.params, "mahalanobis_d2_max", 1e4))
    t = t_end + 0.1
    res = f.update_fix(FixInput(t, (350.0, -200.0, 80.0), (0, 0, 0), fix_id="j",
                                gps_time_known=True), t)
    assert res.accepted  # the 50 m jump now passes the widened gate


# -- manoeuvre-aware prediction (accel_tau_s) -------------------------------------------


def _turn(t, r=100.0, v=20.0):
    w = v / r
    return ((r * math.sin(w * t), r * math.cos(w * t), 40.0),
            (v * math.cos(w * t), -v * math.sin(w * t), 0.0))


def _turn_fixes(t0, t1, seed=5):
    rng = random.Random(seed)
    out = []
    for i in range(int(round((t1 - t0) / GPS_DT_S))):
        t = t0 + i * GPS_DT_S
        p, v = _turn(t)
        out.append(noisy_fix(t, p, v, rng, i, sig_h=0.3, sig_v=0.3, sig_vel=0.05))
    return out


def test_acceleration_prediction_follows_a_turn_through_a_gap():
    # GIVEN a 4 m/s^2 turn fused for 20 s, then a 1.5 s gap (a lost-link burst)
    fixes = _turn_fixes(0.0, 20.0)
    errs = {}
    for tau in (0.0, 0.7):
        f = TrackFilter(EstimatorParams(accel_tau_s=tau))
        for fx in fixes:
            f.update_fix(fx, fx.t_sample_s)
        # WHEN predicting across the gap
        t = fixes[-1].t_sample_s + 1.5
        s = f.state_at(t)
        p, _ = _turn(t)
        errs[tau] = math.dist(s.pos_enu_m, p)
    # THEN the constant-velocity prediction is off by ~a t^2 / 2 = 4.5 m, the
    # acceleration-aware one by about a metre (its low-passed acceleration lags the
    # turning acceleration vector a little)
    assert errs[0.0] > 3.5
    assert errs[0.7] < 0.35 * errs[0.0]


def test_acceleration_prediction_off_is_the_constant_velocity_core():
    fixes = _turn_fixes(0.0, 5.0)
    a, b = TrackFilter(EstimatorParams(accel_tau_s=0.0)), TrackFilter(EstimatorParams(accel_tau_s=0.0))
    for fx in fixes:
        a.update_fix(fx, fx.t_sample_s)
        b.update_fix(fx, fx.t_sample_s)
    s = a.state_at(fixes[-1].t_sample_s + 0.7)
    s0 = b.state_at(fixes[-1].t_sample_s)
    assert s.pos_enu_m == pytest.approx(tuple(p + v * 0.7 for p, v in zip(s0.pos_enu_m, s0.vel_enu_mps)),
                                        abs=1e-9)
    assert s.vel_enu_mps == pytest.approx(s0.vel_enu_mps, abs=1e-12)


def test_acceleration_prediction_is_capped_by_the_horizon():
    fixes = _turn_fixes(0.0, 20.0)
    f = TrackFilter(EstimatorParams(accel_tau_s=0.7, accel_horizon_s=1.0, turn_horizon_s=0.0))
    for fx in fixes:
        f.update_fix(fx, fx.t_sample_s)
    t_last = fixes[-1].t_sample_s
    v1 = f.state_at(t_last + 1.0).vel_enu_mps
    v3 = f.state_at(t_last + 3.0).vel_enu_mps
    assert v3 == pytest.approx(v1, abs=1e-12)  # no acceleration applied past the horizon


def _angle_from(p_site, p):
    """Angle (deg) between two directions seen from the site origin."""
    a = math.sqrt(sum(x * x for x in p_site))
    b = math.sqrt(sum(x * x for x in p))
    return math.degrees(math.acos(min(1.0, sum(x * y for x, y in zip(p_site, p)) / (a * b))))


def test_a_long_prediction_keeps_turning_on_a_loiter_circle():
    # GIVEN a 20 m/s, 100 m loiter circle around the site fused for 20 s
    fixes = _turn_fixes(0.0, 20.0)
    t_last = fixes[-1].t_sample_s
    turning = TrackFilter(EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0))
    straight = TrackFilter(EstimatorParams(accel_tau_s=0.7, turn_horizon_s=0.0))
    for fx in fixes:
        turning.update_fix(fx, fx.t_sample_s)
        straight.update_fix(fx, fx.t_sample_s)
    # (seen from the site, straight on: 4.3 deg off after 5 s, 33.5 deg after 10 s; turning
    # from the anchor at its own speed: 0.6 and 2.7 deg. The acceleration mean carried on
    # past accel_horizon_s, as this prediction did before, was 4.0 and 4.5 deg)
    for gap_s, max_deg, straight_min_deg in ((5.0, 1.5, 4.3), (10.0, 4.0, 30.0)):
        # WHEN the radio is silent and the track is predicted gap_s past the last fix
        truth_p, truth_v = _turn(t_last + gap_s)
        s = turning.state_at(t_last + gap_s)
        s_straight = straight.state_at(t_last + gap_s)
        # THEN the prediction stays near the circle, where the straight-on prediction leaves it
        err = _angle_from(truth_p, s.pos_enu_m)
        assert err < max_deg, (gap_s, err)
        assert _angle_from(truth_p, s_straight.pos_enu_m) > straight_min_deg
        # AND it is still turning (its heading follows the circle's within 15 deg)
        h_true = math.atan2(truth_v[0], truth_v[1])
        h_pred = math.atan2(s.vel_enu_mps[0], s.vel_enu_mps[1])
        assert abs(math.remainder(h_pred - h_true, 2 * math.pi)) < math.radians(15.0), gap_s


def test_the_turn_ends_at_the_turn_horizon_and_leaves_short_predictions_alone():
    fixes = _turn_fixes(0.0, 20.0)
    t_last = fixes[-1].t_sample_s
    on = TrackFilter(EstimatorParams(accel_tau_s=0.7, accel_horizon_s=2.0, turn_horizon_s=6.0))
    off = TrackFilter(EstimatorParams(accel_tau_s=0.7, accel_horizon_s=2.0, turn_horizon_s=0.0))
    for fx in fixes:
        on.update_fix(fx, fx.t_sample_s)
        off.update_fix(fx, fx.t_sample_s)
    # GIVEN predictions within the acceleration horizon THEN turning changes nothing (bit for bit)
    for dt in (0.01, 0.5, 2.0):
        assert on.state_at(t_last + dt).pos_enu_m == off.state_at(t_last + dt).pos_enu_m
        assert on.state_at(t_last + dt).vel_enu_mps == off.state_at(t_last + dt).vel_enu_mps
    # AND past the turn horizon the prediction goes on straight, at the speed it turned with
    v6 = on.state_at(t_last + 6.0).vel_enu_mps
    v9 = on.state_at(t_last + 9.0)
    assert v9.vel_enu_mps == pytest.approx(v6, abs=1e-12)
    p6 = on.state_at(t_last + 6.0).pos_enu_m
    assert v9.pos_enu_m == pytest.approx(tuple(p + v * 3.0 for p, v in zip(p6, v6)), abs=1e-9)


def test_a_fix_after_a_long_gap_is_gated_against_the_turning_prediction():
    # GIVEN a loiter circle fused for 20 s and a 7 s outage (longer than lost_after_s)
    fixes = _turn_fixes(0.0, 20.0)
    t_last = fixes[-1].t_sample_s
    f = TrackFilter(EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0))
    for fx in fixes:
        f.update_fix(fx, fx.t_sample_s)
    t = t_last + 7.0
    p, v = _turn(t)
    # WHEN the next fix arrives on the circle
    res = f.update_fix(FixInput(t, p, v, hdop=1.0, fix_id="back", gps_time_known=True), t)
    # THEN it is fused as a continuation of the track (not a restart): tracking at once
    assert res.accepted and not res.reinitialised
    assert f.status_at(t) == "tracking"


def _figure8_fixes(t0, t1, seed=6):
    """The suite's figure-eight (common/models/trajectory.py Figure8: 1:2 Lissajous, its turn
    rate falling from 0.29 rad/s at 20 s to 0.09 at 25 s and reversing at 29 s), 10 Hz fixes."""
    from common.models.trajectory import Figure8
    tr = Figure8()
    rng = random.Random(seed)
    out = []
    for i in range(int(round((t1 - t0) / GPS_DT_S))):
        t = t0 + i * GPS_DT_S
        p, v, _ = tr._pva(np.array([t]))
        out.append(noisy_fix(t, p[0], v[0], rng, i, sig_h=0.3, sig_v=0.3, sig_vel=0.05))
    return out, tr


def test_a_changing_turn_is_predicted_straight_on_a_steady_one_turns():
    # GIVEN a figure-eight fused until 25 s (the turn unwinding: rate 0.09 rad/s, its 3 s
    # average ~0.18) and a loiter circle fused for 20 s (one turn rate)
    f8, _tr = _figure8_fixes(5.0, 25.0)
    circ = _turn_fixes(0.0, 20.0)
    p = EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0)            # turn_steady_rel 0.2
    straight = EstimatorParams(accel_tau_s=0.7, turn_horizon_s=0.0)
    anyturn = EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0, turn_steady_rel=1e9,
                              turn_q_scale=1.0)
    out = {}
    for name, fixes in (("f8", f8), ("circle", circ)):
        for tag, par in (("steady", p), ("straight", straight), ("any", anyturn)):
            f = TrackFilter(par)
            for fx in fixes:
                f.update_fix(fx, fx.t_sample_s)
            out[name, tag] = f, fixes[-1].t_sample_s
    # WHEN each is predicted 5 s past its last fix
    def at(key, dt):
        f, t = out[key]
        return f.state_at(t + dt)
    # THEN the figure-eight's prediction is the straight-on one (its turn is not steady) ...
    for dt in (1.0, 3.0, 5.0, 8.0):
        assert at(("f8", "steady"), dt).pos_enu_m == pytest.approx(
            at(("f8", "straight"), dt).pos_enu_m, abs=1e-9)
        assert at(("f8", "steady"), dt).var_axes == pytest.approx(
            at(("f8", "straight"), dt).var_axes, rel=1e-12)
    # ... where turning at its turn rate regardless would turn (tens of metres apart at 5 s)
    d = [a - b for a, b in zip(at(("f8", "any"), 5.0).pos_enu_m, at(("f8", "straight"), 5.0).pos_enu_m)]
    assert math.hypot(d[0], d[1]) > 5.0
    # AND the circle's turns: near the circle, the straight-on prediction far off it
    t_c = out["circle", "steady"][1] + 5.0
    truth, _ = _turn(t_c)
    assert _angle_from(truth, at(("circle", "steady"), 5.0).pos_enu_m) < 1.5
    assert _angle_from(truth, at(("circle", "straight"), 5.0).pos_enu_m) > 4.0


def test_the_turning_prediction_is_continuous_at_the_acceleration_horizon():
    # GIVEN a loiter circle fused for 20 s, the prediction turning past accel_horizon_s 2 s
    fixes = _turn_fixes(0.0, 20.0)
    t_last = fixes[-1].t_sample_s
    f = TrackFilter(EstimatorParams(accel_tau_s=0.7, accel_horizon_s=2.0, turn_horizon_s=10.0))
    for fx in fixes:
        f.update_fix(fx, fx.t_sample_s)
    # WHEN predicted just before and just after the horizon (and after the blend into the turn)
    a, b = f.state_at(t_last + 2.0 - 1e-6), f.state_at(t_last + 2.0 + 1e-6)
    # THEN position, velocity and covariance do not jump (a fix just past the horizon, a
    # 2.1 s gap, sees the mean it saw before)
    assert b.pos_enu_m == pytest.approx(a.pos_enu_m, abs=1e-4)
    assert b.vel_enu_mps == pytest.approx(a.vel_enu_mps, abs=1e-4)
    assert b.var_axes == pytest.approx(a.var_axes, abs=1e-4)
    # AND by 2 horizons the mean is the turn from the anchor: its speed the anchor's
    v0 = f.state_at(t_last).vel_enu_mps
    v4 = f.state_at(t_last + 4.0).vel_enu_mps
    assert math.hypot(v4[0], v4[1]) == pytest.approx(math.hypot(v0[0], v0[1]), rel=1e-9)


def test_a_steady_turn_grows_the_covariance_with_scaled_process_noise():
    # GIVEN a loiter circle fused for 20 s; turn_q_scale 0.1 (the default) and 1.0
    fixes = _turn_fixes(0.0, 20.0)
    t_last = fixes[-1].t_sample_s
    low = TrackFilter(EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0, turn_q_scale=0.1))
    full = TrackFilter(EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0, turn_q_scale=1.0))
    for fx in fixes:
        low.update_fix(fx, fx.t_sample_s)
        full.update_fix(fx, fx.t_sample_s)
    # WHEN predicted within the horizon THEN the covariance is the same
    assert low.state_at(t_last + 1.5).var_axes == full.state_at(t_last + 1.5).var_axes
    # AND past it, while the prediction turns, it grows less (the same mean) ...
    for dt in (3.0, 5.0, 10.0):
        lo, fu = low.state_at(t_last + dt), full.state_at(t_last + dt)
        assert lo.pos_enu_m == fu.pos_enu_m
        for i in (0, 2, 3, 5, 6, 8):
            assert lo.var_axes[i] < fu.var_axes[i]
    # ... at q * turn_q_scale from the horizon to the turn horizon: the variance added between
    # 5 and 8 s (velocity variance, constant rate) is a tenth of the full process noise's
    qh = EstimatorParams().q_accel_h_m2_s3
    dv_lo = low.state_at(t_last + 8.0).var_axes[2] - low.state_at(t_last + 5.0).var_axes[2]
    assert dv_lo == pytest.approx(0.1 * qh * 3.0, rel=1e-9)
    # AND past the turn horizon (straight on again) the full process noise returns
    dv_after = low.state_at(t_last + 14.0).var_axes[2] - low.state_at(t_last + 11.0).var_axes[2]
    assert dv_after == pytest.approx(qh * 3.0, rel=1e-9)


def test_after_a_gap_on_a_steady_circle_a_fix_pulls_the_track_less():
    # GIVEN a loiter circle fused for 20 s, turn_q_scale 0.1 (the default) and 1.0
    fixes = _turn_fixes(0.0, 20.0)
    t_last = fixes[-1].t_sample_s
    runs = {q: TrackFilter(EstimatorParams(accel_tau_s=0.7, turn_horizon_s=10.0, turn_q_scale=q))
            for q in (0.1, 1.0)}
    for f in runs.values():
        for fx in fixes:
            f.update_fix(fx, fx.t_sample_s)
    # WHEN after a 5 s silence a fix arrives 2 m east of the (same) prediction (a GPS error
    # the track had averaged out before the gap; h_acc 3 m as the suite's fixes), its
    # velocity agreeing with the prediction
    t = t_last + 5.0
    moved = {}
    for q, f in runs.items():
        pred = f.state_at(t)
        fx = FixInput(t, (pred.pos_enu_m[0] + 2.0, pred.pos_enu_m[1], pred.pos_enu_m[2]),
                      pred.vel_enu_mps, hdop=1.0, h_acc_m=3.0, v_acc_m=6.0, s_acc_mps=0.12,
                      fix_id="back",
                      gps_time_known=True)
        res = f.update_fix(fx, t)
        assert res.accepted and not res.reinitialised           # a continuation (reacquired)
        moved[q] = f.state_at(t).pos_enu_m[0] - pred.pos_enu_m[0]
    # THEN the position moves towards it half as far with the turn's process noise scaled
    # (0.52 m against 1.10 m: the velocity the fix confirms says more about the position
    # when less unmodelled acceleration stands between them)
    assert 0.0 < moved[0.1] < 0.6 * moved[1.0], moved


def test_acceleration_prediction_out_of_order_equals_in_order():
    # GIVEN the same fixes in order and with one arriving 0.35 s late
    fixes = _turn_fixes(0.0, 8.0, seed=9)
    p = EstimatorParams(accel_tau_s=0.7)
    ref, late = TrackFilter(p), TrackFilter(p)
    for fx in fixes:
        ref.update_fix(fx, fx.t_sample_s)
    order = list(fixes)
    k = 50
    held = order.pop(k)
    order.insert(k + 3, held)
    for fx in order:
        late.update_fix(fx, fx.t_sample_s + 0.4)
    # THEN the re-filtered result is the in-order one (the acceleration is in the snapshots,
    # and the turn rate's average: a 5 s prediction turns the same)
    for dt in (0.5, 5.0):
        t = fixes[-1].t_sample_s + dt
        assert late.state_at(t).pos_enu_m == pytest.approx(ref.state_at(t).pos_enu_m, abs=1e-9)
        assert late.state_at(t).vel_enu_mps == pytest.approx(ref.state_at(t).vel_enu_mps, abs=1e-9)
        assert late.state_at(t).var_axes == pytest.approx(ref.state_at(t).var_axes, abs=1e-9)
    assert late._turn_rate() != 0.0      # (it is a steady turn)


def test_reinitialisation_forgets_the_acceleration():
    fixes = _turn_fixes(0.0, 10.0)
    f = TrackFilter(EstimatorParams(accel_tau_s=0.7, lost_after_s=2.0, coast_after_s=0.5,
                                    outage_memory_s=0.0))
    for fx in fixes:
        f.update_fix(fx, fx.t_sample_s)
    # a fix long after (no outage memory): the track restarts there, at rest in acceleration
    t = fixes[-1].t_sample_s + 10.0
    p, v = _turn(t)
    res = f.update_fix(FixInput(t, p, v, hdop=1.0, fix_id="x", gps_time_known=True), t)
    assert res.reinitialised
    s = f.state_at(t + 1.0)
    assert s.vel_enu_mps == pytest.approx(v, abs=1e-9)


def test_track_state_cov_is_the_per_axis_blocks_in_the_6x6_layout():
    from common.estimation.ekf import TrackState as _TS
    p9 = tuple(0.5 + k for k in range(9))        # (pp, pv, vv) of e, n, u
    c = _TS(0.0, (0.0,) * 3, (0.0,) * 3, p9, "tracking", None, 0.0).cov
    want = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        pp, pv, vv = p9[3 * i:3 * i + 3]
        want[i][i], want[i][i + 3], want[i + 3][i], want[i + 3][i + 3] = pp, pv, pv, vv
    assert c == [x for row in want for x in row]
