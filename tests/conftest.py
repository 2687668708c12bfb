"""Shared fixtures: a real Zenoh router per test module, service processes,
pty pairs, and a typed bus client. Every process a test starts is stopped
(SIGINT, then SIGKILL) at teardown, and its output is printed on failure."""

from __future__ import annotations

import os
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.bus import Bus, BusConfig, open_session  # noqa: E402
from common.procs import ChildProcess, free_tcp_port, wait_tcp_port  # noqa: E402


free_port = free_tcp_port
wait_port = wait_tcp_port


class Proc(ChildProcess):
    """A child `tracker` process whose output goes to a file in the test's tmp dir.
    It dies with the test run: a pytest killed mid-test (a timeout, SIGKILL)
    leaves no router or service behind on the 2-core machine."""

    def __init__(self, args: list[str], log_path: Path, env: dict | None = None):
        super().__init__(args[0], args, env=env, log_path=log_path, die_with_parent=True)


class Procs:
    def __init__(self, tmp: Path, endpoint: str, site: str):
        self.tmp = tmp
        self.endpoint = endpoint
        self.site = site
        self.all: list[Proc] = []

    def start(self, *args: str, name: str | None = None, env: dict | None = None) -> Proc:
        name = name or args[0] + ("-" + args[1] if len(args) > 1 and not args[1].startswith("-") else "")
        e = {"TRACKER_CONNECT": self.endpoint, "TRACKER_SITE": self.site,
             "TRACKER_STATE_DIR": str(self.tmp / "state")}
        e.update(env or {})
        p = Proc(list(args), self.tmp / f"{name}-{len(self.all)}.log", e)
        self.all.append(p)
        return p

    def stop_all(self) -> None:
        for p in reversed(self.all):
            p.stop()

    def dump(self) -> str:
        return "\n".join(f"===== {' '.join(p.args)} =====\n{p.output()[-4000:]}" for p in self.all)


ROUTER_START_S = 90.0   # a loaded two-core machine can take tens of seconds to start Python + Zenoh


def wait_router(p: Proc, port: int, timeout_s: float = ROUTER_START_S) -> bool:
    """Until the router accepts connections on `port`; False at once if it exits."""
    deadline = time.monotonic() + timeout_s
    while p.alive() and time.monotonic() < deadline:
        if wait_port(port, 1.0):
            return True
    return False


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    """A real Zenoh router (`tracker router`) on a free loopback port."""
    port = free_port()
    tmp = tmp_path_factory.mktemp("router")
    p = Proc(["router", "--listen", f"tcp/127.0.0.1:{port}"], tmp / "router.log")
    if not wait_router(p, port):
        out = p.output()
        p.stop()
        pytest.fail(f"router did not start:\n{out}")
    yield f"tcp/127.0.0.1:{port}"
    p.stop()


@pytest.fixture
def site():
    return "t" + uuid.uuid4().hex[:8]


@pytest.fixture
def procs(tmp_path, router, site, request):
    ps = Procs(tmp_path, router, site)
    yield ps
    failed = getattr(request.node, "rep_call", None)
    ps.stop_all()
    if failed is not None and failed.failed:
        print(ps.dump())


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


@pytest.fixture
def bus(router, site):
    """A typed bus client of the test's router at the test's site."""
    cfg = BusConfig(site=site, host="tester", connect=[router])
    session = open_session(cfg, stop=threading.Event())
    b = Bus(session, cfg, "tester")
    yield b
    b.close()
    session.close()


@pytest.fixture
def pty_pair():
    """(master_fd, slave_path) of a raw pty; closed at teardown."""
    from common.serialport import make_pty_pair
    master, path = make_pty_pair()
    yield master, path
    try:
        os.close(master)
    except OSError:
        pass
