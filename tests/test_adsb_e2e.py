"""The ADS-B source with real processes: the ADS-B simulator (Beast + SBS on
loopback TCP, four aircraft) -> ingest -> estimator (target chosen by flight
number) -> pointing -> gimbal -> gimbal sim follows the selected aircraft
and never another; the SBS stream lists every aircraft in `tracker targets`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from common import topics as T
from common.bus import wait_until
from common.geodesy import angle_between_rad
from common.models.adsb_traffic import FOLLOWED_CALLSIGN, FOLLOWED_ICAO, AdsbSim
from common.models.scenario import load_scenario
from common.pointing.mount import MountModel
from tests.conftest import ROOT
from tests.test_mavlink_e2e import Recorder

pytestmark = pytest.mark.slow


def _endpoints(path) -> dict:
    return dict(line.split(": ", 1) for line in path.read_text().splitlines() if ": " in line)


def _start_sim(procs, tmp_path):
    link = tmp_path / "adsb.endpoints"
    procs.start("sim", "adsb", "--scenario", "adsb_approach", "--link", str(link), "--duration", "600",
                name="sim-adsb")
    assert wait_until(link.exists, 60), procs.dump()
    return _endpoints(link)


def test_sbs_stream_every_aircraft_in_targets(procs, bus, tmp_path):
    ends = _start_sim(procs, tmp_path)
    sc = load_scenario("adsb_approach")
    rec = Recorder()
    bus.subscribe(T.RADIO_FIX, rec.cb("fix"))
    cfg = tmp_path / "ingest.toml"
    cfg.write_text(sc.site.toml() + f'\n[ingest]\nsource = "adsb"\nport = "{ends["adsb sbs"]}"\n'
                   '[ingest.adsb]\nformat = "sbs"\n')
    procs.start("run", "ingest", "-c", str(cfg))
    assert bus.wait_for_alive(["ingest", "sim-adsb"], 30), procs.dump()
    icaos = {a.icao for a in AdsbSim(sc, 0).aircraft}
    assert wait_until(lambda: {m.target_id for _, m, _ in rec.get("fix")} >= icaos, 30), procs.dump()
    assert all(k.endswith("radio/fix/adsb") and m.time_source == "receiver" for _, m, k in rec.get("fix"))
    assert wait_until(lambda: any(m.target_id == FOLLOWED_ICAO and m.target_name == FOLLOWED_CALLSIGN
                                  for _, m, _ in rec.get("fix")), 20)
    out = subprocess.run([sys.executable, "-m", "services.cli", "targets", "-c", str(cfg), "--json",
                          "--wait", "3", "--site", procs.site, "--connect", procs.endpoint],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    rows = {r["id"]: r for r in map(json.loads, out.stdout.splitlines())}
    assert set(rows) == icaos, (out.stdout, out.stderr)
    mine = rows[FOLLOWED_ICAO]
    assert mine["name"] == FOLLOWED_CALLSIGN and mine["source"] == "adsb" and mine["state"] == "airborne"
    assert 350 < mine["distance_m"] < 2000 and mine["alt_msl_m"] == pytest.approx(252, abs=20)   # 250 m above a site 2 m above MSL
    others = [r for i, r in rows.items() if i != FOLLOWED_ICAO]
    assert all(r["distance_m"] > 1500 for r in others)


def test_gimbal_follows_the_aircraft_chosen_by_flight_number_never_another(procs, bus, tmp_path):
    ends = _start_sim(procs, tmp_path)
    sc = load_scenario("adsb_approach")
    rec = Recorder()
    for name, topic in (("truth", T.SIM_TRUTH), ("simg", T.SIM_GIMBAL), ("cmd", T.GIMBAL_COMMAND),
                        ("status", T.SVC_STATUS)):
        bus.subscribe(topic, rec.cb(name))
    gimbal_link = tmp_path / "gimbal.pty"
    procs.start("sim", "gimbal", "--scenario", "adsb_approach", "--link", str(gimbal_link), name="sim-gimbal")
    assert wait_until(gimbal_link.exists, 30), procs.dump()
    from common.estimation.adsb_tuning import ADSB_ESTIMATOR, estimator_filter_toml
    cfg = tmp_path / "pipeline.toml"
    cfg.write_text(sc.site.toml() + f"""
[ingest]
source = "adsb"
port = "{ends['adsb beast']}"
[estimator]
target_source = "adsb"
target_id = "{FOLLOWED_CALLSIGN.lower()}"
{estimator_filter_toml(ADSB_ESTIMATOR)}
[gimbal]
port = "{gimbal_link}"
armed = true
""")
    names = ("ingest", "estimator", "pointing", "gimbal")
    for n in names:
        procs.start("run", n, "-c", str(cfg), name=n)
    assert bus.wait_for_alive(["sim-adsb", "sim-gimbal", *names], 60), procs.dump()
    assert wait_until(lambda: len(rec.get("cmd")) > 200, 60), procs.dump()
    time.sleep(6.0)
    t_start = time.time_ns()
    time.sleep(12.0)
    mount = MountModel()
    truth = [(m.t_sample_ns, m.pos_enu_m) for _, m, _ in rec.get("truth")]
    tt = np.array([t for t, _ in truth], dtype=float)
    pos = np.array([p for _, p in truth])
    sim = AdsbSim(sc, 0)            # the others' positions, from the same models
    t0_sim = tt[0] - 0.0
    errs, near_other = [], []
    # scored on the samples' own stamps: this process's receive time lags
    # under load and would pair the boresight with a later truth
    simg = [(m.t_sample_ns, m) for _, m, _ in rec.get("simg") if m.t_sample_ns >= t_start]
    assert len(simg) > 200
    for t, m in simg[::5]:
        k = int(np.clip(np.searchsorted(tt, t), 0, len(tt) - 1))
        bore = np.asarray(mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad))
        errs.append(math.degrees(float(angle_between_rad(bore, pos[k]))))
        ts = (t - t0_sim) * 1e-9
        near_other.append(min(math.degrees(float(angle_between_rad(bore, a.truth(ts)[0])))
                              for a in sim.aircraft[1:]))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    # 1 Hz positions with ~15 m accuracy at ~500 m: a working chain is within a few degrees;
    # 5 deg is the bound it always meets, a broken one (no track, another aircraft) never
    assert rms < 5.0, f"RMS pointing error {rms:.2f} deg"
    assert min(near_other) > 30.0
    est = [m for _, m, _ in rec.get("status") if m.service == "estimator"]
    assert est and est[-1].counters.get("fixes_other_target", 0) > 0
    # the registry's ADS-B timing (~1 Hz, gaps of 1-2 s, 3 s allowed): its fixes are
    # not reported stale at their normal rate (radio/fix's own 0.5 s is the beacon's)
    late = [m for m in est if m.uptime_s > 10.0]
    assert late and all(m.info.get("in radio/fix/adsb", "").startswith("alive") for m in late[-3:]), \
        [m.info.get("in radio/fix/adsb") for m in late[-3:]]
    assert not any("no recent message" in p for m in late for p in m.problems), late[-1].problems
