"""The fast path: the real cores composed in one process, in simulated time.

    truth ─▶ GPS errors ─▶ frame encode ─▶ link model ─▶ paced serial ─▶ ingest core (decode,
    (trajectory)  (GpsErrorModel)  (v1 / v2)     (RadioLink)     (SerialPacer)  arrival stamps)
      ─▶ FixConverter (WGS-84 or the original's flat earth) ─▶ TrackFilter (fused on each fix,
         predicted and published at 100 Hz) ─▶ PointingLaw (200 Hz + each track sample)
      ─▶ SafetyGate (slew limits) ─▶ GimbalPlant (true shaft angles)        ─▶ score vs truth
      ─▶ ZoomScheduler (50 Hz, the setpoint's slant range) ─▶ ZoomCamera (FOV)

The beacon side is the beacon simulator's own frame generator
(common/models/beacon_frames.py `BeaconSim`, the same bytes `tracker sim` writes to
its pty), so the fast and the real path see the same frames. Every stage
is the core the services run; this module only schedules them, the way
the services' loops do:

- ingest stamps a frame when its last byte has left the serial line
  (arrival + paced wire time); the estimator handles each fix at once:
  `update_fix`, then publishes `state_at(now)`; it also publishes a
  prediction every 10 ms;
- pointing runs `on_track` on each published sample, else `tick`, on a
  200 Hz clock; the gimbal gate takes each setpoint and ticks; the
  command reaches the plant one 200 Hz tick later (the gimbal simulator
  reads its port on its own 200 Hz loop);
- the zoom scheduler runs at the zoom service's 50 Hz with the latest
  setpoint's slant range (and, as the zoom service does, its sigma_rad as a
  ceiling: common/zoom.py uncertainty_ceiling_pos; not for the original's
  configurations); a command reaches the camera model 10 ms later
  (9 VISCA bytes at 9600 baud).

The gimbal plant does not feed back into the commands (the gate starts from
the measured position once, the law uses feedback only before its first
target), so one command stream is run through both plant fits.

Time: the station clock is float seconds since the scenario start; the
frames carry GPS time of T0_UNIX_NS + scenario time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from common.estimation.ekf import TrackFilter
from common.estimation.fixes import FixConverter
from common.models.camera_zoom import MAKI_ULTRA_20X, ZoomCamera, fov_for_position
from common.pointing.law import PointingLaw, TrackSample, unwrap_within
from common.pointing.mount import MountModel, TravelLimits
from common.pointing.safety_gate import SafetyGate
from common.radio import RadioIngestCore
from common.zoom import (DEFAULT_20X_FOV_TABLE, ZoomScheduler, ZoomSchedulerParams,
                         apparent_size_anchor_table, uncertainty_ceiling_pos)

from bench.tracking.configs import FlatEarthSite, TrackerConfig

T0_UNIX_NS = 1_780_000_000 * 10**9       # 2026-05-28T20:26:40Z: GPS time of scenario t = 0
T0_S = T0_UNIX_NS * 1e-9
TICK_HZ = 200.0                          # pointing, gimbal gate and gimbal simulator loops
ESTIMATOR_EVERY = 2                      # estimator publishes every 2nd tick (100 Hz)
ZOOM_EVERY = 4                           # zoom service loop every 4th tick (50 Hz)
PLANT_DELAY_TICKS = 1                    # command -> plant: the simulator's next loop
VISCA_DELAY_S = 0.010                    # 9 bytes at 9600 baud
TARGET_SPAN_M = 2.0                      # the apparent-size rule: a 2 m aircraft ...
FRAME_FRACTION = 0.1                     # ... spans a tenth of the horizontal FOV
BAUD = 230400


def zoom_params() -> ZoomSchedulerParams:
    """The zoom table of every scenario and configuration: the apparent-size rule
    (a 2 m target spans a tenth of the horizontal FOV) on the camera's FOV table,
    the zoom service's own default. Fixed, so in-frame time cannot be bought
    with a wide lens."""
    table = apparent_size_anchor_table(DEFAULT_20X_FOV_TABLE, target_span_m=TARGET_SPAN_M,
                                       frame_fraction=FRAME_FRACTION)
    return ZoomSchedulerParams(anchors=table.as_pairs())


def with_seed_fit(sc, seed: int | None = None, fit: str | None = None, version: int | None = None):
    """The scenario with another seed, gimbal fit and/or frame version."""
    kw = {}
    if seed is not None:
        kw["seed"] = int(seed)
    if fit is not None:
        kw["gimbal"] = replace(sc.gimbal, fit=fit)
    if version is not None:
        fr = {"version": int(version)}
        if int(version) == 2 and sc.frames.firmware == "original":
            fr["firmware"] = "ours"     # v2 frames are our beacon's firmware
        kw["frames"] = replace(sc.frames, **fr)
    return replace(sc, **kw) if kw else sc


# -- beacon -> link -> ingest -----------------------------------------------------------


class _GeodeticMemo:
    """Proxy for the beacon simulator's site: memoises enu_to_geodetic per
    position (attitude frames repeat the fix: same input, same output)."""

    def __init__(self, site):
        self._site = site
        self._memo: dict = {}

    def enu_to_geodetic(self, enu):
        key = np.asarray(enu, dtype=float).tobytes()
        r = self._memo.get(key)
        if r is None:
            r = self._site.enu_to_geodetic(enu)
            if len(self._memo) > 4:
                self._memo.clear()
            self._memo[key] = r
        return r

    def __getattr__(self, name):
        return getattr(self._site, name)


class _AttitudeTable:
    """Proxy for the trajectory: attitude_quat at the frame times from one
    vectorised evaluation (the same function, evaluated in bulk)."""

    def __init__(self, traj, t_frames):
        self._traj = traj
        q = np.asarray(traj.attitude_quat(np.asarray(t_frames, dtype=float)), dtype=float)
        self._q = {float(t): q[i] for i, t in enumerate(t_frames)}

    def attitude_quat(self, t):
        q = self._q.get(float(t))
        return q if q is not None else self._traj.attitude_quat(t)

    def __getattr__(self, name):
        return getattr(self._traj, name)


@dataclass
class FixStream:
    """What ingest published for one scenario, seed and frame version:
    BeaconFix messages with their arrival times (station clock, s)."""

    version: int
    t_rx_s: list
    fixes: list
    frames_sent: int
    link_stats: dict
    decoder: dict


def beacon_stream(sc, version: int) -> FixStream:
    """Run the beacon simulator's frame generator and link, the serial pacing and
    the ingest core over the whole scenario."""
    from common.models.beacon_frames import BeaconSim  # the simulator's own (pure) frame generator

    scv = with_seed_fit(sc, version=version)
    sim = BeaconSim(scv, T0_UNIX_NS, BAUD)
    n_frames = int(np.searchsorted(sim.frames_t, scv.duration_s, side="right"))
    sim.site = _GeodeticMemo(sim.site)
    sim.traj = _AttitudeTable(sim.traj, sim.frames_t[:n_frames])
    sim.advance(scv.duration_s)
    chunks = sim.due(math.inf)
    core = RadioIngestCore()
    t_rx, fixes = [], []
    for t_end, data in chunks:
        t_ns = T0_UNIX_NS + int(round(t_end * 1e9))
        out = core.feed(t_ns, data)
        for m in out.fixes:
            t_rx.append(t_end)
            fixes.append(m)
    d = core.decoder
    return FixStream(version, t_rx, fixes, sim.frames_sent, dict(vars(sim.link.stats)),
                     {"frames_ok": d.frames_ok, "crc_errors": d.crc_errors,
                      "duplicates_dropped": core.duplicates_dropped})


def mavlink_stream(sc, rate_hz: float) -> FixStream:
    """The MAVLink simulator's messages (common/models/mavlink_traffic.py `MavlinkSim`: two
    vehicles on one 57600-baud telemetry radio through the scenario's link
    model) decoded by the ingest core; the fixes of the followed vehicle
    (system [source] system_id), selected as the estimator selects them."""
    from common.codec.mavlink_source import MavlinkIngestCore
    from common.estimation.target import TargetSelector
    from common.models.mavlink_traffic import MavlinkSim

    scm = replace(sc, source=replace(sc.source, kind="mavlink", rate_hz=float(rate_hz)))
    sim = MavlinkSim(scm, T0_UNIX_NS)
    sim.advance(scm.duration_s)
    core = MavlinkIngestCore()
    sel = TargetSelector("mavlink", str(scm.source.system_id))
    t_rx, fixes = [], []
    for t_end, data in sim.due(math.inf):
        out = core.feed(T0_UNIX_NS + int(round(t_end * 1e9)), data)
        for m in out.fixes:
            if sel.matches(m.source, m.target_id):
                t_rx.append(t_end)
                fixes.append(m)
    return FixStream(0, t_rx, fixes, sim.sent, dict(vars(sim.link.stats)),
                     {"frames_ok": core.messages_ok, "crc_errors": core.crc_errors,
                      "lost": core.lost_total})


def source_stream(sc, cfg) -> FixStream:
    """The fix stream a configuration follows: the beacon's frames of its
    version, or another source at its rate."""
    if cfg.source == "mavlink":
        return mavlink_stream(sc, cfg.source_rate_hz or 5.0)
    if cfg.source == "adsb":
        return adsb_stream(sc, cfg.source_rate_hz or 1.0)
    return beacon_stream(sc, cfg.frames_version or sc.frames.version)


def stream_key(sc, cfg) -> tuple:
    if cfg.source == "mrs":
        return ("mrs", cfg.frames_version or sc.frames.version)
    return (cfg.source, cfg.source_rate_hz)


def adsb_stream(sc, rate_hz: float) -> FixStream:
    """The ADS-B simulator's Beast stream decoded by the ingest core; the
    followed aircraft's fixes (see services/sim/adsb.py)."""
    from bench.tracking.adsb_stream import adsb_fix_stream
    return adsb_fix_stream(sc, rate_hz, T0_UNIX_NS, FixStream)


# -- the ground chain ----------------------------------------------------------------------


@dataclass
class ChainResult:
    """Per 200 Hz tick: what the gimbal service wrote (cmd_*), the setpoint's
    CDF input (target_*), the camera's zoom position; and counters."""

    t_s: np.ndarray
    cmd_el_rad: np.ndarray
    cmd_az_rad: np.ndarray
    zoom_pos: np.ndarray
    counters: dict


def n_ticks(sc) -> int:
    return int(math.floor(sc.duration_s * TICK_HZ + 1e-9))


def run_chain(sc, cfg: TrackerConfig, stream: FixStream | None, truth_pos=None,
              el0_rad: float = 0.0, az0_rad: float = 0.0,
              estimate_from: tuple | None = None) -> ChainResult:
    """The estimator, pointing, gimbal-gate and zoom loops over the scenario.

    For a "gimbal_floor" configuration there is no estimator: the setpoint is
    the true target direction (truth_pos per tick, ENU m) and the zoom uses the
    true slant range.

    estimate_from = (t_switch_s, other_stream): a diagnostic (the outage
    benchmark's "law + plant" figure): a second estimator runs on
    other_stream alongside, and from t_switch_s on pointing is fed from it
    instead (stream's later fixes are dropped): e.g. after an outage, the
    estimate of the run without it, to separate what the estimate costs from
    what the pointing law and the plant cost."""
    n = n_ticks(sc)
    dt = 1.0 / TICK_HZ
    t_ticks = np.arange(n) * dt
    mount = MountModel()
    limits = TravelLimits()
    gate = SafetyGate(cfg.safety, limits)
    out = _Downstream(n, gate, el0_rad, az0_rad, cfg.zoom_uncertainty)
    last_range = math.nan
    last_sigma = math.nan
    last_mode = ""
    counters = {"fixes_in": 0, "fixes_invalid": 0, "fixes_accepted": 0, "fixes_rejected": 0}

    if cfg.kind == "gimbal_floor":
        prev_az = az0_rad
        for k in range(n):
            t = k * dt
            p = truth_pos[k]
            el_t, az_p = mount.direction_to_shafts(p)
            az_t, _, _ = unwrap_within(az_p, prev_az, mount.az_period_rad, limits.az_min_rad,
                                       limits.az_max_rad)
            prev_az = az_t
            gate.on_setpoint(t, _Direct(limits.clamp_el(el_t), az_t))
            out.end_tick(k, t, float(math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])))
        return ChainResult(t_ticks, out.cmd_el, out.cmd_az, out.zpos, counters)

    site = sc.site_obj if cfg.geometry == "wgs84" else FlatEarthSite(sc.site_obj)
    conv = FixConverter(site, cfg.v1_latency_s)
    kf = TrackFilter(cfg.estimator)
    if estimate_from is not None:
        t_switch, other = estimate_from
        kf_other = TrackFilter(cfg.estimator)
        conv_other = FixConverter(site, cfg.v1_latency_s)
        t_rx_o, fixes_o, fo = other.t_rx_s, other.fixes, 0
    law = PointingLaw(cfg.pointing, mount, limits)
    law.set_measured_position(el0_rad, az0_rad)
    t_rx = stream.t_rx_s
    fixes = stream.fixes
    nf = len(fixes)
    fi = 0
    seq = 0
    from_state = TrackSample.from_track_state
    for k in range(n):
        t = k * dt
        if estimate_from is not None and kf is not kf_other:
            # the other estimator, fused on each of its fixes; from t_switch on it is the
            # one the loop below feeds and pointing follows (this stream's fixes dropped)
            if t >= t_switch:
                kf, conv, t_rx, fixes, fi, nf = kf_other, conv_other, t_rx_o, fixes_o, fo, len(fixes_o)
            while kf is not kf_other and fo < len(fixes_o) and t_rx_o[fo] <= t:
                tf, m = t_rx_o[fo], fixes_o[fo]
                fo += 1
                if m.fix_valid:
                    st_o = kf_other.state_at(tf) if kf_other.has_state else None
                    fx = conv_other.convert(m, st_o.pos_enu_m[2] if st_o is not None else None)
                    kf_other.update_fix(replace(fx, t_sample_s=fx.t_sample_s - T0_S), tf)
        # fixes that arrived since the last tick: the estimator wakes on each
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
            fix = replace(fix, t_sample_s=fix.t_sample_s - T0_S)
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
        # the 200 Hz tick: a published prediction every 10 ms, else a plain tick
        if k % ESTIMATOR_EVERY == 0 and kf.has_state:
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
        out.end_tick(k, t, last_range, last_sigma, last_mode)
    counters.update(kf.counters)
    return ChainResult(t_ticks, out.cmd_el, out.cmd_az, out.zpos, counters)


class _Downstream:
    """What follows the setpoint, the same for both loops above: the gimbal
    gate (fed the start position until its first command) and the zoom
    scheduler driving the simulated camera; records the commands and the
    zoom position per tick."""

    def __init__(self, n: int, gate: SafetyGate, el0_rad: float, az0_rad: float,
                 zoom_uncertainty: bool = True):
        self.gate = gate
        self.zoom_uncertainty = zoom_uncertainty
        self.zoom = ZoomScheduler(zoom_params())
        self.cam = ZoomCamera(MAKI_ULTRA_20X, position=0, t_s=0.0)
        self.zoom.reset(0, 0.0)
        self.el0_rad, self.az0_rad = el0_rad, az0_rad
        gate.on_feedback(0.0, el0_rad, az0_rad)
        self.cmd_el = np.empty(n)
        self.cmd_az = np.empty(n)
        self.zpos = np.empty(n)
        self.cur = (el0_rad, az0_rad)
        self.started = False

    def gate_tick(self, t: float) -> None:
        c = self.gate.tick(t)
        if c is not None:
            self.cur = (c.el_rad, c.az_rad)
            self.started = True

    def end_tick(self, k: int, t: float, range_m: float, sigma_rad: float = math.nan,
                 mode: str = "") -> None:
        """The tick's gate output and zoom step (range_m: the slant range now;
        sigma_rad, mode: the setpoint's track uncertainty and mode, the zoom's ceiling)."""
        if not self.started:
            self.gate.on_feedback(t, self.el0_rad, self.az0_rad)
        self.gate_tick(t)
        self.cmd_el[k], self.cmd_az[k] = self.cur
        if k % ZOOM_EVERY == 0:
            ceiling = (uncertainty_ceiling_pos(DEFAULT_20X_FOV_TABLE, sigma_rad, range_m, TARGET_SPAN_M,
                                               mode=mode)
                       if self.zoom_uncertainty else None)
            d = self.zoom.update(t, range_m, None, ceiling)
            if d.send:
                self.cam.command(t + VISCA_DELAY_S, d.target_pos)
        self.zpos[k] = self.cam.position_at(t)


class _Direct:
    """A setpoint straight at the true target (the gimbal floor)."""

    __slots__ = ("el_shaft_rad", "az_shaft_rad")

    def __init__(self, el, az):
        self.el_shaft_rad = el
        self.az_shaft_rad = az


# -- the plant -------------------------------------------------------------------------------


def run_plant(sc, fit: str, chain: ChainResult, el0_rad: float = 0.0, az0_rad: float = 0.0):
    """True shaft angles (el, az) at each tick for the command stream, one fit."""
    plant = with_seed_fit(sc, fit=fit).make_gimbal_plant(el0_rad, az0_rad)
    d = PLANT_DELAY_TICKS
    ce = np.concatenate([np.full(d, el0_rad), chain.cmd_el_rad[:-d]]) if d else chain.cmd_el_rad
    ca = np.concatenate([np.full(d, az0_rad), chain.cmd_az_rad[:-d]]) if d else chain.cmd_az_rad
    tr = plant.simulate(chain.t_s, ce, ca)
    return tr.el_rad, tr.az_rad


def hfov_rad(zoom_pos: np.ndarray) -> np.ndarray:
    """The camera model's horizontal FOV at its zoom positions."""
    return np.asarray(fov_for_position(zoom_pos, MAKI_ULTRA_20X))


def ideal_hfov_rad(slant_range_m: np.ndarray) -> np.ndarray:
    """The camera FOV the zoom table asks for at each true slant range (no
    scheduler smoothing or rate limits): the floor's FOV."""
    table = zoom_params().anchor_table()
    z = np.array([table.zoom_for_range(float(r)) for r in np.asarray(slant_range_m)])
    return hfov_rad(z)


def truth_at(sc, t_s: np.ndarray):
    s = sc.make_trajectory().state(t_s)
    return np.asarray(s.pos_enu_m), np.asarray(s.vel_enu_mps)


def gps_bias_at(sc, t_s: np.ndarray) -> np.ndarray:
    """The GPS bias (the slowly varying part of the error, HDOP-scaled) of the
    newest fix epoch at each time, ENU m."""
    gps = sc.make_gps()
    k = np.floor(t_s * gps.cfg.rate_hz + 1e-9).astype(int)
    errs = gps.errors(int(k.max()) + 1)
    return errs.bias_enu_m[k]
