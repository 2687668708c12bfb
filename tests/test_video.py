"""The camera simulator's video (MJPEG over HTTP) and the one capture path
(common/capture.py), with real processes, a real Zenoh router, real sockets
and real files: every frame paired with its truth by the frame counter, a
missing, stalled or garbage source reported and recovered."""

from __future__ import annotations

import math
import signal
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.capture import CaptureConfig, FrameCapture
from common.models.camera_render import CameraRenderer, OpticalConfig, encode_jpeg, read_frame_counter
from common.pointing import MountModel
from tests.conftest import free_port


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


class _Feeder:
    """Publishes sim/truth (a target hovering at a known place) and
    sim/gimbal (shafts pointing at it), as the beacon and gimbal simulators do."""

    def __init__(self, bus, pos):
        self.pub_t = bus.publisher(T.SIM_TRUTH)
        self.pub_g = bus.publisher(T.SIM_GIMBAL)
        self.pos = tuple(float(x) for x in pos)
        self.el, self.az = MountModel().direction_to_shafts(self.pos)
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
        while not self.stop.wait(0.02):
            self.pub_t.put(M.TruthState(pos_enu_m=self.pos, quat_wxyz=q, scenario="test"))
            self.pub_g.put(M.SimGimbal(el_shaft_rad=self.el, az_shaft_rad=self.az))


def test_sim_camera_stream_is_captured_and_paired_with_its_truth(procs, bus):
    """GIVEN `tracker sim camera` rendering a target that the (test-fed) true
    gimbal points at WHEN OpenCV's VideoCapture and the capture path read
    the MJPEG stream THEN both open it; every captured frame carries the
    counter in its corner equal to the part header's, has exactly one sim/frame
    truth with the same counter and capture time, capture times increase,
    the latency is the configured one, and the target is in the image where
    its truth says."""
    frames_truth = {}
    bus.subscribe(T.SIM_FRAME, lambda m, k: frames_truth.__setitem__(m.frame_counter, m))
    _, url = _start_sim_camera(procs, "--set", "optical.cloud_count=0", "--set", "optical.noise_sigma=1.0",
                               "--fps", "10", "--latency-s", "0.1", "--latency-jitter-s", "0.02",
                               "--width", "320", "--height", "180", "--zoom", "0x3000")
    assert bus.wait_for_alive(["sim-camera"], 30), procs.dump()
    feeder = _Feeder(bus, (40.0, 120.0, 35.0))
    try:
        # OpenCV's own capture opens the simulator's stream
        vc = cv2.VideoCapture(url, cv2.CAP_FFMPEG)
        try:
            assert vc.isOpened(), url
            ok, img = vc.read()
            assert ok and img.shape == (180, 320, 3) and read_frame_counter(img) is not None
        finally:
            vc.release()
        cap = FrameCapture(CaptureConfig(source=url, queue_len=50, expect_width_px=320)).start()
        try:
            # frames rendered once the feeder's truth has arrived
            assert wait_until(lambda: any(not math.isnan(m.centroid_u_px) for m in frames_truth.values()), 20), \
                procs.dump()
            got = []
            t_end = time.monotonic() + 4.0
            while time.monotonic() < t_end:
                f = cap.get(0.5)
                if f is not None:
                    got.append(f)
        finally:
            cap.close()
        assert len(got) >= 25, (len(got), cap.status())
        assert cap.counters["undecodable"] == 0 and cap.counters["dropped_queue_full"] == 0
        counters = [read_frame_counter(f.image) for f in got]
        assert counters == [f.source_counter for f in got]
        assert counters == list(range(counters[0], counters[0] + len(counters)))   # none lost or repeated
        assert all(f.timestamp_source == "source" for f in got)
        caps = [f.t_capture_ns for f in got]
        assert all(b > a for a, b in zip(caps, caps[1:]))
        assert wait_until(lambda: counters[-1] in frames_truth, 5)
        lat = []
        for f, k in zip(got, counters):
            tr = frames_truth[k]
            assert tr.t_capture_ns == f.t_capture_ns and tr.width_px == 320
            lat.append((f.t_arrival_ns - f.t_capture_ns) * 1e-9)
            assert tr.t_sent_ns - tr.t_capture_ns >= 0.079e9     # latency - jitter
        # the configured latency (0.1 s +- 0.02), plus whatever a loaded machine adds
        assert 0.08 <= float(np.median(lat)) <= 0.6, lat
        # the target is drawn where its truth says (a dark blob at the centroid)
        f, tr = got[-1], frames_truth[counters[-1]]
        assert tr.in_frame and tr.hidden_fraction < 0.05 and not math.isnan(tr.centroid_u_px)
        g = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY).astype(float)
        u, v = int(round(tr.centroid_u_px)), int(round(tr.centroid_v_px))
        assert g[v - 1:v + 2, u - 1:u + 2].min() < g[v - 30:v + 30, u - 30:u + 30].mean() - 60
    finally:
        feeder.stop.set()


def test_missing_then_stalled_source_is_reported_and_recovered(procs):
    """GIVEN a capture of a URL nobody serves THEN it reports 'missing' and
    keeps retrying; WHEN the simulator starts on that port THEN frames flow
    ('streaming'); WHEN the simulator stops (SIGSTOP) THEN 'stalled' is
    reported; WHEN it continues THEN frames flow again. Never fatal."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/video.mjpg"
    events = []
    cap = FrameCapture(CaptureConfig(source=url, reopen_interval_s=0.2, stall_timeout_s=1.0, queue_len=5),
                       on_event=lambda s, why: events.append((s, why))).start()
    try:
        assert wait_until(lambda: cap.state == "missing", 10), cap.status()
        assert "cannot connect" in cap.problem and cap.counters["open_failures"] >= 1
        assert cap.get(0.3) is None
        p, url2 = _start_sim_camera(procs, "--video-port", str(port), "--fps", "8", "--width", "160",
                                    "--height", "90")
        assert url2 == url
        assert wait_until(lambda: cap.state == "streaming" and cap.counters["frames"] >= 3, 30), \
            (cap.status(), procs.dump())
        p.signal(signal.SIGSTOP)
        try:
            assert wait_until(lambda: cap.state == "stalled", 10), cap.status()
            n = cap.counters["frames"]
            time.sleep(0.5)
            assert cap.counters["frames"] == n
        finally:
            p.signal(signal.SIGCONT)
        assert wait_until(lambda: cap.state == "streaming" and cap.counters["frames"] > n + 3, 20), cap.status()
        states = [s for s, _ in events]
        assert states.index("missing") < states.index("streaming") < states.index("stalled") \
            < len(states) - 1 - states[::-1].index("streaming")
        assert cap.counters["stalls"] >= 1 and cap.counters["opens"] >= 2
    finally:
        cap.close()
    assert p.alive()


class _GarbageServer:
    """An HTTP MJPEG source that misbehaves on purpose: garbage between parts,
    a part that is not a JPEG, a truncated JPEG, then good frames."""

    def __init__(self, jpegs, *, multipart=True):
        self.jpegs = jpegs
        srv = self

        class H(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.0"

            def log_message(self, *a):
                pass

            def do_GET(self):        # noqa: N802
                if not multipart:
                    self.send_response(200)
                    self.send_header("Content-Type", "text/html")
                    self.end_headers()
                    self.wfile.write(b"<html>an admin page, not a stream</html>")
                    return
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=xyz")
                self.end_headers()
                w = self.wfile
                try:
                    w.write(b"random garbage before the first boundary\r\n\x00\x01\x02\r\n")
                    for i, j in enumerate(srv.jpegs):
                        if i == 1:
                            bad = b"this is not a jpeg at all"
                            w.write(b"--xyz\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(bad)
                                    + bad + b"\r\n")
                        if i == 2:
                            cut = j[:len(j) // 3]
                            w.write(b"--xyz\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(cut)
                                    + cut + b"\r\n")
                            w.write(b"more garbage\r\n")
                        w.write(b"--xyz\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(j)
                                + j + b"\r\n")
                        w.flush()
                        time.sleep(0.02)
                    time.sleep(5)
                except OSError:
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/x"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _rendered_jpegs(n, w=160, h=90):
    r = CameraRenderer(OpticalConfig(width_px=w, height_px=h, cloud_count=0), seed=9)
    return [encode_jpeg(r.render(0.1 * k, 0.3, 0.0, (0.0, 100.0, 30.0), frame_counter=k + 1)[0], 80)
            for k in range(n)]


def test_garbage_and_undecodable_frames_are_dropped_and_counted():
    jpegs = _rendered_jpegs(6)
    srv = _GarbageServer(jpegs)
    cap = FrameCapture(CaptureConfig(source=srv.url, queue_len=20, latency_s=0.2)).start()
    try:
        assert wait_until(lambda: cap.counters["frames"] >= 6, 10), cap.status()
        got = [cap.get(0.1) for _ in range(6)]
        assert [read_frame_counter(f.image) for f in got] == [1, 2, 3, 4, 5, 6]
        assert cap.counters["undecodable"] >= 1 and cap.counters["garbage_bytes"] > 0
        # no source timestamp in these parts: arrival minus the configured latency
        assert all(f.timestamp_source == "arrival-latency" and f.t_arrival_ns - f.t_capture_ns == 200_000_000
                   for f in got)
        assert cap.state == "streaming"
    finally:
        cap.close()
        srv.close()
    # an HTTP URL that is not a video stream: reported, not a crash
    srv2 = _GarbageServer([], multipart=False)
    cap2 = FrameCapture(CaptureConfig(source=srv2.url, reopen_interval_s=0.2)).start()
    try:
        assert wait_until(lambda: cap2.state == "missing" and "not an MJPEG stream" in cap2.problem, 10), \
            cap2.status()
    finally:
        cap2.close()
        srv2.close()


def test_video_file_source_and_a_missing_file(tmp_path):
    """A video file (replay): every frame read, capture times from its media
    time, increasing; a missing file is reported and retried, not fatal."""
    path = tmp_path / "replay.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (160, 90))
    assert w.isOpened()
    jpegs = _rendered_jpegs(20)
    for j in jpegs:
        w.write(cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR))
    w.release()
    cap = FrameCapture(CaptureConfig(source=str(path), queue_len=100, decode="gray")).start()
    try:
        assert wait_until(lambda: cap.state == "ended", 20), cap.status()
        got = []
        while (f := cap.get(0.05)) is not None:
            got.append(f)
    finally:
        cap.close()
    assert [read_frame_counter(f.image) for f in got] == list(range(1, 21))
    assert all(f.image.ndim == 2 and f.timestamp_source == "file" for f in got)
    dt = np.diff([f.t_capture_ns for f in got]) * 1e-9
    assert np.allclose(dt, 0.04, atol=1e-3), dt
    events = []
    cap = FrameCapture(CaptureConfig(source=str(tmp_path / "nope.avi"), reopen_interval_s=0.1),
                       on_event=lambda s, why: events.append(s)).start()
    try:
        assert wait_until(lambda: cap.counters["open_failures"] >= 3, 10), cap.status()
        assert cap.state == "missing" and "no such file" in cap.problem
        assert events.count("missing") == 1            # reported once, retried quietly
    finally:
        cap.close()


def test_capture_config_errors_name_the_key():
    with pytest.raises(ValueError, match="source"):
        CaptureConfig(source="")
    with pytest.raises(ValueError, match="latency_s"):
        CaptureConfig(latency_s=-1)
    with pytest.raises(ValueError, match="decode"):
        CaptureConfig(decode="yuv")
    assert CaptureConfig(source="/dev/video0").kind == "v4l2"
    assert CaptureConfig(source="rtsp://cam/stream").kind == "stream"
    assert CaptureConfig(source="out/replay.mkv").kind == "file"


def test_a_missing_v4l2_device_is_reported():
    cap = FrameCapture(CaptureConfig(source="/dev/video97", reopen_interval_s=0.1)).start()
    try:
        assert wait_until(lambda: cap.state == "missing", 10) and "no such device" in cap.problem
    finally:
        cap.close()


def test_sim_camera_refuses_a_bad_video_option(procs):
    p = procs.start("sim", "camera", "--fps", "0")
    assert wait_until(lambda: not p.alive(), 30)
    assert "fps" in p.output() and p.p.returncode == 2


def test_prerendered_sequence_file_and_served_from_it(procs, tmp_path):
    """GIVEN a seeded sequence pre-rendered to a file (`sim camera --prerender`)
    THEN the capture path reads it as a video file with its counters 1..N and
    the same seed writes the same bytes; WHEN `sim camera --from-file` serves
    it at a rate the machine could not render live THEN the frames arrive in
    order with the file's counters."""
    from services.sim.video import read_sequence
    out = tmp_path / "seq.mjpg"
    args = ("--prerender", str(out), "--frames", "12", "--width", "320", "--height", "180",
            "--scenario", "flyby", "--set", "optical.birds=2")
    p = procs.start("sim", "camera", *args)
    assert wait_until(lambda: not p.alive(), 60) and p.p.returncode == 0, procs.dump()
    seq = read_sequence(out)
    assert len(seq.jpegs) == 12 and [t.frame_counter for t in seq.truths] == list(range(1, 13))
    assert all(t.width_px == 320 and t.in_frame for t in seq.truths)
    out2 = tmp_path / "again.mjpg"
    p2 = procs.start("sim", "camera", *args[:1], str(out2), *args[2:])
    assert wait_until(lambda: not p2.alive(), 60) and p2.p.returncode == 0
    assert out2.read_bytes() == out.read_bytes()
    cap = FrameCapture(CaptureConfig(source=str(out), queue_len=100)).start()
    try:
        assert wait_until(lambda: cap.state == "ended", 20), cap.status()
        got = []
        while (f := cap.get(0.05)) is not None:
            got.append(read_frame_counter(f.image))
    finally:
        cap.close()
    assert got == list(range(1, 13))
    _, url = _start_sim_camera(procs, "--from-file", str(out), "--fps", "40")
    cap = FrameCapture(CaptureConfig(source=url, queue_len=200)).start()
    try:
        assert wait_until(lambda: cap.counters["frames"] >= 30, 20), cap.status()
        # the server loops for ever: take a bounded number of frames (draining
        # "until none comes within 50 ms" never ends on a machine that keeps up)
        got = []
        while len(got) < 30 and (f := cap.get(5.0)) is not None:
            got.append(f.source_counter)
    finally:
        cap.close()
    # the file's counters, in order, looping 12 -> 1
    steps = [b - a for a, b in zip(got, got[1:])]
    assert set(steps) <= {1, -11} and steps.count(-11) >= 1, got


def test_mjpeg_server_gives_a_late_client_the_frames_it_missed():
    """GIVEN a client connected to the MJPEG server WHEN five frames are
    published in a burst (faster than its thread is scheduled) THEN it gets
    all five, in order, with their counters and timestamps; frames far
    beyond the backlog are skipped, counted, never blocking the publisher."""
    from services.sim.video import CLIENT_BACKLOG, MjpegServer
    srv = MjpegServer("127.0.0.1", 0).start()
    jpegs = _rendered_jpegs(3)
    cap = None
    try:
        cap = FrameCapture(CaptureConfig(source=srv.url, queue_len=200)).start()
        assert wait_until(lambda: srv.counters["clients"] == 1, 10)
        time.sleep(0.2)
        for k in range(1, 6):
            srv.publish(jpegs[k % 3], k, 1_000 * k)
        assert wait_until(lambda: cap.counters["frames"] >= 5, 10), cap.status()
        got = [cap.get(0.1) for _ in range(5)]
        assert [f.source_counter for f in got] == [1, 2, 3, 4, 5]
        assert [f.t_capture_ns for f in got] == [1_000 * k for k in range(1, 6)]
        with srv._b.cond:                      # a burst the client cannot follow: published under the lock
            for k in range(6, 6 + 3 * CLIENT_BACKLOG):
                b = srv._b
                b.seq += 1
                b.ring[b.seq] = (jpegs[0], k, 1_000 * k)
                b.ring.pop(b.seq - CLIENT_BACKLOG, None)
            b.cond.notify_all()
        assert wait_until(lambda: srv.counters["parts_skipped"] > 0, 10)
        last = 6 + 3 * CLIENT_BACKLOG - 1
        assert wait_until(lambda: cap.counters["frames"] >= 6, 10)
        rest = [f.source_counter for f in iter(lambda: cap.get(0.5), None)]
        assert rest and rest[-1] == last and rest == sorted(rest)
    finally:
        if cap is not None:
            cap.close()
        srv.close()
