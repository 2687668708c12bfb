"""Optical service: find the aircraft in every video frame and keep the lock.

Owns one video source through the shared capture path (common/capture.py:
a V4L2 capture dongle on the camera's video output, an RTSP/HTTP stream,
or a file) and runs the detector and the lock (common/optical/, docs/optical.md)
on every frame, in its own thread, never on the bus's.

Reads:
    gimbal/feedback    GimbalFeedback  measured shaft angles, kept ~2 s and
                                       interpolated at each frame's capture time
                                       (the boresight the detection is measured from)
    track/state        TrackState      the latest track sample, predicted to the
                                       capture time: the prior and the gate
    zoom/state         ZoomState       the FOV at the capture time (common/camera.py
                                       hfov_at_ns, through the lens's zoom motion)
Publishes:
    optical/detection  OpticalDetection  one per frame, detected or not (reason)
    optical/preview    OpticalPreview    a small JPEG with the detection drawn, at
                                         preview_rate_hz (viewers only, never logged)
    svc/<host>/<instance>/status, .../params

A frame is processed when it arrives; while one is processed the next waits
(capture queue of 2: older frames are dropped and counted). A frame whose
capture time is older than max_frame_age_s, or not after the previous
frame's, gives no detection (a stale detection is never published). A
stalled or missing source is reported (status problem, one log line) and
retried by the capture path; nothing is published meanwhile. NaN or missing
track/feedback/zoom means no prior (or, without a FOV, no detection with
reason no_fov), never a crash.

Config ([optical] table; docs/optical.md):
    video = {source = "http://127.0.0.1:8080/video.mjpg", latency_s = 0.1,
             stall_timeout_s = 2.0, ...}     the capture path (common/capture.py CaptureConfig;
                                             decode is always "gray" here)
    width_px = 640, height_px = 360          the video's size (the camera model's image)
    hfov_default_deg = 0.0                   FOV when no zoom/state has arrived (0: unknown,
                                             no detection until one does)
    zoom_fov_rel_sigma = 0.03                relative FOV uncertainty while the lens zooms
    max_frame_age_s = 1.0                    older frames are dropped (stale)
    feedback_gap_s = 0.1                     feedback gaps longer than this: no boresight
    track_max_age_s = 1.0                    a track sample older than this is no prior
    preview_rate_hz = 3.0, preview_width_px = 320, preview_quality = 60
    error_model = ""                         the calibrated error model (JSON); "" = the one
                                             in common/optical/error_model.json
    mount = {...}                            the shared [mount] table
    detector = {...}                         common/optical/detect.py DetectorParams
                                             (the frame counter's corner is always masked)
    lock = {...}                             common/optical/lock.py LockParams (live parameters)
Live parameters: every [optical.lock] key (e.g. `tracker param set optical.coast_s 2`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from common.params import declared, param
from common import messages as M
from common import topics as T
from common.bus import Bus
from common.camera import CameraModel, hfov_at_ns, zooming_at_ns
from common.capture import CaptureConfig, FrameCapture
from common.models.camera_render import FRAME_COUNTER_RECT, read_frame_counter
from common.optical.detect import DetectorParams
from common.optical.error_model import ErrorModel
from common.optical.lock import FrameIn, FrameOut, LockParams, OpticalTracker
from common.optical.prior import ShaftHistory, predict_track
from common.pointing.mount import MountModel, MountParams
from common.runtime import ServiceContext, ServiceSpec

log = logging.getLogger("optical")

LOCK_COLOURS = {"tracking": (0, 200, 0), "coasting": (0, 200, 255), "lost": (0, 0, 255),
                "searching": (200, 200, 200)}


def counter_mask() -> tuple:
    """The frame counter's corner (common/models/camera_render.py), masked from
    detection with a 2 px margin (JPEG ringing)."""
    x, y, w, h = FRAME_COUNTER_RECT
    return ((x, y, x + w + 2, y + h + 2),)


@declared
@dataclass
class OpticalServiceConfig:
    video: CaptureConfig = field(default_factory=CaptureConfig)
    width_px: int = param(640, 16, 8192, "px")
    height_px: int = param(360, 16, 8192, "px")
    hfov_default_deg: float = param(0.0, 0.0, 170.0, "deg")
    zoom_fov_rel_sigma: float = param(0.03, 0.0, 1.0)
    max_frame_age_s: float = param(1.0, 0.05, 10.0, "s")
    feedback_gap_s: float = param(0.1, 0.005, 2.0, "s")
    track_max_age_s: float = param(1.0, 0.05, 10.0, "s")
    preview_rate_hz: float = param(3.0, 0.0, 30.0, "Hz")
    preview_width_px: int = param(320, 32, 1920, "px")
    preview_quality: int = param(60, 10, 95)
    error_model: str = ""
    mount: MountParams = field(default_factory=MountParams)
    detector: DetectorParams = field(default_factory=DetectorParams)
    lock: LockParams = field(default_factory=LockParams)

    def __post_init__(self) -> None:
        if self.video.decode != "gray":
            self.video = replace(self.video, decode="gray")
        # the frame counter's corner is never a target
        rects = tuple(tuple(r) for r in self.detector.mask_rects)
        if counter_mask()[0] not in rects:
            self.detector = replace(self.detector, mask_rects=rects + counter_mask())
        self._error_model = ErrorModel.load(self.error_model or None)

    @property
    def camera(self) -> CameraModel:
        return CameraModel(int(self.width_px), int(self.height_px))


def detection_message(out: FrameOut, camera: CameraModel) -> M.OpticalDetection:
    return M.OpticalDetection(
        t_sample_ns=out.t_ns, frame_counter=out.frame_counter, found=out.found,
        centroid_x_px=out.centroid_x_px, centroid_y_px=out.centroid_y_px, size_px=out.size_px,
        image_width_px=camera.width_px, image_height_px=camera.height_px,
        az_shaft_rad=out.az_shaft_rad, el_shaft_rad=out.el_shaft_rad,
        offset_x_rad=out.offset_x_rad, offset_y_rad=out.offset_y_rad,
        sigma_x_rad=out.sigma_x_rad, sigma_y_rad=out.sigma_y_rad,
        confidence=float(min(max(out.confidence, 0.0), 1.0)), lock_state=out.lock_state,
        zoom_pos=out.zoom_pos, fov_h_rad=out.fov_h_rad, fov_v_rad=out.fov_v_rad,
        zooming=out.zooming, reason=out.reason, track_seq=out.track_seq)


def preview_message(gray: np.ndarray, out: FrameOut, width_px: int, quality: int) -> M.OpticalPreview:
    """A small JPEG of the frame with the detection box, the prediction and
    its gate, and the lock state drawn (the fields carry the same, scaled)."""
    h, w = gray.shape[:2]
    s = min(1.0, width_px / float(w))
    img = cv2.resize(gray, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA) \
        if s < 1.0 else gray
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    col = LOCK_COLOURS.get(out.lock_state, (255, 255, 255))

    def sc(v):
        return v * s if math.isfinite(v) else math.nan
    px, py, gate = sc(out.pred_x_px), sc(out.pred_y_px), sc(out.gate_px)
    if math.isfinite(px) and math.isfinite(py) and abs(px) < 1e5 and abs(py) < 1e5:
        cv2.drawMarker(img, (int(round(px)), int(round(py))), (255, 160, 0), cv2.MARKER_CROSS, 9, 1)
        if math.isfinite(gate) and gate < 4 * w:
            cv2.circle(img, (int(round(px)), int(round(py))), max(2, int(round(gate))), (255, 160, 0), 1)
    cx, cy, size = sc(out.centroid_x_px), sc(out.centroid_y_px), sc(out.size_px)
    if out.found and math.isfinite(cx):
        r = max(3, int(round(size / 2 + 3)))
        cv2.rectangle(img, (int(cx) - r, int(cy) - r), (int(cx) + r, int(cy) + r), col, 1)
    label = out.lock_state + ("" if out.found else f" ({out.reason})" if out.reason else "")
    cv2.putText(img, label, (4, img.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return M.OpticalPreview(
        t_sample_ns=out.t_ns, frame_counter=out.frame_counter, jpeg=buf.tobytes() if ok else b"",
        width_px=img.shape[1], height_px=img.shape[0], scale=s, found=out.found,
        centroid_x_px=cx, centroid_y_px=cy, size_px=size, pred_x_px=px, pred_y_px=py,
        search_radius_px=gate, lock_state=out.lock_state, reason=out.reason)


class _Inputs:
    """What the bus callbacks leave for the frame thread (one lock)."""

    def __init__(self, cfg: OpticalServiceConfig):
        self.lock = threading.Lock()
        self.shafts = ShaftHistory(span_s=2.0, max_gap_s=cfg.feedback_gap_s)
        self.track = None
        self.zoom = None
        self.n_feedback = self.n_track = self.n_zoom = 0

    def on_feedback(self, m: M.GimbalFeedback, _k) -> None:
        with self.lock:
            self.n_feedback += 1
            self.shafts.add(m.t_sample_ns, m.az_shaft_rad, m.el_shaft_rad)

    def on_track(self, m: M.TrackState, _k) -> None:
        with self.lock:
            self.n_track += 1
            self.track = m

    def on_zoom(self, m: M.ZoomState, _k) -> None:
        with self.lock:
            self.n_zoom += 1
            self.zoom = m


def run(cfg: OpticalServiceConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    clock = ctx.clock     # the service's clock (common/runtime.py): loops, timers, stamps
    status = ctx.status
    cam = cfg.camera
    tracker = OpticalTracker(cam, MountModel(cfg.mount), cfg.lock, cfg.detector, cfg._error_model)
    holder = {"p": cfg.lock}

    def set_lock(p: LockParams) -> None:
        holder["p"] = p
        tracker.params = p

    ctx.params.add_table(LockParams, lambda: holder["p"], set_lock)
    ctx.params.load_saved()
    ctx.params.serve()
    log.info("error model: %s", tracker.error_model.source)

    inputs = _Inputs(cfg)
    bus.subscribe(T.GIMBAL_FEEDBACK, inputs.on_feedback, direct=True)
    bus.subscribe(T.TRACK_STATE, inputs.on_track, direct=True)
    bus.subscribe(T.ZOOM_STATE, inputs.on_zoom, direct=True)
    pub_det = bus.publisher(T.OPTICAL_DETECTION)
    pub_prev = bus.publisher(T.OPTICAL_PREVIEW)

    counts = {k: 0 for k in ("frames", "published", "found", "no_detection", "stale", "out_of_order",
                             "previews", "lock_acquired", "lock_lost")}
    reasons: dict = {}
    proc_ms: list = []
    lat_ms: list = []
    prev_state = ["searching"]

    def on_capture_event(state: str, problem: str) -> None:
        if state in ("missing", "stalled", "error"):
            status.problem("video", f"video source {cfg.video.source} {state}: {problem}")
        elif state == "streaming":
            status.problem("video", None)

    cap = FrameCapture(cfg.video, on_event=on_capture_event)
    cap.start()
    t_last_capture = 0
    t_next_preview = 0.0
    t_next_status = clock.now()
    n_found_window = n_frames_window = 0
    t_window = clock.now()
    status.state = "running"
    try:
        while not stop.is_set():
            fr = cap.get(timeout_s=0.2)
            now_mono = clock.now()
            if fr is not None:
                t_read = time.perf_counter()
                counts["frames"] += 1
                n_frames_window += 1
                now_ns = clock.time_ns()
                if fr.t_capture_ns <= t_last_capture:
                    counts["out_of_order"] += 1
                elif now_ns - fr.t_capture_ns > cfg.max_frame_age_s * 1e9:
                    counts["stale"] += 1
                else:
                    t_last_capture = fr.t_capture_ns
                    t_cap = fr.t_capture_ns
                    gray = fr.image
                    counter = fr.source_counter
                    if counter < 0:
                        c = read_frame_counter(gray)
                        counter = c if c is not None else fr.seq
                    with inputs.lock:
                        az, el, az_rate, el_rate = inputs.shafts.at(t_cap)
                        track = inputs.track
                        zoom = inputs.zoom
                    prior = predict_track(track, t_cap, cfg.track_max_age_s)
                    hfov, zooming, zpos = math.nan, False, -1
                    if zoom is not None:
                        hfov = hfov_at_ns(zoom, t_cap, cam)
                        zooming = zooming_at_ns(zoom, t_cap)
                        zpos = int(zoom.zoom_reported_pos if zoom.zoom_reported_pos >= 0 else zoom.zoom_cmd_pos)
                    if not math.isfinite(hfov) and cfg.hfov_default_deg > 0:
                        hfov = math.radians(cfg.hfov_default_deg)
                    out = tracker.process(FrameIn(
                        t_ns=t_cap, frame_counter=int(counter), gray=gray, az_shaft_rad=az, el_shaft_rad=el,
                        az_rate_rad_s=az_rate if math.isfinite(az_rate) else 0.0,
                        el_rate_rad_s=el_rate if math.isfinite(el_rate) else 0.0,
                        hfov_rad=hfov, zoom_pos=zpos, zooming=zooming,
                        fov_rel_sigma=cfg.zoom_fov_rel_sigma if zooming else 0.0, prior=prior))
                    pub_det.put(detection_message(out, cam))
                    counts["published"] += 1
                    t_done = time.perf_counter()
                    proc_ms.append((t_done - t_read) * 1e3)
                    lat_ms.append((clock.time_ns() - t_cap) * 1e-6)
                    if out.found:
                        counts["found"] += 1
                        n_found_window += 1
                    else:
                        counts["no_detection"] += 1
                        reasons[out.reason] = reasons.get(out.reason, 0) + 1
                    if out.lock_state != prev_state[0]:
                        if out.lock_state == "tracking" and prev_state[0] in ("searching", "lost"):
                            counts["lock_acquired"] += 1
                            log.info("lock acquired (frame %d, size %.0f px)", out.frame_counter, out.size_px)
                        elif prev_state[0] in ("tracking", "coasting") and out.lock_state == "lost":
                            counts["lock_lost"] += 1
                            log.info("lock lost (frame %d): %s", out.frame_counter, out.reason)
                        prev_state[0] = out.lock_state
                    if cfg.preview_rate_hz > 0 and now_mono >= t_next_preview:
                        t_next_preview = now_mono + 1.0 / cfg.preview_rate_hz
                        pub_prev.put(preview_message(gray, out, cfg.preview_width_px, cfg.preview_quality))
                        counts["previews"] += 1
            if now_mono >= t_next_status:
                t_next_status = now_mono + 1.0
                dt = max(now_mono - t_window, 1e-3)
                st = cap.status()
                pm = sorted(proc_ms[-200:])
                lm = sorted(lat_ms[-200:])
                with inputs.lock:
                    nfb, ntr, nzm = inputs.n_feedback, inputs.n_track, inputs.n_zoom
                    fb_rej = inputs.shafts.rejected
                status.counters.update(counts, feedback_in=nfb, track_in=ntr, zoom_in=nzm,
                                       feedback_refused=fb_rej,
                                       **{f"video_{k}": v for k, v in st.items()
                                          if isinstance(v, int) and not isinstance(v, bool)},
                                       **{f"reason_{k}": v for k, v in reasons.items() if k},
                                       **{f"lock_{k}": tracker.counts.get(k, 0) for k in ("split", "thin", "thin_look", "stale_look")})
                status.info.update(
                    lock_state=prev_state[0], source=cfg.video.source, video_state=st["state"],
                    frame_rate_hz=round(n_frames_window / dt, 2), found_rate_hz=round(n_found_window / dt, 2),
                    process_ms_p50=round(pm[len(pm) // 2], 2) if pm else math.nan,
                    latency_ms_p50=round(lm[len(lm) // 2], 1) if lm else math.nan,
                    decode_cpu_s=st["decode_cpu_s"], error_model=str(tracker.error_model.source))
                del proc_ms[:-200], lat_ms[:-200]
                n_frames_window = n_found_window = 0
                t_window = now_mono
                if st["state"] == "streaming" and cap.age_s() > cfg.video.stall_timeout_s:
                    status.problem("video", f"video source {cfg.video.source}: no frame for "
                                            f"{cap.age_s():.1f} s")
                if math.isnan(cap.t_last_frame_mono) and st["state"] not in ("missing", "stalled", "error"):
                    status.problem("video", f"video source {cfg.video.source}: no frame yet")
                elif st["state"] == "streaming" and cap.age_s() <= cfg.video.stall_timeout_s:
                    status.problem("video", None)
    finally:
        stop.set()
        cap.close()


SPEC = ServiceSpec(name="optical", config_cls=OpticalServiceConfig, run=run, doc=__doc__,
                   shared_sections=("mount",))
