"""Does a crowd of remote subscribers disturb the control loop?

Runs beacon sim -> ingest -> estimator -> pointing -> gimbal -> gimbal sim
(real processes, one router), and measures for a window: the number of
gimbal commands, the largest gap between consecutive commands, and the
information latency (ingest receive time of a fix -> the first gimbal
command derived from it, by the provenance fields) p50/p99. Then starts N
subscriber processes following track/state, pointing/setpoint and
gimbal/feedback (`tracker echo` into /dev/null) plus one subscriber that
stalls in its callback forever, and measures the same again.

Run: tracker bench subscribers [--n 20] [--window-s 20]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.machine import machine_line
from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.models.scenario import load_scenario
from common.procs import REPO_ROOT, ChildProcess, free_tcp_port, wait_tcp_port
from common.progress import Progress

STALL_SCRIPT = """
import sys, threading, time
sys.path.insert(0, {root!r})
from common import topics as T
from common.bus import Bus, BusConfig, open_session
cfg = BusConfig(site={site!r}, host="staller", connect=[{ep!r}])
bus = Bus(open_session(cfg), cfg, "staller")
def stall(m, k):
    time.sleep(3600)   # never returns: this session's delivery is stuck
for t in (T.TRACK_STATE, T.POINTING_SETPOINT, T.GIMBAL_FEEDBACK, T.GIMBAL_COMMAND):
    bus.subscribe(t, stall)
print("stalled", flush=True)
time.sleep(3600)
"""


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))] if xs else float("nan")


def measure(bus: Bus, window_s: float, label: str) -> dict:
    cmds = []
    lock = threading.Lock()

    def on_cmd(m, k):
        with lock:
            cmds.append((m.t_pub_ns, m.fix_t_rx_ns))

    sub = bus.subscribe(T.GIMBAL_COMMAND, on_cmd)
    prog = Progress(window_s, label)
    t_end = time.monotonic() + window_s
    while time.monotonic() < t_end:
        time.sleep(0.5)
        prog.set(window_s - (t_end - time.monotonic()))
    prog.close()
    sub.undeclare()
    with lock:
        c = sorted(cmds)
    gaps = [(b[0] - a[0]) / 1e6 for a, b in zip(c, c[1:])]
    first: dict[int, int] = {}
    for t, rx in c:
        if rx and rx not in first:
            first[rx] = t
    lat = [(t - rx) / 1e6 for rx, t in first.items()]
    return {"commands": len(c), "rate_hz": len(c) / window_s, "max_gap_ms": max(gaps) if gaps else float("nan"),
            "lat_p50_ms": _pct(lat, 50), "lat_p99_ms": _pct(lat, 99), "n_lat": len(lat)}


def run(n_subs: int, window_s: float) -> None:
    print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-subs-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = f"subs{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state"),
           "TRACKER_LOG": "WARNING"}
    procs = [ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")]
    extra: list = []
    bus = None
    try:
        assert wait_tcp_port(port), "router did not start"
        sc = load_scenario("circle")
        s = sc.site
        radio, gimbal = tmp / "radio.pty", tmp / "gimbal.pty"
        procs.append(ChildProcess("sim-beacon", ["sim", "beacon", "--scenario", "circle", "--link", str(radio),
                                                 "--duration", "3600"], env=env, log_path=tmp / "b.log"))
        procs.append(ChildProcess("sim-gimbal", ["sim", "gimbal", "--scenario", "circle", "--link", str(gimbal)],
                                  env=env, log_path=tmp / "g.log"))
        assert wait_until(lambda: radio.exists() and gimbal.exists(), 30)
        cfg = tmp / "cfg.toml"
        cfg.write_text(f"{s.toml()}[ingest]\nport = '{radio}'\n[gimbal]\nport = '{gimbal}'\narmed = true\n")
        for name in ("ingest", "estimator", "pointing", "gimbal"):
            procs.append(ChildProcess(name, ["run", name, "-c", str(cfg)], env=env, log_path=tmp / f"{name}.log"))
        bcfg = BusConfig(site=site, host="bench", connect=[ep])
        bus = Bus(open_session(bcfg, stop=threading.Event()), bcfg, "bench")
        assert bus.wait_for_alive(["ingest", "estimator", "pointing", "gimbal", "sim-beacon"], 60)
        time.sleep(5.0)  # settle
        base = measure(bus, window_s, "baseline")
        for i in range(n_subs):
            topic = ("track/state", "pointing/setpoint", "gimbal/feedback")[i % 3]
            extra.append(subprocess.Popen([sys.executable, "-m", "services.cli", "echo", topic,
                                           "--connect", ep, "--site", site], cwd=REPO_ROOT,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        staller = subprocess.Popen([sys.executable, "-c", STALL_SCRIPT.format(root=str(REPO_ROOT), site=site, ep=ep)],
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        extra.append(staller)
        staller.stdout.readline()
        time.sleep(3.0)
        loaded = measure(bus, window_s, f"{n_subs} subscribers + 1 stalled")
        print(f"\n{'':<28} {'commands':>9} {'rate Hz':>8} {'max gap ms':>11} {'lat p50 ms':>11} {'lat p99 ms':>11}")
        for label, r in (("without subscribers", base), (f"{n_subs} subscribers + 1 stalled", loaded)):
            print(f"{label:<28} {r['commands']:9d} {r['rate_hz']:8.1f} {r['max_gap_ms']:11.2f} "
                  f"{r['lat_p50_ms']:11.3f} {r['lat_p99_ms']:11.3f}")
        print("(information latency: ingest receive of a fix -> first gimbal command derived from it)")
    finally:
        for p in extra:
            p.kill()
            p.wait()
        if bus is not None:
            bus.close()
            bus.session.close()
        for p in reversed(procs):
            p.stop()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=20, help="remote subscriber processes (default 20)")
    p.add_argument("--window-s", type=float, default=20.0)


def main(args) -> int:
    run(args.n, args.window_s)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
