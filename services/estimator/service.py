"""Estimator service: the target's fixes -> its track (ground 6-state EKF).

Subscribes:
    radio/fix          BeaconFix          of every source (radio/fix/**); only the
                                          configured target's are fused
    optical/detection  OpticalDetection   camera bearings (when `optical = true`)
Publishes:
    track/state     TrackState   at once after each fused fix, and predicted at
                                 publish_rate_hz (100 Hz) in between
    track/event     TrackEvent   every fix accepted or rejected (with the gate and
                                 its value), status transitions, stale / repeated /
                                 out-of-order fixes
    svc/<host>/<instance>/status, .../params
The status shows each input's freshness (common/freshness.py, judged by the
registry's timing per source: "in radio/fix/adsb" alive at ~1 Hz within
3 s): the target source's radio/fix is a problem when silent; other
sources and optical/detection are shown only. The track's own coast / lost
timing is the filter's (coast_after_s, lost_after_s), per source as tuned.

The core is common/estimation/ekf.py (TrackFilter): Van Loan process noise,
Mahalanobis / acceleration / range gates, HDOP- or accuracy-adaptive R,
velocity fused, fixes fused at their own sample time with re-filtering of
late ones, status initialising -> tracking -> coasting -> lost. Camera
bearings (optical/detection: the measured shaft angles at capture time
through the mount model, composed with the target's offset in camera axes)
feed a GPS-bias filter beside it (common/estimation/fusion.py): fused at
their capture time, Mahalanobis-gated (rejections are track events), the
bias taken out of the published track and kept through optical losses.
Until the first bearing is fused the track is exactly the GPS-only one.

Time of a fix (docs/architecture.md section 4): v2 fixes carry GPS time (time_source
"gps") and are fused at it; v1 fixes are stamped at arrival minus
`v1_latency_s`. Positions are converted once, with exact WGS-84 at the
configured site (common/estimation/fixes.py). A v1 fix whose altitude is
saturated (sites above 327 m MSL) carries no height: it is fused
horizontally only.

Config ([estimator] table):
    site = {lat_deg, lon_deg, height_m, height_datum = "hae"|"msl", geoid_sep_m}
                            (or the shared top-level [site] table)
    target_source = "mrs"   whose fixes are fused: "mrs" | "mavlink" | "adsb"
    target_id = ""          mrs: beacon id; mavlink: system id; adsb: ICAO address or
                            flight number; "" = the first target of the source heard
                            (common/estimation/target.py)
    beacon_id = -1          mrs: track only this v2 beacon id (-1: any)
    v1_latency_s = 0.010    link latency subtracted from v1 arrival times
    publish_rate_hz = 100
    filter = {...}          EstimatorParams (docs/estimation-and-pointing.md)
    optical = true          fuse optical/detection bearings
    fusion = {...}          FusionParams: GPS-bias model, bearing gate, pivot (docs/estimation-and-pointing.md)
    mount = {...}           the shared [mount] table (shaft angles -> directions)
Live parameters: every filter field, fusion.<field>, v1_latency_s,
target_source and target_id (a change of target restarts the track).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field

from common import messages as M
from common import topics as T
from common.bus import Bus
from common.estimation.ekf import EstimatorParams
from common.estimation.fixes import V1_LATENCY_S_DEFAULT, FixConverter
from common.estimation.target import SOURCES as TARGET_SOURCES
from common.estimation.target import TargetSelector
from common.estimation.fusion import (FusedTracker, FusionParams,
                                      bearing_from_shafts)
from common.freshness import FreshnessMonitor
from common.pointing.mount import MountModel, MountParams
from common.geodesy import Site
from common.params import declared, param
from common.runtime import PacedLoop, ServiceContext, ServiceSpec

log = logging.getLogger("estimator")

@declared
@dataclass
class EstimatorConfig:
    site: Site = field(default_factory=lambda: Site(0.0, 0.0, 0.0))
    target_source: str = param("mrs", choices=TARGET_SOURCES, doc="whose fixes are fused",
                               live=True)
    target_id: str | int = param("", 0, 32, "", "beacon id, MAVLink system id, ICAO address or "
                                 "flight number (a number is taken as its digits); empty: the "
                                 "first heard", kind="str", live=True)
    beacon_id: int = param(-1, -1, 65535, "", "the beacon id to follow (-1: any)")
    v1_latency_s: float = param(V1_LATENCY_S_DEFAULT, 0.0, 1.0, "s",
                                "link latency subtracted from v1 arrival times", live=True)
    publish_rate_hz: float = param(T.TRACK_STATE.rate_hz, 1.0, 1000.0, "Hz",
                                   "track state publish rate between fixes (default: the registry's)")
    filter: EstimatorParams = field(default_factory=EstimatorParams)
    optical: bool = True
    fusion: FusionParams = field(default_factory=FusionParams)
    mount: MountParams = field(default_factory=MountParams)



_EVENT_KIND = {"rejected": "fix_rejected", "stale": "fix_stale", "repeated": "fix_repeated",
               "out_of_order": "fix_out_of_order", "status": "status",
               "initialised": "initialised", "refilter_changed": "refilter_changed",
               "bearing_rejected": "bearing_rejected", "bias_reset": "bias_reset",
               "optical": "optical_status"}


def _event_msg(ev, t_ns: int, pos=None) -> M.TrackEvent:
    fid = ev.fix_id if isinstance(ev.fix_id, tuple) else (-1, -1, 0, 0)
    return M.TrackEvent(
        t_sample_ns=t_ns, kind=_EVENT_KIND.get(ev.kind, ev.kind), gate=ev.gate,
        value=ev.value if not math.isinf(ev.value) else math.nan,
        threshold=ev.limit if not math.isinf(ev.limit) else math.nan,
        status=ev.status_to, prev_status=ev.status_from, fix_seq=fid[0], fix_frame_id=fid[1],
        pos_enu_m=pos if pos is not None else (math.nan,) * 3, detail=ev.message[:200])


_new = object.__new__


def state_msg(st, t_now_ns: int, updated: bool) -> M.TrackState:
    """The track/state message of a track state. Its slots are filled in place
    (no keyword __init__: one function less per fix on the chain's path;
    tests/test_chain_messages.py checks it is the message the keyword
    constructor builds, every field)."""
    fid = st.last_fix_id if isinstance(st.last_fix_id, tuple) else (-1, -1, 0, 0)
    m = _new(M.TrackState)
    m.seq = 0
    m.t_sample_ns = t_now_ns
    m.t_pub_ns = 0
    m.status = st.status
    m.pos_enu_m = tuple(st.pos_enu_m)
    m.vel_enu_mps = tuple(st.vel_enu_mps)
    m.cov_m = list(st.cov)
    m.updated = updated
    m.fix_seq = fid[0]
    m.fix_frame_id = fid[1]
    m.fix_t_rx_ns = fid[2]
    m.fix_t_sample_ns = fid[3]
    m.fix_age_s = st.fix_age_s
    m.optical_status = st.optical_status
    since = st.optical_since_s
    m.optical_since_ns = int(since * 1e9) if since == since else 0
    m.gps_bias_enu_m = tuple(st.bias_enu_m)
    return m


def run(cfg: EstimatorConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    status = ctx.status
    clock = ctx.clock
    kf = FusedTracker(cfg.filter, cfg.fusion)
    mount = MountModel(cfg.mount)
    conv = FixConverter(cfg.site, cfg.v1_latency_s)
    lock = ctx.params.lock
    holder = {"filter": cfg.filter}

    def set_filter(p: EstimatorParams) -> None:
        holder["filter"] = p
        kf.set_params(p)

    ctx.params.add_table(EstimatorParams, lambda: holder["filter"], set_filter)
    ctx.params.add_table(FusionParams, lambda: kf.fusion, lambda p: kf.set_fusion_params(p),
                         "fusion.")   # kf is replaced when the target changes
    ctx.params.add("v1_latency_s", lambda: conv.v1_latency_s,
                   lambda v: setattr(conv, "v1_latency_s", v),
                   EstimatorConfig.FIELD_RANGES["v1_latency_s"])
    target = TargetSelector(cfg.target_source, cfg.target_id, cfg.beacon_id)
    # the inputs' freshness, by the registry's timing per source (the target
    # source's fixes expected; detections shown only: the optical service is optional)
    fresh = FreshnessMonitor([(T.RADIO_FIX, target.source)]
                             + ([(T.OPTICAL_DETECTION, None)] if cfg.optical else []),
                             t_start_s=clock.now())
    fresh.expect_source(T.RADIO_FIX, target.source)
    if cfg.optical:
        fresh.show_only(T.OPTICAL_DETECTION)

    def set_target(source: str, target_id: str) -> None:
        nonlocal kf
        if (source, target_id) == (target.source, target.target_id):
            return
        target.select(source, target_id)
        fresh.expect_source(T.RADIO_FIX, target.source)
        kf = FusedTracker(holder["filter"], kf.fusion)   # a new target: its own track from its first fix
        log.info("following %s (track restarted)", target.label)

    ctx.params.add("target_source", lambda: target.source,
                   lambda v: set_target(v, target.target_id), EstimatorConfig.FIELD_RANGES["target_source"])
    ctx.params.add("target_id", lambda: target.target_id,
                   lambda v: set_target(target.source, v), EstimatorConfig.FIELD_RANGES["target_id"])
    ctx.params.load_saved()
    ctx.params.serve()
    log.info("following %s", target.label)

    pub_state = bus.publisher(T.TRACK_STATE)
    pub_event = bus.publisher(T.TRACK_EVENT)
    loop = PacedLoop(cfg.publish_rate_hz, stop=stop, clock=clock)
    n = {"in": 0, "accepted": 0, "rejected": 0, "other_beacon": 0, "invalid": 0, "other_target": 0}

    def on_fix(m: M.BeaconFix, _key: str) -> None:
        """A fix is fused the moment it arrives (on the bus's thread, under the
        lock) and the new state published at once, before its events and the
        arrival's bookkeeping."""
        with lock:
            try:
                fuse_fix(m)
            finally:
                n["in"] += 1
                fresh.seen(T.RADIO_FIX, clock.now(), source=m.source)

    def fuse_fix(m: M.BeaconFix) -> None:
        if not target.matches(m.source, m.target_id, m.target_name, m.beacon_id):
            n["other_beacon" if m.source == target.source == "mrs" else "other_target"] += 1
            return
        if target.just_locked:
            log.info("following %s (the first %s target heard)", target.label, target.source)
        t_now_ns = clock.time_ns()
        if not m.fix_valid:
            n["invalid"] += 1
            pub_event.put(M.TrackEvent(
                t_sample_ns=m.t_sample_ns, kind="fix_rejected", gate="invalid",
                value=float(m.fix_type), fix_seq=m.seq, fix_frame_id=m.frame_id,
                detail=f"fix type {m.fix_type} not a valid 3D fix"))
            return
        t_now = t_now_ns * 1e-9
        # the predicted height only for a fix without one (state_at changes nothing)
        st_pred = kf.state_at(t_now) if conv.needs_predicted_up(m) and kf.has_state else None
        fix = conv.convert(m, st_pred.pos_enu_m[2] if st_pred else None)
        res = kf.update_fix(fix, t_now)
        if res.accepted:
            st = kf.state_at(t_now)
            if st is not None:
                pub_state.put(state_msg(st, t_now_ns, True))
                loop.note_output()
            n["accepted"] += 1
            pub_event.put(M.TrackEvent(
                t_sample_ns=int(fix.t_sample_s * 1e9), kind="fix_accepted",
                value=res.d2, threshold=kf.params.mahalanobis_d2_max, status=kf.status,
                fix_seq=m.seq, fix_frame_id=m.frame_id, pos_enu_m=fix.pos_enu_m,
                detail=res.timing))
        else:
            n["rejected"] += 1
        for ev in res.events:
            pub_event.put(_event_msg(ev, t_now_ns, fix.pos_enu_m))

    nb = {"in": 0, "not_found": 0, "fused": 0, "rejected": 0}

    def on_detection(m, _key: str) -> None:
        """A detection with the target in it is a bearing, fused at its capture
        time on arrival (the published track picks it up at the next tick)."""
        with lock:
            nb["in"] += 1
            fresh.seen(T.OPTICAL_DETECTION, clock.now())
            if not m.found:
                nb["not_found"] += 1
                return
            t_now_ns = clock.time_ns()
            br = bearing_from_shafts(mount, m.t_sample_ns * 1e-9, m.el_shaft_rad, m.az_shaft_rad,
                                     m.offset_x_rad, m.offset_y_rad, m.sigma_x_rad,
                                     m.sigma_y_rad, m.frame_counter)
            res = kf.update_bearing(br, t_now_ns * 1e-9)
            nb["fused" if res.accepted else "rejected"] += 1
            for ev in res.events:
                pub_event.put(_event_msg(ev, t_now_ns))

    fixes = bus.subscribe(T.RADIO_FIX, on_fix, direct=True)
    dets = bus.subscribe(T.OPTICAL_DETECTION, on_detection, direct=True) if cfg.optical else None
    status.loops.append(loop)
    status.state = "running"
    last_status = kf.status
    last_optical = kf.optical_status
    t_next_status = 0.0
    while not stop.is_set():
        # between fixes: the prediction at publish_rate_hz, and the status clock
        if not loop.wait():
            continue
        with lock:
            t_now_ns = clock.time_ns()
            t_now = t_now_ns * 1e-9
            kf.predict_to(t_now)
            for ev in kf.drain_events():
                pub_event.put(_event_msg(ev, t_now_ns))
            if kf.has_state:
                pub_state.put(state_msg(kf.state_at(t_now), t_now_ns, False))
            if kf.status != last_status:
                log.info("track %s -> %s", last_status, kf.status)
                last_status = kf.status
            if kf.optical_status != last_optical:
                st_b = kf.state_at(t_now)
                log.info("optical %s -> %s (GPS bias estimate %s m)", last_optical,
                         kf.optical_status,
                         "n/a" if st_b is None else "(%.2f, %.2f, %.2f)" % tuple(st_b.bias_enu_m))
                last_optical = kf.optical_status
        status.counters.update(fixes_in=n["in"], fixes_accepted=n["accepted"],
                               fixes_rejected=n["rejected"], fixes_invalid=n["invalid"],
                               fixes_other_beacon=n["other_beacon"],
                               fixes_other_target=n["other_target"])
        status.info["track_status"] = kf.status
        if dets is not None:
            bc = kf.bearing_counters
            status.counters.update(detections_in=nb["in"], detections_not_found=nb["not_found"],
                                   bearings_fused=bc["fused"], bearings_rejected=bc["rejected"],
                                   bearings_gated=bc["mahalanobis"], bias_resets=bc["bias_resets"])
            status.info["optical_status"] = kf.optical_status
        status.info["target"] = target.label
        t_mono = clock.now()
        if t_mono >= t_next_status:
            t_next_status = t_mono + 0.2
            with lock:
                fresh.report(status, t_mono)
    fixes.undeclare()
    if dets is not None:
        dets.undeclare()


SPEC = ServiceSpec(name="estimator", config_cls=EstimatorConfig, run=run, doc=__doc__,
                   shared_sections=("site", "mount"))
