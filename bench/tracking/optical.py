"""The optical configuration's fast path: the camera in the loop, in simulated time.

    ... the GPS chain of composer.py ... ─▶ FusedTracker (GPS track + GPS-bias filter)
      ─▶ PointingLaw ─▶ SafetyGate ─▶ GimbalPlant (stepped in the loop: the camera
         sees where the gimbal really points)
      ─▶ camera (frames at frame_rate_hz, capture at the tick): the true target's offset
         from the TRUE boresight in camera axes, at the zoom camera's FOV; in frame?
         hidden by a cloud? glare? the detection pulled toward a bird or a second aircraft?
      ─▶ detector error model (centroid sigma vs size and blur, misses, false detections;
         its reported sigma is its calibrated sigma)
      ─▶ the detection reports the ENCODER angles interpolated at its stamped capture time
         (stamp = true capture + video-latency jitter) and arrives 50-150 ms later
      ─▶ FusedTracker.update_bearing (via bearing_from_shafts, as the estimator service)
      ─▶ LockedZoom (the zoom service's floor, and ceiling, while locked) ─▶ ZoomScheduler
         ─▶ ZoomCamera

The cores are the services' own (common/); this module only schedules them
and plays the camera and the detector. The detector's error model is
PROVISIONAL (`PROVISIONAL_ERROR_MODEL`, a plausible model written for this
benchmark, not a measured one) until the optical service's benchmark writes
its calibrated model to common/optical/error_model.json; `load_error_model`
then uses that file.

The gimbal plant is stepped per tick here (the camera closes a loop through
it), so each gimbal fit runs its own chain.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from common.camera import offset_of_camera_vector
from common.estimation.fusion import FusedTracker, bearing_from_shafts
from common.models import rng_stream
from common.models.camera_zoom import MAKI_ULTRA_20X, ZoomCamera, fov_for_position
from common.estimation.fixes import FixConverter
from common.pointing.law import PointingLaw, TrackSample
from common.pointing.mount import MountModel, TravelLimits
from common.pointing.safety_gate import SafetyGate
from common.zoom import (DEFAULT_20X_FOV_TABLE, LockedZoom, LockedZoomParams, ZoomScheduler,
                         uncertainty_ceiling_pos)

from bench.tracking import composer as C

ROOT = Path(__file__).resolve().parents[2]
ERROR_MODEL_PATH = ROOT / "common" / "optical" / "error_model.json"
ASPECT = 16.0 / 9.0


# -- the detector's error model ------------------------------------------------------------


@dataclass(frozen=True)
class ErrorModel:
    """What the detector gets wrong, per frame.

    centroid 1-sigma (px) = sigma_px(size) + blur_coeff x motion blur (px) (x
    zoom_factor while zooming; x glare_sigma_factor in glare); misses: p_miss
    for targets >= min_size_px, p_miss_small between small_size_px and
    min_size_px, never detected below small_size_px; false detections anywhere
    in the frame with p_false per frame; glare (target within sun_radius of the
    sun): p_miss_glare. With a calibrated model, sigma_px and the recall are
    looked up per size bin (size_edges_px, sigma_by_size_px, recall_by_size)."""

    name: str = "provisional"
    sigma_px: float = 0.35
    blur_coeff: float = 0.3
    zoom_factor: float = 2.0
    min_size_px: float = 4.0
    small_size_px: float = 3.0
    p_miss: float = 0.005
    p_miss_small: float = 0.5
    p_false: float = 0.001
    p_miss_glare: float = 0.5
    glare_sigma_factor: float = 3.0
    exposure_s: float = 0.01
    size_edges_px: tuple = ()
    sigma_by_size_px: tuple = ()
    recall_by_size: tuple = ()
    blur_edges_px: tuple = ()
    recall_by_blur: tuple = ()       # relative to the sharpest bin's

    def _bin(self, size_px: float) -> int:
        e = self.size_edges_px
        i = 0
        while i + 2 < len(e) and size_px >= e[i + 1]:
            i += 1
        return i

    def sigma_at(self, size_px: float) -> float:
        if self.sigma_by_size_px:
            return self.sigma_by_size_px[self._bin(size_px)]
        return self.sigma_px

    def p_miss_at(self, size_px: float, blur_px: float = 0.0) -> float:
        if self.recall_by_size:
            rec = self.recall_by_size[self._bin(size_px)]
            if self.recall_by_blur:
                e = self.blur_edges_px
                i = 0
                while i + 2 < len(e) and blur_px >= e[i + 1]:
                    i += 1
                rec *= self.recall_by_blur[i]
            return 1.0 - rec
        return self.p_miss if size_px >= self.min_size_px else self.p_miss_small


PROVISIONAL_ERROR_MODEL = ErrorModel()


def _fill_nearest(v: list):
    """NaN entries (bins without data) take the nearest filled bin's value; None if none."""
    filled = [i for i, x in enumerate(v) if x == x]
    if not filled:
        return None
    return [x if x == x else v[min(filled, key=lambda j: abs(j - i))] for i, x in enumerate(v)]


def load_error_model(path: Path = ERROR_MODEL_PATH) -> ErrorModel:
    """The optical service's calibrated model (common/optical/error_model.json,
    docs/optical.md "Error model", read with its own loader) when the file
    exists: per size bin the n-weighted RMS centroid sigma over the contrast
    bins and the recall, and the false-detection rate; else the PROVISIONAL
    model of this benchmark."""
    if not path.exists():
        return PROVISIONAL_ERROR_MODEL
    from common.optical.error_model import ErrorModel as DetectorErrorModel
    try:
        d = DetectorErrorModel.load(path).data
        edges = tuple(float(x) for x in d["size_px_edges"])
        sig, rec = [], []
        for i, row in enumerate(d["sigma_px"]):
            ns = d.get("n", [[1] * len(row)] * len(d["sigma_px"]))[i]
            pairs = [(float(s_), float(n_)) for s_, n_ in zip(row, ns) if s_ is not None and n_]
            w = sum(n_ for _, n_ in pairs)
            sig.append(math.sqrt(sum(s_ * s_ * n_ for s_, n_ in pairs) / w) if w else math.nan)
        sig = _fill_nearest(sig)
        if sig is None:
            return PROVISIONAL_ERROR_MODEL
        rec = _fill_nearest([float(x) if x is not None else math.nan for x in d.get("recall", [])])
        if rec is None or len(rec) != len(sig):
            rec = []
        rb = _fill_nearest([float(x) if x is not None else math.nan for x in d.get("recall_blur", [])])
        be = tuple(float(x) for x in d.get("blur_px_edges", []))
        if rb is None or len(rb) != len(be) - 1 or not rb[0] > 0:
            rb, be = [], ()
        else:
            rb = [min(1.0, x / rb[0]) for x in rb]
        return replace(PROVISIONAL_ERROR_MODEL, name=f"calibrated ({path.name})",
                       size_edges_px=edges, sigma_by_size_px=tuple(sig), recall_by_size=tuple(rec),
                       blur_edges_px=be, recall_by_blur=tuple(rb),
                       p_false=float(d.get("false_detection_rate", PROVISIONAL_ERROR_MODEL.p_false)),
                       small_size_px=edges[0] if edges else PROVISIONAL_ERROR_MODEL.small_size_px)
    except (ValueError, KeyError, TypeError, ZeroDivisionError):
        return PROVISIONAL_ERROR_MODEL


# -- the camera and the scene ------------------------------------------------------------------


# The real detector's merged detections (OpticalScene): `tracker bench optical --kinds
# birds,second,large --sizes 640x360 --seeds 0,1,2,3 --trackers ""` at commit 1079c52
MERGED_BIRDS_P = 19.0 / 1600.0          # birds + large: frames pulled > 3 sigma toward a bird
MERGED_BIRDS_PULL_PX = 0.72             # the largest such pull (12 px and 50 px targets alike)
MERGED_SECOND_NEAR_SIZES = 2.0          # the second aircraft within 2 target sizes ...
MERGED_SECOND_P = 65.0 / 191.0          # ... pulls the detection > 3 sigma toward it in 65 of 191 frames
MERGED_SECOND_PULL_PX = 1.60            # the largest such pull (12 px targets)
ON_DISTRACTOR_PX = 1.0                  # bench_optical.COINCIDENT_PX: within this of the target it is on it


@dataclass(frozen=True)
class OpticalScene:
    """What the camera sees besides the target, and the video timing.

    clouds: ((start_s, duration_s), ...) windows when a cloud hides the target;
    sun_az_deg / sun_el_deg / sun_radius_deg: the sun and its glare (None: no sun);
    merged detections: a bird or a second aircraft beside or across the target's
    blob pulls the detection toward it (the detection stays on the target: the
    real detector's lock never took a distractor apart from the target, 0 frames
    on a distractor of 2400 in `tracker bench optical`). The rates and pulls
    below are `tracker bench optical --kinds birds,second,large --sizes 640x360
    --seeds 0,1,2,3 --trackers ""` at commit 1079c52 (its "merged detections"
    lines: frames whose error's component toward the nearest distractor exceeds
    3 times the detection's own sigma, MERGED_*):
    birds_p: per frame, the probability that a bird pulls the detection, by up
    to birds_pull_px (in a 640 px wide image; uniform, any direction): birds and
    large 19 of 1600 frames, the largest pull 0.72 px on both the 12 px and the
    50 px targets (the pull does not grow with the target's size). Second
    aircraft: crosses the target's image at second_t_s, second_rate_deg_s
    across, second_miss_deg below it; while its image is within
    second_near_sizes target sizes of the target's, with probability second_p
    per frame the detection is pulled toward it by up to second_pull_px: second
    65 of the 191 frames within 2 target sizes, the largest pull 1.60 px (12 px
    targets). A pulled detection is counted "merged"; "distractor" only when it
    is nearer the distractor than the target and more than 1 px off the target
    (the optical benchmark's "on a distractor")."""

    frame_rate_hz: float = 25.0
    image_width_px: int = 640           # the calibration's (and tracker sim's) 640x360
    target_span_m: float = 2.0
    latency_min_s: float = 0.05         # capture -> detection at the estimator
    latency_max_s: float = 0.15
    stamp_jitter_s: float = 0.0         # 1-sigma error of the capture-time stamp (video latency jitter)
    clouds: tuple = ()
    sun_az_deg: float | None = None
    sun_el_deg: float | None = None
    sun_radius_deg: float = 3.0
    birds_p: float = 0.0
    birds_pull_px: float = MERGED_BIRDS_PULL_PX
    second_t_s: float | None = None
    second_rate_deg_s: float = 2.0
    second_miss_deg: float = 0.3
    second_p: float = MERGED_SECOND_P
    second_near_sizes: float = MERGED_SECOND_NEAR_SIZES
    second_pull_px: float = MERGED_SECOND_PULL_PX
    # "model": the detector's error model; "real": the renderer (common/models/camera_render.py)
    # draws each frame at real_width_px x real_height_px, JPEG round trip, and the optical
    # service's own cores (common/optical: detector + lock) decide
    # the benchmark's oracle floor for an occlusion: at this time (the cloud's start)
    # the bias filter's estimate is replaced by the exact GPS-track error (track minus
    # truth), then predicted as the filter predicts it; None: off
    oracle_bias_at_s: float | None = None
    detector: str = "model"
    real_width_px: int = 320
    real_height_px: int = 180
    real_birds: int = 0         # the real detector's frames: this many random bird crossings over the run

    def key(self) -> dict:
        return asdict(self)


@dataclass
class OpticalChainResult(C.ChainResult):
    """ChainResult plus the true shaft angles (the plant ran in the loop), the
    shadow GPS-only zoom (the range table alone, for in-frame at today's table and
    the apparent-size ratio) and the optical counters."""

    el_true: np.ndarray = None
    az_true: np.ndarray = None
    zoom_pos_gps: np.ndarray = None
    locked: np.ndarray = None


def _interp(t_hist: np.ndarray, v: np.ndarray, k_max: int, t: float) -> float:
    """v at t from the per-tick history v[0..k_max] (linear; clamped)."""
    x = t * C.TICK_HZ
    i = int(math.floor(x))
    if i < 0:
        return float(v[0])
    if i >= k_max:
        return float(v[k_max])
    f = x - i
    return float(v[i] * (1.0 - f) + v[i + 1] * f)


def run_chain_optical(sc, cfg, stream, fit: str, truth_pos: np.ndarray, scene: OpticalScene,
                      err: ErrorModel, el0_rad: float = 0.0, az0_rad: float = 0.0):
    """The whole loop for one gimbal fit. cfg: a TrackerConfig of kind "optical"."""
    n = C.n_ticks(sc)
    dt = 1.0 / C.TICK_HZ
    t_ticks = np.arange(n) * dt
    mount = MountModel()
    limits = TravelLimits()
    gate = SafetyGate(cfg.safety, limits)
    out = C._Downstream(n, gate, el0_rad, az0_rad)
    locked_zoom = LockedZoom(cfg.locked_zoom)
    shadow = ZoomScheduler(C.zoom_params())
    shadow.reset(0, 0.0)
    shadow_cam = ZoomCamera(MAKI_ULTRA_20X, position=0, t_s=0.0)
    plant = C.with_seed_fit(sc, fit=fit).make_gimbal_plant(el0_rad, az0_rad)
    site = sc.site_obj
    conv = FixConverter(site, cfg.v1_latency_s)
    kf = FusedTracker(cfg.estimator, cfg.fusion)
    law = PointingLaw(cfg.pointing, mount, limits)
    law.set_measured_position(el0_rad, az0_rad)
    rng = rng_stream(sc.seed, "optical.detector")
    rng_lat = rng_stream(sc.seed, "optical.latency")
    rng_scene = rng_stream(sc.seed, "optical.scene")
    counters = {"fixes_in": 0, "fixes_invalid": 0, "fixes_accepted": 0, "fixes_rejected": 0,
                "frames": 0, "in_frame": 0, "hidden": 0, "detections": 0, "false": 0,
                "distractor": 0, "distractor_fused": 0, "merged": 0, "merged_fused": 0,
                "false_fused": 0, "bearings_fused": 0,
                "bearings_rejected": 0}
    el_true = np.empty(n)
    az_true = np.empty(n)
    el_meas = np.empty(n)
    az_meas = np.empty(n)
    zpos_gps = np.empty(n)
    locked = np.zeros(n, dtype=bool)
    frame_every = max(1, int(round(C.TICK_HZ / scene.frame_rate_hz)))
    real = _RealDetector(sc, scene, mount) if scene.detector == "real" else None
    if real is not None:
        counters.update(real_frames=0, real_found=0, real_on_target=0, real_off_target=0, real_merged=0)
    sun = None
    if scene.sun_az_deg is not None:
        sa, se = math.radians(scene.sun_az_deg), math.radians(scene.sun_el_deg)
        sun = np.array([math.cos(se) * math.sin(sa), math.cos(se) * math.cos(sa), math.sin(se)])
    cos_sun = math.cos(math.radians(scene.sun_radius_deg))
    pending = []   # (t_arrival, t_stamp, found, ox, oy, sigma, kind)
    t_rx = stream.t_rx_s
    fixes = stream.fixes
    nf = len(fixes)
    fi = 0
    seq = 0
    last_range = math.nan
    last_sigma = math.nan
    last_mode = ""
    from_state = TrackSample.from_track_state
    prev_cmd = (el0_rad, az0_rad)
    prev_bore = None
    frame_no = 0
    oracle_pending = scene.oracle_bias_at_s is not None
    for k in range(n):
        t = k * dt
        # the plant: state at t before this tick's command (the previous one is applied)
        smp = plant.step(t, *prev_cmd) if k > 0 else plant.step(t)
        el_true[k], az_true[k] = smp.el_rad, smp.az_rad
        el_meas[k], az_meas[k] = smp.el_meas_rad, smp.az_meas_rad
        # a frame captured now
        if k % frame_every == 0:
            frame_no += 1
            counters["frames"] += 1
            # the camera model: the true target in the camera axes of the TRUE shafts
            r, u, f = mount.camera_axes(smp.el_rad, smp.az_rad)
            p = truth_pos[k]
            rng_m = float(np.linalg.norm(p))
            d = p / rng_m
            zf = float(d[0] * f[0] + d[1] * f[1] + d[2] * f[2])
            ox, oy = offset_of_camera_vector(float(d[0] * r[0] + d[1] * r[1] + d[2] * r[2]),
                                             float(d[0] * u[0] + d[1] * u[1] + d[2] * u[2]), zf)
            hfov = out.cam.fov_at(t)
            vfov = 2.0 * math.atan(math.tan(hfov / 2.0) / ASPECT)
            inside = zf > 0 and abs(ox) <= hfov / 2.0 and abs(oy) <= vfov / 2.0
            if not zf > 0:          # behind the camera: no offsets (blur only uses them)
                ox, oy = 0.0, 0.0
            px_rad = hfov / scene.image_width_px
            size_px = scene.target_span_m / rng_m / px_rad
            hidden = any(a <= t < a + b for a, b in scene.clouds)
            glare = sun is not None and float(d @ sun) >= cos_sun
            # motion blur: the target's angular motion relative to the camera in the exposure
            if prev_bore is not None:
                rel = (ox - prev_bore[0], oy - prev_bore[1])
                blur_px = math.hypot(*rel) / (frame_every * dt) * err.exposure_s / px_rad
            else:
                blur_px = 0.0
            prev_bore = (ox, oy)
            sig_px = err.sigma_at(size_px) + err.blur_coeff * blur_px
            if out.cam.moving(t):
                sig_px *= err.zoom_factor
            if glare:
                sig_px *= err.glare_sigma_factor
            sig = sig_px * px_rad
            det = None
            if inside:
                counters["in_frame"] += 1
            if inside and hidden:
                counters["hidden"] += 1
            u_draw = rng.random(4)
            gx, gy = rng.normal(0.0, 1.0, 2)
            if inside and not hidden and size_px >= err.small_size_px:
                pm = err.p_miss_at(size_px, blur_px)
                if glare:
                    pm = max(pm, err.p_miss_glare)
                if u_draw[0] >= pm:
                    det = (ox + gx * sig, oy + gy * sig, sig, "target")
            # merged detections, as the real detector gives them (OpticalScene): a
            # distractor beside or across the target's blob pulls the detection toward it
            if scene.second_t_s is not None and det is not None:
                sx = math.radians(scene.second_rate_deg_s * (t - scene.second_t_s))
                sy = -math.radians(scene.second_miss_deg)
                sep = math.hypot(sx, sy)
                if sep <= scene.second_near_sizes * size_px * px_rad and u_draw[1] < scene.second_p:
                    pull = rng_scene.uniform(0.0, scene.second_pull_px) * px_rad
                    dx, dy = det[0] + pull * sx / sep, det[1] + pull * sy / sep
                    e_t = math.hypot(dx - ox, dy - oy)
                    on_it = e_t > ON_DISTRACTOR_PX * px_rad and math.hypot(dx - ox - sx, dy - oy - sy) < e_t
                    det = (dx, dy, sig, "distractor" if on_it else "merged")
            if scene.birds_p > 0.0 and det is not None and u_draw[2] < scene.birds_p:
                ang = rng_scene.uniform(0.0, 2.0 * math.pi)
                pull = rng_scene.uniform(0.0, scene.birds_pull_px) * px_rad
                det = (det[0] + pull * math.cos(ang), det[1] + pull * math.sin(ang), sig, "merged")
            if det is not None and det[3] in ("distractor", "merged"):
                k_max = det[3] + "_max_err_px"
                counters[k_max] = max(counters.get(k_max, 0.0),
                                      round(math.hypot(det[0] - ox, det[1] - oy) / px_rad, 2))
            if u_draw[3] < err.p_false:
                bx, by = rng_scene.uniform(-0.5, 0.5, 2)
                det = (bx * hfov, by * vfov, err.sigma_at(size_px) * px_rad, "false")
            if real is not None:
                st_now = kf.state_at(t) if kf.has_state else None
                det = real.frame(t, k, frame_no, smp, truth_pos[k], out.cam, st_now, seq, counters)
            t_stamp = t + (rng_lat.normal(0.0, scene.stamp_jitter_s) if scene.stamp_jitter_s > 0 else 0.0)
            t_arr = t + rng_lat.uniform(scene.latency_min_s, scene.latency_max_s)
            if det is not None:
                counters["detections"] += 1
                if det[3] != "target":
                    counters[det[3]] += 1
            pending.append((max(t_arr, t_stamp + 0.01), t_stamp, det, frame_no))
        # fixes that arrived since the last tick
        while fi < nf and t_rx[fi] <= t:
            tf = t_rx[fi]
            m = fixes[fi]
            fi += 1
            counters["fixes_in"] += 1
            if not m.fix_valid:
                counters["fixes_invalid"] += 1
                continue
            st_pred = kf.state_at(tf) if kf.has_state else None
            fix = conv.convert(m, st_pred.pos_enu_m[2] if st_pred is not None else None)
            fix = replace(fix, t_sample_s=fix.t_sample_s - C.T0_S)
            res = kf.update_fix(fix, tf)
            if not res.accepted:
                counters["fixes_rejected"] += 1
                continue
            counters["fixes_accepted"] += 1
            st = kf.state_at(tf)
            if st is None:
                continue
            seq += 1
            sp = law.on_track(from_state(st, seq), tf)
            if sp is not None:
                gate.on_setpoint(tf, sp)
                last_range = sp.slant_range_m
                last_sigma = sp.sigma_rad
                last_mode = sp.mode
                out.gate_tick(tf)
        # detections that arrived since the last tick (estimator and zoom service)
        while pending and pending[0][0] <= t:
            t_arr, t_stamp, det, fno = pending.pop(0)
            if det is None:
                locked_zoom.on_detection(t_arr, False, False, math.nan, math.nan)
                continue
            kmax = min(k, n - 1)
            if len(det) > 4:       # the real detector: its own shafts, sigmas and lock state
                e_s, a_s, sx, sy, tracking = det[4], det[5], det[6], det[7], det[8]
            else:
                e_s = _interp(t_ticks, el_meas, kmax, t_stamp)
                a_s = _interp(t_ticks, az_meas, kmax, t_stamp)
                sx = sy = det[2]
                tracking = True
            br = bearing_from_shafts(mount, t_stamp, e_s, a_s, det[0], det[1], sx, sy, fno)
            res = kf.update_bearing(br, t_arr)
            if res.accepted:
                counters["bearings_fused"] += 1
                if det[3] in ("distractor", "merged", "false"):
                    counters[det[3] + "_fused"] += 1
            else:
                counters["bearings_rejected"] += 1
            locked_zoom.on_detection(t_arr, True, tracking, det[0], det[1])
        if (oracle_pending and t >= scene.oracle_bias_at_s and kf.has_state
                and kf.bias_active):
            x = kf.track.state_at(t).pos_enu_m
            kf.set_bias_estimate(t, (x[0] - truth_pos[k][0], x[1] - truth_pos[k][1],
                                     x[2] - truth_pos[k][2]))
            oracle_pending = False
        if k % C.ESTIMATOR_EVERY == 0 and kf.has_state:
            kf.predict_to(t)
            seq += 1
            sp = law.on_track(from_state(kf.state_at(t), seq), t)
        else:
            sp = law.tick(t)
        if sp is not None:
            gate.on_setpoint(t, sp)
            last_range = sp.slant_range_m
            last_sigma = sp.sigma_rad
            last_mode = sp.mode
        # downstream: the gate and the zoom (with the locked floor), and the shadow zoom
        if not out.started:
            gate.on_feedback(t, el0_rad, az0_rad)
        out.gate_tick(t)
        out.cmd_el[k], out.cmd_az[k] = out.cur
        prev_cmd = out.cur
        if k % C.ZOOM_EVERY == 0:
            floor = locked_zoom.floor_pos(t, last_range)
            # as the zoom service: the track uncertainty's ceiling (the setpoint's
            # sigma_rad, widened while it coasts: its mode), and while locked the measured error's, the lower of the two
            ceiling = (uncertainty_ceiling_pos(DEFAULT_20X_FOV_TABLE, last_sigma, last_range, C.TARGET_SPAN_M,
                                               mode=last_mode)
                       if math.isfinite(last_range) else None)
            wide = locked_zoom.ceiling_pos(t, last_range, out.zoom.table.zoom_for_range(last_range))
            if wide is not None and (ceiling is None or wide < ceiling):
                ceiling = wide
            dz = out.zoom.update(t, last_range, floor, ceiling)
            if dz.send:
                out.cam.command(t + C.VISCA_DELAY_S, dz.target_pos)
            ds = shadow.update(t, last_range)
            if ds.send:
                shadow_cam.command(t + C.VISCA_DELAY_S, ds.target_pos)
        out.zpos[k] = out.cam.position_at(t)
        zpos_gps[k] = shadow_cam.position_at(t)
        locked[k] = locked_zoom.locked(t)
    counters.update(kf.counters)
    counters.update({f"bearing_{k}": v for k, v in kf.bearing_counters.items()})
    return OpticalChainResult(t_ticks, out.cmd_el, out.cmd_az, out.zpos, counters,
                              el_true, az_true, zpos_gps, locked)


class _RealDetector:
    """The rendered frame and the optical service's cores, per frame."""

    def __init__(self, sc, scene: OpticalScene, mount):
        import cv2  # noqa: F401  (OpenCV: the renderer and the detector need it)
        from common.models.camera_render import CameraRenderer, OpticalConfig
        from common.optical.lock import OpticalTracker
        self.cfg = OpticalConfig(width_px=scene.real_width_px, height_px=scene.real_height_px,
                                 fps=scene.frame_rate_hz, cloud_count=0, wingspan_m=scene.target_span_m,
                                 birds=scene.real_birds, bird_window_s=max(float(sc.duration_s), 1.0))
        self.camera = self.cfg.camera()
        self.renderer = CameraRenderer(self.cfg, self.camera, mount, seed=sc.seed)
        self.tracker = OpticalTracker(self.camera, mount)
        self.traj = sc.make_trajectory()

    def frame(self, t, k, frame_no, smp, pos, cam, st, seq, counters):
        import cv2
        from common.models.camera_render import encode_jpeg
        from common.optical.lock import FrameIn
        from common.optical.prior import TrackPrior
        counters["real_frames"] += 1
        hfov = cam.fov_at(t)
        q = np.asarray(self.traj.attitude_quat(t), dtype=float)
        vel = np.asarray(self.traj.state(t).vel_enu_mps, dtype=float)
        img, truth = self.renderer.render(t, smp.el_rad, smp.az_rad, pos, tuple(q), hfov,
                                          frame_counter=frame_no, el_rate_rad_s=smp.el_vel_rad_s,
                                          az_rate_rad_s=smp.az_vel_rad_s,
                                          target_vel_enu_mps=tuple(vel))
        gray = cv2.imdecode(np.frombuffer(encode_jpeg(img, self.cfg.jpeg_quality), np.uint8),
                            cv2.IMREAD_GRAYSCALE)
        prior = None
        if st is not None and st.status in ("tracking", "coasting"):
            x, y, z = st.pos_enu_m
            r = math.sqrt(x * x + y * y + z * z)
            cp = st.cov_pos_m2
            prior = TrackPrior((x, y, z), r, (x / r, y / r, z / r),
                               math.sqrt(max(cp[0] + cp[4] + cp[8], 0.0) / 3.0), seq,
                               int(round(t * 1e9)))
        fo = self.tracker.process(FrameIn(
            int(round(t * 1e9)), frame_no, gray, smp.az_meas_rad, smp.el_meas_rad,
            smp.az_vel_meas_rad_s, smp.el_vel_meas_rad_s, hfov, int(cam.position_at(t)),
            cam.moving(t), 0.0, prior))
        if not fo.found:
            return None
        counters["real_found"] += 1
        on = (truth.centroid_u_px == truth.centroid_u_px and
              math.hypot(fo.centroid_x_px - truth.centroid_u_px,
                         fo.centroid_y_px - truth.centroid_v_px) <= max(3.0, 0.5 * truth.size_px))
        counters["real_on_target" if on else "real_off_target"] += 1
        kind = "target" if on else "distractor"
        if on and truth.distractors_uv_px:
            # pulled toward a distractor beyond its own error: merged (bench_optical's measure)
            from bench.bench_optical import PULL_SIGMAS, distractor_pull
            _, pull = distractor_pull(truth, fo)
            if pull > PULL_SIGMAS * fo.sigma_px:
                kind = "merged"
                counters["real_merged"] += 1
                counters["real_merged_max_pull_px"] = max(counters.get("real_merged_max_pull_px", 0.0),
                                                          round(pull, 2))
        return (fo.offset_x_rad, fo.offset_y_rad, fo.sigma_x_rad, kind,
                fo.el_shaft_rad, fo.az_shaft_rad, fo.sigma_x_rad, fo.sigma_y_rad,
                fo.lock_state == "tracking")


def run_perfect_estimate(sc, cfg, fit: str, truth_pos: np.ndarray, truth_vel: np.ndarray,
                         el0_rad: float = 0.0, az0_rad: float = 0.0):
    """The in-frame floor: the same pointing law, safety gate and gimbal plant fed
    the TRUE state (position and velocity, at the estimator's 100 Hz) instead of an
    estimate. Returns the true shaft angles (el, az) per tick: what any estimate,
    however good, leaves to the gimbal (its lag and hold error)."""
    n = C.n_ticks(sc)
    dt = 1.0 / C.TICK_HZ
    mount = MountModel()
    limits = TravelLimits()
    gate = SafetyGate(cfg.safety, limits)
    out = C._Downstream(n, gate, el0_rad, az0_rad, False)
    law = PointingLaw(cfg.pointing, mount, limits)
    law.set_measured_position(el0_rad, az0_rad)
    seq = 0
    for k in range(n):
        t = k * dt
        if k % C.ESTIMATOR_EVERY == 0:
            seq += 1
            sp = law.on_track(TrackSample(seq, t, tuple(truth_pos[k]), tuple(truth_vel[k]),
                                          "tracking", 0.0, 0.1), t)
        else:
            sp = law.tick(t)
        if sp is not None:
            gate.on_setpoint(t, sp)
        out.end_tick(k, t, float(np.linalg.norm(truth_pos[k])))
    ch = C.ChainResult(np.arange(n) * dt, out.cmd_el, out.cmd_az, out.zpos, {})
    return C.run_plant(sc, fit, ch, el0_rad, az0_rad)


def apparent_fraction(truth_pos: np.ndarray, hfov: np.ndarray, span_m: float = 2.0) -> np.ndarray:
    """Fraction of the frame width a span_m target at the true range spans."""
    r = np.linalg.norm(truth_pos, axis=-1)
    return span_m / (2.0 * r * np.tan(hfov / 2.0))


def hfov_rad(zoom_pos: np.ndarray) -> np.ndarray:
    return np.asarray(fov_for_position(zoom_pos, MAKI_ULTRA_20X))
