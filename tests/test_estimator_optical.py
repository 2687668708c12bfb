"""The estimator service fuses optical/detection bearings (a real process, a real
Zenoh router): GIVEN GPS fixes with a 3 m bias and detections of the true
target, WHEN both are published, THEN track/state says optically locked,
carries the bias estimate and points at the true target; a detection far
from the prediction is refused with a bearing_rejected event."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.camera import offset_of_direction
from common.geodesy import Site
from common.pointing.mount import MountModel

pytestmark = pytest.mark.slow

SITE = Site(52.0, 0.1, 20.0, "hae", 0.0)
TRUE_POS = np.array([20.0, 100.0, 40.0])
BIAS = np.array([3.0, 0.0, 0.0])       # across the line of sight (~1.6 deg)


def test_estimator_fuses_detections_and_gates_a_wrong_one(procs, bus, tmp_path):
    cfg = tmp_path / "est.toml"
    cfg.write_text(f"[site]\nlat_deg = {SITE.lat_deg}\nlon_deg = {SITE.lon_deg}\n"
                   f"height_m = {SITE.height_m}\nheight_datum = \"hae\"\ngeoid_sep_m = 0.0\n")
    lock = threading.Lock()
    states, events = [], []

    def on_state(m, _k):
        with lock:
            states.append(m)

    def on_event(m, _k):
        with lock:
            events.append(m)

    bus.subscribe(T.TRACK_STATE, on_state)
    bus.subscribe(T.TRACK_EVENT, on_event)
    statuses = []
    bus.subscribe(T.SVC_STATUS, lambda m, _k: statuses.append(m), instance="estimator")
    pub_fix = bus.publisher(T.RADIO_FIX)
    pub_det = bus.publisher(T.OPTICAL_DETECTION)
    procs.start("run", "estimator", "-c", str(cfg), name="estimator")
    assert bus.wait_for_alive(["estimator"], 60), procs.dump()
    assert pub_fix.wait_for_subscribers(30) and pub_det.wait_for_subscribers(30), procs.dump()

    mount = MountModel()
    rng = np.random.default_rng(4)
    lat, lon, h = SITE.enu_to_geodetic(TRUE_POS + BIAS)
    el, az = mount.direction_to_shafts(tuple(TRUE_POS))
    t0 = time.time_ns()
    frame = 0
    for k in range(60):               # 6 s of 10 Hz fixes, 20 Hz detections
        t = time.time_ns()
        noise = rng.normal(0.0, 0.3, 3)
        la, lo, hh = SITE.enu_to_geodetic(TRUE_POS + BIAS + noise)
        pub_fix.put(M.BeaconFix(t_sample_ns=t - 20_000_000, beacon_id=1, frame_id=k,
                                frame_version=2, time_source="gps", t_rx_ns=t, lat_deg=float(la),
                                lon_deg=float(lo), alt_hae_m=float(hh), vel_enu_mps=(0.0, 0.0, 0.0),
                                fix_type=3, fix_valid=True, hdop=0.9, h_acc_m=2.5, v_acc_m=5.0,
                                s_acc_mps=0.1, num_sv=18))
        for j in range(2):
            frame += 1
            # the boresight a little off the target; the offset says where it is
            el_b, az_b = el + 0.004, az - 0.006
            ox, oy = offset_of_direction(az_b, el_b, tuple(TRUE_POS), mount)
            pub_det.put(M.OpticalDetection(
                t_sample_ns=time.time_ns() - 80_000_000, frame_counter=frame, found=True,
                az_shaft_rad=az_b, el_shaft_rad=el_b, offset_x_rad=ox, offset_y_rad=oy,
                sigma_x_rad=3e-4, sigma_y_rad=3e-4, confidence=0.9, lock_state="tracking"))
            time.sleep(0.05)
    assert wait_until(lambda: any(m.optical_status == "locked" for m in list(states)), 10), \
        procs.dump()
    # its inputs' freshness in the status (common/freshness.py, the registry's limits):
    # while fed, both alive; once the fixes stop, radio/fix (the target source's) is a
    # problem, optical/detection only shown
    fed = [m for m in list(statuses) if m.info.get("in radio/fix", "").startswith("alive")
           and m.info.get("in optical/detection", "").startswith("alive")]
    assert fed, [m.info for m in statuses[-3:]]
    assert wait_until(lambda: any("no recent message on radio/fix (expected every 0.5 s)" in p
                                  for p in statuses[-1].problems), 15), statuses[-1:]
    assert not any("optical/detection" in p for m in list(statuses) for p in m.problems)
    with lock:
        last = [m for m in states if m.optical_status == "locked"][-1]
    # the published track points at the true target, not at the biased GPS
    assert last.optical_since_ns > t0 - 100_000_000   # the first capture time
    b = np.array(last.gps_bias_enu_m)
    assert abs(b[0] - BIAS[0]) < 1.0, b
    pos = np.array(last.pos_enu_m)
    err = math.degrees(math.acos(float(pos @ TRUE_POS) / np.linalg.norm(pos) / np.linalg.norm(TRUE_POS)))
    assert err < 0.5, err

    # a detection 5 deg off (a bird) is refused by the gate, as an event
    el_b, az_b = el, az
    pub_det.put(M.OpticalDetection(
        t_sample_ns=time.time_ns() - 80_000_000, frame_counter=9999, found=True,
        az_shaft_rad=az_b, el_shaft_rad=el_b, offset_x_rad=math.radians(5.0), offset_y_rad=0.0,
        sigma_x_rad=3e-4, sigma_y_rad=3e-4, confidence=0.9, lock_state="tracking"))
    # and a NaN one is refused too
    pub_det.put(M.OpticalDetection(
        t_sample_ns=time.time_ns(), frame_counter=10000, found=True, az_shaft_rad=math.nan,
        el_shaft_rad=el_b, offset_x_rad=0.0, offset_y_rad=0.0, sigma_x_rad=3e-4,
        sigma_y_rad=3e-4))
    assert wait_until(lambda: {e.gate for e in list(events) if e.kind == "bearing_rejected"}
                      >= {"mahalanobis", "nonfinite"}, 10), [e for e in events][-5:]
    # the service goes on: the optical status goes lost without detections
    assert wait_until(lambda: list(states)[-1].optical_status == "lost", 10)
    assert any(e.kind == "optical_status" and e.status == "lost" for e in list(events))
