"""The VISCA zoom camera (BirdDog MAKI Ultra 20x-like) on a serial port.

    tracker sim camera [--link PATH | --device PATH] [--address 1] [--site S]
                       [--scenario NAME|FILE] [--width 640 --height 360 --fps 12.5]
                       [--latency-s 0.08 --latency-jitter-s 0.01] [--video-port 0] [--no-video]

Creates a pty pair and prints `camera pty: <path>` (the path the zoom
service opens; `--link PATH` also makes a stable symlink to it), or speaks
on a given device with `--device`. VISCA at 9600 baud, replies paced to the
baud rate (10 bits a byte, ~1 ms at 9600; a pty does not pace itself):

    Address Set (broadcast)   takes the address in the packet, replies 88 30 0w FF
    IF_Clear                  broadcast: echo; addressed: z0 50 FF; cancels the
                              commands executing (no completion for them)
    CAM_Zoom Direct           ACK z0 4y FF into a free socket (1, 2), then the
                              completion z0 5y FF when the zoom arrives; the zoom
                              time depends on the distance travelled (the pure
                              model common/models/camera_zoom.py: start delay +
                              full travel 0x0000 -> 0x4000 in ~3 s). A new target
                              retargets the motion; both commands then complete
                              on arrival.
    CAM_Zoom position inquiry z0 50 0p 0q 0r 0s FF (the position at that moment)
    Cancel                    z0 6y 04 FF (stops the zoom), z0 6y 05 FF if socket y
                              is empty
    errors                    z0 60 02 FF syntax error for a malformed packet,
                              z0 60 03 FF command buffer full when two commands are
                              executing, ACK then z0 6y 41 FF not executable for a
                              zoom position past the lens's tele end

Packets for another camera address are ignored (no reply), as on a chain.

The video (services/sim/video.py; docs/camera.md): what the lens sees,
rendered (common/models/camera_render.py) from the true shaft angles
(sim/gimbal), the true target (sim/truth: position, velocity, attitude) and
the zoom's true FOV at each frame's capture time, with the scenario's
[optical] settings (clouds, sun, birds, a second aircraft, wingspan, video
size and rate, latency); served as MJPEG over HTTP on loopback (prints
`camera video: http://127.0.0.1:<port>/video.mjpg`; OpenCV's VideoCapture
opens it, as does the capture path common/capture.py), each part stamped
with its frame counter and capture time; the frame counter is also written
into the frame's top-left corner. Each frame's truth is published on
sim/frame (SimFrame). --width/--height/--fps/--latency-s/--latency-jitter-s
override the scenario's; --no-video serves none.

Publishes sim/camera (SimCamera: true zoom position and horizontal FOV) at
--rate Hz, and a status (instance "sim-camera") whose counters say what the
camera received and answered (zoom_direct, inquiries, buffer_full, ...), so
tests and benchmarks can see command storms. The camera answers whether or
not the Zenoh router is reachable.
"""

from __future__ import annotations

import dataclasses

import argparse
import errno
import logging
import math
import os
import select
import threading
import time

from common import messages as M
from common import topics as T
from common.camera import CameraModel
from common.models.camera_render import CameraRenderer
from common.models.camera_zoom import MAKI_ULTRA_20X, ZoomCamera
from common.models.visca_camera import ViscaCamera
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import install_stop_handlers, setup_logging
from common.serialport import SerialLink
from services.sim.shell import add_sim_arguments, join_bus, open_port
from services.sim.video import (MjpegServer, VideoProducer, prerender_sequence, read_sequence,
                               write_sequence)

log = logging.getLogger("sim-camera")

INSTANCE = "sim-camera"
BITS_PER_BYTE = 10          # 8N1: start + 8 data + stop


class _PacedOut:
    """Bytes to the line at most one per 10/baud seconds."""

    def __init__(self, write, baud: int) -> None:
        self._write = write
        self.byte_s = BITS_PER_BYTE / baud
        self.buf = bytearray()
        self.t_next = 0.0
        self.bytes_out = 0
        self.dropped = 0

    def add(self, data: bytes) -> None:
        self.buf += data

    def due_s(self) -> float | None:
        return self.t_next if self.buf else None

    def pump(self, t: float) -> None:
        if not self.buf or t < self.t_next:
            return
        if self.t_next < t - self.byte_s:
            self.t_next = t                      # the line was idle: start now
        k = min(len(self.buf), int((t - self.t_next) / self.byte_s) + 1)
        n = self._write(bytes(self.buf[:k]))
        if n is None:                            # could not write (nobody reading): drop
            self.dropped += k
            n = k
        del self.buf[:n]
        self.bytes_out += n
        self.t_next += n * self.byte_s


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--address", type=int, default=1, help="camera address before Address Set (1..7)")
    p.add_argument("--baud", type=int, default=9600, help="line rate the replies are paced to")
    p.add_argument("--zoom", type=lambda s: int(s, 0), default=0,
                   help="initial zoom position (default 0 = wide; 0x.... allowed)")
    p.add_argument("--full-travel-s", type=float, default=MAKI_ULTRA_20X.full_travel_s,
                   help="zoom time wide -> tele, s")
    p.add_argument("--rate", type=float, default=5.0, help="sim/camera publish rate, Hz")
    v = p.add_argument_group("video")
    v.add_argument("--no-video", action="store_true", help="do not render or serve video")
    v.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"scenario whose [optical] settings and seed the video uses (default {DEFAULT_SCENARIO})")
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override, e.g. --set optical.birds=3")
    v.add_argument("--video-host", default="127.0.0.1", help="address the MJPEG server binds (default loopback)")
    v.add_argument("--video-port", type=int, default=0, help="MJPEG server port (0: a free one, printed)")
    v.add_argument("--width", type=int, default=None, help="video width, px (default: the scenario's)")
    v.add_argument("--height", type=int, default=None, help="video height, px")
    v.add_argument("--fps", type=float, default=None, help="frames per second")
    v.add_argument("--latency-s", type=float, default=None, help="capture -> served latency, s")
    v.add_argument("--latency-jitter-s", type=float, default=None, help="+- uniform jitter on it, s")
    v.add_argument("--jpeg-quality", type=int, default=None, help="JPEG quality 10..100")
    v.add_argument("--prerender", metavar="FILE.mjpg", default=None,
                   help="render --frames of the scenario (seeded) into FILE.mjpg + FILE.mjpg.truth.jsonl and exit")
    v.add_argument("--frames", type=int, default=250, help="frames for --prerender")
    v.add_argument("--from-file", metavar="FILE.mjpg", default=None,
                   help="serve a pre-rendered sequence (looped; its own frame counters) at --fps")
    add_sim_arguments(p)


def video_config(args):
    """The scenario's [optical] settings with the command-line overrides
    (ValueError naming the option for a bad value)."""
    sc = load_scenario(args.scenario, list(getattr(args, "set", []) or []))
    o = sc.optical
    over = {k: getattr(args, a) for k, a in (("width_px", "width"), ("height_px", "height"), ("fps", "fps"),
                                            ("latency_s", "latency_s"), ("latency_jitter_s", "latency_jitter_s"),
                                            ("jpeg_quality", "jpeg_quality"))
            if getattr(args, a, None) is not None}
    if over:
        o = dataclasses.replace(o, **over)
    return sc, o


def _bus_thread(args, stop: threading.Event, holder: dict) -> None:
    try:
        sb = join_bus(args, INSTANCE, stop)
    except ValueError as e:
        log.error("bus configuration: %s (running without the bus)", e)
        return
    if sb is None:
        return
    holder["status"] = sb.status
    holder["pub"] = sb.bus.publisher(T.SIM_CAMERA)
    prod = holder.get("producer")
    if prod is not None:
        pub_frame = sb.bus.publisher(T.SIM_FRAME)
        # asked for just before each frame (latest on request), not 300 samples a second
        half = 0.5 / prod.fps
        prod.set_readers(sb.bus.latest_reader(T.SIM_GIMBAL, half), sb.bus.latest_reader(T.SIM_TRUTH, half))
        prod.publish_truth = pub_frame.put
    holder["bus"] = sb.bus
    log.info("on the bus: site %s", sb.bus.site)


def _prerender(args) -> int:
    try:
        sc, ocfg = video_config(args)
        if not 1 <= args.frames <= 1_000_000:
            raise ValueError(f"--frames={args.frames!r}: allowed 1..1000000")
    except ValueError as e:
        log.error("%s", e)
        return 2
    sc = dataclasses.replace(sc, optical=ocfg)
    t0 = time.process_time()
    jpegs, truths = prerender_sequence(sc, args.frames)
    write_sequence(args.prerender, jpegs, truths)
    cpu = time.process_time() - t0
    print(f"wrote {args.prerender}: {len(jpegs)} frames {ocfg.width_px}x{ocfg.height_px} of scenario {sc.name} "
          f"(seed {sc.seed}), {sum(map(len, jpegs)) / 1e6:.1f} MB, {1e3 * cpu / len(jpegs):.1f} ms CPU per frame",
          flush=True)
    return 0


def main(args) -> int:
    setup_logging(INSTANCE, getattr(args, "log_level", None))
    if getattr(args, "prerender", None):
        return _prerender(args)
    if not 1 <= args.address <= 7:
        log.error("--address=%r: allowed 1..7", args.address)
        return 2
    try:
        lens = dataclasses.replace(MAKI_ULTRA_20X, full_travel_s=args.full_travel_s)
    except ValueError as e:
        log.error("%s", e)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)

    link: SerialLink | None = None
    master = -1
    if args.device:
        link = SerialLink(args.device, args.baud, name="camera", read_timeout_s=0.0)
        print(f"camera device: {args.device}", flush=True)
    else:
        master, path = open_port(args, "camera")
        if args.link:
            print(f"camera link: {args.link} -> {path}", flush=True)

    def write(data: bytes) -> int | None:
        if link is not None:
            return len(data) if link.write(data) else None
        try:
            return os.write(master, data)
        except BlockingIOError:
            return 0
        except OSError as e:
            if e.errno in (errno.EIO, errno.EAGAIN):
                return None
            raise

    t0 = time.monotonic()
    cam = ViscaCamera(ZoomCamera(lens, position=max(0, min(args.zoom, lens.max_position)), t_s=t0),
                      args.address)
    out = _PacedOut(write, args.baud)
    holder: dict = {}
    model_lock = threading.Lock()       # the zoom model: VISCA here, the FOV for the video thread
    server = producer = None
    if not args.no_video:
        try:
            sc, ocfg = video_config(args)
            pre = read_sequence(args.from_file) if args.from_file else None
            renderer = None if pre is not None else CameraRenderer(
                ocfg, CameraModel(ocfg.width_px, ocfg.height_px, lens), seed=sc.seed)
            server = MjpegServer(args.video_host, args.video_port).start()
        except (ValueError, OSError) as e:
            log.error("video: %s", e)
            if link is not None:
                link.close()
            if master >= 0:
                os.close(master)
            return 2

        def fov_at(t_s: float) -> float:
            with model_lock:
                return cam.model.fov_at(t_s)

        def zoom_at(t_s: float) -> float:
            with model_lock:
                return float(cam.model.position_at(t_s))

        producer = VideoProducer(renderer, server, fps=ocfg.fps, latency_s=ocfg.latency_s,
                                 latency_jitter_s=ocfg.latency_jitter_s, jpeg_quality=ocfg.jpeg_quality,
                                 fov_at_mono=fov_at, zoom_at_mono=zoom_at, seed=sc.seed, prerendered=pre)
        holder["producer"] = producer
        print(f"camera video: {server.url}", flush=True)
        log.info("video %s at %g fps, latency %.0f +- %.0f ms: %s",
                 f"from {args.from_file} ({len(pre.jpegs)} frames)" if pre is not None else
                 f"{ocfg.width_px}x{ocfg.height_px} rendered live, scenario {sc.name}",
                 ocfg.fps, ocfg.latency_s * 1e3, ocfg.latency_jitter_s * 1e3, server.url)
    threading.Thread(target=_bus_thread, args=(args, stop, holder), name="sim-camera-bus",
                     daemon=True).start()
    if producer is not None:
        producer.start()
    period = 1.0 / max(args.rate, 0.1)
    t_next_pub = t0
    bytes_in = 0
    try:
        while not stop.is_set():
            now = time.monotonic()
            dues = [t_next_pub, now + 0.05]
            for d in (cam.next_due_s(), out.due_s()):
                if d is not None:
                    dues.append(d)
            timeout = max(0.0, min(dues) - now)
            data = b""
            if link is not None:
                if link.ensure_open():
                    data = link.read_some() if timeout > 0 else b""
                    if not data and timeout > 0:
                        time.sleep(min(timeout, 0.002))
                else:
                    time.sleep(min(timeout, 0.05))
            else:
                r, _, _ = select.select([master], [], [], timeout)
                if r:
                    try:
                        data = os.read(master, 4096)
                    except (BlockingIOError, InterruptedError):
                        data = b""
                    except OSError as e:
                        if e.errno != errno.EIO:
                            raise
                        data = b""
                        time.sleep(0.01)
            now = time.monotonic()
            with model_lock:
                if data:
                    bytes_in += len(data)
                    out.add(cam.on_bytes(now, data))
                else:
                    out.add(cam.poll(now))
            out.pump(now)
            if now >= t_next_pub:
                t_next_pub = now + period
                pub, status = holder.get("pub"), holder.get("status")
                if pub is not None:
                    try:
                        pub.put(M.SimCamera(zoom_pos=cam.model.position_at(now),
                                            fov_h_rad=float(cam.model.fov_at(now))))
                    except Exception as e:  # the session may be closing
                        log.debug("publish failed: %s", e)
                if status is not None and producer is not None:
                    status.counters.update(producer.counters, **{f"video_{k}": v for k, v in server.counters.items()})
                    status.info.update(video_url=server.url, video_cpu_render_s=round(producer.cpu_s["render"], 3),
                                       video_cpu_encode_s=round(producer.cpu_s["encode"], 3))
                if status is not None:
                    status.counters.update(cam.counters, bytes_in=bytes_in, bytes_out=out.bytes_out,
                                           bytes_dropped=out.dropped, max_executing=cam.max_executing,
                                           executing=cam.executing,
                                           garbage_bytes=cam.parser_stats.garbage_bytes)
                    status.info.update(address=cam.address, zoom_pos=cam.model.position_at(now),
                                       fov_h_deg=round(math.degrees(cam.model.fov_at(now)), 3),
                                       device=args.device or "pty")
    finally:
        stop.set()
        if producer is not None:
            producer.stop()
        if server is not None:
            server.close()
        bus = holder.get("bus")
        if bus is not None:
            try:
                bus.close()
                bus.session.close()
            except Exception:
                pass
        if link is not None:
            link.close()
        if master >= 0:
            os.close(master)
        if args.link:
            try:
                if os.path.islink(args.link):
                    os.unlink(args.link)
            except OSError:
                pass
    return 0


if __name__ == "__main__":      # python -m services.sim.camera (same as tracker sim camera)
    import sys

    _p = argparse.ArgumentParser(prog="tracker sim camera", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))
