"""`tracker log info | export | replay` on synthetic logs and on a recorded
ingest run (real processes on a real Zenoh router for replay)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time

import pytest

from common import gpstime
from common import logfile as lf
from common import messages as M
from common import topics as T
from common.bus import Bus, wait_until
from common.codec.beacon import encode_v1, encode_v2
from common.log_recorder import TOPIC_IDS, topic_table
from services import cli
from services.logtools.records import LogSet

T0 = 1_718_000_000_000_000_000          # 2024-06-10T06:13:20Z


def _write_log(directory, site, n=50, t0=T0):
    """A small log: 10 Hz fixes, 20 Hz track (one seq skipped), zoom with NaN,
    raw frames, status with counters. Returns {topic name: [payloads]}."""
    clock = [t0]
    w = lf.LogWriter(lf.LogWriterParams(directory=str(directory)), site=site, topics=topic_table(),
                     host="fieldpc", wall_clock_ns=lambda: clock[0])
    out: dict[str, list] = {}

    def put(topic, msg, t):
        p = msg.encode()
        w.append(TOPIC_IDS[topic.name], t, p)
        out.setdefault(topic.name, []).append(p)

    for i in range(n):
        t = t0 + i * 100_000_000
        put(T.RADIO_FIX, M.BeaconFix(seq=i + 1, t_sample_ns=t, t_pub_ns=t, frame_id=i, lat_deg=47.0,
                                     lon_deg=8.0 + i * 1e-6, alt_hae_m=500.0, vel_enu_mps=(1.0, 2.0, 3.0),
                                     h_acc_m=math.nan, fix_valid=True), t)
        put(T.RADIO_RAW, M.RawFrame(seq=i + 1, t_sample_ns=t, t_pub_ns=t, frame=bytes([i, 0xFF, 0])), t)
        for k in range(2):
            s = 2 * i + k + 1 + (1 if 2 * i + k >= 10 else 0)     # seq 11 missing
            tt = t + k * 50_000_000
            put(T.TRACK_STATE, M.TrackState(seq=s, t_sample_ns=tt, t_pub_ns=tt, status="tracking",
                                            pos_enu_m=(i, 2.0, 3.0), cov_m=[0.5] * 36,
                                            fix_age_s=math.nan), tt)
        if i % 5 == 0:
            put(T.ZOOM_STATE, M.ZoomState(seq=i // 5 + 1, t_sample_ns=t, t_pub_ns=t, zoom_cmd_pos=i,
                                          fov_h_rad=math.nan, slant_range_m=120.0), t)
        if i % 10 == 0:
            put(T.SVC_STATUS, M.ServiceStatus(seq=i // 10 + 1, t_sample_ns=t, t_pub_ns=t, service="ingest",
                                              instance="ingest", host="fieldpc",
                                              counters={"frames_ok": i}, info={"port": "/dev/x"}), t)
    w.close()
    return w.files, out


def _run_cli(capsys, *argv):
    rc = cli.main(list(argv))
    return rc, capsys.readouterr().out


def test_info_reports_duration_topics_rates_and_gaps(tmp_path, capsys):
    files, _ = _write_log(tmp_path, "field")
    rc, out = _run_cli(capsys, "log", "info", files[0])
    assert rc == 0, out
    assert "site       field   host fieldpc" in out
    assert "GPS week 2318" in out                      # 2024-06-10
    assert "duration   4.950 s" in out
    row = next(ln for ln in out.splitlines() if ln.startswith("track/state"))
    count, rate, _bytes, pubs, gaps = row.split()[1:6]
    assert (count, pubs, gaps) == ("100", "1", "1") and abs(float(rate) - 99 / 4.95) < 0.01
    assert "gaps       1 messages missing by sequence number: track/state 1 (1 places)" in out
    # a torn tail is skipped with a warning, the rest still read
    with open(files[0], "ab") as f:
        f.write(b"\xc1\xe5\x01\x00" + b"\x00" * 9)
    rc, out = _run_cli(capsys, "log", "info", str(tmp_path))     # a directory: its files
    assert rc == 0 and "torn tail 13 B" in out and "warning:" in out
    rc, out = _run_cli(capsys, "log", "info", "--json", files[0])
    assert json.loads(out)["topics"]["radio/fix"]["count"] == 50


def test_samples_from_batches_come_back_in_time_order(tmp_path, capsys):
    """GIVEN a log as the logger writes batched topics (each batch's samples
    written when it arrives, stamped with their own publish time, so up to a
    batch period before records written earlier), WHEN it is read for replay
    and export, THEN records come in time order, none lost, ties in file order."""
    w = lf.LogWriter(lf.LogWriterParams(directory=str(tmp_path)), site="b", topics=topic_table(),
                     host="h", wall_clock_ns=lambda: T0)
    fix_id, trk_id = TOPIC_IDS["radio/fix"], TOPIC_IDS["track/state"]
    expect = []
    for b in range(20):                       # 10 batches a second of 10 track samples
        t_batch = T0 + b * 100_000_000
        w.append(fix_id, t_batch + 95_000_000, M.BeaconFix(seq=b + 1).encode())   # received directly
        for k in range(10):
            t = t_batch + k * 10_000_000
            w.append(trk_id, t, M.TrackState(seq=10 * b + k + 1, t_pub_ns=t).encode())
            expect.append((t, "track/state"))
        expect.append((t_batch + 95_000_000, "radio/fix"))
    w.append(fix_id, T0 + 2_000_000_000, M.BeaconFix(seq=21).encode())
    w.append(fix_id, T0 + 2_000_000_000, M.BeaconFix(seq=22).encode())      # a tie: kept in order
    expect += [(T0 + 2_000_000_000, "radio/fix")] * 2
    w.close()
    got = [(rec.t_recv_ns, e.key) for e, rec, _ in LogSet(w.files).raw_records()]
    assert got == sorted(expect)
    ts = [t for t, _ in got]
    assert ts == sorted(ts) and len(got) == 222
    fixes = [M.BeaconFix.decode(bytes(rec.payload)).seq for e, rec, _ in LogSet(w.files).raw_records()
             if e.key == "radio/fix"]
    assert fixes == list(range(1, 23))
    file_order = [rec.t_recv_ns for _, rec, _ in LogSet(w.files).raw_records(ordered=False)]
    assert file_order != sorted(file_order)
    out_dir = tmp_path / "csv"
    rc, out = _run_cli(capsys, "log", "export", w.files[0], "--csv", str(out_dir))
    assert rc == 0, out
    with open(out_dir / "track_state.csv") as f:
        assert [int(r["seq"]) for r in csv.DictReader(f)] == list(range(1, 201))


def test_export_csv_flattens_fields(tmp_path, capsys):
    files, sent = _write_log(tmp_path / "log", "field")
    out_dir = tmp_path / "csv"
    rc, out = _run_cli(capsys, "log", "export", files[0], "--csv", str(out_dir))
    assert rc == 0, out
    assert sorted(os.listdir(out_dir)) == ["radio_fix.csv", "radio_raw.csv", "svc_status.csv",
                                           "track_state.csv", "zoom_state.csv"]
    with open(out_dir / "radio_fix.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 50
    r = rows[3]
    assert r["topic"] == "radio/fix" and int(r["t_recv_ns"]) == T0 + 300_000_000
    assert float(r["lon_deg"]) == 8.0 + 3e-6 and r["h_acc_m"] == "nan"
    assert (r["vel_enu_mps[0]"], r["vel_enu_mps[2]"]) == ("1.0", "3.0") and r["fix_valid"] == "true"
    with open(out_dir / "track_state.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 100 and rows[0]["cov_m[35]"] == "0.5"
    with open(out_dir / "svc_status.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows[2]["topic"] == "svc/fieldpc/ingest/status" and rows[2]["counters.frames_ok"] == "20"
    assert rows[2]["info.port"] == "/dev/x"
    with open(out_dir / "radio_raw.csv") as f:
        assert next(csv.DictReader(f))["frame"] == "00ff00"


def test_export_mcap_has_json_schemas_and_nan_as_null(tmp_path, capsys):
    from mcap.reader import make_reader

    files, sent = _write_log(tmp_path / "log", "field")
    path = tmp_path / "x.mcap"
    rc, out = _run_cli(capsys, "log", "export", files[0], "--mcap", str(path))
    assert rc == 0, out
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        channels = {c.topic: c for c in summary.channels.values()}
        msgs: dict[str, list] = {}
        for schema, channel, message in reader.iter_messages():
            assert b"NaN" not in message.data
            msgs.setdefault(channel.topic, []).append((json.loads(message.data), message))
        meta = [m for m in reader.iter_metadata()]
    assert set(channels) == {"radio/fix", "radio/raw", "track/state", "zoom/state",
                             "svc/fieldpc/ingest/status"}
    assert all(c.message_encoding == "json" for c in channels.values())
    s = schemas["beacon_tracker.ZoomState"]
    assert s.encoding == "jsonschema"
    js = json.loads(s.data)
    assert js["properties"]["fov_h_rad"]["type"] == ["number", "null"]
    assert js["properties"]["zoom_cmd_pos"]["type"] == "integer"
    zoom = msgs["zoom/state"]
    assert len(zoom) == 10 and zoom[0][0]["fov_h_rad"] is None and zoom[0][0]["slant_range_m"] == 120.0
    fix, m = msgs["radio/fix"][4]
    assert fix["h_acc_m"] is None and fix["vel_enu_mps"] == [1.0, 2.0, 3.0] and fix["frame_id"] == 4
    assert m.log_time == T0 + 400_000_000 and m.sequence == 5
    assert msgs["radio/raw"][1][0]["frame"] == "Af8A"            # base64 of 01 ff 00
    assert len(msgs["track/state"]) == 100 and len(msgs["track/state"][0][0]["cov_m"]) == 36
    assert meta and meta[0].name == "mrslog" and meta[0].metadata["site"] == "field"


def test_export_rrd(tmp_path, capsys):
    pytest.importorskip("rerun")
    files, _ = _write_log(tmp_path / "log", "field")
    path = tmp_path / "x.rrd"
    rc, out = _run_cli(capsys, "log", "export", files[0], "--rrd", str(path),
                       "--site-lat", "47.0", "--site-lon", "8.0", "--site-height", "450")
    assert rc == 0, out
    assert path.stat().st_size > 1000 and "radio/fix" in out


# ---------------------------------------------------------------- replay (processes)
def test_replay_refuses_a_live_gimbal_site_and_works_with_force_or_a_replay_site(procs, bus, site,
                                                                                tmp_path):
    files, sent = _write_log(tmp_path / "log", f"{site}src", n=20)
    got_live, got_replay = [], []
    bus.subscribe(T.RADIO_FIX, lambda item, k: got_live.append(item[1]), raw=True)
    rcfg = dataclasses.replace(bus.cfg, site=f"{site}src-replay")
    rbus = Bus(bus.session, rcfg, "tester2")
    rbus.subscribe(T.RADIO_FIX, lambda item, k: got_replay.append(item[1]), raw=True)
    rbus.subscribe(T.ZOOM_STATE, lambda item, k: got_replay.append(item[1]), raw=True)
    token = bus.session.liveliness().declare_token(T.alive_key(site, "rig", "gimbal"))
    try:
        p = procs.start("log", "replay", files[0], "--site", site, "--fast")
        assert p.p.wait(30) == 3, p.output()
        assert "refusing to replay into site" in p.output() and "rig/gimbal" in p.output()
        assert got_live == []
        p = procs.start("log", "replay", files[0], "--site", site, "--speed", "20", "--force")
        assert p.p.wait(30) == 0, p.output()
        assert wait_until(lambda: len(got_live) == 20, 10), (len(got_live), p.output())
        assert got_live == sent["radio/fix"]          # byte for byte, original seq and times
    finally:
        token.undeclare()
    # the default: a separate replay site, no gimbal there, no --force needed
    p = procs.start("log", "replay", files[0], "--fast")
    assert p.p.wait(30) == 0, p.output()
    assert wait_until(lambda: len(got_replay) == 20 + 4, 10), (len(got_replay), p.output())
    assert sorted(got_replay) == sorted(sent["radio/fix"] + sent["zoom/state"])
    assert f"to site '{site}src-replay'" in p.output()
    rbus.close()


def test_raw_replay_reproduces_a_recorded_ingest_run_with_the_logs_gps_week(procs, bus, site,
                                                                           tmp_path, pty_pair):
    master, slave = pty_pair
    logdir = tmp_path / "logs"
    procs.start("run", "logger", "--set", f"directory='{logdir}'")
    procs.start("run", "ingest", "--set", f"port='{slave}'")
    assert bus.wait_for_alive(["logger", "ingest"], 30), procs.dump()
    statuses = {}
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.__setitem__(m.instance, m))
    time.sleep(1.0)
    itow0 = gpstime.gps_ns_to_itow_ms(gpstime.unix_ns_to_gps_ns(time.time_ns()))
    n = 30
    for i in range(n):
        os.write(master, encode_v2(beacon_id=5, frame_id=i, timestamp_ms=1000 + 100 * i,
                                   itow_ms=itow0 + 100 * i, lat_deg=46.5, lon_deg=7.5 + i * 1e-6,
                                   alt_hae_m=800.0, alt_msl_m=750.0, vel_ned_mps=(1.0, 2.0, 0.0)))
        if i % 3 == 0:
            os.write(master, encode_v1(frame_id=i, timestamp_ms=i * 100, lat_deg=46.6, lon_deg=7.6,
                                       alt_msl_m=100.0))
        time.sleep(0.02)
    assert wait_until(lambda: statuses.get("ingest") and statuses["ingest"].counters.get("fixes_out") == n + 10
                      and statuses.get("logger") and statuses["logger"].counters.get("records_in", 0) > 3 * n,
                      15), procs.dump()
    time.sleep(1.0)
    procs.stop_all()
    files = lf.list_log_files(logdir)
    logged = []
    with lf.LogReader(files[0]) as r:
        fid = TOPIC_IDS["radio/fix"]
        logged = [M.BeaconFix.decode(bytes(x.payload)) for x in r if x.topic_id == fid]
    assert len(logged) == n + 10

    def key(m):
        alt = None if math.isnan(m.alt_hae_m) else m.alt_hae_m
        return (m.frame_version, m.frame_id, m.t_gps_ns, m.t_sample_ns, m.t_rx_ns, m.lat_deg, m.lon_deg,
                alt, m.vel_enu_mps)

    fixes = []
    rsite = f"{site}-raw"
    rbus = Bus(bus.session, dataclasses.replace(bus.cfg, site=rsite), "tester3")
    rbus.subscribe(T.RADIO_FIX, lambda m, k: fixes.append(m))
    p = procs.start("log", "replay", files[0], "--mode", "raw", "--fast", "--site", rsite)
    assert p.p.wait(30) == 0, p.output()
    assert wait_until(lambda: len(fixes) == n + 10, 10), (len(fixes), p.output())
    assert sorted(map(key, fixes)) == sorted(map(key, logged))

    # the same flight "four weeks ago": the GPS week comes from the log, not from today's clock
    shift = 28 * 86400 * 1_000_000_000
    old_dir = tmp_path / "old"
    w = lf.LogWriter(lf.LogWriterParams(directory=str(old_dir)), site="old", topics=topic_table(),
                     host="h", wall_clock_ns=lambda: T0)
    with lf.LogReader(files[0]) as r:
        rid = TOPIC_IDS["radio/raw"]
        for x in r:
            if x.topic_id == rid:
                raw = M.RawFrame.decode(bytes(x.payload))
                raw.t_sample_ns -= shift
                w.append(rid, x.t_recv_ns - shift, raw.encode())
    w.close()
    fixes.clear()
    p = procs.start("log", "replay", w.files[0], "--mode", "raw", "--fast", "--site", rsite)
    assert p.p.wait(30) == 0, p.output()
    assert wait_until(lambda: len(fixes) == n + 10, 10), (len(fixes), p.output())
    v2_old = sorted((m.frame_id, m.t_gps_ns, m.t_sample_ns) for m in fixes if m.frame_version == 2)
    v2_now = sorted((m.frame_id, m.t_gps_ns, m.t_sample_ns) for m in logged if m.frame_version == 2)
    assert [(f, g - shift, s - shift) for f, g, s in v2_now] == v2_old
    week_now = v2_now[0][1] // gpstime.WEEK_NS
    assert {g // gpstime.WEEK_NS for _, g, _ in v2_old} == {week_now - 4}
    rbus.close()
