"""Fuzz worker (a child process of the harness): `python -m bench.fuzz.worker
TARGET MEM_CAP_MB [CPU_LIMIT_S]`. Reads lines "FIRST COUNT" on stdin, runs the target on
seeds FIRST .. FIRST+COUNT-1 and writes one JSON line per seed:
{"seed", "dt" (wall s), "cpu" (CPU s), "size", "wrong": [...], "crash": null | "..."}. The address
space is capped at what the imports took plus MEM_CAP_MB, so a blow-up is a
MemoryError here, not a machine out of memory."""

from __future__ import annotations

import json
import resource
import signal
import sys
import time
import traceback


def _vm_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


class _CpuLimit(Exception):
    pass


def _on_sigprof(signum, frame):
    raise _CpuLimit()


def main(argv: list[str]) -> int:
    from bench.fuzz.targets import TARGETS
    name, cap_mb = argv[0], int(argv[1])
    cpu_limit_s = float(argv[2]) if len(argv) > 2 else 0.0
    if cpu_limit_s > 0:
        # the per-input limit counts this process's CPU time (ITIMER_PROF), so
        # a loaded machine does not turn a slow input into a "hang"
        signal.signal(signal.SIGPROF, _on_sigprof)
    target = TARGETS[name]()
    cap = _vm_bytes() + cap_mb * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    out = sys.stdout
    out.write("ready\n")
    out.flush()
    for line in sys.stdin:
        first, count = (int(x) for x in line.split())
        for seed in range(first, first + count):
            t0, c0 = time.perf_counter(), time.process_time()
            crash, size, wrong, hang = None, 0, [], False
            try:
                if cpu_limit_s > 0:
                    signal.setitimer(signal.ITIMER_PROF, cpu_limit_s)
                try:
                    size, wrong = target.run(seed)
                finally:
                    if cpu_limit_s > 0:
                        signal.setitimer(signal.ITIMER_PROF, 0)
            except _CpuLimit:
                hang = True
            except MemoryError:
                crash = "MemoryError (memory cap)"
            except Exception as e:
                tb = traceback.extract_tb(e.__traceback__)[-1]
                crash = f"{type(e).__name__}: {str(e)[:120]} at {tb.filename.split('/')[-1]}:{tb.lineno}"
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            out.write(json.dumps({"seed": seed, "dt": dt, "cpu": cpu, "size": size, "wrong": wrong[:3],
                                  "n_wrong": len(wrong), "crash": crash, "hang": hang}) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
