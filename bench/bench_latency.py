"""One-way latency through real processes on a real Zenoh router.

    ingest: last byte of a frame written to the radio pty -> the decoded
            BeaconFix received by a subscriber in this (another) process.
    chain:  last byte on the radio pty -> the first gimbal command line
            derived from it (matched by the provenance fields: the command
            names the arrival time of the frame behind it), across ingest,
            estimator, pointing and gimbal, with the gimbal's port a pty
            read by this process.

    sources: the chain's latency for each telemetry source in the same run:
            two ingest services (the MRS beacon on one pty, MAVLink on
            another) and one estimator/pointing/gimbal chain whose target is
            switched (live parameter) between interleaved blocks; from the
            last byte of a beacon frame / of a GLOBAL_POSITION_INT to the
            first gimbal command derived from it.

Clocks: one host, time.time_ns() on both sides.
Run: tracker bench latency [--mode ingest|chain|sources] [--frames N] [--rate-hz R]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

from bench.machine import machine_line
from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.codec.beacon import encode_v2
from common.procs import ChildProcess, free_tcp_port, wait_tcp_port
from common.progress import Progress
from common.serialport import make_pty_pair


def _pct(xs, q):
    xs = sorted(xs)
    if not xs:
        return float("nan")
    k = min(len(xs) - 1, max(0, int(round(q / 100 * (len(xs) - 1)))))
    return xs[k]


def _report(name, lat_ms):
    print(f"{name}: n={len(lat_ms)} p50={_pct(lat_ms, 50):.3f} ms p90={_pct(lat_ms, 90):.3f} ms "
          f"p99={_pct(lat_ms, 99):.3f} ms max={max(lat_ms):.3f} ms mean={statistics.mean(lat_ms):.3f} ms")


_T0 = time.time()


def _gps_frame(i: int) -> bytes:
    """A fix now, of a target flying north at 20 m/s, 40 m east of the site."""
    now = time.time()
    itow = int((now + 18 - 315964800) * 1000) % 604_800_000
    north_m = 20.0 * (now - _T0) % 2000.0
    return encode_v2(beacon_id=1, frame_id=i & 0xFFFF, timestamp_ms=int((now - _T0) * 1000),
                     itow_ms=itow, lat_deg=47.0 + north_m / 111_195.0, lon_deg=8.0 + 40.0 / 75_840.0,
                     alt_hae_m=600.0, alt_msl_m=552.0, vel_ned_mps=(20.0, 0.0, 0.0))


# the chain's stages, each measured from the previous stage's timestamp
HOPS = ("pty write -> ingest read", "ingest read -> fix published",
        "fix -> track published", "track -> setpoint published",
        "setpoint -> command written")


def run(mode: str, n: int, rate_hz: float) -> list[float]:
    print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = f"bench{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state"),
           "TRACKER_LOG": "WARNING"}
    procs = [ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")]
    assert wait_tcp_port(port), "router did not start"
    radio_master, radio_path = make_pty_pair()
    procs.append(ChildProcess("ingest", ["run", "ingest", "--set", f"port={radio_path}"],
                              env=env, log_path=tmp / "ingest.log"))
    gimbal_master = None
    if mode == "chain":
        gimbal_master, gimbal_path = make_pty_pair()
        site_cfg = tmp / "site.toml"
        site_cfg.write_text(
            "[site]\nlat_deg = 47.0\nlon_deg = 8.0\nheight_m = 500.0\nheight_datum = 'hae'\n"
            f"[gimbal]\nport = '{gimbal_path}'\narmed = true\n")
        for svc in ("estimator", "pointing", "gimbal"):
            procs.append(ChildProcess(svc, ["run", svc, "-c", str(site_cfg)], env=env,
                                      log_path=tmp / f"{svc}.log"))
    cfg = BusConfig(site=site, host="bench", connect=[ep])
    bus = Bus(open_session(cfg, stop=threading.Event()), cfg, "bench")
    sent: dict[int, int] = {}
    lat_ms: list[float] = []
    lock = threading.Lock()
    try:
        names = [p.name for p in procs if p.name != "router"]
        if not bus.wait_for_alive(names, 60):
            raise SystemExit(f"services did not come up: {names}; logs in {tmp}")
        if mode == "ingest":
            received: dict[int, int] = {}
            def on_fix(m, key):
                t = time.time_ns()
                with lock:
                    received.setdefault(m.frame_id, t)
            # on Zenoh's receive thread, as the estimator takes its fixes
            sub = bus.subscribe(T.RADIO_FIX, on_fix, direct=True)
            time.sleep(1.0)
            # warm-up frames until one arrives
            warm = 0
            while not sub.received and warm < 200:
                os.write(radio_master, _gps_frame(60000 + warm))
                warm += 1
                time.sleep(0.05)
        else:
            got_cmd = threading.Event()
            def reader():
                # plays the gimbal controller: feedback frames at 200 Hz, commands drained
                buf = b""
                import select
                from common.codec.gimbal_link import encode_feedback_v1
                t0 = time.monotonic()
                next_fb = t0
                while not stop_reader.is_set():
                    now = time.monotonic()
                    if now >= next_fb:
                        next_fb += 0.005
                        try:
                            os.write(gimbal_master, encode_feedback_v1(
                                int((now - t0) * 1e6), 0.3, 0.0, 0.4, 0.0))
                        except OSError:
                            pass
                    r, _, _ = select.select([gimbal_master], [], [], max(0.0, next_fb - time.monotonic()))
                    if r:
                        try:
                            buf += os.read(gimbal_master, 4096)
                        except OSError:
                            return
                        got_cmd.set()
                        buf = buf[-256:]
            stop_reader = threading.Event()
            th = threading.Thread(target=reader, daemon=True)
            th.start()
            first_line: dict[int, int] = {}
            # commands name the arrival time of the frame behind them; the first
            # command carrying a new fix_t_rx_ns is the one derived from it
            def on_cmd(m, key):
                t = m.t_pub_ns  # published right after the line was written to the port
                with lock:
                    if m.fix_t_rx_ns and m.fix_t_rx_ns not in first_line:
                        first_line[m.fix_t_rx_ns] = t
            bus.subscribe(T.GIMBAL_COMMAND, on_cmd)
            # per-hop breakdown: the first message of each stage carrying a fix's
            # arrival time, by that arrival time
            first_track: dict[int, int] = {}
            first_setpoint: dict[int, int] = {}
            fix_pub: dict[int, int] = {}
            def first_of(store):
                def cb(m, key):
                    with lock:
                        if m.fix_t_rx_ns and m.fix_t_rx_ns not in store:
                            store[m.fix_t_rx_ns] = m.t_pub_ns
                return cb
            bus.subscribe(T.TRACK_STATE, first_of(first_track))
            bus.subscribe(T.POINTING_SETPOINT, first_of(first_setpoint))
            rx_by_frame: dict[int, int] = {}
            def on_fix(m, key):
                with lock:
                    rx_by_frame[m.frame_id] = m.t_rx_ns
                    fix_pub[m.t_rx_ns] = m.t_pub_ns
            bus.subscribe(T.RADIO_FIX, on_fix)
            time.sleep(1.0)
            for w in range(30):
                os.write(radio_master, _gps_frame(60000 + w))
                time.sleep(0.1)
            if not wait_until(lambda: len(first_line) > 0, 20):
                raise SystemExit(f"no gimbal command derived from a fix; logs in {tmp}")
        period = 1.0 / rate_hz
        prog = Progress(n, f"latency ({mode})")
        t_next = time.monotonic()
        for i in range(n):
            fr = _gps_frame(i)
            os.write(radio_master, fr)
            t_w = time.time_ns()
            with lock:
                sent[i & 0xFFFF] = t_w
            prog.update()
            t_next += period
            d = t_next - time.monotonic()
            if d > 0:
                time.sleep(d)
        prog.close()
        time.sleep(1.0)
        if mode == "chain":
            # latency = gimbal command derived from the frame - write time of the frame;
            # the gimbal command's t_pub is taken when the line has been written.
            hops: dict[str, list[float]] = {h: [] for h in HOPS}
            with lock:
                for fid, t_w in sent.items():
                    rx = rx_by_frame.get(fid)
                    if rx and rx in first_line and t_w:
                        lat_ms.append((first_line[rx] - t_w) / 1e6)
                        stamps = (t_w, rx, fix_pub.get(rx), first_track.get(rx),
                                  first_setpoint.get(rx), first_line[rx])
                        if None not in stamps:
                            for h, a, b in zip(HOPS, stamps, stamps[1:]):
                                hops[h].append((b - a) / 1e6)
            stop_reader.set()
            for h in HOPS:
                if hops[h]:
                    _report(f"  hop {h}", hops[h])
        else:
            with lock:
                for fid, t_w in sent.items():
                    if fid in received:
                        lat_ms.append((received[fid] - t_w) / 1e6)
        _report(f"{mode} one-way latency", lat_ms)
        if mode == "ingest":
            print("target: p50 <= 0.5 ms, p99 <= 2 ms (original serial receive + parse: 1-5 ms)")
        else:
            print("target: p50 <= 1 ms, p99 <= 3 ms (original software share 2-7 ms, then its 200 Hz tick)")
        print(f"received {len(lat_ms)} of {n}")
        return lat_ms
    finally:
        bus.close()
        bus.session.close()
        for p in reversed(procs):
            p.stop()
        os.close(radio_master)
        if gimbal_master is not None:
            os.close(gimbal_master)


_BOOT0 = time.monotonic() - 1000.0


def _gpi_frame(w) -> tuple[bytes, int]:
    """A GLOBAL_POSITION_INT now of the same target (the autopilot's boot clock), and its boot ms."""
    now = time.time()
    north_m = 20.0 * (now - _T0) % 2000.0
    boot_ms = int((time.monotonic() - _BOOT0) * 1000)
    lat, lon = 47.0 + north_m / 111_195.0, 8.0 + 40.0 / 75_840.0
    return w.msg("global_position_int", boot_ms, round(lat * 1e7), round(lon * 1e7), 552_000, 52_000,
                 2000, 0, 0, 0), boot_ms


def run_sources(n: int, rate_hz: float, blocks: int = 4) -> dict:
    """The chain's latency per source, interleaved blocks in one run (see the module doc)."""
    from common.codec.mavlink_source import MavlinkWriter
    from services.operator import param_query
    print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = f"bench{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state"),
           "TRACKER_LOG": "WARNING"}
    procs = [ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")]
    assert wait_tcp_port(port), "router did not start"
    mrs_master, mrs_path = make_pty_pair()
    mav_master, mav_path = make_pty_pair()
    gimbal_master, gimbal_path = make_pty_pair()
    procs.append(ChildProcess("ingest", ["run", "ingest", "--set", f"port={mrs_path}"], env=env,
                              log_path=tmp / "ingest.log"))
    procs.append(ChildProcess("ingest-mavlink", ["run", "ingest", "--instance", "ingest-mavlink",
                                                 "--set", "source=mavlink", "--set", f"port={mav_path}"],
                              env=env, log_path=tmp / "ingest-mavlink.log"))
    site_cfg = tmp / "site.toml"
    site_cfg.write_text("[site]\nlat_deg = 47.0\nlon_deg = 8.0\nheight_m = 500.0\nheight_datum = 'hae'\n"
                        f"[gimbal]\nport = '{gimbal_path}'\narmed = true\n")
    for svc in ("estimator", "pointing", "gimbal"):
        procs.append(ChildProcess(svc, ["run", svc, "-c", str(site_cfg)], env=env, log_path=tmp / f"{svc}.log"))
    cfg = BusConfig(site=site, host="bench", connect=[ep])
    bus = Bus(open_session(cfg, stop=threading.Event()), cfg, "bench")
    lock = threading.Lock()
    stop_reader = threading.Event()
    first_line: dict[int, int] = {}
    rx_of: dict[tuple, int] = {}          # (source, frame key) -> t_rx of its fix
    w = MavlinkWriter(1, 1)
    lat_ms: dict[str, list[float]] = {"mrs": [], "mavlink": []}
    try:
        names = [p.name for p in procs if p.name != "router"]
        if not bus.wait_for_alive(names, 60):
            raise SystemExit(f"services did not come up: {names}; logs in {tmp}")

        def reader():                      # the gimbal controller: feedback at 200 Hz, commands drained
            import select
            from common.codec.gimbal_link import encode_feedback_v1
            t0 = time.monotonic()
            next_fb = t0
            while not stop_reader.is_set():
                now = time.monotonic()
                if now >= next_fb:
                    next_fb += 0.005
                    try:
                        os.write(gimbal_master, encode_feedback_v1(int((now - t0) * 1e6), 0.3, 0.0, 0.4, 0.0))
                    except OSError:
                        pass
                r, _, _ = select.select([gimbal_master], [], [], max(0.0, next_fb - time.monotonic()))
                if r:
                    try:
                        os.read(gimbal_master, 4096)
                    except OSError:
                        return
        threading.Thread(target=reader, daemon=True).start()

        def on_cmd(m, key):
            with lock:
                if m.fix_t_rx_ns and m.fix_t_rx_ns not in first_line:
                    first_line[m.fix_t_rx_ns] = m.t_pub_ns

        def on_fix(m, key):
            k = (m.source, m.frame_id if m.source == "mrs" else m.timestamp_ms)
            with lock:
                rx_of[k] = m.t_rx_ns
        bus.subscribe(T.GIMBAL_COMMAND, on_cmd)
        bus.subscribe(T.RADIO_FIX, on_fix)
        time.sleep(1.0)
        period = 1.0 / rate_hz
        per_block = max(1, n // blocks)
        prog = Progress(2 * blocks * per_block, "latency (sources)")
        i_mrs = 0
        for b in range(2 * blocks):
            src = "mrs" if b % 2 == 0 else "mavlink"
            if not param_query(bus, "estimator", "set", "target_source", src):
                raise SystemExit("the estimator did not answer the parameter request")
            sent: dict[tuple, int] = {}
            warm = 20                      # the track (re)initialises on the new target first
            t_next = time.monotonic()
            for i in range(warm + per_block):
                if src == "mrs":
                    fr, key = _gps_frame(i_mrs), i_mrs & 0xFFFF
                    i_mrs += 1
                    os.write(mrs_master, fr)
                else:
                    fr, key = _gpi_frame(w)
                    os.write(mav_master, fr)
                t_w = time.time_ns()
                if i >= warm:
                    sent[(src, key)] = t_w
                    prog.update()
                t_next += period
                d = t_next - time.monotonic()
                if d > 0:
                    time.sleep(d)
            time.sleep(0.5)
            with lock:
                for k, t_w in sent.items():
                    rx = rx_of.get(k)
                    if rx and rx in first_line:
                        lat_ms[src].append((first_line[rx] - t_w) / 1e6)
        prog.close()
        for src, label in (("mrs", "MRS beacon v2 frame"), ("mavlink", "MAVLink GLOBAL_POSITION_INT")):
            if lat_ms[src]:
                _report(f"chain latency, {label} -> gimbal command", lat_ms[src])
            print(f"  {src}: {len(lat_ms[src])} of {blocks * per_block} fixes matched to a command")
        return lat_ms
    finally:
        stop_reader.set()
        bus.close()
        bus.session.close()
        for p in reversed(procs):
            p.stop()
        for fd in (mrs_master, mav_master, gimbal_master):
            os.close(fd)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("ingest", "chain", "sources"), default="ingest")
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--rate-hz", type=float, default=50.0)


def main(args) -> int:
    if args.mode == "sources":
        run_sources(args.frames, args.rate_hz)
        return 0
    run(args.mode, args.frames, args.rate_hz)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
