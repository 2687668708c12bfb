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

The chain also runs the floor, interleaved with ours (--runs, default 5;
--runs 0: ours only): the same pty write -> read hop, then four bare
zenoh-python processes (bench/zenoh_floor_relay.py, no project code)
relaying payloads of our messages' sizes in their callbacks, with the same
Zenoh configuration (client mode, the project's ZENOH_RUNTIME threads,
control-class publishers), through the same `tracker router`, at the same
rate, with this process subscribed to every stage as it is to ours. It
prints, per hop and in total, the median over the runs of each run's p50
and p99, for ours and the floor, and the ratios ours / floor (issue #21's
targets: p50 <= 1.2x, p99 <= 1.5x).

Clocks: one host, time.time_ns() on both sides.
Run: tracker bench latency [--mode ingest|chain|sources] [--frames N] [--rate-hz R] [--runs 5] [--peers]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.machine import machine_line
from common import messages as M
from common import topics as T
from common.bus import ZENOH_RUNTIME_DEFAULT, Bus, BusConfig, open_session, wait_until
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

# the target circles at 20 m/s on a 300 m radius about a point 340 m north
# and 40 m east of the site: a smooth path for as long as the bench runs (a
# path that jumped back to its start would be refused by the estimator's gate
# until the track is lost, lost_after_s, and every frame of that stretch
# would go missing from the chain)
_CIRCLE_R_M = 300.0
_CIRCLE_SPEED_MPS = 20.0


def _target_now() -> tuple[float, float, float, float, float]:
    """(now as UNIX s, north m, east m, north velocity m/s, east velocity m/s)."""
    now = time.time()
    a = _CIRCLE_SPEED_MPS / _CIRCLE_R_M * (now - _T0)
    north_m = 340.0 - _CIRCLE_R_M * math.cos(a)
    east_m = 40.0 + _CIRCLE_R_M * math.sin(a)
    return (now, north_m, east_m,
            _CIRCLE_SPEED_MPS * math.sin(a), _CIRCLE_SPEED_MPS * math.cos(a))


def _gps_frame(i: int) -> bytes:
    """A fix now of the circling target."""
    now, north_m, east_m, vn, ve = _target_now()
    itow = int((now + 18 - 315964800) * 1000) % 604_800_000
    return encode_v2(beacon_id=1, frame_id=i & 0xFFFF, timestamp_ms=int((now - _T0) * 1000),
                     itow_ms=itow, lat_deg=47.0 + north_m / 111_195.0, lon_deg=8.0 + east_m / 75_840.0,
                     alt_hae_m=600.0, alt_msl_m=552.0, vel_ned_mps=(vn, ve, 0.0))


# the chain's stages, each measured from the previous stage's timestamp
HOPS = ("pty write -> ingest read", "ingest read -> fix published",
        "fix -> track published", "track -> setpoint published",
        "setpoint -> command written")


def run(mode: str, n: int, rate_hz: float, verbose: bool = True,
        peers: bool = False) -> tuple[list[float], dict]:
    """Ours: (one-way latencies in ms, {hop: latencies in ms} for the chain).
    peers: the chain's services are Zenoh peers (connected to the router,
    each listening on a loopback port of its own, so they link directly)."""
    if verbose:
        print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = f"bench{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state"),
           "TRACKER_LOG": "WARNING"}
    procs = [ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")]
    assert wait_tcp_port(port, 60), "router did not start"
    radio_master, radio_path = make_pty_pair()

    def peer_args() -> list[str]:
        return ["--mode", "peer", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"] if peers else []
    procs.append(ChildProcess("ingest", ["run", "ingest", "--set", f"port={radio_path}", *peer_args()],
                              env=env, log_path=tmp / "ingest.log"))
    gimbal_master = None
    if mode == "chain":
        gimbal_master, gimbal_path = make_pty_pair()
        site_cfg = tmp / "site.toml"
        site_cfg.write_text(
            "[site]\nlat_deg = 47.0\nlon_deg = 8.0\nheight_m = 500.0\nheight_datum = 'hae'\n"
            f"[gimbal]\nport = '{gimbal_path}'\narmed = true\n")
        for svc in ("estimator", "pointing", "gimbal"):
            procs.append(ChildProcess(svc, ["run", svc, "-c", str(site_cfg), *peer_args()], env=env,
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
                if len(lat_ms) < n:
                    # where the missing frames stopped, and when (a contiguous run of
                    # them is one stall: a process or a link that stopped for a while)
                    stage = {"decoded": 0, "tracked": 0, "pointed": 0, "commanded": 0}
                    missing = []
                    for fid in range(n):
                        rx = rx_by_frame.get(fid & 0xFFFF)
                        got = (rx is not None, rx in first_track, rx in first_setpoint, rx in first_line)
                        for k, g in zip(stage, got):
                            stage[k] += g
                        if not got[3]:
                            missing.append(fid)
                    print(f"    incomplete: of {n} frames {', '.join(f'{v} {k}' for k, v in stage.items())}; "
                          f"the missing ones from frame {missing[0]} to {missing[-1]} "
                          f"({(missing[-1] - missing[0]) / rate_hz:.2f} s)", flush=True)
            stop_reader.set()
            if verbose:
                for h in HOPS:
                    if hops[h]:
                        _report(f"  hop {h}", hops[h])
        else:
            hops = {}
            with lock:
                for fid, t_w in sent.items():
                    if fid in received:
                        lat_ms.append((received[fid] - t_w) / 1e6)
        if verbose:
            _report(f"{mode} one-way latency", lat_ms)
            if mode == "ingest":
                print("target: p50 <= 0.5 ms, p99 <= 2 ms (original serial receive + parse: 1-5 ms)")
            else:
                print("target: p50 <= 1 ms, p99 <= 3 ms (original software share 2-7 ms, then its "
                      "200 Hz tick)")
            print(f"received {len(lat_ms)} of {n}")
        return lat_ms, hops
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
    _, north_m, east_m, vn, ve = _target_now()
    boot_ms = int((time.monotonic() - _BOOT0) * 1000)
    lat, lon = 47.0 + north_m / 111_195.0, 8.0 + east_m / 75_840.0
    return w.msg("global_position_int", boot_ms, round(lat * 1e7), round(lon * 1e7), 552_000, 52_000,
                 round(vn * 100), round(ve * 100), 0, 0), boot_ms


def run_sources(n: int, rate_hz: float, blocks: int = 4) -> dict:
    """The chain's latency per source, interleaved blocks in one run (see the module doc)."""
    from common.codec.mavlink_source import MavlinkWriter
    from common.param_client import param_query
    print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = f"bench{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state"),
           "TRACKER_LOG": "WARNING"}
    procs = [ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")]
    assert wait_tcp_port(port, 60), "router did not start"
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


def _message_sizes() -> list[int]:
    """Encoded sizes of the chain's messages (fix, track, setpoint, command)
    as the services fill them, for the floor's payloads."""
    now = time.time_ns()
    hdr = dict(seq=123456, t_sample_ns=now, t_pub_ns=now)
    fix = M.BeaconFix(**hdr, beacon_id=1, frame_id=40000, frame_version=2, time_source="gps",
                      t_rx_ns=now, t_gps_ns=now, timestamp_ms=123456, lat_deg=47.001, lon_deg=8.001,
                      alt_msl_m=552.1, alt_hae_m=600.2, vel_enu_mps=(0.1, 20.0, -0.3), fix_type=3,
                      fix_valid=True, hdop=0.8, h_acc_m=1.2, v_acc_m=2.1, s_acc_mps=0.3, num_sv=14)
    trk = M.TrackState(**hdr, status="tracking", pos_enu_m=(40.1, 500.2, 100.3),
                       vel_enu_mps=(0.1, 20.0, -0.3), cov_m=[0.123456789] * 36, updated=True,
                       fix_seq=123456, fix_frame_id=40000, fix_t_sample_ns=now, fix_age_s=0.01,
                       fix_t_rx_ns=now)
    sp = M.GimbalSetpoint(**hdr, el_shaft_rad=0.2, az_shaft_rad=0.08, el_rate_rad_s=0.01,
                          az_rate_rad_s=0.04, lead_enu_m=(40.2, 501.0, 100.1), slant_range_m=510.2,
                          mode="track", latency_s=0.05, track_seq=123456, track_t_sample_ns=now,
                          fix_t_rx_ns=now)
    cmd = M.GimbalCommand(**hdr, el_shaft_rad=0.2, az_shaft_rad=0.08, line="E0.200000\nA0.080000\n",
                          state="following", setpoint_seq=123456, setpoint_t_pub_ns=now,
                          track_seq=123456, fix_t_rx_ns=now)
    return [len(m.encode()) for m in (fix, trk, sp, cmd)]


FLOOR_RELAY = Path(__file__).resolve().parent / "zenoh_floor_relay.py"


def run_floor(n: int, rate_hz: float) -> tuple[list[float], dict]:
    """The floor: the same pty hop, then four bare zenoh-python processes
    relaying payloads of our sizes through a `tracker router` at the same
    rate. Returns (one-way latencies, {hop: latencies}) in ms, as run()."""
    import select
    import zenoh
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-floor-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    base = f"floor{os.getpid()}x{port}"
    keys = [f"{base}/fix", f"{base}/track", f"{base}/setpoint", f"{base}/command"]
    sizes = _message_sizes()
    frame_len = len(_gps_frame(0))
    router = ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")
    assert wait_tcp_port(port, 60), "router did not start"
    radio_master, radio_path = make_pty_pair()
    gimbal_master, gimbal_path = make_pty_pair()
    env = dict(os.environ, ZENOH_RUNTIME=os.environ.get("ZENOH_RUNTIME") or ZENOH_RUNTIME_DEFAULT)
    env.pop("PYTHONPATH", None)                       # no project code in the relays
    stages = [["first", ep, keys[0], str(sizes[0]), "--pty", radio_path, "--frame-len", str(frame_len)],
              ["relay", ep, keys[1], str(sizes[1]), "--key-in", keys[0]],
              ["relay", ep, keys[2], str(sizes[2]), "--key-in", keys[1]],
              ["last", ep, keys[3], str(sizes[3]), "--key-in", keys[2], "--pty", gimbal_path]]
    relays = [subprocess.Popen([sys.executable, str(FLOOR_RELAY), *a], env=env, cwd=tmp,
                               stdout=open(tmp / f"relay{i}.log", "w"), stderr=subprocess.STDOUT,
                               start_new_session=True) for i, a in enumerate(stages)]
    cfg = BusConfig(site="floor", host="bench", connect=[ep])
    session = open_session(cfg, stop=threading.Event())
    lock = threading.Lock()
    done: dict[int, list[int]] = {}
    stop = threading.Event()

    def on_cmd(sample):
        b = sample.payload.to_bytes()
        st = list(__import__("struct").unpack_from(f"<{b[0]}q", b, 1))
        with lock:
            done.setdefault(st[0], st[1:])

    subs = [session.declare_subscriber(k, (on_cmd if k == keys[3] else (lambda s: None)))
            for k in keys]                               # every stage, as in ours

    def drain():
        while not stop.is_set():
            r, _, _ = select.select([gimbal_master], [], [], 0.2)
            if r:
                try:
                    os.read(gimbal_master, 4096)
                except OSError:
                    return
    th = threading.Thread(target=drain, daemon=True)
    th.start()
    sent: dict[int, int] = {}
    try:
        def alive():
            return len(list(session.liveliness().get("floor/alive/**", timeout=0.5)))
        if not wait_until(lambda: alive() >= 4, 60, poll_s=0.2):
            raise SystemExit(f"floor relays did not come up; logs in {tmp}")

        def blob(i: int) -> bytes:
            return i.to_bytes(4, "little") + b"U" * (frame_len - 4)
        warm = 1_000_000
        while not done and warm < 1_000_200:           # until one frame makes it through
            os.write(radio_master, blob(warm))
            warm += 1
            time.sleep(0.05)
        time.sleep(0.5)
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for i in range(n):
            os.write(radio_master, blob(i))
            sent[i] = time.time_ns()
            t_next += period
            d = t_next - time.monotonic()
            if d > 0:
                time.sleep(d)
        time.sleep(1.0)
        lat_ms: list[float] = []
        hops: dict[str, list[float]] = {h: [] for h in HOPS}
        with lock:
            for i, t_w in sent.items():
                st = done.get(i)
                if st is None or len(st) != 5:
                    continue
                stamps = [t_w] + st
                lat_ms.append((stamps[-1] - t_w) / 1e6)
                for h, a, b in zip(HOPS, stamps, stamps[1:]):
                    hops[h].append((b - a) / 1e6)
        return lat_ms, hops
    finally:
        stop.set()
        for s_ in subs:
            s_.undeclare()
        session.close()
        for r in relays:
            r.terminate()
        for r in relays:
            try:
                r.wait(10)
            except subprocess.TimeoutExpired:
                r.kill()
                r.wait()
        router.stop()
        os.close(radio_master)
        os.close(gimbal_master)


def compare_chain(n: int, rate_hz: float, runs: int, with_peers: bool = False) -> dict:
    """Ours and the floor (and ours as peers), interleaved `runs` times;
    medians of the runs' p50 and p99 per hop and in total, and the ratios."""
    print(machine_line())
    print(f"chain vs floor: {runs} interleaved runs of {n} frames at {rate_hz:g} Hz each "
          f"(floor payloads {', '.join(map(str, _message_sizes()))} B)")
    names = ["ours", "floor"] + (["peers"] if with_peers else [])
    res: dict[str, list[dict]] = {k: [] for k in names}
    for k in range(runs):
        for name in names[k % len(names):] + names[:k % len(names)]:
            if name == "floor":
                lat, hops = run_floor(n, rate_hz)
            else:
                lat, hops = run("chain", n, rate_hz, verbose=False, peers=name == "peers")
            row = {"total": (_pct(lat, 50), _pct(lat, 99), len(lat))}
            row.update({h: (_pct(v, 50), _pct(v, 99), len(v)) for h, v in hops.items()})
            res[name].append(row)
            print(f"  run {k + 1} {name:<5}: p50 {row['total'][0]:.3f} ms p99 {row['total'][1]:.3f} ms "
                  f"({len(lat)} of {n})", flush=True)
    med = {name: {h: (statistics.median(r[h][0] for r in rows), statistics.median(r[h][1] for r in rows))
                  for h in ("total",) + HOPS} for name, rows in res.items()}
    print(f"{'hop':<30} {'ours p50':>9} {'floor p50':>9} {'ratio':>6}   {'ours p99':>9} "
          f"{'floor p99':>9} {'ratio':>6}")
    for h in HOPS + ("total",):
        o, f = med["ours"][h], med["floor"][h]
        print(f"{h:<30} {o[0]:9.3f} {f[0]:9.3f} {o[0] / f[0]:6.2f}   {o[1]:9.3f} {f[1]:9.3f} "
              f"{o[1] / f[1]:6.2f}")
    if with_peers:
        o, f = med["peers"]["total"], med["floor"]["total"]
        print(f"{'total, ours as peers':<30} {o[0]:9.3f} {f[0]:9.3f} {o[0] / f[0]:6.2f}   {o[1]:9.3f} "
              f"{f[1]:9.3f} {o[1] / f[1]:6.2f}")
        for h in HOPS:
            o = med["peers"][h]
            print(f"  peers {h:<24} {o[0]:9.3f}           {o[1]:9.3f}")
    print("(ms; medians over the runs of each run's p50 / p99; targets: total p50 ratio <= 1.2, "
          "p99 ratio <= 1.5)")
    return med


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("ingest", "chain", "sources"), default="ingest")
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--rate-hz", type=float, default=50.0)
    p.add_argument("--runs", type=int, default=5,
                   help="chain: interleaved runs of ours and the floor (0: ours only)")
    p.add_argument("--peers", action="store_true",
                   help="chain: also ours with the chain's services as Zenoh peers, interleaved")


def main(args) -> int:
    if args.mode == "sources":
        run_sources(args.frames, args.rate_hz)
        return 0
    if args.mode == "chain" and args.runs > 0:
        compare_chain(args.frames, args.rate_hz, args.runs, args.peers)
    else:
        run(args.mode, args.frames, args.rate_hz)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
