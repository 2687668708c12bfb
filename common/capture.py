"""The one video capture path: a V4L2 device, an RTSP/HTTP URL or a video file
-> decoded frames with capture times. Missing, stalled or garbage sources
are reported and retried, never fatal; undecodable frames are dropped and
counted.

    cap = FrameCapture(CaptureConfig(source="http://127.0.0.1:8080/video.mjpg"))
    cap.start()
    f = cap.get(timeout_s=1.0)        # CapturedFrame or None
    ...
    cap.close()

Sources (`CaptureConfig.source`):

    /dev/video0, v4l2:0     a V4L2 device (an HDMI/SDI-to-USB dongle on the camera's
                            video output), through OpenCV (CAP_V4L2)
    http://..., https://... MJPEG over HTTP (multipart/x-mixed-replace): read and
                            parsed here, each JPEG decoded with cv2.imdecode; any
                            other HTTP stream goes to OpenCV's FFmpeg backend
    rtsp://, rtmp://, udp://, tcp://   an IP camera or encoder, OpenCV (CAP_FFMPEG)
    anything else           a video file (replay, benchmarks), OpenCV; `realtime`
                            paces it at its own frame rate, `loop` restarts it

Capture time of each frame (`CapturedFrame.t_capture_ns`, Unix ns):
the source's own timestamp where it has one (the MJPEG part header
`X-Timestamp-Ns`, as the camera simulator sends; a file's media time from
when it was opened), else arrival minus `latency_s` (the configured video
latency, as v1 radio frames are stamped). `timestamp_source` says which.

Reported (`state`, `problem`, `counters`, the `on_event` callback and one log
line per change): "opening", "streaming", "missing" (cannot open: no such
device/file, connection refused), "stalled" (no frame for stall_timeout_s:
the source is closed and reopened), "ended" (a file without loop), "error".
The reader retries every reopen_interval_s. Counters: frames, undecodable
(dropped), wrong_size (dropped when expect_width_px/height_px are set),
garbage_bytes (MJPEG bytes outside any part), dropped_queue_full (the
consumer was slower than the source: the oldest frame is dropped), opens,
open_failures, stalls, cpu: decode_cpu_s (cv2.imdecode / VideoCapture.read)
and thread_cpu_s (the whole reader thread), so the path's cost per frame can
be compared with the bare decode.
"""

from __future__ import annotations

import http.client
import logging
import math
import os
import socket
import threading
import time
import urllib.parse
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

log = logging.getLogger("capture")

_OPENCV_SCHEMES = ("rtsp", "rtsps", "rtmp", "udp", "tcp", "srt")


@dataclass(frozen=True)
class CaptureConfig:
    """Capture configuration (a [video] table of the service that owns the source).

    source: device, URL or file (module docstring).
    latency_s: the video latency subtracted from the arrival time when the
        source gives no timestamp of its own (0..5 s).
    use_source_timestamps: take the source's timestamp when it has one.
    decode: "color" (BGR) or "gray".
    reopen_interval_s: retry a missing/failed source this often.
    stall_timeout_s: no frame for this long = stalled (reported, reopened).
    queue_len: frames kept for the consumer (the oldest dropped when full).
    realtime, loop: for files: pace at the file's rate / restart at the end.
    expect_width_px, expect_height_px: 0 = any size; else a frame of another
        size is dropped and counted as wrong_size.
    """

    source: str = "http://127.0.0.1:8080/video.mjpg"
    latency_s: float = 0.1
    use_source_timestamps: bool = True
    decode: str = "color"
    reopen_interval_s: float = 1.0
    stall_timeout_s: float = 2.0
    queue_len: int = 2
    realtime: bool = False
    loop: bool = False
    expect_width_px: int = 0
    expect_height_px: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.source, str) or not self.source.strip():
            raise ValueError("source='': give a device (/dev/video0), a URL (http://, rtsp://) or a file")
        for name, lo, hi in (("latency_s", 0.0, 5.0), ("reopen_interval_s", 0.05, 60.0),
                             ("stall_timeout_s", 0.1, 60.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{name}={v!r}: allowed {lo:g}..{hi:g} s")
        if self.decode not in ("color", "gray"):
            raise ValueError(f"decode={self.decode!r}: allowed 'color' or 'gray'")
        if isinstance(self.queue_len, bool) or not isinstance(self.queue_len, int) or not 1 <= self.queue_len <= 1000:
            raise ValueError(f"queue_len={self.queue_len!r}: allowed 1..1000")
        for name in ("expect_width_px", "expect_height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 8192:
                raise ValueError(f"{name}={v!r}: allowed 0 (any) .. 8192")

    @property
    def kind(self) -> str:
        """'v4l2' | 'mjpeg-http' | 'stream' | 'file'."""
        s = self.source.strip()
        if s.startswith("/dev/video") or s.startswith("v4l2:"):
            return "v4l2"
        scheme = urllib.parse.urlsplit(s).scheme.lower()
        if scheme in ("http", "https"):
            return "mjpeg-http"
        if scheme in _OPENCV_SCHEMES:
            return "stream"
        return "file"


@dataclass
class CapturedFrame:
    image: np.ndarray              # BGR (decode="color") or gray, uint8
    t_capture_ns: int              # Unix ns (see timestamp_source)
    t_arrival_ns: int              # when the capture path had it (Unix ns)
    seq: int                       # 1, 2, ... frames delivered by this capture
    source_counter: int = -1       # the source's frame counter (X-Frame-Counter), -1 if none
    timestamp_source: str = "arrival-latency"   # "source" | "file" | "arrival-latency"
    encoded_bytes: int = 0


class _Stalled(Exception):
    pass


class _Missing(Exception):
    pass


class FrameCapture:
    """Reads one source in a thread; `get()` hands out decoded frames."""

    def __init__(self, cfg: CaptureConfig, *, on_event=None, clock_ns=time.time_ns) -> None:
        self.cfg = cfg
        self._on_event = on_event
        self._clock_ns = clock_ns
        self._q: deque = deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.state = "stopped"
        self.problem = ""
        self.counters = {k: 0 for k in ("frames", "undecodable", "wrong_size", "garbage_bytes",
                                        "dropped_queue_full", "opens", "open_failures", "stalls")}
        self.decode_cpu_s = 0.0
        self._thread_cpu_end = 0.0
        self._seq = 0
        self.t_last_frame_mono = math.nan
        self._resp = None          # the open HTTP connection / VideoCapture, for close()
        self._t_thread0 = 0.0

    # -- public --------------------------------------------------------------------
    def start(self) -> "FrameCapture":
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="capture", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._abort_io()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None
        self._set_state("stopped", "")
        with self._cond:
            self._cond.notify_all()

    def get(self, timeout_s: float | None = None) -> CapturedFrame | None:
        """The oldest queued frame, waiting up to timeout_s; None if none."""
        with self._cond:
            if not self._q:
                self._cond.wait_for(lambda: self._q or self._stop.is_set(), timeout_s)
            return self._q.popleft() if self._q else None

    def latest(self) -> CapturedFrame | None:
        """The newest queued frame, dropping older ones (counted), or None."""
        with self._cond:
            if not self._q:
                return None
            f = self._q.pop()
            self.counters["dropped_queue_full"] += len(self._q)
            self._q.clear()
            return f

    @property
    def thread_cpu_s(self) -> float:
        """CPU used by the reader thread so far, s (read live from its clock)."""
        th = self._thread
        if th is not None and th.is_alive() and hasattr(time, "pthread_getcpuclockid"):
            try:
                return time.clock_gettime(time.pthread_getcpuclockid(th.ident)) - self._t_thread0
            except (OSError, OverflowError):
                pass
        return self._thread_cpu_end

    def age_s(self) -> float:
        """Seconds since the last frame (inf before the first)."""
        t = self.t_last_frame_mono
        return math.inf if math.isnan(t) else time.monotonic() - t

    def status(self) -> dict:
        return {"state": self.state, "problem": self.problem, "source": self.cfg.source,
                "kind": self.cfg.kind, **self.counters, "decode_cpu_s": round(self.decode_cpu_s, 4),
                "thread_cpu_s": round(self.thread_cpu_s, 4)}

    # -- internals --------------------------------------------------------------------------
    def _set_state(self, state: str, problem: str) -> None:
        if state == self.state and problem == self.problem:
            return
        prev, self.state, self.problem = self.state, state, problem
        src = self.cfg.source
        if state in ("missing", "stalled", "error"):
            log.warning("video source %s %s: %s (retrying every %g s)", src, state, problem,
                        self.cfg.reopen_interval_s)
        elif state == "streaming":
            log.info("video source %s streaming%s", src, " again" if prev in ("missing", "stalled", "error") else "")
        elif state == "ended":
            log.info("video source %s ended", src)
        if self._on_event is not None:
            try:
                self._on_event(state, problem)
            except Exception:                     # a consumer's callback never stops capture
                log.exception("capture on_event callback failed")

    def _abort_io(self) -> None:
        r = self._resp
        if r is None:
            return
        try:
            if isinstance(r, cv2.VideoCapture):
                return                             # released by its own thread
            if r.sock is not None:                 # wake a blocked read now
                r.sock.shutdown(socket.SHUT_RDWR)
        except Exception:
            pass

    def _deliver(self, img, t_arrival_ns: int, t_capture_ns: int, ts_source: str, counter: int,
                 n_bytes: int) -> None:
        cfg = self.cfg
        if (cfg.expect_width_px and img.shape[1] != cfg.expect_width_px) or \
                (cfg.expect_height_px and img.shape[0] != cfg.expect_height_px):
            self.counters["wrong_size"] += 1
            return
        self._seq += 1
        self.counters["frames"] += 1
        self.t_last_frame_mono = time.monotonic()
        f = CapturedFrame(img, int(t_capture_ns), int(t_arrival_ns), self._seq, counter, ts_source, n_bytes)
        with self._cond:
            if len(self._q) >= cfg.queue_len:
                self._q.popleft()
                self.counters["dropped_queue_full"] += 1
            self._q.append(f)
            self._cond.notify()
        if self.state != "streaming":
            self._set_state("streaming", "")

    def _decode(self, jpeg: bytes):
        c0 = time.thread_time()
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8),
                           cv2.IMREAD_GRAYSCALE if self.cfg.decode == "gray" else cv2.IMREAD_COLOR)
        self.decode_cpu_s += time.thread_time() - c0
        return img

    def _run(self) -> None:
        cfg = self.cfg
        t_thread0 = self._t_thread0 = time.thread_time()
        self._set_state("opening", "")
        try:
            while not self._stop.is_set():
                try:
                    if cfg.kind == "mjpeg-http":
                        self._run_mjpeg_http()
                    else:
                        self._run_opencv()
                    if cfg.kind == "file" and not cfg.loop:
                        self._set_state("ended", "")
                        return
                except _Missing as e:
                    if self._stop.is_set():
                        break
                    self.counters["open_failures"] += 1
                    self._set_state("missing", str(e))
                except _Stalled as e:
                    if self._stop.is_set():
                        break
                    self.counters["stalls"] += 1
                    self._set_state("stalled", str(e))
                except (OSError, http.client.HTTPException, ValueError, cv2.error) as e:
                    if self._stop.is_set():
                        break
                    self._set_state("error", f"{type(e).__name__}: {e}")
                finally:
                    self._resp = None
                self._stop.wait(cfg.reopen_interval_s)
        finally:
            self._thread_cpu_end = time.thread_time() - t_thread0

    # -- MJPEG over HTTP ------------------------------------------------------------------------
    def _run_mjpeg_http(self) -> None:
        cfg = self.cfg
        u = urllib.parse.urlsplit(cfg.source.strip())
        conn_cls = http.client.HTTPSConnection if u.scheme == "https" else http.client.HTTPConnection
        conn = conn_cls(u.hostname or "127.0.0.1", u.port, timeout=cfg.stall_timeout_s)
        path = (u.path or "/") + (f"?{u.query}" if u.query else "")
        self._resp = conn
        try:
            conn.request("GET", path, headers={"Accept": "multipart/x-mixed-replace, image/jpeg"})
            resp = conn.getresponse()
        except (ConnectionRefusedError, socket.gaierror, FileNotFoundError) as e:
            conn.close()
            raise _Missing(f"cannot connect: {e}") from None
        except socket.timeout:
            conn.close()
            raise _Stalled(f"no answer within {cfg.stall_timeout_s:g} s") from None
        try:
            if resp.status != 200:
                raise _Missing(f"HTTP {resp.status} {resp.reason}")
            ctype = resp.getheader("Content-Type", "")
            if "multipart" not in ctype.lower():
                raise _Missing(f"not an MJPEG stream (Content-Type {ctype!r})")
            boundary = b"--" + _boundary_of(ctype).encode()
            self.counters["opens"] += 1
            self._read_parts(resp, boundary)
        except socket.timeout:
            raise _Stalled(f"no data for {cfg.stall_timeout_s:g} s") from None
        finally:
            conn.close()

    def _read_parts(self, resp, boundary: bytes) -> None:
        """Parse multipart parts from the response body with one buffer: a
        large read per refill, the headers of a part found in one search."""
        cfg = self.cfg
        fp = resp.fp if resp.fp is not None else resp
        chunk = bytearray(262144)               # one receive buffer, reused (no allocation per read)
        view = memoryview(chunk)
        readinto = getattr(fp, "readinto1", None) or fp.readinto
        latency_ns = int(round(cfg.latency_s * 1e9))
        use_ts = cfg.use_source_timestamps
        buf = bytearray()
        pos = 0
        t_last = time.monotonic()
        blen = len(boundary)

        def fill() -> None:
            n = readinto(view)
            if not n:
                raise _Stalled("the stream ended (server closed the connection)")
            buf.extend(view[:n])

        while not self._stop.is_set():
            i = buf.find(boundary, pos)
            if i < 0:
                keep = max(len(buf) - blen, pos)
                self.counters["garbage_bytes"] += len(buf[pos:keep].strip())
                del buf[:keep]
                pos = 0
                if time.monotonic() - t_last > cfg.stall_timeout_s:
                    raise _Stalled(f"no frame for {cfg.stall_timeout_s:g} s (garbage only)")
                fill()
                continue
            if i > pos:
                self.counters["garbage_bytes"] += len(buf[pos:i].strip())
            h_end = buf.find(b"\r\n\r\n", i + blen)
            if h_end < 0:
                if len(buf) - i > 65536:             # no end of headers: not a part
                    self.counters["garbage_bytes"] += len(buf) - i
                    del buf[:]
                    pos = 0
                else:
                    del buf[:i]
                    pos = 0
                fill()
                continue
            if buf[i + blen:i + blen + 2] == b"--":
                raise _Stalled("the stream ended (closing boundary)")
            n, counter, ts = -1, -1, 0
            for line in bytes(buf[i + blen:h_end]).split(b"\r\n"):
                k, _, v = line.partition(b":")
                k = k.strip().lower()
                if k == b"content-length":
                    n = _int_or(v.strip(), -1)
                elif k == b"x-frame-counter":
                    counter = _int_or(v.strip(), -1)
                elif k == b"x-timestamp-ns":
                    ts = _int_or(v.strip(), 0)
            body = h_end + 4
            if 0 <= n <= 64 * 1024 * 1024:
                while len(buf) < body + n:
                    fill()
                end = body + n
            else:
                e = buf.find(b"\xff\xd9", body)
                while e < 0:
                    if len(buf) - body > 64 * 1024 * 1024:
                        raise _Stalled("a part without Content-Length and no JPEG end in 64 MB")
                    fill()
                    e = buf.find(b"\xff\xd9", body)
                end = e + 2
            data = bytes(buf[body:end])
            pos = end
            if pos > 1 << 20:
                del buf[:pos]
                pos = 0
            t_arr = self._clock_ns()
            img = self._decode(data)
            if img is None:
                self.counters["undecodable"] += 1
                continue
            t_last = time.monotonic()
            if use_ts and ts > 0:
                self._deliver(img, t_arr, ts, "source", counter, len(data))
            else:
                self._deliver(img, t_arr, t_arr - latency_ns, "arrival-latency", counter, len(data))

    # -- OpenCV (V4L2, RTSP, files) ---------------------------------------------------------------
    def _open_opencv(self):
        cfg = self.cfg
        src = cfg.source.strip()
        t_ms = int(cfg.stall_timeout_s * 1000)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, t_ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, t_ms]
        if cfg.kind == "v4l2":
            dev = src[5:] if src.startswith("v4l2:") else src
            if dev.isdigit():
                dev = f"/dev/video{dev}"
            if not os.path.exists(dev):
                raise _Missing(f"no such device {dev}")
            cap = cv2.VideoCapture(dev, cv2.CAP_V4L2)
        elif cfg.kind == "file":
            if not os.path.isfile(src):
                raise _Missing(f"no such file {src}")
            cap = cv2.VideoCapture(src, cv2.CAP_ANY)
        else:
            cap = cv2.VideoCapture(src, cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            cap.release()
            raise _Missing("OpenCV cannot open it")
        return cap

    def _run_opencv(self) -> None:
        cfg = self.cfg
        cap = self._open_opencv()
        self._resp = cap
        self.counters["opens"] += 1
        latency_ns = int(round(cfg.latency_s * 1e9))
        t0_ns = self._clock_ns()
        t0_mono = time.monotonic()
        is_file = cfg.kind == "file"
        fails = 0
        try:
            while not self._stop.is_set():
                c0 = time.thread_time()
                ok, img = cap.read()
                self.decode_cpu_s += time.thread_time() - c0
                t_arr = self._clock_ns()
                if not ok or img is None:
                    if is_file:
                        return                              # the end of the file
                    fails += 1
                    if fails >= 3 or time.monotonic() - (self.t_last_frame_mono
                                                         if math.isfinite(self.t_last_frame_mono)
                                                         else t0_mono) > cfg.stall_timeout_s:
                        raise _Stalled(f"no frame for {cfg.stall_timeout_s:g} s")
                    self.counters["undecodable"] += 1
                    continue
                fails = 0
                if cfg.decode == "gray" and img.ndim == 3:
                    img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                if is_file:
                    t_media_ns = int(round(cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
                    if cfg.realtime:
                        wait = t0_mono + t_media_ns * 1e-9 - time.monotonic()
                        if wait > 0:
                            self._stop.wait(wait)
                    self._deliver(img, t_arr, t0_ns + t_media_ns, "file", -1, 0)
                else:
                    self._deliver(img, t_arr, t_arr - latency_ns, "arrival-latency", -1, 0)
        finally:
            cap.release()


def _boundary_of(content_type: str) -> str:
    for part in content_type.split(";"):
        k, _, v = part.strip().partition("=")
        if k.lower() == "boundary" and v:
            b = v.strip().strip('"')
            return b[2:] if b.startswith("--") else b
    return "frame"


def _int_or(v, default: int) -> int:
    if v is None:
        return default
    try:
        return int(v)
    except ValueError:
        return default
