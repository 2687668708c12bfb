"""End to end with the camera in the loop, every process separate (issue 16):
beacon sim -> ingest -> estimator -> pointing -> gimbal -> gimbal sim, camera sim
(rendered video, MJPEG over HTTP) -> optical -> estimator, zoom -> camera sim;
`tracker sim` starts each as its own process on its own router.

GIVEN a hover whose GPS bias is >= 2 deg seen from the ground all the time
(seed 39: 2.3 .. 6 deg, 4.0 deg RMS after 15 s), low resolution (320x180) and
a low frame rate (10 fps), WHEN the system runs once GPS-only (--no-optical)
and once with the optical service, THEN the true boresight error (the gimbal
simulator's true shafts against the true target) is at least 30 % below the
GPS-only run's, the track says optically locked, and the estimator fused
bearings. Scored from the flight logs as the tracking benchmark's real path
does (bench/tracking/real.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from common import messages as M
from common import topics as T
from common.logfile import LogReader

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SEED = 39
DURATION_S = 50.0


def _scenario(tmp: Path) -> Path:
    src = (ROOT / "common" / "scenarios" / "hover.toml").read_text()
    text = re.sub(r"^seed\s*=.*$", f"seed = {SEED}", src, flags=re.M)
    text = re.sub(r"^duration_s\s*=.*$", f"duration_s = {DURATION_S}", text, flags=re.M)
    from bench.tracking.real import with_optical
    text = with_optical(text, {"width_px": 320, "height_px": 180, "fps": 10.0, "cloud_count": 0,
                               "latency_s": 0.08, "latency_jitter_s": 0.01})
    p = tmp / "hover-optical.toml"
    p.write_text(text)
    return p


def _run(tmp: Path, name: str, *extra: str) -> Path:
    run_dir = tmp / name
    run_dir.mkdir()
    cmd = [sys.executable, "-m", "services.cli", "sim", "--headless", "--no-viz",
           "--scenario", str(_scenario(tmp)), "--duration", str(DURATION_S), "--run-dir",
           str(run_dir), "--site", "e2e" + uuid.uuid4().hex[:8], *extra]
    with open(run_dir / "stdout.txt", "w") as out:
        p = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                           timeout=DURATION_S + 240,
                           env={**os.environ, "TRACKER_PROGRESS": "0", "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, (run_dir / "stdout.txt").read_text()[-3000:]
    return run_dir


def _track_states(run_dir: Path) -> list:
    out = []
    for path in sorted((run_dir / "logs").glob("*.mrslog")):
        with LogReader(path) as r:
            topics = r.header.topic_by_id()
            for rec in r.records():
                te = topics.get(rec.topic_id)
                if te is not None and te.key == T.TRACK_STATE.name:
                    try:
                        out.append(M.TrackState.decode(bytes(rec.payload)))
                    except Exception:
                        continue
    return out


def test_the_camera_in_the_loop_beats_gps_only_by_30_percent(tmp_path):
    from bench.tracking.real import score_real
    gps = score_real(_run(tmp_path, "gps-only", "--no-optical"))
    run_opt = _run(tmp_path, "optical")
    opt = score_real(run_opt)
    # the seed's GPS bias is what GPS-only pointing is made of
    assert gps["gps_floor_rms_deg"] >= 2.0, gps
    states = _track_states(run_opt)
    locked = [s for s in states if s.optical_status == "locked"]
    assert len(locked) > 0.3 * len(states), (len(locked), len(states))
    assert any(abs(b) > 0.5 for s in locked for b in s.gps_bias_enu_m)
    out = (run_opt / "stdout.txt").read_text()
    assert opt["rms_deg"] <= 0.7 * gps["rms_deg"], (
        f"optical {opt['rms_deg']:.2f} deg vs GPS-only {gps['rms_deg']:.2f} deg\n{out[-2000:]}")
