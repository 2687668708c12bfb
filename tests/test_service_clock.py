"""A service stepped in simulated time: the runtime's clock (common/runtime.py
ServiceContext.clock, a ManualClock) drives its paced loop, its message stamps,
its freshness monitor and its status timer, so a timing rule is asserted on
the clock, exactly, whatever the load of the machine (#24 item 6).

The pointing service runs in this process on a real Zenoh session of the
test's router; the test publishes track samples and steps the clock."""

from __future__ import annotations

import threading

import pytest

from common import messages as M
from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.pointing.law import PointingParams
from common.runtime import LiveParams, ManualClock, ServiceContext, Status
from services.pointing.service import PointingConfig, run

EPOCH_NS = 1_800_000_000 * 10**9     # the simulated station clock starts here
STEP_S = 0.006                       # a little over one 200 Hz period: one tick per step


@pytest.fixture
def stepped_pointing(router, site, tmp_path):
    """The pointing service's run() on a blocking ManualClock; yields (clock, cfg)."""
    cfg_bus = BusConfig(site=site, host="tester", connect=[router])
    session = open_session(cfg_bus, stop=threading.Event())
    svc_bus = Bus(session, cfg_bus, "pointing")
    clock = ManualClock(epoch_ns=EPOCH_NS, blocking=True)
    ctx = ServiceContext(status=Status(svc_bus, "pointing", clock),
                         params=LiveParams(svc_bus, "pointing", str(tmp_path)), clock=clock)
    cfg = PointingConfig(law=PointingParams(staleness_s=0.3))
    stop = threading.Event()
    th = threading.Thread(target=run, args=(cfg, svc_bus), kwargs={"stop": stop, "ctx": ctx},
                          daemon=True)
    ctx.status.run_publisher(stop)
    th.start()
    yield clock, cfg
    stop.set()
    clock.release()
    th.join(10.0)
    assert not th.is_alive(), "the stepped service did not stop"
    ctx.params.close()
    svc_bus.close()
    session.close()


def test_pointing_holds_exactly_when_the_sample_is_older_than_staleness_on_its_clock(
        stepped_pointing, bus):
    """GIVEN the pointing service stepped on a ManualClock, staleness_s = 0.3 s
    WHEN one track sample stamped at the clock's time arrives and the clock is
    then stepped 6 ms at a time, each step waiting for the service's setpoint
    THEN every setpoint stamped less than 0.3 s after the sample follows it
    (mode tracking, its track_seq), every later one holds (hold-stale, no
    track named), the first hold comes within one step of the limit, and the
    status shows the monitor's verdict (sample age STALE, limit 0.3 s); the
    status comes once a simulated second."""
    clock, cfg = stepped_pointing
    sps: list[M.GimbalSetpoint] = []
    statuses: list[M.ServiceStatus] = []
    bus.subscribe(T.POINTING_SETPOINT, lambda m, _k: sps.append(m))
    bus.subscribe(T.SVC_STATUS, lambda m, _k: statuses.append(m), instance="pointing")
    pub = bus.publisher(T.TRACK_STATE)
    assert pub.wait_for_subscribers(30), "the pointing service never subscribed track/state"
    t0_ns = clock.time_ns()
    sample = M.TrackState(t_sample_ns=t0_ns, status="tracking", pos_enu_m=(50.0, 400.0, 80.0),
                          vel_enu_mps=(5.0, 0.0, 0.0))
    # until the service's setpoints reach us (its publisher may match us a moment later)
    assert wait_until(lambda: (pub.put(sample), any(s.track_seq >= 0 for s in sps))[1], 30, 0.2), sps
    limit_ns = round(cfg.law.staleness_s * 1e9)
    while clock.time_ns() - t0_ns < limit_ns + 20 * round(STEP_S * 1e9):
        clock.advance(STEP_S)
        now_ns = clock.time_ns()
        assert wait_until(lambda: sps and sps[-1].t_sample_ns >= now_ns, 20), (now_ns, sps[-1:])
    stepped = [s for s in sps if s.t_sample_ns > t0_ns]
    # (station seconds are floats: at this epoch they resolve ~0.2 us, so a setpoint
    # within 1 us of the limit may go either way)
    following = [s for s in stepped if s.t_sample_ns - t0_ns < limit_ns - 1000]
    held = [s for s in stepped if s.t_sample_ns - t0_ns > limit_ns + 1000]
    assert len(following) >= 45 and len(held) >= 15, (len(following), len(held))
    assert all(s.mode == "tracking" and s.track_seq >= 0 for s in following), [(s.t_sample_ns - t0_ns, s.mode, s.track_seq, s.reason) for s in following if s.mode != "tracking" or s.track_seq < 0][:5]
    assert all(s.mode == "hold-stale" and s.track_seq == -1 for s in held)
    assert held[0].t_sample_ns - t0_ns <= limit_ns + round(STEP_S * 1e9)
    # the status: once a simulated second (none yet after ~0.42 s), then the verdict shown
    assert not any(st.uptime_s >= 1.0 for st in statuses)
    while clock.now() < 1.05:
        clock.advance(0.05)
        now_ns = clock.time_ns()
        assert wait_until(lambda: sps[-1].t_sample_ns >= now_ns, 20), (now_ns, sps[-1:])
    assert wait_until(lambda: any(st.uptime_s >= 1.0 for st in statuses), 20), statuses[-1:]
    st = [st for st in statuses if st.uptime_s >= 1.0][-1]
    assert "STALE, limit 0.3 s" in st.info["in track/state"], st.info
    assert any("track stale" in p for p in st.problems), st.problems



def test_a_blocking_manual_clock_waits_for_the_test_to_step_it():
    """GIVEN a blocking ManualClock WHEN a thread waits 1 s on it THEN the wait
    ends only when another thread has advanced the clock by 1 s (or the event is
    set, or the clock is released), and time_ns is the epoch plus the clock."""
    clock = ManualClock(epoch_ns=EPOCH_NS, blocking=True)
    ev, done = threading.Event(), []
    th = threading.Thread(target=lambda: done.append(clock.wait(ev, 1.0)), daemon=True)
    th.start()
    clock.advance(0.6)
    th.join(0.2)
    assert th.is_alive() and not done            # 0.6 s of the 1 s: still waiting
    clock.advance(0.4)
    th.join(10.0)
    assert done == [False] and clock.time_ns() == EPOCH_NS + 1_000_000_000
    th = threading.Thread(target=lambda: done.append(clock.wait(ev, 5.0)), daemon=True)
    th.start()
    ev.set()
    th.join(10.0)
    assert done[-1] is True and clock.now() == 1.0   # woken: the time does not move
    ev.clear()
    th = threading.Thread(target=lambda: done.append(clock.wait(ev, 5.0)), daemon=True)
    th.start()
    clock.release()
    th.join(10.0)
    assert not th.is_alive() and done[-1] is False  # released: every wait returns
