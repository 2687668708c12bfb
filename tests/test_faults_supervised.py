"""kill -9 each service in turn during a supervised run (`tracker up`):
the supervisor restarts it; no gimbal command is derived from a setpoint
older than the dead-man time; tracking recovers each time."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from common import topics as T
from common.bus import wait_until
from common.config import build, load_toml
from common.models.scenario import load_scenario
from common.pointing.safety_gate import SafetyParams
from tests.test_supervisor import Up

pytestmark = pytest.mark.slow

# what a command's publication may trail the gate's dead-man check by: one
# gimbal tick and its publication (the setpoint's own trip over the bus is
# measured: the gate's age runs from the setpoint's arrival)
TICK_AND_PUBLISH_S = 0.05


def dead_man_s(cfg_path) -> float:
    """The dead-man time the gimbal runs with: its [gimbal.safety] in the
    system's config, else the safety parameters' default."""
    table = load_toml(cfg_path).get("gimbal", {}).get("safety", {})
    return build(SafetyParams, table, "gimbal.safety").dead_man_s


@pytest.fixture
def system(tmp_path):
    sc = load_scenario("circle")
    s = sc.site
    radio, gimbal = tmp_path / "radio.pty", tmp_path / "gimbal.pty"
    cfg = tmp_path / "site.toml"
    cfg.write_text(f"""
{s.toml()}[ingest]
port = "{radio}"
reopen_interval_s = 0.2
[gimbal]
port = "{gimbal}"
armed = true
reopen_interval_s = 0.2
""")
    services = f"""
[services.sim-beacon]
args = ["--scenario", "circle", "--link", "{radio}", "--duration", "900"]
[services.sim-gimbal]
args = ["--scenario", "circle", "--link", "{gimbal}"]
[services.ingest]
[services.estimator]
[services.pointing]
[services.gimbal]
"""
    up = Up(tmp_path, services.replace("{", "{{").replace("}", "}}"), top=f'config = ["{cfg}"]')
    up.connect()
    up.dead_man_s = dead_man_s(cfg)
    yield up
    up.close()


def test_kill9_each_service_restarts_and_tracking_recovers(system):
    up = system
    bus = up.bus
    cmds = []
    lock = threading.Lock()

    def on_cmd(m, k):
        with lock:
            cmds.append(m)

    bus.subscribe(T.GIMBAL_COMMAND, on_cmd)
    sp_rx_ns: dict[tuple[int, int], int] = {}        # (seq, t_pub_ns) -> when it reached us

    def on_sp(m, k):
        sp_rx_ns[(m.seq, m.t_pub_ns)] = time.time_ns()

    bus.subscribe(T.POINTING_SETPOINT, on_sp)
    names = ["sim-beacon", "sim-gimbal", "ingest", "estimator", "pointing", "gimbal"]
    assert bus.wait_for_alive(names, 90), up.output()[-3000:]

    def fresh_following_since(t_ns):
        with lock:
            return any(m.state == "following" and m.track_seq > 0 and m.fix_t_rx_ns > t_ns
                       for m in cmds)

    assert wait_until(lambda: fresh_following_since(0), 60), up.output()[-3000:]

    def pid_of(name):
        st = up.statuses.get("supervisor")
        return int(st.info.get(f"{name}.pid", 0)) if st is not None else 0

    for name in ("ingest", "estimator", "pointing", "gimbal"):
        assert wait_until(lambda: pid_of(name) > 0, 20), name
        pid = pid_of(name)
        t_kill = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        # restarted by the supervisor: a new pid, and it is alive on the bus again
        assert wait_until(lambda: pid_of(name) not in (0, pid), 30), (name, up.output()[-3000:])
        assert bus.wait_for_alive([name], 30), name
        st = up.statuses["supervisor"]
        assert st.counters.get(f"{name}.restarts", 0) >= 1
        # tracking recovers: commands again derived from fixes received after the kill
        assert wait_until(lambda: fresh_following_since(t_kill), 60), (name, up.output()[-3000:])

    # enough commands for the age statistic below, however quickly the restarts went
    # (the loop above takes longer on a busy machine and collects more on its way)
    def n_derived():
        with lock:
            return sum(1 for m in cmds if m.setpoint_seq > 0)
    assert wait_until(lambda: n_derived() > 1000, 60), n_derived()
    with lock:
        derived = [m for m in cmds if m.setpoint_seq > 0]
    # each command's setpoint age as the gate sees it: from the setpoint's arrival (here, a
    # subscriber of the same router, as at the gimbal) to the command
    ages = [(m.t_pub_ns - sp_rx_ns[key]) * 1e-9 for m in derived
            if (key := (m.setpoint_seq, m.setpoint_t_pub_ns)) in sp_rx_ns]
    assert len(ages) >= 0.9 * len(derived), (len(ages), len(derived))
    worst = max(ages)
    assert worst <= up.dead_man_s + TICK_AND_PUBLISH_S, f"a command came from a setpoint {worst:.3f} s old"
