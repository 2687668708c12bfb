"""Benchmark: MRSLOG03 writer and reader throughput (prints figures, never
passes or fails on timing).

    .venv/bin/python bench/bench_logfile.py [--records N] [--dir DIR]

Writer: sustained append + tick (default flush/fsync policy) of a realistic
topic mix (msgpack messages as the bus carries them, weighted by their
field rates), records/s, MB/s and the CPU seconds it costs
(time.process_time), plus the CPU fraction it would take at the field
system's logging rate. Reader: LogReader iteration, the read_bulk fast
path, and info().
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import logfile as lf  # noqa: E402
from common.progress import Progress  # noqa: E402


def machine_info() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"python {platform.python_version()} on {platform.platform()}; "
            f"{os.cpu_count()} CPUs: {cpu}")


def topic_mix():
    """(TopicEntry, sample payloads, field rate Hz) for a realistic mix."""
    try:
        from common import messages as m
        nan = float("nan")
        samples = {
            "track/state": (m.TrackState, 100.0, lambda i: m.TrackState(
                seq=i, t_sample_ns=i, t_pub_ns=i, status="tracking", pos_enu_m=(120.5, -33.2, 41.0),
                vel_enu_mps=(12.0, 3.0, -0.5), cov_m=[0.01 * k for k in range(36)], updated=i % 10 == 0,
                fix_seq=i // 10, fix_frame_id=i // 10, fix_t_sample_ns=i, fix_age_s=0.05, fix_t_rx_ns=i)),
            "pointing/setpoint": (m.GimbalSetpoint, 200.0, lambda i: m.GimbalSetpoint(seq=i, t_sample_ns=i, t_pub_ns=i)),
            "gimbal/command": (m.GimbalCommand, 200.0, lambda i: m.GimbalCommand(seq=i, t_sample_ns=i, t_pub_ns=i)),
            "gimbal/feedback": (m.GimbalFeedback, 200.0, lambda i: m.GimbalFeedback(seq=i, t_sample_ns=i, t_pub_ns=i)),
            "radio/raw": (m.RawFrame, 112.0, lambda i: m.RawFrame(seq=i, t_sample_ns=i, t_pub_ns=i, frame=bytes(34))),
            "radio/attitude": (m.BeaconAttitude, 112.0, lambda i: m.BeaconAttitude(seq=i, t_sample_ns=i, t_pub_ns=i)),
            "radio/fix": (m.BeaconFix, 10.0, lambda i: m.BeaconFix(seq=i, t_sample_ns=i, t_pub_ns=i,
                                                                   lat_deg=47.1, lon_deg=8.5, alt_hae_m=nan)),
            "zoom/state": (m.ZoomState, 2.0, lambda i: m.ZoomState(seq=i, t_sample_ns=i, t_pub_ns=i)),
        }
        out = []
        for tid, (key, (cls, rate, make)) in enumerate(samples.items()):
            payloads = [make(1_000_000 + i).encode() for i in range(16)]
            out.append((lf.TopicEntry(tid, key, cls.__name__, cls.SCHEMA_VERSION), payloads, rate))
        return out
    except Exception as e:  # messages module changed: fall back to fixed-size payloads
        print(f"(messages unavailable: {e}; using 120-byte payloads)")
        return [(lf.TopicEntry(0, "bench/blob", "Blob", 1), [os.urandom(120)] * 16, 1000.0)]


def bench_writer(directory: str, n_records: int):
    mix = topic_mix()
    # a schedule of topic ids proportional to their field rates
    total_rate = sum(r for _, _, r in mix)
    sched = []
    for te, payloads, rate in mix:
        sched += [(te.id, payloads)] * max(1, round(rate / total_rate * 200))
    sched.sort(key=lambda x: x[0] * 7919 % 13)
    topics = [te for te, _, _ in mix]
    w = lf.LogWriter(lf.LogWriterParams(directory=directory, prefix="bench"), site="bench",
                     topics=topics, writer="bench_logfile")
    fake_t_ns = time.time_ns()
    step_ns = int(1e9 / total_rate)
    n_sched = len(sched)
    payload_bytes = 0
    t0, c0 = time.perf_counter(), time.process_time()
    t_next_tick = time.monotonic()
    chunk = max(1, n_records // 100)
    bar = Progress(n_records, "write", "records")
    for i in range(n_records):
        tid, payloads = sched[i % n_sched]
        p = payloads[i & 15]
        payload_bytes += len(p)
        w.append(tid, fake_t_ns + i * step_ns, p)
        if (i & 255) == 0:
            now = time.monotonic()
            if now >= t_next_tick:              # the logger ticks at 20 Hz
                w.tick(now)
                t_next_tick = now + 0.05
        if i % chunk == 0:
            bar.set(i)
    w.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    bar.set(n_records)
    bar.close()
    file_bytes = sum(os.path.getsize(f) for f in w.files)
    print(f"  writer: {n_records / wall:,.0f} records/s, {file_bytes / wall / 1e6:.1f} MB/s "
          f"(file), {payload_bytes / wall / 1e6:.1f} MB/s (payload); wall {wall:.2f} s, "
          f"CPU {cpu:.2f} s = {cpu / n_records * 1e6:.2f} us/record; "
          f"{w.stats.writes} writes, {w.stats.fsyncs} fsyncs, {len(w.files)} file(s)")
    print(f"  at the field logging rate (~{total_rate:,.0f} records/s, "
          f"~{payload_bytes / n_records * total_rate / 1e3:.0f} kB/s) the writer costs "
          f"{100.0 * cpu / n_records * total_rate:.2f} % of one core")
    return w.files, n_records


def bench_reader(files, n_records: int) -> None:
    total_bytes = sum(os.path.getsize(f) for f in files)
    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    chunk = max(1, n_records // 100)
    bar = Progress(n_records, "read", "records")
    for f in files:
        with lf.LogReader(f) as r:
            for _rec in r:
                n += 1
                if n % chunk == 0:
                    bar.set(n)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    bar.set(n)
    bar.close()
    print(f"  LogReader iteration: {n / wall:,.0f} records/s, {total_bytes / wall / 1e6:.1f} MB/s, "
          f"CPU {cpu:.2f} s")

    runs = []
    for _ in range(3):                          # shared machines are noisy: best and median of 3
        t0, c0 = time.perf_counter(), time.process_time()
        n = sum(len(lf.read_bulk(f)) for f in files)
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    runs.sort()
    (wall, cpu), (wall_med, _) = runs[0], runs[1]
    print(f"  read_bulk fast path: {n / wall:,.0f} records/s best ({n / wall_med:,.0f} median of 3), "
          f"{total_bytes / wall / 1e6:.1f} MB/s, CPU {cpu:.2f} s")

    t0 = time.perf_counter()
    inf = lf.info(files)
    wall = time.perf_counter() - t0
    print(f"  info(): {inf.records / wall:,.0f} records/s ({len(inf.topics)} topics, "
          f"{inf.records:,d} records)")


# ---- hostile files: resynchronisation must stay linear in the file size
HOSTILE_KINDS = {
    "fitting_headers": "record headers back to back, each claiming the rest of the file (CRC fails)",
    "dense": "C1 E5 00 00 repeated: a candidate every 4 bytes, each claiming 57 KiB",
    "magics": "MRSLOG03 + version 1 repeated: a file-header candidate every 10 bytes",
    "random": "random bytes",
    "alternating": "fake header claiming 1 MiB, then a valid 40-byte record, repeated",
}


def hostile_file(path, kind: str, size: int, tail_records=(), seed: int = 26) -> None:
    """A valid header, `size` bytes of adversarial damage, then intact
    records (topic id, t_recv_ns, payload)."""
    import random
    import struct
    t0 = 1_718_000_000_000_000_000
    topics = (lf.TopicEntry(0, "radio/raw", "RawFrame", 1), lf.TopicEntry(1, "radio/fix", "BeaconFix", 1),
              lf.TopicEntry(7, "track/state", "TrackState", 2))
    head = lf.LogHeader(site="s", t_start_ns=t0, gps_week=2318, host="h", writer="w",
                        topics=topics).encode()
    tail = b"".join(lf.encode_record(*r) for r in tail_records)
    if kind == "fitting_headers":
        body = bytearray()
        while len(body) < size:
            left = size - len(body) + len(tail) - lf.REC_OVERHEAD
            body += struct.pack("<HHqI", lf.SYNC_U16, 1, t0, max(0, left))
    elif kind == "dense":
        body = b"\xc1\xe5\x00\x00" * (size // 4 + 1)
    elif kind == "magics":
        body = (lf.MAGIC + b"\x01\x00") * (size // 10 + 1)
    elif kind == "random":
        body = random.Random(seed).randbytes(size)
    elif kind == "alternating":
        unit = struct.pack("<HHqI", lf.SYNC_U16, 1, t0, 1 << 20) + lf.encode_record(1, t0, bytes(20))
        body = unit * (size // len(unit) + 1)
    else:
        raise ValueError(f"kind={kind!r}: one of {', '.join(HOSTILE_KINDS)}")
    with open(path, "wb") as f:
        f.write(head + bytes(body[:size]) + tail)


def bench_hostile(tmp: str, sizes_kib: list[int], kinds: list[str]) -> None:
    print("  resynchronisation on hostile files (LogReader iteration, then read_bulk; "
          "seconds per MiB should not grow with the size; 'x floor' = reader time over a "
          "loop of one zlib.crc32 per 16 bytes, measured after it: a load-independent ratio):")
    print(f"  {'kind':16s} {'size':>9s} {'reader s':>9s} {'s/MiB':>7s} {'bulk s':>8s} {'s/MiB':>7s} "
          f"{'x floor':>8s}  records")
    import zlib
    for kind in kinds:
        for kib in sizes_kib:
            p = os.path.join(tmp, f"hostile_{kind}_{kib}.mrslog")
            hostile_file(p, kind, kib * 1024, [(1, 0, b"intact")])
            mib = os.path.getsize(p) / 2**20
            t0 = time.perf_counter()
            with lf.LogReader(p) as r:
                n = sum(1 for _ in r)
            t_it = time.perf_counter() - t0
            t0 = time.perf_counter()
            nb = len(lf.read_bulk(p))
            t_bulk = time.perf_counter() - t0
            # floor, measured right after under the same load: a per-record-sized
            # Python loop over the file (one zlib.crc32 call per 16 bytes)
            data = open(p, "rb").read()
            mv = memoryview(data)
            t0 = time.perf_counter()
            for k in range(0, len(data), 16):
                zlib.crc32(mv[k:k + 16])
            t_floor = time.perf_counter() - t0
            os.unlink(p)
            print(f"  {kind:16s} {kib:6d} KiB {t_it:9.3f} {t_it / mib:7.3f} {t_bulk:8.3f} "
                  f"{t_bulk / mib:7.3f} {t_it / t_floor:8.1f}  {n}/{nb}", flush=True)
    print("  (the pre-fix reader took 0.02 / 0.08 / 0.32 / 1.2 / 5.2 s for 64..1024 KiB of "
          "fitting_headers: quadratic)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=1_000_000)
    ap.add_argument("--dir", default=None, help="where to write (default: a temp dir, removed after)")
    ap.add_argument("--hostile", action="store_true",
                    help="only the resynchronisation timings on adversarial files")
    ap.add_argument("--hostile-sizes", default="64,128,256,512,1024,16384",
                    help="KiB of damage per hostile file (default: %(default)s)")
    ap.add_argument("--hostile-kinds", default=",".join(HOSTILE_KINDS),
                    help=f"comma-separated: {', '.join(HOSTILE_KINDS)}")
    args = ap.parse_args(argv)
    if args.hostile:
        tmp = args.dir or tempfile.mkdtemp(prefix="bench_logfile_")
        print(f"MRSLOG03 hostile-file benchmark\n  machine: {machine_info()}")
        try:
            bench_hostile(tmp, [int(x) for x in args.hostile_sizes.split(",")],
                          [k.strip() for k in args.hostile_kinds.split(",")])
        finally:
            if args.dir is None:
                shutil.rmtree(tmp, ignore_errors=True)
        return 0
    print(f"MRSLOG03 benchmark, {args.records:,d} records")
    print(f"  machine: {machine_info()}")
    tmp = args.dir or tempfile.mkdtemp(prefix="bench_logfile_")
    print(f"  directory: {tmp}")
    try:
        files, n = bench_writer(tmp, args.records)
        bench_reader(files, n)
    finally:
        if args.dir is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
