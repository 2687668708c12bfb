"""Unwinds are visible: from the pointing law's one-tick `az_unwind` note to
the setpoint message, the pointing service's status and the operator's
`tracker status` (common/pointing/unwind.py, services/pointing)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.pointing import PointingLaw, PointingParams, TrackSample, TravelLimits
from common.pointing.unwind import UNWIND_DONE_RAD, UnwindWatch
from services.pointing.service import setpoint_msg

TICK_S = 0.005
R_M, W_RAD_S = 800.0, 1.0


def traj(t):
    az = W_RAD_S * t
    return ((R_M * math.sin(az), R_M * math.cos(az), 150.0),
            (R_M * W_RAD_S * math.cos(az), -R_M * W_RAD_S * math.sin(az), 0.0))


def test_the_unwind_is_marked_from_the_jump_until_the_output_caught_up():
    lim = TravelLimits(az_min_rad=-1.5 * math.pi, az_max_rad=1.5 * math.pi)
    law = PointingLaw(PointingParams(latency_s=0.0), limits=lim)
    watch = UnwindWatch()
    sps = []
    for k in range(int(10.0 / TICK_S)):  # one unwind (at ~4.7 s; the next would be ~6.3 s later)
        t = k * TICK_S
        if k % 2 == 0:
            pos, vel = traj(t)
            sp = law.on_track(TrackSample(k, t, pos, vel, "tracking"), t)
        else:
            sp = law.tick(t)
        sps.append(watch.apply(sp, t))
    marked = np.array(["az_unwind" in s.notes for s in sps])
    tgt = np.array([s.target_az_shaft_rad for s in sps])
    out = np.array([s.az_shaft_rad for s in sps])
    k0 = int(np.flatnonzero(np.abs(np.diff(tgt)) > 0.1)[0]) + 1  # the tick the target jumps
    k1 = k0 + int(np.flatnonzero(np.abs(out[k0:] - tgt[k0:]) < UNWIND_DONE_RAD)[0])  # caught up
    # marked exactly from the jump until the output caught up with the target
    assert not marked[:k0].any() and marked[k0:k1].all() and not marked[k1:].any()
    assert (k1 - k0) * TICK_S > 1.0  # a whole turn takes the filter seconds: the reason
    assert watch.count == 1 and watch.total_s(10.0) == pytest.approx((k1 - k0) * TICK_S, abs=0.006)
    assert sps[k0 + 10].reason.startswith("unwinding azimuth ")
    assert "outside travel, one turn back" in sps[k0 + 10].reason
    assert sps[k0 + 10].mode == "tracking"  # still tracking, but says it is unwinding
    msg = setpoint_msg(sps[k0 + 10], 0, {})
    assert msg.unwinding and msg.reason == sps[k0 + 10].reason and "az_unwind" in msg.notes.split(",")
    after = setpoint_msg(sps[-1], 0, {})
    assert not after.unwinding and after.reason == ""
    ev = watch.drain_events()
    assert ev[0].startswith("unwinding azimuth") and ev[1].startswith("azimuth unwind done after")
    # an old payload without the new fields still decodes (added within the version)
    d = after.to_dict()
    del d["unwinding"], d["notes"]
    assert M.GimbalSetpoint.from_dict(d).unwinding is False


@pytest.mark.slow
def test_the_unwind_is_visible_in_the_setpoint_and_the_status(procs, bus, tmp_path, capsys):
    """The pointing service fed a fast-circling track with +-270 deg of travel."""
    got = {"sp": [], "st": []}
    lock = threading.Lock()

    def rec(name):
        def f(m, _k):
            with lock:
                got[name].append(m)
        return f

    bus.subscribe(T.POINTING_SETPOINT, rec("sp"))
    bus.subscribe(T.SVC_STATUS, rec("st"))
    cfg = tmp_path / "p.toml"
    cfg.write_text(f"[travel]\naz_min_rad = {-1.5 * math.pi!r}\naz_max_rad = {1.5 * math.pi!r}\n"
                   "[pointing.law]\nlatency_s = 0.0\n")
    procs.start("run", "pointing", "-c", str(cfg), name="pointing")
    assert bus.wait_for_alive(["pointing"], 30), procs.dump()
    pub = bus.publisher(T.TRACK_STATE)
    assert pub.wait_for_subscribers(10), procs.dump()
    t0 = time.time()
    while time.time() - t0 < 9.0 and not any(s.unwinding for s in list(got["sp"])):
        t = time.time() - t0
        pos, vel = traj(t)
        pub.put(M.TrackState(t_sample_ns=time.time_ns(), status="tracking", pos_enu_m=pos, vel_enu_mps=vel))
        time.sleep(0.01)
    with lock:
        unw = [s for s in got["sp"] if s.unwinding]
    assert unw, procs.dump()
    assert unw[0].mode == "tracking" and unw[0].reason.startswith("unwinding azimuth")
    # keep feeding while the status (5 Hz) reports it
    seen = False
    t_end = time.time() + 3.0
    while time.time() < t_end and not seen:
        t = time.time() - t0
        pos, vel = traj(t)
        pub.put(M.TrackState(t_sample_ns=time.time_ns(), status="tracking", pos_enu_m=pos, vel_enu_mps=vel))
        time.sleep(0.01)
        with lock:
            seen = any(s.instance == "pointing" and str(s.info.get("unwinding", "")).startswith("unwinding")
                       for s in got["st"])
    assert seen, procs.dump()
    assert wait_until(lambda: any(s.instance == "pointing" and s.counters.get("unwinds", 0) >= 1
                                  for s in list(got["st"])), 5)


def test_the_live_summary_reports_unwinding_apart_from_the_tracking_error():
    from pathlib import Path

    from common.pointing.mount import MountModel
    from services.sim.system import Summary

    s = Summary(site=None, mount=MountModel())
    s.truth = M.TruthState(pos_enu_m=(0.0, 100.0, 0.0))  # due north, level
    s.on_sim_gimbal(M.SimGimbal(el_shaft_rad=0.0, az_shaft_rad=0.0), "")
    s.on_setpoint(M.GimbalSetpoint(t_sample_ns=1_000_000_000, unwinding=True, mode="tracking",
                                   reason="unwinding azimuth 4.70 -> -1.58 rad: ..."), "")
    s.on_sim_gimbal(M.SimGimbal(el_shaft_rad=0.0, az_shaft_rad=math.pi), "")  # 180 deg off, swinging
    screen = s.screen(5.0, Path("/tmp/x"), None)
    assert "UNWINDING: unwinding azimuth 4.70 -> -1.58 rad" in screen
    s.on_setpoint(M.GimbalSetpoint(t_sample_ns=3_500_000_000, unwinding=False, mode="tracking"), "")
    s.on_sim_gimbal(M.SimGimbal(el_shaft_rad=0.0, az_shaft_rad=0.0), "")
    assert s.errors_deg == pytest.approx([0.0, 0.0], abs=1e-6)  # the 180 deg sample is not in the RMS
    assert s.unwind_errors_deg == pytest.approx([180.0])
    assert s.unwinds == 1 and s.unwind_time_s(0) == pytest.approx(2.5)
    assert "unwinds  1, 2.5 s spent unwinding" in s.screen(6.0, Path("/tmp/x"), None)
