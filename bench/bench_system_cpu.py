"""CPU of every process of a running system, per service (figures, not pass/fail).

    tracker bench system [--window 10] [--pids PID ...] [--match services.cli] [--json]
    python -m bench.bench_system_cpu --window 30

Reads utime + stime from /proc/<pid>/stat (all threads of the process) at
the start and the end of a window and prints, per process and per service,
the CPU used over the window as % of one core, with the resident memory.
Without --pids it finds the processes whose command line contains
'services.cli' (every `tracker` child: routers, services, simulators,
supervisors), in every network namespace (it reads /proc). The lead runs
it beside a full system, e.g. `tracker sim --headless` in another terminal
or a three-host lab; the issue's target is the services without viz and
the simulators under 20 % of one core together, printed as its own line.

Linux only (/proc).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

from bench.machine import machine_line

CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
SIMULATORS = ("sim-beacon", "sim-gimbal", "sim-camera", "sim-system")
NOT_IN_TARGET = ("viz",) + SIMULATORS


@dataclass
class Sample:
    pid: int
    ticks: int        # utime + stime, clock ticks
    rss_bytes: int
    t_s: float        # monotonic time of the reading


def read_cmdline(pid: int) -> list[str]:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        return []


def read_sample(pid: int) -> Sample | None:
    """utime+stime and RSS of `pid`, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        with open(f"/proc/{pid}/statm") as f:
            rss_pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    # the command name may contain spaces and parentheses: split after the last ')'
    fields = stat.rsplit(")", 1)[1].split()
    # fields[0] is field 3 (state); utime and stime are fields 14 and 15
    if fields[0] == "Z":
        return None
    return Sample(pid, int(fields[11]) + int(fields[12]), rss_pages * PAGE, time.monotonic())


def service_name(argv: list[str]) -> str:
    """A readable name for a `tracker` process from its command line."""
    try:
        i = argv.index("services.cli")
        rest = argv[i + 1:]
    except ValueError:
        rest = argv[1:]
    if not rest:
        return os.path.basename(argv[0]) if argv else "?"
    cmd = rest[0]
    if cmd == "run" and len(rest) > 1:
        if "--instance" in rest:
            j = rest.index("--instance")
            if j + 1 < len(rest) and rest[j + 1] != rest[1]:
                return f"{rest[1]}:{rest[j + 1]}"
        return rest[1]
    if cmd == "sim":
        return f"sim-{rest[1]}" if len(rest) > 1 and not rest[1].startswith("-") else "sim-system"
    if cmd == "up":
        return "supervisor"
    return cmd


def _netns_names() -> dict[int, str]:
    """inode -> name of the named network namespaces (ip netns add ...)."""
    out = {}
    try:
        for name in os.listdir("/run/netns"):
            try:
                out[os.stat(f"/run/netns/{name}").st_ino] = name
            except OSError:
                pass
    except OSError:
        pass
    return out


def host_of(pid: int, argv: list[str], netns: dict[int, str] | None = None) -> str:
    """The --host the process was given, else its named network namespace."""
    if "--host" in argv:
        j = argv.index("--host")
        if j + 1 < len(argv):
            return argv[j + 1]
    try:
        ino = os.stat(f"/proc/{pid}/ns/net").st_ino
    except OSError:
        return ""
    return (netns or {}).get(ino, "")


def _is_this_bench(argv: list[str]) -> bool:
    j = " ".join(argv)
    return "bench_system_cpu" in j or "services.cli bench system" in j


def find_pids(match: str) -> list[int]:
    """Pids whose command line contains `match` (this benchmark excluded)."""
    me = os.getpid()
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != me:
            argv = read_cmdline(int(d))
            if argv and match in " ".join(argv) and not _is_this_bench(argv):
                out.append(int(d))
    return sorted(out)


def measure(pids: list[int], window_s: float) -> list[dict]:
    """CPU over `window_s` of each pid alive at both ends of the window."""
    names = {p: read_cmdline(p) for p in pids}
    ns = _netns_names()
    hosts = {p: host_of(p, names[p], ns) for p in pids}
    first = {p: s for p in pids if (s := read_sample(p)) is not None}
    time.sleep(window_s)
    rows = []
    for p, s0 in first.items():
        s1 = read_sample(p)
        if s1 is None:
            rows.append({"pid": p, "service": service_name(names[p]), "host": hosts[p],
                         "cpu_pct": float("nan"), "rss_mb": float("nan"), "note": "exited"})
            continue
        dt = s1.t_s - s0.t_s
        cpu = (s1.ticks - s0.ticks) / CLK_TCK / dt * 100.0 if dt > 0 else float("nan")
        rows.append({"pid": p, "service": service_name(names[p]), "host": hosts[p],
                     "cpu_pct": cpu, "rss_mb": s1.rss_bytes / 1e6, "note": ""})
    return rows


def summarize(rows: list[dict]) -> dict:
    per: dict[str, dict] = {}
    for r in rows:
        if r["note"]:
            continue
        base = r["service"].split(":")[0]
        d = per.setdefault(base, {"processes": 0, "cpu_pct": 0.0, "rss_mb": 0.0})
        d["processes"] += 1
        d["cpu_pct"] += r["cpu_pct"]
        d["rss_mb"] += r["rss_mb"]
    total = sum(d["cpu_pct"] for d in per.values())
    infra = ("router", "supervisor")
    target = sum(d["cpu_pct"] for n, d in per.items() if n not in NOT_IN_TARGET + infra)
    target_with_infra = sum(d["cpu_pct"] for n, d in per.items() if n not in NOT_IN_TARGET)
    return {"per_service": per, "total_cpu_pct": total, "services_cpu_pct": target,
            "services_and_routers_cpu_pct": target_with_infra}


def print_table(rows: list[dict], summary: dict, window_s: float) -> None:
    print(machine_line())
    print(f"CPU over a {window_s:g} s window, % of one core (utime+stime from /proc/<pid>/stat)")
    print(f"{'pid':>7}  {'host':<10} {'process':<22} {'cpu %':>7} {'rss MB':>8}")
    for r in sorted(rows, key=lambda r: (r["host"], r["service"])):
        cpu = "   -   " if r["note"] else f"{r['cpu_pct']:7.2f}"
        rss = "" if r["note"] else f"{r['rss_mb']:8.1f}"
        print(f"{r['pid']:>7}  {r['host'] or '-':<10} {r['service']:<22} {cpu:>7} {rss:>8} {r['note']}")
    print()
    print(f"{'service':<22} {'procs':>5} {'cpu %':>7} {'rss MB':>8}")
    for name, d in sorted(summary["per_service"].items(), key=lambda kv: -kv[1]["cpu_pct"]):
        print(f"{name:<22} {d['processes']:>5} {d['cpu_pct']:7.2f} {d['rss_mb']:8.1f}")
    print()
    print(f"total, every process:                         {summary['total_cpu_pct']:7.2f} % of one core")
    print(f"services without viz, simulators, routers:    {summary['services_cpu_pct']:7.2f} % "
          f"(target < 20 %)")
    print(f"... the same plus routers and supervisors:    {summary['services_and_routers_cpu_pct']:7.2f} %")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--window", type=float, default=10.0, help="measurement window, s (default 10)")
    p.add_argument("--pids", type=int, nargs="+", help="measure these pids (default: scan /proc)")
    p.add_argument("--match", default="services.cli",
                   help="scan for command lines containing this (default services.cli)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def main(args: argparse.Namespace) -> int:
    if not os.path.isdir("/proc/self"):
        print("bench system: needs Linux /proc", file=sys.stderr)
        return 2
    pids = args.pids or find_pids(args.match)
    if not pids:
        print(f"bench system: no process whose command line contains {args.match!r}; "
              f"start the system first (e.g. tracker sim --headless) or give --pids", file=sys.stderr)
        return 1
    rows = measure(pids, args.window)
    summary = summarize(rows)
    if args.json:
        print(json.dumps({"window_s": args.window, "processes": rows, **summary}, default=str))
    else:
        print_table(rows, summary, args.window)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m bench.bench_system_cpu", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
