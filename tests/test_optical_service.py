"""The optical service end to end with real processes: `tracker sim camera`
-> MJPEG over HTTP -> `tracker run optical` -> optical/detection paired
with sim/frame by the frame counter; a missing source reported, nothing
published; bad configuration refused with the key named."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time

import pytest

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.camera import CameraModel
from common.pointing import MountModel
from tests.conftest import ROOT, free_port

ZOOM = 0x2000


def _start_sim_camera(procs, *extra):
    p = procs.start("sim", "camera", *extra)
    got = {}

    def have_url():
        for line in p.output().splitlines():
            if line.startswith("camera video: "):
                got["url"] = line.split(": ", 1)[1].strip()
                return True
        return False

    assert wait_until(have_url, 40), procs.dump()
    return p, got["url"]


class _World:
    """The target hovering at a known place (sim/truth), the true gimbal a
    little off it (sim/gimbal), the measured shafts (gimbal/feedback) and a
    track with a GPS-like bias (track/state), as the simulators, the gimbal
    service and the estimator would publish them."""

    def __init__(self, bus, pos, bias_m=(3.0, -2.0, 1.0)):
        self.pubs = {t: bus.publisher(t) for t in (T.SIM_TRUTH, T.SIM_GIMBAL, T.GIMBAL_FEEDBACK, T.TRACK_STATE)}
        self.pos = tuple(float(x) for x in pos)
        el, az = MountModel().direction_to_shafts(self.pos)
        self.el, self.az = el + 0.004, az - 0.006
        self.track_pos = tuple(p + b for p, b in zip(self.pos, bias_m))
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
        while not self.stop.wait(0.01):
            t = time.time_ns()
            self.pubs[T.SIM_TRUTH].put(M.TruthState(t_sample_ns=t, pos_enu_m=self.pos, quat_wxyz=q, scenario="test"))
            self.pubs[T.SIM_GIMBAL].put(M.SimGimbal(t_sample_ns=t, el_shaft_rad=self.el, az_shaft_rad=self.az))
            self.pubs[T.GIMBAL_FEEDBACK].put(M.GimbalFeedback(t_sample_ns=t, el_shaft_rad=self.el,
                                                              az_shaft_rad=self.az))
            self.pubs[T.TRACK_STATE].put(M.TrackState(
                t_sample_ns=t, status="tracking", pos_enu_m=self.track_pos, vel_enu_mps=(0.0, 0.0, 0.0),
                cov_m=[4.0 if i % 7 == 0 else 0.0 for i in range(36)]))


def test_sim_camera_to_optical_detection_paired_with_truth_and_locked(procs, bus):
    """GIVEN the camera simulator rendering a hovering target and the optical
    service reading its stream, with gimbal feedback and a biased track
    WHEN detections arrive THEN each pairs with exactly one sim/frame by the
    frame counter, the lock is acquired, and the locked detections sit on
    the truth centroid (within 1 px) with the boresight and FOV they used."""
    truth, dets, previews = {}, {}, []
    bus.subscribe(T.SIM_FRAME, lambda m, k: truth.__setitem__(m.frame_counter, m))
    bus.subscribe(T.OPTICAL_DETECTION, lambda m, k: dets.__setitem__(m.frame_counter, m))
    bus.subscribe(T.OPTICAL_PREVIEW, lambda m, k: previews.append(m))
    _, url = _start_sim_camera(procs, "--set", "optical.cloud_count=0", "--fps", "10",
                               "--width", "320", "--height", "180", "--zoom", str(ZOOM))
    hfov_deg = math.degrees(CameraModel(320, 180).hfov_rad(ZOOM))
    procs.start("run", "optical", "--set", f'optical.video.source="{url}"', "--set", "optical.width_px=320",
                "--set", "optical.height_px=180", "--set", f"optical.hfov_default_deg={hfov_deg}",
                "--set", "optical.preview_rate_hz=2")
    assert bus.wait_for_alive(["sim-camera", "optical"], 40), procs.dump()
    world = _World(bus, (60.0, 150.0, 40.0))
    try:
        def locked_frames():
            return [k for k, d in dets.items() if d.found and d.lock_state == "tracking" and k in truth]
        assert wait_until(lambda: len(locked_frames()) >= 10, 40), (procs.dump(), list(dets.values())[-3:])
        assert wait_until(lambda: len(previews) >= 2, 10)
        # `tracker status` shows the lock, the rates and the drops
        env = {"TRACKER_CONNECT": procs.endpoint, "TRACKER_SITE": procs.site, "PATH": "/usr/bin:/bin"}
        r = subprocess.run([sys.executable, "-m", "services.cli", "status", "--wait", "1.5"], cwd=ROOT,
                           env=env, capture_output=True, text=True, timeout=60)
        line = [ln for ln in r.stdout.splitlines() if ln.startswith("optical ")]
        assert r.returncode == 0 and line, r.stdout + r.stderr
        assert "lock tracking" in line[0] and "frames/s" in line[0] and "dropped" in line[0], line
    finally:
        world.stop.set()
    ks = locked_frames()
    for k in ks:
        d, tr = dets[k], truth[k]
        assert d.t_sample_ns == tr.t_capture_ns
        assert math.hypot(d.centroid_x_px - tr.centroid_u_px, d.centroid_y_px - tr.centroid_v_px) < 1.0, (d, tr)
        assert d.az_shaft_rad == pytest.approx(world.az) and d.el_shaft_rad == pytest.approx(world.el)
        assert d.fov_h_rad == pytest.approx(math.radians(hfov_deg)) and d.track_seq > 0
        assert d.sigma_x_rad > 0 and 0.0 < d.confidence <= 1.0
        # the offset is the truth's (camera model), to the sigma's order
        assert abs(d.offset_x_rad - tr.target_offset_x_rad) < 0.01 and abs(d.offset_y_rad - tr.target_offset_y_rad) < 0.01
    counters = sorted(dets)
    assert len(counters) == len(set(counters))
    p = previews[-1]
    assert p.jpeg[:2] == b"\xff\xd8" and p.width_px <= 320


def test_missing_source_is_reported_and_nothing_is_published(procs, bus):
    dets, statuses = [], []
    bus.subscribe(T.OPTICAL_DETECTION, lambda m, k: dets.append(m))
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m) if m.service == "optical" else None)
    url = f"http://127.0.0.1:{free_port()}/video.mjpg"
    procs.start("run", "optical", "--set", f'optical.video.source="{url}"',
                "--set", "optical.video.reopen_interval_s=0.2")
    assert bus.wait_for_alive(["optical"], 30), procs.dump()
    assert wait_until(lambda: any(any("video" in pr and url in pr for pr in s.problems) for s in statuses), 20), \
        (procs.dump(), statuses[-1:] if statuses else None)
    assert dets == []
    s = statuses[-1]
    assert s.info.get("video_state") in ("missing", "opening", "error")


def test_bad_config_is_refused_with_the_key(procs):
    p = procs.start("run", "optical", "--set", "optical.lock.coast_s=-1")
    assert wait_until(lambda: not p.alive(), 30)
    assert "coast_s" in p.output() and "Traceback" not in p.output()
    p2 = procs.start("run", "optical", "--set", "optical.preview_quality=500")
    assert wait_until(lambda: not p2.alive(), 30)
    assert "preview_quality" in p2.output() and "Traceback" not in p2.output()


def test_a_stalled_source_is_reported_and_no_stale_detection_is_published(procs, bus):
    """GIVEN the optical service on the camera simulator's stream WHEN the
    simulator freezes (SIGSTOP) THEN the service reports the stalled source
    and publishes nothing meanwhile; WHEN it resumes THEN detections come
    again, each newer than the last before the stall and fresh."""
    import signal
    dets, statuses = [], []
    bus.subscribe(T.OPTICAL_DETECTION, lambda m, k: dets.append((time.time_ns(), m)))
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m) if m.service == "optical" else None)
    cam, url = _start_sim_camera(procs, "--set", "optical.cloud_count=0", "--fps", "10",
                                 "--width", "320", "--height", "180", "--zoom", str(ZOOM))
    procs.start("run", "optical", "--set", f'optical.video.source="{url}"', "--set", "optical.width_px=320",
                "--set", "optical.height_px=180", "--set", "optical.hfov_default_deg=20",
                "--set", "optical.video.stall_timeout_s=1.0", "--set", "optical.video.reopen_interval_s=0.3")
    assert bus.wait_for_alive(["sim-camera", "optical"], 40), procs.dump()
    assert wait_until(lambda: len(dets) >= 5, 30), procs.dump()
    cam.signal(signal.SIGSTOP)
    try:
        t_stop = time.time_ns()
        n_before = len(dets)
        assert wait_until(lambda: any(any("video" in p for p in s.problems) for s in statuses
                                      if s.t_pub_ns > t_stop), 20), (procs.dump(), statuses[-1:])
        during = [d for t, d in dets[n_before:] if t > t_stop + 300_000_000]
        assert during == []
        last_before = max(d.t_sample_ns for _, d in dets)
    finally:
        cam.signal(signal.SIGCONT)
    n_stall = len(dets)
    assert wait_until(lambda: len(dets) >= n_stall + 5, 30), procs.dump()
    for t_rx, d in dets[n_stall:]:
        assert d.t_sample_ns > last_before and t_rx - d.t_sample_ns < 1.0e9
