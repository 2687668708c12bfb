"""Outages of the radio and of the field link (issue 27), in simulated time.

The estimator's memory across an outage (common/estimation/ekf.py), the
pointing law following a lost track's prediction and re-seeding its filter
when the track returns (common/pointing/law.py), the re-seeded approach
through the gimbal safety gate and both gimbal plant fits, and the zoom
backing off as the track's uncertainty grows (common/zoom.py)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from common.estimation import EstimatorParams, FixInput, TrackFilter
from common.models.gimbal_plant import GimbalPlant, GimbalPlantConfig
from common.pointing import PointingLaw, PointingParams, SafetyGate, SafetyParams, TrackSample, TravelLimits
from common.zoom import (DEFAULT_20X_FOV_TABLE, ZoomScheduler, ZoomSchedulerParams,
                         apparent_size_anchor_table, uncertainty_ceiling_pos)
from services.pointing.service import setpoint_msg

TICK_S = 0.005


def line(t):
    """A target flying east at 20 m/s, 300 m north, 60 m up."""
    return (-200.0 + 20.0 * t, 300.0, 60.0), (20.0, 0.0, 0.0)


def fix(t, pos, vel, rng, fid, sig=1.5):
    return FixInput(t, tuple(p + rng.gauss(0.0, sig) for p in pos),
                    tuple(v + rng.gauss(0.0, 0.1) for v in vel), h_acc_m=sig, v_acc_m=2 * sig,
                    s_acc_mps=0.1, fix_id=fid, gps_time_known=True)


def run_fixes(f, traj, t0, t1, rng, fid0=0):
    res = []
    n = int(round((t1 - t0) / 0.1))
    for i in range(n + 1):
        t = t0 + 0.1 * i
        p, v = traj(t)
        res.append(f.update_fix(fix(t, p, v, rng, fid0 + i), t + 0.05))
    return res


# -- the estimator's memory across an outage -----------------------------------------------


def test_a_fix_after_an_outage_that_agrees_with_the_prediction_keeps_the_track():
    # GIVEN a track fused for 10 s on a straight line at 20 m/s
    rng = random.Random(1)
    f = TrackFilter()
    run_fixes(f, line, 0.0, 10.0, rng)
    v_before = f.state_at(10.0).vel_enu_mps
    # WHEN the radio is silent for 7 s (lost after 5 s) and a fix on the line arrives
    assert f.predict_to(16.9).status == "lost"
    f.drain_events()
    p, v = line(17.0)
    res = f.update_fix(fix(17.0, p, v, rng, "back"), 17.05)
    # THEN it is fused against the prediction, not a restart: tracking from this one fix,
    # the velocity learnt before kept, and the event says so
    assert res.accepted and not res.reinitialised and res.gate == ""
    assert f.status == "tracking" and f.counters["reacquired"] == 1
    ev = [e for e in res.events if e.kind == "reacquired"]
    assert ev and "agrees with the prediction" in ev[0].message and ev[0].value == pytest.approx(7.0)
    s = f.state_at(17.0)
    assert s.vel_enu_mps == pytest.approx(v_before, abs=0.3)
    # and the covariance says what it trusts: the position (var ~ the fix's) much more
    # than a restart from this fix alone would, the velocity no worse than the fix's
    var = s.var_axes
    assert var[0] < 1.5 ** 2 and var[2] < 0.1 ** 2
    # AND the next fixes go on tracking (no initialising phase)
    more = run_fixes(f, line, 17.1, 18.0, rng, 1000)
    assert all(r.accepted for r in more) and f.status == "tracking"
    assert all(e.kind != "initialised" for r in more for e in r.events)


def test_a_fix_after_an_outage_that_disagrees_restarts_and_tracks_from_the_second_fix():
    # GIVEN a track fused on the line
    rng = random.Random(2)
    f = TrackFilter()
    run_fixes(f, line, 0.0, 10.0, rng)
    # WHEN after 8 s the target reappears 400 m away (it turned and climbed)
    t = 18.0
    off = lambda t: ((400.0, 500.0, 120.0), (0.0, -15.0, 0.0))  # noqa: E731
    res = f.update_fix(fix(t, *off(t), rng, "far"), t + 0.05)
    # THEN the track restarts from it, saying the prediction disagreed ...
    assert res.accepted and res.reinitialised
    msg = next(e.message for e in res.events if e.kind == "initialised")
    assert "disagreed with the prediction" in msg
    assert f.status == "initialising"
    # ... and is tracking again from the second fix (one short of init_fixes = 3)
    res2 = f.update_fix(fix(t + 0.1, *off(t + 0.1), rng, "far2"), t + 0.15)
    assert res2.accepted and f.status == "tracking"


@pytest.mark.parametrize("memory_s, gap_s", [(0.0, 7.0), (30.0, 31.0)])
def test_without_outage_memory_or_after_a_longer_gap_the_track_restarts_as_before(memory_s, gap_s):
    # GIVEN outage memory off (or a gap longer than outage_memory_s)
    rng = random.Random(3)
    f = TrackFilter(EstimatorParams(outage_memory_s=memory_s))
    run_fixes(f, line, 0.0, 10.0, rng)
    # WHEN a fix on the line comes after the gap
    t = 10.0 + gap_s
    res = f.update_fix(fix(t, *line(t), rng, "back"), t + 0.05)
    # THEN the track restarts from that raw fix and initialises over init_fixes (3) fixes
    assert res.reinitialised and f.status == "initialising"
    assert f.state_at(t).pos_enu_m == res_pos(f, t)
    f.update_fix(fix(t + 0.1, *line(t + 0.1), rng, 1), t + 0.15)
    assert f.status == "initialising"
    f.update_fix(fix(t + 0.2, *line(t + 0.2), rng, 2), t + 0.25)
    assert f.status == "tracking"


def res_pos(f, t):
    return f.state_at(t).pos_enu_m


# -- after a reacquisition: the fixes share their slowly varying GPS error -------------------

H_ACC, V_ACC = 2.7, 5.5     # the suite's L1 receiver at HDOP 0.9 (the GPS error is mostly its offset)


def offset_fix(t, traj, fid, offset=(0.0, 0.0, 0.0)):
    """A noise-free fix of traj with the GPS's slowly varying offset (m, e n u)."""
    p, v = traj(t)
    return FixInput(t, tuple(p[i] + offset[i] for i in range(3)), v, h_acc_m=H_ACC, v_acc_m=V_ACC,
                    s_acc_mps=0.1, fix_id=fid, gps_time_known=True)


def fly(f, traj, t0, t1, offset=(0.0, 0.0, 0.0), fid0=0):
    for i in range(int(round((t1 - t0) / 0.1)) + 1):
        t = t0 + 0.1 * i
        f.update_fix(offset_fix(t, traj, fid0 + i, offset), t + 0.05)


def after_outage_with_offset(params, offset=(0.0, 0.0, 3.0), traj=line):
    """30 s of fixes, the radio silent 5.5 s (lost after 5 s), then fixes whose GPS offset
    has moved by `offset` in the meantime. Returns the filter, the anchor's covariance
    before the gap and the time of the first fix after it."""
    f = TrackFilter(params)
    fly(f, traj, 0.0, 30.0)
    p_before = f.state_at(30.0).var_axes
    t_back = 35.5
    assert f.predict_to(t_back - 0.01).status == "lost"
    return f, p_before, t_back


def test_after_a_reacquisition_the_track_keeps_what_it_had_averaged_not_the_offset_of_the_moment():
    # GIVEN a track that has averaged 30 s of fixes, a 5.5 s outage, and fixes after it whose
    # GPS offset has moved 3 m in height (the slowly varying error, not white noise)
    f, p_before, t_back = after_outage_with_offset(EstimatorParams())
    off = (0.0, 0.0, 3.0)
    res = f.update_fix(offset_fix(t_back, line, "back", off), t_back + 0.05)
    assert res.accepted and any(e.kind == "reacquired" for e in res.events)
    # the first fix, against the prediction grown over the gap, moves the height part way
    up_first = f.state_at(t_back).pos_enu_m[2] - line(t_back)[0][2]
    assert 0.5 < up_first < 2.0
    # WHEN the fixes go on for 10 s with that offset
    f.update_fix(offset_fix(t_back + 0.1, line, "back2", off), t_back + 0.15)
    # THEN after the second fix (reacquire_cov_fixes = 2) the position covariance is the one
    # the track had before the gap (the velocity's is the fixes')
    var = f.state_at(t_back + 0.1).var_axes
    for i in (0, 3, 6):
        assert var[i] == pytest.approx(p_before[i], rel=1e-12)
    fly(f, line, t_back + 0.2, t_back + 10.0, off, 100)
    # AND the 10 s of fixes that share the offset pull the height only as slowly as they
    # did before the gap: about half of the 3 m after 10 s (without the return: 2.9 m, below)
    up = f.state_at(t_back + 10.0).pos_enu_m[2] - line(t_back + 10.0)[0][2]
    assert up < 1.7
    assert f.status == "tracking"


def test_without_the_covariance_return_the_fixes_after_the_gap_pull_the_track_onto_their_offset():
    # GIVEN the same outage with reacquire_cov_fixes = 0 (the behaviour before)
    f, p_before, t_back = after_outage_with_offset(EstimatorParams(reacquire_cov_fixes=0))
    off = (0.0, 0.0, 3.0)
    # WHEN the fixes come back with the moved offset
    fly(f, line, t_back, t_back + 10.0, off, 100)
    # THEN the track has taken up nearly all of it (the fixes fused as if their errors were
    # independent), its covariance still above where it was before the gap (the track has
    # restarted its averaging)
    up = f.state_at(t_back + 10.0).pos_enu_m[2] - line(t_back + 10.0)[0][2]
    assert up > 2.6
    assert f.state_at(t_back + 10.0).var_axes[6] > p_before[6]


def dogleg(t):
    """The line, but 8 m further north from 30 s on (it side-stepped during the outage)."""
    (e, n, u), v = line(t)
    return (e, n + (8.0 if t > 30.05 else 0.0), u), v


def test_the_first_fixes_after_the_gap_still_correct_the_prediction():
    """The price of the return: what the two fixes leave of a prediction error (what a fix
    cannot tell from its own GPS offset, of about its h_acc) is taken up only at the rate
    the track takes up any offset."""
    # GIVEN the outage, during which the target moved 8 m off the straight-line prediction
    f, _, t_back = after_outage_with_offset(EstimatorParams(), traj=dogleg)
    # WHEN the fixes come back (no GPS offset moved) and go on for 10 s
    fly(f, dogleg, t_back, t_back + 0.1, fid0=100)
    n_after_two = f.state_at(t_back + 0.1).pos_enu_m[1] - dogleg(t_back + 0.1)[0][1]
    fly(f, dogleg, t_back + 0.2, t_back + 10.0, fid0=200)
    # THEN the two reacquisition fixes take the track most of the way (8 m -> 1.6 m: the
    # covariance grown over the gap against the fix's h_acc), and the rest is taken up
    # while it tracks (1.0 m after 10 s; without the return 0.04 m)
    assert abs(n_after_two) < 2.0
    n_err = f.state_at(t_back + 10.0).pos_enu_m[1] - dogleg(t_back + 10.0)[0][1]
    assert abs(n_err) < 0.7 * abs(n_after_two)


def test_a_fix_that_agrees_only_marginally_leaves_the_covariance_to_the_fixes():
    # GIVEN the outage, during which the target side-stepped 25 m off the straight-line
    # prediction: the first fix agrees (d2 below the gate, 14.16) but only marginally
    far = lambda t: (lambda p, v: ((p[0], p[1] + (25.0 if t > 30.05 else 0.0), p[2]), v))(*line(t))  # noqa: E731
    f, p_before, t_back = after_outage_with_offset(EstimatorParams(), traj=far)
    res = f.update_fix(offset_fix(t_back, far, "back"), t_back + 0.05)
    assert res.accepted and not res.reinitialised
    assert EstimatorParams().reacquire_cov_d2_max < res.d2 < EstimatorParams().mahalanobis_d2_max
    # WHEN the fixes go on
    fly(f, far, t_back + 0.1, t_back + 2.0, fid0=100)
    # THEN the covariance was not returned (the prediction was off, the fixes take it up):
    # the track is within 1 m of the side-stepped line two seconds later ...
    assert f.state_at(t_back + 2.0).var_axes[3] > 2.0 * p_before[3]
    assert abs(f.state_at(t_back + 2.0).pos_enu_m[1] - far(t_back + 2.0)[0][1]) < 1.0
    # ... where a return after any agreement would have left it metres off
    g, _, _ = after_outage_with_offset(EstimatorParams(reacquire_cov_d2_max=1e4), traj=far)
    fly(g, far, t_back, t_back + 2.0, fid0=100)
    assert abs(g.state_at(t_back + 2.0).pos_enu_m[1] - far(t_back + 2.0)[0][1]) > 2.0


def test_a_late_fix_across_a_reacquisition_refilters_to_the_in_order_result():
    # GIVEN the reacquisition fixes, once in order and once with the third arriving late
    fixes_after = [offset_fix(35.5 + 0.1 * i, line, 100 + i, (0.0, 0.0, 3.0)) for i in range(20)]
    ref, _, _ = after_outage_with_offset(EstimatorParams())
    late, _, _ = after_outage_with_offset(EstimatorParams())
    for fx in fixes_after:
        ref.update_fix(fx, fx.t_sample_s + 0.05)
    order = list(fixes_after)
    held = order.pop(2)
    order.insert(4, held)
    for fx in order:
        late.update_fix(fx, fx.t_sample_s + 0.3)
    # THEN the re-filtered track is the in-order one (the reacquisition is in the snapshots)
    t = fixes_after[-1].t_sample_s
    assert late.state_at(t).pos_enu_m == pytest.approx(ref.state_at(t).pos_enu_m, abs=1e-9)
    assert late.state_at(t).var_axes == pytest.approx(ref.state_at(t).var_axes, abs=1e-12)


# -- pointing: following a lost track's prediction -------------------------------------------


def drive(law, traj, t0, t1, status="tracking", t_fix=None, sigma=1.0, every=2):
    """Samples of traj at 100 Hz (the estimator's rate), ticks at 200 Hz. t_fix: the time
    of the last fix (fix age = t - t_fix), None = fresh fixes."""
    out = []
    n = int(round((t1 - t0) / TICK_S))
    for k in range(n + 1):
        t = t0 + k * TICK_S
        if k % every == 0:
            p, v = traj(t)
            fa = 0.05 if t_fix is None else t - t_fix
            out.append(law.on_track(TrackSample(k, t, p, v, status, fa, sigma), t))
        else:
            out.append(law.tick(t))
    return out


def test_a_lost_track_is_followed_along_its_prediction_then_held():
    # GIVEN a law following a track whose last fix was at t = 10 s
    law = PointingLaw(PointingParams(follow_lost_s=8.0))
    drive(law, line, 0.0, 10.0)
    drive(law, line, 10.0, 15.0, "coasting", t_fix=10.0, sigma=3.0)
    # WHEN the estimator's samples say lost (fresh samples of its prediction, 5..8 s
    # after the last fix, the uncertainty growing)
    sps = drive(law, line, 15.0, 17.9, "lost", t_fix=10.0, sigma=12.0)
    # THEN the law follows the prediction: mode predicting, the reason says how old the
    # last fix is, the sample's seq is the provenance, the uncertainty is reported
    assert all(sp.mode == "predicting" and not sp.holding for sp in sps[2:])
    assert "following the prediction" in sps[-1].reason and "last fix 7.9 s ago" in sps[-1].reason
    assert sps[-1].az_shaft_rad > sps[2].az_shaft_rad + 0.05           # it moves with the target
    rng = math.dist(line(17.9)[0], (0, 0, 0))
    assert sps[-1].sigma_rad == pytest.approx(12.0 / rng, rel=0.01)
    # and the setpoint message carries it as fresh, with its provenance and sigma
    msg = setpoint_msg(sps[-2], 0, {sps[-2].track_seq: (1, 2)})
    assert msg.mode == "predicting" and msg.track_seq == sps[-2].track_seq and msg.sigma_rad > 0.0
    # WHEN the last fix gets older than follow_lost_s
    out = drive(law, line, 17.905, 19.0, "lost", t_fix=10.0, sigma=14.0)
    held = [sp for sp in out if sp.t_s > 18.0]
    # THEN it holds, rates zero, nothing new derived (a held message names no sample)
    assert all(sp.mode == "hold-lost" and sp.holding for sp in held)
    assert (held[-1].el_rate_rad_s, held[-1].az_rate_rad_s) == (0.0, 0.0)
    assert held[-1].az_shaft_rad == held[0].az_shaft_rad
    m = setpoint_msg(held[-1], 0, {held[-1].track_seq: (1, 2)})
    assert m.track_seq == -1 and math.isnan(m.sigma_rad)


@pytest.mark.parametrize("params, fix_age", [(PointingParams(follow_lost_s=0.0), 5.5),
                                             (PointingParams(), math.nan)])
def test_a_lost_track_holds_at_once_when_following_is_off_or_the_fix_age_unknown(params, fix_age):
    # GIVEN a law following a track
    law = PointingLaw(params)
    drive(law, line, 0.0, 2.0)
    # WHEN the track is lost (following off, or a sample without a fix age)
    p, v = line(2.01)
    sp = law.on_track(TrackSample(999, 2.01, p, v, "lost", fix_age, 10.0), 2.01)
    # THEN it holds, as before
    assert sp.mode == "hold-lost" and sp.holding


# -- pointing: reacquisition --------------------------------------------------------------------


def test_a_track_back_after_a_followed_prediction_is_reacquired_without_overshoot():
    # GIVEN a law that followed a lost track's prediction which drifted 3 deg off the target
    law = PointingLaw()
    drive(law, line, 0.0, 10.0)
    drift = lambda t: ((line(t)[0][0] - 16.0, 300.0, 60.0), (20.0, 0.0, 0.0))  # noqa: E731
    drive(law, drift, 10.0, 16.0, "lost", t_fix=9.0, sigma=15.0)
    assert law.mode == "predicting"
    # WHEN the track is back (tracking, on the true line)
    sps = drive(law, line, 16.005, 17.0)
    # THEN the filter is re-seeded once (note "reacquired"): no jump in the output, and
    # the target is reached without overshoot in about 6 / wn_reacquire = 0.5 s
    assert "reacquired" in sps[0].notes and law.reacquisitions == 1
    assert sum("reacquired" in sp.notes for sp in sps) == 1
    e = np.array([sp.target_az_shaft_rad - sp.az_shaft_rad for sp in sps])
    assert abs(e[0]) > math.radians(2.0)
    # never past the target by more than the tracking filter's own steady offset (the
    # target's angular acceleration / wn^2: 0.05 deg here, the same before the outage)
    assert np.all(e * np.sign(e[0]) > -math.radians(0.06))
    t_in = next(i for i, x in enumerate(e) if abs(x) < math.radians(0.1)) * TICK_S
    assert t_in < 0.55
    # (the tracking bandwidth, wn 3, would need ~1.7 s to get within 0.1 deg)


def test_a_long_coast_is_reacquired_a_short_one_is_not():
    # GIVEN a law following a track (re-seeding a long coast however near the target it is)
    law = PointingLaw(PointingParams(reacquire_coast_s=1.0, reacquire_coast_min_error_rad=0.0))
    drive(law, line, 0.0, 5.0)
    # WHEN it coasts 0.8 s (fix age up to 0.8 s) and the track is back
    drive(law, line, 5.0, 5.8, "coasting", t_fix=5.0)
    drive(law, line, 5.805, 6.0)
    # THEN nothing is re-seeded
    assert law.reacquisitions == 0
    # WHEN it coasts 2 s and is back
    drive(law, line, 6.0, 8.0, "coasting", t_fix=6.0)
    assert law.reacquisitions == 0                 # not while coasting
    sps = drive(law, line, 8.005, 8.5)
    # THEN it is re-seeded at the first tracking sample
    assert law.reacquisitions == 1 and "reacquired" in sps[0].notes


def test_a_long_coast_is_reseeded_only_when_the_output_is_off_the_target():
    # GIVEN a law following a track (the default: a long coast is re-seeded only
    # when the output is more than 1 deg off the returning track)
    law = PointingLaw(PointingParams(reacquire_coast_s=1.0))
    drive(law, line, 0.0, 5.0)
    # WHEN it coasts 2 s on a prediction that stays on the target and the track is back
    drive(law, line, 5.0, 7.0, "coasting", t_fix=5.0)
    sps = drive(law, line, 7.005, 7.5)
    # THEN nothing is re-seeded: the tracking bandwidth has nothing to take up, and
    # the re-seed's 12 rad/s would only pass the returning fixes' jumps on as jerk
    assert law.reacquisitions == 0 and not any("reacquired" in sp.notes for sp in sps)

    # WHEN it coasts 2 s on a prediction climbing away 30 m (~5.5 deg at ~306 m) and
    # the returning fixes put the track back on the line
    def drifting(t):
        p, v = line(t)
        return (p[0], p[1], p[2] + 15.0 * (t - 7.5)), v
    drive(law, drifting, 7.5, 9.5, "coasting", t_fix=7.5)
    sps = drive(law, line, 9.505, 10.0)
    # THEN it is re-seeded at the first tracking sample
    assert law.reacquisitions == 1 and "reacquired" in sps[0].notes


def _through_gate_and_plant(commands_el, commands_az, el0, az0, fit):
    plant = GimbalPlant(GimbalPlantConfig(fit=fit, hold_noise=False, el0_rad=el0, az0_rad=az0))
    t = np.arange(len(commands_el)) * TICK_S
    tr = plant.simulate(t, np.concatenate([[el0], commands_el[:-1]]),
                        np.concatenate([[az0], commands_az[:-1]]))
    return t, np.asarray(tr.el_rad), np.asarray(tr.az_rad)


@pytest.mark.parametrize("fit", ["fast", "slow"])
def test_reacquisition_after_a_partition_through_the_gate_and_the_gimbal(fit):
    # GIVEN pointing held on its staleness limit (a partition) while the target flew on:
    # 2.6 s without samples, the held setpoint ends up 26 deg behind the target
    law = PointingLaw()
    circle = lambda t: ((100.0 * math.sin(0.2 * t), 100.0 * math.cos(0.2 * t), 40.0 + 2.0 * t),  # noqa: E731
                        (20.0 * math.cos(0.2 * t), -20.0 * math.sin(0.2 * t), 2.0))
    gate = SafetyGate(SafetyParams(start_armed=True), TravelLimits())
    gate.on_feedback(0.0, 0.0, 0.0)
    cmds = []

    def to_gate(sps, t0):
        for k, sp in enumerate(sps):
            t = t0 + k * TICK_S
            gate.on_setpoint(t, sp)
            c = gate.tick(t)
            cmds.append((t, c.el_rad, c.az_rad, c.state))
    to_gate(drive(law, circle, 0.0, 5.0), 0.0)
    # (no samples from 5.0 s: the law holds on its staleness limit and keeps sending)
    to_gate([law.tick(5.005 + k * TICK_S) for k in range(519)], 5.005)
    held = law.last_setpoint
    assert held.mode == "hold-stale" and cmds[-1][3] == "following"
    el0, az0 = cmds[-1][1], cmds[-1][2]
    # WHEN the link returns at t = 7.6 s (samples resume, tracking)
    n0 = len(cmds)
    sps = drive(law, circle, 7.6, 9.6)
    to_gate(sps, 7.6)
    cmd_el = np.array([c[1] for c in cmds[n0:]])
    cmd_az = np.array([c[2] for c in cmds[n0:]])
    # THEN the commands stay within the gate's slew limits (the law's approach is below them)
    assert np.max(np.abs(np.diff(cmd_az))) / TICK_S <= 3.0 + 1e-9
    assert np.max(np.abs(np.diff(cmd_el))) / TICK_S <= 2.0 + 1e-9
    assert np.max(np.abs(np.diff(cmd_az))) / TICK_S <= 2.7 + 0.4   # peak ~ the reacquisition rate
    # AND the gimbal is back within 2 deg of the target in under 1 s (fast fit: 0.6 s)
    t, el, az = _through_gate_and_plant(cmd_el, cmd_az, el0, az0, fit)
    # the true direction (the law's target carries the lead for the gimbal's own lag)
    tp = np.array([circle(7.6 + x)[0] for x in t])
    tgt_az = np.unwrap(np.arctan2(tp[:, 0], tp[:, 1]))
    tgt_az += 2 * math.pi * np.round((sps[0].target_az_shaft_rad - tgt_az[0]) / (2 * math.pi))
    tgt = np.stack([np.arctan2(tp[:, 2], np.hypot(tp[:, 0], tp[:, 1])), tgt_az], axis=1)
    err = np.degrees(np.hypot(el - tgt[:, 0], (az - tgt[:, 1]) * np.cos(tgt[:, 0])))
    t_back = t[np.argmax(err <= 2.0)]
    assert err[0] > 10.0 and t_back < (0.6 if fit == "fast" else 1.0)
    # AND no overshoot to speak of: past the tracking's own steady offset (the last 0.5 s)
    # by less than 1 % of the way in azimuth; in elevation (underdamped on both fits) no
    # more than a plain step through the gate (the setpoint jumping onto the target) gives
    def overshoot(x, x_tgt):
        e = x - x_tgt
        e_end = np.median(e[-100:])
        return float(np.max(-(e - e_end) * np.sign(e[0] - e_end)))
    ov_az, ov_el = overshoot(az, tgt[:, 1]), overshoot(el, tgt[:, 0])
    assert ov_az < 0.01 * abs(az[0] - tgt[0, 1]) + 1e-4
    step_cmd = []
    cur = (el0, az0)
    for k in range(len(t)):
        de = float(np.clip(tgt[k, 0] + (sps[k].target_el_shaft_rad - tgt[k, 0]) - cur[0], -0.01, 0.01))
        da = float(np.clip(sps[k].target_az_shaft_rad - cur[1], -0.015, 0.015))
        cur = (cur[0] + de, cur[1] + da)
        step_cmd.append(cur)
    step_cmd = np.array(step_cmd)
    _, el_s, az_s = _through_gate_and_plant(step_cmd[:, 0], step_cmd[:, 1], el0, az0, fit)
    assert ov_el <= overshoot(el_s, tgt[:, 0]) + 1e-4


# -- the zoom backs off as the uncertainty grows ------------------------------------------------


def test_the_zoom_backs_off_as_the_track_uncertainty_grows():
    table = apparent_size_anchor_table(DEFAULT_20X_FOV_TABLE, target_span_m=2.0, frame_fraction=0.1)
    sched = ZoomScheduler(ZoomSchedulerParams(anchors=table.as_pairs()))
    # GIVEN a target at 100 m, tracked with a 1 m position sigma: no ceiling below the table
    d_table = table.zoom_for_range(100.0)
    c1 = uncertainty_ceiling_pos(DEFAULT_20X_FOV_TABLE, 1.0 / 100.0, 100.0)
    assert c1 > d_table
    # WHEN the sigma grows (coasting, then a followed prediction): 3, 6, 12 m
    cs = [uncertainty_ceiling_pos(DEFAULT_20X_FOV_TABLE, s / 100.0, 100.0) for s in (3.0, 6.0, 12.0)]
    # THEN the ceiling comes down (a wider frame) ...
    assert cs[0] > cs[1] > cs[2] and cs[1] < d_table
    # ... so the frame's half height covers 2 sigma plus the target
    vfov = 2 * math.atan(math.tan(DEFAULT_20X_FOV_TABLE.fov_for_position(cs[1]) / 2) * 9 / 16)
    assert vfov / 2 == pytest.approx(2 * 0.06 + math.atan(1.0 / 100.0), rel=1e-6)
    # AND the scheduler, zoomed in on the table, zooms out to it at once (a cap, not a
    # smoothed target), taking it over the table and over a locked camera's floor
    sched.reset(d_table, -1.0)
    d = sched.update(0.0, 100.0, None, cs[1])
    assert d.desired_pos == pytest.approx(cs[1]) and d.send and d.target_pos == round(cs[1])
    assert sched.update(0.1, 100.0, d_table + 2000.0, cs[1]).desired_pos == pytest.approx(cs[1])
    assert sched.update(0.2, 100.0, None, c1).desired_pos == pytest.approx(d_table)
    # unknown uncertainty: no ceiling
    assert uncertainty_ceiling_pos(DEFAULT_20X_FOV_TABLE, math.nan, 100.0) is None
    assert sched.update(0.3, 100.0, None, None).desired_pos == pytest.approx(d_table)
