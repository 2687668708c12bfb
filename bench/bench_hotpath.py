"""The chain's per-sample work, in-process: what each service does between
receiving a sample and publishing the next one (issue #21: the chain's own
work over the bare zenoh-python floor, `tracker bench latency --mode chain`).

One deterministic flight (a target 40 m east of the site flying north at
20 m/s, v2 beacon frames at --rate-hz of simulated time) goes through the
services' own code paths in this process, stage by stage, with the real
cores, the real message encode and decode and real bus publishers (a Zenoh
peer session of its own, no subscribers: a put costs what Zenoh's put costs
when nothing matches):

    ingest     RadioIngestCore.feed(frame) -> radio/fix put (then radio/raw, radio/attitude)
    estimator  BeaconFix decode -> FixConverter -> FusedTracker.update_fix / state_at
               -> state_msg -> track/state put (then the track/event)
    pointing   TrackState decode -> freshness, provenance, TrackSample -> PointingLaw.on_track
               -> unwind / scan / manual -> setpoint_msg -> pointing/setpoint put
    gimbal     GimbalSetpoint decode -> SafetyGate on_setpoint + tick -> the E/A line
               written to a real pty -> GimbalCommand -> gimbal/command put

Each stage is split where the latency bench's hops are split (a message's
t_pub_ns is stamped inside put, before its encode): "to put" is the part of
a hop before the stamp (the decode of the input, the service's own work,
the message build), "encode+put" the encode and Zenoh put after it (counted
in the next hop), "after" what follows the hop's publish (other messages,
bookkeeping), off the chain's path. Figures are per sample: CPU time of
this thread (time.thread_time_ns) and wall time (perf_counter_ns), the
median and p90 over the samples, the median over the passes. The samples
are paced in real time at --rate-hz (the services see one every 20 ms at
50 Hz, with cold caches: a tight loop flatters them); --tight runs them
back to back. Each stage takes its input as a real Zenoh sample (the bytes
the previous stage put, re-put untimed on a key of its own) through the bus
layer's receive path, TypedSubscriber._on_sample, into the mirrored callback.

The services' callbacks are closures in their run(); this mirrors them
line by line with the same module functions (state_msg, setpoint_msg, the
cores), so a change to a callback must be mirrored here.

After the warm-up pass the start-up heap is frozen as the services' runtime
does (--gc-as-is: not), and the cyclic GC's collections during the timed
passes are counted and timed.

Run: tracker bench hotpath [--samples 1000] [--rate-hz 50] [--repeat 3] [--tight] [--gc-as-is]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import statistics
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import replace

from bench.machine import machine_line
from common import messages as M
from common import topics as T
from common.bus import Bus, BusConfig, TypedSubscriber, open_session
from common.codec.beacon import encode_v2
from common.codec.gimbal_link import encode_feedback_v1
from common.estimation.fixes import FixConverter
from common.estimation.fusion import FusedTracker
from common.estimation.target import TargetSelector
from common.freshness import FreshnessMonitor
from common.geodesy import Site
from common.pointing.law import PointingLaw, new_track_sample
from common.pointing.manual import ManualOverride
from common.pointing.mount import MountModel
from common.pointing.safety_gate import SafetyGate
from common.pointing.scan import LostLinkScan
from common.pointing.unwind import UnwindWatch
from common.runtime import freeze_startup_heap
from common.serialport import SerialLink, make_pty_pair
from services.estimator.service import EstimatorConfig, _event_msg, state_msg
from services.gimbal.backend import make_backend
from services.gimbal.service import GimbalConfig, command_msg
from services.ingest.service import IngestConfig, make_source
from services.pointing.service import PointingConfig, pos_sigma_m, setpoint_msg

SITE = Site(47.0, 8.0, 500.0)
T0_NS = 1_800_000_000_000_000_000        # simulated station time of the first frame
LINK_NS = 30_000_000                     # the frame's fix is 30 ms old when it arrives
STAGES = ("ingest", "estimator", "pointing", "gimbal")
PARTS = ("to put", "encode+put", "after")


def frames(n: int, rate_hz: float) -> list[tuple[int, bytes]]:
    """(t_rx_ns, v2 frame) of a target 40 m east flying north at 20 m/s."""
    from common import gpstime
    out = []
    for i in range(n):
        t_rx = T0_NS + int(i * 1e9 / rate_hz)
        t_fix = t_rx - LINK_NS
        itow = gpstime.gps_ns_to_itow_ms(gpstime.unix_ns_to_gps_ns(t_fix))
        north_m = 20.0 * (t_fix - T0_NS) * 1e-9
        out.append((t_rx, encode_v2(
            beacon_id=1, frame_id=i & 0xFFFF, timestamp_ms=int((t_fix - T0_NS) * 1e-6) & 0xFFFFFFFF,
            itow_ms=itow, lat_deg=47.0 + north_m / 111_195.0, lon_deg=8.0 + 40.0 / 75_840.0,
            alt_hae_m=600.0, alt_msl_m=552.0, vel_ned_mps=(20.0, 0.0, 0.0))))
    return out


class _Timer:
    """CPU (this thread) and wall ns of consecutive parts of one sample."""

    __slots__ = ("c", "w", "rows")

    def __init__(self):
        self.rows: dict[tuple[str, str], list[tuple[int, int]]] = {}

    def start(self) -> None:
        self.c, self.w = time.thread_time_ns(), time.perf_counter_ns()

    def mark(self, stage: str, part: str) -> None:
        c, w = time.thread_time_ns(), time.perf_counter_ns()
        self.rows.setdefault((stage, part), []).append((c - self.c, w - self.w))
        self.c, self.w = c, w


def run_once(n: int, rate_hz: float, pace: bool, bus: Bus) -> dict:
    """One pass of n samples through the four stages; {(stage, part): [(cpu, wall) ns]}."""
    tm = _Timer()
    # -- ingest (services/ingest/service.py run) --
    src = make_source(IngestConfig(port="/dev/null"))
    pub_fix = bus.publisher(T.RADIO_FIX, source="mrs")
    pub_raw = bus.publisher(T.RADIO_RAW, source="mrs")
    pub_att = bus.publisher(T.RADIO_ATTITUDE, source="mrs")
    # -- estimator (services/estimator/service.py run, on_fix) --
    ecfg = EstimatorConfig(site=SITE)
    kf = FusedTracker(ecfg.filter, ecfg.fusion)
    conv = FixConverter(ecfg.site, ecfg.v1_latency_s)
    target = TargetSelector(ecfg.target_source, ecfg.target_id, ecfg.beacon_id)
    efresh = FreshnessMonitor([(T.RADIO_FIX, target.source), (T.OPTICAL_DETECTION, None)], t_start_s=0.0)
    efresh.expect_source(T.RADIO_FIX, target.source)
    efresh.show_only(T.OPTICAL_DETECTION)
    pub_state = bus.publisher(T.TRACK_STATE)
    pub_event = bus.publisher(T.TRACK_EVENT)
    elock = threading.Lock()
    # -- pointing (services/pointing/service.py run, on_track, emit) --
    pcfg = PointingConfig()
    law = PointingLaw(pcfg.law, MountModel(pcfg.mount), pcfg.travel)
    manual = ManualOverride(pcfg.travel, MountModel(pcfg.mount))
    scan = LostLinkScan(pcfg.scan, MountModel(pcfg.mount), pcfg.travel,
                        (pcfg.law.pivot_e_m, pcfg.law.pivot_n_m, pcfg.law.pivot_u_m))
    pfresh = FreshnessMonitor([T.TRACK_STATE], t_start_s=0.0,
                              sample_age_limits={T.TRACK_STATE.name: pcfg.law.staleness_s})
    unwind = UnwindWatch()
    provenance: OrderedDict[int, tuple[int, int]] = OrderedDict()
    pub_sp = bus.publisher(T.POINTING_SETPOINT)
    plock = threading.Lock()
    law.set_measured_position(0.3, 0.4)
    # -- gimbal (services/gimbal/service.py run, step, write_command) --
    master, path = make_pty_pair()
    gcfg = GimbalConfig(port=path, armed=True)
    gate = SafetyGate(replace(gcfg.safety, start_armed=True), gcfg.travel)
    backend = make_backend(gcfg.firmware, gcfg.travel, margin_rad=gcfg.feedback_margin_rad)
    link = SerialLink(path, gcfg.baud, name="gimbal", read_timeout_s=0.05)
    gfresh = FreshnessMonitor([T.POINTING_SETPOINT], t_start_s=0.0)
    pub_cmd = bus.publisher(T.GIMBAL_COMMAND)
    glock = threading.Lock()
    backend.feed(encode_feedback_v1(1000, 0.3, 0.0, 0.4, 0.0))
    stop_drain = threading.Event()

    def drain():
        import select
        while not stop_drain.is_set():
            r, _, _ = select.select([master], [], [], 0.1)
            if r:
                try:
                    os.read(master, 65536)
                except OSError:
                    return
    th = threading.Thread(target=drain, daemon=True)
    th.start()
    # each stage takes its input as a real Zenoh sample through the bus layer's
    # receive path (TypedSubscriber._on_sample: payload, key, decode, sequence
    # check, then the service's callback, mirrored below): the payload the
    # previous stage put, re-put untimed on a key of its own and captured
    import zenoh
    captured: list = []
    side_key = f"{T.ROOT}/{bus.site}/bench/hotpath/side"
    side_sub = bus.session.declare_subscriber(
        side_key, zenoh.handlers.Callback(captured.append, indirect=False))
    side_pub = bus.session.declare_publisher(side_key)
    unused = f"{T.ROOT}/{bus.site}/bench/hotpath/unused"

    def sample_of(pub) -> object:
        captured.clear()
        side_pub.put(pub._latest_payload)      # the exact bytes the stage published
        return captured[-1]

    cur = {"t_rx": 0, "t_mono": 0.0, "out": None}

    def on_fix(m: M.BeaconFix, _key: str) -> None:        # services/estimator/service.py on_fix
        t_mono = cur["t_mono"]
        with elock:
            try:
                fuse_fix(m)
            finally:
                efresh.seen(T.RADIO_FIX, t_mono, source=m.source)

    def fuse_fix(m: M.BeaconFix) -> None:
        if not target.matches(m.source, m.target_id, m.target_name, m.beacon_id):
            return
        t_now_ns = cur["t_rx"] + 200_000
        if not m.fix_valid:
            return
        t_now = t_now_ns * 1e-9
        st_pred = kf.state_at(t_now) if conv.needs_predicted_up(m) and kf.has_state else None
        fix = conv.convert(m, st_pred.pos_enu_m[2] if st_pred else None)
        res = kf.update_fix(fix, t_now)
        if res.accepted:
            st = kf.state_at(t_now)
            if st is not None:
                msg = state_msg(st, t_now_ns, True)
                tm.mark("estimator", "to put")
                pub_state.put(msg)
                tm.mark("estimator", "encode+put")
                cur["out"] = msg
            pub_event.put(M.TrackEvent(
                t_sample_ns=int(fix.t_sample_s * 1e9), kind="fix_accepted",
                value=res.d2, threshold=kf.params.mahalanobis_d2_max, status=kf.status,
                fix_seq=m.seq, fix_frame_id=m.frame_id, pos_enu_m=fix.pos_enu_m,
                detail=res.timing))
        for ev in res.events:
            pub_event.put(_event_msg(ev, t_now_ns, fix.pos_enu_m))

    def on_track(ts: M.TrackState, _key: str) -> None:    # services/pointing/service.py on_track, emit
        with plock:
            t_now_ns = cur["t_rx"] + 400_000
            t_now = t_now_ns * 1e-9
            t_sample = ts.t_sample_ns * 1e-9
            pfresh.seen(T.TRACK_STATE, cur["t_mono"], t_sample_s=t_sample)
            provenance[ts.seq] = (ts.t_sample_ns, ts.fix_t_rx_ns)
            while len(provenance) > 64:
                provenance.popitem(last=False)
            sample = new_track_sample(ts.seq, t_sample, ts.pos_enu_m, ts.vel_enu_mps,
                                      ts.status, ts.fix_age_s, pos_sigma_m(ts.cov_m))
            scan.on_track(sample)
            sp = law.on_track(sample, t_now, pfresh.sample_verdict(T.TRACK_STATE, t_now))
            if sp is not None:
                sp = unwind.apply(sp, t_now)
                unwind.drain_events()
                external = manual.active or manual.release_pending
                if not external:
                    sp = scan.apply(sp, t_now, law)
                sp = manual.apply(sp, t_now, law)
                scan.note_output(sp, t_now, external=external)
                msg = setpoint_msg(sp, t_now_ns, provenance)
                tm.mark("pointing", "to put")
                pub_sp.put(msg)
                tm.mark("pointing", "encode+put")
                cur["out"] = msg

    def on_setpoint(sp: M.GimbalSetpoint, _key: str) -> None:   # services/gimbal/service.py step
        with glock:
            t = cur["t_mono"] + 0.0006
            ok, why = gate.on_setpoint(t, sp)
            cmd = gate.tick(t)
            if cmd is not None and backend.ready:
                line = backend.command_line(cmd.el_rad, cmd.az_rad)
                link.write(line)
                gcmd = command_msg(cmd, line, gate.reason)
                tm.mark("gimbal", "to put")
                pub_cmd.put(gcmd)
                tm.mark("gimbal", "encode+put")
                cur["out"] = gcmd
            gfresh.seen(T.POINTING_SETPOINT, t)
            gate.drain_events()

    subs = [TypedSubscriber(bus, topic, unused, cb, direct=True)
            for topic, cb in ((T.RADIO_FIX, on_fix), (T.TRACK_STATE, on_track),
                              (T.POINTING_SETPOINT, on_setpoint))]
    period_s = 1.0 / rate_hz
    t_mono0 = 100.0
    t_next = time.monotonic()
    try:
        for i, (t_rx, fr) in enumerate(frames(n, rate_hz)):
            t_mono = t_mono0 + (t_rx - T0_NS) * 1e-9
            cur["t_rx"], cur["t_mono"] = t_rx, t_mono
            gate.on_feedback(t_mono, 0.3, 0.4)
            tm.start()
            # ---- ingest: read -> fix published (services/ingest/service.py run)
            out = src.feed(t_rx, fr)
            for m in out.fixes:
                tm.mark("ingest", "to put")
                pub_fix.put(m)
                tm.mark("ingest", "encode+put")
            for m in out.raw:
                pub_raw.put(m)
            for m in out.attitudes:
                pub_att.put(m)
            src.published(t_rx, out)
            tm.mark("ingest", "after")
            if not out.fixes:
                continue
            for stage, pub_in, sub in (("estimator", pub_fix, subs[0]), ("pointing", pub_state, subs[1]),
                                       ("gimbal", pub_sp, subs[2])):
                sample = sample_of(pub_in)
                cur["out"] = None
                tm.start()
                sub._on_sample(sample)
                tm.mark(stage, "after")
                if cur["out"] is None:
                    break
            if pace:
                t_next += period_s
                d = t_next - time.monotonic()
                if d > 0:
                    time.sleep(d)
    finally:
        stop_drain.set()
        th.join(1.0)
        link.close()
        os.close(master)
        for p in (pub_fix, pub_raw, pub_att, pub_state, pub_event, pub_sp, pub_cmd):
            p.undeclare()
        for x in subs:
            x.undeclare()
        side_sub.undeclare()
        side_pub.undeclare()
    return tm.rows


def _q(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * (len(xs) - 1) + 0.5))] if xs else math.nan


def report(rows_list: list[dict], title: str) -> dict:
    """Median over passes of each pass's median / p90 (CPU and wall, us)."""
    print(title)
    print(f"  {'stage':<10} {'part':<11} {'cpu p50':>8} {'cpu p90':>8} {'wall p50':>9} {'wall p90':>9}  (us)")
    out = {}
    for stage in STAGES:
        tot = [0.0, 0.0, 0.0, 0.0]
        for part in PARTS:
            per = [r.get((stage, part), []) for r in rows_list]
            if not any(per):
                continue
            vals = [statistics.median([_q([c for c, _ in p], qq) / 1e3 for p in per if p])
                    for qq in (0.5, 0.9)] + \
                   [statistics.median([_q([w for _, w in p], qq) / 1e3 for p in per if p])
                    for qq in (0.5, 0.9)]
            out[(stage, part)] = vals
            print(f"  {stage:<10} {part:<11} {vals[0]:8.1f} {vals[1]:8.1f} {vals[2]:9.1f} {vals[3]:9.1f}")
    # a hop of the latency bench: the previous stage's encode+put and this stage's "to put"
    print("  per hop of `tracker bench latency --mode chain` (cpu p50, us; the Zenoh delivery not included):")
    prev = None
    total = 0.0
    for stage in STAGES:
        v = out.get((stage, "to put"), [0.0])[0]
        if prev is not None:
            v += out.get((prev, "encode+put"), [0.0])[0]
        total += v
        name = {"ingest": "ingest read -> fix published", "estimator": "fix -> track published",
                "pointing": "track -> setpoint published", "gimbal": "setpoint -> command written"}[stage]
        print(f"    {name:<30} {v:7.1f}")
        prev = stage
    print(f"    {'total':<30} {total:7.1f}")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--samples", type=int, default=1000, help="samples per pass")
    p.add_argument("--rate-hz", type=float, default=50.0,
                   help="beacon rate (simulated time); paced in real time too unless --tight")
    p.add_argument("--repeat", type=int, default=3, help="passes (medians over them)")
    p.add_argument("--tight", action="store_true", help="no pacing: samples back to back")
    p.add_argument("--gc-as-is", action="store_true",
                   help="leave the start-up heap to the cyclic GC (the services freeze it: "
                        "common/runtime.py freeze_startup_heap)")


def main(args) -> int:
    if not args.rate_hz > 0.0 or args.samples < 1 or args.repeat < 1:
        print(f"--rate-hz {args.rate_hz!r}, --samples {args.samples!r}, --repeat {args.repeat!r}: "
              "the rate must be > 0 Hz, samples and passes >= 1", file=sys.stderr)
        return 2
    print(machine_line())
    cfg = BusConfig(site=f"hot{os.getpid()}", host="bench", mode="peer", connect=[], listen=[])
    bus = Bus(open_session(cfg), cfg, "bench")
    try:
        warm = run_once(200, args.rate_hz, False, bus)    # imports, caches, the filter's start
        del warm
        if not args.gc_as_is:
            freeze_startup_heap()                          # as common/runtime.py before a service's run
        gc_pauses: dict[int, list[int]] = {0: [], 1: [], 2: []}
        gc_t0 = [0]

        def on_gc(phase: str, info: dict) -> None:
            if phase == "start":
                gc_t0[0] = time.perf_counter_ns()
            else:
                gc_pauses[info["generation"]].append(time.perf_counter_ns() - gc_t0[0])
        gc.callbacks.append(on_gc)
        try:
            rows = [run_once(args.samples, args.rate_hz, not args.tight, bus) for _ in range(args.repeat)]
        finally:
            gc.callbacks.remove(on_gc)
        report(rows, f"per sample, {args.samples} samples x {args.repeat} passes, "
                     f"{'back to back' if args.tight else f'paced at {args.rate_hz:g} Hz'}:")
        n_samples = args.samples * args.repeat
        print(f"  cyclic GC during the passes ({'start-up heap as is' if args.gc_as_is else 'start-up heap frozen'}"
              f", {len(gc.get_objects())} objects tracked at the end), per 1000 samples of the four stages:")
        for gen, ps in gc_pauses.items():
            ps = sorted(ps)
            print(f"    generation {gen}: {1000.0 * len(ps) / n_samples:6.2f} collections, "
                  f"{sum(ps) / 1e6 * 1000.0 / n_samples:7.2f} ms in all"
                  + (f" (median {ps[len(ps) // 2] / 1e3:.0f} us, longest {ps[-1] / 1e3:.0f} us)" if ps else ""))
    finally:
        bus.close()
        bus.session.close()
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
