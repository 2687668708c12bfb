"""Scores: the camera boresight (true shaft angles through the mount) against the
true target direction from the gimbal pivot, and the command's own figures.

All vectorised over the ticks of one run. Angles in degrees in the output.

- total error: the angle between the boresight and the true line of sight;
- per axis: elevation (boresight el - true el) and azimuth (wrapped az
  difference, as the azimuth shaft sees it);
- in FOV: the target inside the camera's frame (|horizontal| <= hfov/2 and
  |vertical| <= vfov/2 in the camera's own axes, 16:9) at the zoom the zoom
  service chose, as the camera model reports it;
- lag: the time shift s that best aligns the commanded direction with the
  true one, i.e. minimises mean |u_cmd(t) - u_true(t - s)|^2 (s > 0: the
  command is late);
- command smoothness: the RMS angular acceleration of the command (second
  difference at 200 Hz, azimuth scaled by cos el), deg/s^2: what the
  gimbal is asked to do beyond following the target; the gate's own
  commands, so the noise the motors see;
- GPS-bias floor: the angle between the true direction and the true
  position plus the GPS bias of the newest fix: what no ground software can
  remove.
"""

from __future__ import annotations

import math

import numpy as np

from common.geodesy import angle_between_rad, az_el_to_unit_enu
from common.pointing.mount import MountModel

DEG = 180.0 / math.pi
ASPECT = 16.0 / 9.0
WARMUP_S = 5.0  # track initialisation, soft start, first slew and zoom-in excluded


def shafts_to_dirs(el_rad, az_rad, mount: MountModel | None = None) -> np.ndarray:
    """Unit ENU boresight directions for arrays of shaft angles (the mount model;
    vectorised for the default, identity mount)."""
    mount = mount or MountModel()
    p = mount.params
    if (p.az_offset_rad, p.el_offset_rad, p.tilt_east_rad, p.tilt_north_rad, p.az_sign,
            p.el_sign, p.az_scale, p.el_scale) == (0.0, 0.0, 0.0, 0.0, 1, 1, 1.0, 1.0):
        return az_el_to_unit_enu(np.asarray(az_rad), np.asarray(el_rad))
    return np.array([mount.shafts_to_direction(e, a) for e, a in zip(el_rad, az_rad)])


def _az_el(u):
    return np.arctan2(u[..., 0], u[..., 1]), np.arctan2(u[..., 2], np.hypot(u[..., 0], u[..., 1]))


def frame_coords(bore_az, bore_el, d_true):
    """The target direction d_true (unit, ENU) in the axes of a camera looking
    along (bore_az, bore_el), level horizon: (x right, y up, z forward)."""
    sa, ca = np.sin(bore_az), np.cos(bore_az)
    se, ce = np.sin(bore_el), np.cos(bore_el)
    f = np.stack([ce * sa, ce * ca, se], axis=-1)
    r = np.stack([ca, -sa, np.zeros_like(sa)], axis=-1)
    up = np.stack([-se * sa, -se * ca, ce], axis=-1)
    return np.sum(d_true * r, axis=-1), np.sum(d_true * up, axis=-1), np.sum(d_true * f, axis=-1)


def in_fov(bore_az, bore_el, d_true, hfov) -> np.ndarray:
    """Target direction d_true (unit, ENU) inside the frame of a camera looking
    along (bore_az, bore_el) with horizontal FOV hfov (rad), level horizon."""
    x, y, z = frame_coords(bore_az, bore_el, d_true)
    vfov = 2.0 * np.arctan(np.tan(hfov / 2.0) / ASPECT)
    return (z > 0) & (np.abs(np.arctan2(x, z)) <= hfov / 2.0) & (np.abs(np.arctan2(y, z)) <= vfov / 2.0)


def narrowest_hfov(bore_az, bore_el, d_true) -> np.ndarray:
    """Per tick, the narrowest horizontal FOV whose frame (16:9, centred on the
    boresight) still holds the target direction, as `in_fov` scores it:
    max(2 |atan(x / z)|, 2 atan(aspect x tan |atan(y / z)|)); inf when the
    target is behind the camera (no FOV holds it)."""
    x, y, z = frame_coords(bore_az, bore_el, d_true)
    ax = np.abs(np.arctan2(x, z))
    ay = np.abs(np.arctan2(y, z))
    with np.errstate(invalid="ignore", over="ignore"):
        h = np.maximum(2.0 * ax, 2.0 * np.arctan(ASPECT * np.tan(np.minimum(ay, np.pi / 2))))
    return np.where(z > 0, h, np.inf)


def hindsight_zoom_bound(h_need, range_m, hfov_tele: float, hfov_wide: float, *,
                         in_frame: float = 0.99, span_m: float = 2.0) -> dict:
    """The largest mean apparent size ANY zoom schedule can give while the target
    stays in frame on at least `in_frame` of the ticks, for given boresight errors.

    h_need: per tick the narrowest FOV that holds the target (`narrowest_hfov`);
    range_m: the true range per tick. A zoom that knows every tick's error and
    moves the lens instantly (no speed limit, no delay) takes, on each tick it
    keeps in frame, max(h_need, the tele end) -- the largest size that keeps that
    tick in frame -- and on the ticks it gives up (at most 1 - in_frame of them,
    the ticks no FOV up to the wide end can hold counted first) the tele end.
    Which ticks to give up is exact: those where the tele end gains the most size
    over the framed size. The result is an upper bound on the mean size of any
    zoom (causal or not, at any lens speed) that keeps `in_frame` with these
    boresight errors.

    Returns apparent_mean (mean fraction of the frame width the span_m target
    spans), in_frame (the schedule's own: a tick given up may still be in frame
    at the tele end), budget (ticks that may be given up), unframeable (ticks no
    FOV holds), feasible (False when the unframeable ticks alone exceed the
    budget; apparent_mean and in_frame are then NaN)."""
    h_need = np.asarray(h_need, dtype=float)
    r = np.asarray(range_m, dtype=float)
    n = len(h_need)
    frameable = h_need <= hfov_wide
    h = np.clip(h_need, hfov_tele, hfov_wide)
    size = span_m / (2.0 * r * np.tan(h / 2.0))
    size_tele = span_m / (2.0 * r * np.tan(hfov_tele / 2.0))
    budget = int(math.floor((1.0 - in_frame) * n + 1e-9))
    n_unf = int(np.count_nonzero(~frameable))
    out = {"n": n, "unframeable": n_unf, "budget": budget}
    if n == 0 or n_unf > budget:
        return {**out, "feasible": False, "apparent_mean": math.nan, "in_frame": math.nan}
    size = np.where(frameable, size, size_tele)
    inside = frameable.copy()
    gain = np.where(frameable, size_tele - size, -np.inf)
    k = budget - n_unf
    if k > 0:
        idx = np.argpartition(-gain, k - 1)[:k]
        size[idx] = size_tele[idx]
        inside[idx] = h_need[idx] <= hfov_tele
    return {**out, "feasible": True, "apparent_mean": float(np.mean(size)),
            "in_frame": float(np.mean(inside))}


def best_lag_s(u_cmd: np.ndarray, u_true: np.ndarray, dt: float, lo_s: float = -0.5,
               hi_s: float = 1.5) -> float:
    """The shift s minimising mean |u_cmd[k] - u_true[k - s]|^2 (coarse-to-fine,
    parabolic refinement), seconds."""
    n = len(u_cmd)

    def cost(s):
        if s >= 0:
            a, b = u_cmd[s:], u_true[:n - s]
        else:
            a, b = u_cmd[:n + s], u_true[-s:]
        d = a - b
        return float(np.mean(np.sum(d * d, axis=-1)))

    lo, hi = int(round(lo_s / dt)), int(round(hi_s / dt))
    step = 4
    coarse = list(range(lo, hi + 1, step))
    c = [cost(s) for s in coarse]
    s0 = coarse[int(np.argmin(c))]
    fine = list(range(max(lo, s0 - step), min(hi, s0 + step) + 1))
    cf = [cost(s) for s in fine]
    i = int(np.argmin(cf))
    s = float(fine[i])
    if 0 < i < len(fine) - 1:
        y0, y1, y2 = cf[i - 1], cf[i], cf[i + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            s += 0.5 * (y0 - y2) / den
    return s * dt


def command_accel_rms(cmd_el, cmd_az, dt: float) -> float:
    """RMS angular acceleration of a 200 Hz command stream, deg/s^2."""
    ael = np.diff(cmd_el, 2) / dt**2
    aaz = np.diff(cmd_az, 2) / dt**2 * np.cos(cmd_el[1:-1])
    return float(np.sqrt(np.mean(ael * ael + aaz * aaz))) * DEG


def gps_floor_deg(truth_pos: np.ndarray, bias: np.ndarray, pivot=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Angle (deg) between the true line of sight and the one to the true position
    plus the GPS bias, per tick."""
    d = truth_pos - np.asarray(pivot)
    return angle_between_rad(d, d + bias) * DEG


def gps_floor_in_fov(truth_pos, bias, hfov, pivot=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Per tick: is the target in the frame of a perfect gimbal pointed at the true
    position plus the GPS bias (the best in-FOV any ground software can do)?"""
    d = truth_pos - np.asarray(pivot)
    aim = d + bias
    b_az, b_el = _az_el(aim)
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return in_fov(b_az, b_el, u, hfov)


def score(t_s, truth_pos, el_true, az_true, cmd_el, cmd_az, zoom_hfov, *, dt: float,
          gps_bias=None, warmup_s: float = WARMUP_S, pivot=(0.0, 0.0, 0.0),
          with_series: bool = False) -> dict:
    """Figures of one run over t >= warmup_s. Degrees, seconds.

    With gps_bias (ENU m per tick) also `sw_rms_deg`: the RMS angle between the
    boresight and the true position plus the GPS bias, i.e. the error with what
    no ground software can remove taken out (the ground software's share)."""
    m = np.asarray(t_s) >= warmup_s
    d = np.asarray(truth_pos)[m] - np.asarray(pivot)
    u_true = d / np.linalg.norm(d, axis=-1, keepdims=True)
    bore = shafts_to_dirs(np.asarray(el_true)[m], np.asarray(az_true)[m])
    err = angle_between_rad(bore, u_true) * DEG
    b_az, b_el = _az_el(bore)
    t_az, t_el = _az_el(u_true)
    e_el = (b_el - t_el) * DEG
    e_az = (np.angle(np.exp(1j * (b_az - t_az)))) * DEG
    inside = in_fov(b_az, b_el, u_true, np.asarray(zoom_hfov)[m])
    ce, ca = np.asarray(cmd_el)[m], np.asarray(cmd_az)[m]
    u_cmd = shafts_to_dirs(ce, ca)
    out = {
        "n": int(m.sum()),
        "rms_deg": float(np.sqrt(np.mean(err * err))),
        "p95_deg": float(np.percentile(err, 95)),
        "max_deg": float(np.max(err)),
        "mean_deg": float(np.mean(err)),
        "rms_el_deg": float(np.sqrt(np.mean(e_el * e_el))),
        "rms_az_deg": float(np.sqrt(np.mean(e_az * e_az))),
        "in_fov": float(np.mean(inside)),
        "lag_s": best_lag_s(u_cmd, u_true, dt),
        "cmd_acc_rms_deg_s2": command_accel_rms(ce, ca, dt),
        "hfov_mean_deg": float(np.mean(np.asarray(zoom_hfov)[m]) * DEG),
    }
    if gps_bias is not None:
        db = d + np.asarray(gps_bias)[m]
        ub = db / np.linalg.norm(db, axis=-1, keepdims=True)
        e2 = angle_between_rad(bore, ub) * DEG
        out["sw_rms_deg"] = float(np.sqrt(np.mean(e2 * e2)))
    if with_series:
        out["series"] = {"t_s": np.asarray(t_s)[m], "err_deg": err}
    return out
