"""Camera video: render, encode and decode cost, the capture path against the
bare decode floor, frames lost or duplicated, the simulator stream's CPU.

    tracker bench video [--frames 60] [--seconds 60] [--sizes 640x360,1280x720]
                        [--capture-fps 25] [--quick]
    python -m bench.bench_video --quick

1. Per size: N seeded frames rendered (clouds, sun, birds, a second
   aircraft, the target in view; common/models/camera_render.py), each
   JPEG-encoded and decoded: process CPU per frame.
2. The capture path (common/capture.py) reading those pre-rendered frames
   served as MJPEG over HTTP on loopback at --capture-fps (the server in a
   child process, as a camera is), a consumer taking each frame as it
   comes: the reader thread's CPU per frame
   (HTTP parsing + cv2.imdecode + hand-over) beside the bare decode floor
   (cv2.imdecode of the same JPEGs in a loop, thread CPU), measured in the
   same run, interleaved (floor, capture, floor); the ratio is the figure.
3. `tracker sim camera` as a real process (with a router and a feeder
   publishing sim/truth and sim/gimbal so the target is rendered) at
   640x360, 12.5 fps for --seconds: the capture path reads the stream;
   frames lost (counter gaps) and duplicated (repeated counters), and the
   simulator process's CPU (utime + stime from /proc) as % of one core.

Figures, not pass/fail; the machine's load average is printed beside them
(other work on the machine inflates absolute CPU figures; the ratios in
2 are measured side by side and travel better).
"""

from __future__ import annotations

import argparse
import math
import os
import threading
import time

import cv2
import numpy as np

from bench.machine import machine_line
from common.capture import CaptureConfig, FrameCapture
from common.models.camera_render import CameraRenderer, OpticalConfig, encode_jpeg, read_frame_counter
from common.pointing import MountModel

SCENE = dict(cloud_count=6, birds=6, second_aircraft=2, sun=True, sun_az_deg=25.0, sun_el_deg=30.0,
             bird_window_s=20.0, noise_sigma=2.0)


def _load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"
    except OSError:
        return "load average unknown"


def _scene_frames(w: int, h: int, n: int, seed: int = 7):
    """Render n frames of a circling target with the gimbal following it;
    returns (jpegs, render_cpu_s_per_frame, encode_cpu_s_per_frame)."""
    cfg = OpticalConfig(width_px=w, height_px=h, **SCENE)
    r = CameraRenderer(cfg, seed=seed)
    mount = MountModel()
    jpegs, t_render, t_enc = [], 0.0, 0.0
    for k in range(n):
        t = k / 12.5
        ang = 0.2 * t
        pos = np.array([100 * math.sin(ang), 100 * math.cos(ang), 40.0])
        vel = np.array([20 * math.cos(ang), -20 * math.sin(ang), 0.0])
        el, az = mount.direction_to_shafts(tuple(pos))
        hd = math.atan2(vel[0], vel[1])
        q = (math.cos(hd / 2), 0.0, 0.0, math.sin(hd / 2))
        c0 = time.process_time()
        img, _ = r.render(t, el, az + 0.002 * math.sin(3 * t), pos, q, math.radians(12.0), frame_counter=k + 1,
                          az_rate_rad_s=0.2, target_vel_enu_mps=vel)
        c1 = time.process_time()
        jpegs.append(encode_jpeg(img, cfg.jpeg_quality))
        c2 = time.process_time()
        t_render += c1 - c0
        t_enc += c2 - c1
    return jpegs, t_render / n, t_enc / n


def _decode_floor(jpegs, reps: int, mode=cv2.IMREAD_COLOR) -> float:
    """Thread CPU per cv2.imdecode of the same JPEGs, s."""
    bufs = [np.frombuffer(j, np.uint8) for j in jpegs]
    c0 = time.thread_time()
    n = 0
    for _ in range(reps):
        for b in bufs:
            cv2.imdecode(b, mode)
            n += 1
    return (time.thread_time() - c0) / n


def _paced_floor(jpegs, fps: float, seconds: float, mode=cv2.IMREAD_COLOR) -> float:
    """Thread CPU per cv2.imdecode when decoding one JPEG per 1/fps s (the
    stream's rhythm: the caches are as cold as the capture thread's)."""
    bufs = [np.frombuffer(j, np.uint8) for j in jpegs]
    n = max(1, int(fps * seconds))
    c = 0.0
    t_next = time.monotonic()
    for k in range(n):
        c0 = time.thread_time()
        cv2.imdecode(bufs[k % len(bufs)], mode)
        c += time.thread_time() - c0
        t_next += 1.0 / fps
        time.sleep(max(0.0, t_next - time.monotonic()))
    return c / n


def _serve_child(jpegs, fps: float, conn) -> None:
    """The MJPEG source in its own process (as a camera or the simulator is)."""
    from services.sim.video import MjpegServer
    srv = MjpegServer("127.0.0.1", 0).start()
    conn.send(srv.url)
    k = 0
    t_next = time.monotonic()
    while not conn.poll(0):
        k += 1
        srv.publish(jpegs[(k - 1) % len(jpegs)], k, time.time_ns())
        t_next += 1.0 / fps
        time.sleep(max(0.0, t_next - time.monotonic()))
    srv.close()


def _capture_cost(jpegs, fps: float, seconds: float) -> tuple[float, int, dict]:
    """Serve jpegs as MJPEG from a child process and read them with the
    capture path, a consumer taking each frame as it comes: (reader-thread
    CPU per frame s, frames, status)."""
    import multiprocessing as mp
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve_child, args=(jpegs, fps, child), daemon=True)
    proc.start()
    stop = threading.Event()
    cap = None
    try:
        if not parent.poll(30):
            raise RuntimeError("the MJPEG source process did not start")
        url = parent.recv()
        cap = FrameCapture(CaptureConfig(source=url, queue_len=1000)).start()

        def consume():          # a consumer that takes each frame and lets it go, as a service does
            while not stop.is_set():
                cap.get(0.2)

        threading.Thread(target=consume, daemon=True).start()
        t_end = time.monotonic() + 30
        while cap.counters["frames"] < 3 and time.monotonic() < t_end:   # connected and warm
            time.sleep(0.05)
        f0, c0 = cap.counters["frames"], cap.thread_cpu_s
        time.sleep(seconds)
        f1, c1 = cap.counters["frames"], cap.thread_cpu_s
    finally:
        stop.set()
        if cap is not None:
            cap.close()
        parent.send("stop")
        proc.join(5)
        if proc.is_alive():
            proc.kill()
    st = cap.status()
    st["decode_per_frame_s"] = st["decode_cpu_s"] / max(st["frames"], 1)
    n = max(f1 - f0, 1)
    return (c1 - c0) / n, f1 - f0, st


def _proc_ticks(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return int(parts[11]) + int(parts[12])


def _sim_stream(seconds: float) -> None:
    """A real `tracker sim camera` at 640x360 12.5 fps, read for `seconds`."""
    from common import messages as M
    from common import topics as T
    from common.bus import Bus, BusConfig, open_session
    from common.procs import ChildProcess, free_tcp_port, wait_tcp_port
    rport, vport = free_tcp_port(), free_tcp_port()
    ep = f"tcp/127.0.0.1:{rport}"
    site = f"benchvideo{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site}
    router = ChildProcess("router", ["router", "--listen", ep])
    procs = [router]
    stop = threading.Event()
    try:
        if not wait_tcp_port(rport, 20):
            print("  the router did not start")
            return
        sim = ChildProcess("sim-camera", ["sim", "camera", "--video-port", str(vport),
                                          "--width", "640", "--height", "360", "--fps", "12.5",
                                          "--zoom", "0x3000"], env=env)
        procs.append(sim)
        cfg = BusConfig(site=site, host="bench", connect=[ep])
        bus = Bus(open_session(cfg, stop=stop), cfg, "bench-video")
        pub_t, pub_g = bus.publisher(T.SIM_TRUTH), bus.publisher(T.SIM_GIMBAL)
        mount = MountModel()

        def feed():
            t0 = time.monotonic()
            while not stop.wait(0.01):
                t = time.monotonic() - t0
                ang = 0.2 * t
                pos = (100 * math.sin(ang), 100 * math.cos(ang), 40.0)
                vel = (20 * math.cos(ang), -20 * math.sin(ang), 0.0)
                hd = math.atan2(vel[0], vel[1])
                el, az = mount.direction_to_shafts(pos)
                pub_t.put(M.TruthState(pos_enu_m=pos, vel_enu_mps=vel, scenario="bench",
                                       quat_wxyz=[math.cos(hd / 2), 0.0, 0.0, math.sin(hd / 2)]))
                pub_g.put(M.SimGimbal(el_shaft_rad=el, az_shaft_rad=az, az_rate_rad_s=0.2))

        threading.Thread(target=feed, daemon=True).start()
        url = f"http://127.0.0.1:{vport}/video.mjpg"
        cap = FrameCapture(CaptureConfig(source=url, queue_len=1000, reopen_interval_s=0.2)).start()
        try:
            t_end = time.monotonic() + 60
            while cap.counters["frames"] < 5 and time.monotonic() < t_end:
                time.sleep(0.1)
            if cap.counters["frames"] < 5:
                print(f"  no frames from the simulator: {cap.status()}")
                return
            while cap.get(0) is not None:
                pass
            tick0, t0 = _proc_ticks(sim.p.pid), time.monotonic()
            counters = []
            t_end = t0 + seconds
            while time.monotonic() < t_end:
                f = cap.get(0.5)
                if f is not None:
                    counters.append(f.source_counter)
                    if f.seq % 50 == 0 and read_frame_counter(f.image) != f.source_counter:
                        print(f"  frame {f.seq}: corner counter {read_frame_counter(f.image)} != header "
                              f"{f.source_counter}")
            tick1, t1 = _proc_ticks(sim.p.pid), time.monotonic()
            st = cap.status()
        finally:
            cap.close()
            bus.close()
            bus.session.close()
        clk = os.sysconf("SC_CLK_TCK")
        cpu = (tick1 - tick0) / clk / (t1 - t0)
        c = np.asarray(counters)
        d = np.diff(c)
        lost = int(np.sum(d[d > 1] - 1))
        dup = int(np.sum(d <= 0))
        expect = (t1 - t0) * 12.5
        print(f"  sim camera stream 640x360 12.5 fps for {t1 - t0:.0f} s: {len(c)} frames received "
              f"(expected ~{expect:.0f}), lost {lost}, duplicated {dup}, undecodable {st['undecodable']}, "
              f"capture stalls {st['stalls']}")
        print(f"  sim camera process CPU: {100 * cpu:.1f} % of one core (render + encode + serve + VISCA + bus; "
              f"target <= 25 %)")
    finally:
        stop.set()
        for p in reversed(procs):
            p.stop()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=60, help="frames rendered per size")
    p.add_argument("--seconds", type=float, default=60.0, help="length of the simulator stream read")
    p.add_argument("--sizes", default="640x360,1280x720", help="comma-separated WxH")
    p.add_argument("--capture-fps", type=float, default=25.0, help="rate the capture path is fed at")
    p.add_argument("--capture-seconds", type=float, default=8.0, help="capture-path window per size")
    p.add_argument("--quick", action="store_true", help="20 frames, 10 s stream, 4 s capture windows")


def main(args) -> int:
    if args.quick:
        args.frames, args.seconds, args.capture_seconds = 20, 10.0, 4.0
    print("tracker bench video")
    print(machine_line())
    print(f"at start: {_load()}")
    sizes = []
    for s in args.sizes.split(","):
        try:
            w, h = (int(x) for x in s.lower().split("x"))
        except ValueError:
            print(f"--sizes: {s!r}: expected WxH, e.g. 640x360")
            return 2
        sizes.append((w, h))
    print("\n1-2. per frame, ms CPU (render/encode: process; decode and capture: thread)")
    print("  decode = the bare decode floor, cv2.imdecode of the same JPEGs in a tight loop;")
    print("  paced = the same, one JPEG per frame period (caches as cold as the capture thread's);")
    print("  capture = the capture path's reader thread per frame (HTTP parse + imdecode + hand-over),")
    print("  of which imdecode = its own decode")
    print(f"  {'size':>9}  {'render':>7}  {'encode':>7}  {'decode':>7}  {'paced':>7}  {'capture':>8}"
          f"  {'imdecode':>8}  {'cap/decode':>10}  {'cap/paced':>9}  {'JPEG kB':>7}")
    for w, h in sizes:
        jpegs, t_r, t_e = _scene_frames(w, h, args.frames)
        reps = max(1, 200 // len(jpegs))
        floor_a = _decode_floor(jpegs, reps)
        paced_a = _paced_floor(jpegs, args.capture_fps, args.capture_seconds / 2)
        t_cap, n_cap, st = _capture_cost(jpegs, args.capture_fps, args.capture_seconds)
        paced_b = _paced_floor(jpegs, args.capture_fps, args.capture_seconds / 2)
        floor_b = _decode_floor(jpegs, reps)
        floor = (floor_a + floor_b) / 2
        paced = (paced_a + paced_b) / 2
        kb = np.mean([len(j) for j in jpegs]) / 1024
        print(f"  {w:>4}x{h:<4}  {1e3 * t_r:7.2f}  {1e3 * t_e:7.2f}  {1e3 * floor:7.2f}  {1e3 * paced:7.2f}"
              f"  {1e3 * t_cap:8.2f}  {1e3 * st['decode_per_frame_s']:8.2f}  {t_cap / floor:9.2f}x"
              f"  {t_cap / paced:8.2f}x  {kb:7.1f}")
        print(f"             ({n_cap} frames captured at {args.capture_fps:g} fps; tight floor "
              f"{1e3 * floor_a:.2f} / {1e3 * floor_b:.2f}, paced {1e3 * paced_a:.2f} / {1e3 * paced_b:.2f} "
              f"before / after; undecodable {st['undecodable']}, dropped {st['dropped_queue_full']})")
    print("  target: capture path <= 1.3x the bare decode floor per frame")
    print(f"\n3. the simulator's stream (a real process), {args.seconds:g} s")
    _sim_stream(args.seconds)
    print(f"at end: {_load()}")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m bench.bench_video", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
