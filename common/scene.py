"""The tracker drawn in Rerun: one scene for the live viz service and for
flight-log export (`tracker log export --rrd`). No Zenoh here: it takes
messages (common/messages.py) and a `rerun.RecordingStream`.

    rec = rr.RecordingStream(APP_ID)
    rec.save("x.rrd", default_blueprint=make_blueprint())   # or set_sinks(...)
    scene = setup_scene(rec, site, mount_params)            # static layer; returns the Scene
    scene.draw_message("track/state", msg, t_rx_ns)         # any registry topic name
    scene.flush()                                           # batched time series out
    write_rrd(path, records, site)                          # all of it, for a flight log

What is drawn (entity paths mirror the registry's topic names; docs/viz.md):

    world                          ENU at the ground station, metres, z up
      ground/grid, ground/rings(/labels), ground/north      static
      station/base, station/mount  ground station; gimbal base axes (az 0, base up)
      radio/fix                    GPS fixes (lat/lon/HAE -> site ENU), the last fix_window_s shown;
                                   other sources' targets under radio/fix/<source>/<id>
      radio/fix/rejected           fixes a TrackEvent rejected, labelled with the gate
      track/state                  EKF position, coloured and labelled by status
      track/state/velocity         1 s of velocity
      track/state/uncertainty      1-sigma and 3-sigma ellipsoids of the position covariance
      track/trail                  the track's last trail_s
      pointing/setpoint/ray, /lead commanded pointing ray (shafts -> mount model), lead point
      gimbal/feedback/ray          measured pointing ray
      gimbal/feedback/camera       camera frustum along the measured ray, zoom FOV, 16:9, as long
                                   as the slant range: the target is in frame when inside it
      sim/truth, sim/truth/path    true target and its path (simulation)
    camera/optical/preview         the optical service's preview JPEG (/image), its detection box
                                   (/detection, coloured by lock state), the predicted position with
                                   the search radius (/prediction); a 2D view beside the 3D scene
    plots/<plot>/<topic>[/<sub>]   time series (see PLOTS; angles in degrees)
    log/<topic>                    TextLog: track status changes, gate rejections, pointing mode and unwind
                                   changes, gimbal events, camera and service problems

Time: every message is logged at its t_sample_ns on the "sample_time"
timeline and at its receive time on "rx_time" (both timestamps).

Cost (figures in docs/viz.md): the Scene draws what it is handed; rates are
cut before it. The viz service keeps the newest sample of each fast topic
per drawing tick (<= 30 Hz); `Decimator` (in `draw_messages`, for logs)
keeps at most one per 1/max_rate_hz of sample time. Fast topics
(LATEST_WINS) are those whose registry interval is < 0.1 s; fixes, events,
link, zoom and status are drawn one by one. Styles (colours, radii, labels
that do not change) are logged once, static. Windows (fixes, trail, truth
path) are logged incrementally, one point or segment each trail_point_s, and
shown over their window by per-entity visible time ranges in the blueprint.
Time series are buffered and sent in columns every plot_batch_s of sample
time (`flush()`; 0.2 s live, 5 s in write_rrd). Pointing errors extrapolate the reference (truth or track)
with its velocity to the pointing sample's time, so decimating the reference
does not bias them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from datetime import timedelta
from typing import Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from common.params import check_param, declared, param
from common import messages as M
from common import topics as T
from common.geodesy import Site
from common.pointing.mount import MountModel, MountParams

APP_ID = "beacon_tracker"
SAMPLE_TIME = "sample_time"
RX_TIME = "rx_time"
ASPECT = 16.0 / 9.0
IMAGE_W, IMAGE_H = 1600.0, 900.0

# ---- entity paths -------------------------------------------------------------
WORLD = "world"
E_GRID = "world/ground/grid"
E_RINGS = "world/ground/rings"
E_RING_LABELS = "world/ground/rings/labels"
E_NORTH = "world/ground/north"
E_STATION = "world/station/base"
E_MOUNT = "world/station/mount"
E_FIX = f"world/{T.RADIO_FIX.name}"
E_FIX_REJECTED = f"{E_FIX}/rejected"
E_TRACK = f"world/{T.TRACK_STATE.name}"
E_TRACK_VEL = f"{E_TRACK}/velocity"
E_TRACK_COV = f"{E_TRACK}/uncertainty"
E_TRACK_TRAIL = "world/track/trail"
E_SETPOINT_RAY = f"world/{T.POINTING_SETPOINT.name}/ray"
E_LEAD = f"world/{T.POINTING_SETPOINT.name}/lead"
E_FEEDBACK_RAY = f"world/{T.GIMBAL_FEEDBACK.name}/ray"
E_CAMERA = f"world/{T.GIMBAL_FEEDBACK.name}/camera"
E_TRUTH = f"world/{T.SIM_TRUTH.name}"
E_TRUTH_PATH = f"{E_TRUTH}/path"
E_PREVIEW = f"camera/{T.OPTICAL_PREVIEW.name}"          # the optical service's preview (2D)
E_PREVIEW_IMAGE = f"{E_PREVIEW}/image"
E_PREVIEW_BOX = f"{E_PREVIEW}/detection"
E_PREVIEW_PRED = f"{E_PREVIEW}/prediction"
LOCK_COLOR = {"tracking": (40, 220, 40), "coasting": (255, 190, 0), "lost": (255, 60, 60),
              "searching": (200, 200, 200)}


def plot(name: str, topic: T.Topic, sub: str = "") -> str:
    """Entity path of a time series: plots/<plot>/<topic name>[/<sub>]."""
    return f"plots/{name}/{topic.name}" + (f"/{sub}" if sub else "")


def log_path(topic: T.Topic, host: str = "", instance: str = "") -> str:
    """Entity path of a topic's text events: log/<topic name>."""
    name = topic.name
    if topic.is_per_service:
        name = name.replace("{host}", host or "_").replace("{instance}", instance or "_")
    return f"log/{name}"


P_AZ = "azimuth_deg"
P_EL = "elevation_deg"
P_ERR = "pointing_error_deg"
P_RANGE = "slant_range_m"
P_ZOOM_POS = "zoom_position"
P_FOV = "fov_deg"
P_LINK_RATE = "link_rate_hz"
P_LINK_LOSS = "link_loss_pct"
P_LINK_ERR = "link_errors"
P_FIX_AGE = "fix_age_s"
P_GATES = "gate_rejections"
PLOTS = (P_AZ, P_EL, P_ERR, P_RANGE, P_ZOOM_POS, P_FOV, P_LINK_RATE, P_LINK_LOSS, P_LINK_ERR,
         P_FIX_AGE, P_GATES)

# ---- colours ----------------------------------------------------------------------
C_CMD = (255, 160, 0)
C_MEAS = (0, 200, 255)
C_TRUTH = (235, 235, 235)
C_TRACK = (80, 220, 100)
C_FIX = (255, 230, 60)
C_REJECT = (255, 60, 60)
C_LEAD = (230, 80, 230)
C_WRITTEN = (170, 120, 255)
C_GROUND = (70, 70, 70)
C_RING = (110, 110, 110)
STATUS_COLOR = {"tracking": C_TRACK, "coasting": (255, 170, 40), "lost": C_REJECT,
                "initialising": (150, 150, 150)}
UI = rr.Radius.ui_points

# Topics the scene draws, and the fast ones of them (latest wins, decimated).
DRAWN_TOPICS: tuple[T.Topic, ...] = (
    T.RADIO_FIX, T.RADIO_LINK, T.TRACK_STATE, T.TRACK_EVENT, T.POINTING_SETPOINT,
    T.POINTING_MANUAL, T.GIMBAL_COMMAND, T.GIMBAL_FEEDBACK, T.GIMBAL_EVENT, T.ZOOM_STATE,
    T.SIM_TRUTH, T.SIM_GIMBAL, T.SIM_CAMERA, T.SVC_STATUS, T.OPTICAL_PREVIEW,
)
FAST_INTERVAL_S = 0.1
LATEST_WINS: frozenset[str] = frozenset(
    t.name for t in DRAWN_TOPICS if 0.0 < t.max_interval_s < FAST_INTERVAL_S)


@declared
@dataclass(frozen=True)
class SceneOptions:
    """How the scene looks; the [viz] config's `scene` table."""

    ring_radii_m: tuple[float, ...] = (50.0, 100.0, 200.0, 500.0)
    grid_extent_m: float = param(500.0, 1.0, 1e5, "m")
    grid_spacing_m: float = param(50.0, 0.0, 1e5, "m",
                                  "grid line spacing: grid_extent_m / 200 .. grid_extent_m", lo_open=True)
    mount_height_m: float = param(1.5, 0.0, 100.0,
                                 "m", "the gimbal above the ground (drawing only)")
    trail_s: float = param(30.0, 0.0, 3600.0, "s", "track trail and truth path shown")
    trail_point_s: float = param(0.2, 0.01, 10.0,
                                "s", "one trail segment per this much sample time")
    fix_window_s: float = param(15.0, 0.0, 3600.0, "s", "fixes (accepted and rejected) shown")
    ray_length_m: float = param(300.0, 1.0, 1e5, "m", "ray length while no slant range is known")
    plot_window_s: float = param(60.0, 1.0, 86400.0, "s", "time series show the last ... seconds")
    eye_position_m: tuple[float, ...] = (-40.0, -120.0, 95.0)   # default viewpoint (ENU m)
    eye_target_m: tuple[float, ...] = (35.0, 105.0, 20.0)

    def __post_init__(self) -> None:
        if not self.ring_radii_m or any(not 0 < r <= 1e5 for r in self.ring_radii_m):
            raise ValueError(f"ring_radii_m={self.ring_radii_m!r}: positive radii up to 1e5 m")
        # its bounds follow grid_extent_m (a cross-field check, the declared rule)
        check_param("grid_spacing_m", self.grid_spacing_m, self.grid_extent_m / 200, self.grid_extent_m,
                    "m", strict=True)
        for name in ("eye_position_m", "eye_target_m"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name}={v!r}: three finite numbers (ENU m)")


# ---- geometry helpers (pure) -------------------------------------------------------
def position_ellipsoid(cov_m) -> tuple[np.ndarray, np.ndarray] | None:
    """1-sigma half sizes (3,) and rotation (3x3, columns = axes in ENU,
    det +1) of the position block of a 6x6 row-major (pos, vel) covariance,
    or None when the covariance is missing or not finite."""
    if len(cov_m) < 36:
        return None
    p = np.asarray(cov_m[:36], dtype=float).reshape(6, 6)[:3, :3]
    if not np.all(np.isfinite(p)):
        return None
    w, v = np.linalg.eigh(0.5 * (p + p.T))
    if np.linalg.det(v) < 0:
        v[:, 0] = -v[:, 0]
    return np.sqrt(np.clip(w, 0.0, None)), v


def quat_xyzw(r: np.ndarray) -> list[float]:
    """Rotation matrix -> unit quaternion (x, y, z, w)."""
    m00, m01, m02 = r[0]
    m10, m11, m12 = r[1]
    m20, m21, m22 = r[2]
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(sum(x * x for x in q))
    return [x / n for x in q]


def camera_rotation(d) -> np.ndarray:
    """Rotation (columns: right, down, forward in ENU) of a camera looking
    along unit ENU direction `d` with a level horizon (Rerun's RDF camera)."""
    f = np.asarray(d, dtype=float)
    right = np.cross(f, (0.0, 0.0, 1.0))
    n = np.linalg.norm(right)
    right = right / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    return np.column_stack([right, np.cross(f, right), f])


def angle_deg(a, b) -> float:
    """Angle between two 3-vectors, degrees (robust near 0)."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return math.degrees(math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), dot))


def fov_v_rad(fov_h_rad: float) -> float:
    """Vertical FOV of the 16:9 camera for a horizontal FOV."""
    return 2.0 * math.atan(math.tan(fov_h_rad / 2.0) / ASPECT)


def _finite3(v) -> bool:
    return all(math.isfinite(x) for x in v)


def _norm(v) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


# ---- blueprint ------------------------------------------------------------------------
def _window(seconds: float) -> list[rrb.VisibleTimeRange]:
    return [rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
            for tl in (SAMPLE_TIME, RX_TIME)]


def make_blueprint(options: SceneOptions | None = None) -> rrb.Blueprint:
    """The default layout: the 3D scene large on the left with the text log
    under it, the time series beside it (pointing on top, the rest in tabs).
    The windows (fixes, trail, truth path) are per-entity visible time ranges."""
    o = options or SceneOptions()

    def ts(name: str, title: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=f"plots/{name}", name=title, time_ranges=_window(o.plot_window_s),
                                  plot_legend=rrb.Corner2D.LeftTop)

    windows = {E_FIX: o.fix_window_s, E_FIX_REJECTED: o.fix_window_s, E_TRACK_TRAIL: o.trail_s,
               E_TRUTH_PATH: o.trail_s}
    scene3d = rrb.Spatial3DView(
        origin=WORLD, name="scene (ENU at the ground station)",
        line_grid=rrb.LineGrid3D(visible=False),
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=o.eye_position_m,
                                       look_target=o.eye_target_m, eye_up=(0.0, 0.0, 1.0)),
        overrides={path: rrb.VisibleTimeRanges(_window(s)) for path, s in windows.items()},
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(scene3d, rrb.Spatial2DView(origin=E_PREVIEW, name="camera (optical preview)"),
                               column_shares=[3, 2]),
                rrb.TextLogView(origin="log", name="events"), row_shares=[4, 1]),
            rrb.Vertical(
                ts(P_AZ, "azimuth shaft: commanded / measured (deg)"),
                ts(P_EL, "elevation shaft: commanded / measured (deg)"),
                ts(P_ERR, "pointing error (deg)"),
                rrb.Tabs(
                    ts(P_RANGE, "slant range (m)"),
                    ts(P_ZOOM_POS, "zoom position"),
                    ts(P_FOV, "FOV (deg)"),
                    ts(P_LINK_RATE, "link rate (Hz)"),
                    ts(P_LINK_LOSS, "link loss (%)"),
                    ts(P_LINK_ERR, "link errors"),
                    ts(P_FIX_AGE, "fix age (s)"),
                    ts(P_GATES, "gate rejections"),
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed", timeline=SAMPLE_TIME),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


# ---- static styles ----------------------------------------------------------------
_SERIES: tuple[tuple[str, tuple | None, list[str]], ...] = (
    (plot(P_AZ, T.POINTING_SETPOINT), C_CMD, ["commanded"]),
    (plot(P_AZ, T.GIMBAL_COMMAND), C_WRITTEN, ["written"]),
    (plot(P_AZ, T.GIMBAL_FEEDBACK), C_MEAS, ["measured"]),
    (plot(P_AZ, T.SIM_GIMBAL), C_TRUTH, ["true (sim)"]),
    (plot(P_EL, T.POINTING_SETPOINT), C_CMD, ["commanded"]),
    (plot(P_EL, T.GIMBAL_COMMAND), C_WRITTEN, ["written"]),
    (plot(P_EL, T.GIMBAL_FEEDBACK), C_MEAS, ["measured"]),
    (plot(P_EL, T.SIM_GIMBAL), C_TRUTH, ["true (sim)"]),
    (plot(P_ERR, T.POINTING_SETPOINT, "vs_truth"), C_CMD, ["commanded vs truth"]),
    (plot(P_ERR, T.POINTING_SETPOINT, "vs_track"), (200, 120, 0), ["commanded vs track"]),
    (plot(P_ERR, T.GIMBAL_FEEDBACK, "vs_truth"), C_MEAS, ["measured vs truth"]),
    (plot(P_ERR, T.GIMBAL_FEEDBACK, "vs_track"), (0, 140, 200), ["measured vs track"]),
    (plot(P_ERR, T.ZOOM_STATE), (120, 120, 120), ["half vertical FOV (in frame below)"]),
    (plot(P_RANGE, T.POINTING_SETPOINT), C_CMD, ["setpoint"]),
    (plot(P_RANGE, T.TRACK_STATE), C_TRACK, ["track"]),
    (plot(P_RANGE, T.SIM_TRUTH), C_TRUTH, ["truth"]),
    (plot(P_ZOOM_POS, T.ZOOM_STATE), None, ["commanded", "reported"]),
    (plot(P_ZOOM_POS, T.SIM_CAMERA), C_TRUTH, ["true (sim)"]),
    (plot(P_FOV, T.ZOOM_STATE), C_MEAS, ["horizontal FOV"]),
    (plot(P_FOV, T.SIM_CAMERA), C_TRUTH, ["true (sim)"]),
    (plot(P_LINK_RATE, T.RADIO_LINK), None, ["frames", "fixes"]),
    (plot(P_LINK_LOSS, T.RADIO_LINK), C_REJECT, ["loss"]),
    (plot(P_LINK_ERR, T.RADIO_LINK), None, ["CRC errors", "lost frames"]),
    (plot(P_FIX_AGE, T.TRACK_STATE), C_TRACK, ["since last fused fix"]),
    (plot(P_FIX_AGE, T.RADIO_FIX), C_FIX, ["on arrival (GPS time)"]),
)


def _styles() -> list[tuple[str, object]]:
    """Components that never change, logged once (static) under the data."""
    F = rr.components.FillMode
    out: list[tuple[str, object]] = [
        (E_FIX, rr.Points3D.from_fields(colors=[C_FIX], radii=UI(2.5))),
        (E_FIX_REJECTED, rr.Points3D.from_fields(colors=[C_REJECT], radii=UI(5.0))),
        (E_TRACK, rr.Points3D.from_fields(radii=UI(6.0))),
        (E_TRACK_VEL, rr.Arrows3D.from_fields(colors=[C_TRACK], radii=UI(1.0))),
        (E_TRACK_COV, rr.Ellipsoids3D.from_fields(
            colors=[(80, 220, 100, 220), (80, 220, 100, 110)], line_radii=UI(0.7), labels=["1σ", "3σ"],
            show_labels=False, fill_mode=F.MajorWireframe)),
        (E_TRACK_TRAIL, rr.LineStrips3D.from_fields(colors=[C_TRACK], radii=UI(1.2))),
        (E_SETPOINT_RAY, rr.LineStrips3D.from_fields(colors=[C_CMD], radii=UI(1.5))),
        (E_LEAD, rr.Points3D.from_fields(colors=[C_LEAD], radii=UI(4.0))),
        (E_FEEDBACK_RAY, rr.LineStrips3D.from_fields(colors=[C_MEAS], radii=UI(1.5))),
        (E_CAMERA, rr.TransformAxes3D(0.0)),           # the frustum, not the camera's axes
        (E_TRUTH, rr.Points3D.from_fields(colors=[C_TRUTH], radii=UI(4.0))),
        (E_TRUTH_PATH, rr.LineStrips3D.from_fields(colors=[C_TRUTH], radii=UI(1.0))),
    ]
    for path, color, names in _SERIES:
        out.append((path, rr.SeriesLines(names=names) if color is None
                    else rr.SeriesLines(colors=[color] * len(names), names=names)))
    return out


# ---- the scene ------------------------------------------------------------------------
class Scene:
    """Draws messages into a RecordingStream. Keeps what a drawing needs from
    earlier messages (latest truth, track, range and FOV, the fixes that
    events refer to, buffered time series). Not thread-safe: draw from one
    thread. Call `flush()` when done (and whenever the stream pauses)."""

    def __init__(self, rec: rr.RecordingStream, site: Site, mount: MountModel | MountParams | None = None,
                 options: SceneOptions | None = None, *, plot_batch_s: float = 0.2):
        check_param("plot_batch_s", plot_batch_s, 0.0, 60.0, "s", strict=True)
        self.rec = rec
        self.site = site
        self.mount = mount if isinstance(mount, MountModel) else MountModel(mount)
        self.opt = options or SceneOptions()
        self.counts: dict[str, int] = {}      # messages drawn per topic name
        self.ignored = 0
        self._trail_point_ns = int(self.opt.trail_point_s * 1e9)
        self._batch_ns = int(plot_batch_s * 1e9)
        self._t = 0
        self._t_rx = 0
        self._truth: tuple | None = None      # (t_ns, pos, vel)
        self._track: tuple | None = None
        self._track_status = ""
        self._range_m = math.nan
        self._fov_h = math.nan
        self._pinhole: tuple | None = None    # (fov_h, length) last logged
        self._seg_end: dict[str, tuple] = {}  # trail entity -> (t_ns, pos) of the last segment's end
        self._fixes: deque = deque(maxlen=200)   # (seq, frame_id, pos) of recent fixes
        self._pending_reject: dict[int, str] = {}
        self._gate_counts: dict[str, int] = {}
        self._sp_mode = ""
        self._sp_unwinding = False
        self._zoom_ok: bool | None = None
        self._svc: dict[str, tuple] = {}
        self._plots: dict[str, tuple[list, list, list]] = {}
        self._plots_t0 = 0
        self._handlers = {
            T.RADIO_FIX.name: self._fix, T.RADIO_LINK.name: self._link,
            T.TRACK_STATE.name: self._track_state, T.TRACK_EVENT.name: self._track_event,
            T.POINTING_SETPOINT.name: self._setpoint, T.POINTING_MANUAL.name: self._manual,
            T.GIMBAL_COMMAND.name: self._command, T.GIMBAL_FEEDBACK.name: self._feedback,
            T.GIMBAL_EVENT.name: self._gimbal_event, T.ZOOM_STATE.name: self._zoom,
            T.SIM_TRUTH.name: self._truth_state, T.SIM_GIMBAL.name: self._sim_gimbal,
            T.SIM_CAMERA.name: self._sim_camera, T.SVC_STATUS.name: self._status,
            T.OPTICAL_PREVIEW.name: self._preview,
        }
        self._lock_state = ""

    # -- entry points ---------------------------------------------------------
    def draw_message(self, topic: str | T.Topic, msg: M.Message, t_rx_ns: int = 0) -> bool:
        """Draw one message of registry topic `topic` (name or Topic) received
        at t_rx_ns (0: its t_pub_ns). Returns False for topics not drawn."""
        name = topic if isinstance(topic, str) else topic.name
        h = self._handlers.get(name)
        if h is None:
            self.ignored += 1
            return False
        t = self._t = msg.t_sample_ns
        self._t_rx = t_rx_ns or msg.t_pub_ns or t
        rec = self.rec
        rec.set_time(SAMPLE_TIME, timestamp=np.datetime64(t, "ns"))
        rec.set_time(RX_TIME, timestamp=np.datetime64(self._t_rx, "ns"))
        h(msg, t)
        self.counts[name] = self.counts.get(name, 0) + 1
        if self._plots and not 0 <= t - self._plots_t0 < self._batch_ns:
            self.flush()
        return True

    def flush(self) -> None:
        """Send the buffered time series (one column batch per series)."""
        plots, self._plots = self._plots, {}
        for path, (ts, trx, vals) in plots.items():
            self.rec.send_columns(
                path, indexes=[rr.TimeColumn(SAMPLE_TIME, timestamp=np.array(ts, dtype="datetime64[ns]")),
                               rr.TimeColumn(RX_TIME, timestamp=np.array(trx, dtype="datetime64[ns]"))],
                columns=rr.Scalars.columns(scalars=np.array(vals, dtype=float)))

    # -- helpers ---------------------------------------------------------------
    def _scalar(self, path: str, *values: float) -> None:
        buf = self._plots.get(path)
        if buf is None:
            if not self._plots:
                self._plots_t0 = self._t
            buf = self._plots[path] = ([], [], [])
        buf[0].append(self._t)
        buf[1].append(self._t_rx)
        buf[2].append(values)

    def _text(self, path: str, text: str, level: str = "INFO") -> None:
        self.rec.log(path, rr.TextLog(text, level=level))

    def _ray(self, path: str, d, length: float) -> None:
        self.rec.log(path, rr.LineStrips3D([[(0.0, 0.0, 0.0), (d[0] * length, d[1] * length, d[2] * length)]]))

    def _ray_length(self) -> float:
        r = self._range_m
        return 1.15 * r if math.isfinite(r) and r > 1.0 else self.opt.ray_length_m

    def _segment(self, path: str, t: int, pos) -> None:
        """Extend a trail: one segment per trail_point_s (shown over its window);
        after a gap of more than 10 trail points the trail starts afresh."""
        last = self._seg_end.get(path)
        if last is None or t < last[0] or t - last[0] > 10 * self._trail_point_ns:
            self._seg_end[path] = (t, pos)
        elif t - last[0] >= self._trail_point_ns:
            self.rec.log(path, rr.LineStrips3D([[last[1], pos]]))
            self._seg_end[path] = (t, pos)

    def _reference(self, t_ns: int):
        """(kind, position at t_ns) of the pointing reference: truth when it is
        fresh (simulation), else the track; extrapolated with its velocity."""
        for kind, ref in (("vs_truth", self._truth), ("vs_track", self._track)):
            if ref is None:
                continue
            t0, p, v = ref
            dt = (t_ns - t0) * 1e-9
            if abs(dt) > 1.0:
                if kind == "vs_truth":
                    continue
                dt = 0.0
            return kind, (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)
        return None, None

    def _pointing_error(self, topic: T.Topic, d, t_ns: int) -> None:
        kind, ref = self._reference(t_ns)
        if kind is not None and _norm(ref) > 1e-3:
            self._scalar(plot(P_ERR, topic, kind), angle_deg(d, ref))

    # -- radio -----------------------------------------------------------------------
    def _fix(self, m: M.BeaconFix, t: int) -> None:
        if m.time_source == "gps" and m.t_rx_ns > 0:
            self._scalar(plot(P_FIX_AGE, T.RADIO_FIX), (m.t_rx_ns - t) * 1e-9)
        alt = m.alt_hae_m if math.isfinite(m.alt_hae_m) else self.site.msl_to_hae(m.alt_msl_m)
        if not math.isfinite(alt):
            return                                        # no height: cannot be placed in 3D
        pos = tuple(float(x) for x in self.site.geodetic_to_enu(m.lat_deg, m.lon_deg, alt))
        # the beacon on radio/fix; every other target (MAVLink vehicle, ADS-B aircraft) its own
        # entity under it, so two vehicles never draw as one cloud
        ent = E_FIX if m.source == "mrs" else f"{E_FIX}/{m.source}/{m.target_id or '-'}"
        self.rec.log(ent, rr.Points3D([pos]))
        gate = self._pending_reject.pop(m.seq, None)
        if gate is not None:
            self._log_rejected(pos, gate)
        else:
            self._fixes.append((m.seq, m.frame_id, pos))

    def _log_rejected(self, pos, gate: str) -> None:
        self.rec.log(E_FIX_REJECTED, rr.Points3D([pos], labels=[gate]))

    def _link(self, m: M.LinkStats, t: int) -> None:
        self._scalar(plot(P_LINK_RATE, T.RADIO_LINK), m.frame_rate_hz, m.fix_rate_hz)
        if math.isfinite(m.loss_ratio):
            self._scalar(plot(P_LINK_LOSS, T.RADIO_LINK), 100.0 * m.loss_ratio)
        self._scalar(plot(P_LINK_ERR, T.RADIO_LINK), float(m.crc_errors), float(m.lost_frames))

    # -- track ---------------------------------------------------------------------------
    def _track_state(self, m: M.TrackState, t: int) -> None:
        pos, vel = m.pos_enu_m, m.vel_enu_mps
        self._track = (t, pos, vel)
        rec = self.rec
        if m.status != self._track_status:
            self._track_status = m.status
            rec.log(E_TRACK, rr.Points3D([pos], colors=[STATUS_COLOR.get(m.status, C_TRACK)],
                                         labels=[m.status]))
        else:
            rec.log(E_TRACK, rr.Points3D([pos]))
        rec.log(E_TRACK_VEL, rr.Arrows3D(origins=[pos], vectors=[vel]))
        ell = position_ellipsoid(m.cov_m)
        if ell is not None:
            half, rot = ell
            q = quat_xyzw(rot)
            rec.log(E_TRACK_COV, rr.Ellipsoids3D(centers=[pos, pos], half_sizes=[half, 3.0 * half],
                                                 quaternions=[q, q]))
        self._segment(E_TRACK_TRAIL, t, pos)
        self._scalar(plot(P_RANGE, T.TRACK_STATE), _norm(pos))
        if math.isfinite(m.fix_age_s):
            self._scalar(plot(P_FIX_AGE, T.TRACK_STATE), m.fix_age_s)

    def _track_event(self, m: M.TrackEvent, t: int) -> None:
        path = log_path(T.TRACK_EVENT)
        if m.kind == "fix_rejected":
            gate = m.gate or "?"
            n = self._gate_counts[gate] = self._gate_counts.get(gate, 0) + 1
            self._scalar(f"plots/{P_GATES}/{T.TRACK_EVENT.name}/{gate}", float(n))
            self._mark_rejected(m, gate)
            vt = f": {m.value:.3g} > {m.threshold:.3g}" if math.isfinite(m.value) else ""
            self._text(path, f"fix {m.fix_frame_id} rejected by the {gate} gate{vt}"
                       + (f" ({m.detail})" if m.detail else ""), "WARN")
        elif m.kind == "status":
            level = {"lost": "ERROR", "coasting": "WARN"}.get(m.status, "INFO")
            self._text(path, f"track {m.prev_status or '?'} -> {m.status}"
                       + (f" ({m.detail})" if m.detail else ""), level)
        elif m.kind != "fix_accepted":
            self._text(path, f"{m.kind} fix {m.fix_frame_id}" + (f": {m.detail}" if m.detail else ""),
                       "DEBUG")

    def _mark_rejected(self, m: M.TrackEvent, gate: str) -> None:
        """Draw the fix an event rejected: found by seq (else frame id) among
        the recent fixes, else at the event's position, else when it arrives."""
        for seq, frame_id, pos in reversed(self._fixes):
            if (seq == m.fix_seq) if m.fix_seq >= 0 else (frame_id == m.fix_frame_id):
                self._log_rejected(pos, gate)
                return
        if _finite3(m.pos_enu_m):
            self._log_rejected(m.pos_enu_m, gate)
        elif m.fix_seq >= 0:
            if len(self._pending_reject) > 1000:
                self._pending_reject.clear()
            self._pending_reject[m.fix_seq] = gate

    # -- pointing / gimbal ----------------------------------------------------------
    def _setpoint(self, m: M.GimbalSetpoint, t: int) -> None:
        if math.isfinite(m.slant_range_m):
            self._range_m = m.slant_range_m
            self._scalar(plot(P_RANGE, T.POINTING_SETPOINT), m.slant_range_m)
        d = self.mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad)
        self._ray(E_SETPOINT_RAY, d, self._ray_length())
        if _finite3(m.lead_enu_m):
            self.rec.log(E_LEAD, rr.Points3D([m.lead_enu_m]))
        self._scalar(plot(P_AZ, T.POINTING_SETPOINT), math.degrees(m.az_shaft_rad))
        self._scalar(plot(P_EL, T.POINTING_SETPOINT), math.degrees(m.el_shaft_rad))
        self._pointing_error(T.POINTING_SETPOINT, d, t)
        if m.mode != self._sp_mode:
            change = f"{self._sp_mode} -> {m.mode}" if self._sp_mode else m.mode
            self._text(log_path(T.POINTING_SETPOINT), f"pointing mode {change}"
                       + (f" ({m.reason})" if m.reason else ""), "WARN" if m.mode.startswith("hold") else "INFO")
            self._sp_mode = m.mode
        if m.unwinding != self._sp_unwinding:  # an azimuth unwind starts / ends: off target meanwhile
            self._text(log_path(T.POINTING_SETPOINT), m.reason if m.unwinding else "azimuth unwind over",
                       "WARN" if m.unwinding else "INFO")
            self._sp_unwinding = m.unwinding

    def _manual(self, m: M.ManualRequest, t: int) -> None:
        at = (f" az={math.degrees(m.az_rad):.2f} el={math.degrees(m.el_rad):.2f} deg"
              if m.action == "point" else "")
        self._text(log_path(T.POINTING_MANUAL), f"manual {m.action} by {m.by or '?'}{at}")

    def _command(self, m: M.GimbalCommand, t: int) -> None:
        self._scalar(plot(P_AZ, T.GIMBAL_COMMAND), math.degrees(m.az_shaft_rad))
        self._scalar(plot(P_EL, T.GIMBAL_COMMAND), math.degrees(m.el_shaft_rad))

    def _feedback(self, m: M.GimbalFeedback, t: int) -> None:
        d = self.mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad)
        length = self._ray_length()
        self._ray(E_FEEDBACK_RAY, d, length)
        self._scalar(plot(P_AZ, T.GIMBAL_FEEDBACK), math.degrees(m.az_shaft_rad))
        self._scalar(plot(P_EL, T.GIMBAL_FEEDBACK), math.degrees(m.el_shaft_rad))
        self._pointing_error(T.GIMBAL_FEEDBACK, d, t)
        fov = self._fov_h
        if math.isfinite(fov):
            rec = self.rec
            rec.log(E_CAMERA, rr.Transform3D(mat3x3=camera_rotation(d)))
            ph = self._pinhole
            if ph is None or ph[0] != fov or abs(length - ph[1]) > 0.05 * ph[1]:
                self._pinhole = (fov, length)
                rec.log(E_CAMERA, rr.Pinhole(
                    width=IMAGE_W, height=IMAGE_H, focal_length=(IMAGE_W / 2) / math.tan(fov / 2),
                    camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=length,
                    color=C_MEAS, line_width=UI(1.5)))

    def _gimbal_event(self, m: M.GimbalEvent, t: int) -> None:
        level = "WARN" if m.kind == "refused" else "INFO"
        self._text(log_path(T.GIMBAL_EVENT), f"{m.kind}{' ' + m.axis if m.axis else ''}: {m.text}", level)

    def _zoom(self, m: M.ZoomState, t: int) -> None:
        self._scalar(plot(P_ZOOM_POS, T.ZOOM_STATE), float(m.zoom_cmd_pos), float(m.zoom_reported_pos))
        if math.isfinite(m.fov_h_rad) and m.fov_h_rad > 0:
            self._fov_h = m.fov_h_rad
            self._scalar(plot(P_FOV, T.ZOOM_STATE), math.degrees(m.fov_h_rad))
            self._scalar(plot(P_ERR, T.ZOOM_STATE), math.degrees(fov_v_rad(m.fov_h_rad)) / 2.0)
        if m.camera_ok != self._zoom_ok:
            if self._zoom_ok is not None or not m.camera_ok:
                self._text(log_path(T.ZOOM_STATE), f"camera {'ok' if m.camera_ok else 'not responding'}"
                           + (f" ({m.detail})" if m.detail else ""), "INFO" if m.camera_ok else "WARN")
            self._zoom_ok = m.camera_ok

    # -- simulation --------------------------------------------------------------------
    def _truth_state(self, m: M.TruthState, t: int) -> None:
        pos = m.pos_enu_m
        self._truth = (t, pos, m.vel_enu_mps)
        self.rec.log(E_TRUTH, rr.Points3D([pos]))
        self._segment(E_TRUTH_PATH, t, pos)
        self._scalar(plot(P_RANGE, T.SIM_TRUTH), _norm(pos))

    def _sim_gimbal(self, m: M.SimGimbal, t: int) -> None:
        self._scalar(plot(P_AZ, T.SIM_GIMBAL), math.degrees(m.az_shaft_rad))
        self._scalar(plot(P_EL, T.SIM_GIMBAL), math.degrees(m.el_shaft_rad))

    def _preview(self, m: M.OpticalPreview, t: int) -> None:
        """The optical service's preview: the JPEG, the detection box, the
        predicted position with its gate, the lock state (preview pixels)."""
        rec = self.rec
        if m.jpeg:
            rec.log(E_PREVIEW_IMAGE, rr.EncodedImage(contents=m.jpeg, media_type="image/jpeg"))
        col = LOCK_COLOR.get(m.lock_state, (255, 255, 255))
        if m.found and math.isfinite(m.centroid_x_px):
            h = max(m.size_px / 2 + 3, 3) if math.isfinite(m.size_px) else 4.0
            rec.log(E_PREVIEW_BOX, rr.Boxes2D(centers=[(m.centroid_x_px, m.centroid_y_px)], half_sizes=[(h, h)],
                                              colors=[col], labels=[m.lock_state]))
        else:
            rec.log(E_PREVIEW_BOX, rr.Clear(recursive=False))
        if math.isfinite(m.pred_x_px) and math.isfinite(m.pred_y_px):
            g = m.search_radius_px if math.isfinite(m.search_radius_px) else 3.0
            rec.log(E_PREVIEW_PRED, rr.Points2D([(m.pred_x_px, m.pred_y_px)], radii=[min(max(g, 2.0), 1e4)],
                                                colors=[(255, 160, 0, 60)],
                                                labels=[m.lock_state + ("" if m.found else f": {m.reason}")]))
        else:
            rec.log(E_PREVIEW_PRED, rr.Clear(recursive=False))
        if m.lock_state != self._lock_state:
            self._text(log_path(T.OPTICAL_PREVIEW), f"optical lock {m.lock_state}"
                       + (f" ({m.reason})" if m.reason and not m.found else ""))
            self._lock_state = m.lock_state

    def _sim_camera(self, m: M.SimCamera, t: int) -> None:
        self._scalar(plot(P_ZOOM_POS, T.SIM_CAMERA), float(m.zoom_pos))
        self._scalar(plot(P_FOV, T.SIM_CAMERA), math.degrees(m.fov_h_rad))

    # -- services ------------------------------------------------------------------------
    def _status(self, m: M.ServiceStatus, t: int) -> None:
        key = f"{m.host}/{m.instance}"
        now = (m.state, tuple(m.problems))
        before = self._svc.get(key)
        if now == before:
            return
        self._svc[key] = now
        if before is None and m.state == "running" and not m.problems:
            return                                 # a healthy service appearing is not news
        level = "INFO" if m.state in ("running", "starting", "stopping") and not m.problems else "WARN"
        text = f"{m.service} on {m.host}: {m.state}" + (f": {'; '.join(m.problems)}" if m.problems else "")
        self._text(log_path(T.SVC_STATUS, m.host, m.instance), text, level)


def setup_scene(rec: rr.RecordingStream, site: Site, mount: MountModel | MountParams | None = None,
                options: SceneOptions | None = None, *, plot_batch_s: float = 0.2) -> Scene:
    """Log the static layer (frame, ground grid, range rings, north, station,
    mount, styles) to `rec` and return the Scene that draws messages.

    plot_batch_s: time series are buffered and sent as columns once per
    this much sample time (a live viewer: ~0.2 s; a file: seconds, which
    keeps the .rrd compact). The recording's own log_time/log_tick
    timelines are turned off: sample_time and rx_time are the timelines."""
    scene = Scene(rec, site, mount, options, plot_batch_s=plot_batch_s)
    o = scene.opt
    rec.set_log_tick_enabled(False)
    rec.set_log_time_enabled(False)
    zg = -o.mount_height_m
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    ext, step = o.grid_extent_m, o.grid_spacing_m
    n = int(ext // step)
    xs = [i * step for i in range(-n, n + 1)]
    lines = [[(x, -ext, zg), (x, ext, zg)] for x in xs] + [[(-ext, y, zg), (ext, y, zg)] for y in xs]
    rec.log(E_GRID, rr.LineStrips3D(lines, colors=[C_GROUND], radii=UI(0.5)), static=True)
    a = np.linspace(0.0, 2 * math.pi, 145)
    rings = [np.column_stack([r * np.sin(a), r * np.cos(a), np.full_like(a, zg)]) for r in o.ring_radii_m]
    rec.log(E_RINGS, rr.LineStrips3D(rings, colors=[C_RING], radii=UI(1.0)), static=True)
    lab = math.radians(135.0)
    rec.log(E_RING_LABELS, rr.Points3D(
        [(r * math.sin(lab), r * math.cos(lab), zg) for r in o.ring_radii_m],
        radii=UI(1.0), colors=[C_RING], labels=[f"{r:g} m" for r in o.ring_radii_m]), static=True)
    r0 = min(o.ring_radii_m)
    rec.log(E_NORTH, rr.Arrows3D(origins=[(0.0, 0.0, zg)], vectors=[(0.0, r0, 0.0)],
                                 colors=[(230, 60, 60)], radii=UI(2.0), labels=["N"]), static=True)
    rec.log(E_STATION, rr.Boxes3D(centers=[(0.0, 0.0, zg / 2)], half_sizes=[(1.0, 1.0, o.mount_height_m / 2)],
                                  colors=[(150, 150, 160)], labels=["ground station"],
                                  fill_mode=rr.components.FillMode.Solid), static=True)
    mm = scene.mount
    length = max(5.0, 0.1 * r0)
    axes = [mm.shafts_to_direction(0.0, 0.0), mm.base_to_enu((0.0, 0.0, 1.0))]
    rec.log(E_MOUNT, rr.Arrows3D(origins=[(0.0, 0.0, 0.0)] * 2, vectors=[[length * x for x in v] for v in axes],
                                 colors=[(200, 200, 200), (120, 120, 255)], radii=UI(1.5),
                                 labels=["gimbal: az 0", "gimbal: base up"], show_labels=False), static=True)
    for path, style in _styles():
        rec.log(path, style, static=True)
    return scene


# ---- logs -> recordings ------------------------------------------------------------------
class Decimator:
    """At most one sample of each fast (LATEST_WINS) topic per 1/max_rate_hz
    of sample time; every other topic passes."""

    def __init__(self, max_rate_hz: float = 30.0):
        check_param("max_rate_hz", max_rate_hz, 0.01, 1e6, "Hz", strict=True)
        self.period_ns = int(1e9 / max_rate_hz)
        self._slot: dict[str, int] = {}
        self.dropped = 0

    def keep(self, topic_name: str, t_sample_ns: int) -> bool:
        if topic_name not in LATEST_WINS:
            return True
        slot = t_sample_ns // self.period_ns
        if self._slot.get(topic_name) == slot:
            self.dropped += 1
            return False
        self._slot[topic_name] = slot
        return True


def draw_messages(scene: Scene, records: Iterable[tuple], max_rate_hz: float = 30.0) -> int:
    """Draw (topic_name, message, t_rx_ns) records (as a log gives them),
    decimated by a `Decimator`, then flush. Returns the number drawn."""
    dec = Decimator(max_rate_hz)
    n = 0
    for name, msg, t_rx_ns in records:
        if dec.keep(name, msg.t_sample_ns) and scene.draw_message(name, msg, t_rx_ns):
            n += 1
    scene.flush()
    return n


def write_rrd(path, records: Iterable[tuple], site: Site, mount: MountModel | MountParams | None = None,
              options: SceneOptions | None = None, *, max_rate_hz: float = 30.0,
              app_id: str = APP_ID, recording_name: str = "") -> Scene:
    """Draw `records` ((topic_name, message, t_rx_ns), e.g. from a flight log)
    into the .rrd file `path` with the default blueprint. Returns the Scene
    (its `counts` say what was drawn)."""
    rec = rr.RecordingStream(app_id, batcher_config=rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=5)))
    rec.save(str(path), default_blueprint=make_blueprint(options))
    if recording_name:
        rec.send_recording_name(recording_name)
    scene = setup_scene(rec, site, mount, options, plot_batch_s=5.0)
    draw_messages(scene, records, max_rate_hz)
    rec.flush()
    rec.disconnect()
    return scene
