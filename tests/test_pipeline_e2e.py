"""End to end, every process separate: beacon sim -> ingest -> estimator ->
pointing -> gimbal -> gimbal sim, over a real router and real ptys.

Asserts on events and message contents, with generous timeouts: the
simulated gimbal's true shaft angles follow the simulated target on a
circle; a killed estimator makes pointing hold (its staleness limit); a
killed pointing makes the gimbal hold (dead-man); and no command is derived
from stale data (provenance fields).

The pointing error is scored on the samples' own stamps (sim/gimbal's
against sim/truth's), never on when this process received them: on a loaded
machine it receives them up to ~0.8 s late, and at the circle's 0.2 rad/s
that alone reads as several degrees. It is scored over 10 s in which the
chain itself reported following a tracked target. A process starved past
the gimbal's dead-man (0.25 s) makes the gate hold and soft-start; a fix
gap makes the estimator coast; a stretch moved later may meet an azimuth
unwind (the circle turns once in ~31 s and the travel limit takes the
azimuth a turn back now and then). Those are the product's own reported
states (the holds themselves are asserted below), so the stretch moves past
them, and past a stall of the gimbal simulator itself (consecutive
sim/gimbal samples stamped more than SIM_STALL_S apart: its plant runs the
stall on the last command it read), within a generous limit: a chain that
keeps holding fails. A failure says which stream stopped: each stream's
longest gap in its stamps and in arrivals here, the seqs missed, the arrival
lag, the track events and the services' last statuses (the radio
simulators' writes_late / write_late_max_ms say whether the beacon itself
fell behind)."""

from __future__ import annotations

import itertools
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
SETTLE_S = 8        # from the first commands to the scored stretch
SCORE_S = 10        # the scored stretch
# After a hold or a coast the chain reported (on a 2-core machine shared with other
# work a process can be starved past the gimbal's dead-man: the gate holds, then
# soft-starts; the estimator coasts), the next stretch starts this much later
RESETTLE_S = 2
FOLLOWED_WINDOW_TIMEOUT_S = 240
STREAM_TIMEOUT_S = 60   # a stream silent this long (by its stamps) has stopped
SIM_STALL_S = 0.2   # sim/gimbal is published at 100 Hz: a longer silence is the simulator stalled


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

    def wait_sampled(self, name, t_ns: int, timeout_s: float = 60.0) -> bool:
        """Wait until a `name` message stamped (t_sample_ns) at or after t_ns is here."""
        return wait_until(lambda: any(m.t_sample_ns >= t_ns for _, m in self.get(name)[-5:]), timeout_s)


@pytest.fixture
def pipeline(procs, bus, tmp_path):
    scenario = load_scenario("circle")
    links = {n: tmp_path / f"{n}.pty" for n in ("radio", "gimbal")}
    rec = Recorder()
    for name, topic in (("truth", T.SIM_TRUTH), ("simg", T.SIM_GIMBAL), ("sp", T.POINTING_SETPOINT),
                        ("cmd", T.GIMBAL_COMMAND), ("gev", T.GIMBAL_EVENT), ("track", T.TRACK_STATE),
                        ("fix", T.RADIO_FIX), ("tev", T.TRACK_EVENT), ("status", T.SVC_STATUS)):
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


def _not_following(rec) -> list[tuple[int, str]]:
    """(t_sample_ns, what) of everything the chain itself reports as not following a
    tracked target: a gimbal gate state other than following (a dead-man hold, a soft
    start: gimbal/event and the commands' state), a track not tracking, an azimuth
    unwind; and the gimbal simulator's own stalls."""
    out = [(m.t_sample_ns, f"gimbal {m.text}") for _, m in rec.get("gev")
           if m.kind == "state" and not m.text.startswith("following")]
    out += [(m.t_sample_ns, f"gimbal command {m.state}") for _, m in rec.get("cmd") if m.state != "following"]
    out += [(m.t_sample_ns, f"track {m.status}") for _, m in rec.get("track") if m.status != "tracking"]
    # an unwind (the travel limit takes the azimuth a turn back: the circle turns
    # 0.2 rad/s, one turn every ~31 s) is pointing's own reported non-following
    out += [(m.t_sample_ns, "pointing unwinding") for _, m in rec.get("sp") if m.unwinding]
    # the gimbal simulator's own stall (its plant runs it on the last command it read):
    # consecutive sim/gimbal samples (no seq lost on the bus) stamped far apart
    simg = sorted((m.seq, m.t_sample_ns) for _, m in rec.get("simg"))
    out += [(t1, f"sim-gimbal stalled {(t1 - t0) / S_NS:.2f} s") for (q0, t0), (q1, t1) in itertools.pairwise(simg)
            if q1 == q0 + 1 and t1 - t0 > SIM_STALL_S * S_NS]
    return sorted(out)


def _followed_window(rec, t_from: int, procs) -> tuple[int, list[str]]:
    """The start of the first SCORE_S stretch from t_from on in which the chain reported
    no hold and no coast (nor in the RESETTLE_S before it), once every stream is here
    past its end; and what moved it later. Fails if none comes within
    FOLLOWED_WINDOW_TIMEOUT_S: a chain that keeps holding or coasting is broken."""
    deadline = time.monotonic() + FOLLOWED_WINDOW_TIMEOUT_S
    skipped = []
    while True:
        t_to = t_from + SCORE_S * S_NS
        for name in ("simg", "truth", "cmd", "track"):
            assert rec.wait_sampled(name, t_to + round(TRANSPORT_S * S_NS), STREAM_TIMEOUT_S), \
                f"no {name} past the scored stretch\n{_diagnose(rec, t_from, t_to)}\n{procs.dump()}"
        bad = [(t, what) for t, what in _not_following(rec) if t_from - RESETTLE_S * S_NS < t <= t_to]
        if not bad:
            return t_from, skipped
        skipped.append(f"{bad[0][1]} at +{(bad[0][0] - t_from) / S_NS:.1f} s")
        t_from = max(t for t, _ in bad) + RESETTLE_S * S_NS
        assert time.monotonic() < deadline, \
            f"no {SCORE_S} s stretch the chain followed in {FOLLOWED_WINDOW_TIMEOUT_S} s (each hold is " \
            f"the gimbal's dead-man: a process starved of CPU for > {DEAD_MAN_S} s): {skipped}\n{_diagnose(rec, t_from, t_to)}"


def _diagnose(rec, t_from: int, t_to: int) -> str:
    """Per stream over [t_from - SCORE_S, t_to]: the longest gaps between sample
    stamps and between arrivals here, the seqs missed, the largest arrival lag (which
    process stopped: a publisher's own gap shows in its stamps with consecutive seqs,
    a drop as missing seqs, this process falling behind as lag); the track events
    and the services' last statuses."""
    t0 = t_from - SCORE_S * S_NS
    out = []
    for name in ("fix", "track", "sp", "cmd", "simg", "truth"):
        items = sorted((m.t_sample_ns, t, m.seq) for t, m in rec.get(name) if t0 <= m.t_sample_ns <= t_to)
        if len(items) < 2:
            out.append(f"{name}: {len(items)} messages")
            continue
        ts = np.array([s for s, _, _ in items], dtype=float)
        rx = np.array(sorted(t for _, t, _ in items), dtype=float)
        seq = np.array([q for _, _, q in items])
        i, j = int(np.argmax(np.diff(ts))), int(np.argmax(np.diff(rx)))
        ds = np.diff(seq)
        out.append(f"{name}: n={len(items)}, longest sample gap {np.diff(ts)[i] / S_NS:.2f} s at "
                   f"{(ts[i] - t_from) / S_NS:+.1f} s (seq {seq[i]}->{seq[i + 1]}), longest arrival gap "
                   f"{np.diff(rx)[j] / S_NS:.2f} s at {(rx[j] - t_from) / S_NS:+.1f} s, seqs missed "
                   f"{int(np.sum(ds[ds > 1] - 1))}, largest lag {max(t - s for s, t, _ in items) / S_NS:.2f} s")
    out += [f"track/event {(m.t_sample_ns - t_from) / S_NS:+.1f} s: {m.kind} {m.gate} {m.status}"
            for _, m in rec.get("tev") if t0 <= m.t_sample_ns <= t_to and m.kind != "fix_accepted"]
    last = {m.instance: m for _, m in rec.get("status")}
    out += [f"status {k}: {m.state} {m.problems} {dict(m.counters)}" for k, m in sorted(last.items())]
    return "\n".join(out)


def test_gimbal_follows_circle_and_holds_when_upstream_dies(pipeline, procs):
    _scenario, rec, handles = pipeline
    mount = MountModel()
    # -- the gimbal follows: wait for commands, let it settle, score 10 s in which the
    # chain itself reports it is following a tracked target
    assert wait_until(lambda: len(rec.get("cmd")) > 200, 60), procs.dump()
    t_from = rec.get("cmd")[-1][1].t_sample_ns + SETTLE_S * S_NS
    t_from, skipped = _followed_window(rec, t_from, procs)
    t_to = t_from + SCORE_S * S_NS
    # every stamp here is a sample's own (the simulators' and services' clock, this
    # host's): this process, busy receiving ~1000 messages a second, may see them late
    truth = sorted((m.t_sample_ns, m.pos_enu_m) for _, m in rec.get("truth"))
    simg = sorted(((m.t_sample_ns, m) for _, m in rec.get("simg") if t_from <= m.t_sample_ns <= t_to),
                  key=lambda x: x[0])
    assert len(simg) > 200, _diagnose(rec, t_from, t_to)
    tt = np.array([t for t, _ in truth], dtype=float)
    pos = np.array([p for _, p in truth])
    errs = []
    for t, m in simg:
        k = int(np.clip(np.searchsorted(tt, t), 0, len(tt) - 1))
        bore = np.asarray(mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad))
        errs.append(math.degrees(float(angle_between_rad(bore, pos[k]))))
    errs = np.array(errs)
    rms = float(np.sqrt(np.mean(errs ** 2)))
    why = (f"RMS {rms:.2f} deg, p95 {np.percentile(errs, 95):.2f} deg; max per scored second: "
           + " ".join(f"{max([e for (t, _), e in zip(simg, errs) if k <= (t - t_from) / S_NS < k + 1] or [-1]):.1f}"
                      for k in range(SCORE_S))
           + f"\nwindows skipped (the chain reported a hold, a coast or an unwind, or the gimbal sim stalled): {skipped}\n"
           + _diagnose(rec, t_from, t_to))
    # Bound: GPS error (~1.1 deg at 100 m) + filter lag on a 0.2 rad/s orbit + gimbal hold
    # noise; the original's configuration is ~1.3 deg RMS here. 5 deg is the bound a
    # working chain always meets, a broken one (no tracking, wrong sign, frozen) never.
    print(why)      # kept in the log of a passing run too (pytest -s)
    assert rms < 5.0, why
    assert np.percentile(errs, 95) < 8.0, why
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
    # by the commands' own stamps (the gimbal service's clock, this host's): one
    # stamped before t_held may arrive here after it
    late_cmds = [m for _, m in rec.get("cmd") if m.t_sample_ns > t_held]
    assert late_cmds, "the gimbal keeps commanding the held position"
    # no command derived from a track sample older than the staleness limit + dead-man
    assert all(m.track_seq == -1 for m in late_cmds)

    # -- kill pointing: the gimbal stops following within its dead-man time and holds
    t_kill2 = time.time_ns()
    handles["pointing"].kill9()
    assert wait_until(lambda: any(m.kind == "state" and m.text.startswith("holding")
                                  for _, m in rec.get("gev") if m.t_sample_ns > t_kill2), 10)
    t_holding = t_kill2 + round((DEAD_MAN_S + 0.05) * S_NS)      # the dead-man and one tick
    assert rec.wait_sampled("cmd", t_holding + 300_000_000)
    after = [m for _, m in rec.get("cmd") if m.t_sample_ns > t_holding]
    assert after and all(m.state == "holding" and m.setpoint_seq == -1 for m in after), \
        [(round((m.t_sample_ns - t_kill2) / S_NS, 3), m.state, m.setpoint_seq, m.reason)
         for m in after if m.state != "holding" or m.setpoint_seq != -1][:5]
    assert last_track_rx > 0
