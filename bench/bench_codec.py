"""Beacon decoder throughput over a large noisy stream.

    bulk:     decode_v1_bulk, fields to tuples (the log-reading path), clean
              frames and noisy stream; the bare find + crc_hqx + unpack loop
              over clean frames is the ceiling
    objects:  FrameDecoder.feed in 4 KiB chunks into BeaconFrame objects, and
              on to BeaconFix messages (RadioIngestCore)

Run: tracker bench codec [--frames N]
"""

from __future__ import annotations

import argparse
import os
import random
import struct
import time
from binascii import crc_hqx

from bench.machine import machine_line
from common.codec.beacon import FrameDecoder, decode_v1_bulk, encode_v1, encode_v2
from common.progress import Progress
from common.radio import RadioIngestCore


def make_stream(n: int, noise: bool, seed: int = 1) -> tuple[bytes, int]:
    rng = random.Random(seed)
    parts = []
    for i in range(n):
        if i % 2 == 0 or not noise:
            parts.append(encode_v1(frame_id=i, timestamp_ms=i * 9, lat_deg=47 + rng.random() * 1e-3,
                                   lon_deg=8.0, alt_msl_m=100.0, vel_ned_mps=(1, 2, 3),
                                   gps_fresh=(i % 25 == 0)))
        else:
            parts.append(encode_v2(beacon_id=3, frame_id=i, timestamp_ms=i * 9, itow_ms=i * 100,
                                   lat_deg=47.0, lon_deg=8.0, alt_hae_m=500, alt_msl_m=450,
                                   gps_fresh=(i % 10 == 0)))
        if noise and i % 4 == 0:
            parts.append(os.urandom(rng.randrange(1, 16)))
    return b"".join(parts), n


def _bare_loop(data: bytes) -> int:
    s = struct.Struct("<HIiihhhhhhhBB")
    n = 0
    i = data.find(b"\xaa\x55")
    end = len(data) - 34
    while 0 <= i <= end:
        if crc_hqx(data[i + 2:i + 32], 0xFFFF) == data[i + 32] | (data[i + 33] << 8):
            s.unpack_from(data, i + 2)
            n += 1
            i = data.find(b"\xaa\x55", i + 34)
        else:
            i = data.find(b"\xaa\x55", i + 1)
    return n


def _rate(fn, data, repeat=3):
    best = None
    n = 0
    for _ in range(repeat):
        t = time.perf_counter()
        n = fn(data)
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    return n, n / best


def run(n_frames: int) -> dict:
    print(machine_line())
    prog = Progress(6, "codec bench")
    clean, _ = make_stream(n_frames, noise=False)
    noisy, _ = make_stream(n_frames, noise=True)
    prog.update()
    res = {}
    n, r = _rate(_bare_loop, clean)
    res["bare loop (ceiling), clean v1"] = (n, r)
    prog.update()
    n, r = _rate(lambda d: len(decode_v1_bulk(d)), clean)
    res["bulk tuples, clean v1"] = (n, r)
    prog.update()
    n, r = _rate(lambda d: len(decode_v1_bulk(d)), noisy)
    res["bulk tuples, noisy mixed (v1 only)"] = (n, r)
    prog.update()

    def objects(d):
        dec = FrameDecoder()
        k = 0
        for i in range(0, len(d), 4096):
            k += len(dec.feed(d[i:i + 4096]))
        return k

    n, r = _rate(objects, noisy)
    res["objects (FrameDecoder), noisy mixed v1+v2"] = (n, r)
    prog.update()

    def messages(d):
        core = RadioIngestCore()
        k = 0
        t = time.time_ns()
        for i in range(0, len(d), 4096):
            out = core.feed(t, d[i:i + 4096])
            k += len(out.raw)
        return k

    n, r = _rate(messages, noisy, repeat=1)
    res["messages (RadioIngestCore: raw+attitude+fix), noisy"] = (n, r)
    prog.close()
    print(f"\n{'path':<55} {'frames':>9} {'frames/s':>12}")
    for k, (n, r) in res.items():
        print(f"{k:<55} {n:9d} {r:12,.0f}")
    print("targets: bulk >= 500 000 frames/s, objects >= 200 000 frames/s")
    return res


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=300_000)


def main(args) -> int:
    run(args.frames)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
