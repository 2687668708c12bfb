"""Decode rate of every telemetry source, side by side in one run.

Each source's ingest core is fed a stream the way the ingest service feeds
it (4 KiB chunks, receive times), into the bus messages it publishes:

    mrs            RadioIngestCore: v2 beacon frames, every one fresh
    mavlink        MavlinkIngestCore: the MAVLink simulator's stream (two vehicles:
                   GLOBAL_POSITION_INT 5 Hz, GPS_RAW_INT 2 Hz, attitude 10 Hz,
                   heartbeat 1 Hz), our framing + pymavlink's decode
    mavlink+noise  the same with 2 % of frames corrupted and junk between frames
    pymavlink      pymavlink's own parse_buffer on the clean stream (no messages
                   built): the ceiling our framing adds to
    adsb-sbs       the SBS/BaseStation text stream (when the ADS-B source exists)
    adsb-beast     the Beast binary stream (when the ADS-B source exists)

Rates are messages decoded per second (MAVLink: every message; beacon: every
frame; ADS-B: every line / Mode S frame), best of --repeat interleaved rounds
(A B C A B C ...: a loaded machine slows all alike). One core, this process.

Run: tracker bench sources [--seconds S] [--repeat N]
"""

from __future__ import annotations

import argparse
import random
import time

from bench.machine import machine_line

T0_NS = 1_780_000_000 * 10**9
CHUNK = 4096


def _chunks(data: bytes):
    return [data[i:i + CHUNK] for i in range(0, len(data), CHUNK)]


def mrs_case(n: int):
    from common.codec.beacon import encode_v2
    from common.radio import RadioIngestCore
    data = b"".join(encode_v2(beacon_id=3, frame_id=i & 0xFFFF, timestamp_ms=i * 100, itow_ms=i * 100,
                              lat_deg=47.0 + i * 1e-7, lon_deg=8.0, alt_hae_m=500, alt_msl_m=450,
                              gps_fresh=True) for i in range(n))
    chunks = _chunks(data)

    def run():
        core = RadioIngestCore()
        k = 0
        for j, c in enumerate(chunks):
            k += len(core.feed(T0_NS + j, c).raw)
        return k
    return run


def mavlink_stream(seconds: float, noise: bool) -> bytes:
    from common.models.scenario import load_scenario
    from common.models.mavlink_traffic import MavlinkSim
    sc = load_scenario("circle", ["link.loss_good=0", "link.corrupt_prob=0"])
    sim = MavlinkSim(sc, T0_NS)
    sim.advance(seconds)
    frames = [b for _, b in sim.due(1e9)]
    if not noise:
        return b"".join(frames)
    rng = random.Random(1)
    out = bytearray()
    for b in frames:
        if rng.random() < 0.02:
            b = bytearray(b)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            b = bytes(b)
        if rng.random() < 0.05:
            out += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
        out += b
    return bytes(out)


def mavlink_case(data: bytes):
    from common.codec.mavlink_source import MavlinkIngestCore
    chunks = _chunks(data)

    def run():
        core = MavlinkIngestCore()
        for j, c in enumerate(chunks):
            core.feed(T0_NS + j, c)
        return core.messages_ok
    return run


def pymavlink_case(data: bytes):
    from pymavlink.dialects.v20 import common as m2
    chunks = _chunks(data)

    def run():
        p = m2.MAVLink(None)
        p.robust_parsing = True
        k = 0
        for c in chunks:
            k += len(p.parse_buffer(c) or [])
        return k
    return run


def cases(seconds: float) -> dict:
    clean = mavlink_stream(seconds, False)
    out = {"mrs": mrs_case(int(seconds * 10 * 40)),
           "mavlink": mavlink_case(clean),
           "mavlink+noise": mavlink_case(mavlink_stream(seconds, True)),
           "pymavlink": pymavlink_case(clean)}
    try:
        from bench.bench_adsb_decode import adsb_cases
        out.update(adsb_cases(seconds))
    except ImportError:
        pass
    return out


def main(args) -> int:
    print(machine_line() + " (one core; other work on the machine slows every case alike)")
    cs = cases(args.seconds)
    best: dict[str, tuple[float, int]] = {}
    for _ in range(args.repeat):
        for name, fn in cs.items():
            t0 = time.perf_counter()
            k = fn()
            dt = time.perf_counter() - t0
            if name not in best or k / dt > best[name][0]:
                best[name] = (k / dt, k)
    base = best["mrs"][0]
    print(f"{'source':<15} {'messages':>9} {'messages/s':>12} {'vs mrs':>7}")
    for name, (rate, k) in best.items():
        print(f"{name:<15} {k:>9d} {rate:>12,.0f} {rate / base:>7.2f}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=120.0,
                   help="seconds of simulated MAVLink traffic per case (default 120)")
    p.add_argument("--repeat", type=int, default=3, help="interleaved rounds (default 3)")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
