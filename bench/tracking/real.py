"""The real path: the whole multi-process system (`tracker sim`) on a scenario,
scored from its flight log the same way as the fast path.

`tracker sim --headless --no-viz --scenario FILE --duration S --run-dir DIR`
runs the router, the beacon/gimbal/camera simulators on ptys and every
service with their default configuration (our defaults); the logger writes
every topic, sim/truth and sim/gimbal included, to DIR/logs. Here:

- sim/truth (100 Hz, the beacon simulator's scenario time t0 + t) gives the
  true position and the GPS bias of the newest fix;
- sim/gimbal (100 Hz) the true shaft angles, stamped when published;
- zoom/state (2 Hz) the camera's horizontal FOV;
- gimbal/command (200 Hz) what the gimbal service wrote.

All stamps are the one host's wall clock; the truth is interpolated to the
gimbal samples. The fast path is then run on the same scenario and seed
(the scenario file's own) and both are scored over the same window.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import messages as M
from common import topics as T
from common.logfile import LogReader

from bench.tracking import composer as C
from bench.tracking import scoring as S
from bench.tracking.cache import ROOT

# what agreement means (per figure): |real - fast| within these
TOLERANCE = {"rms_deg": (0.15, 0.12),   # 0.15 deg or 12 %, whichever is larger
             "p95_deg": (0.25, 0.15),
             "in_fov": (0.03, 0.0),     # 3 percentage points
             "lag_s": (0.04, 0.0)}      # 40 ms
WINDOW_START_S = 15.0                   # services start a few seconds after the simulators


def with_optical(text: str, settings: dict) -> str:
    """A scenario file's text with these [optical] keys set (the section's other
    keys kept; the section added if the file has none). Values are TOML literals."""
    lines = text.splitlines()
    try:
        i = next(k for k, ln in enumerate(lines) if ln.split("#")[0].strip() == "[optical]")
    except StopIteration:
        return text.rstrip("\n") + "\n\n[optical]\n" + "".join(
            f"{k} = {v}\n" for k, v in settings.items())
    j = i + 1
    while j < len(lines) and not lines[j].lstrip().startswith("["):
        j += 1
    body = [ln for ln in lines[i + 1:j]
            if ln.split("=")[0].strip() not in settings or "=" not in ln]
    new = [f"{k} = {v}" for k, v in settings.items()]
    return "\n".join(lines[:i + 1] + new + body + lines[j:]) + "\n"


def scenario_file(spec, out_dir: Path, version: int = 2, optical: dict | None = None) -> Path:
    """The bundled scenario with our beacon's v2 frames (and the suite's
    duration), written as a TOML file for `tracker sim`; optical: [optical]
    keys to set (the camera simulator's video)."""
    src = (ROOT / "common" / "scenarios" / f"{spec.name}.toml").read_text()
    text = re.sub(r"(\[frames\][^\[]*?)version\s*=\s*\d", rf"\g<1>version = {version}", src, flags=re.S)
    if "[frames]" not in text:
        text += f"\n[frames]\nversion = {version}\n"
    if spec.duration_s is not None:
        text = re.sub(r"^duration_s\s*=.*$", f"duration_s = {spec.duration_s}", text, flags=re.M)
    if re.search(r"firmware\s*=\s*\"original\"", text) and version == 2:
        text = re.sub(r"firmware\s*=\s*\"original\"", 'firmware = "ours"', text)
    if optical:
        text = with_optical(text, optical)
    p = out_dir / f"{spec.name}-v{version}.toml"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def run_system(spec, run_dir: Path, duration_s: float, sets=(), extra=(), optical: dict | None = None) -> int:
    """Run `tracker sim` headless for duration_s; returns its exit code."""
    scen = scenario_file(spec, run_dir, optical=optical)
    tracker = ROOT / ".venv" / "bin" / "tracker"
    # this tree's tracker (its venv's entry point, else this interpreter on this tree)
    head = [str(tracker)] if tracker.exists() else [sys.executable, "-m", "services.cli"]
    cmd = [*head, "sim", "--headless", "--no-viz",
           "--scenario", str(scen), "--duration", str(duration_s), "--run-dir", str(run_dir)]
    for s in sets:
        cmd += ["--set", s]
    cmd += list(extra)
    with open(run_dir / "bench-stdout.txt", "w") as out:
        p = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                           timeout=duration_s + 180,
                           env={**os.environ, "TRACKER_PROGRESS": "0", "PYTHONPATH": str(ROOT)})
    return p.returncode


def read_log(run_dir: Path) -> dict:
    """Arrays of the topics the score needs, from every log file of the run."""
    want = {T.SIM_TRUTH.name: M.TruthState, T.SIM_GIMBAL.name: M.SimGimbal,
            T.ZOOM_STATE.name: M.ZoomState, T.GIMBAL_COMMAND.name: M.GimbalCommand}
    rows = {k: [] for k in want}
    for path in sorted((run_dir / "logs").glob("*.mrslog")):
        with LogReader(path) as r:
            topics = r.header.topic_by_id()
            for rec in r.records():
                te = topics.get(rec.topic_id)
                if te is None or te.key not in want:
                    continue
                try:
                    rows[te.key].append(want[te.key].decode(bytes(rec.payload)))
                except Exception:
                    continue
    return rows


def score_real(run_dir: Path) -> dict:
    rows = read_log(run_dir)
    tr = sorted(rows[T.SIM_TRUTH.name], key=lambda m: m.t_sample_ns)
    if not tr or not rows[T.SIM_GIMBAL.name]:
        raise RuntimeError(f"{run_dir}: no sim/truth or sim/gimbal in the flight log")
    t0 = tr[0].t_sample_ns
    tt = np.array([(m.t_sample_ns - t0) * 1e-9 for m in tr])
    pos = np.array([m.pos_enu_m for m in tr])
    bias = np.array([m.gps_bias_enu_m for m in tr], dtype=float)
    g = sorted(rows[T.SIM_GIMBAL.name], key=lambda m: m.t_sample_ns)
    tg = np.array([(m.t_sample_ns - t0) * 1e-9 for m in g])
    keep = (tg >= tt[0]) & (tg <= tt[-1])
    tg = tg[keep]
    el = np.array([m.el_shaft_rad for m in g])[keep]
    az = np.array([m.az_shaft_rad for m in g])[keep]
    p_g = np.stack([np.interp(tg, tt, pos[:, i]) for i in range(3)], axis=-1)
    b_g = np.stack([np.interp(tg, tt, np.nan_to_num(bias[:, i])) for i in range(3)], axis=-1)
    z = sorted(rows[T.ZOOM_STATE.name], key=lambda m: m.t_sample_ns)
    tz = np.array([(m.t_sample_ns - t0) * 1e-9 for m in z])
    fz = np.array([m.fov_h_rad for m in z])
    ok = np.isfinite(fz)
    if ok.any():
        idx = np.clip(np.searchsorted(tz[ok], tg, side="right") - 1, 0, ok.sum() - 1)
        hfov = fz[ok][idx]
    else:
        hfov = np.full(tg.shape, math.radians(60.0))
    # the command stream, resampled to a uniform 200 Hz for the lag and smoothness
    cm = sorted(rows[T.GIMBAL_COMMAND.name], key=lambda m: m.t_sample_ns)
    tc = np.array([(m.t_sample_ns - t0) * 1e-9 for m in cm])
    ce = np.array([m.el_shaft_rad for m in cm])
    ca = np.array([m.az_shaft_rad for m in cm])
    m = tg >= WINDOW_START_S
    t_u = np.arange(max(WINDOW_START_S, tc[0]), min(tg[-1], tc[-1]), 1.0 / C.TICK_HZ)
    ce_u, ca_u = np.interp(t_u, tc, ce), np.interp(t_u, tc, ca)
    p_u = np.stack([np.interp(t_u, tt, pos[:, i]) for i in range(3)], axis=-1)
    u_true = p_u / np.linalg.norm(p_u, axis=-1, keepdims=True)
    dt_g = float(np.median(np.diff(tg)))
    r = S.score(tg[m], p_g[m], el[m], az[m], np.interp(tg[m], tc, ce), np.interp(tg[m], tc, ca),
                hfov[m], dt=dt_g, warmup_s=WINDOW_START_S)
    r["lag_s"] = S.best_lag_s(S.shafts_to_dirs(ce_u, ca_u), u_true, 1.0 / C.TICK_HZ)
    r["cmd_acc_rms_deg_s2"] = S.command_accel_rms(ce_u, ca_u, 1.0 / C.TICK_HZ)
    fl = S.gps_floor_deg(p_g[m], b_g[m])
    r["gps_floor_rms_deg"] = float(np.sqrt(np.mean(fl * fl)))
    r["duration_s"] = float(tg[-1])
    r["samples"] = int(m.sum())
    return r


def score_fast(spec, cfg, duration_s: float, fit: str | None = None) -> dict:
    """The fast path on the same scenario (v2 frames, the file's seed), same window."""
    base = spec.load()
    sc = C.with_seed_fit(base, version=2)
    from dataclasses import replace
    sc = replace(sc, duration_s=float(duration_s))
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    stream = C.beacon_stream(sc, 2)
    ch = C.run_chain(sc, cfg, stream, truth_pos=pos)
    el, az = C.run_plant(sc, fit or sc.gimbal.fit, ch)
    r = S.score(t, pos, el, az, ch.cmd_el_rad, ch.cmd_az_rad, C.hfov_rad(ch.zoom_pos),
                dt=1.0 / C.TICK_HZ, warmup_s=WINDOW_START_S)
    fl = S.gps_floor_deg(pos, C.gps_bias_at(sc, t))[t >= WINDOW_START_S]
    r["gps_floor_rms_deg"] = float(np.sqrt(np.mean(fl * fl)))
    return r


def agree(real: dict, fast: dict) -> list[tuple[str, float, float, float, bool]]:
    """(figure, real, fast, tolerance, within) per compared figure."""
    out = []
    for k, (ab, rel) in TOLERANCE.items():
        a, b = real[k], fast[k]
        tol = max(ab, rel * abs(b))
        out.append((k, a, b, tol, abs(a - b) <= tol))
    return out


def compare(specs, cfg, out_dir: Path, duration_s: float | None = None, log=print) -> list[dict]:
    """Run each scenario through the real system and the fast path; print and
    return the comparison."""
    results = []
    for spec in specs:
        d = duration_s or spec.duration_s or spec.load().duration_s
        run_dir = out_dir / f"real-{spec.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir.mkdir(parents=True, exist_ok=True)
        log(f"real path: tracker sim --scenario {spec.name} (v2 frames) for {d:.0f} s -> {run_dir}")
        t0 = time.monotonic()
        rc = run_system(spec, run_dir, d, extra=("--no-optical",))
        wall = time.monotonic() - t0
        if rc != 0:
            log(f"  tracker sim exited {rc}; see {run_dir / 'bench-stdout.txt'}")
        real = score_real(run_dir)
        fast = score_fast(spec, cfg, real["duration_s"])
        rows = agree(real, fast)
        log(f"  {spec.name}: window {WINDOW_START_S:.0f}..{real['duration_s']:.0f} s, wall {wall:.0f} s")
        for k, a, b, tol, ok in rows:
            log(f"    {k:10s} real {a:8.3f}  fast {b:8.3f}  |diff| {abs(a - b):.3f} <= {tol:.3f}: "
                f"{'agree' if ok else 'DISAGREE'}")
        log(f"    GPS-bias floor real {real['gps_floor_rms_deg']:.3f}  fast {fast['gps_floor_rms_deg']:.3f}; "
            f"cmd accel real {real['cmd_acc_rms_deg_s2']:.2f} fast {fast['cmd_acc_rms_deg_s2']:.2f} °/s² "
            f"(real commands are resampled from wall-clock stamps: not compared)")
        results.append({"scenario": spec.name, "real": real, "fast": fast,
                        "agree": all(r[-1] for r in rows), "rows": rows, "run_dir": str(run_dir)})
    return results


# the real optical system's camera: the fast path's scene (no clouds), tracker sim's rate
OPTICAL_SETTINGS = {"width_px": 640, "height_px": 360, "fps": 12.5, "cloud_count": 0}
OPTICAL_FPS = 12.5


def score_fast_optical(spec, cfg, duration_s: float, fit: str | None = None) -> dict:
    """The optical fast path on the same scenario and seed (v2 frames), same window."""
    from dataclasses import replace
    from bench.tracking import optical as O
    sc = replace(C.with_seed_fit(spec.load(), version=2), duration_s=float(duration_s))
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    ch = O.run_chain_optical(sc, cfg, C.beacon_stream(sc, 2), fit or sc.gimbal.fit, pos,
                             O.OpticalScene(frame_rate_hz=OPTICAL_FPS), O.load_error_model())
    r = S.score(t, pos, ch.el_true, ch.az_true, ch.cmd_el_rad, ch.cmd_az_rad,
                C.hfov_rad(ch.zoom_pos), dt=1.0 / C.TICK_HZ, warmup_s=WINDOW_START_S)
    fl = S.gps_floor_deg(pos, C.gps_bias_at(sc, t))[t >= WINDOW_START_S]
    r["gps_floor_rms_deg"] = float(np.sqrt(np.mean(fl * fl)))
    return r


def compare_optical(specs, cfg, out_dir: Path, duration_s: float | None = None, log=print) -> list[dict]:
    """The real system with the camera in the loop (tracker sim: camera simulator,
    optical service, every process separate) against the optical fast path."""
    results = []
    for spec in specs:
        d = duration_s or spec.duration_s or spec.load().duration_s
        run_dir = out_dir / f"real-optical-{spec.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir.mkdir(parents=True, exist_ok=True)
        log(f"real path: tracker sim --scenario {spec.name} with the camera for {d:.0f} s -> {run_dir}")
        t0 = time.monotonic()
        rc = run_system(spec, run_dir, d, optical=OPTICAL_SETTINGS)
        wall = time.monotonic() - t0
        if rc != 0:
            log(f"  tracker sim exited {rc}; see {run_dir / 'bench-stdout.txt'}")
        real = score_real(run_dir)
        fast = score_fast_optical(spec, cfg, real["duration_s"])
        rows = [r for r in agree(real, fast) if r[0] in ("rms_deg", "p95_deg")]
        log(f"  {spec.name} (optical): window {WINDOW_START_S:.0f}..{real['duration_s']:.0f} s, "
            f"wall {wall:.0f} s")
        for k, a, b, tol, ok in rows:
            log(f"    {k:10s} real {a:8.3f}  fast {b:8.3f}  |diff| {abs(a - b):.3f} <= {tol:.3f}: "
                f"{'agree' if ok else 'DISAGREE'}")
        log(f"    in frame real {100 * real['in_fov']:.1f} %  fast {100 * fast['in_fov']:.1f} % "
            f"(at each run's own commanded zoom)")
        results.append({"scenario": spec.name, "real": real, "fast": fast,
                        "agree": all(r[-1] for r in rows), "rows": rows, "run_dir": str(run_dir)})
    return results


if __name__ == "__main__":  # pragma: no cover
    from bench.tracking.configs import ours
    from bench.tracking.suite import SUITE_BY_NAME
    compare([SUITE_BY_NAME[n] for n in (sys.argv[1:] or ["circle"])], ours(), ROOT / "out" / "bench-tracking")
