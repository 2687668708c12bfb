"""Manual pointing and lost-link scan through the real services, on a real router.

1. pointing fed with track/state by the test: `tracker point` (the CLI, as a
   child process) and the jog core publish ManualRequests; setpoints go to
   mode "manual" naming who, the jog moves them, and the release hands
   back to the track without a jump beyond the rate limit.
2. beacon sim -> ingest -> estimator -> pointing with scan on, and a GPS
   dropout in the scenario (gps.dropouts): setpoints go to mode "scan"
   (predicted path, then pattern) during the dropout and back to tracking
   after, with no jump.

Assertions are on message contents; timeouts are generous."""

from __future__ import annotations

import math
import threading
import time

import pytest

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.manual_link import Link
from common.models.scenario import load_scenario
from services.manual.cli import JogSession

pytestmark = pytest.mark.slow

DEG = math.pi / 180.0
# ScanParams defaults: the scan's and the hand-back's rate limit, + 1 %: the cores run on float
# seconds of the Unix epoch (resolution 0.24 us), the test measures integer-ns stamps of
# setpoints that may be a millisecond apart
MAX_EL, MAX_AZ = 1.0 * 1.01, 1.5 * 1.01


class Recorder:
    def __init__(self):
        self.lock = threading.Lock()
        self.items = []

    def __call__(self, m, _k):
        with self.lock:
            self.items.append(m)

    def get(self, since_ns=0):
        with self.lock:
            return [m for m in self.items if m.t_sample_ns >= since_ns]

    def wait_past(self, t_ns: int, timeout_s: float = 30.0) -> bool:
        """Wait until a message sampled at or after t_ns has arrived (the
        stream, not the wall clock, says that much time has been covered)."""
        return wait_until(lambda: bool(self.get(t_ns)), timeout_s)


def _scenario_time_s(truth: M.TruthState) -> float:
    """A truth message's scenario time: the beacon simulator publishes one
    every 1/truth_rate_hz from scenario time 0, its seq counting from 1."""
    return (truth.seq - 1) / load_scenario(truth.scenario).truth_rate_hz


def max_rates(sps):
    """Largest el/az setpoint rates between consecutive setpoints (rad/s)."""
    r_el = r_az = 0.0
    for a, b in zip(sps, sps[1:]):
        dt = (b.t_sample_ns - a.t_sample_ns) * 1e-9
        d_el, d_az = abs(b.el_shaft_rad - a.el_shaft_rad), abs(b.az_shaft_rad - a.az_shaft_rad)
        if dt <= 0.0:
            assert d_el < 1e-6 and d_az < 1e-6, "a setpoint jump at one instant"
            continue
        r_el, r_az = max(r_el, d_el / dt), max(r_az, d_az / dt)
    return r_el, r_az


def circle(t):
    w = 0.05
    a = w * t
    pos = (200.0 * math.sin(a), 200.0 * math.cos(a), 50.0)
    vel = (200.0 * w * math.cos(a), -200.0 * w * math.sin(a), 0.0)
    return pos, vel


def test_manual_takeover_jog_and_hand_back(procs, bus):
    sp_rec = Recorder()
    bus.subscribe(T.POINTING_SETPOINT, sp_rec)
    pointing = procs.start("run", "pointing", name="pointing")
    assert bus.wait_for_alive(["pointing"], 30), procs.dump()
    pub = bus.publisher(T.TRACK_STATE)
    assert pub.wait_for_subscribers(10)
    stop = threading.Event()
    t0 = time.time()

    def feed():
        while not stop.is_set():
            now = time.time_ns()
            pos, vel = circle(now * 1e-9 - t0)
            pub.put(M.TrackState(t_sample_ns=now, status="tracking", pos_enu_m=pos, vel_enu_mps=vel,
                                 updated=True))
            stop.wait(0.01)

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        assert wait_until(lambda: any(s.mode == "tracking" for s in sp_rec.get()), 15), procs.dump()
        t_tracking = next(s.t_sample_ns for s in sp_rec.get() if s.mode == "tracking")
        assert sp_rec.wait_past(t_tracking + 1_000_000_000), procs.dump()     # a second of tracking
        # -- take over with the CLI: the pointing service answers with mode "manual" and who
        t_take = time.time_ns()
        cli = procs.start("point", "--az", "30", "--el", "10", "--by", "alice@field", name="point")
        assert cli.p.wait(30) == 0, procs.dump()
        assert "pointing: manual: manual pointing by alice@field" in cli.output()
        man = [s for s in sp_rec.get(t_take) if s.mode == "manual"]
        assert man and all("alice@field" in s.reason for s in man)
        assert man[-1].el_shaft_rad == pytest.approx(10 * DEG, abs=1e-9)   # identity mount
        assert math.remainder(man[-1].az_shaft_rad - 30 * DEG, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert all(s.track_seq == -1 for s in man)                          # nothing from the track
        assert wait_until(lambda: "manual pointing: point by alice@field" in pointing.output(), 5)
        # the manual position holds while the track goes on underneath
        assert sp_rec.wait_past(man[-1].t_sample_ns + 500_000_000), procs.dump()
        assert sp_rec.get()[-1].mode == "manual"
        el0, az0 = man[-1].el_shaft_rad, man[-1].az_shaft_rad
        # -- jog: up twice, right once (1 deg steps), then a bigger step
        link = Link(bus, "bob@laptop")
        assert link.wait_ready(5)
        jog = JogSession(link.send, step_deg=1.0)
        for tok in ("up", "up", "right"):
            jog.handle(tok)
        assert wait_until(lambda: (lambda s: s.mode == "manual" and "bob@laptop" in s.reason and
                                   abs(s.el_shaft_rad - (el0 + 2 * DEG)) < 1e-9 and
                                   abs(s.az_shaft_rad - (az0 + 1 * DEG)) < 1e-9)(sp_rec.get()[-1]), 5)
        jog.handle("bigger")
        jog.handle("left")
        assert wait_until(lambda: abs(sp_rec.get()[-1].az_shaft_rad - (az0 - 1 * DEG)) < 1e-9, 5)
        # -- release: back to the track, smoothly
        t_rel = time.time_ns()
        jog.handle("release")
        assert wait_until(lambda: any(s.mode == "tracking" for s in sp_rec.get(t_rel)), 5)
        assert sp_rec.wait_past(t_rel + 4_000_000_000), procs.dump()       # four seconds after it
        after = sp_rec.get(t_rel)
        k = next(i for i, s in enumerate(after) if s.reason == "handing back to the track")
        after = after[k:]       # from the last manual setpoint (where the law restarts) on
        r_el, r_az = max_rates(after)
        assert r_el <= MAX_EL and r_az <= MAX_AZ, (r_el, r_az)
        last = after[-1]
        assert last.mode == "tracking" and last.track_seq > 0
        pos, _ = circle(last.t_sample_ns * 1e-9 - t0)
        want_az = math.atan2(pos[0], pos[1])
        assert abs(math.remainder(last.az_shaft_rad - want_az, 2 * math.pi)) < 2 * DEG
        assert wait_until(lambda: "released by bob@laptop" in pointing.output(), 5)
        # -- the CLI's release when nothing is manual is reported, not an error
        rel = procs.start("point", "--release", name="point-release")
        assert rel.p.wait(30) == 0
        assert "pointing: tracking" in rel.output()
    finally:
        stop.set()
        th.join(2)


def test_scan_during_a_gps_dropout_and_reacquire(procs, bus, tmp_path):
    sp_rec = Recorder()
    tr_rec = Recorder()
    truth = Recorder()
    bus.subscribe(T.POINTING_SETPOINT, sp_rec)
    bus.subscribe(T.TRACK_STATE, tr_rec)
    bus.subscribe(T.SIM_TRUTH, truth)
    radio = tmp_path / "radio.pty"
    # GIVEN the circle scenario with every fix invalid from 14 s to 21 s after the beacon starts
    drop_start_s, drop_s = 14.0, 7.0
    procs.start("sim", "beacon", "--scenario", "circle", "--link", str(radio), "--duration", "120",
                "--set", f"gps.dropouts=[{{start_s={drop_start_s},duration_s={drop_s}}}]", name="sim-beacon")
    assert wait_until(radio.exists, 20), procs.dump()
    cfg = tmp_path / "field.toml"
    cfg.write_text(f"""
[site]
lat_deg = 52.0
lon_deg = 5.0
height_m = 2.0
height_datum = "msl"
geoid_sep_m = 43.0
[ingest]
port = "{radio}"
[estimator.filter]
lost_after_s = 1.0
[pointing.law]
follow_lost_s = 3.0
[pointing.scan]
mode = "scan"
timeout_s = 0.5
predict_s = 2.0
""")
    for n in ("ingest", "estimator", "pointing"):
        procs.start("run", n, "-c", str(cfg), name=n)
    assert bus.wait_for_alive(["sim-beacon", "ingest", "estimator", "pointing"], 30), procs.dump()
    assert wait_until(lambda: any(s.mode == "tracking" for s in sp_rec.get()), 20), procs.dump()
    # the scenario's clock: its truth is stamped t0 + scenario time
    assert wait_until(lambda: bool(truth.get()), 10), procs.dump()
    first_truth = truth.get()[0]
    t0_ns = first_truth.t_sample_ns - round(_scenario_time_s(first_truth) * 1e9)

    def scenario_s(t_ns: int) -> float:
        return (t_ns - t0_ns) * 1e-9
    t_tracking = next(s.t_sample_ns for s in sp_rec.get() if s.mode == "tracking")
    assert scenario_s(t_tracking) < drop_start_s, "too slow to start: tracking only after the dropout began"
    # WHEN the fixes stop (14 s) and come back (21 s)
    assert wait_until(lambda: any(s.mode == "scan" for s in sp_rec.get()), 20), procs.dump()
    t_scan = next(s.t_sample_ns for s in sp_rec.get() if s.mode == "scan")
    assert wait_until(lambda: any(s.mode == "tracking" for s in sp_rec.get(t_scan)), 20), procs.dump()
    t_back = next(s.t_sample_ns for s in sp_rec.get(t_scan) if s.mode == "tracking")
    assert sp_rec.wait_past(t_back + 3_000_000_000), procs.dump()         # three seconds after it
    sps = sp_rec.get()
    # THEN the track was lost; pointing followed the estimator's prediction while the last
    # fix was at most follow_lost_s (3 s) old (fresh samples: they name their track sample) ...
    assert any(m.status == "lost" for m in tr_rec.get())
    predicting = [s for s in sps if s.t_sample_ns < t_scan and s.mode == "predicting"]
    assert predicting and all(s.track_seq > 0 for s in predicting)
    assert all("following the prediction" in s.reason for s in predicting)
    # ... then held and scanned: predicted path first, then the pattern
    scan = [s for s in sps if s.mode == "scan"]
    reasons = [s.reason for s in scan]
    assert any("predicted path" in r for r in reasons), set(reasons)
    assert any("sweep around the last known position" in r for r in reasons), set(reasons)
    first_path = next(i for i, r in enumerate(reasons) if "predicted path" in r)
    first_pat = next(i for i, r in enumerate(reasons) if "sweep" in r)
    assert first_path < first_pat
    assert all(s.track_seq == -1 for s in scan)                 # no command from stale data
    held = [s for s in sps if s.t_sample_ns < t_scan and s.mode == "hold-lost"]
    assert held, "it held for scan.timeout_s before scanning"
    # the scan lasted for the rest of the dropout: it began once the prediction was no longer
    # followed (follow_lost_s after the last fix, before the dropout) and tracking came back
    # only with the fixes (from 21 s), on the scenario's clock
    assert scenario_s(t_scan) > drop_start_s + 3.0 - 0.2, scenario_s(t_scan)   # follow_lost_s, a fix period
    assert scenario_s(t_back) > drop_start_s + drop_s, scenario_s(t_back)
    # and no jump beyond the rate limit from the hold through the scan and back to tracking
    window = [s for s in sps if t_scan - 1_000_000_000 <= s.t_sample_ns]
    r_el, r_az = max_rates(window)
    assert r_el <= MAX_EL and r_az <= MAX_AZ, (r_el, r_az)
    assert sps[-1].mode == "tracking" and sps[-1].track_seq > 0


def test_jog_keys_posix_and_windows():
    from services.manual.cli import decode_keys
    assert decode_keys("\x1b[A\x1b[B\x1bOC\x1b[D+-rqh") == [
        "up", "down", "right", "left", "bigger", "smaller", "release", "quit", "help"]
    assert decode_keys("\xe0H\xe0P\x00M\xe0K") == ["up", "down", "right", "left"]   # msvcrt
    sent = []
    jog = JogSession(lambda **kw: sent.append(kw), step_deg=1.0, signs=(-1, 1))
    jog.handle("right")          # clockwise on a mount whose azimuth shaft counts anticlockwise
    jog.handle("bigger")
    jog.handle("up")
    assert sent[0] == {"action": "jog", "d_az_rad": pytest.approx(-DEG), "d_el_rad": 0.0}
    assert sent[1] == {"action": "jog", "d_az_rad": 0.0, "d_el_rad": pytest.approx(2 * DEG)}
    jog.handle("release")
    assert sent[-1] == {"action": "release"} and not jog.done
    jog.handle("quit")
    assert jog.done
