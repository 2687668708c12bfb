"""Regenerate docs/img/viz-circle.png: the viz scene of a simulated circle.

The circle scenario (r = 100 m, 20 m/s, 40 m above the station, centred
150 m north / 50 m east) is synthesised in simulated time with the
project's own cores: GPS fixes with noise, a slow bias and two outliers (late in the run) ->
`TrackFilter` (the EKF, its gates reject the outliers) -> `PointingLaw`
(lead point, critically damped filter) -> a first-order gimbal plant ->
feedback; a zoom that keeps ~12 m of sky across the frame. The messages are
drawn with common/scene.py into an .rrd (what the viz service would record),
and the native Rerun viewer, headless on Mesa's software Vulkan
(`apt-get install -y mesa-vulkan-drivers`), saves the screenshot.

    .venv/bin/python -m bench.make_viz_screenshot [--out docs/img/viz-circle.png]
        [--rrd /tmp/viz-circle.rrd] [--duration 75]

`circle_records()` is reused by bench/bench_viz.py.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from common import messages as M  # noqa: E402
from common import topics as T  # noqa: E402
from common.estimation.ekf import FixInput, TrackFilter  # noqa: E402
from common.geodesy import Site  # noqa: E402
from common.pointing.law import PointingLaw, PointingParams, TrackSample  # noqa: E402
from common.pointing.mount import MountModel, MountParams  # noqa: E402
from common.procs import free_tcp_port  # noqa: E402

SITE = Site(lat_deg=47.3977, lon_deg=8.5456, height_m=480.0, height_datum="msl", geoid_sep_m=48.0)
CENTRE_ENU_M = (50.0, 150.0, 40.0)
RADIUS_M = 100.0
SPEED_MPS = 20.0


def _truth(t_s: float):
    w = SPEED_MPS / RADIUS_M
    a = w * t_s
    cx, cy, cz = CENTRE_ENU_M
    pos = (cx + RADIUS_M * math.sin(a), cy - RADIUS_M * math.cos(a), cz)
    vel = (SPEED_MPS * math.cos(a), SPEED_MPS * math.sin(a), 0.0)
    acc = (-w * SPEED_MPS * math.sin(a), w * SPEED_MPS * math.cos(a), 0.0)
    return pos, vel, acc


def circle_records(duration_s: float = 40.0, *, t0_ns: int | None = None, seed: int = 1,
                   mount: MountParams | None = None) -> list[tuple[str, M.Message, int]]:
    """(topic_name, message, t_rx_ns) of a simulated circle flight, sorted by
    receive time: truth 100 Hz, fixes 10 Hz (GPS time), track 100 Hz,
    setpoint/command/feedback/sim-gimbal 200 Hz, zoom 2 Hz, link 1 Hz, events."""
    rng = np.random.default_rng(seed)
    t0_ns = t0_ns if t0_ns is not None else time.time_ns() - int(duration_s * 1e9)
    mm = MountModel(mount)
    ekf = TrackFilter()
    law = PointingLaw(PointingParams(latency_s=0.25, wn_rad_s=6.0), mm)
    out: list[tuple[str, M.Message, int]] = []
    seq: dict[str, int] = {}

    def emit(topic: T.Topic, msg: M.Message, t_s: float, rx_delay_s: float = 0.002) -> None:
        seq[topic.name] = msg.seq = seq.get(topic.name, 0) + 1
        msg.t_sample_ns = t0_ns + int(t_s * 1e9)
        t_rx = msg.t_sample_ns + int(rx_delay_s * 1e9)
        msg.t_pub_ns = t_rx - 500_000
        out.append((topic.name, msg, t_rx))

    bias = np.zeros(3)
    el_g, az_g = 0.3, 0.0           # gimbal shafts (plant state)
    tau_g = 0.05
    status = "initialising"
    fix_n = 0
    frames_ok = crc = 0
    outliers = {int((duration_s - 9.7) / 0.1), int((duration_s - 3.3) / 0.1)}   # shown at the end
    fov = math.radians(20.0)
    dt = 0.005
    n = int(duration_s / dt)
    for i in range(n + 1):
        t = i * dt
        pos, vel, acc = _truth(t)
        if i % 2 == 0:
            emit(T.SIM_TRUTH, M.TruthState(pos_enu_m=pos, vel_enu_mps=vel, acc_enu_mps2=acc,
                                           scenario="circle"), t)
        if i % 20 == 0:                                     # 10 Hz GPS fix
            fix_n += 1
            bias += rng.normal(0.0, (0.05, 0.05, 0.08))
            bias *= 0.995
            noise = rng.normal(0.0, (0.8, 0.8, 1.5)) + bias
            if fix_n in outliers:
                noise = noise + (35.0, -20.0, 10.0)
            meas = np.asarray(pos) + noise
            lat, lon, alt_hae = SITE.enu_to_geodetic(meas)
            v_meas = tuple(float(v) for v in np.asarray(vel) + rng.normal(0.0, 0.1, 3))
            fix = M.BeaconFix(beacon_id=1, frame_id=fix_n, frame_version=2, time_source="gps",
                              lat_deg=float(lat), lon_deg=float(lon), alt_hae_m=float(alt_hae),
                              alt_msl_m=float(SITE.hae_to_msl(alt_hae)), vel_enu_mps=v_meas,
                              fix_type=3, fix_valid=True, hdop=0.9, h_acc_m=1.2, v_acc_m=2.0,
                              num_sv=14)
            emit(T.RADIO_FIX, fix, t, 0.06)
            fix.t_rx_ns = out[-1][2]
            res = ekf.update_fix(FixInput(t_sample_s=t, pos_enu_m=tuple(meas), vel_enu_mps=v_meas,
                                          hdop=0.9, h_acc_m=1.2, v_acc_m=2.0, fix_id=fix_n,
                                          gps_time_known=True), t + 0.06)
            if res.accepted:
                emit(T.TRACK_EVENT, M.TrackEvent(kind="fix_accepted", fix_frame_id=fix_n, fix_seq=fix.seq,
                                                 value=res.d2, pos_enu_m=tuple(meas)), t, 0.062)
            else:
                emit(T.TRACK_EVENT, M.TrackEvent(kind="fix_rejected", gate=res.gate, value=res.value,
                                                 threshold=res.limit, fix_frame_id=fix_n, fix_seq=fix.seq,
                                                 pos_enu_m=tuple(meas)), t, 0.062)
        if i % 2 == 0 and ekf.has_state:                    # 100 Hz track
            st = ekf.predict_to(t)
            if st.status != status:
                emit(T.TRACK_EVENT, M.TrackEvent(kind="status", status=st.status, prev_status=status), t)
                status = st.status
            emit(T.TRACK_STATE, M.TrackState(status=st.status, pos_enu_m=st.pos_enu_m,
                                             vel_enu_mps=st.vel_enu_mps, cov_m=st.cov,
                                             fix_age_s=st.fix_age_s, fix_frame_id=st.last_fix_id or -1), t)
            law.on_track(TrackSample(i, t, tuple(st.pos_enu_m), tuple(st.vel_enu_mps), st.status), t)
        sp = law.tick(t)                                    # 200 Hz setpoint
        if sp is not None:
            emit(T.POINTING_SETPOINT, M.GimbalSetpoint(
                el_shaft_rad=sp.el_shaft_rad, az_shaft_rad=sp.az_shaft_rad, el_rate_rad_s=sp.el_rate_rad_s,
                az_rate_rad_s=sp.az_rate_rad_s, lead_enu_m=sp.lead_enu_m, slant_range_m=sp.slant_range_m,
                mode=sp.mode, latency_s=sp.lead_time_s, track_seq=sp.track_seq), t)
            emit(T.GIMBAL_COMMAND, M.GimbalCommand(el_shaft_rad=sp.el_shaft_rad, az_shaft_rad=sp.az_shaft_rad,
                                                   state="following"), t, 0.003)
            k = dt / tau_g
            el_g += k * (sp.el_shaft_rad - el_g)
            az_g += k * (sp.az_shaft_rad - az_g)
        emit(T.SIM_GIMBAL, M.SimGimbal(el_shaft_rad=el_g, az_shaft_rad=az_g), t)
        emit(T.GIMBAL_FEEDBACK, M.GimbalFeedback(
            el_shaft_rad=el_g + rng.normal(0, 2e-4), az_shaft_rad=az_g + rng.normal(0, 2e-4),
            timestamp_us=int(t * 1e6), frame_version=2), t, 0.004)
        law.set_measured_position(el_g, az_g)
        if i % 100 == 0:                                    # 2 Hz zoom
            r = math.dist((0, 0, 0), pos)
            fov = min(math.radians(60.0), max(math.radians(2.0), 2 * math.atan(6.0 / r)))
            zpos = int(16384 * (1 - (fov - math.radians(2)) / math.radians(58)))
            emit(T.ZOOM_STATE, M.ZoomState(zoom_cmd_pos=zpos, zoom_reported_pos=zpos - 40, fov_h_rad=fov,
                                           slant_range_m=r, camera_ok=True), t, 0.01)
            emit(T.SIM_CAMERA, M.SimCamera(zoom_pos=zpos - 40, fov_h_rad=fov), t, 0.01)
        if i % 200 == 0 and i:                              # 1 Hz link statistics
            frames_ok += 112
            crc += int(rng.random() < 0.3)
            emit(T.RADIO_LINK, M.LinkStats(port="/dev/ttyUSB0", port_open=True, frame_rate_hz=112.0,
                                           fix_rate_hz=10.0, loss_ratio=0.004, frames_ok=frames_ok,
                                           crc_errors=crc, lost_frames=frames_ok // 250,
                                           age_last_frame_s=0.004), t)
    out.sort(key=lambda r: r[2])
    return out


def make_rrd(path: Path, duration_s: float) -> None:
    from common.scene import SceneOptions, write_rrd
    recs = circle_records(duration_s)
    scene = write_rrd(path, recs, SITE, MountParams(), SceneOptions(), recording_name="circle (simulated)")
    print(f"wrote {path}: {sum(scene.counts.values())} messages drawn of {len(recs)}")


def screenshot(rrd: Path, out: Path, settle_s: float = 6.0) -> None:
    """Native viewer, headless (Mesa software Vulkan): open `rrd`, wait until
    it is loaded, put the time cursor at the end of sample_time, let the
    start-up notifications fade, save `out` (rerun.experimental.ViewerClient)."""
    from rerun.experimental import ViewerClient

    from common.scene import SAMPLE_TIME
    exe = Path(sys.executable).parent / "rerun"
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg-"))
    subprocess.run([str(exe), "analytics", "disable"], capture_output=True)
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        v = ViewerClient.spawn(headless=True, port=free_tcp_port(), hide_welcome_screen=True,
                               executable_path=str(exe) if exe.is_file() else None)
    except Exception as e:
        raise SystemExit(f"cannot start the headless viewer ({e}); "
                         f"is mesa-vulkan-drivers installed (apt-get install -y mesa-vulkan-drivers)?")
    try:
        v.open(str(Path(rrd).resolve()))
        deadline = time.monotonic() + 60
        while True:
            st = v.get_state()
            if not st.loading and st.recordings and st.recordings[0].timelines:
                break
            if time.monotonic() > deadline:
                raise SystemExit("the viewer did not load the recording within 60 s")
            time.sleep(0.2)
        tl = next(t for t in st.recordings[0].timelines if t.name == SAMPLE_TIME)
        v.set_time(SAMPLE_TIME, timestamp=np.datetime64(tl.end, "ns"), play_state="paused")
        for view in st.views:
            for r in view.reports:
                print(f"view {view.name!r}: {r.severity}: {r.summary}")
        time.sleep(settle_s)
        v.save_screenshot(str(out))
    finally:
        v.quit()
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "docs" / "img" / "viz-circle.png"))
    p.add_argument("--rrd", default=str(Path(tempfile.gettempdir()) / "viz-circle.rrd"))
    p.add_argument("--duration", type=float, default=75.0, help="simulated seconds (default 75)")
    a = p.parse_args(argv)
    make_rrd(Path(a.rrd), a.duration)
    screenshot(Path(a.rrd), Path(a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
