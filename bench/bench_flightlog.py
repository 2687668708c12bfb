"""A whole simulated system for a while, then its flight log and its costs
(figures, never pass/fail).

    tracker bench flightlog [--seconds 120] [--spin] [--scenario circle] [--no-viz] [--no-optical] [--json]
    python -m bench.bench_flightlog --seconds 120 --spin

Runs `tracker sim --headless` (router, simulators, every service, the
logger and the viewer) in a fresh run directory on a site of its own, with
`--spin` another process spinning on one core the whole time (a busy
machine). After a warm-up it measures, over `--seconds`:

- CPU of every process of the run (utime + stime from /proc: CPU time, not
  a share of the busy machine), per service, and the services without the
  viewer, simulators and routers (issue #21's target: <= 20 % of one core);
- from the statuses in the flight log: the messages a second the logger and
  the viewer receive (target <= 150 each without the optical chain), and the
  gimbal's commands, setpoints and fill-in commands a second;

and, once the run has stopped, reads the flight log: records and sequence
gaps per topic per publisher (`tracker log info`'s accounting; target 0),
and the logger's own gap count.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.bench_system_cpu import measure, read_cmdline, service_name, summarize
from bench.machine import machine_line
from common import logfile as lf
from common import messages as M
from common.log_recorder import seq_of

ROOT = Path(__file__).resolve().parents[1]


def descendants(pid: int) -> list[int]:
    """Every live descendant of `pid` (from /proc/<pid>/stat's ppid)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            pass
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return sorted(out)


def _statuses(files: list[str]) -> dict[str, list[M.ServiceStatus]]:
    by: dict[str, list[M.ServiceStatus]] = {}
    for p in files:
        with lf.LogReader(p) as r:
            sid = next((t.id for t in r.header.topics if t.key == "svc/{host}/{instance}/status"), None)
            for rec in r:
                if rec.topic_id != sid:
                    continue
                try:
                    st = M.ServiceStatus.decode(bytes(rec.payload))
                except M.DecodeError:
                    continue
                by.setdefault(st.instance, []).append(st)
    return by


def rate_in_window(sts: list[M.ServiceStatus], counter: str, t0_ns: int, t1_ns: int) -> float:
    """A status counter's rate over [t0, t1] (by the statuses' publish times)."""
    w = [s for s in sts if t0_ns <= s.t_pub_ns <= t1_ns and counter in s.counters]
    if len(w) < 2 or w[-1].uptime_s <= w[0].uptime_s:
        return float("nan")
    return (w[-1].counters[counter] - w[0].counters[counter]) / (w[-1].uptime_s - w[0].uptime_s)


def run(seconds: float, warmup_s: float, scenario: str, spin: bool, viz: bool,
        optical: bool = True) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-flightlog-"))
    site = f"benchlog{os.getpid()}"
    duration = warmup_s + seconds + 60.0       # stopped once measured (SIGINT)
    cmd = [sys.executable, "-m", "services.cli", "sim", "--headless", "--scenario", scenario,
           "--duration", f"{duration:g}", "--run-dir", str(tmp), "--site", site]
    if not viz:
        cmd.append("--no-viz")
    if not optical:
        cmd.append("--no-optical")     # the camera still renders; nothing detects or subscribes
    env = dict(os.environ, PYTHONPATH=str(ROOT), TRACKER_STATE_DIR=str(tmp / "state"))
    spinner = None
    if spin:
        spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
    out = open(tmp / "sim.out", "w")
    sim = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
                           start_new_session=True)
    want = {"ingest", "estimator", "pointing", "gimbal", "zoom", "logger"} | ({"viz"} if viz else set())
    try:
        t_up = time.monotonic() + 120.0
        while time.monotonic() < t_up and sim.poll() is None:
            if want <= {service_name(read_cmdline(p)) for p in descendants(sim.pid)}:
                break
            time.sleep(0.5)
        else:
            raise SystemExit(f"the services did not all start within 120 s; see {tmp}/sim.out")
        time.sleep(warmup_s)
        pids = descendants(sim.pid)
        t0_ns = time.time_ns()
        rows = measure(pids, seconds)
        t1_ns = time.time_ns()
        summary = summarize(rows)
        time.sleep(1.0)
        os.killpg(sim.pid, signal.SIGINT)       # stops services, simulators, router in order
        sim.wait(timeout=90)
    finally:
        if spinner is not None:
            os.killpg(spinner.pid, signal.SIGKILL)
            spinner.wait()
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGKILL)
            sim.wait()
        out.close()
    files = lf.list_log_files(tmp / "logs")
    if not files:
        raise SystemExit(f"no flight log in {tmp}/logs; see {tmp}/sim.out")
    li = lf.info(files, seq_of=seq_of)
    sts = _statuses(files)
    rates = {}
    for inst, counter in (("logger", "msgs_in"), ("viz", "msgs_in"), ("gimbal", "commands_written"),
                          ("gimbal", "setpoints_in"), ("gimbal", "fill_in_commands")):
        rates[f"{inst}.{counter}"] = rate_in_window(sts.get(inst, []), counter, t0_ns, t1_ns)
    # the optical chain's own topics are counted apart (issue #21): what the logger and the
    # viewer receive of them directly, by the log's rates
    optical_hz = sum(t.rate_hz for k, t in li.topics.items()
                     if k.startswith("optical/") or k == "sim/frame")
    rates["logger.msgs_in_without_optical"] = rates["logger.msgs_in"] - optical_hz
    rates["viz.msgs_in_without_optical"] = rates["viz.msgs_in"] - sum(
        t.rate_hz for k, t in li.topics.items() if k.startswith("optical/"))
    per = summary["per_service"]
    summary["services_without_optical_cpu_pct"] = (summary["services_cpu_pct"]
                                                   - per.get("optical", {}).get("cpu_pct", 0.0))
    last_logger = sts.get("logger", [None])[-1]
    return {
        "run_dir": str(tmp), "scenario": scenario, "spin": spin, "window_s": seconds,
        "processes": rows, **summary, "rates_per_s": rates,
        "log_records": li.records, "log_duration_s": li.duration_s,
        "log_gaps_total": sum(t.gaps for t in li.topics.values()),
        "log_gaps": {k: t.gaps for k, t in li.topics.items() if t.gaps},
        "log_restarts": {k: t.seq_restarts for k, t in li.topics.items() if t.seq_restarts},
        "logger_gaps_total": last_logger.counters.get("gaps_total") if last_logger else None,
        "topics": {k: {"count": t.count, "rate_hz": t.rate_hz} for k, t in li.topics.items()},
    }


def print_report(r: dict) -> None:
    print(machine_line())
    print(f"tracker sim --headless, scenario {r['scenario']}, "
          f"{'with a process spinning on one core' if r['spin'] else 'no extra load'}; "
          f"window {r['window_s']:g} s; run dir {r['run_dir']}")
    print(f"{'service':<16} {'procs':>5} {'cpu %':>7}  (CPU time / window, % of one core)")
    for name, d in sorted(r["per_service"].items(), key=lambda kv: -kv[1]["cpu_pct"]):
        print(f"{name:<16} {d['processes']:>5} {d['cpu_pct']:7.2f}")
    print(f"services without viz, simulators, routers: {r['services_cpu_pct']:6.2f} %; without the "
          f"optical service too: {r['services_without_optical_cpu_pct']:6.2f} % (target <= 20 %)")
    rt = r["rates_per_s"]
    print(f"logger receives {rt['logger.msgs_in']:7.1f} msg/s, viewer {rt['viz.msgs_in']:7.1f} msg/s; "
          f"without the optical chain's topics {rt['logger.msgs_in_without_optical']:7.1f} and "
          f"{rt['viz.msgs_in_without_optical']:7.1f} (target <= 150 each)")
    print(f"gimbal: {rt['gimbal.commands_written']:6.1f} commands/s, {rt['gimbal.setpoints_in']:6.1f} "
          f"setpoints/s, {rt['gimbal.fill_in_commands']:6.1f} fill-ins/s")
    print(f"flight log: {r['log_records']} records over {r['log_duration_s']:.1f} s; sequence gaps "
          f"{r['log_gaps_total']} (target 0){': ' + str(r['log_gaps']) if r['log_gaps'] else ''}; "
          f"logger's own count {r['logger_gaps_total']}")
    if r["log_restarts"]:
        print(f"publisher restarts seen in the log: {r['log_restarts']}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=120.0, help="measurement window, s (default 120)")
    p.add_argument("--warmup", type=float, default=15.0, help="seconds before the window (default 15)")
    p.add_argument("--scenario", default="circle", help="scenario (default circle: v2 beacon, 10 Hz)")
    p.add_argument("--spin", action="store_true", help="another process spinning on one core meanwhile")
    p.add_argument("--no-viz", action="store_true", help="without the viewer")
    p.add_argument("--no-optical", action="store_true",
                   help="without the optical service (and so without its 200 Hz feedback subscription)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def main(args: argparse.Namespace) -> int:
    r = run(args.seconds, args.warmup, args.scenario, args.spin, not args.no_viz, not args.no_optical)
    if args.json:
        print(json.dumps(r, default=str))
    else:
        print_report(r)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m bench.bench_flightlog", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
