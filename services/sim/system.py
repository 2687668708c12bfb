"""The simulated system on one machine (`tracker sim` with no simulator named).

Brings up, in order: a Zenoh router (tcp/127.0.0.1:7447, or a free port if
that one is taken), the three hardware simulators on ptys (beacon, gimbal,
camera) with the scenario, then every service (ingest, estimator, pointing,
gimbal — armed —, zoom, optical (on the camera simulator's video; --no-optical), logger, viz) configured for the scenario's site and
the simulators' ports; then prints a live one-screen summary once a second
(track status, pointing error vs truth, link rate/loss, per-service health;
azimuth unwinds: shown while under way, their samples kept out of the
pointing-error figures and the time spent in them reported apart).
With a display it spawns the Rerun viewer; without one (or --headless) the
viz service saves a recording and the summary says where. Ctrl-C (or
--duration) stops everything, services first, then simulators, then the
router, and prints the run's figures.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common import topics as T
from common.bus import DEFAULT_ROUTER_PORT, Bus, BusConfig, open_session
from common.geodesy import angle_between_rad, az_el_to_unit_enu
from common.models.scenario import DEFAULT_SCENARIO, SOURCE_KINDS, load_scenario
from common.pointing.mount import MountModel
from common.procs import ChildProcess, free_tcp_port, wait_tcp_port

SERVICES_ORDER = ("ingest", "estimator", "pointing", "gimbal", "zoom", "optical", "logger", "viz")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"scenario name (common/scenarios/) or TOML file (default {DEFAULT_SCENARIO})")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to run (default: the scenario's duration)")
    p.add_argument("--headless", action="store_true",
                   help="no viewer window: save the recording to the run directory")
    p.add_argument("--run-dir", default=None, help="where logs, recording and configs go "
                   "(default out/sim-<time>)")
    p.add_argument("--site", default="sim", help="site name on the bus (default sim)")
    p.add_argument("--source", choices=SOURCE_KINDS, default=None,
                   help="the target's telemetry: the MRS beacon, MAVLink (two vehicles, the "
                        "first followed) or ADS-B (default: the scenario's [source] kind)")
    p.add_argument("--no-viz", action="store_true", help="do not start the viz service")
    p.add_argument("--no-logger", action="store_true", help="do not start the logger")
    p.add_argument("--no-video", action="store_true",
                   help="the camera simulator renders no video (default: the scenario's [optical], "
                        "640x360 at 12.5 fps)")
    p.add_argument("--no-optical", action="store_true",
                   help="do not start the optical service (it also stays off with --no-video)")
    p.add_argument("--set", action="append", default=[], metavar="SERVICE.KEY=VALUE",
                   help="override a service's config, e.g. --set pointing.law.latency_s=0.5")


@dataclass
class Summary:
    """Live figures gathered from the bus (callbacks store, the screen reads)."""

    site: object
    mount: MountModel
    track: object = None
    truth: object = None
    gimbal: object = None
    link: object = None
    zoom: object = None
    statuses: dict = field(default_factory=dict)
    errors_deg: list = field(default_factory=list)
    in_frame: list = field(default_factory=list)
    # azimuth unwinds (pointing/setpoint `unwinding`): their samples are kept apart
    unwinding: bool = False
    unwind_reason: str = ""
    unwinds: int = 0
    unwind_s: float = 0.0
    unwind_t0_ns: int = 0
    unwind_errors_deg: list = field(default_factory=list)
    _truths: deque = field(default_factory=lambda: deque(maxlen=1000))
    _gimbals: deque = field(default_factory=lambda: deque(maxlen=2000))

    def on_setpoint(self, m, _k):
        if m.unwinding and not self.unwinding:
            self.unwinds += 1
            self.unwind_t0_ns = m.t_sample_ns
        elif self.unwinding and not m.unwinding:
            self.unwind_s += (m.t_sample_ns - self.unwind_t0_ns) * 1e-9
        if m.unwinding:
            self.unwind_reason = m.reason
        self.unwinding = m.unwinding

    def on_setpoint_batch(self, samples, k):
        for s in samples:
            self.on_setpoint(T.POINTING_SETPOINT.msg.decode(s.payload), k)

    def unwind_time_s(self, t_now_ns: int) -> float:
        return self.unwind_s + ((t_now_ns - self.unwind_t0_ns) * 1e-9 if self.unwinding else 0.0)

    def on_truth_batch(self, samples, _k):
        self._truths.extend(samples)
        self.truth = T.SIM_TRUTH.msg.decode(samples[-1].payload)
        self._pair()

    def on_gimbal_batch(self, samples, _k):
        self._gimbals.extend(samples)
        self._pair()

    def _pair(self):
        """Every true gimbal sample against the truth sample of its time, once
        the truth's batch up to that time is in (both come from batches)."""
        tq, gq = self._truths, self._gimbals
        while gq and tq and gq[0].t_sample_ns <= tq[-1].t_sample_ns:
            g = gq.popleft()
            while len(tq) > 1 and tq[1].t_sample_ns <= g.t_sample_ns:
                tq.popleft()
            self.on_sim_gimbal(T.SIM_GIMBAL.msg.decode(g.payload), T.SIM_TRUTH.msg.decode(tq[0].payload))

    def on_sim_gimbal(self, m, tr=None):
        self.gimbal = m
        tr = tr or self.truth
        if tr is None:
            return
        bore = self.mount.shafts_to_direction(m.el_shaft_rad, m.az_shaft_rad)
        err = float(angle_between_rad(np.asarray(bore), np.asarray(tr.pos_enu_m)))
        if self.unwinding:  # swinging one turn back: not a tracking error, reported apart
            self.unwind_errors_deg.append(math.degrees(err))
            return
        self.errors_deg.append(math.degrees(err))
        fov = self.zoom.fov_h_rad if self.zoom is not None and math.isfinite(self.zoom.fov_h_rad) else None
        if fov:
            self.in_frame.append(err < fov * 9 / 16 / 2)  # inside the vertical half-FOV: conservative

    def screen(self, t_run: float, run_dir: Path, rrd: Path | None) -> str:
        lines = [f"tracker sim — {t_run:6.1f} s — run dir {run_dir}"]
        tr = self.track
        if tr is not None:
            lines.append(f"track   {tr.status:<12} pos ENU ({tr.pos_enu_m[0]:8.1f}, {tr.pos_enu_m[1]:8.1f}, "
                         f"{tr.pos_enu_m[2]:6.1f}) m  fix age {tr.fix_age_s:5.2f} s")
        else:
            lines.append("track   (none yet)")
        recent = self.errors_deg[-200:]
        if recent:
            rms = math.sqrt(sum(e * e for e in recent) / len(recent))
            frame = (f"  in frame {100.0 * sum(self.in_frame[-200:]) / len(self.in_frame[-200:]):5.1f} %"
                     if self.in_frame else "")
            lines.append(f"pointing error vs truth: now {recent[-1]:6.2f} deg, last 1 s RMS {rms:6.2f} deg{frame}")
        if self.unwinding:
            lines.append(f"UNWINDING: {self.unwind_reason} (error not counted meanwhile)")
        if self.unwinds:
            lines.append(f"unwinds  {self.unwinds}, {self.unwind_time_s(time.time_ns()):.1f} s spent unwinding "
                         "(apart from the tracking error)")
        if self.link is not None:
            ln = self.link
            loss = ln.loss_ratio * 100 if math.isfinite(ln.loss_ratio) else float("nan")
            lines.append(f"link    {ln.frame_rate_hz:6.1f} frames/s  fixes {ln.fix_rate_hz:5.1f}/s  "
                         f"loss {loss:5.1f} %  CRC errors {ln.crc_errors}  lost {ln.lost_frames}")
        if self.zoom is not None:
            z = self.zoom
            lines.append(f"zoom    pos {z.zoom_reported_pos:6d}  FOV {math.degrees(z.fov_h_rad):5.1f} deg  "
                         f"range {z.slant_range_m:7.1f} m  camera {'ok' if z.camera_ok else 'NOT ANSWERING'}")
        for (host, inst), s in sorted(self.statuses.items()):
            if s.service == "optical":
                i = s.info
                lines.append(f"optical lock {i.get('lock_state', '?'):<10} {i.get('frame_rate_hz', 0):5.1f} frames/s  "
                             f"found {i.get('found_rate_hz', 0):5.1f}/s  process p50 {i.get('process_ms_p50', 0)} ms  "
                             f"video {i.get('video_state', '?')}")
        lines.append("services:")
        for (host, inst), s in sorted(self.statuses.items()):
            prob = "; ".join(s.problems)
            lines.append(f"  {inst:<12} {s.state:<9} up {s.uptime_s:6.0f} s  {prob[:90]}")
        if rrd is not None:
            lines.append(f"recording: {rrd}")
        return "\n".join(lines)


def _source_tables(scenario, source: str, ports: dict) -> str:
    """The [ingest] and [estimator] tables for the target's telemetry source."""
    if source == "mavlink":
        return (f'[ingest]\nsource = "mavlink"\nport = "{ports["target"]}"\n'
                f"baud = {scenario.source.baud}\n\n"
                f'[estimator]\ntarget_source = "mavlink"\ntarget_id = "{scenario.source.system_id}"\n')
    if source == "adsb":
        from services.sim.adsb import sim_ingest_estimator_tables
        return sim_ingest_estimator_tables(scenario, ports["target"], scenario.source.adsb_format)
    return (f'[ingest]\nport = "{ports["target"]}"\n\n[estimator]\n'
            f"beacon_id = {scenario.frames.beacon_id if scenario.frames.version >= 2 else -1}\n")


def _optical_table(scenario, video_url: str) -> str:
    """The [optical] table: the camera simulator's stream, its size, the
    target's wingspan (the expected apparent size)."""
    o = scenario.optical
    return (f'[optical]\nwidth_px = {o.width_px}\nheight_px = {o.height_px}\n'
            f'video = {{ source = "{video_url}", latency_s = {o.latency_s} }}\n'
            f'lock = {{ wingspan_m = {o.wingspan_m} }}\n')


def _write_config(run_dir: Path, scenario, ports: dict, rrd: Path | None, headless: bool,
                  source: str = "mrs", video_url: str = "") -> Path:
    s = scenario.site
    zoom_table = ""
    cfg = f"""# generated by tracker sim for scenario {scenario.name}
{s.toml()}
{_source_tables(scenario, source, ports)}
[gimbal]
port = "{ports['gimbal']}"
armed = true
firmware = "{scenario.gimbal.firmware}"

[zoom]
port = "{ports['camera']}"
{zoom_table}
{_optical_table(scenario, video_url) if video_url else ""}
[logger]
directory = "{run_dir / 'logs'}"

[viz]
"""
    if rrd is not None:
        cfg += f'save = "{rrd}"\n'
    if not headless:
        cfg += "spawn = true\n"
    path = run_dir / "system.toml"
    path.write_text(cfg)
    return path


def target_sim_command(name: str, scenario: str, link: Path, duration_s: float) -> list[str]:
    """The target simulator's command line: it writes the path ingest opens to `link`
    (a pty symlink; for ADS-B a file holding the TCP endpoint)."""
    return ["sim", name, "--scenario", scenario, "--link", str(link), "--duration", str(duration_s)]


def target_port(name: str, link: Path) -> str:
    """What the ingest service opens for the target simulator."""
    if name == "adsb":
        return link.read_text().strip()
    return str(link)


def _wait_link(path: Path, proc: ChildProcess, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return True
        if not proc.alive():
            return False
        time.sleep(0.05)
    return False


def main(args) -> int:
    try:
        scenario = load_scenario(args.scenario)
    except (ValueError, FileNotFoundError) as e:
        print(f"tracker sim: {e}", file=sys.stderr)
        return 2
    duration = args.duration if args.duration is not None else scenario.duration_s
    source = args.source or scenario.source.kind
    run_dir = Path(args.run_dir or Path("out") / time.strftime("sim-%Y%m%d-%H%M%S")).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    headless = args.headless or not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    rrd = run_dir / "recording.rrd" if headless else None
    port = DEFAULT_ROUTER_PORT
    if wait_tcp_port(port, timeout_s=0.1):
        port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {"TRACKER_CONNECT": endpoint, "TRACKER_SITE": args.site,
           "TRACKER_STATE_DIR": str(run_dir / "state")}
    out_lock = threading.Lock()
    log_file = open(run_dir / "system.log", "a")

    def on_line(name, line):
        with out_lock:
            log_file.write(f"{name}: {line}\n")
            log_file.flush()

    procs: list[ChildProcess] = []
    stop = threading.Event()

    def handler(signum, _f):
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    print(f"tracker sim: scenario {scenario.name} ({scenario.description or 'no description'}), "
          f"{duration:.0f} s, source {source}; run directory {run_dir}")
    bus = None
    try:
        router = ChildProcess("router", ["router", "--listen", endpoint], on_line=on_line)
        procs.append(router)
        if not wait_tcp_port(port, 20):
            print("tracker sim: the router did not start; see system.log", file=sys.stderr)
            return 1
        target_sim = {"mrs": "beacon", "mavlink": "mavlink", "adsb": "adsb"}[source]
        links = {name: run_dir / f"{name}.pty" for name in (target_sim, "gimbal", "camera")}
        # the camera simulator's video (MJPEG over HTTP, the scenario's [optical] size and rate)
        video_port = free_tcp_port()
        video_url = "" if args.no_video else f"http://127.0.0.1:{video_port}/video.mjpg"
        if video_url:
            print(f"tracker sim: camera video {video_url}")
        sims = {
            target_sim: target_sim_command(target_sim, args.scenario, links[target_sim],
                                           duration + 30.0),
            "gimbal": ["sim", "gimbal", "--scenario", args.scenario, "--link", str(links["gimbal"])],
            "camera": ["sim", "camera", "--link", str(links["camera"]), "--scenario", args.scenario,
                       *(["--no-video"] if args.no_video else ["--video-port", str(video_port)])],
        }
        for name, a in sims.items():
            procs.append(ChildProcess(f"sim-{name}", a, env=env, on_line=on_line))
        for name, proc in zip(sims, procs[1:]):
            if not _wait_link(links[name], proc):
                print(f"tracker sim: the {name} simulator did not start; see {run_dir / 'system.log'}",
                      file=sys.stderr)
                return 1
        ports = {k: str(v) for k, v in links.items()}
        ports["target"] = target_port(target_sim, links[target_sim])
        cfg_path = _write_config(run_dir, scenario, ports, rrd, headless, source, video_url)
        names = [n for n in SERVICES_ORDER if not ((n == "viz" and args.no_viz)
                                                  or (n == "logger" and args.no_logger)
                                                  or (n == "optical" and (args.no_optical or not video_url)))]
        for name in names:
            sets = []
            for s in args.set:
                svc, _, rest = s.partition(".")
                if svc == name:
                    sets += ["--set", rest]
            procs.append(ChildProcess(name, ["run", name, "-c", str(cfg_path), *sets], env=env,
                                      on_line=on_line))
        cfg = BusConfig(site=args.site, host="sim-console", connect=[endpoint])
        bus = Bus(open_session(cfg, stop=stop), cfg, "")
        summary = Summary(site=scenario.site_obj, mount=MountModel())
        # the fast topics from their batches (~10 messages a second each, every sample)
        bus.subscribe_batches(T.TRACK_STATE, lambda ss, k: setattr(
            summary, "track", T.TRACK_STATE.msg.decode(ss[-1].payload)))
        bus.subscribe_batches(T.SIM_TRUTH, summary.on_truth_batch)
        bus.subscribe_batches(T.SIM_GIMBAL, summary.on_gimbal_batch)
        bus.subscribe_batches(T.POINTING_SETPOINT, summary.on_setpoint_batch)
        bus.subscribe(T.RADIO_LINK, lambda m, k: setattr(summary, "link", m))
        bus.subscribe(T.ZOOM_STATE, lambda m, k: setattr(summary, "zoom", m))
        bus.subscribe(T.SVC_STATUS, lambda m, k: summary.statuses.__setitem__((m.host, m.instance), m))
        if not bus.wait_for_alive(names, 60):
            print("tracker sim: not every service came up; see system.log", file=sys.stderr)
        tty = sys.stdout.isatty()
        t0 = time.monotonic()
        while not stop.is_set():
            t_run = time.monotonic() - t0
            text = summary.screen(t_run, run_dir, rrd)
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
            else:
                rows = text.splitlines()
                extra = [r for r in rows if r.startswith("UNWINDING")]  # never hidden in a log
                sys.stdout.write(" | ".join([rows[1]] + (rows[2:3] if len(rows) > 2 else [""]) + extra) + "\n")
            sys.stdout.flush()
            for p in procs:
                if not p.alive() and p.name in ("router",):
                    print("tracker sim: the router died", file=sys.stderr)
                    stop.set()
            if t_run >= duration:
                break
            stop.wait(1.0)
        errs = summary.errors_deg
        if errs:
            # the first 10 s of scored samples are the acquisition (track initialising, the
            # gimbal slewing from rest); the steady figures are what tracking delivers
            n_acq = min(len(errs) - 1, 10 * 100)
            for label, e, fr in (("whole run", errs, summary.in_frame),
                                 ("after acquisition (first 10 s excluded)", errs[n_acq:],
                                  summary.in_frame[n_acq:])):
                if not e:
                    continue
                rms = math.sqrt(sum(x * x for x in e) / len(e))
                print(f"pointing error vs truth, {label}: RMS {rms:.2f} deg, "
                      f"p95 {float(np.percentile(e, 95)):.2f} deg, max {max(e):.2f} deg ({len(e)} samples)"
                      + (f"; target in frame {100.0 * sum(fr) / len(fr):.1f} %" if fr else ""))
        if summary.unwinds:
            ue = summary.unwind_errors_deg
            print(f"azimuth unwinds: {summary.unwinds}, {summary.unwind_time_s(time.time_ns()):.1f} s spent "
                  "unwinding (its samples are not in the figures above"
                  + (f"; error meanwhile RMS {math.sqrt(sum(x * x for x in ue) / len(ue)):.1f} deg, "
                     f"max {max(ue):.1f} deg)" if ue else ")"))
        return 0
    finally:
        if bus is not None:
            bus.close()
            try:
                bus.session.close()
            except Exception:
                pass
        # services first (reverse start order), then simulators, then the router
        for p in reversed(procs):
            p.stop()
        log_file.close()
        if rrd is not None and rrd.exists():
            print(f"recording saved: {rrd}  (open with: .venv/bin/rerun {rrd})")
        print(f"logs: {run_dir / 'system.log'}" + ("" if args.no_logger else f", flight log in {run_dir / 'logs'}"))
