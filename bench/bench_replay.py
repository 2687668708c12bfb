"""Benchmark: replay of a one-hour flight log through the ingest, estimator
and pointing cores as fast as possible, and the logger service's sustained
throughput in-process. Prints figures; never passes or fails on timing.

    .venv/bin/python bench/bench_replay.py [--hours 1.0] [--dir DIR] [--records N]

Replay: a synthetic MRSLOG03 log (written with LogWriter) of 10 Hz v2 fixes
of a circle flight (r = 100 m at 20 m/s, 40 m up, 1.5 m GPS noise) as
radio/raw records, read back with read_bulk, and then in simulated time,
exactly as the live pipeline would see it:
    each radio/raw record -> RawFrame decode -> RadioIngestCore.feed (log time
    resolves the GPS week) -> FixConverter (services/estimator) ->
    TrackFilter.update_fix;
    every 10 ms: TrackFilter.state_at -> PointingLaw.on_track;
    every 5 ms:  PointingLaw.tick (200 Hz).
Printed: the speed-up over real time (target >= 500x), the time per stage.

Logger: services/logger/service.py LoggerCore (the service's record path
minus Zenoh: queue, sequence-gap count, LogWriter append, tick with the
default flush/fsync policy) fed a realistic topic mix as fast as possible:
records/s, MB/s, CPU seconds, and the CPU share at the field system's
logging rate (~1 000 records/s). A second figure adds the validation the
service's subscribers do on every message (Message.decode). The bare
LogWriter is bench/bench_logfile.py.
"""

from __future__ import annotations

import argparse
import math
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from bench.machine import machine_line  # noqa: E402
from common import gpstime  # noqa: E402
from common import logfile as lf  # noqa: E402
from common import messages as M  # noqa: E402
from common import topics as T  # noqa: E402
from common.codec.beacon import encode_v2  # noqa: E402
from common.estimation.ekf import TrackFilter  # noqa: E402
from common.estimation.fixes import FixConverter  # noqa: E402
from common.geodesy import Site  # noqa: E402
from common.log_recorder import TOPIC_IDS, LoggerCore, topic_table  # noqa: E402
from common.models.trajectory import Circle  # noqa: E402
from common.pointing.law import PointingLaw, TrackSample  # noqa: E402
from common.progress import Progress  # noqa: E402
from common.radio import RadioIngestCore  # noqa: E402

SITE = Site(46.95, 7.45, 560.0)
T0_NS = 1_718_000_000_000_000_000
LINK_LATENCY_NS = 15_000_000


def synth_log(directory: str, hours: float, seed: int = 1) -> tuple[list[str], int]:
    """10 Hz v2 frames of a circle flight as radio/raw records."""
    rng = np.random.default_rng(seed)
    n = int(hours * 3600 * 10)
    t = np.arange(n) * 0.1
    st = Circle(radius_m=100.0, speed_mps=20.0, center_enu_m=(150.0, 80.0, 40.0)).state(t)
    pos = st.pos_enu_m + rng.normal(0.0, 1.5, (n, 3)) * np.array([1.0, 1.0, 2.0])
    vel = st.vel_enu_mps + rng.normal(0.0, 0.2, (n, 3))
    lat, lon, hae = SITE.enu_to_geodetic(pos)
    w = lf.LogWriter(lf.LogWriterParams(directory=directory, prefix="bench", max_file_s=7200.0),
                     site="bench", topics=topic_table(), host="bench", wall_clock_ns=lambda: T0_NS)
    rid = TOPIC_IDS[T.RADIO_RAW.name]
    gps0 = gpstime.unix_ns_to_gps_ns(T0_NS)
    with Progress(n, "synthesise log", "frames") as prog:
        for i in range(n):
            t_ns = T0_NS + i * 100_000_000
            itow = gpstime.gps_ns_to_itow_ms(gps0 + i * 100_000_000)
            ve, vn, vu = vel[i]
            frame = encode_v2(beacon_id=1, frame_id=i & 0xFFFF, timestamp_ms=(i * 100) & 0xFFFFFFFF,
                              itow_ms=itow, lat_deg=float(lat[i]), lon_deg=float(lon[i]),
                              alt_hae_m=float(hae[i]), alt_msl_m=float(hae[i]) - 50.0,
                              vel_ned_mps=(float(vn), float(ve), float(-vu)), hdop=1.0)
            t_rx = t_ns + LINK_LATENCY_NS
            w.append(rid, t_rx, M.RawFrame(seq=i + 1, t_sample_ns=t_rx, t_pub_ns=t_rx, frame=frame,
                                           frame_version=2).encode())
            if i % 1000 == 0:
                w.tick()
                prog.update(1000)
    w.close()
    return w.files, n


def replay(files: list[str]) -> dict:
    ingest = RadioIngestCore()
    conv = FixConverter(SITE, 0.010)
    kf = TrackFilter()
    law = PointingLaw()
    stage = dict.fromkeys(("read", "ingest", "fuse", "track_sample", "pointing"), 0.0)
    pc = time.perf_counter
    c0 = pc()
    batches = [lf.read_bulk(p) for p in files]
    stage["read"] = pc() - c0
    frames = [(int(b.t_recv_ns[i]), p) for b in batches
              for i, p in zip(b.indices_of(TOPIC_IDS[T.RADIO_RAW.name]).tolist(),
                              b.payloads(b.indices_of(TOPIC_IDS[T.RADIO_RAW.name]).tolist()))]
    frames.sort(key=lambda x: x[0])
    t_first = frames[0][0]
    t_last = frames[-1][0]
    tick_ns = 5_000_000
    n_ticks = (t_last - t_first) // tick_ns + 1
    fixes = accepted = samples = setpoints = 0
    track_seq = 0
    j = 0
    nf = len(frames)
    decode = M.RawFrame.decode
    wall0 = pc()
    with Progress(n_ticks, "replay (ingest+estimator+pointing)", "ticks") as prog:
        for k in range(n_ticks):
            t_ns = t_first + k * tick_ns
            t_s = t_ns * 1e-9
            if j < nf and frames[j][0] <= t_ns:
                c = pc()
                out_fixes = []
                while j < nf and frames[j][0] <= t_ns:
                    raw = decode(frames[j][1])
                    out = ingest.feed(raw.t_sample_ns, raw.frame, t_ref_unix_ns=raw.t_sample_ns)
                    out_fixes += out.fixes
                    j += 1
                c1 = pc()
                stage["ingest"] += c1 - c
                for m in out_fixes:
                    fixes += 1
                    pred = kf.state_at(t_s) if kf.has_state else None
                    res = kf.update_fix(conv.convert(m, pred.pos_enu_m[2] if pred else None), t_s)
                    accepted += bool(res.accepted)
                stage["fuse"] += pc() - c1
            if k % 2 == 0:
                c = pc()
                st = kf.state_at(t_s) if kf.has_state else None
                c1 = pc()
                stage["track_sample"] += c1 - c
                if st is not None:
                    samples += 1
                    track_seq += 1
                    sp = law.on_track(TrackSample.from_track_state(st, track_seq), t_s)
                else:
                    sp = law.tick(t_s)
                stage["pointing"] += pc() - c1
            else:
                c = pc()
                sp = law.tick(t_s)
                stage["pointing"] += pc() - c
            setpoints += sp is not None
            if k % 20000 == 0:
                prog.set(k)
    wall = pc() - wall0
    return dict(span_s=(t_last - t_first) * 1e-9, wall_s=wall, stage=stage, fixes=fixes,
                accepted=accepted, samples=samples, setpoints=setpoints, ticks=n_ticks,
                status=kf.status, mode=law.mode)


def logger_mix(n_distinct: int = 64):
    """(topic, payloads, field rate Hz) as the logger sees them."""
    nan = math.nan
    mk = {
        T.TRACK_STATE: (100.0, lambda i: M.TrackState(seq=i, t_sample_ns=i, t_pub_ns=i, status="tracking",
                                                      pos_enu_m=(1.0, 2.0, 3.0), cov_m=[0.01] * 36,
                                                      fix_age_s=0.05)),
        T.POINTING_SETPOINT: (200.0, lambda i: M.GimbalSetpoint(seq=i, t_sample_ns=i, t_pub_ns=i,
                                                                 slant_range_m=120.0, mode="track")),
        T.GIMBAL_COMMAND: (200.0, lambda i: M.GimbalCommand(seq=i, t_sample_ns=i, t_pub_ns=i,
                                                             line="E0.123456\nA1.234567\n")),
        T.GIMBAL_FEEDBACK: (200.0, lambda i: M.GimbalFeedback(seq=i, t_sample_ns=i, t_pub_ns=i)),
        T.RADIO_RAW: (112.0, lambda i: M.RawFrame(seq=i, t_sample_ns=i, t_pub_ns=i, frame=bytes(34))),
        T.RADIO_ATTITUDE: (112.0, lambda i: M.BeaconAttitude(seq=i, t_sample_ns=i, t_pub_ns=i)),
        T.RADIO_FIX: (10.0, lambda i: M.BeaconFix(seq=i, t_sample_ns=i, t_pub_ns=i, lat_deg=47.0,
                                                  lon_deg=8.0, alt_hae_m=nan)),
        T.SIM_TRUTH: (100.0, lambda i: M.TruthState(seq=i, t_sample_ns=i, t_pub_ns=i)),
        T.ZOOM_STATE: (2.0, lambda i: M.ZoomState(seq=i, t_sample_ns=i, t_pub_ns=i)),
    }
    return [(t, [make(1 + k) .encode() for k in range(n_distinct)], rate) for t, (rate, make) in mk.items()]


def bench_logger(directory: str, n_records: int) -> dict:
    mix = logger_mix()
    total_rate = sum(r for _, _, r in mix)
    sched = []
    for t, payloads, rate in mix:
        sched += [(TOPIC_IDS[t.name], t.name, t.msg, payloads)] * max(1, round(rate / total_rate * 100))
    random.Random(3).shuffle(sched)
    out = {}
    for validate in (False, True):
        d = Path(directory) / ("validated" if validate else "core")
        core = LoggerCore(lf.LogWriterParams(directory=str(d)), site="bench", host="bench")
        seq = {}
        ns = len(sched)
        nbytes = 0
        c_cpu, c_wall = time.process_time(), time.perf_counter()
        for i in range(n_records):
            tid, key, cls, payloads = sched[i % ns]
            s = seq.get(key, 0) + 1
            seq[key] = s
            p = payloads[s % len(payloads)]
            if validate:
                cls.decode(p)          # what the subscriber does before the callback
            core.on_message(tid, key, s, p, 1_700_000_000_000_000_000 + i)
            nbytes += len(p)
            if i % 500 == 0:
                core.tick()
        core.close()
        cpu, wall = time.process_time() - c_cpu, time.perf_counter() - c_wall
        st = core.writer.stats
        out["validated" if validate else "core"] = dict(
            records=n_records, wall_s=wall, cpu_s=cpu, payload_bytes=nbytes, file_bytes=st.bytes_written,
            files=st.files_opened, fsyncs=st.fsyncs, gaps=core.gaps_total, field_rate=total_rate)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=1.0, help="log length (default 1 h)")
    ap.add_argument("--dir", default=None, help="scratch directory (default: a temp dir)")
    ap.add_argument("--records", type=int, default=300_000, help="logger benchmark records")
    args = ap.parse_args(argv)
    tmp = args.dir or tempfile.mkdtemp(prefix="bench_replay_")
    print(machine_line())
    try:
        c = time.perf_counter()
        files, n = synth_log(str(Path(tmp) / "log"), args.hours)
        size = sum(Path(f).stat().st_size for f in files)
        print(f"synthetic log: {n} radio/raw records (10 Hz v2 fixes, circle r=100 m at 20 m/s), "
              f"{size / 1e6:.1f} MB in {len(files)} file(s), written in {time.perf_counter() - c:.1f} s")
        r = replay(files)
        speed = r["span_s"] / r["wall_s"]
        print(f"replay: {r['span_s']:.0f} s of flight in {r['wall_s']:.2f} s = {speed:.0f}x real time "
              f"(target >= 500x) [+ read_bulk {r['stage']['read']:.2f} s]")
        print(f"  {r['fixes']} fixes ({r['accepted']} fused), {r['samples']} track samples (100 Hz), "
              f"{r['ticks']} pointing ticks (200 Hz), {r['setpoints']} setpoints; "
              f"final track {r['status']}, pointing {r['mode']}")
        tot = r["wall_s"]
        for name in ("ingest", "fuse", "track_sample", "pointing"):
            v = r["stage"][name]
            print(f"  {name:13s} {v:7.2f} s  {100 * v / tot:5.1f} %")
        other = tot - sum(r["stage"][k] for k in ("ingest", "fuse", "track_sample", "pointing"))
        print(f"  {'loop/other':13s} {other:7.2f} s  {100 * other / tot:5.1f} %")
        lg = bench_logger(str(Path(tmp) / "logger"), args.records)
        for name, x in lg.items():
            rps = x["records"] / x["wall_s"]
            cpu_share = x["cpu_s"] / x["records"] * x["field_rate"] * 100
            label = ("logger core (queue + gaps + LogWriter)" if name == "core"
                     else "logger core + subscriber validation")
            print(f"{label}: {rps:,.0f} records/s, {x['file_bytes'] / x['wall_s'] / 1e6:.1f} MB/s to disk, "
                  f"{x['cpu_s'] / x['records'] * 1e6:.1f} us CPU/record; at the field rate "
                  f"(~{x['field_rate']:.0f} records/s) {cpu_share:.1f} % of one core "
                  f"[{x['records']} records, {x['fsyncs']} fsyncs, {x['gaps']} gaps]")
        print("  (Zenoh's own receive cost per message is not included)")
    finally:
        if not args.dir:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
