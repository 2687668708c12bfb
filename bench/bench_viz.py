"""What the viz service costs at the full message rates, and what it does to the bus.

A router and the viz service run as real processes; this process replays a
simulated circle flight (bench/make_viz_screenshot.py circle_records) in
real time, re-stamped: track/state and sim/truth at 100 Hz;
pointing/setpoint, gimbal/command, gimbal/feedback and sim/gimbal at
200 Hz; fixes 10 Hz, zoom 2 Hz, link 1 Hz, track events (~1 100 msg/s).

Figures:
  - the viz process's CPU (utime + stime from /proc/<pid>/stat over the
    measuring window, % of one core), its RSS, its drawing time per tick
    (from its status), what it drew and how much it decimated;
  - the .rrd growth rate (output "save");
  - one-way latency of track/state from this process to a probe subscriber
    in this process through the router, without and then with the viz
    subscribed: the viz must not raise the control path's latency.

Outputs: --output save (default; an .rrd in a temporary folder), serve (gRPC
server + web viewer, no browser connected), connect (push to a viewer
stand-in, `rerun --port P --save FILE`, started by the benchmark).

Run: .venv/bin/python -m bench.bench_viz [--seconds 20] [--output save|serve|connect]
         [--set draw_rate_hz=10 ...]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.machine import machine_line
from bench.make_viz_screenshot import circle_records
from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.procs import ChildProcess, free_tcp_port, wait_tcp_port

CLK_TCK = os.sysconf("SC_CLK_TCK")
SITE_TOML = ("site = {lat_deg = 47.3977, lon_deg = 8.5456, height_m = 480.0, height_datum = 'msl', "
             "geoid_sep_m = 48.0}\n")


def cpu_s(pid: int) -> float:
    """utime + stime of a process, seconds (/proc/<pid>/stat fields 14, 15)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))] if xs else float("nan")


class Replayer:
    """Replays circle records in real time, re-stamped, looping; measures the
    one-way latency of track/state to a probe subscriber."""

    def __init__(self, bus: Bus, seconds: float):
        # (topic, message, due offset ns, sample-time offset ns)
        self.records = [(n, m, t_rx, m.t_sample_ns) for n, m, t_rx in
                        circle_records(min(seconds, 60.0), t0_ns=0)]
        self.span_ns = self.records[-1][2] + 5_000_000
        self.pubs = {t.name: bus.publisher(t) for t in T.TOPICS
                     if t.name in {r[0] for r in self.records}}
        self.lat_ms: list[float] = []
        self.sent = 0
        self._lock = threading.Lock()
        bus.subscribe(T.TRACK_STATE, self._probe)

    def _probe(self, m, key) -> None:
        t = time.time_ns()
        with self._lock:
            self.lat_ms.append((t - m.t_pub_ns) / 1e6)

    def take_latencies(self) -> list[float]:
        with self._lock:
            out, self.lat_ms = self.lat_ms, []
        return out

    def run(self, seconds: float) -> None:
        t0 = time.monotonic()
        base_ns = time.time_ns()
        loop = 0
        while True:
            for name, msg, t_rx, t_sample in self.records:
                due = (loop * self.span_ns + t_rx) / 1e9
                if due > seconds:
                    return
                d = t0 + due - time.monotonic()
                if d > 0:
                    time.sleep(d)
                msg.t_sample_ns = base_ns + loop * self.span_ns + t_sample
                self.pubs[name].put(msg)
                self.sent += 1
            loop += 1


def run(seconds: float, output: str, overrides: list[str] | None = None) -> None:
    print(machine_line())
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-viz-"))
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = f"benchviz{os.getpid()}"
    env = {"TRACKER_CONNECT": ep, "TRACKER_SITE": site, "TRACKER_STATE_DIR": str(tmp / "state"),
           "TRACKER_LOG": "INFO"}
    router = ChildProcess("router", ["router", "--listen", ep], log_path=tmp / "router.log")
    procs = [router]
    assert wait_tcp_port(port), "router did not start"
    cfg = BusConfig(site=site, host="bench", connect=[ep])
    bus = Bus(open_session(cfg, stop=threading.Event()), cfg, "bench")
    rrd = tmp / "bench.rrd"
    viewer_port = free_tcp_port()
    out_cfg = {"save": f"save = '{rrd}'",
               "serve": f"serve = true\nserve_bind = '127.0.0.1'\ngrpc_port = {free_tcp_port()}\n"
                        f"web_port = {free_tcp_port()}",
               "connect": f"connect = 'rerun+http://127.0.0.1:{viewer_port}/proxy'"}[output]
    (tmp / "viz.toml").write_text(f"[viz]\n{SITE_TOML}{out_cfg}\n")
    statuses = []
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m), instance="viz")
    viewer = None
    try:
        if output == "connect":
            # a viewer stand-in that receives the push and writes it to a file (no GUI)
            viewer = subprocess.Popen([str(Path(sys.executable).parent / "rerun"), "--port", str(viewer_port),
                                       "--save", str(tmp / "viewer.rrd")], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True)
            assert wait_tcp_port(viewer_port, 20), "rerun --save did not start"
        rep = Replayer(bus, seconds)
        print(f"replaying {len(rep.records) / (rep.span_ns / 1e9):.0f} msg/s "
              f"(track/state, sim/truth 100 Hz; setpoint, command, feedback, sim/gimbal 200 Hz; "
              f"fixes 10 Hz; zoom 2 Hz; link 1 Hz)")
        base_s = min(10.0, seconds / 2)
        time.sleep(0.5)
        rep.run(base_s)
        base = rep.take_latencies()

        extra = [a for ov in overrides or [] for a in ("--set", ov)]
        viz = ChildProcess("viz", ["run", "viz", "-c", str(tmp / "viz.toml"), *extra], env=env,
                           log_path=tmp / "viz.log")
        procs.append(viz)
        if not bus.wait_for_alive(["viz"], 60):
            raise SystemExit(f"viz did not come up; log in {tmp}")
        wait_until(lambda: all(p.has_subscribers for p in rep.pubs.values()), 10)
        th = threading.Thread(target=rep.run, args=(seconds + 4.0,), daemon=True)
        th.start()
        time.sleep(3.0)                                   # warm-up
        rep.take_latencies()
        c0, w0, sent0 = cpu_s(viz.pid), time.monotonic(), rep.sent
        size0 = rrd.stat().st_size if rrd.exists() else 0
        n_status0 = len(statuses)
        rss0 = rss_mb(viz.pid)
        time.sleep(seconds)
        c1, w1, sent1 = cpu_s(viz.pid), time.monotonic(), rep.sent
        size1 = rrd.stat().st_size if rrd.exists() else 0
        with_viz = rep.take_latencies()
        rss = rss_mb(viz.pid)
        th.join()
        window = statuses[n_status0:]
        print(f"viz output: {output}" + (f" ({', '.join(overrides)})" if overrides else ""))
        print(f"viz CPU: {100 * (c1 - c0) / (w1 - w0):.1f} % of one core over {w1 - w0:.1f} s "
              f"({(sent1 - sent0) / (w1 - w0):.0f} msg/s offered); RSS {rss0:.0f} -> {rss:.0f} MB")
        if window:
            draws = [s.info.get("draw_ms_mean", float("nan")) for s in window]
            dmax = max(s.info.get("draw_ms_max", 0.0) for s in window)
            c_first, c_last = window[0].counters, window[-1].counters
            dt = (window[-1].t_pub_ns - window[0].t_pub_ns) / 1e9 or 1.0
            drawn = (c_last.get("drawn", 0) - c_first.get("drawn", 0)) / dt
            recv = (c_last.get("received", 0) - c_first.get("received", 0)) / dt
            print(f"viz drawing: {sum(draws) / len(draws):.2f} ms per tick (mean), {dmax:.2f} ms max; "
                  f"drew {drawn:.0f} msg/s of {recv:.0f} received "
                  f"(queue drops {c_last.get('queue_dropped', 0)}, errors {c_last.get('draw_errors', 0)})")
        if output == "save":
            print(f"rrd growth: {(size1 - size0) / 1024 / (w1 - w0):.1f} kB/s "
                  f"({(size1 - size0) / 1024 / 1024 / (w1 - w0) * 3600:.0f} MB per hour)")
        for name, lat in (("without viz", base), ("with viz", with_viz)):
            print(f"track/state one-way latency {name}: n={len(lat)} p50={_pct(lat, 50):.3f} ms "
                  f"p99={_pct(lat, 99):.3f} ms max={max(lat, default=float('nan')):.3f} ms")
    finally:
        bus.close()
        bus.session.close()
        for p in reversed(procs):
            p.stop()
        if viewer is not None:
            os.killpg(viewer.pid, signal.SIGINT)     # `rerun` runs the binary as its child
            viewer.wait(10)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=20.0, help="measuring window (default 20 s)")
    p.add_argument("--output", choices=("save", "serve", "connect"), default="save")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a viz config override, e.g. draw_rate_hz=10 (repeatable)")


def main(args) -> int:
    run(args.seconds, args.output, args.set)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
