"""The camera simulator's video: rendered frames served as MJPEG over HTTP.

Used by `tracker sim camera` (services/sim/camera.py) beside its VISCA
port. Two parts:

* `MjpegServer`: a small threaded HTTP server (loopback by default) serving
  `GET /video.mjpg` as `multipart/x-mixed-replace; boundary=frame` (what
  OpenCV's FFmpeg backend, browsers and IP encoders speak). Each part
  carries `Content-Type: image/jpeg`, `Content-Length`, and two headers of
  its own: `X-Frame-Counter` and `X-Timestamp-Ns` (the capture time, Unix
  ns, mid-exposure: the source's own timestamp the capture path uses). A
  client that falls behind gets the frames it missed, up to
  CLIENT_BACKLOG (8), then skips to the latest (counted); it never stalls
  the producer or the other clients. `GET /snapshot.jpg` answers the latest frame once.
* `prerender_sequence` / `write_sequence` / `read_sequence`: seeded
  sequences rendered ahead (`tracker sim camera --prerender FILE.mjpg
  --frames N`), served with `--from-file FILE.mjpg` at any rate and size the
  machine could not render live (benchmarks: 1280x720, 25 fps and more).
* `VideoProducer`: renders a frame per tick at `fps` (common/models/
  camera_render.py) from the true gimbal shafts (sim/gimbal, asked for
  20 ms before each frame (latest on request),
  extrapolated with their rates to the capture time), the latest true
  target (sim/truth, extrapolated with its velocity) and the true zoom FOV
  at capture time, encodes it (JPEG), publishes its truth on sim/frame and
  hands it to the server after `latency_s` +- `latency_jitter_s` (uniform,
  seeded; frames never overtake each other). Or, for benchmarks, it serves
  pre-rendered frames (`PrerenderedFrames`) at the configured rate.
"""

from __future__ import annotations

import heapq
import logging
import math
import socket
import threading
import time
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from common.models.camera_render import CameraRenderer, FrameTruth, encode_jpeg, truth_message

log = logging.getLogger("sim-camera")

BOUNDARY = "frame"
ASK_LEAD_S = 0.02        # sim/gimbal and sim/truth are asked for this long before each capture tick


CLIENT_BACKLOG = 8       # frames a client may fall behind before it skips to the latest


class _Broadcast:
    """The last CLIENT_BACKLOG frames and a condition the client threads wait on."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.seq = 0
        self.ring: dict = {}          # seq -> (jpeg, counter, t_capture_ns)
        self.jpeg = b""
        self.closed = False


class MjpegServer:
    """MJPEG over HTTP on (host, port); port 0 = a free port (see .port)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._b = _Broadcast()
        self.counters = {"clients": 0, "clients_total": 0, "parts_sent": 0, "parts_skipped": 0,
                         "bytes_sent": 0, "bad_requests": 0}
        srv = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.0"

            def log_message(self, fmt, *a):          # quiet: one line per client instead
                pass

            def do_GET(self):                         # noqa: N802 - http.server's name
                path = self.path.split("?", 1)[0]
                if path in ("/video.mjpg", "/video", "/"):
                    srv._stream(self)
                elif path == "/snapshot.jpg":
                    srv._snapshot(self)
                else:
                    srv.counters["bad_requests"] += 1
                    self.send_error(404, "try /video.mjpg or /snapshot.jpg")

        self._httpd = ThreadingHTTPServer((host, port), Handler)
        self._httpd.daemon_threads = True
        self.host = host
        self.port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="mjpeg-http", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/video.mjpg"

    def start(self) -> "MjpegServer":
        self._thread.start()
        return self

    def close(self) -> None:
        with self._b.cond:
            self._b.closed = True
            self._b.cond.notify_all()
        self._httpd.shutdown()
        self._httpd.server_close()

    def publish(self, jpeg: bytes, counter: int, t_capture_ns: int) -> None:
        """The next frame for every connected client."""
        b = self._b
        with b.cond:
            b.seq += 1
            b.jpeg = jpeg
            b.ring[b.seq] = (jpeg, int(counter), int(t_capture_ns))
            b.ring.pop(b.seq - CLIENT_BACKLOG, None)
            b.cond.notify_all()

    def _snapshot(self, h) -> None:
        b = self._b
        with b.cond:
            jpeg = b.jpeg
        if not jpeg:
            h.send_error(503, "no frame yet")
            return
        h.send_response(200)
        h.send_header("Content-Type", "image/jpeg")
        h.send_header("Content-Length", str(len(jpeg)))
        h.end_headers()
        h.wfile.write(jpeg)

    def _stream(self, h) -> None:
        b, c = self._b, self.counters
        c["clients"] += 1
        c["clients_total"] += 1
        peer = "%s:%s" % h.client_address[:2]
        log.info("video client %s connected (%d connected)", peer, c["clients"])
        try:
            h.send_response(200)
            h.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
            h.send_header("Cache-Control", "no-cache")
            h.send_header("Connection", "close")
            h.end_headers()
            h.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            last = b.seq
            while True:
                with b.cond:
                    while b.seq == last and not b.closed:
                        b.cond.wait(1.0)
                    if b.closed:
                        return
                    nxt = last + 1
                    if nxt not in b.ring:            # fell more than CLIENT_BACKLOG behind: the latest
                        c["parts_skipped"] += b.seq - nxt
                        nxt = b.seq
                    last = nxt
                    jpeg, counter, t_ns = b.ring[nxt]
                head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
                        f"X-Frame-Counter: {counter}\r\nX-Timestamp-Ns: {t_ns}\r\n\r\n").encode()
                h.wfile.write(head + jpeg + b"\r\n")
                h.wfile.flush()
                c["parts_sent"] += 1
                c["bytes_sent"] += len(head) + len(jpeg) + 2
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass
        finally:
            c["clients"] -= 1
            log.info("video client %s disconnected (%d connected)", peer, c["clients"])


@dataclass
class PrerenderedFrames:
    """Frames rendered ahead (benchmarks): JPEG bytes and their truth, served
    in a loop; frame counters keep counting up across loops."""

    jpegs: list
    truths: list


class _Latest:
    """The latest message of a topic, stored by a bus callback."""

    __slots__ = ("msg", "n")

    def __init__(self) -> None:
        self.msg = None
        self.n = 0

    def __call__(self, msg, _key=None) -> None:
        self.msg = msg
        self.n += 1


class _FromReader:
    """A bus LatestReader seen as a _Latest (.msg, .n)."""

    __slots__ = ("reader",)

    def __init__(self, reader) -> None:
        self.reader = reader

    @property
    def msg(self):
        return self.reader.latest

    @property
    def n(self) -> int:
        return self.reader.received


class VideoProducer:
    """The paced render -> encode -> (latency) -> serve loop, in its own thread."""

    def __init__(self, renderer: CameraRenderer | None, server: MjpegServer, *, fps: float,
                 latency_s: float, latency_jitter_s: float, jpeg_quality: int, fov_at_mono,
                 zoom_at_mono=None, publish_truth=None, prerendered: PrerenderedFrames | None = None,
                 seed: int = 0, t0_scenario_mono: float | None = None) -> None:
        self.renderer, self.server = renderer, server
        self.fps, self.latency_s, self.jitter_s = float(fps), float(latency_s), float(latency_jitter_s)
        self.quality = int(jpeg_quality)
        self.fov_at_mono, self.zoom_at_mono = fov_at_mono, zoom_at_mono
        self.publish_truth = publish_truth
        self.pre = prerendered
        self.gimbal = _Latest()
        self.truth = _Latest()
        self._rng = np.random.default_rng([int(seed), 0x7E1A])
        self._t0_mono = time.monotonic() if t0_scenario_mono is None else t0_scenario_mono
        self.counters = {"frames_rendered": 0, "frames_served": 0, "frames_late": 0,
                         "truth_published": 0, "no_gimbal": 0, "no_target": 0, "bad_attitude": 0,
                         "render_errors": 0}
        self.cpu_s = {"render": 0.0, "encode": 0.0}
        self._readers: tuple = ()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-video", daemon=True)

    def start(self) -> "VideoProducer":
        self._thread.start()
        return self

    def set_readers(self, gimbal_reader, truth_reader) -> None:
        """Fetch sim/gimbal and sim/truth on request (bus LatestReaders),
        asked for ASK_LEAD_S before each capture tick."""
        self.gimbal, self.truth = _FromReader(gimbal_reader), _FromReader(truth_reader)
        self._readers = (gimbal_reader, truth_reader)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    # -- one frame -------------------------------------------------------------------
    def _inputs(self, t_cap_ns: int):
        g, tr = self.gimbal.msg, self.truth.msg
        if g is None:
            el, az, el_r, az_r = 0.3, 0.0, 0.0, 0.0
        else:
            dt = (t_cap_ns - g.t_sample_ns) * 1e-9 if g.t_sample_ns else 0.0
            dt = min(max(dt, 0.0), 0.2)
            el_r, az_r = g.el_rate_rad_s, g.az_rate_rad_s
            el, az = g.el_shaft_rad + el_r * dt, g.az_shaft_rad + az_r * dt
        if tr is None:
            pos = vel = None
            q = (1.0, 0.0, 0.0, 0.0)
        else:
            dt = (t_cap_ns - tr.t_sample_ns) * 1e-9 if tr.t_sample_ns else 0.0
            dt = min(max(dt, 0.0), 0.5)
            vel = np.asarray(tr.vel_enu_mps, dtype=float)
            pos = np.asarray(tr.pos_enu_m, dtype=float) + vel * dt
            q = tuple(tr.quat_wxyz) if len(tr.quat_wxyz) == 4 else ()
            nq = math.sqrt(sum(x * x for x in q)) if q and all(math.isfinite(x) for x in q) else 0.0
            if not 0.5 < nq < 2.0:              # missing or bad attitude: level, heading north (counted)
                self.counters["bad_attitude"] += 1
                q = (1.0, 0.0, 0.0, 0.0)
            else:
                q = tuple(x / nq for x in q)
        return el, az, el_r, az_r, pos, vel, q

    def _make(self, k: int, t_cap_mono: float, t_cap_ns: int) -> tuple[bytes, FrameTruth | None]:
        if self.pre is not None:            # the file's own counters (in the corner too): they repeat per loop
            i = (k - 1) % len(self.pre.jpegs)
            return self.pre.jpegs[i], self.pre.truths[i]
        el, az, el_r, az_r, pos, vel, q = self._inputs(t_cap_ns)
        if self.gimbal.msg is None:
            self.counters["no_gimbal"] += 1
        if pos is None:
            self.counters["no_target"] += 1
            pos = np.array([0.0, 0.0, -1e6])          # far below: never in view
            vel = np.zeros(3)
        c0 = time.process_time()
        img, truth = self.renderer.render(
            t_cap_mono - self._t0_mono, el, az, pos, q, float(self.fov_at_mono(t_cap_mono)), frame_counter=k,
            el_rate_rad_s=el_r, az_rate_rad_s=az_r, target_vel_enu_mps=vel,
            zoom_pos=float(self.zoom_at_mono(t_cap_mono)) if self.zoom_at_mono else math.nan)
        c1 = time.process_time()
        jpeg = encode_jpeg(img, self.quality)
        self.cpu_s["render"] += c1 - c0
        self.cpu_s["encode"] += time.process_time() - c1
        self.counters["frames_rendered"] += 1
        return jpeg, truth

    def _run(self) -> None:
        period = 1.0 / self.fps
        t_next = time.monotonic() + period
        k = 0
        pending: list = []           # (t_due_mono, k, jpeg, t_cap_ns)
        last_due = 0.0
        lead = min(ASK_LEAD_S, period / 2)
        asked_for = -1.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if self._readers and asked_for != t_next and now >= t_next - lead:
                    for r in self._readers:              # the truth for this tick, fresh
                        r.poll(now)
                    asked_for = t_next
                due = min(t_next, pending[0][0]) if pending else t_next
                if self._readers and asked_for != t_next:
                    due = min(due, t_next - lead)
                if due > now:
                    self._stop.wait(due - now)
                    continue
                while pending and pending[0][0] <= now:
                    _, kk, jpeg, t_ns = heapq.heappop(pending)
                    self.server.publish(jpeg, kk, t_ns)
                    self.counters["frames_served"] += 1
                if t_next <= now:
                    if now - t_next > period:            # fell behind (CPU): skip, do not burst
                        self.counters["frames_late"] += int((now - t_next) / period)
                        t_next = now
                    t_cap_mono = t_next
                    t_next += period
                    k += 1
                    t_cap_ns = time.time_ns() - int(round((now - t_cap_mono) * 1e9))
                    try:
                        jpeg, truth = self._make(k, t_cap_mono, t_cap_ns)
                    except Exception as e:           # never let one frame stop the video
                        self.counters["render_errors"] += 1
                        if self.counters["render_errors"] == 1:
                            log.exception("frame %d could not be rendered (counted as render_errors): %s", k, e)
                        continue
                    lat = self.latency_s + (float(self._rng.uniform(-self.jitter_s, self.jitter_s))
                                            if self.jitter_s > 0 else 0.0)
                    t_due = max(t_cap_mono + lat, last_due, time.monotonic())
                    last_due = t_due
                    t_sent_ns = t_cap_ns + int(round((t_due - t_cap_mono) * 1e9))
                    counter = truth.frame_counter if (self.pre is not None and truth is not None) else k
                    heapq.heappush(pending, (t_due, counter, jpeg, t_cap_ns))
                    if truth is not None and self.publish_truth is not None:
                        try:
                            self.publish_truth(truth_message(truth, t_cap_ns, t_sent_ns))
                            self.counters["truth_published"] += 1
                        except Exception as e:            # the session may be closing
                            log.debug("sim/frame publish failed: %s", e)
        except Exception:
            log.exception("video producer failed")
            raise


# ---- pre-rendered, seeded sequences (benchmarks, higher rates, 1280x720) ----------------------
def prerender_sequence(scenario, n_frames: int, *, fps: float | None = None, pointing_sigma_rad: float = 0.01,
                       start_s: float = 10.0):
    """Render n_frames of a scenario (its trajectory, its [optical] settings
    and seed) as the camera would see them with the gimbal following the
    target with a slowly wandering, seeded pointing error (sigma
    pointing_sigma_rad per axis, 2 s correlation) and the zoom service's
    apparent-size rule (common/zoom.py). Returns (jpegs, truths)."""
    from common.pointing.mount import MountModel
    from common.zoom import apparent_size_anchor_table
    o = scenario.optical
    fps = float(fps or o.fps)
    cam = o.camera()
    r = CameraRenderer(o, cam, MountModel(), seed=scenario.seed)
    traj = scenario.make_trajectory()
    table = apparent_size_anchor_table(cam.lens.fov, target_span_m=o.wingspan_m)
    rng = np.random.default_rng([int(scenario.seed), 0xF11E])
    a = math.exp(-1.0 / (fps * 2.0))
    ex = ey = 0.0
    mount = MountModel()
    jpegs, truths = [], []
    for k in range(int(n_frames)):
        t = start_s + k / fps
        st = traj.state(t)
        pos = np.asarray(st.pos_enu_m, dtype=float).reshape(3)
        vel = np.asarray(st.vel_enu_mps, dtype=float).reshape(3)
        q = np.asarray(traj.attitude_quat(t), dtype=float).reshape(4)
        ex = a * ex + math.sqrt(1 - a * a) * pointing_sigma_rad * float(rng.standard_normal())
        ey = a * ey + math.sqrt(1 - a * a) * pointing_sigma_rad * float(rng.standard_normal())
        el, az = mount.direction_to_shafts(tuple(pos))
        rng_m = float(np.linalg.norm(pos))
        zoom = table.zoom_for_range(rng_m)
        hfov = cam.hfov_rad(zoom)
        # the line of sight's angular rate: the gimbal follows it
        d1 = pos + vel * 0.01
        el1, az1 = mount.direction_to_shafts(tuple(d1))
        img, tr = r.render(t, el + ey, az + ex / max(math.cos(el), 0.2), pos, q, hfov, frame_counter=k + 1,
                           el_rate_rad_s=(el1 - el) / 0.01,
                           az_rate_rad_s=((az1 - az + math.pi) % (2 * math.pi) - math.pi) / 0.01,
                           target_vel_enu_mps=vel, zoom_pos=zoom)
        jpegs.append(encode_jpeg(img, o.jpeg_quality))
        truths.append(tr)
    return jpegs, truths


def write_sequence(path, jpegs, truths) -> None:
    """`path` (.mjpg): the JPEGs back to back (FFmpeg/OpenCV read it as an
    MJPEG file); `path` + '.truth.jsonl': one line per frame with its byte
    offset, length and FrameTruth fields."""
    import json
    from pathlib import Path
    p = Path(path)
    off = 0
    with open(p, "wb") as fj, open(p.with_name(p.name + ".truth.jsonl"), "w") as ft:
        for j, tr in zip(jpegs, truths):
            fj.write(j)
            rec = {"offset": off, "length": len(j), **(tr.__dict__ if tr is not None else {})}
            ft.write(json.dumps(rec, allow_nan=True) + "\n")
            off += len(j)


def read_sequence(path) -> PrerenderedFrames:
    """A sequence written by write_sequence (ValueError naming the file when
    it is missing, truncated or inconsistent)."""
    import json
    from pathlib import Path
    p = Path(path)
    idx = p.with_name(p.name + ".truth.jsonl")
    if not p.is_file() or not idx.is_file():
        raise ValueError(f"{p}: a pre-rendered sequence needs {p.name} and {idx.name}")
    data = p.read_bytes()
    jpegs, truths = [], []
    with open(idx) as f:
        for i, line in enumerate(f):
            try:
                rec = json.loads(line)
                o, n = int(rec.pop("offset")), int(rec.pop("length"))
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{idx}: line {i + 1}: {e}") from None
            if o < 0 or o + n > len(data):
                raise ValueError(f"{idx}: line {i + 1}: bytes {o}..{o + n} beyond the end of {p.name}")
            jpegs.append(data[o:o + n])
            truths.append(FrameTruth(**rec) if rec else None)
    if not jpegs:
        raise ValueError(f"{idx}: no frames")
    return PrerenderedFrames(jpegs, truths)
