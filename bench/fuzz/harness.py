"""The fuzz harness's parent side: runs a target's seeds in a child process
(bench.fuzz.worker), one time limit per input, and restarts the child after
a hang (killed) or a death. Pure bookkeeping; the child does the parsing."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Finding:
    kind: str          # "crash", "hang", "wrong"
    seed: int
    detail: str


@dataclass
class Report:
    target: str
    inputs: int = 0
    crashes: int = 0
    hangs: int = 0
    wrong: int = 0                       # inputs with at least one wrong acceptance
    slowest_s: float = 0.0                # CPU seconds of the slowest input
    slowest_seed: int = -1
    slowest_size: int = 0
    bytes: int = 0
    wall_s: float = 0.0
    findings: list[Finding] = field(default_factory=list)

    def add(self, kind: str, seed: int, detail: str) -> None:
        if len(self.findings) < 50:
            self.findings.append(Finding(kind, seed, detail))


class _Worker:
    def __init__(self, target: str, mem_cap_mb: int, python: str, cpu_limit_s: float):
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.p = subprocess.Popen([python, "-m", "bench.fuzz.worker", target, str(mem_cap_mb),
                                   str(cpu_limit_s)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                  cwd=str(ROOT), env=env, text=True, bufsize=1)
        self._pending = ""

    def readline(self, timeout_s: float) -> str | None:
        """One line, "" at EOF (the child died), None on timeout."""
        deadline = time.monotonic() + timeout_s
        fd = self.p.stdout.fileno()
        while "\n" not in self._pending:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            r, _, _ = select.select([fd], [], [], left)
            if not r:
                return None
            chunk = os.read(fd, 65536).decode()
            if not chunk:
                return ""
            self._pending += chunk
        line, self._pending = self._pending.split("\n", 1)
        return line

    def send(self, first: int, count: int) -> bool:
        try:
            self.p.stdin.write(f"{first} {count}\n")
            self.p.stdin.flush()
            return True
        except (BrokenPipeError, OSError):
            return False

    def kill(self) -> int | None:
        if self.p.poll() is None:
            os.kill(self.p.pid, signal.SIGKILL)
        try:
            self.p.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        for s in (self.p.stdin, self.p.stdout):
            try:
                s.close()
            except OSError:
                pass
        return self.p.returncode


def run_campaign(target: str, inputs: int | None = None, *, seed0: int = 0, seconds: float | None = None,
                 time_limit_s: float = 2.0, mem_cap_mb: int = 512, batch: int = 64,
                 python: str | None = None, start_timeout_s: float = 60.0) -> Report:
    """Run seeds seed0, seed0+1, ... of `target` until `inputs` are done or
    `seconds` have passed. Each input has `time_limit_s` of CPU time (and a
    wall-clock backstop); the child's address space is capped at its
    start-up size + `mem_cap_mb`."""
    if inputs is None and seconds is None:
        raise ValueError("run_campaign: give inputs or seconds")
    python = python or sys.executable
    # the child stops an input after time_limit_s of its own CPU time; the wall
    # clock backstop (a hang in C code, a stopped child) is generous, so a
    # loaded machine does not make hangs out of slow inputs
    wall_limit_s = max(10.0 * time_limit_s, 20.0)
    rep = Report(target)
    t_start = time.monotonic()
    seed, end = seed0, (seed0 + inputs if inputs is not None else None)
    w: _Worker | None = None
    try:
        while (end is None or seed < end) and (seconds is None or time.monotonic() - t_start < seconds):
            if w is None:
                w = _Worker(target, mem_cap_mb, python, time_limit_s)
                line = w.readline(start_timeout_s)
                if line != "ready":
                    w.kill()
                    raise RuntimeError(f"fuzz worker for {target!r} did not start ({line!r})")
            count = batch if end is None else min(batch, end - seed)
            if not w.send(seed, count):
                w.kill()
                w = None
                continue
            for s in range(seed, seed + count):
                line = w.readline(wall_limit_s)
                if line is None:                               # hung outside Python: kill, go on
                    rep.inputs += 1
                    rep.hangs += 1
                    rep.add("hang", s, f"no result within {wall_limit_s:g} s (wall; killed)")
                    w.kill()
                    w = None
                    seed = s + 1
                    break
                if line == "":                                 # died
                    rc = w.kill()
                    rep.inputs += 1
                    rep.crashes += 1
                    rep.add("crash", s, f"worker died (exit {rc})")
                    w = None
                    seed = s + 1
                    break
                r = json.loads(line)
                rep.inputs += 1
                if r.get("hang"):
                    rep.hangs += 1
                    rep.add("hang", s, f"over {time_limit_s:g} s of CPU")
                    continue
                rep.bytes += r["size"]
                if r["cpu"] > rep.slowest_s:      # CPU time: the machine's load does not move it
                    rep.slowest_s, rep.slowest_seed, rep.slowest_size = r["cpu"], s, r["size"]
                if r["crash"]:
                    rep.crashes += 1
                    rep.add("crash", s, r["crash"])
                if r["n_wrong"]:
                    rep.wrong += 1
                    rep.add("wrong", s, "; ".join(r["wrong"]))
            else:
                seed += count
    finally:
        if w is not None:
            w.kill()
    rep.wall_s = time.monotonic() - t_start
    return rep


def run_one(target: str, seed: int):
    """Run one seed in this process (to look at a finding): (size, wrong)."""
    from bench.fuzz.targets import TARGETS
    return TARGETS[target]().run(seed)
