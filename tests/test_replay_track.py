"""A raw replay of a recorded run through the live pipeline reproduces the
estimator's published track: record beacon sim -> ingest -> estimator with
the logger, then replay the radio frames (`tracker log replay --mode raw
--retime`) into a fresh estimator on the replay site and compare the
tracks fix by fix."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from common import topics as T
from common.bus import Bus, BusConfig, open_session, wait_until
from common.logfile import LogReader, list_log_files
from common.messages import TrackState
from common.models.scenario import load_scenario

pytestmark = pytest.mark.slow


def test_raw_replay_reproduces_the_track(procs, bus, tmp_path, router, site):
    sc = load_scenario("circle")
    s = sc.site
    radio = tmp_path / "radio.pty"
    logs = tmp_path / "logs"
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(f"""
{s.toml()}[ingest]
port = "{radio}"
[logger]
directory = "{logs}"
""")
    updates = []
    bus.subscribe(T.TRACK_STATE, lambda m, k: updates.append(m) if m.updated else None)
    beacon = procs.start("sim", "beacon", "--scenario", "circle", "--link", str(radio),
                         "--duration", "600", name="sim-beacon")
    assert wait_until(radio.exists, 30)
    logger = procs.start("run", "logger", "-c", str(cfg), name="logger")
    assert bus.wait_for_alive(["logger"], 60)
    ingest = procs.start("run", "ingest", "-c", str(cfg), name="ingest")
    est = procs.start("run", "estimator", "-c", str(cfg), name="estimator")
    assert bus.wait_for_alive(["sim-beacon", "ingest", "estimator"], 60), procs.dump()
    assert wait_until(lambda: len(updates) >= 100, 60), procs.dump()
    for p in (beacon, ingest, est, logger):
        p.stop()
    files = list_log_files(str(logs), "flight") or sorted(logs.glob("*.mrslog"))
    assert files, procs.dump()
    originals: dict[int, TrackState] = {}
    tid = [t.name for t in T.TOPICS].index("track/state")
    for path in files:
        for rec in LogReader(str(path)):
            if rec.topic_id == tid:
                m = TrackState.decode(rec.payload)
                if m.updated:
                    originals.setdefault(m.fix_frame_id, m)
    assert len(originals) >= 80

    replay_site = site + "-replay"
    rcfg = BusConfig(site=replay_site, host="tester", connect=[router])
    rbus = Bus(open_session(rcfg, stop=threading.Event()), rcfg, "tester-replay")
    replayed: dict[int, TrackState] = {}
    try:
        rbus.subscribe(T.TRACK_STATE,
                       lambda m, k: replayed.setdefault(m.fix_frame_id, m) if m.updated else None)
        procs.start("run", "estimator", "-c", str(cfg), name="estimator-replay",
                    env={"TRACKER_SITE": replay_site})
        assert rbus.wait_for_alive(["estimator"], 60), procs.dump()
        rp = procs.start("log", "replay", str(logs), "--mode", "raw", "--retime", "--site", replay_site,
                         name="replay")
        assert rp.p.wait(120) == 0, procs.dump()
        common_ids = sorted(set(originals) & set(replayed))
        assert len(common_ids) >= 0.8 * len(originals), (len(common_ids), len(originals))
        d = np.array([np.linalg.norm(np.subtract(replayed[i].pos_enu_m, originals[i].pos_enu_m))
                      for i in common_ids])
        # the same fixes fused at the same GPS times: once both filters have converged
        # (the first fixes may differ by which one each process saw first), the only
        # difference is the prediction from the fix time to each process's publish
        # instant (~ms x 20 m/s)
        settled = d[10:]
        assert np.median(settled) < 0.2 and np.max(settled) < 0.5, (np.median(settled), np.max(settled))
        assert all(replayed[i].status == originals[i].status for i in common_ids[20:])
    finally:
        rbus.close()
        rbus.session.close()
