"""End to end, every process separate: beacon sim -> ingest -> estimator ->
pointing -> gimbal -> gimbal sim, over a real router and real ptys.

Asserts on events and message contents, with generous timeouts: the
simulated gimbal's true shaft angles follow the simulated target on a
circle; a killed estimator makes pointing hold (its staleness limit); a
killed pointing makes the gimbal hold (dead-man); and no command is derived
from stale data (provenance fields)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from common import topics as T
from common.bus import wait_until
from common.geodesy import angle_between_rad
from common.models.scenario import load_scenario
from common.pointing.law import PointingParams
from common.pointing.mount import MountModel
from common.pointing.safety_gate import SafetyParams

pytestmark = pytest.mark.slow

# the pipeline runs the parameters' defaults (its config sets neither)
STALENESS_S = PointingParams().staleness_s
DEAD_MAN_S = SafetyParams().dead_man_s
# how long a message may take from its decision to this test (bus, a loop tick, load)
TRANSPORT_S = 0.3
S_NS = 1_000_000_000


def _config(tmp_path, scenario, radio, gimbal):
    s = scenario.site
    p = tmp_path / "pipeline.toml"
    p.write_text(f"""
{s.toml()}[ingest]
port = "{radio}"
[gimbal]
port = "{gimbal}"
armed = true
""")
    return p


class Recorder:
    def __init__(self):
        self.lock = threading.Lock()
        self.items: dict[str, list] = {}

    def cb(self, name):
        def f(m, k):
            with self.lock:
                self.items.setdefault(name, []).append((time.time_ns(), m))
        return f

    def get(self, name):
        with self.lock:
            return list(self.items.get(name, []))

    def wait_past(self, name, t_ns: int, timeout_s: float = 60.0) -> bool:
        """Wait until a `name` message received at or after t_ns is here (the
        stream, not a sleep, says the time has been covered)."""
        return wait_until(lambda: any(t >= t_ns for t, _ in self.get(name)[-5:]), timeout_s)


@pytest.fixture
def pipeline(procs, bus, tmp_path):
    scenario = load_scenario("circle")
    links = {n: tmp_path / f"{n}.pty" for n in ("radio", "gimbal")}
    rec = Recorder()
    for name, topic in (("truth", T.SIM_TRUTH), ("simg", T.SIM_GIMBAL), ("sp", T.POINTING_SETPOINT),
                        ("cmd", T.GIMBAL_COMMAND), ("gev", T.GIMBAL_EVENT), ("track", T.TRACK_STATE)):
        bus.subscribe(topic, rec.cb(name))
    procs.start("sim", "beacon", "--scenario", "circle", "--link", str(links["radio"]),
                "--duration", "600", name="sim-beacon")
    procs.start("sim", "gimbal", "--scenario", "circle", "--link", str(links["gimbal"]),
                name="sim-gimbal")
    assert wait_until(lambda: all(p.exists() for p in links.values()), 30), procs.dump()
    cfg = _config(tmp_path, scenario, links["radio"], links["gimbal"])
    names = ("ingest", "estimator", "pointing", "gimbal")
    handles = {n: procs.start("run", n, "-c", str(cfg), name=n) for n in names}
    assert bus.wait_for_alive(["sim-beacon", "sim-gimbal", *names], 60), procs.dump()
    return scenario, rec, handles


def test_gimbal_follows_circle_and_holds_when_upstream_dies(pipeline, procs):
    scenario, rec, handles = pipeline
    mount = MountModel()
    # -- the gimbal follows: wait for commands, then let it settle and score 10 s
    assert wait_until(lambda: len(rec.get("cmd")) > 200, 60), procs.dump()
    t_start = rec.get("cmd")[-1][0] + 8 * S_NS               # 8 s to settle, then 10 s scored
    assert rec.wait_past("simg", t_start + 10 * S_NS) and rec.wait_past("truth", t_start + 10 * S_NS), \
        procs.dump()
    truth = [(m.t_sample_ns, m.pos_enu_m) for _, m in rec.get("truth")]
    simg = [(t, m) for t, m in rec.get("simg") if t >= t_start]
    assert len(simg) > 200
    tt = np.array([t for t, _ in truth], dtype=float)
    pos = np.array([p for _, p in truth])
    errs = []
    for t, m in simg:
        k = int(np.clip(np.searchsorted(tt, t), 0, len(tt) - 1))
        bore = np.asarray(mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad))
        errs.append(math.degrees(float(angle_between_rad(bore, pos[k]))))
    errs = np.array(errs)
    rms = float(np.sqrt(np.mean(errs ** 2)))
    # Bound: GPS error (~1.1 deg at 100 m) + filter lag on a 0.2 rad/s orbit + gimbal hold
    # noise; the original's configuration is ~1.3 deg RMS here. 5 deg is the bound a
    # working chain always meets, a broken one (no tracking, wrong sign, frozen) never.
    assert rms < 5.0, f"RMS pointing error {rms:.2f} deg"
    assert np.percentile(errs, 95) < 8.0
    cmds = rec.get("cmd")
    live = [m for _, m in cmds if m.state == "following"]
    assert live and all(m.track_seq > 0 and m.fix_t_rx_ns > 0 for m in live[-100:])

    # -- kill the estimator: pointing must hold on its staleness limit
    t_kill = time.time_ns()
    handles["estimator"].kill9()
    assert wait_until(lambda: any(m.mode == "hold-stale" for t, m in rec.get("sp") if t > t_kill), 10)
    t_held = t_kill + round((STALENESS_S + TRANSPORT_S) * S_NS)  # every later setpoint holds
    assert rec.wait_past("sp", t_held + 400_000_000) and rec.wait_past("cmd", t_held + 400_000_000)
    # on pointing's own clock, not this test's: every setpoint stamped more than
    # staleness_s after the newest track sample any setpoint came from holds (a
    # followed one names its sample; 1 us: station seconds are floats)
    newest_ns = max(m.track_t_sample_ns for _, m in rec.get("sp") if m.track_seq >= 0)
    held = [m for _, m in rec.get("sp") if m.t_sample_ns > newest_ns + round(STALENESS_S * S_NS) + 1000]
    assert held and all(m.mode.startswith("hold") for m in held), \
        [(m.t_sample_ns - newest_ns, m.mode) for m in held if not m.mode.startswith("hold")][:5]
    assert all(m.track_seq == -1 for m in held)  # a held setpoint names no track sample
    assert any(m.mode == "hold-stale" for m in held)
    last_track_rx = max(m.t_sample_ns for _, m in rec.get("track"))
    late_cmds = [m for t, m in rec.get("cmd") if t > t_held]
    assert late_cmds, "the gimbal keeps commanding the held position"
    # no command derived from a track sample older than the staleness limit + dead-man
    assert all(m.track_seq == -1 for m in late_cmds)

    # -- kill pointing: the gimbal stops following within its dead-man time and holds
    t_kill2 = time.time_ns()
    handles["pointing"].kill9()
    assert wait_until(lambda: any(m.kind == "state" and m.text.startswith("holding")
                                  for t, m in rec.get("gev") if t > t_kill2), 10)
    t_holding = t_kill2 + round((DEAD_MAN_S + 0.05) * S_NS)      # the dead-man and one tick
    assert rec.wait_past("cmd", t_holding + 300_000_000)
    after = [m for t, m in rec.get("cmd") if t > t_holding]
    assert after and all(m.state == "holding" and m.setpoint_seq == -1 for m in after)
    assert last_track_rx > 0
