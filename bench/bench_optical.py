"""Optical detector and lock on pre-rendered seeded sequences; OpenCV's trackers beside it.

`tracker bench optical [--seeds 0,1] [--frames 240] [--sizes 640x360,1280x720]
[--kinds sizes,clouds,...] [--trackers MIL,KCF,CSRT] [--write-model] [--dump DIR]`; `--service`
(the whole service as a process); `--match` (the robust appearance match alone at tight zoom,
beside the full search it replaced: the same answers counted, ms per call).

Sequences (common/models/camera_render.py, rendered and JPEG-encoded before
anything is timed, seeded): `sizes` (the target sweeps 3..200 px across),
`clouds` (drifting clouds hide it, partly and fully), `sun` (the sun and its
glare beside it), `birds` (birds crossing near it), `second` (a second
aircraft crossing), `blur` (fast motion: motion blur), `large` (a tight
zoom: the target 80 px across, birds crossing it). The gimbal follows
the target with a wandering pointing error, the track prior carries a GPS
like bias, and the tracker gets the true shafts and FOV (the pixel metrics
do not depend on them).

Figures (the issue's targets in brackets):
  recall         found within max(2 px, size/2) of the truth centroid, over
                 frames with the target visible (<= half hidden), >= 4 px (>= 99 %)
  false          found farther than max(3 px, size) from the target, per frame (<= 0.1 %)
  on distractor  found nearer to a distractor than to the target and more than
                 COINCIDENT_PX from it (0 frames); `coinc.`: found nearer to a
                 distractor but within COINCIDENT_PX of the target (a bird or an
                 aircraft centred on the target: the detection is the target's
                 to within its own error), counted apart, never hidden
  err RMS        centroid error of the correct detections, px (<= 0.5)
  NEES RMS       error / the centroid sigma per axis, RMS (0.8..1.2), on seeds
                 other than the calibration's when the model is written
  occl. lock     lock kept (tracking/coasting) through partial occlusion (clouds)
  per frame      decode + detection ms (CPU time of the process, all threads: on a shared
                 machine, waiting for a core is not work), beside the bare decode floor of the
                 same JPEGs measured interleaved in the same run (<= 2x), and
                 the processing alone (capture read returned -> detection built)
  CPU @25 fps    (decode + detection) x 25 / s, % of one core (<= 25 %)
OpenCV trackers (initialised on the truth box at the first visible frame,
re-initialised never): success = box centre within max(3 px, size) of the
truth, centroid error RMS, ms per frame.

--write-model writes common/optical/error_model.json (docs/optical.md) from
the calibration seeds (the first half of --seeds) and scores NEES on the rest.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from bench.machine import machine_line
from common import messages as M
from common.camera import CameraModel
from common.models.camera_render import FRAME_COUNTER_RECT, CameraRenderer, OpticalConfig, encode_jpeg
from common.optical.detect import (Detector, DetectorParams, _parabola, appearance_of, match_appearance,
                                   match_appearance_robust)
from common.optical.error_model import DEFAULT_PATH, ErrorModel
from common.optical.lock import FrameIn, OpticalTracker
from common.optical.prior import predict_track

COINCIDENT_PX = 1.0     # a detection this close to the target is on it (2x the centroid RMS target)
# the merged-detection measurement (the tracking benchmark's fast path models it:
# bench/tracking/optical.py OpticalScene.birds_p / second_p): a detection on the
# target is "pulled" when its error's component toward the nearest distractor
# exceeds PULL_SIGMAS times its own reported sigma; a distractor is "within the
# merge distance" when its centre is within the target's half size + MERGE_PAD_PX
# of the target's centroid (the fast path's merge distance)
PULL_SIGMAS = 3.0
MERGE_PAD_PX = 2.0
KINDS = ("sizes", "clouds", "sun", "birds", "second", "blur", "large")
SIZE_EDGES = [3, 4, 6, 10, 16, 25, 40, 64, 100, 160, 260]
SNR_EDGES = [0, 15, 30, 60, 120, 1e9]
BLUR_EDGES = [0, 1, 3, 6, 12, 1e9]


def counter_mask() -> tuple:
    x, y, w, h = FRAME_COUNTER_RECT
    return ((x, y, x + w + 2, y + h + 2),)


@dataclass
class Sequence:
    kind: str
    seed: int
    width: int
    height: int
    fps: float
    jpegs: list = field(default_factory=list)
    truth: list = field(default_factory=list)
    inputs: list = field(default_factory=list)     # (t_ns, az, el, az_rate, el_rate, hfov, TrackState)


def _dir(az, el):
    ce = math.cos(el)
    return np.array([ce * math.sin(az), ce * math.cos(az), math.sin(el)])


def make_sequence(kind: str, seed: int, n: int, width: int, height: int, fps: float = 25.0) -> Sequence:
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    az0, el0 = math.radians(rng.uniform(0, 360)), math.radians(rng.uniform(12, 35))
    hfov = math.radians({"sizes": 10.0, "blur": 25.0, "large": 10.0}.get(kind, 15.0))
    cam = CameraModel(width, height)
    f_px = cam.focal_px(hfov)
    w_az = rng.choice([-1, 1]) * math.radians({"blur": 12.0}.get(kind, 1.5))
    size_px = (80.0 if kind == "large" else 18.0) * width / 640
    kw = dict(width_px=width, height_px=height, fps=fps, cloud_count=3, noise_sigma=2.0,
              jpeg_quality=85, latency_s=0.0, latency_jitter_s=0.0, exposure_s=0.01, wind_deg_s=0.05)
    kw["cloud_count"] = 2 if kind == "sizes" else 0
    dur = n / fps
    if kind == "clouds":
        # puffs across the path: partial then full occlusions
        puffs = []
        for i in range(3):
            t_c = dur * (0.25 + 0.25 * i)
            el_c = el0 + math.radians(1.0) * math.sin(0.4 * t_c)
            puffs.append([math.degrees(az0 + w_az * t_c) - 0.05 * t_c,
                          math.degrees(el_c) + rng.uniform(-0.25, 0.25) + (0.35 if i == 0 else 0.0),
                          rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.2)])
        kw.update(clouds=puffs, cloud_count=0)
    elif kind == "sun":
        kw.update(sun=True, sun_az_deg=math.degrees(az0) + rng.uniform(2.5, 4.0) * rng.choice([-1, 1]),
                  sun_el_deg=math.degrees(el0) + rng.uniform(-1.5, 1.5))
    elif kind == "birds":
        birds = []
        for i in range(4):
            birds.append([dur * (0.1 + 0.22 * i), 1.5, rng.uniform(-1.5, -0.8), rng.uniform(-0.4, 0.4),
                          rng.uniform(0.5, 1.0), rng.uniform(-0.2, 0.2), rng.uniform(25, 60), 0.35])
        kw.update(bird_list=birds)
    elif kind == "second":
        kw.update(second_aircraft_list=[[dur * 0.2, dur * 0.6, -1.2, 0.6, 2.4 / (dur * 0.6), -1.2 / (dur * 0.6),
                                         rng.uniform(500, 900), 2.0]])
    elif kind == "blur":
        kw.update(exposure_s=0.03)
    elif kind == "large":
        # tracker sim's locked zoom: the target large (80 px across at
        # 640x360), birds crossing it (merged blobs: the robust match's
        # regime, the target's own displaced pixels foreign at the prediction)
        birds = []
        for i in range(3):
            birds.append([dur * (0.15 + 0.28 * i), 2.5, rng.uniform(-1.6, -1.2), rng.uniform(-0.3, 0.3),
                          rng.uniform(0.8, 1.2), rng.uniform(-0.1, 0.1), rng.uniform(30, 60), 0.35])
        kw.update(bird_list=birds)
    cfg = OpticalConfig(**kw)
    ren = CameraRenderer(cfg, seed=seed)
    seq = Sequence(kind, seed, width, height, fps)
    bias = rng.normal(0, 4.0, 3)
    for k in range(n):
        t = k / fps
        if kind == "sizes":     # log sweep 3 -> 200 px across, and back
            a = (k / max(n - 1, 1))
            a = 2 * a if a < 0.5 else 2 * (1 - a)
            size_px = 3.0 * (200.0 / 3.0) ** a * width / 640
        r = f_px * cfg.wingspan_m / size_px
        az = az0 + w_az * t
        el = el0 + math.radians(1.0) * math.sin(0.4 * t)
        d = _dir(az, el)
        pos = d * r
        d2 = _dir(az + w_az * 0.01, el + math.radians(1.0) * 0.4 * math.cos(0.4 * t) * 0.01)
        vel = (d2 * r - pos) / 0.01
        # the gimbal: a wandering pointing error (a fraction of the frame)
        e_az = 0.22 * hfov * math.sin(0.7 * t + seed)
        e_el = 0.12 * hfov * math.sin(0.53 * t + 2 * seed)
        el_s, az_s = ren.shafts_at(_dir(az + e_az / max(math.cos(el), 0.2), el + e_el))
        el_s2, az_s2 = ren.shafts_at(_dir(az + w_az * 0.01 + 0.22 * hfov * math.sin(0.7 * (t + 0.01) + seed)
                                          / max(math.cos(el), 0.2),
                                          el + 0.12 * hfov * math.sin(0.53 * (t + 0.01) + 2 * seed)))
        az_rate, el_rate = (az_s2 - az_s) / 0.01, (el_s2 - el_s) / 0.01
        yaw = math.atan2(vel[0], vel[1])
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        img, tr = ren.render(t, el_s, az_s, pos, q, hfov, frame_counter=k, el_rate_rad_s=el_rate,
                             az_rate_rad_s=az_rate, target_vel_enu_mps=vel)
        seq.jpegs.append(encode_jpeg(img, cfg.jpeg_quality))
        seq.truth.append(tr)
        t_ns = int(1e9 + t * 1e9)
        noise = rng.normal(0, 0.3, 3)
        ts = M.TrackState(status="tracking", pos_enu_m=tuple(pos + bias + noise), vel_enu_mps=tuple(vel),
                          cov_m=[9.0 if i % 7 == 0 else 0.0 for i in range(36)],
                          t_sample_ns=t_ns - 20_000_000, seq=k + 1)
        seq.inputs.append((t_ns, az_s, el_s, az_rate, el_rate, hfov, ts))
    return seq


def _visible(tr) -> bool:
    return bool(tr.in_frame and math.isfinite(tr.centroid_u_px) and tr.hidden_fraction <= 0.5)


def run_ours(seq: Sequence, error_model: ErrorModel | None = None):
    cam = CameraModel(seq.width, seq.height)
    trk = OpticalTracker(cam, detector=DetectorParams(mask_rects=counter_mask()), error_model=error_model)
    outs, t_proc, t_all = [], [], []
    for jpg, (t_ns, az, el, azr, elr, hfov, ts) in zip(seq.jpegs, seq.inputs):
        buf = np.frombuffer(jpg, np.uint8)
        t0 = time.process_time()
        g = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)       # as the service's capture path decodes
        t1 = time.process_time()
        out = trk.process(FrameIn(t_ns=t_ns, frame_counter=len(outs), gray=g, az_shaft_rad=az, el_shaft_rad=el,
                                  az_rate_rad_s=azr, el_rate_rad_s=elr, hfov_rad=hfov,
                                  prior=predict_track(ts, t_ns)))
        det = M.OpticalDetection(frame_counter=out.frame_counter, t_sample_ns=t_ns, found=out.found,
                                 centroid_x_px=out.centroid_x_px, centroid_y_px=out.centroid_y_px)
        det.encode()
        t2 = time.process_time()
        t_proc.append(t2 - t1)
        t_all.append(t2 - t0)
        outs.append(out)
    return outs, t_proc, t_all


def decode_floor(seq: Sequence, flag=cv2.IMREAD_COLOR) -> list:
    """OpenCV decoding the same JPEGs, nothing else (colour: what any viewer
    or OpenCV's VideoCapture does; grey: what the service's capture does)."""
    ts = []
    for jpg in seq.jpegs:
        buf = np.frombuffer(jpg, np.uint8)
        t0 = time.process_time()
        cv2.imdecode(buf, flag)
        ts.append(time.process_time() - t0)
    return ts


def distractor_pull(tr, o) -> tuple:
    """(separation px, pull px): the nearest distractor's centre from the target's
    truth centroid, and the detection's error component toward it (NaN, NaN:
    no distractor in the frame, or no truth centroid; pull NaN: nothing found)."""
    dd = tr.distractors_uv_px
    if not dd or not math.isfinite(tr.centroid_u_px):
        return math.nan, math.nan
    sep, dx, dy = min((math.hypot(dd[2 * i] - tr.centroid_u_px, dd[2 * i + 1] - tr.centroid_v_px),
                       dd[2 * i] - tr.centroid_u_px, dd[2 * i + 1] - tr.centroid_v_px)
                      for i in range(len(dd) // 2))
    if not o.found or not sep > 0:
        return sep, math.nan
    return sep, ((o.centroid_x_px - tr.centroid_u_px) * dx + (o.centroid_y_px - tr.centroid_v_px) * dy) / sep


def score(seq: Sequence, outs: list) -> dict:
    s = dict(vis=0, hit=0, false=0, distractor=0, coincident=0, frames=len(outs), err=[], nx=[],
             occl_frames=0, occl_locked=0, near=0, near_found=0, pulled=0, pulled_near=0, pull_max_px=0.0,
             pull_max_size=0.0)
    for tr, o in zip(seq.truth, outs):
        sep, pull = distractor_pull(tr, o)
        near = _visible(tr) and sep <= 0.5 * tr.size_px + MERGE_PAD_PX
        s["near"] += near
        s["near_found"] += near and o.found
        if o.found and pull == pull:
            if pull > PULL_SIGMAS * o.sigma_px:
                s["pulled"] += 1
                s["pulled_near"] += near
            s["pull_max_px"] = max(s["pull_max_px"], pull)
            s["pull_max_size"] = max(s["pull_max_size"], pull / max(tr.size_px, 1.0))
        vis = _visible(tr) and tr.size_px >= 4
        f_px = CameraModel(seq.width, seq.height).focal_px(tr.fov_h_rad)
        if vis:
            s["vis"] += 1
        if 0.05 < tr.hidden_fraction <= 0.5 and tr.in_frame:
            s["occl_frames"] += 1
            s["occl_locked"] += o.lock_state in ("tracking", "coasting")
        if not o.found:
            continue
        d_t = math.hypot(o.centroid_x_px - tr.centroid_u_px, o.centroid_y_px - tr.centroid_v_px) \
            if math.isfinite(tr.centroid_u_px) else math.inf
        dd = tr.distractors_uv_px
        d_d = min((math.hypot(o.centroid_x_px - dd[2 * i], o.centroid_y_px - dd[2 * i + 1])
                   for i in range(len(dd) // 2)), default=math.inf)
        tol_hit = max(2.0, 0.5 * max(tr.size_px, 1.0))
        if d_d < d_t:
            s["distractor" if d_t > COINCIDENT_PX else "coincident"] += 1
        if d_t > max(3.0, tr.size_px):
            s["false"] += 1
            continue
        if vis and d_t <= tol_hit:
            s["hit"] += 1
        ex, ey = o.centroid_x_px - tr.centroid_u_px, o.centroid_y_px - tr.centroid_v_px
        s["err"].append(math.hypot(ex, ey))
        # the centroid's own sigma (the angle sigma adds the capture-time and
        # zoom terms, which pixel truth does not exercise)
        s["nx"] += [ex / o.sigma_px, ey / o.sigma_px]
    return s


def run_cv_tracker(name: str, seq: Sequence, max_frames: int = 10**9):
    make = getattr(cv2, f"Tracker{name}_create", None) or getattr(getattr(cv2, "legacy", None) or cv2,
                                                                   f"Tracker{name}_create", None)
    if make is None:
        return None
    trk = None
    ok_n = n = 0
    errs, ts = [], []
    for jpg, tr in list(zip(seq.jpegs, seq.truth))[:max_frames]:
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        if trk is None:
            if _visible(tr) and tr.size_px >= 4:
                s = max(tr.size_px, 6.0) + 4
                box = (int(tr.centroid_u_px - s / 2), int(tr.centroid_v_px - s / 2), int(s), int(s))
                trk = make()
                t0 = time.perf_counter()
                trk.init(img, box)
                ts.append(time.perf_counter() - t0)
            continue
        t0 = time.perf_counter()
        ok, box = trk.update(img)
        ts.append(time.perf_counter() - t0)
        if not (_visible(tr) and tr.size_px >= 4):
            continue
        n += 1
        if ok:
            cx, cy = box[0] + box[2] / 2 - 0.5, box[1] + box[3] / 2 - 0.5
            e = math.hypot(cx - tr.centroid_u_px, cy - tr.centroid_v_px)
            if e <= max(3.0, tr.size_px):
                ok_n += 1
                errs.append(e)
    return dict(success=ok_n / max(n, 1), n=n, err=errs, ms=1e3 * statistics.median(ts) if ts else math.nan)


DUMP_FIELDS = ("frame", "visible", "truth_u_px", "truth_v_px", "truth_size_px", "hidden", "blur_px",
               "found", "x_px", "y_px", "err_px", "size_px", "snr", "sigma_px", "reason", "lock_state",
               "pred_x_px", "pred_y_px", "gate_px", "n_candidates", "distr_sep_px", "distr_pull_px",
               "rejected")


def dump_sequence(path: Path, seq: Sequence, outs: list) -> None:
    """Per frame: the truth and what the tracker said (--dump)."""
    rows = [",".join(DUMP_FIELDS)]
    for k, (tr, o) in enumerate(zip(seq.truth, outs)):
        err = math.hypot(o.centroid_x_px - tr.centroid_u_px, o.centroid_y_px - tr.centroid_v_px) \
            if o.found and math.isfinite(tr.centroid_u_px) else math.nan
        rej = " ".join(f"{k_}:{v}" for k_, v in sorted(o.rejected.items()))
        sep, pull = distractor_pull(tr, o)
        vals = (k, int(_visible(tr) and tr.size_px >= 4), tr.centroid_u_px, tr.centroid_v_px, tr.size_px,
                tr.hidden_fraction, tr.motion_blur_px, int(o.found), o.centroid_x_px, o.centroid_y_px, err,
                o.size_px, o.snr, o.sigma_px, o.reason, o.lock_state, o.pred_x_px, o.pred_y_px, o.gate_px,
                o.n_candidates, sep, pull, rej)
        rows.append(",".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in vals))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")


def _rms(x):
    return math.sqrt(sum(v * v for v in x) / len(x)) if x else math.nan


def fit_model(rows: list, recall_rows: list, false_rate: float, distractor: int, args, latency_s: float) -> dict:
    """The error model (docs/optical.md) from (size, snr, blur, ex, ey) rows."""
    nS, nN, nB = len(SIZE_EDGES) - 1, len(SNR_EDGES) - 1, len(BLUR_EDGES) - 1
    acc = [[[] for _ in range(nN)] for _ in range(nS)]
    accb = [[] for _ in range(nB)]

    def bi(edges, x):
        for i in range(len(edges) - 1):
            if x < edges[i + 1]:
                return i
        return len(edges) - 2
    for size, snr, blur, ex, ey in rows:
        acc[bi(SIZE_EDGES, size)][bi(SNR_EDGES, snr)] += [ex, ey]
        accb[bi(BLUR_EDGES, blur)] += [ex, ey]
    sig = [[(round(_rms(c), 4) if len(c) >= 8 else None) for c in row] for row in acc]
    cnt = [[len(c) // 2 for c in row] for row in acc]
    rec = [[0, 0] for _ in range(nS)]
    recb = [[0, 0] for _ in range(nB)]
    for size, blur, hit in recall_rows:
        r = rec[bi(SIZE_EDGES, size)]
        r[0] += hit
        r[1] += 1
        rb = recb[bi(BLUR_EDGES, blur)]
        rb[0] += hit
        rb[1] += 1
    return {
        "version": 1,
        "generated_by": f"tracker bench optical --seeds {args.seeds} --frames {args.frames} "
                        f"--sizes {args.sizes} (calibration seeds {args.calib_seeds})",
        "size_px_edges": SIZE_EDGES, "snr_edges": [e if e < 1e8 else 1e9 for e in SNR_EDGES],
        "sigma_px": sig, "n": cnt,
        "recall": [round(a / b, 4) if b else None for a, b in rec],
        "recall_n": [b for _, b in rec],
        "blur_px_edges": [e if e < 1e8 else 1e9 for e in BLUR_EDGES],
        "sigma_px_blur": [round(_rms(c), 4) if len(c) >= 8 else None for c in accb],
        "recall_blur": [round(a / b, 4) if b else None for a, b in recb],
        "false_detection_rate": false_rate,
        "distractor_lock_frames": distractor,
        "latency_s": round(latency_s, 4),
    }


def service_cpu(window_s: float = 20.0, fps: float = 25.0, width: int = 640, height: int = 360) -> int:
    """The whole optical service as a process: `tracker sim camera` at
    width x height, fps -> `tracker run optical`, with gimbal/feedback at
    200 Hz and track/state at 100 Hz fed as the real system publishes them;
    the service's CPU (utime + stime from /proc) over window_s, its frame and
    found rates, processing and capture->publish p50 (from its status)."""
    import tempfile
    import threading
    import uuid

    from bench.bench_system_cpu import read_sample
    from common import topics as T
    from common.bus import Bus, BusConfig, open_session, wait_until
    from common.pointing.mount import MountModel
    from common.procs import ChildProcess, free_tcp_port, wait_tcp_port

    tmp = Path(tempfile.mkdtemp(prefix="bench-optical-"))
    port = free_tcp_port()
    endpoint, site = f"tcp/127.0.0.1:{port}", "b" + uuid.uuid4().hex[:8]
    env = {"TRACKER_CONNECT": endpoint, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state")}
    procs = [ChildProcess("router", ["router", "--listen", endpoint], log_path=tmp / "router.log")]
    stop = threading.Event()
    bus = None
    try:
        if not wait_tcp_port(port, 20):
            print("service CPU: the router did not start")
            return 1
        cam = ChildProcess("sim-camera", ["sim", "camera", "--set", "optical.cloud_count=2", "--fps", str(fps),
                                          "--width", str(width), "--height", str(height), "--zoom", "0x2000"],
                           env=env, log_path=tmp / "camera.log")
        procs.append(cam)
        url = {}

        def have_url():
            for line in cam.output().splitlines():
                if line.startswith("camera video: "):
                    url["u"] = line.split(": ", 1)[1].strip()
                    return True
            return False
        if not wait_until(have_url, 40):
            print("service CPU: the camera simulator did not start:", cam.output()[-500:])
            return 1
        hfov = math.degrees(CameraModel(width, height).hfov_rad(0x2000))
        opt = ChildProcess("optical", ["run", "optical", "--set", f'optical.video.source="{url["u"]}"',
                                       "--set", f"optical.width_px={width}", "--set", f"optical.height_px={height}",
                                       "--set", f"optical.hfov_default_deg={hfov}"], env=env,
                           log_path=tmp / "optical.log")
        procs.append(opt)
        cfg = BusConfig(site=site, host="bench", connect=[endpoint])
        bus = Bus(open_session(cfg, stop=stop), cfg, "bench")
        statuses = []
        bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m) if m.service == "optical" else None)
        if not bus.wait_for_alive(["optical", "sim-camera"], 40):
            print("service CPU: the optical service did not come up:", opt.output()[-800:])
            return 1
        pos = (60.0, 150.0, 40.0)
        el, az = MountModel().direction_to_shafts(pos)
        pubs = {t: bus.publisher(t) for t in (T.SIM_TRUTH, T.SIM_GIMBAL, T.GIMBAL_FEEDBACK, T.TRACK_STATE)}

        def feed():
            q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
            i = 0
            while not stop.wait(0.005):
                t = time.time_ns()
                pubs[T.GIMBAL_FEEDBACK].put(M.GimbalFeedback(t_sample_ns=t, el_shaft_rad=el + 0.004,
                                                             az_shaft_rad=az - 0.006))
                if i % 2 == 0:
                    pubs[T.TRACK_STATE].put(M.TrackState(
                        t_sample_ns=t, status="tracking", pos_enu_m=(63.0, 148.0, 41.0),
                        cov_m=[4.0 if j % 7 == 0 else 0.0 for j in range(36)]))
                    pubs[T.SIM_TRUTH].put(M.TruthState(t_sample_ns=t, pos_enu_m=pos, quat_wxyz=q))
                    pubs[T.SIM_GIMBAL].put(M.SimGimbal(t_sample_ns=t, el_shaft_rad=el + 0.004, az_shaft_rad=az - 0.006))
                i += 1
        th = threading.Thread(target=feed, daemon=True)
        th.start()
        time.sleep(5.0)                         # the lock, the rates settled
        a, c0 = read_sample(opt.pid), read_sample(cam.pid)
        time.sleep(window_s)
        b, c1 = read_sample(opt.pid), read_sample(cam.pid)
        st = statuses[-1] if statuses else None
        cpu = 100.0 * (b.ticks - a.ticks) / CLK_TCK / (b.t_s - a.t_s)
        cpu_cam = 100.0 * (c1.ticks - c0.ticks) / CLK_TCK / (c1.t_s - c0.t_s)
        print(f"\nthe optical service as a process at {width}x{height}, {fps:g} fps (load average "
              f"{os.getloadavg()[0]:.1f}): {cpu:.1f} % of one core over {window_s:g} s "
              f"(camera simulator {cpu_cam:.1f} %)")
        if st is not None:
            i, c = st.info, st.counters
            print(f"  frames {i.get('frame_rate_hz')}/s, found {i.get('found_rate_hz')}/s, lock {i.get('lock_state')}, "
                  f"processing p50 {i.get('process_ms_p50')} ms, capture->publish p50 {i.get('latency_ms_p50')} ms "
                  f"(includes the simulated video latency); bus in: feedback {c.get('feedback_in')}, "
                  f"track {c.get('track_in')}; dropped (queue) {c.get('video_dropped_queue_full')}, "
                  f"stale {c.get('stale')}")
        return 0
    finally:
        stop.set()
        if bus is not None:
            bus.close()
            bus.session.close()
        for p in reversed(procs):
            p.stop()


def full_search_robust_match(res, app, polarity, u_px, v_px, radius_px, extent_px=0.0, foreign_sigma=4.0):
    """`detect.match_appearance_robust` as first written (commit dba4885):
    sliding windows of the whole look at every shift, one einsum over them
    (a cost that grows with the look's area times the search area). The
    reference `--match` and tests/test_optical_robust_match.py compare the
    detector's own against: the same answers."""
    r = res.residual.get(polarity)
    if r is None:
        return None
    img, med = r
    ph, pw = app.patch.shape
    x0, y0 = res.roi[0], res.roi[1]
    tlx, tly = u_px - x0 - app.cx_px, v_px - y0 - app.cy_px
    ix, iy = int(round(tlx)), int(round(tly))
    rr = int(math.ceil(radius_px + 0.5))
    sx0, sy0 = ix - rr - 1, iy - rr - 1
    sx1, sy1 = ix + rr + 1 + pw, iy + rr + 1 + ph
    if sx0 < 0 or sy0 < 0 or sx1 > img.shape[1] or sy1 > img.shape[0]:
        return None
    area = np.maximum(img[sy0:sy1, sx0:sx1].astype(np.float32) - med, 0.0)
    sigma = res.noise_dn if res.noise_dn > 0 else 1.0
    thr = max(foreign_sigma * sigma, 0.2 * float(app.patch.max()))
    own = np.zeros(area.shape, np.float32)
    oy, ox = iy - sy0, ix - sx0
    own[oy:oy + ph, ox:ox + pw] = app.own()
    foreign = (area - own > thr).astype(np.uint8)
    if not foreign.any():
        m = match_appearance(res, app, polarity, u_px, v_px, radius_px)
        return None if m is None else (m[0], m[1], m[2], 0.0, 0)
    fy, fx = np.nonzero(foreign)
    n_foreign = int(np.count_nonzero((np.abs(fx + sx0 + x0 - u_px) > extent_px)
                                     | (np.abs(fy + sy0 + y0 - v_px) > extent_px)))
    valid_f = 1.0 - cv2.dilate(foreign, np.ones((3, 3), np.uint8)).astype(np.float32)
    win = np.lib.stride_tricks.sliding_window_view(area, (ph, pw))
    val = np.lib.stride_tricks.sliding_window_view(valid_f, (ph, pw))
    t = app.patch
    m = app.mask
    w = val * m
    d = win - t
    ssd = np.einsum("ijkl,ijkl->ij", w, np.minimum(np.maximum(d, 0.0), thr) ** 2 + np.minimum(d, 0.0) ** 2)
    en = np.einsum("ijkl,kl->ij", w, t * t)
    e_all = float((t * t * m).sum())
    if e_all <= 0:
        return None
    cost = np.where(en > 0.25 * e_all, ssd / np.maximum(en, 1e-6), np.float32(3.4e38))
    yy, xx = np.mgrid[0:cost.shape[0], 0:cost.shape[1]]
    far = (xx + sx0 - tlx) ** 2 + (yy + sy0 - tly) ** 2 > radius_px * radius_px
    c = np.where(far, np.float32(3.4e38), cost)
    my, mx = np.unravel_index(int(np.argmin(c)), c.shape)
    best = float(c[my, mx])
    if far[my, mx] or best >= 3e38 or not (0 < mx < c.shape[1] - 1 and 0 < my < c.shape[0] - 1):
        return None
    nb = (float(cost[my, mx - 1]), float(cost[my, mx + 1]), float(cost[my - 1, mx]), float(cost[my + 1, mx]))
    if min(nb) < best or max(nb) >= 3e38:
        return None
    fx = _parabola(nb[0], best, nb[1])
    fy = _parabola(nb[2], best, nb[3])
    if not (math.isfinite(fx) and math.isfinite(fy)):
        return None
    excluded = 1.0 - float(en[my, mx]) / e_all
    return (x0 + sx0 + mx + fx + app.cx_px, y0 + sy0 + my + fy + app.cy_px, best, excluded, n_foreign)



def match_cost(seeds: list, frames: int = 40, width: int = 640, height: int = 360) -> int:
    """The robust appearance match alone, in tracker sim's regime: the
    `large` sequence's target (80 px across at 640x360 scale), its look from
    the first frame, matched in later frames from predictions off the truth
    by up to the lock's search radius there (a quarter of the target: its
    own displaced pixels are foreign at the prediction, the full path), beside
    the straightforward full search; the same answers counted, the cost per
    call (CPU time) and the frames' bare decode floor."""
    det_p = DetectorParams(mask_rects=counter_mask())
    t_new, t_ref, floor, same, n_calls, n_robust = [], [], [], 0, 0, 0
    for seed in seeds:
        seq = make_sequence("large", seed, frames, width, height)
        rng = np.random.default_rng([seed, 99])
        det = Detector(det_p)
        app = None
        for k, (jpg, tr) in enumerate(zip(seq.jpegs, seq.truth)):
            t0 = time.process_time()
            g = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
            floor.append(time.process_time() - t0)
            g = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_GRAYSCALE)
            if not _visible(tr):
                continue
            res = det.detect(g, size_hint_px=tr.size_px)
            if app is None:
                if res.blobs:
                    b = min(res.blobs, key=lambda b: math.hypot(b.x_px - tr.centroid_u_px, b.y_px - tr.centroid_v_px))
                    app = appearance_of(res, b, CameraModel(width, height).focal_px(tr.fov_h_rad))
                continue
            radius = 0.25 * app.size_px
            for _ in range(3):
                u = tr.centroid_u_px + rng.uniform(-radius, radius)
                v = tr.centroid_v_px + rng.uniform(-0.4 * radius, 0.4 * radius)
                t0 = time.process_time()
                a = match_appearance_robust(res, app, 1, u, v, radius)
                t1 = time.process_time()
                r = full_search_robust_match(res, app, 1, u, v, radius)
                t2 = time.process_time()
                t_new.append(t1 - t0)
                t_ref.append(t2 - t1)
                n_calls += 1
                n_robust += r is not None and (r[3] > 0 or r[4] > 0)
                same += (a is None and r is None) or (a is not None and r is not None and abs(a[0] - r[0]) <= 1e-3
                                                       and abs(a[1] - r[1]) <= 1e-3 and abs(a[2] - r[2]) <= 1e-5
                                                       and abs(a[3] - r[3]) <= 1e-5 and a[4] == r[4])
    if not n_calls:
        print("robust match: no calls (the target was never seen)")
        return 1
    fl = statistics.median(floor)
    print(f"\nrobust appearance match, `large` sequence seeds {seeds} ({frames} frames), look "
          f"{app.patch.shape[1]}x{app.patch.shape[0]} px, radius {0.25 * app.size_px:.1f} px, load average "
          f"{os.getloadavg()[0]:.1f}: {n_calls} calls ({n_robust} with foreign pixels left out), the same answer "
          f"as the full search in {same}")
    print(f"  per call p50 ours {1e3 * statistics.median(t_new):.2f} ms, full search "
          f"{1e3 * statistics.median(t_ref):.2f} ms ({statistics.median(t_ref) / max(statistics.median(t_new), 1e-9):.1f}x); "
          f"mean ours {1e3 * statistics.mean(t_new):.2f} ms, full search {1e3 * statistics.mean(t_ref):.2f} ms; "
          f"the frame's bare decode floor {1e3 * fl:.2f} ms (ours {statistics.median(t_new) / fl:.2f}x it)")
    return 0 if same == n_calls else 1


CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", default="0,1", help="comma-separated seeds (default 0,1)")
    p.add_argument("--frames", type=int, default=200, help="frames per sequence at 640x360 (default 200)")
    p.add_argument("--sizes", default="640x360,1280x720", help="video sizes (default 640x360,1280x720)")
    p.add_argument("--kinds", default=",".join(KINDS), help=f"sequences (default {','.join(KINDS)})")
    p.add_argument("--trackers", default="MIL,KCF,CSRT", help="OpenCV trackers to run beside ours ('' none)")
    p.add_argument("--cv-frames", type=int, default=30, help="frames per sequence the OpenCV trackers run (slow)")
    p.add_argument("--write-model", action="store_true", help=f"write {DEFAULT_PATH.name}")
    p.add_argument("--service", action="store_true",
                   help="only: the whole service as a process at 640x360, 25 fps (CPU, rates, latency)")
    p.add_argument("--window", type=float, default=20.0, help="--service measuring window, s")
    p.add_argument("--match", action="store_true",
                   help="only: the robust appearance match's cost per call at tight zoom (the `large` "
                        "sequence, the lock's search radius there) beside the full search, same answers counted")
    p.add_argument("--model-out", default=str(DEFAULT_PATH), help="where --write-model writes")
    p.add_argument("--dump", default="", metavar="DIR",
                   help="write each sequence's per-frame truth and detection to DIR/<size>-<kind>-<seed>.csv")


def main(args) -> int:
    if args.service:
        print(machine_line())
        return service_cpu(args.window)
    if args.match:
        print(machine_line())
        return match_cost([int(x) for x in str(args.seeds).split(",") if x.strip()], min(args.frames, 60))
    seeds = [int(s) for s in str(args.seeds).split(",") if s.strip()]
    sizes = [tuple(int(v) for v in s.split("x")) for s in str(args.sizes).split(",") if s.strip()]
    kinds = [k for k in str(args.kinds).split(",") if k]
    for k in kinds:
        if k not in KINDS:
            print(f"--kinds: unknown sequence {k!r}; known: {', '.join(KINDS)}")
            return 2
    trackers = [t for t in str(args.trackers).split(",") if t]
    calib = seeds[: max(1, len(seeds) // 2)] if args.write_model and len(seeds) > 1 else seeds
    args.calib_seeds = ",".join(map(str, calib))
    print(machine_line())
    print(f"load average at start: {os.getloadavg()[0]:.2f} (other work shares the machine: ratios travel, "
          "absolute figures don't)")
    all_rows, recall_rows, val_nx = [], [], []
    used_model = ErrorModel.load()
    lat_p50: dict = {}
    tot = dict(frames=0, false=0, distractor=0, coincident=0)
    merged: dict = {}       # kind -> the merged-detection measurement (score's near/pulled)
    for (w, h) in sizes:
        n = args.frames if w <= 640 else max(40, args.frames // 2)
        print(f"\n== {w}x{h}, {n} frames per sequence, seeds {seeds} ==")
        print(f"{'sequence':<8} {'seed':>4} {'recall':>7} {'false':>7} {'distr':>5} {'coinc':>5} {'err RMS':>8} {'NEES':>6} "
              f"{'occl.lock':>9} {'ours ms':>8} {'proc ms':>8} {'floor ms':>8} {'ratio':>6}"
              + "".join(f" {t + ' ok/err/ms':>18}" for t in trackers))
        proc_all, all_all, floor_all, floor_gray_all = [], [], [], []
        for kind in kinds:
            for seed in seeds:
                t0 = time.perf_counter()
                seq = make_sequence(kind, seed, n, w, h)
                t_render = time.perf_counter() - t0
                # interleaved A/B: floor, ours, floor, ours
                fl1 = decode_floor(seq)
                outs, t_proc, t_all = run_ours(seq)
                fl2 = decode_floor(seq)
                _, t_proc2, t_all2 = run_ours(seq)
                fg1 = decode_floor(seq, cv2.IMREAD_GRAYSCALE)
                floor = [min(a, b) for a, b in zip(fl1, fl2)]
                floor_gray_all += fg1
                ours = [min(a, b) for a, b in zip(t_all, t_all2)]
                proc = [min(a, b) for a, b in zip(t_proc, t_proc2)]
                s = score(seq, outs)
                if args.dump:
                    dump_sequence(Path(args.dump) / f"{w}x{h}-{kind}-{seed}.csv", seq, outs)
                # re-attach the blob contrast for the model: rerun cheaply through the outs
                tot["frames"] += s["frames"]
                tot["false"] += s["false"]
                tot["distractor"] += s["distractor"]
                tot["coincident"] += s["coincident"]
                m = merged.setdefault(kind, dict(frames=0, near=0, near_found=0, pulled=0, pulled_near=0,
                                                 pull_max_px=0.0, pull_max_size=0.0))
                for k_ in ("frames", "near", "near_found", "pulled", "pulled_near"):
                    m[k_] += s[k_]
                m["pull_max_px"] = max(m["pull_max_px"], s["pull_max_px"])
                m["pull_max_size"] = max(m["pull_max_size"], s["pull_max_size"])
                for tr, o in zip(seq.truth, outs):
                    if _visible(tr) and tr.size_px >= 3:
                        hit = bool(o.found and math.hypot(o.centroid_x_px - tr.centroid_u_px,
                                                          o.centroid_y_px - tr.centroid_v_px)
                                   <= max(2.0, 0.5 * tr.size_px))
                        recall_rows.append((tr.size_px, tr.motion_blur_px, hit))
                        if hit:
                            ex = o.centroid_x_px - tr.centroid_u_px
                            ey = o.centroid_y_px - tr.centroid_v_px
                            # binned by what the tracker looks the model up
                            # with (the blob's size and contrast, not the
                            # truth's), the error in units of the sigma a
                            # clean detection has there (a split reports
                            # split_sigma_factor times that)
                            k = o.sigma_px / used_model.sigma_px(o.size_px, o.snr)
                            all_rows.append((seed, o.size_px, o.snr, tr.motion_blur_px, ex / k, ey / k))
                if seed not in calib:
                    val_nx += s["nx"]
                proc_all += proc
                all_all += ours
                floor_all += floor
                cvs = [run_cv_tracker(t, seq, args.cv_frames) for t in trackers]
                mo, mp, mf = (1e3 * statistics.median(x) for x in (ours, proc, floor))
                print(f"{kind:<8} {seed:>4} {s['hit'] / max(s['vis'], 1):>7.2%} "
                      f"{s['false'] / max(s['frames'], 1):>7.2%} {s['distractor']:>5} {s['coincident']:>5} "
                      f"{_rms(s['err']):>8.3f} "
                      f"{_rms(s['nx']):>6.2f} "
                      f"{(s['occl_locked'] / s['occl_frames']) if s['occl_frames'] else math.nan:>9.0%} "
                      f"{mo:>8.2f} {mp:>8.2f} {mf:>8.2f} {mo / mf:>6.2f}"
                      + "".join(f" {c['success']:>6.0%}/{_rms(c['err']):>4.1f}/{c['ms']:>5.1f}" if c else
                                f" {'n/a':>18}" for c in cvs)
                      + f"   (render {t_render / n * 1e3:.1f} ms/frame)")
        mo, mp, mf, mg = (1e3 * statistics.median(x) for x in (all_all, proc_all, floor_all, floor_gray_all))
        lat_p50[(w, h)] = mp
        print(f"{w}x{h}: per frame p50 ours {mo:.2f} ms (grey decode + detection) vs bare decode floor "
              f"{mf:.2f} ms (colour) = {mo / mf:.2f}x ({mo / mg:.2f}x the grey decode floor {mg:.2f} ms); "
              f"processing alone (read returned -> detection built and encoded) p50 {mp:.2f} ms, "
              f"p95 {1e3 * sorted(proc_all)[int(0.95 * len(proc_all))]:.2f} ms; "
              f"CPU at 25 fps {mo * 25 / 10:.1f} % of one core")
    print(f"\ntotal: {tot['frames']} frames, false detections {tot['false']} "
          f"({tot['false'] / max(tot['frames'], 1):.3%}), frames on a distractor {tot['distractor']} "
          f"(and {tot['coincident']} nearer a distractor's centre but within {COINCIDENT_PX:g} px of the target's)")
    for kind, m in merged.items():
        if kind in ("birds", "second", "large"):
            print(f"merged detections, {kind}: pulled toward a distractor by > {PULL_SIGMAS:g} sigma in "
                  f"{m['pulled']} of {m['frames']} frames ({m['pulled_near']} of the {m['near']} frames with a "
                  f"distractor within the target's half size + {MERGE_PAD_PX:g} px, {m['near_found']} of them "
                  f"found); largest pull toward one {m['pull_max_px']:.2f} px "
                  f"({m['pull_max_size']:.3f} of the target's size)")
    if args.write_model:
        calib_rows = [r[1:] for r in all_rows if r[0] in calib]
        model = fit_model(calib_rows, recall_rows, round(tot["false"] / max(tot["frames"], 1), 5),
                          tot["distractor"] + tot["coincident"], args, latency_s=lat_p50.get((640, 360), 0.0) / 1e3)
        # one scale on the whole table so the calibration seeds' normalised
        # error RMS is 1: the thin bins' RMS (8..30 samples) alone under-
        # or over-states sigma, and the table's floor clips the smallest
        raw = ErrorModel(size_px_edges=model["size_px_edges"], snr_edges=model["snr_edges"],
                         sigma_table=model["sigma_px"])
        cal = [e / raw.sigma_px(size, snr) for size, snr, _, ex, ey in calib_rows for e in (ex, ey)]
        model["inflate"] = round(_rms(cal), 4) if cal else 1.0
        # one line per key (tables one row a line): small, diffable
        lines = []
        for k, v in model.items():
            if isinstance(v, list) and v and isinstance(v[0], list):
                rows = ",\n  ".join(json.dumps(r) for r in v)
                lines.append(f' "{k}": [\n  {rows}\n ]')
            else:
                lines.append(f" {json.dumps(k)}: {json.dumps(v)}")
        Path(args.model_out).write_text("{\n" + ",\n".join(lines) + "\n}\n")
        new = ErrorModel(size_px_edges=model["size_px_edges"], snr_edges=model["snr_edges"],
                         sigma_table=model["sigma_px"], inflate=model["inflate"])
        held = [r[1:] for r in all_rows if r[0] not in calib]
        nees_new = [e / new.sigma_px(size, snr) for size, snr, _, ex, ey in held for e in (ex, ey)]
        print(f"wrote {args.model_out} (calibration seeds {args.calib_seeds}); normalised error RMS on the "
              f"held-out seeds: {_rms(nees_new):.2f} with the new model ({len(held)} detections), "
              f"{_rms(val_nx):.2f} with the model the run used ({ErrorModel.load().source})")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
