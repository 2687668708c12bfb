"""Zoom service: pointing setpoints' slant range -> the VISCA zoom camera.

Owns the camera's RS-485 serial port (9600 baud 8N1, VISCA; byte formats in
docs/wire/visca.md) and nothing else.

Reads (on request, not subscribed):
    pointing/setpoint  GimbalSetpoint  its slant_range_m drives the zoom (its sigma_rad, the
                                       track's uncertainty, caps it: the frame's half height
                                       covers 2 sigma, common/zoom.py uncertainty_ceiling_pos): the latest
                                       setpoint, asked for every range_poll_s (a get
                                       answered by the pointing service) rather than
                                       all 200 a second; a reply older than
                                       range_timeout_s = no range: hold
Publishes:
    zoom/state         ZoomState       at publish_rate_hz (2 Hz) AND at once on each zoom
                                       command sent (stamped with its send time):
                                       commanded and reported zoom position, the lens
                                       model's position and horizontal/vertical FOV at
                                       t_sample_ns, the current move (move_from_pos,
                                       move_t_start_ns, move_t_end_ns: the FOV at any
                                       time, common/camera.py hfov_at_ns), the slant
                                       range used, mode (auto | manual | hold), camera_ok
    svc/<host>/<instance>/status, .../params
Subscribes (when `optical = true`):
    optical/detection  OpticalDetection  while the camera has the target locked (tracked
                                       detections), the zoom tightens beyond the range
                                       table as far as the measured pointing error (the
                                       detections' offsets from the boresight) allows,
                                       up to the tele end (common/zoom.py LockedZoom);
                                       on loss it glides back to the table

Start-up: Address Set and IF_Clear (broadcast), then a zoom position inquiry
(`ViscaClient.queue_init`); the scheduler starts from the reported position
(or after start_timeout_s without one). Zoom targets come from the slant
range through the smooth-step anchor table and the scheduler's own
critically damped filter (common/zoom.py), sent at most max_rate_hz (2 Hz)
and only when the target moved at least threshold_pos. The VISCA client
(common/codec/visca/client.py) keeps at most two commands in the camera, matches
replies, times out and retries; a camera that stops answering is reported
(status problem + log) and probed once per probe_interval_s, never blocking
the loop; when it answers again it is re-initialised and the last target is
sent again. The zoom position is inquired every inquiry_interval_s.

Config ([zoom] table; docs/zoom.md):
    port = "/dev/ttyUSB1"   device path or pyserial URL of the RS-485 adapter
    baud = 9600
    address = 1             camera address 1..7
    anchors = []            [[range_m, zoom_pos], ...] smooth-step table (zoom_pos may be
                            "0x3000"); checked monotonic at load. Empty: built from the
                            FOV table by the apparent-size rule below
    target_span_m = 2.0     apparent-size rule: the target's span ...
    frame_fraction = 0.1    ... is this fraction of the horizontal FOV
    n_anchors = 16          anchors of the built table
    fov_table = []          [[zoom_pos, hfov_deg], ...] of the camera; empty: the default
                            20x table (common.zoom.DEFAULT_20X_FOV_TABLE)
    max_zoom_pos = 16384    0x4000, the optical tele end
    full_travel_s = 3.0, start_delay_s = 0.05
                            the lens's zoom motion (common/models/camera_zoom.py): wide ->
                            tele in full_travel_s after start_delay_s; predicts the zoom
                            between the camera's reports (re-synchronised on each report
                            while the model says the lens is at rest)
    image_width_px = 640, image_height_px = 360   the video's aspect, for fov_v_rad
    wn_rad_s = 2.0, max_rate_hz = 2.0, threshold_pos = 128, manual_zoom_pos = -1
                            scheduler (live parameters; manual_zoom_pos >= 0 fixes the zoom)
    widen_interval_s = 0.1  a zoom-out to a ceiling (the frame must widen now) may follow the
                            last command this soon (live; tightening keeps max_rate_hz)
    coast_unmodelled_m = 4.0
                            while coasting / following a lost track's prediction the uncertainty
                            ceiling adds this position error (the unobservable GPS bias; 0 = off)
    optical = true          tighten while the camera is locked (optical/detection)
    locked = {...}          LockedZoomParams: k_sigma, err_tau_s, err_floor_rad, span_margin,
                            target_span_m, aspect, lock_timeout_s, min_detections, peak_margin,
                            peak_decay_s, lead_s, rate_tau_s, settle_s, settle_window_s, widen,
                            widen_table_hfov_rad, follow (live:
                            locked.<field>; docs/zoom.md)
    rate_hz = 50            loop rate (also woken by every reply)
    publish_rate_hz = 2.0, inquiry_interval_s = 1.0, range_timeout_s = 1.0,
    range_poll_s = 0.1      how often the latest setpoint is asked for
    start_timeout_s = 3.0, reopen_interval_s = 1.0
    reply_timeout_s = 0.5, completion_timeout_s = 10.0, retries = 2,
    not_answering_after = 3, probe_interval_s = 1.0      VISCA client
Live parameters: wn_rad_s, max_rate_hz, threshold_pos, widen_interval_s, manual_zoom_pos
(`tracker param set zoom.manual_zoom_pos 8192`; -1 returns to automatic).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass, field

from common.params import declared, param
from common import messages as M
from common import topics as T
from common.bus import Bus
from common.codec import visca as V
from common.freshness import FreshnessMonitor
from common.camera import CameraModel
from common.models.camera_zoom import MAKI_ULTRA_20X, ZoomLens
from common.runtime import PacedLoop, ServiceContext, ServiceSpec
from common.serialport import SerialLink
from common.zoom import (COAST_UNMODELLED_M, DEFAULT_20X_FOV_TABLE,
                         LockedZoom, LockedZoomParams, ZoomAnchorTable, ZoomFovTable,
                         uncertainty_ceiling_pos,
                         ZoomScheduler, ZoomSchedulerParams, apparent_size_anchor_table)

log = logging.getLogger("zoom")

# a zoom command that failed for one of these reasons is sent again (the
# camera may never have seen it); camera error replies are reported instead
_RESEND_REASONS = ("timeout", "completion_timeout", "cleared", "lost", "dropped")


@declared
@dataclass
class ZoomConfig:
    port: str = "/dev/ttyUSB1"
    baud: int = param(9600, 300, 115200)
    address: int = param(1, V.ADDRESS_MIN, V.ADDRESS_MAX)
    reopen_interval_s: float = param(1.0, 0.05, 60.0, "s")
    rate_hz: float = param(50.0, 5.0, 1000.0, "Hz")
    publish_rate_hz: float = param(T.ZOOM_STATE.rate_hz, 0.1, 50.0,
                                  "Hz", "the registry's nominal rate")
    inquiry_interval_s: float = param(1.0, 0.1, 60.0, "s")
    range_timeout_s: float = param(1.0, 0.05, 60.0, "s")
    range_poll_s: float = param(0.1, 0.01, 10.0, "s")
    start_timeout_s: float = param(3.0, 0.1, 60.0, "s")
    # range -> zoom position
    anchors: list = field(default_factory=list)
    target_span_m: float = 2.0
    frame_fraction: float = 0.1
    n_anchors: int = param(16, 2, 256)
    fov_table: list = field(default_factory=list)
    max_zoom_pos: int = V.ZOOM_POS_OPTICAL_MAX
    full_travel_s: float = param(MAKI_ULTRA_20X.full_travel_s, 0.1, 60.0, "s")
    start_delay_s: float = param(MAKI_ULTRA_20X.start_delay_s, 0.0, 5.0, "s")
    image_width_px: int = param(640, 16, 8192, "px")
    image_height_px: int = param(360, 16, 8192, "px")
    # scheduler (live)
    wn_rad_s: float = 2.0
    max_rate_hz: float = 2.0
    threshold_pos: float = 128.0
    widen_interval_s: float = 0.1
    manual_zoom_pos: int = -1
    coast_unmodelled_m: float = param(COAST_UNMODELLED_M, 0.0, 1000.0, "m",
                                      "while the setpoint coasts or follows a lost track's prediction, the "
                                      "uncertainty ceiling adds this much position error the track's covariance "
                                      "leaves out (the GPS bias GPS-only tracking cannot observe); 0 = the "
                                      "covariance's alone")
    # zoom while the camera is locked (optical/detection)
    optical: bool = True
    locked: LockedZoomParams = field(default_factory=LockedZoomParams)
    # VISCA client
    reply_timeout_s: float = 0.5
    completion_timeout_s: float = 10.0
    retries: int = 2
    not_answering_after: int = 3
    probe_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port='': give a device path or pyserial URL, e.g. /dev/ttyUSB1")
        if not isinstance(self.max_zoom_pos, int) or not 1 <= self.max_zoom_pos <= 0xFFFF:
            raise ValueError(f"max_zoom_pos={self.max_zoom_pos!r}: allowed 1..65535 (0x4000 optical tele)")
        self._fov = self._build_fov_table()
        self._anchors = self._build_anchor_table()
        self._camera = CameraModel(int(self.image_width_px), int(self.image_height_px),
                                   ZoomLens(name="configured", fov=self._fov,
                                            full_travel_s=float(self.full_travel_s),
                                            start_delay_s=float(self.start_delay_s)))
        self.scheduler_params()     # validates the live parameters
        self.client_params()        # validates the VISCA timing

    def _build_fov_table(self) -> ZoomFovTable:
        if not self.fov_table:
            return DEFAULT_20X_FOV_TABLE
        pts = []
        for i, p in enumerate(self.fov_table):
            if not isinstance(p, (list, tuple)) or len(p) != 2:
                raise ValueError(f"fov_table[{i}]={p!r}: expected [zoom_pos, hfov_deg]")
            z = int(p[0], 0) if isinstance(p[0], str) else p[0]
            pts.append((z, p[1]))
        return ZoomFovTable.from_deg(pts, name="fov_table")

    def _build_anchor_table(self) -> ZoomAnchorTable:
        if self.anchors:
            return ZoomAnchorTable.from_pairs(self.anchors, max_zoom_pos=self.max_zoom_pos,
                                              where="anchors")
        return apparent_size_anchor_table(
            self._fov, target_span_m=self.target_span_m, frame_fraction=self.frame_fraction,
            n_anchors=self.n_anchors, max_zoom_pos=min(self.max_zoom_pos, int(self._fov.max_zoom_pos)),
            where="anchors")

    @property
    def fov(self) -> ZoomFovTable:
        return self._fov

    @property
    def camera(self) -> CameraModel:
        """The camera model (FOV table, zoom motion, image aspect)."""
        return self._camera

    @property
    def anchor_table(self) -> ZoomAnchorTable:
        return self._anchors

    def scheduler_params(self) -> ZoomSchedulerParams:
        return ZoomSchedulerParams(
            anchors=self._anchors.as_pairs(), max_zoom_pos=self._anchors.max_zoom_pos,
            wn_rad_s=self.wn_rad_s, max_rate_hz=self.max_rate_hz,
            threshold_pos=self.threshold_pos, widen_interval_s=self.widen_interval_s,
            manual_zoom_pos=self.manual_zoom_pos)

    def client_params(self) -> V.ViscaClientParams:
        return V.ViscaClientParams(
            address=self.address, reply_timeout_s=self.reply_timeout_s,
            completion_timeout_s=self.completion_timeout_s, retries=self.retries,
            not_answering_after=self.not_answering_after, probe_interval_s=self.probe_interval_s,
            max_zoom_pos=self.max_zoom_pos)


def run(cfg: ZoomConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    status = ctx.status
    clock = ctx.clock
    lock = ctx.params.lock
    sched = ZoomScheduler(cfg.scheduler_params())
    client = V.ViscaClient(cfg.client_params())
    holder = {"p": sched.params}

    def set_sched(p: ZoomSchedulerParams) -> None:
        holder["p"] = p
        sched.set_params(p)

    ctx.params.add_table(ZoomSchedulerParams, lambda: holder["p"], set_sched)
    locked_zoom = LockedZoom(cfg.locked, cfg._fov)
    ctx.params.add_table(LockedZoomParams, lambda: locked_zoom.params,
                         locked_zoom.set_params, "locked.")
    ctx.params.load_saved()
    ctx.params.serve()

    log.info("anchor table (range_m -> zoom_pos): %s", ", ".join(
        f"{r:.0f}->0x{int(z):04X}" for r, z in cfg.anchor_table.as_pairs()))
    link = SerialLink(cfg.port, cfg.baud, reopen_interval_s=cfg.reopen_interval_s, name="camera",
                      read_timeout_s=0.05)
    pub_state = bus.publisher(T.ZOOM_STATE)
    setpoints = bus.latest_reader(T.POINTING_SETPOINT, cfg.range_poll_s, clock=clock)
    n_det = {"in": 0}

    # the inputs' freshness by the registry (shown only: the optical service is
    # optional, and a missing range already holds the zoom: range_timeout_s)
    fresh = FreshnessMonitor([T.OPTICAL_DETECTION] if cfg.optical else [], t_start_s=clock.now())

    def on_detection(m, _key: str) -> None:
        with lock:
            n_det["in"] += 1
            fresh.seen(T.OPTICAL_DETECTION, clock.now())
            locked_zoom.on_detection(clock.now(), m.found, m.lock_state == "tracking",
                                     m.offset_x_rad, m.offset_y_rad)

    dets = bus.subscribe(T.OPTICAL_DETECTION, on_detection, direct=True) if cfg.optical else None
    was_locked = False
    wake = threading.Event()
    rx: deque = deque()

    def reader() -> None:
        while not stop.is_set():
            data = link.read_some()
            if data:
                rx.append((clock.now(), data))
                wake.set()

    th = threading.Thread(target=reader, name="zoom-reader", daemon=True)
    th.start()

    lens = cfg.camera.zoom_motion(0, clock.now())   # the lens's motion, monotonic s
    lens_known = False          # False until a report or a command fixes where it is
    move = {"from": -1, "to": -1, "t_cmd": 0.0, "t_start": 0.0, "t_end": 0.0}
    t_rep_mono = [0.0]

    wall = {"off_ns": 0}        # Unix ns - monotonic ns, refreshed per message (one per message)

    def mono_to_ns(t_mono: float) -> int:
        return wall["off_ns"] + int(round(t_mono * 1e9))

    def lens_command(t_mono: float, target: int) -> None:
        nonlocal lens_known
        if not lens_known:      # never reported: assume it is where it was last sent (or wide)
            lens.cancel(t_mono)
        here = lens.position_at(t_mono)
        t_end = lens.command(t_mono, target)
        dur = t_end - t_mono
        move.update({"from": here, "to": lens.target, "t_cmd": t_mono,
                     "t_start": t_mono + (cfg.camera.lens.start_delay_s if dur > 0 else 0.0),
                     "t_end": t_end})
        lens_known = True

    def lens_report(t_mono: float, pos: int) -> None:
        nonlocal lens_known
        t_rep_mono[0] = t_mono
        if not lens.moving(t_mono) and abs(lens.position_at(t_mono) - pos) > 0:
            lens.reset(t_mono, pos)
            move.update({"from": pos, "to": pos, "t_start": t_mono, "t_end": t_mono})
        lens_known = True

    def publish_state(t_mono: float, camera_ok: bool) -> None:
        rep_pos = client.last_zoom_pos
        cmd = sched.last_sent_pos
        est = float(lens.position_at(t_mono)) if lens_known else (
            float(rep_pos) if rep_pos >= 0 else float(cmd) if cmd >= 0 else math.nan)
        fov = cfg.camera.hfov_rad(est) if math.isfinite(est) else math.nan
        wall["off_ns"] = clock.time_ns() - int(round(clock.now() * 1e9))
        t_ns = mono_to_ns(t_mono)
        has_move = move["from"] >= 0 and cmd >= 0
        pub_state.put(M.ZoomState(
            t_sample_ns=t_ns, zoom_cmd_pos=cmd, zoom_reported_pos=rep_pos, fov_h_rad=fov,
            fov_v_rad=cfg.camera.vfov_for_hfov(fov) if math.isfinite(fov) else math.nan,
            zoom_est_pos=est, slant_range_m=cur_range, mode=decision_mode, camera_ok=camera_ok,
            t_cmd_ns=mono_to_ns(move["t_cmd"]) if move["t_cmd"] > 0 else 0,
            t_reported_ns=mono_to_ns(t_rep_mono[0]) if t_rep_mono[0] > 0 else 0,
            move_from_pos=int(move["from"]) if has_move else -1,
            move_t_start_ns=mono_to_ns(move["t_start"]) if has_move else 0,
            move_t_end_ns=mono_to_ns(move["t_end"]) if has_move else 0,
            move_to_pos=int(move["to"]) if has_move else -1,
            detail="; ".join(status.problems.values())[:200]))

    counts = {k: 0 for k in ("zoom_sends", "zoom_done", "zoom_failed", "zoom_resends",
                             "zoom_refused", "camera_lost", "camera_recovered", "write_failures",
                             "inquiries", "states_on_command")}
    client.queue_init()
    t0 = clock.now()
    started = False                 # scheduler running (camera reported, or start timeout)
    resend_due = False
    t_last_resend = -math.inf
    t_next_inq = t0 + cfg.inquiry_interval_s
    t_next_pub = t0
    t_next_status = t0
    decision_mode = "hold"
    cur_range = math.nan
    last_opens = 0
    loop = PacedLoop(cfg.rate_hz, wake=wake, stop=stop, clock=clock)
    status.loops.append(loop)
    status.state = "running"
    try:
        while not stop.is_set():
            loop.wait()
            t = clock.now()
            events = []
            while rx:
                t_rx, data = rx.popleft()
                events += client.on_bytes(t_rx, data)
            events += client.take_events()
            for ev in events:
                if isinstance(ev, V.ZoomPositionReported):
                    lens_report(t, ev.zoom_pos)
                    if not started:
                        with lock:
                            sched.reset(ev.zoom_pos, t)
                        started = True
                        log.info("camera reports zoom 0x%04X: starting from there", ev.zoom_pos)
                elif isinstance(ev, V.CameraNotAnswering):
                    counts["camera_lost"] += 1
                    status.problem("camera", f"camera {cfg.address} on {cfg.port} not answering "
                                             f"({ev.consecutive_timeouts} replies missed); probing every "
                                             f"{cfg.probe_interval_s:g} s")
                elif isinstance(ev, V.CameraAnswering):
                    status.problem("camera", None)
                    if ev.recovered:
                        counts["camera_recovered"] += 1
                        resend_due = True
                        log.info("camera answering again: re-initialising, resending the zoom target")
                    else:
                        log.info("camera %d answering on %s", cfg.address, cfg.port)
                elif isinstance(ev, V.AddressSetDone):
                    status.problem("address", None if ev.camera_present else
                                   f"Address Set reply {ev.next_address}: no camera at address "
                                   f"{cfg.address} on the chain")
                elif isinstance(ev, V.CommandDone):
                    if isinstance(ev.command, V.ZoomDirect):
                        counts["zoom_done"] += 1
                        status.problem("refused", None)
                        client.request_zoom_position()
                elif isinstance(ev, V.CommandFailed):
                    if isinstance(ev.command, V.ZoomDirect):
                        counts["zoom_failed"] += 1
                        if ev.reason in _RESEND_REASONS:
                            resend_due = True
                        elif ev.reason == "error":
                            counts["zoom_refused"] += 1
                            status.problem("refused", f"camera refused zoom 0x{ev.command.zoom_pos:04X}: "
                                                      f"{V.error_name(ev.error_code)}")
                    elif not isinstance(ev.command, V.ZoomPositionInquiry) or ev.reason != "timeout":
                        log.debug("VISCA %s failed: %s", type(ev.command).__name__, ev.reason)
            if link.opens > last_opens:
                if last_opens > 0:       # reopened (adapter replugged): the camera may be new
                    client.queue_init()
                    resend_due = True
                last_opens = link.opens

            sent_now = False
            setpoints.poll(t)
            sp = setpoints.latest
            with lock:
                cur_range = (sp.slant_range_m if sp is not None
                             and setpoints.age_s(t) <= cfg.range_timeout_s else math.nan)
                if not started and t - t0 >= cfg.start_timeout_s:
                    started = True
                    log.warning("no zoom position from the camera after %.1f s: starting anyway",
                                cfg.start_timeout_s)
                if started:
                    floor = locked_zoom.floor_pos(t, cur_range)
                    if (floor is not None) != was_locked:
                        was_locked = floor is not None
                        ex, ey = locked_zoom.rms_err_rad()
                        log.info("camera %s: %s", "locked" if was_locked else "not locked",
                                 f"zoom floor 0x{int(floor):04X} (measured pointing error "
                                 f"{math.degrees(ex):.2f}/{math.degrees(ey):.2f} deg RMS)"
                                 if was_locked else "zoom back to the range table")
                    # a growing track uncertainty (coasting, a followed prediction:
                    # the setpoint's sigma_rad) caps the zoom so the frame still covers it
                    ceiling = (uncertainty_ceiling_pos(cfg.fov, sp.sigma_rad, cur_range, cfg.target_span_m,
                                                       mode=sp.mode, coast_unmodelled_m=cfg.coast_unmodelled_m)
                               if sp is not None and math.isfinite(cur_range) else None)
                    # locked, far away: the measured error may also widen beyond the table
                    wide = (locked_zoom.ceiling_pos(t, cur_range, sched.table.zoom_for_range(cur_range))
                            if floor is not None else None)
                    if wide is not None and (ceiling is None or wide < ceiling):
                        ceiling = wide
                    d = sched.update(t, cur_range, floor, ceiling)
                    decision_mode = d.mode
                    if d.send:
                        counts["zoom_sends"] += 1
                        client.set_zoom_target(d.target_pos)
                        resend_due = False
                        sent_now = True
                    elif (resend_due and client.answering and sched.last_sent_pos >= 0
                          and client.status().zoom_target_queued < 0
                          and t - t_last_resend >= 1.0 / sched.params.max_rate_hz):
                        counts["zoom_resends"] += 1
                        client.set_zoom_target(sched.last_sent_pos)
                        resend_due = False
                        t_last_resend = t
                        sent_now = True
            if t >= t_next_inq:
                t_next_inq = t + cfg.inquiry_interval_s
                if client.answering:        # while not answering the client probes by itself
                    counts["inquiries"] += 1
                    client.request_zoom_position()
            out = client.poll(t)
            if out and not link.write(out):
                counts["write_failures"] += 1

            camera_ok = bool(client.answering) and link.is_open
            if sent_now:
                lens_command(t, sched.last_sent_pos)
                counts["states_on_command"] += 1
                publish_state(t, camera_ok)
            if t >= t_next_pub:
                t_next_pub = t + 1.0 / cfg.publish_rate_hz
                publish_state(t, camera_ok)
            if t >= t_next_status:
                t_next_status = t + 0.5
                st = client.status()
                status.counters.update(counts, setpoints_in=setpoints.received,
                                       detections_in=n_det["in"],
                                       visca_garbage_bytes=client.parser_stats.garbage_bytes,
                                       **{f"visca_{k}": v for k, v in st.counters.items()})
                status.info.update(port=cfg.port, port_open=link.is_open, address=cfg.address,
                                   camera_ok=camera_ok, mode=decision_mode,
                                   zoom_cmd_pos=sched.last_sent_pos, zoom_reported_pos=st.last_zoom_pos,
                                   in_camera=client.in_camera(), awaiting=st.awaiting,
                                   optical_locked=was_locked)
                status.problem("port", link.last_error or None)
                with lock:
                    fresh.report(status, t, problems=False)
    finally:
        stop.set()
        th.join(timeout=1.0)
        link.close()
        if dets is not None:
            dets.undeclare()


SPEC = ServiceSpec(name="zoom", config_cls=ZoomConfig, run=run, doc=__doc__)
