"""Child processes of the `tracker` command (supervisor, `tracker sim`,
benchmarks and tests all start services this one way).

A `ChildProcess` runs `python -m services.cli <args>` in its own process
group, with its output sent to a file or forwarded line by line with a
prefix; `stop()` sends SIGINT, waits, then SIGKILLs the group.
With `die_with_parent=True` (Linux, util-linux `setpriv`) the child gets
SIGTERM if the process that started it dies (a supervisor killed with -9
leaves no orphans); start such children from a thread that lives as long as
the parent (the signal fires when the spawning thread exits).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

REPO_ROOT = Path(__file__).resolve().parents[1]


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_tcp_port(port: int, timeout_s: float = 15.0, host: str = "127.0.0.1") -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class ChildProcess:
    """`python -m services.cli *args` with output to `log_path` or to
    `on_line(name, line)` (forwarded by a reader thread)."""

    def __init__(self, name: str, args: list[str], *, env: dict | None = None,
                 log_path: Path | None = None, on_line: Callable[[str, str], None] | None = None,
                 netns: str | None = None, die_with_parent: bool = False):
        self.name = name
        self.args = list(args)
        self.log_path = log_path
        e = dict(os.environ)
        e.setdefault("PYTHONUNBUFFERED", "1")
        e.update(env or {})
        cmd = [sys.executable, "-m", "services.cli", *self.args]
        if netns:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        if die_with_parent and sys.platform.startswith("linux") and shutil.which("setpriv"):
            cmd = ["setpriv", "--pdeathsig", "TERM", "--", *cmd]
        self._log = open(log_path, "wb") if log_path else None
        self.p = subprocess.Popen(
            cmd, cwd=REPO_ROOT, env=e, start_new_session=True,
            stdin=subprocess.DEVNULL,
            stdout=self._log if self._log else (subprocess.PIPE if on_line else subprocess.DEVNULL),
            stderr=subprocess.STDOUT)
        self.started_at = time.monotonic()
        self._reader = None
        if on_line and not self._log:
            self._reader = threading.Thread(target=self._forward, args=(on_line,), daemon=True)
            self._reader.start()

    def _forward(self, on_line) -> None:
        for raw in self.p.stdout:
            on_line(self.name, raw.decode(errors="replace").rstrip("\n"))

    @property
    def pid(self) -> int:
        return self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def output(self) -> str:
        if self.log_path is None:
            return ""
        if self._log:
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.p.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.p.poll() is None:
            self.signal(signal.SIGINT)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                try:
                    self.p.wait(5)
                except subprocess.TimeoutExpired:
                    pass
        if self._log:
            self._log.close()
            self._log = None
        return self.p.returncode

    def kill9(self) -> None:
        self.signal(signal.SIGKILL)
        try:
            self.p.wait(5)
        except subprocess.TimeoutExpired:
            pass
