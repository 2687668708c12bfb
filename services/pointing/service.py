"""Pointing service: the track -> gimbal setpoints (lead + mount model + CDF).

Subscribes:
    track/state        TrackState      each sample gives a setpoint at once
    gimbal/feedback    GimbalFeedback  measured shaft angles (start position,
                                       azimuth unwrap reference): the latest
                                       value, asked for every feedback_poll_s
                                       (a get answered by the gimbal service),
                                       not every 200 Hz frame
    pointing/manual    ManualRequest   operator takeover (point / jog) and hand-back
                                       (common/pointing/manual.py)
Publishes:
    pointing/setpoint  GimbalSetpoint  on every new track sample and at rate_hz
                                       (>= 200 Hz): unwrapped shaft angles, rates,
                                       lead point, slant range, mode, and the
                                       track sample it came from (provenance);
                                       the latest one also on request (zoom)
    svc/<host>/<instance>/status, .../params

The core is common/pointing/law.py (PointingLaw): lead = pos + vel x latency_s
(0..1 s), direction from the gimbal pivot, the mount model, continuous
azimuth within the travel limits, elevation limits, the zenith rule, the
critically-damped setpoint filter (zeta = 1, wn 1..30 rad/s). When no
track sample newer than staleness_s is held (the freshness monitor's verdict
on track/state's sample age, common/freshness.py; shown in the status as
"in track/state"), or the track is lost and
its last fix is older than follow_lost_s, it holds the last setpoint and
says so (mode "hold-...", reason). A held setpoint carries track_seq = -1:
no command is derived from stale data. A lost track whose last fix is at
most follow_lost_s old is followed along the estimator's prediction (fresh
samples of a prediction, not stale data): mode "predicting", the reason
says how old the last fix is, and `sigma_rad` (the position uncertainty
seen from the pivot) grows so the zoom backs off. When the track returns
(after a hold, a followed prediction or a coast longer than
reacquire_coast_s) the setpoint filter is re-seeded at the target (note
"reacquired"): the gimbal gate slews there at its limits.
Lost-link behaviour (common/pointing/scan.py, `scan.mode`): "hold" (the
default) holds; "scan" holds for scan.timeout_s, then follows the predicted
path and then a pattern around the last known position (mode "scan", with
a reason), and hands back to the track without a jump as soon as it
returns. Scan setpoints carry track_seq = -1 as well. Every hold holds
where the gimbal was last sent (after a manual release or a scan too).
Unwinds (common/pointing/unwind.py): when the travel limit forces the
azimuth one turn back, every setpoint until the output has caught up
carries `unwinding = true`, the note `az_unwind` and the reason; the status
says so (info `unwinding`, counter `unwinds`, info `unwind_time_s`) and the
log has one line at the start and one at the end.

Config ([pointing] table, plus the shared [mount] and [travel] tables the
gimbal service reads too):
    rate_hz = 200
    feedback_poll_s = 0.1   how often the latest gimbal feedback is asked for
    law = {...}       PointingParams (latency_s, wn_rad_s, staleness_s, ...)
    mount = {...}     MountParams (az_offset_rad, el_offset_rad, tilt_*, signs, scales)
    travel = {...}    TravelLimits (el_min_rad, el_max_rad, az_min_rad, az_max_rad)
    scan = {...}      ScanParams (mode = "hold" | "scan", timeout_s, predict_s, pattern, ...)
Live parameters: every law field, mount.<field>, travel.<field>, scan.<field>.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

from common import messages as M
from common import topics as T
from common.bus import Bus
from common.freshness import FreshnessMonitor
from common.params import declared, param
from common.pointing.law import (PointingLaw, PointingParams, Setpoint,
                                 new_track_sample)
from common.pointing.manual import ManualOverride
from common.pointing.unwind import UNWIND_NOTE, UnwindWatch
from common.pointing.scan import LostLinkScan, ScanParams
from common.pointing.mount import (MountModel,
                                   MountParams, TravelLimits)
from common.runtime import PacedLoop, ServiceContext, ServiceSpec

log = logging.getLogger("pointing")


@declared
@dataclass
class PointingConfig:
    rate_hz: float = param(T.POINTING_SETPOINT.rate_hz, 50.0, 2000.0, "Hz",
                           "setpoint rate between track samples (default: the registry's)")
    feedback_poll_s: float = param(0.1, 0.005, 5.0, "s",
                                   "how often the measured gimbal position is asked for")
    law: PointingParams = field(default_factory=PointingParams)
    mount: MountParams = field(default_factory=MountParams)
    travel: TravelLimits = field(default_factory=TravelLimits)
    scan: ScanParams = field(default_factory=ScanParams)



_new = object.__new__


def setpoint_msg(sp, t_ns: int, provenance: dict) -> M.GimbalSetpoint:
    """The pointing/setpoint message of a law setpoint. Its slots are filled in
    place (no keyword __init__: one function less per track sample on the
    chain's path; tests/test_chain_messages.py checks it is the message the
    keyword constructor builds, every field)."""
    holding = sp.holding or sp.mode.startswith("manual") or sp.mode == "scan"
    src = None if holding else provenance.get(sp.track_seq)
    m = _new(M.GimbalSetpoint)
    m.seq = 0
    m.t_sample_ns = t_ns
    m.t_pub_ns = 0
    m.el_shaft_rad = sp.el_shaft_rad
    m.az_shaft_rad = sp.az_shaft_rad
    m.el_rate_rad_s = sp.el_rate_rad_s
    m.az_rate_rad_s = sp.az_rate_rad_s
    lead = sp.lead_enu_m
    m.lead_enu_m = tuple(lead) if lead else (math.nan,) * 3
    rng = sp.slant_range_m
    m.slant_range_m = rng if math.isfinite(rng) else math.nan
    m.mode = sp.mode
    m.reason = sp.reason
    lt = sp.lead_time_s
    m.latency_s = lt if math.isfinite(lt) else 0.0
    if src:
        m.track_seq = sp.track_seq
        m.track_t_sample_ns = src[0]
        m.fix_t_rx_ns = src[1]
    else:
        m.track_seq = -1
        m.track_t_sample_ns = 0
        m.fix_t_rx_ns = 0
    notes = sp.notes
    m.unwinding = UNWIND_NOTE in notes
    m.notes = ",".join(notes)
    m.sigma_rad = math.nan if holding else sp.sigma_rad
    return m


def pos_sigma_m(cov_m) -> float:
    """The larger horizontal (east, north) position 1-sigma of a TrackState's 6x6
    covariance (NaN if absent): TrackSample.pos_sigma_m."""
    if len(cov_m) != 36:
        return math.nan
    v = max(cov_m[0], cov_m[7])
    return math.sqrt(v) if v >= 0.0 else math.nan


def placeholder_setpoint(t_s: float, el_rad: float, az_rad: float, reason: str) -> Setpoint:
    """A hold at (el, az) for when the law has no setpoint yet (no track ever):
    what manual pointing replaces, and where a jog starts from."""
    nan = math.nan
    return Setpoint(t_s, el_rad, az_rad, 0.0, 0.0, (nan, nan, nan), nan, "hold-no-track", reason, (),
                    -1, nan, el_rad, az_rad, 0.0)


def run(cfg: PointingConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    status = ctx.status
    clock = ctx.clock
    law = PointingLaw(cfg.law, MountModel(cfg.mount), cfg.travel)
    manual = ManualOverride(cfg.travel, MountModel(cfg.mount))
    scan = LostLinkScan(cfg.scan, MountModel(cfg.mount), cfg.travel,
                        (cfg.law.pivot_e_m, cfg.law.pivot_n_m, cfg.law.pivot_u_m))
    lock = ctx.params.lock
    current = {"law": cfg.law, "mount": cfg.mount, "travel": cfg.travel, "scan": cfg.scan}

    # arrivals of the inputs, judged by the registry's limits, and the track
    # samples' own age, judged against staleness_s: the law's staleness verdict
    fresh = FreshnessMonitor([T.TRACK_STATE], t_start_s=clock.now(),
                             sample_age_limits={T.TRACK_STATE.name: cfg.law.staleness_s})

    def set_law(p):
        current["law"] = p
        law.set_params(p)
        fresh.set_sample_age_limit(T.TRACK_STATE, p.staleness_s)
        scan.set_pivot((p.pivot_e_m, p.pivot_n_m, p.pivot_u_m))

    def set_mount(p):
        current["mount"] = p
        law.set_mount(MountModel(p))
        manual.set_mount(MountModel(p))
        scan.set_mount(MountModel(p))

    def set_travel(p):
        current["travel"] = p
        law.set_limits(p)
        manual.set_limits(p)
        scan.set_limits(p)

    def set_scan(p):
        current["scan"] = p
        scan.set_params(p)

    ctx.params.add_table(PointingParams, lambda: current["law"], set_law)
    ctx.params.add_table(MountParams, lambda: current["mount"], set_mount, "mount.")
    ctx.params.add_table(TravelLimits, lambda: current["travel"], set_travel, "travel.")
    ctx.params.add_table(ScanParams, lambda: current["scan"], set_scan, "scan.")
    ctx.params.load_saved()
    ctx.params.serve()

    # the measured position matters only before the first target: a recent
    # value, asked for at 10 Hz, not every 200 Hz feedback frame
    feedback = bus.latest_reader(T.GIMBAL_FEEDBACK, cfg.feedback_poll_s, clock=clock)
    wake = threading.Event()
    manual_reqs = bus.subscribe(T.POINTING_MANUAL, queue_len=64, wake=wake)
    pub = bus.publisher(T.POINTING_SETPOINT)
    loop = PacedLoop(cfg.rate_hz, wake=wake, stop=stop, clock=clock)
    status.loops.append(loop)
    status.state = "running"
    provenance: OrderedDict[int, tuple[int, int]] = OrderedDict()
    st = {"last_mode": "", "last_phase": "idle", "last_pub": None, "n_tracks": 0}
    unwind = UnwindWatch()

    def emit(sp, t_now: float, t_now_ns: int) -> None:
        """Unwind marking, lost-link scan, then manual override, then publish (under the lock)."""
        sp = unwind.apply(sp, t_now)
        for line in unwind.drain_events():
            log.log(logging.WARNING if line.startswith("unwinding") else logging.INFO, "%s", line)
        external = manual.active or manual.release_pending
        if not external:
            sp = scan.apply(sp, t_now, law)
        sp = manual.apply(sp, t_now, law)
        scan.note_output(sp, t_now, external=external)
        pub.put(setpoint_msg(sp, t_now_ns, provenance))
        loop.note_output()
        st["last_pub"] = sp
        if sp.mode != st["last_mode"]:
            log.info("mode %s%s", sp.mode, f": {sp.reason}" if sp.reason else "")
            st["last_mode"] = sp.mode
        if scan.phase != st["last_phase"]:
            if scan.phase != "idle" or st["last_phase"] not in ("idle", "waiting"):
                log.warning("lost link: %s -> %s%s", st["last_phase"], scan.phase,
                            f" ({scan.reason})" if scan.reason else "")
            st["last_phase"] = scan.phase

    def on_track(ts: M.TrackState, _key: str) -> None:
        """Each track sample gives a setpoint at once (on the bus's thread)."""
        with lock:
            t_now_ns = clock.time_ns()
            t_now = t_now_ns * 1e-9
            st["n_tracks"] += 1
            t_sample = ts.t_sample_ns * 1e-9
            fresh.seen(T.TRACK_STATE, clock.now(), t_sample_s=t_sample)
            provenance[ts.seq] = (ts.t_sample_ns, ts.fix_t_rx_ns)
            while len(provenance) > 64:
                provenance.popitem(last=False)
            sample = new_track_sample(ts.seq, t_sample, ts.pos_enu_m, ts.vel_enu_mps,
                                      ts.status, ts.fix_age_s, pos_sigma_m(ts.cov_m))
            scan.on_track(sample)
            sp = law.on_track(sample, t_now, fresh.sample_verdict(T.TRACK_STATE, t_now))
            if sp is not None:
                emit(sp, t_now, t_now_ns)

    tracks = bus.subscribe(T.TRACK_STATE, on_track, direct=True)
    t_next_status = 0.0
    while not stop.is_set():
        ticked = loop.wait()
        feedback.poll()
        fb = feedback.latest
        with lock:
            t_now_ns = clock.time_ns()
            t_now = t_now_ns * 1e-9
            if fb is not None:
                law.set_measured_position(fb.el_shaft_rad, fb.az_shaft_rad)
            reqs = manual_reqs.drain()
            for req in reqs:
                # jog / nearest azimuth from where the gimbal was last sent (a scan
                # or a hold may have moved it away from the law's own setpoint)
                ref = st["last_pub"] or law.last_setpoint
                if ref is None and fb is not None:
                    ref = placeholder_setpoint(t_now, fb.el_shaft_rad, fb.az_shaft_rad, "gimbal feedback")
                msg = manual.request(req, t_now, ref)
                log.warning("manual pointing: %s", msg)
            if ticked or reqs:
                sp = law.tick(t_now, fresh.sample_verdict(T.TRACK_STATE, t_now))
                if sp is None and (manual.active or manual.release_pending):
                    # no track yet (alignment before the beacon flies): manual pointing still works
                    sp = placeholder_setpoint(t_now, manual.el_shaft_rad, manual.az_shaft_rad,
                                              "no track sample yet")
                if sp is not None:
                    emit(sp, t_now, t_now_ns)
            last_mode = st["last_mode"]
        if clock.now() < t_next_status:
            continue
        t_mono = clock.now()
        t_next_status = t_mono + 0.2
        with lock:
            fresh.report(status, t_mono, t_sample_now_s=clock.time_ns() * 1e-9)
        status.counters.update(track_samples=st["n_tracks"], scans=scan.scans, unwinds=unwind.count,
                               reacquisitions=law.reacquisitions)
        status.info.update(mode=last_mode or law.mode, reason=scan.reason if scan.active else law.reason,
                           latency_s=current["law"].latency_s, wn_rad_s=current["law"].wn_rad_s,
                           lost_link=current["scan"].mode, scan_phase=scan.phase,
                           manual=manual.by if manual.active else "",
                           unwinding=unwind.reason if unwind.active else "",
                           unwind_time_s=round(unwind.total_s(clock.time_ns() * 1e-9), 2))
        status.problem("hold", law.reason if last_mode.startswith("hold") and last_mode != "hold-no-track"
                       else None)
        status.problem("scan", f"lost link: scanning ({scan.phase})" if last_mode == "scan" else None)
        status.problem("manual", f"manual pointing by {manual.by}" if manual.active else None)
    tracks.undeclare()


SPEC = ServiceSpec(name="pointing", config_cls=PointingConfig, run=run, doc=__doc__,
                   shared_sections=("mount", "travel"))
