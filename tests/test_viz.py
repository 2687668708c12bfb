"""The viz service and the scene it draws (common/scene.py).

- the service as a real process on a real router, fed a short synthetic run
  by this process, saving an .rrd that is read back (entities, counts after
  decimation, last values, both timelines, the blueprint);
- the same drawing code on a list of messages, as a flight log gives them;
- a viewer (a `rerun --serve-grpc` process) killed mid-run: the service keeps
  drawing and publishing its status, and exits cleanly.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from rerun.chunk import RrdReader

from common import messages as M
from common import scene as S
from common import topics as T
from common.bus import wait_until
from common.geodesy import Site
from common.pointing.mount import MountModel, MountParams
from common.procs import free_tcp_port, wait_tcp_port

SITE = Site(lat_deg=47.3977, lon_deg=8.5456, height_m=480.0, height_datum="msl", geoid_sep_m=48.0)
MOUNT = MountParams(az_offset_rad=0.1, el_offset_rad=-0.02)
SITE_TOML = ("site = {lat_deg = 47.3977, lon_deg = 8.5456, height_m = 480.0, height_datum = 'msl', "
             "geoid_sep_m = 48.0}\nmount = {az_offset_rad = 0.1, el_offset_rad = -0.02}\n")
COV_DIAG = (4.0, 9.0, 16.0)


# ---- reading a recording back ----------------------------------------------------
def read_rrd(path: Path) -> tuple[dict[str, list[dict]], dict[str, list[dict]], list]:
    """(temporal rows per entity sorted by sample_time, static rows per entity,
    blueprint stores). A row maps column names (components, timelines as int ns)
    to values."""
    rows: dict[str, list[dict]] = defaultdict(list)
    static: dict[str, list[dict]] = defaultdict(list)
    reader = RrdReader(path)
    for ch in reader.stream():
        rb = ch.to_record_batch()
        cols = {}
        for name in rb.schema.names:
            if name.startswith("rerun.controls"):
                continue
            col = rb.column(name)
            if pa.types.is_timestamp(col.type):
                col = col.cast(pa.int64())
            cols[name] = col.to_pylist()
        out = static if ch.is_static else rows
        for i in range(ch.num_rows):
            out[ch.entity_path].append({k: v[i] for k, v in cols.items()})
    for r in rows.values():
        r.sort(key=lambda row: row.get(S.SAMPLE_TIME) or 0)
    return rows, static, reader.blueprints()


def last(rows, entity, component):
    vals = [r[component] for r in rows["/" + entity] if r.get(component) is not None]
    assert vals, f"{entity}: no {component}"
    return vals[-1]


# ---- a synthetic run -----------------------------------------------------------------
def circle(t_s: float):
    w = 0.2
    pos = (100.0 * math.sin(w * t_s), 150.0 - 100.0 * math.cos(w * t_s), 40.0)
    vel = (20.0 * math.cos(w * t_s), 20.0 * math.sin(w * t_s), 0.0)
    return pos, vel


def synthetic(t_s: float, mm: MountModel) -> dict:
    """Messages of every fast topic at time t_s (t_sample_ns set by the caller)."""
    pos, vel = circle(t_s)
    track = (pos[0] + 1.0, pos[1], pos[2])
    cov = [0.0] * 36
    for i, v in enumerate(COV_DIAG):
        cov[7 * i] = v
    for i in range(3, 6):
        cov[7 * i] = 0.25
    el, az = mm.direction_to_shafts(track)
    rng = math.dist((0, 0, 0), track)
    return {
        T.SIM_TRUTH.name: M.TruthState(pos_enu_m=pos, vel_enu_mps=vel, scenario="test"),
        T.TRACK_STATE.name: M.TrackState(status="tracking", pos_enu_m=track, vel_enu_mps=vel, cov_m=cov,
                                         fix_age_s=0.05),
        T.POINTING_SETPOINT.name: M.GimbalSetpoint(el_shaft_rad=el, az_shaft_rad=az, lead_enu_m=track,
                                                   slant_range_m=rng, mode="tracking"),
        T.GIMBAL_COMMAND.name: M.GimbalCommand(el_shaft_rad=el, az_shaft_rad=az, state="following"),
        T.GIMBAL_FEEDBACK.name: M.GimbalFeedback(el_shaft_rad=el - 0.002, az_shaft_rad=az - 0.003),
    }


def fix_at(t_s: float, frame_id: int, offset=(0.0, 0.0, 0.0)) -> M.BeaconFix:
    pos, vel = circle(t_s)
    lat, lon, alt = SITE.enu_to_geodetic(np.asarray(pos) + offset)
    return M.BeaconFix(beacon_id=1, frame_id=frame_id, frame_version=2, time_source="gps",
                       lat_deg=float(lat), lon_deg=float(lon), alt_hae_m=float(alt),
                       alt_msl_m=float(SITE.hae_to_msl(alt)), vel_enu_mps=vel, fix_valid=True, hdop=1.0)


class Feeder:
    """Publishes the synthetic run from this process at ~100 Hz (fast topics),
    10 Hz fixes, 2 Hz zoom, 1 Hz link, a status change and one rejection;
    keeps every message sent, per topic."""

    REJECT_FRAME = 12

    def __init__(self, bus):
        self.pubs = {t.name: bus.publisher(t) for t in S.DRAWN_TOPICS if not t.is_per_service}
        self.mm = MountModel(MOUNT)
        self.sent: dict[str, list] = defaultdict(list)
        self.rejected_pos = None

    def wait_for_viz(self, timeout_s: float = 10.0) -> bool:
        """Every publisher matched by the viz's subscribers (nothing lost at the start)."""
        return wait_until(lambda: all(p.has_subscribers for p in self.pubs.values()), timeout_s)

    def put(self, name: str, msg, t_ns: int):
        msg.t_sample_ns = t_ns
        self.pubs[name].put(msg)
        self.sent[name].append(msg)
        return msg

    def run(self, duration_s: float, stop: threading.Event | None = None, rate_hz: float = 100.0):
        t0 = time.monotonic()
        i = 0
        self.put(T.TRACK_EVENT.name, M.TrackEvent(kind="status", status="tracking",
                                                  prev_status="initialising"), time.time_ns())
        while time.monotonic() - t0 < duration_s and not (stop and stop.is_set()):
            t_s = i / rate_hz
            now = time.time_ns()
            for name, msg in synthetic(t_s, self.mm).items():
                self.put(name, msg, now)
            if i % 10 == 0:
                fid = i // 10
                off = (40.0, 0.0, 0.0) if fid == self.REJECT_FRAME else (0.0, 0.0, 0.0)
                fix = self.put(T.RADIO_FIX.name, fix_at(t_s, fid, off), now)
                if fid == self.REJECT_FRAME:
                    self.rejected_pos = np.asarray(circle(t_s)[0]) + off
                    # the estimator names the fix by its seq (and says where it was, which
                    # the scene uses only if the fix itself was lost on the bus)
                    self.put(T.TRACK_EVENT.name, M.TrackEvent(kind="fix_rejected", gate="acceleration",
                                                              value=80.0, threshold=49.0, fix_frame_id=fid,
                                                              fix_seq=fix.seq,
                                                              pos_enu_m=tuple(self.rejected_pos)), now)
            if i % 50 == 0:
                self.put(T.ZOOM_STATE.name, M.ZoomState(zoom_cmd_pos=1000 + i, zoom_reported_pos=990 + i,
                                                        fov_h_rad=0.2 - 0.0001 * i, camera_ok=True), now)
            if i % 100 == 0:
                self.put(T.RADIO_LINK.name, M.LinkStats(frame_rate_hz=112.0, fix_rate_hz=10.0,
                                                        loss_ratio=0.01, crc_errors=i // 100), now)
            i += 1
            delay = t0 + i / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        return time.monotonic() - t0


def viz_config(tmp_path: Path, **outputs) -> Path:
    lines = ["[viz]", SITE_TOML]
    for k, v in outputs.items():
        lines.append(f"{k} = {v!r}" if isinstance(v, str) else f"{k} = {str(v).lower()}")
    p = tmp_path / "viz.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def wait_for_viz_past(statuses: list, t_ns: int, margin_s: float = 0.5, timeout_s: float = 20.0) -> bool:
    """Until the viz process has itself run margin_s past t_ns (a status it
    published then): what was sent before t_ns on loopback has reached it,
    however late this test's own thread is scheduled."""
    return wait_until(lambda: any(s.t_pub_ns > t_ns + margin_s * 1e9 for s in statuses), timeout_s)


def start_viz(procs, bus, cfg: Path):
    p = procs.start("run", "viz", "-c", str(cfg), env={"TRACKER_LOG": "INFO"})
    assert bus.wait_for_alive(["viz"], 40), procs.dump()
    return p


# ---- the service ------------------------------------------------------------------------
def test_viz_service_records_a_synthetic_run(procs, bus, tmp_path):
    rrd = tmp_path / "live.rrd"
    statuses = []
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m), instance="viz")
    p = start_viz(procs, bus, viz_config(tmp_path, save=str(rrd)))
    feeder = Feeder(bus)
    assert feeder.wait_for_viz(), procs.dump()
    duration = feeder.run(3.0)
    t_end = time.time_ns()
    assert wait_for_viz_past(statuses, t_end), procs.dump()
    assert p.stop() == 0, p.output()
    assert "drew" in p.output()

    rows, static, blueprints = read_rrd(rrd)
    assert blueprints, "the default blueprint is shipped with the recording"
    sent = feeder.sent
    # every entity of the scene is there
    for e in (S.E_GRID, S.E_RINGS, S.E_NORTH, S.E_STATION, S.E_MOUNT):
        assert "/" + e in static, e
    for e in (S.E_FIX, S.E_FIX_REJECTED, S.E_TRACK, S.E_TRACK_VEL, S.E_TRACK_COV,
              S.E_TRACK_TRAIL, S.E_SETPOINT_RAY, S.E_LEAD, S.E_FEEDBACK_RAY, S.E_CAMERA, S.E_TRUTH,
              S.E_TRUTH_PATH,
              S.plot(S.P_AZ, T.POINTING_SETPOINT), S.plot(S.P_AZ, T.GIMBAL_FEEDBACK),
              S.plot(S.P_EL, T.GIMBAL_FEEDBACK), S.plot(S.P_ERR, T.GIMBAL_FEEDBACK, "vs_truth"),
              S.plot(S.P_RANGE, T.POINTING_SETPOINT), S.plot(S.P_ZOOM_POS, T.ZOOM_STATE),
              S.plot(S.P_FOV, T.ZOOM_STATE), S.plot(S.P_LINK_RATE, T.RADIO_LINK),
              S.plot(S.P_FIX_AGE, T.TRACK_STATE), f"plots/{S.P_GATES}/track/event/acceleration",
              S.log_path(T.TRACK_EVENT)):
        assert rows["/" + e], f"{e} missing; have {sorted(rows)}"

    # fast topics decimated to <= 30 Hz; the rest drawn one by one
    n_track = len(rows["/" + S.E_TRACK])
    assert len(sent[T.TRACK_STATE.name]) >= 250
    assert 0.5 * 30 * duration <= n_track <= 30 * (duration + 1.5), n_track
    assert len(rows["/" + S.plot(S.P_AZ, T.GIMBAL_FEEDBACK)]) <= 30 * (duration + 1.5)
    # radio/fix is a latest-wins (DROP) topic on the bus: a rare loss is by design
    assert len(sent[T.RADIO_FIX.name]) - 2 <= len(rows["/" + S.E_FIX]) <= len(sent[T.RADIO_FIX.name])
    # link and zoom are reliable topics: every message drawn
    assert len(rows["/" + S.plot(S.P_LINK_RATE, T.RADIO_LINK)]) == len(sent[T.RADIO_LINK.name])
    assert len(rows["/" + S.plot(S.P_FOV, T.ZOOM_STATE)]) == len(sent[T.ZOOM_STATE.name])

    # last values: the newest drawn sample is one of the last published (the
    # fast topics are latest-wins on the bus: under load the very last may be
    # dropped), drawn with that message's values at its sample time
    def drawn_last(topic, entity):
        row = rows["/" + entity][-1]
        by_t = {m.t_sample_ns: m for m in sent[topic.name]}
        assert row[S.SAMPLE_TIME] in by_t, f"{entity}: drawn at a time nothing was published"
        assert row[S.SAMPLE_TIME] >= sent[topic.name][-10].t_sample_ns, f"{entity}: not among the last"
        msg = by_t[row[S.SAMPLE_TIME]]
        assert row[S.RX_TIME] >= msg.t_pub_ns
        return row, msg

    row, tr = drawn_last(T.TRACK_STATE, S.E_TRACK)
    assert row["Points3D:positions"][0] == pytest.approx(tr.pos_enu_m, abs=1e-3)
    assert last(rows, S.E_TRACK, "Points3D:labels") == ["tracking"]
    half = last(rows, S.E_TRACK_COV, "Ellipsoids3D:half_sizes")
    assert sorted(half[0]) == pytest.approx(sorted(math.sqrt(v) for v in COV_DIAG), rel=1e-5)
    assert sorted(half[1]) == pytest.approx(sorted(3 * math.sqrt(v) for v in COV_DIAG), rel=1e-5)
    row, fb = drawn_last(T.GIMBAL_FEEDBACK, S.plot(S.P_AZ, T.GIMBAL_FEEDBACK))
    assert row["Scalars:scalars"] == pytest.approx([math.degrees(fb.az_shaft_rad)])
    row, fb = drawn_last(T.GIMBAL_FEEDBACK, S.E_FEEDBACK_RAY)
    ray = np.asarray(row["LineStrips3D:strips"][0])
    d = MountModel(MOUNT).shafts_to_direction(fb.el_shaft_rad, fb.az_shaft_rad)
    assert ray[1] / np.linalg.norm(ray[1]) == pytest.approx(d, abs=1e-5)
    assert last(rows, S.plot(S.P_FOV, T.ZOOM_STATE), "Scalars:scalars") == \
        pytest.approx([math.degrees(sent[T.ZOOM_STATE.name][-1].fov_h_rad)])
    # the rejected fix: drawn apart, labelled with the gate, where the fix was
    rej = rows["/" + S.E_FIX_REJECTED][-1]
    assert rej["Points3D:labels"] == ["acceleration"]
    assert rej["Points3D:positions"][0] == pytest.approx(feeder.rejected_pos, abs=0.01)
    texts = [r["TextLog:text"][0] for r in rows["/" + S.log_path(T.TRACK_EVENT)]]
    assert any("initialising -> tracking" in t for t in texts), texts
    assert any(f"fix {Feeder.REJECT_FRAME} rejected by the acceleration gate" in t for t in texts), texts


# ---- a log drawn into a recording ------------------------------------------------------
def _log_records(t0_ns: int, seconds: float = 2.0):
    """(topic, msg, t_rx_ns) as a flight log gives them: 200 Hz fast topics."""
    mm = MountModel(MOUNT)
    recs = [(T.ZOOM_STATE.name, M.ZoomState(fov_h_rad=0.1, t_sample_ns=t0_ns), t0_ns)]
    n = int(seconds * 200)
    for i in range(n):
        t_ns = t0_ns + i * 5_000_000
        for name, msg in synthetic(i / 200, mm).items():
            msg.t_sample_ns = t_ns
            recs.append((name, msg, t_ns + 1_000_000))
        if i % 20 == 0:
            fid = i // 20
            fix = fix_at(i / 200, fid)
            fix.t_sample_ns = t_ns
            fix.seq = fid + 1
            if fid == 3:   # the rejection is logged before the fix reaches the viewer
                recs.append((T.TRACK_EVENT.name, M.TrackEvent(kind="fix_rejected", gate="mahalanobis",
                                                              fix_seq=fix.seq, fix_frame_id=fid,
                                                              t_sample_ns=t_ns), t_ns))
            recs.append((T.RADIO_FIX.name, fix, t_ns + 60_000_000))
    recs.append((T.RADIO_RAW.name, M.RawFrame(t_sample_ns=t0_ns), t0_ns))     # not drawn
    return recs


def test_a_log_is_drawn_into_a_recording_with_decimation(tmp_path):
    t0 = 1_790_000_000_000_000_000
    recs = _log_records(t0)
    path = tmp_path / "log.rrd"
    scene = S.write_rrd(path, recs, SITE, MOUNT, recording_name="test log")
    rows, static, blueprints = read_rrd(path)
    assert blueprints
    assert scene.ignored == 1
    # 2 s of 200 Hz decimated to one sample per 1/30 s slot: 60 or 61
    for e in (S.E_TRACK, S.E_SETPOINT_RAY, S.E_FEEDBACK_RAY, S.E_TRUTH, S.plot(S.P_AZ, T.GIMBAL_COMMAND)):
        assert 59 <= len(rows["/" + e]) <= 61, (e, len(rows["/" + e]))
    fixes = [m for n, m, _ in recs if n == T.RADIO_FIX.name]
    assert len(rows["/" + S.E_FIX]) == len(fixes) == 20
    f = fixes[-1]
    want = SITE.geodetic_to_enu(f.lat_deg, f.lon_deg, f.alt_hae_m)
    assert rows["/" + S.E_FIX][-1]["Points3D:positions"][0] == pytest.approx(want, abs=1e-3)
    # the rejection named a fix not yet drawn: it is marked when the fix arrives
    rej = rows["/" + S.E_FIX_REJECTED][-1]
    want = SITE.geodetic_to_enu(fixes[3].lat_deg, fixes[3].lon_deg, fixes[3].alt_hae_m)
    assert rej["Points3D:labels"] == ["mahalanobis"]
    assert rej["Points3D:positions"][0] == pytest.approx(want, abs=1e-3)
    assert len(rows["/" + S.E_FIX_REJECTED]) == 1
    # timelines: sample time and receive time of the last drawn track sample
    row = rows["/" + S.E_TRACK][-1]
    assert row[S.SAMPLE_TIME] <= t0 + 2_000_000_000 and row[S.RX_TIME] == row[S.SAMPLE_TIME] + 1_000_000
    # the frustum has the zoom's FOV: focal length = (w/2)/tan(fov/2)
    ph = [r for r in rows["/" + S.E_CAMERA] if r.get("Pinhole:image_from_camera")][-1]
    fx = np.asarray(ph["Pinhole:image_from_camera"]).ravel()[0]
    res = ph["Pinhole:resolution"][0]
    assert 2 * math.atan(res[0] / 2 / fx) == pytest.approx(0.1, rel=1e-5)
    assert res[0] / res[1] == pytest.approx(16 / 9)


def test_ellipsoid_and_camera_geometry():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    p = a @ a.T + np.eye(3)
    cov = np.zeros((6, 6))
    cov[:3, :3] = p
    half, rot = S.position_ellipsoid(cov.ravel().tolist())
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert rot @ np.diag(half ** 2) @ rot.T == pytest.approx(p)
    q = S.quat_xyzw(rot)
    x, y, z, w = q
    r_q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert r_q == pytest.approx(rot, abs=1e-9)
    assert S.position_ellipsoid([]) is None
    assert S.position_ellipsoid([math.nan] * 36) is None
    d = np.array([0.3, 0.8, 0.52])
    d /= np.linalg.norm(d)
    c = S.camera_rotation(d)
    assert c @ c.T == pytest.approx(np.eye(3), abs=1e-12)
    assert c[:, 2] == pytest.approx(d) and c[2, 0] == pytest.approx(0.0)   # forward, level horizon
    assert c[2, 1] < 0                                                    # image down is down
    assert S.camera_rotation((0.0, 0.0, 1.0)) @ S.camera_rotation((0.0, 0.0, 1.0)).T == \
        pytest.approx(np.eye(3))


# ---- a viewer that goes away ----------------------------------------------------------------
def _viewer(port: int, rrd: Path) -> subprocess.Popen:
    """A stand-in for a remote viewer: `rerun --port P --save FILE` receives
    what SDKs push to it and writes it to FILE. `rerun` is a wrapper script
    that runs the binary as its child: signal the process group."""
    rerun = Path(sys.executable).parent / "rerun"
    p = subprocess.Popen([str(rerun), "--port", str(port), "--save", str(rrd)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    assert wait_tcp_port(port, 20), "the rerun viewer stand-in did not start"
    return p


@pytest.mark.filterwarnings("ignore:RRD file has no footer")   # the stand-in viewer's own file
def test_viz_survives_the_viewer_going_away_and_coming_back(procs, bus, tmp_path):
    port = free_tcp_port()
    viewers = [_viewer(port, tmp_path / "viewer1.rrd")]
    try:
        rrd = tmp_path / "alongside.rrd"
        p = start_viz(procs, bus, viz_config(tmp_path, connect=f"rerun+http://127.0.0.1:{port}/proxy",
                                             save=str(rrd)))
        statuses = []
        bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m), instance="viz")
        feeder = Feeder(bus)
        assert feeder.wait_for_viz(), procs.dump()
        stop = threading.Event()
        th = threading.Thread(target=feeder.run, args=(60.0, stop), daemon=True)
        th.start()
        try:
            assert wait_until(lambda: any(s.counters.get("drawn", 0) > 30 and s.info.get("viewer") == "connected"
                                          for s in statuses), 10), procs.dump()
            _signal_group(viewers[0], signal.SIGKILL)
            t_kill = time.time_ns()
            drawn_at_kill = max(s.counters.get("drawn", 0) for s in statuses)
            # the service keeps drawing and reporting (one status a second) and notices
            assert wait_until(lambda: sum(s.t_pub_ns > t_kill for s in statuses) >= 3, 8), procs.dump()
            after = [s for s in statuses if s.t_pub_ns > t_kill]
            assert after[-1].counters["drawn"] > drawn_at_kill + 30
            assert after[-1].state == "running"
            assert after[-1].info["viewer"] == "not answering"
            # a viewer that comes back gets the scene again, static layer included
            viewers.append(_viewer(port, tmp_path / "viewer2.rrd"))
            assert wait_until(lambda: statuses[-1].counters.get("viewer_attaches") == 2, 8), procs.dump()
            t_attach = statuses[-1].t_pub_ns
            # it draws to the new viewer for a while: two more of its once-a-second statuses
            assert wait_until(lambda: sum(s.t_pub_ns > t_attach for s in statuses) >= 2, 8), procs.dump()
        finally:
            stop.set()
            th.join(5)
        t = time.monotonic()
        assert p.stop(timeout_s=15) == 0, p.output()
        assert time.monotonic() - t < 10, "exit took too long"
        _signal_group(viewers[1], signal.SIGINT)
        rows, static, _ = read_rrd(tmp_path / "viewer2.rrd")
        assert "/" + S.E_GRID in static and len(rows["/" + S.E_TRACK]) > 10
        rows, _, _ = read_rrd(rrd)
        assert len(rows["/" + S.E_TRACK]) > 60     # the file kept everything
    finally:
        for v in viewers:
            _signal_group(v, signal.SIGKILL)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(5)


# ---- outputs and configuration ------------------------------------------------------------
def test_viz_serves_the_web_viewer_and_grpc(procs, bus, tmp_path):
    grpc_port, web_port = free_tcp_port(), free_tcp_port()
    p = start_viz(procs, bus, viz_config(tmp_path, serve=True, serve_bind="127.0.0.1", grpc_port=grpc_port,
                                         web_port=web_port))
    assert wait_tcp_port(grpc_port, 10) and wait_tcp_port(web_port, 10), procs.dump()
    with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=5) as r:
        assert r.status == 200 and b"Rerun" in r.read()
    other = _non_loopback_address()
    if other:                             # the gRPC server is bound to loopback only
        with pytest.raises(OSError):
            socket.create_connection((other, grpc_port), timeout=0.5).close()
    assert wait_until(lambda: f"?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy" in p.output(), 5), p.output()
    assert p.stop() == 0, p.output()


def _non_loopback_address() -> str | None:
    """This machine's outgoing IPv4 address, or None if it has only loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))      # no packet is sent: picks the outgoing address
            addr = s.getsockname()[0]
        except OSError:
            return None
    return None if addr.startswith("127.") else addr


def test_viz_config_is_validated():
    from common.config import ConfigError, build
    from services.viz.service import VizConfig
    site = {"lat_deg": 47.0, "lon_deg": 8.0, "height_m": 500.0}
    cfg = build(VizConfig, {"site": site, "save": "x.rrd", "mount": {"az_offset_rad": 0.1},
                            "scene": {"ring_radii_m": [100, 300]}}, "viz")
    assert cfg.site.alt_hae_m == 500.0 and cfg.mount.az_offset_rad == 0.1
    assert cfg.scene.ring_radii_m == (100.0, 300.0)
    for bad, words in (({"site": site}, "no output"),
                       ({"site": site, "connect": "http://x:9876"}, "gRPC URL"),
                       ({"site": site, "serve": True, "serve_bind": "laptop"}, "IP address"),
                       ({"site": {**site, "height_datum": "agl"}, "save": "x.rrd"}, "height_datum"),
                       ({"site": site, "save": "/nonexistent-dir/x.rrd"}, "does not exist"),
                       ({"site": site, "save": "x.rrd", "draw_rate_hz": 0}, "draw_rate_hz")):
        with pytest.raises(ConfigError, match=words):
            build(VizConfig, bad, "viz")


def test_the_optical_preview_is_drawn_beside_the_scene(tmp_path):
    """GIVEN optical/preview messages (one locked, one not) WHEN drawn into a
    recording THEN the JPEG, the detection box coloured by lock state, the
    prediction with its search radius and the lock change are there."""
    import cv2
    t0 = 1_790_000_000_000_000_000
    ok, jpg = cv2.imencode(".jpg", np.full((90, 160, 3), 200, np.uint8))
    p1 = M.OpticalPreview(t_sample_ns=t0, frame_counter=7, jpeg=jpg.tobytes(), width_px=160, height_px=90,
                          scale=0.5, found=True, centroid_x_px=80.5, centroid_y_px=40.25, size_px=6.0,
                          pred_x_px=81.0, pred_y_px=41.0, search_radius_px=4.0, lock_state="tracking")
    p2 = M.OpticalPreview(t_sample_ns=t0 + 300_000_000, frame_counter=11, jpeg=jpg.tobytes(), width_px=160,
                          height_px=90, found=False, pred_x_px=82.0, pred_y_px=42.0, search_radius_px=9.0,
                          lock_state="coasting", reason="gated")
    path = tmp_path / "p.rrd"
    S.write_rrd(path, [(T.OPTICAL_PREVIEW.name, p1, t0), (T.OPTICAL_PREVIEW.name, p2, t0 + 300_000_000)], SITE, MOUNT)
    rows, static, blueprints = read_rrd(path)
    assert len(rows["/" + S.E_PREVIEW_IMAGE]) == 2
    box = rows["/" + S.E_PREVIEW_BOX][0]
    assert box["Boxes2D:centers"][0] == pytest.approx([80.5, 40.25]) and box["Boxes2D:labels"] == ["tracking"]
    pred = rows["/" + S.E_PREVIEW_PRED][-1]
    assert pred["Points2D:positions"][0] == pytest.approx([82.0, 42.0]) and pred["Points2D:radii"] == [9.0]
    texts = [r["TextLog:text"][0] for r in rows["/" + S.log_path(T.OPTICAL_PREVIEW)]]
    assert texts == ["optical lock tracking", "optical lock coasting (gated)"]


def test_fixes_of_other_sources_are_drawn_per_target(tmp_path):
    """GIVEN beacon fixes and the fixes of two MAVLink vehicles WHEN drawn THEN the
    beacon stays on radio/fix and each vehicle has its own entity (never one cloud)."""
    t0 = 1_790_000_000_000_000_000
    recs = []
    for k in range(3):
        t = t0 + k * 100_000_000
        recs.append((T.RADIO_FIX.name, M.BeaconFix(seq=k + 1, t_sample_ns=t, lat_deg=SITE.lat_deg + 1e-4,
                                                   lon_deg=SITE.lon_deg, alt_hae_m=SITE.alt_hae_m + 30.0,
                                                   fix_valid=True, source="mrs", target_id="1"), t))
        for sysid in ("1", "2"):
            recs.append((T.RADIO_FIX.name, M.BeaconFix(seq=k + 1, t_sample_ns=t, lat_deg=SITE.lat_deg,
                                                       lon_deg=SITE.lon_deg + 1e-4 * int(sysid),
                                                       alt_hae_m=SITE.alt_hae_m + 40.0, fix_valid=True,
                                                       source="mavlink", target_id=sysid), t))
    path = tmp_path / "f.rrd"
    S.write_rrd(path, recs, SITE, MOUNT)
    rows, _static, _bp = read_rrd(path)
    assert len(rows["/" + S.E_FIX]) == 3
    for sysid in ("1", "2"):
        r = rows[f"/{S.E_FIX}/mavlink/{sysid}"]
        want = SITE.geodetic_to_enu(SITE.lat_deg, SITE.lon_deg + 1e-4 * int(sysid), SITE.alt_hae_m + 40.0)
        assert len(r) == 3 and r[-1]["Points3D:positions"][0] == pytest.approx(want, abs=1e-3)
