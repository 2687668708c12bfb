"""What one message costs on the bus: CPU per message sent and received.

    tracker bench bus [--rates 200,1000] [--seconds 8] [--payload-bytes 300]

A router (`tracker router`), one publishing and one subscribing process,
each a real process on this machine, through the project's own bus layer
(common/bus.py: a TypedPublisher of track/state, a TypedSubscriber that
decodes and validates). Each child reads its own CPU time
(getrusage, all threads) over the measuring window and reports it per
message. Cases: the subscriber's callback on Zenoh's own thread (`direct`,
what the control chain and the logger use) and handed to a Python thread
first (Zenoh's default). The figures are the floor under every service's
CPU (a service costs at least its messages in and out times these), so
`tracker bench system` can be read against them.

Figures, never pass/fail.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.machine import machine_line
from common import messages as M
from common import topics as T
from common.bus import Bus, BusConfig, open_session
from common.procs import REPO_ROOT, ChildProcess, free_tcp_port, wait_tcp_port
from common.progress import Progress


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _bus(ep: str, site: str, name: str) -> Bus:
    cfg = BusConfig(site=site, host="bench", connect=[ep])
    return Bus(open_session(cfg, stop=threading.Event()), cfg, name)


def child_sub(ep: str, site: str, seconds: float, direct: bool) -> dict:
    bus = _bus(ep, site, "sub")
    n = [0]
    sub = bus.subscribe(T.TRACK_STATE, lambda m, k: n.__setitem__(0, n[0] + 1), direct=direct)
    print("ready", flush=True)
    deadline = time.monotonic() + 60.0
    while n[0] == 0:            # the publisher starts once we are ready
        if time.monotonic() > deadline:
            return {"error": "no message from the publisher in 60 s"}
        time.sleep(0.01)
    time.sleep(0.5)             # settle
    n0, c0, t0 = n[0], _cpu_s(), time.monotonic()
    time.sleep(seconds)
    n1, c1, t1 = n[0], _cpu_s(), time.monotonic()
    sub.undeclare()
    return {"msgs": n1 - n0, "cpu_s": c1 - c0, "wall_s": t1 - t0,
            "decode_errors": bus.counters.decode_errors}


def child_pub(ep: str, site: str, seconds: float, rate_hz: float, payload_bytes: int) -> dict:
    bus = _bus(ep, site, "pub")
    pub = bus.publisher(T.TRACK_STATE)
    if not pub.wait_for_subscribers(30):
        return {"error": "no subscriber"}
    msg = M.TrackState(status="tracking", pos_enu_m=(1.0, 2.0, 3.0), vel_enu_mps=(4.0, 5.0, 6.0),
                       cov_m=[0.5] * 6)
    pad = max(0, payload_bytes - len(msg.encode()))
    msg.cov_m = [0.5] * (6 + pad // 9)
    period = 1.0 / rate_hz
    total = seconds + 1.5
    t_start = time.monotonic()
    i = 0
    c0 = None
    n0 = 0
    while True:
        now = time.monotonic()
        if now - t_start >= total:
            break
        if c0 is None and now - t_start >= 0.5:
            c0, n0, t0 = _cpu_s(), i, now
        pub.put(msg)
        i += 1
        d = t_start + i * period - time.monotonic()
        if d > 0:
            time.sleep(d)
    return {"msgs": i - n0, "cpu_s": _cpu_s() - c0, "wall_s": time.monotonic() - t0,
            "bytes": len(msg.encode())}


def run(rates: list[float], seconds: float, payload_bytes: int) -> list[dict]:
    print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-bus-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")
    out = []
    try:
        if not wait_tcp_port(port):
            raise SystemExit(f"router did not start; log in {tmp}")
        cases = [(r, d) for r in rates for d in (True, False)]
        with Progress(len(cases), "bus cost", "cases") as prog:
            for rate, direct in cases:
                site = f"busbench{os.getpid()}x{int(rate)}{int(direct)}"
                base = [sys.executable, "-m", "bench.bench_bus_cost", "--child", "--connect", ep,
                        "--site", site, "--seconds", str(seconds)]
                sub = subprocess.Popen(base + ["--role", "sub"] + (["--direct"] if direct else []),
                                       cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
                try:
                    if sub.stdout.readline().strip() != "ready":
                        raise SystemExit(f"the subscriber did not start (rc {sub.wait()})")
                    pub = subprocess.run(base + ["--role", "pub", "--rate-hz", str(rate),
                                                 "--payload-bytes", str(payload_bytes)],
                                         cwd=REPO_ROOT, capture_output=True, text=True,
                                         timeout=seconds + 60)
                    s_out, _ = sub.communicate(timeout=seconds + 90)
                finally:
                    if sub.poll() is None:
                        sub.kill()
                        sub.wait()
                rs = json.loads(s_out.strip().splitlines()[-1])
                rp = json.loads(pub.stdout.strip().splitlines()[-1])
                for side, r in (("subscriber", rs), ("publisher", rp)):
                    if "error" in r:
                        raise SystemExit(f"{side}: {r['error']}")
                out.append({"rate_hz": rate, "direct": direct, "sub": rs, "pub": rp})
                prog.update()
    finally:
        router.stop()
    print(f"payload {out[0]['pub'].get('bytes', '?')} B (a TrackState), through a router, "
          "CPU of each process over the window (all its threads)")
    print(f"{'rate Hz':>8} {'callback':>9} {'rx us/msg':>10} {'rx % core':>10} "
          f"{'tx us/msg':>10} {'tx % core':>10}")
    for r in out:
        s, p = r["sub"], r["pub"]
        print(f"{r['rate_hz']:8.0f} {'direct' if r['direct'] else 'thread':>9} "
              f"{s['cpu_s'] / max(s['msgs'], 1) * 1e6:10.1f} {s['cpu_s'] / s['wall_s'] * 100:10.2f} "
              f"{p['cpu_s'] / max(p['msgs'], 1) * 1e6:10.1f} {p['cpu_s'] / p['wall_s'] * 100:10.2f}")
    print("read: a service receiving N msg/s and sending M msg/s costs at least "
          "N x rx + M x tx of one core, before any work of its own")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rates", default="200,1000", help="message rates to try, Hz (comma-separated)")
    p.add_argument("--seconds", type=float, default=8.0, help="measuring window per case")
    p.add_argument("--payload-bytes", type=int, default=300)
    # internal: the child processes
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--role", choices=("sub", "pub"), help=argparse.SUPPRESS)
    p.add_argument("--connect", help=argparse.SUPPRESS)
    p.add_argument("--site", help=argparse.SUPPRESS)
    p.add_argument("--direct", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--rate-hz", type=float, default=1000.0, help=argparse.SUPPRESS)


def main(args) -> int:
    if args.child:
        if args.role == "sub":
            r = child_sub(args.connect, args.site, args.seconds, args.direct)
        else:
            r = child_pub(args.connect, args.site, args.seconds, args.rate_hz, args.payload_bytes)
        print(json.dumps(r), flush=True)
        os._exit(0)   # no teardown races with Zenoh's threads: the figures are out
    rates = [float(x) for x in args.rates.split(",") if x]
    run(rates, args.seconds, args.payload_bytes)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
