"""Fault state machine: each tier on scripted velocity traces, in both of our
firmware's modes (isolated, board_halt); the original firmware's machine:
tests/test_original_boards.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.models.fault_machine import DUMP_LEN, FaultMachine, FaultState

DT_S = 0.001  # 1 kHz ticks


def run(mode, t_end_s, vel_el=0.0, vel_az=0.0, angle_el=None, angle_az=None):
    """Tick a machine over [0, t_end_s); velocities are arrays or functions of t.
    Angles default to the integral of the velocity (a real shaft)."""
    t = np.arange(0.0, t_end_s, DT_S)

    def arr(v):
        return v(t) if callable(v) else np.broadcast_to(np.asarray(v, dtype=float), t.shape).copy()

    ve, va = arr(vel_el), arr(vel_az)
    ae = np.cumsum(ve) * DT_S if angle_el is None else arr(angle_el)
    aa = np.cumsum(va) * DT_S if angle_az is None else arr(angle_az)
    fm = FaultMachine(mode)
    return t, fm, fm.run(t, ve, ae, va, aa, 0.46, 0.0)


def lines_of(trace):
    return [ln for _, ln in trace.lines]


def first_tick(trace, text):
    return next(i for i, ln in trace.lines if ln.startswith(text))


def spikes(t_spikes_s, vel=50.0):
    """A velocity trace that is 0 except single-tick spikes at the given times."""
    def f(t):
        v = np.zeros_like(t)
        for ts in t_spikes_s:
            v[int(round(ts / DT_S))] = vel
        return v
    return f


@pytest.mark.parametrize("mode", ["board_halt", "isolated"])
def test_spike_glitch_hold_then_recovery(mode):
    t, fm, tr = run(mode, 4.0, vel_el=spikes([1.0]), angle_el=0.0)
    lines = lines_of(tr)
    assert lines[0] == "SPIKE [E] #1"
    assert lines[1] == "=FAULT DUMP [E]: vel\tangle\tVq"
    assert len([ln for ln in lines if "\t" in ln and not ln.startswith("=")]) == DUMP_LEN
    assert lines[1 + DUMP_LEN] == "50.000\t0.0000\t0.460"  # the spike tick itself, last
    assert "GLITCH [E]: recovered after 2000ms" in lines
    i_spike, i_rec = first_tick(tr, "SPIKE"), first_tick(tr, "GLITCH [E]: recovered")
    assert t[i_rec] - t[i_spike] == pytest.approx(2.0)
    assert np.all(tr.el_state[i_spike:i_rec] == FaultState.GLITCH_HOLD)
    assert tr.el_state[i_rec] == FaultState.RUNNING
    assert np.all(tr.az_state == FaultState.RUNNING)  # the other axis is untouched
    assert fm.el.spikes == 1 and fm.el.runaways == 0


def test_glitch_hold_extends_while_moving_and_reports_resume_angle():
    # spike at 1 s, then the shaft keeps moving at 5 rad/s until 3.5 s
    def vel(t):
        v = np.where((t > 1.0) & (t < 3.5), 5.0, 0.0)
        v[int(round(1.0 / DT_S))] = 45.0
        return v

    fm = FaultMachine("board_halt")
    got = []
    t = np.arange(0.0, 6.0, DT_S)
    v = vel(t)
    ang = np.cumsum(v) * DT_S
    for ti, vi, ai in zip(t, v, ang):
        r = fm.tick(ti, vi, ai, 0.0, 0.0)
        got.extend(r.lines)
        if r.resumed:
            resumed = (ti, r.resumed)
    assert "GLITCH [E]: hold extended, vel 5.000" in got
    assert "GLITCH [E]: recovered after 4000ms" in got
    assert resumed[0] == pytest.approx(5.0)
    assert resumed[1]["el"] == pytest.approx(ang[-1])


@pytest.mark.parametrize("mode", ["board_halt", "isolated"])
def test_runaway_needs_time_and_travel(mode):
    # 20 rad/s from 1 s: armed at 1.0, travel > 1 rad long before 0.5 s -> runaway at 1.5 s
    t, fm, tr = run(mode, 6.0, vel_az=lambda t: np.where((t >= 1.0) & (t < 3.0), 20.0, 0.0))
    assert t[first_tick(tr, "RUNAWAY [A] #1")] == pytest.approx(1.5)
    assert t[first_tick(tr, "RUNAWAY [A]: resumed after 2000ms")] == pytest.approx(3.5)
    assert fm.az.runaways == 1 and fm.az.state == FaultState.RUNNING
    i = first_tick(tr, "RUNAWAY [A] #1")
    assert tr.az_state[i] == FaultState.RUNAWAY_PAUSE
    assert np.all(tr.el_state == FaultState.RUNNING)


def test_runaway_waits_for_one_radian_of_travel():
    # 16 rad/s measured, but the shaft creeps at 1.5 rad/s: travel > 1 rad after 0.667 s
    t, fm, tr = run("board_halt", 3.0, vel_el=lambda t: np.where(t >= 1.0, 16.0, 0.0),
                    angle_el=lambda t: np.where(t >= 1.0, 1.5 * (t - 1.0), 0.0))
    assert t[first_tick(tr, "RUNAWAY [E] #1")] == pytest.approx(1.0 + 1.0 / 1.5, abs=1.5 * DT_S)


def test_high_speed_without_travel_is_a_glitch_not_a_runaway():
    t, fm, tr = run("board_halt", 3.0, vel_el=lambda t: np.where(t >= 0.5, 30.0, 0.0), angle_el=0.2)
    assert lines_of(tr) == []
    assert fm.el.armed and np.all(tr.el_state == FaultState.RUNNING)


def test_watchdog_disarms_when_speed_drops():
    # 20 rad/s in bursts of 0.4 s separated by one slow tick: never 0.5 s unbroken
    def vel(t):
        v = np.where(t >= 1.0, 20.0, 0.0)
        v[(np.round((t - 1.0) / DT_S).astype(int) % 400 == 399)] = 10.0
        return v

    t, fm, tr = run("board_halt", 5.0, vel_el=vel)
    assert lines_of(tr) == [] and fm.el.runaways == 0


def test_exact_threshold_inequalities():
    fm = FaultMachine("isolated")
    assert fm.tick(0.0, 40.0, 0.0, 0.0, 0.0).lines == []  # > 40, not >= 40
    assert fm.tick(0.001, 40.0001, 0.0, 0.0, 0.0).lines[0] == "SPIKE [E] #1"
    # at the 2 s checkpoint, |vel| == 3 is still moving (< 3 needed)
    r = fm.tick(2.001, 3.0, 0.0, 0.0, 0.0)
    assert r.lines == ["GLITCH [E]: hold extended, vel 3.000"]
    r = fm.tick(4.001, -2.999, 0.0, 0.0, 0.0)
    assert r.lines == ["GLITCH [E]: recovered after 4000ms"]
    # runaway: |vel| == 15 does not arm
    for k in range(1000):
        assert fm.tick(5.0 + k * DT_S, 0.0, 0.0, 15.0, k * 0.015).lines == []


@pytest.mark.parametrize("mode,az_halted", [("board_halt", True), ("isolated", False)])
def test_tier3_runaways(mode, az_halted):
    # four runaways on elevation: the fourth halts
    def vel(t):
        return np.where((np.mod(t, 5.0) >= 1.0) & (np.mod(t, 5.0) < 2.0), 20.0, 0.0)

    t, fm, tr = run(mode, 20.0, vel_el=vel, vel_az=0.5)
    lines = lines_of(tr)
    assert [ln for ln in lines if ln.startswith("RUNAWAY [E] #")] == [f"RUNAWAY [E] #{i}" for i in (1, 2, 3, 4)]
    assert "HALT [E]: runaways > 3" in lines
    assert fm.el.state == FaultState.HALTED
    assert (fm.az.state == FaultState.HALTED) == az_halted
    assert ("HALT [A]: board halted by [E]" in lines) == az_halted
    assert fm.board_halted == az_halted
    i = first_tick(tr, "HALT [E]")
    assert np.all(tr.el_state[i:] == FaultState.HALTED)


@pytest.mark.parametrize("mode", ["board_halt", "isolated"])
def test_tier3_spikes(mode):
    t_sp = [1.0 + 2.5 * k for k in range(11)]  # each after the previous hold has recovered
    t, fm, tr = run(mode, 30.0, vel_az=spikes(t_sp, vel=-60.0), angle_az=0.0)
    lines = lines_of(tr)
    assert [ln for ln in lines if ln.startswith("SPIKE")] == [f"SPIKE [A] #{i}" for i in range(1, 12)]
    assert lines.count("GLITCH [A]: recovered after 2000ms") == 10
    assert "HALT [A]: spikes > 10" in lines
    assert t[first_tick(tr, "HALT [A]")] == pytest.approx(t_sp[-1])
    assert fm.az.state == FaultState.HALTED
    if mode == "board_halt":
        assert fm.el.state == FaultState.HALTED and "HALT [E]: board halted by [A]" in lines
    else:
        assert fm.el.state == FaultState.RUNNING


@pytest.mark.parametrize("mode", ["board_halt", "isolated"])
def test_tier3_thirty_seconds_in_glitch_hold(mode):
    def vel(t):
        v = np.where(t > 1.0, 4.0, 0.0)  # never slows below 3 rad/s after the spike
        v[int(round(1.0 / DT_S))] = 41.0
        return v

    t, fm, tr = run(mode, 33.0, vel_el=vel, angle_el=0.0)
    lines = lines_of(tr)
    assert lines.count("GLITCH [E]: hold extended, vel 4.000") == 14
    assert t[first_tick(tr, "HALT [E]: glitch hold > 30s")] == pytest.approx(31.0)
    assert (fm.az.state == FaultState.HALTED) == (mode == "board_halt")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-80.0, 80.0, allow_nan=False), min_size=1, max_size=400),
       st.sampled_from(["board_halt", "isolated"]))
def test_property_states_valid_and_halt_absorbing(vels, mode):
    fm = FaultMachine(mode)
    halted = {"el": False, "az": False}
    prev = (0, 0)
    ang = 0.0
    for k, v in enumerate(vels):
        ang += v * 0.01
        r = fm.tick(k * 0.01, v, ang, -0.5 * v, -0.5 * ang)
        counts = (fm.el.spikes + fm.az.spikes, fm.el.runaways + fm.az.runaways)
        assert counts[0] >= prev[0] and counts[1] >= prev[1]
        prev = counts
        for name, state in r.states.items():
            assert state in FaultState
            if halted[name]:
                assert state == FaultState.HALTED  # a halt is permanent
            halted[name] = state == FaultState.HALTED
            assert fm.axis(name).enabled == (state == FaultState.RUNNING)
        if mode == "board_halt":
            assert halted["el"] == halted["az"]  # the board halts as a whole
        for ln in r.lines:
            assert ln.startswith(("SPIKE [", "RUNAWAY [", "GLITCH [", "HALT [", "=FAULT DUMP [")) or \
                ln.count("\t") == 2


def test_bad_mode_and_time_order_refused():
    with pytest.raises(ValueError, match="mode"):
        FaultMachine("lenient")
    fm = FaultMachine()
    fm.tick(1.0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="before"):
        fm.tick(0.5, 0, 0, 0, 0)
