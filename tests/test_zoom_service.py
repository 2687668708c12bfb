"""The VISCA camera simulator (its protocol core, then the process on a pty)
and the zoom service against it, both real processes on a real Zenoh router."""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import pytest
import serial

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.camera import zoom_pos_at_ns
from common.codec import visca as V
from common.models.camera_zoom import ZoomCamera
from common.models.visca_camera import ViscaCamera
from services.zoom.service import ZoomConfig


# ---------------------------------------------------------------- the camera's protocol (pure)
def test_camera_protocol_every_command_and_error():
    cam = ViscaCamera(ZoomCamera(t_s=0.0), address=1)
    # Address Set takes the address in the packet and passes the next one on
    assert cam.on_bytes(0.0, bytes.fromhex("883001ff")) == bytes.fromhex("883002ff")
    assert cam.on_bytes(0.0, bytes.fromhex("88010001ff")) == bytes.fromhex("88010001ff")
    assert cam.on_bytes(0.0, bytes.fromhex("81010001ff")) == bytes.fromhex("9050ff")
    assert cam.on_bytes(0.0, bytes.fromhex("81090447ff")) == bytes.fromhex("905000000000ff")
    # zoom to 0x2000: ACK in socket 1 now, completion only when the zoom arrives
    assert cam.on_bytes(0.1, bytes.fromhex("8101044702000000ff")) == bytes.fromhex("9041ff")
    t_done = cam.model.busy_until
    assert t_done > 1.0                                  # half the travel: ~1.5 s
    assert cam.poll(t_done - 0.01) == b""
    assert cam.poll(t_done) == bytes.fromhex("9051ff")
    assert cam.on_bytes(t_done, bytes.fromhex("81090447ff")) == bytes.fromhex("905002000000ff")
    # the zoom time depends on the distance: a short move completes sooner
    cam.on_bytes(5.0, V.encode_command(V.ZoomDirect(1, 0x2100)))
    assert cam.model.busy_until - 5.0 < 0.2
    cam.poll(10.0)
    # two executing, a third is refused: buffer full
    assert cam.on_bytes(10.0, V.encode_command(V.ZoomDirect(1, 0x4000))) == bytes.fromhex("9041ff")
    assert cam.on_bytes(10.0, V.encode_command(V.ZoomDirect(1, 0x0000))) == bytes.fromhex("9042ff")
    assert cam.on_bytes(10.0, V.encode_command(V.ZoomDirect(1, 0x1000))) == bytes.fromhex("906003ff")
    assert cam.counters["buffer_full"] == 1 and cam.max_executing == 2
    # cancel socket 2: cancelled, and the motion stops (socket 1 completes there); again: no socket
    assert cam.on_bytes(10.1, bytes.fromhex("8122ff")) == bytes.fromhex("906204ff9051ff")
    assert cam.on_bytes(10.1, bytes.fromhex("8122ff")) == bytes.fromhex("906205ff")
    # IF_Clear cancels what is executing, without completions
    assert cam.on_bytes(10.2, V.encode_command(V.ZoomDirect(1, 0x0000))) == bytes.fromhex("9041ff")
    assert cam.on_bytes(10.3, bytes.fromhex("81010001ff")) == bytes.fromhex("9050ff")
    assert cam.executing == 0 and cam.poll(100.0) == b""
    # malformed packets: syntax error; for another camera: no reply at all
    assert cam.on_bytes(11.0, bytes.fromhex("8101044702ff")) == bytes.fromhex("906002ff")
    assert cam.on_bytes(11.0, bytes.fromhex("81010447010f1010ff")) == bytes.fromhex("906002ff")
    assert cam.on_bytes(11.0, bytes.fromhex("82090447ff")) == b""
    # past the tele end (digital zoom off): ACK, then not executable in that socket
    assert cam.on_bytes(12.0, V.encode_command(V.ZoomDirect(1, 0x6000))) == bytes.fromhex("9041ff906141ff")
    assert cam.executing == 0


# ---------------------------------------------------------------- processes
def _start_camera(procs, *extra):
    p = procs.start("sim", "camera", "--no-video", *extra)   # the VISCA side only (video: test_video.py)
    got = {}

    def have_path():
        for line in p.output().splitlines():
            if line.startswith("camera pty: "):
                got["path"] = line.split(": ", 1)[1].strip()
                return True
        return False

    assert wait_until(have_path, 30), procs.dump()
    return p, got["path"]


def _read_packets(ser, n, timeout_s=5.0):
    parser = V.ViscaReplyParser()
    out = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        data = ser.read(64)
        if data:
            out += parser.feed(data)
    return out


def test_camera_sim_on_its_pty(procs, tmp_path):
    link = tmp_path / "camera"
    p, path = _start_camera(procs, "--link", str(link))
    assert os.path.realpath(link) == path
    with serial.Serial(str(link), 9600, timeout=0.05) as ser:
        ser.write(bytes.fromhex("883001ff88010001ff81090447ff"))
        assert _read_packets(ser, 3) == [V.AddressSetReply(2), V.IfClearEcho(), V.ZoomPositionReply(1, 0)]
        t0 = time.monotonic()
        ser.write(V.encode_command(V.ZoomDirect(1, 0x4000)))
        assert _read_packets(ser, 1) == [V.Ack(1, 1)]
        assert _read_packets(ser, 1, 10.0) == [V.Completion(1, 1)]
        assert time.monotonic() - t0 > 1.0          # a full sweep takes seconds, not zero
        ser.write(bytes.fromhex("81090447ff8101ff"))
        assert _read_packets(ser, 2) == [V.ZoomPositionReply(1, 0x4000), V.ErrorReply(1, 0, 2)]
    assert p.alive()


class _RangeFeeder:
    """Publishes pointing/setpoint at 20 Hz with a slant range set by the test."""

    def __init__(self, bus):
        self.pub = bus.publisher(T.POINTING_SETPOINT)  # zoom asks for the latest (latest_on_request)
        self.range_m = 40.0
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while not self.stop.wait(0.05):
            self.pub.put(M.GimbalSetpoint(slant_range_m=self.range_m, mode="track"))

    def ramp(self, r0, r1, duration_s):
        t0 = time.monotonic()
        while (f := (time.monotonic() - t0) / duration_s) < 1.0:
            self.range_m = r0 + (r1 - r0) * f
            time.sleep(0.05)
        self.range_m = r1


def _latest_before(states, t_ns):
    best = None
    for _, m in states:
        if m.t_sample_ns <= t_ns and (best is None or m.t_sample_ns >= best.t_sample_ns):
            best = m
    return best


def test_zoom_follows_range_without_storms_and_survives_a_silent_camera(procs, bus):
    from common.param_client import param_query

    states, cams, statuses = [], [], {}
    bus.subscribe(T.ZOOM_STATE, lambda m, k: states.append((time.monotonic(), m)))
    bus.subscribe(T.SIM_CAMERA, lambda m, k: cams.append(m))
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.__setitem__(m.instance, m))
    cam_proc, path = _start_camera(procs)
    procs.start("run", "zoom", "--set", f"port='{path}'", "--set", "reply_timeout_s=0.3",
                "--set", "probe_interval_s=0.5", "--set", "inquiry_interval_s=0.5")
    assert bus.wait_for_alive(["zoom", "sim-camera"], 30), procs.dump()
    table = ZoomConfig().anchor_table
    feeder = _RangeFeeder(bus)
    try:
        # start-up: address set, IF_Clear, position read back; camera_ok
        assert wait_until(lambda: states and states[-1][1].camera_ok
                          and states[-1][1].zoom_reported_pos >= 0, 20), procs.dump()
        # the simulator's 1 Hz status may predate the start-up: wait for one that has seen it
        assert wait_until(lambda: "sim-camera" in statuses and all(
            statuses["sim-camera"].counters.get(k, 0) >= 1 for k in ("address_set", "if_clear", "inquiries")),
            10), statuses.get("sim-camera")
        c0 = statuses["sim-camera"].counters
        # its input's freshness, from the registry, is shown (no optical service runs
        # here: waiting, and no problem, the optical input being optional)
        assert wait_until(lambda: "zoom" in statuses and "in optical/detection" in statuses["zoom"].info, 10), \
            statuses.get("zoom")
        assert statuses["zoom"].info["in optical/detection"].startswith("waiting")

        # zoom follows a changing range
        n0 = c0["zoom_direct"]
        i_cam0 = len(cams)
        feeder.ramp(40.0, 300.0, 6.0)
        want = table.zoom_for_range(300.0)
        assert wait_until(lambda: abs(states[-1][1].zoom_cmd_pos - want) <= 130
                          and cams and abs(cams[-1].zoom_pos - want) <= 200, 20), \
            (want, states[-1], cams[-1:], procs.dump())
        st = states[-1][1]
        assert st.mode == "auto" and abs(st.slant_range_m - 300.0) < 1e-6
        assert abs(st.fov_h_rad - ZoomConfig().fov.fov_for_position(st.zoom_est_pos)) < 1e-9
        # a zoom/state on each command, stamped with its send time and the move it starts
        on_cmd = [m for _, m in states if m.t_cmd_ns and m.t_sample_ns == m.t_cmd_ns]
        assert len(on_cmd) >= 3, states[-5:]
        assert all(m.move_t_start_ns >= m.t_cmd_ns and m.move_t_end_ns >= m.move_t_start_ns
                   and m.move_from_pos >= 0 for m in on_cmd)
        # the lens model predicts the simulator's true zoom between the 2 Hz reports
        # (the truth is sampled at its own publish time; its rate is full travel / 3 s)
        ramp_cams = [c for c in cams[i_cam0:] if _latest_before(states, c.t_sample_ns) is not None]
        errs = [abs(zoom_pos_at_ns(_latest_before(states, c.t_sample_ns), c.t_sample_ns) - c.zoom_pos)
                for c in ramp_cams]
        moving = [c for c in ramp_cams if c.zoom_pos != ramp_cams[-1].zoom_pos]
        assert len(moving) >= 5 and max(errs) <= 300, (errs, len(moving))
        # at most max_rate_hz, on the zoom's own clock: each new target is stamped with the loop
        # time it was sent at (a resend of the same target is not a new command)
        by_time = sorted({(m.t_cmd_ns, m.zoom_cmd_pos) for _, m in states if m.t_cmd_ns})
        sends = [t for k, (t, pos) in enumerate(by_time) if k == 0 or pos != by_time[k - 1][1]]
        gaps_s = [(b - a) * 1e-9 for a, b in zip(sends, sends[1:])]
        assert gaps_s and min(gaps_s) >= 1.0 / ZoomConfig().max_rate_hz - 1e-3, gaps_s
        # and it did follow in steps: the camera received them
        assert wait_until(lambda: statuses["sim-camera"].counters["zoom_direct"] - n0 >= 3, 10), \
            statuses["sim-camera"].counters
        c1 = statuses["sim-camera"].counters
        assert c1["buffer_full"] == 0 and c1["max_executing"] <= 2 and c1["syntax_errors"] == 0
        cmds = [m.zoom_cmd_pos for _, m in states]
        assert cmds == sorted(cmds)        # a rising range only ever zooms in

        # the camera goes silent: reported, the service keeps publishing, then it recovers
        cam_proc.signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        try:
            feeder.range_m = 100.0
            assert wait_until(lambda: any("not answering" in p for p in statuses["zoom"].problems)
                              and not states[-1][1].camera_ok, 15), procs.dump()
            # it keeps publishing meanwhile, and says the camera is not ok
            during = lambda: [m for t, m in states if t > t_stop]   # noqa: E731
            assert wait_until(lambda: len(during()) >= 3, 10), during()
            assert not during()[-1].camera_ok
        finally:
            cam_proc.signal(signal.SIGCONT)
        want = table.zoom_for_range(100.0)
        assert wait_until(lambda: states[-1][1].camera_ok and not statuses["zoom"].problems
                          and cams and abs(cams[-1].zoom_pos - want) <= 200, 25), \
            (want, states[-1:], cams[-1:], statuses.get("zoom"), procs.dump())
        assert statuses["zoom"].counters["camera_lost"] >= 1
        assert statuses["zoom"].counters["camera_recovered"] >= 1

        # manual override, live
        replies = param_query(bus, "zoom", "set", "manual_zoom_pos", "4096")
        assert replies and replies[0]["ok"], replies
        assert wait_until(lambda: states[-1][1].mode == "manual" and cams
                          and abs(cams[-1].zoom_pos - 4096) <= 2, 15), (states[-1:], cams[-1:])
        bad = param_query(bus, "zoom", "set", "manual_zoom_pos", "99999")
        assert bad and not bad[0]["ok"] and "manual_zoom_pos" in bad[0]["error"]
    finally:
        feeder.stop.set()
    assert all(p.alive() for p in procs.all), procs.dump()


def test_zoom_bad_anchor_table_is_refused_at_load(procs):
    p = procs.start("run", "zoom", "--set", "port=/dev/null",
                    "--set", "anchors=[[50, 8000], [100, 4000]]")
    assert p.p.wait(30) == 2
    out = p.output()
    assert "anchors[1].zoom_pos" in out and "non-decreasing" in out


@pytest.mark.parametrize("anchors", [[[50, 0], [200, "0x3000"]]])
def test_zoom_config_anchor_table_from_config(anchors):
    cfg = ZoomConfig(anchors=anchors)
    assert cfg.anchor_table.zoom_for_range(200) == 0x3000
    assert math.isclose(cfg.anchor_table.zoom_for_range(125), 0x1800)
