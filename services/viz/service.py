"""Viz service: what the system believes, commands and achieves, drawn live in Rerun.

Subscribes to every registry topic the scene draws (common/scene.py
DRAWN_TOPICS): radio/fix, radio/link, track/state, track/event,
pointing/setpoint, pointing/manual, gimbal/command, gimbal/feedback,
gimbal/event, zoom/state, optical/preview (the camera image beside the 3D
scene), sim/truth, sim/gimbal, sim/camera and every service's status. Publishes only its own svc/<host>/<instance>/status. It
is read-only on the bus, so it can run on the operator's laptop while
everything else runs elsewhere.

Threads: the Zenoh callbacks only store. Fast topics that the registry
batches (track/state, setpoint, command, feedback, truth, sim/gimbal) are
taken from their batches (batch/<name>, ~10 a second each, every sample):
a `Decimator` keeps one sample per 1/draw_rate_hz of sample time, and only
those are decoded and queued, so the 3D scene and the plots get every fast
topic at draw_rate_hz (drawn up to one batch period, ~0.1 s, after the
fact). Any other fast topic keeps its newest message (latest wins); every
other topic is queued (bounded, oldest dropped and counted). The service's
own thread, paced at draw_rate_hz (30 Hz), takes what arrived, in time
order, and draws it. A slow viewer never reaches Zenoh delivery or the
control loop: Rerun's sinks send from their own threads.

Outputs (config, at least one; any combination):
    save = "flight.rrd"   write an .rrd file (with the default blueprint)
    serve = true          host a gRPC server that viewers connect to (bounded memory: it keeps
                          the newest server_memory_limit for late viewers), and the web viewer
    serve_bind = "0.0.0.0"   the gRPC server's bind address (the web page server binds 0.0.0.0)
    grpc_port = 9876
    web_port = 9090       browsers open http://<host>:9090/?url=rerun%2Bhttp://<host>:9876/proxy
    server_memory_limit = "512MiB"
    spawn = true          start a native viewer on this machine, connected to the gRPC server
                          (serve's, or one on 127.0.0.1:spawn_port): closing it costs nothing
    spawn_port = 9876
    connect = ""          push to a viewer elsewhere, "rerun+http://<host>:9876/proxy" (there:
                          `rerun`). Pushed only while the viewer's port answers (probed every
                          second): Rerun's push sink buffers without bound while it has no
                          viewer and never reconnects after losing one, so the service attaches
                          it when the viewer is up and replaces it when the viewer is back.

Other config ([viz] table; docs/viz.md):
    site = {lat_deg = .., lon_deg = .., height_m = .., height_datum = "hae" | "msl", geoid_sep_m = ..}
    mount = {az_offset_rad = .., el_offset_rad = .., tilt_east_rad = .., ...}   (MountParams)
    scene = {ring_radii_m = [50, 100, 200, 500], trail_s = 30, ...}            (SceneOptions)
    draw_rate_hz = 30.0
    batch_s = 0.0         Rerun chunk batching; 0 = auto: 0.2 s with a live viewer, 2 s save only
    queue_len = 2000      bound on queued (non-fast) messages
    recording_name = ""   shown in the viewer (default "<site> live")

Examples:
    tracker run viz -c site.toml --set spawn=true
    tracker run viz -c site.toml --set serve=true --set save=flight.rrd
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import uuid
from collections import deque
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path

import rerun as rr

from common.params import declared, param
from common import topics as T
from common.bus import Bus
from common.config import ConfigError
from common.geodesy import Site
from common.pointing.mount import MountParams
from common.runtime import PacedLoop, ServiceContext, ServiceSpec
from common.scene import (APP_ID, DRAWN_TOPICS, LATEST_WINS, Decimator, Scene, SceneOptions,
                          make_blueprint, setup_scene)

log = logging.getLogger("viz")

GRPC_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
PROBE_PERIOD_S = 1.0


@declared
@dataclass
class VizConfig:
    site: Site = field(metadata={"missing": "give the ground station's position, e.g. "
                                            "-c deploy/config/site.toml or a [site] table"})
    mount: MountParams = field(default_factory=MountParams)
    scene: SceneOptions = field(default_factory=SceneOptions)
    draw_rate_hz: float = param(30.0, 1.0, 120.0, "Hz")
    save: str = ""
    serve: bool = False
    serve_bind: str = "0.0.0.0"
    grpc_port: int = param(9876, 1, 65535, "", "the viewer's gRPC port (serve)")
    web_port: int = param(9090, 1, 65535, "", "the web viewer's port (serve)")
    server_memory_limit: str = "512MiB"
    spawn: bool = False
    spawn_port: int = param(9876, 1, 65535, "", "port of the spawned viewer (spawn)")
    connect: str = ""
    batch_s: float = param(0.0, 0.0, 60.0, "s")
    queue_len: int = param(2000, 10, 1_000_000)
    recording_name: str = ""

    def __post_init__(self) -> None:
        if not (self.spawn or self.connect or self.serve or self.save):
            raise ValueError("no output: set one or more of save='<file>.rrd', serve=true (gRPC + web "
                             "viewer), spawn=true (local viewer), "
                             "connect='rerun+http://<host>:9876/proxy' (remote viewer)")
        if self.connect:
            u = urllib.parse.urlsplit(self.connect)
            if not self.connect.startswith(GRPC_SCHEMES) or not u.hostname or not u.port:
                raise ValueError(f"connect={self.connect!r}: expected a gRPC URL with host and port, "
                                 f"such as rerun+http://laptop:9876/proxy")
        try:
            socket.inet_pton(socket.AF_INET6 if ":" in self.serve_bind else socket.AF_INET, self.serve_bind)
        except OSError:
            raise ValueError(f"serve_bind={self.serve_bind!r}: expected an IP address, "
                             f"e.g. 0.0.0.0 or 127.0.0.1") from None
        if self.serve and self.grpc_port == self.web_port:
            raise ValueError(f"web_port={self.web_port}: must differ from grpc_port")
        if self.save:
            parent = Path(self.save).expanduser().resolve().parent
            if not parent.is_dir():
                raise ValueError(f"save={self.save!r}: directory {str(parent)!r} does not exist")


class Inbox:
    """What the Zenoh callbacks hand the drawing thread: the newest message
    of each fast topic (latest wins) and every message of the others, in a
    bounded queue. `put` is all a callback does."""

    def __init__(self, queue_len: int):
        self._lock = threading.Lock()
        self._latest: dict[str, tuple] = {}
        self._queue: deque = deque(maxlen=queue_len)
        self.received = 0
        self.superseded = 0        # fast-topic messages replaced before they were drawn
        self.queue_dropped = 0     # queued messages dropped because the queue was full

    def put(self, name: str, msg, t_rx_ns: int = 0, queued: bool = False) -> None:
        """queued: keep it even if its topic is a fast one (decimated samples
        from a batch); t_rx_ns: when it was received (default now)."""
        item = (t_rx_ns or time.time_ns(), name, msg)
        with self._lock:
            self.received += 1
            if name in LATEST_WINS and not queued:
                if name in self._latest:
                    self.superseded += 1
                self._latest[name] = item
            else:
                if len(self._queue) == self._queue.maxlen:
                    self.queue_dropped += 1
                self._queue.append(item)

    def take(self) -> list[tuple]:
        """Everything stored since the last take, in arrival order."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
            items.extend(self._latest.values())
            self._latest.clear()
        items.sort(key=lambda it: it[0])
        return items


# ---- outputs ----------------------------------------------------------------------------
def _rerun_executable() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.is_file() else "rerun"


def _advertised_host(bind: str) -> str:
    return socket.gethostname() if bind in ("0.0.0.0", "::") else bind


def _new_recording(batch_s: float, recording_id: str | None = None) -> rr.RecordingStream:
    return rr.RecordingStream(APP_ID, recording_id=recording_id,
                              batcher_config=rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=batch_s)))


def _close(rec: rr.RecordingStream, timeout_s: float = 2.0) -> None:
    """Flush and close a recording's sinks without hanging on a viewer that went away."""
    try:
        rec.flush(timeout_sec=timeout_s)
    except Exception as e:
        log.warning("recording flush incomplete after %.1f s: %s", timeout_s, e)
    th = threading.Thread(target=rec.disconnect, name="viz-close", daemon=True)
    th.start()
    th.join(timeout_s + 5.0)
    if th.is_alive():
        log.warning("closing the recording did not finish; leaving it to exit")


class MainOutput:
    """The bounded, never-blocking outputs on one recording: the file, the
    gRPC server (serve, and the one a spawned viewer connects to)."""

    def __init__(self, cfg: VizConfig, batch_s: float):
        self.rec = _new_recording(batch_s)
        self.descriptions: list[str] = []
        sinks: list = []
        if cfg.save:
            path = str(Path(cfg.save).expanduser())
            sinks.append(rr.FileSink(path))
            self.descriptions.append(f"file {path}")
        server_url = None
        if cfg.serve:
            sinks.append(rr.GrpcServerSink(bind_ip=cfg.serve_bind, port=cfg.grpc_port,
                                           server_memory_limit=cfg.server_memory_limit))
            host = _advertised_host(cfg.serve_bind)
            url = f"rerun+http://{host}:{cfg.grpc_port}/proxy"
            server_url = f"rerun+http://127.0.0.1:{cfg.grpc_port}/proxy" if cfg.serve_bind in (
                "0.0.0.0", "127.0.0.1") else url
            rr.serve_web_viewer(web_port=cfg.web_port, open_browser=False, connect_to=url)
            self.descriptions.append(f"gRPC server {url} (bound to {cfg.serve_bind})")
            self.descriptions.append(f"web viewer http://{host}:{cfg.web_port}/?url={url.replace('+', '%2B')}")
        elif cfg.spawn:
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=cfg.spawn_port,
                                           server_memory_limit=cfg.server_memory_limit))
            server_url = f"rerun+http://127.0.0.1:{cfg.spawn_port}/proxy"
        self.rec.set_sinks(*sinks, default_blueprint=make_blueprint(cfg.scene))
        self._viewer_url = server_url
        self.viewer: subprocess.Popen | None = None
        if cfg.spawn:
            # a native viewer as a client of our server: closing it leaves nothing buffered for it
            self.viewer = subprocess.Popen([_rerun_executable(), "--connect", server_url],
                                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL, start_new_session=True)
            self.descriptions.append(f"local viewer (pid {self.viewer.pid}) on {server_url}")

    def check_viewer(self) -> None:
        """Say once if the spawned viewer has exited (closed, or no display)."""
        v = self.viewer
        if v is not None and v.poll() is not None:
            self.viewer = None
            log.warning("the local viewer exited (rc %s): closed, or no display? The service goes on; "
                        "open one with: rerun --connect %s", v.returncode, self._viewer_url)

    def close(self) -> None:
        _close(self.rec)


class PushOutput:
    """The `connect` output: a recording (same recording id) whose only sink
    pushes to a remote viewer, attached while the viewer's port answers.

    A probe thread connects to the viewer's TCP port every second. The
    drawing thread calls `scene()` each tick: when the viewer is up and no
    sink is attached, a fresh recording is made (static layer and blueprint
    included) and drawn into from then on; when the viewer stops answering,
    the recording is closed. So a missing viewer costs neither memory nor
    drawing, and a restarted one gets the scene again."""

    def __init__(self, cfg: VizConfig, recording_id: str, recording_name: str, batch_s: float):
        self.cfg = cfg
        self._name = recording_name
        self.url = cfg.connect
        u = urllib.parse.urlsplit(cfg.connect)
        self._addr = (u.hostname, u.port)
        self._recording_id = recording_id
        self._batch_s = batch_s
        self._up = threading.Event()
        self._stop = threading.Event()
        self.rec: rr.RecordingStream | None = None
        self._scene: Scene | None = None
        self.attaches = 0
        self._probe_th = threading.Thread(target=self._probe, name="viz-probe", daemon=True)
        self._probe_th.start()

    def _probe(self) -> None:
        while not self._stop.is_set():
            try:
                socket.create_connection(self._addr, timeout=0.5).close()
                self._up.set()
            except OSError:
                self._up.clear()
            self._stop.wait(PROBE_PERIOD_S)

    @property
    def connected(self) -> bool:
        return self._scene is not None

    def scene(self) -> Scene | None:
        up = self._up.is_set()
        if up and self._scene is None:
            rec = _new_recording(self._batch_s, self._recording_id)
            rec.set_sinks(rr.GrpcSink(self.url), default_blueprint=make_blueprint(self.cfg.scene))
            rec.send_recording_name(self._name)
            self.rec = rec
            self._scene = setup_scene(rec, self.cfg.site, self.cfg.mount, self.cfg.scene,
                                      plot_batch_s=self._batch_s)
            self.attaches += 1
            log.info("viewer %s answers: streaming to it", self.url)
        elif not up and self._scene is not None:
            log.warning("viewer %s does not answer: stopped streaming to it until it is back", self.url)
            self._detach()
        return self._scene

    def _detach(self) -> None:
        rec, self.rec, self._scene = self.rec, None, None
        if rec is not None:
            threading.Thread(target=_close, args=(rec, 0.5), name="viz-detach", daemon=True).start()

    def close(self) -> None:
        self._stop.set()
        if self._scene is not None:
            self._scene.flush()
            rec, self.rec, self._scene = self.rec, None, None
            _close(rec)


# ---- the service -------------------------------------------------------------------------
def run(cfg: VizConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    clock = ctx.clock     # the service's clock (common/runtime.py): loops, timers, stamps
    status = ctx.status
    live = cfg.serve or cfg.spawn
    batch_s = cfg.batch_s or (0.2 if live else 2.0)
    rec_name = cfg.recording_name or f"{bus.site} live"
    main = push = None
    try:
        if cfg.save or cfg.serve or cfg.spawn:
            main = MainOutput(cfg, batch_s)
            main.rec.send_recording_name(rec_name)
    except Exception as e:     # a port in use, an unwritable file: a configuration problem
        raise ConfigError(f"cannot open the viz outputs: {e}") from None
    main_scene = setup_scene(main.rec, cfg.site, cfg.mount, cfg.scene, plot_batch_s=batch_s) if main else None
    if cfg.connect:
        rid = main.rec.get_recording_id() if main else None
        push = PushOutput(cfg, rid or str(uuid.uuid4()), rec_name, cfg.batch_s or 0.2)
    outputs = (main.descriptions if main else []) + ([f"viewer {cfg.connect} (pushed)"] if push else [])
    for o in outputs:
        log.info("output: %s", o)

    inbox = Inbox(cfg.queue_len)
    decimator = Decimator(cfg.draw_rate_hz)     # batch samples, by sample time
    batch_counts = {"batch_samples": 0, "batch_samples_drawn": 0}

    def on_batch(samples, key: str) -> None:
        for s in samples:
            batch_counts["batch_samples"] += 1
            if not decimator.keep(s.topic, s.t_sample_ns):
                continue
            try:
                msg = T.BY_NAME[s.topic].msg.decode(s.payload)
            except Exception as e:          # DecodeError or worse: counted, never drawn
                bus.counters.count_undecodable(f"{key} ({s.topic})", e)
                continue
            batch_counts["batch_samples_drawn"] += 1
            inbox.put(s.topic, msg, t_rx_ns=s.t_pub_ns, queued=True)

    for topic in DRAWN_TOPICS:
        if topic.batched:
            bus.subscribe_batches(topic, on_batch)
        else:
            bus.subscribe(topic, lambda msg, key, name=topic.name: inbox.put(name, msg))
    loop = PacedLoop(cfg.draw_rate_hz, stop=stop, clock=clock)
    status.loops.append(loop)
    status.info.update(outputs="; ".join(outputs), draw_rate_hz=cfg.draw_rate_hz)
    status.state = "running"
    failed: set[str] = set()
    counters = {"drawn": 0, "draw_errors": 0}
    draw_s = draw_max_s = 0.0
    ticks = 0

    def draw(items: list[tuple], scenes: list[Scene]) -> None:
        for t_rx, topic, msg in items:
            try:
                for sc in scenes:
                    sc.draw_message(topic, msg, t_rx)
                if scenes:
                    counters["drawn"] += 1
            except Exception as e:
                counters["draw_errors"] += 1
                if topic not in failed:          # report each failing topic once, with its trace
                    failed.add(topic)
                    log.exception("drawing %s failed", topic)
                    status.problem(f"draw {topic}", f"drawing {topic} failed: {type(e).__name__}: {e}")
        if not items:
            for sc in scenes:                    # the stream paused: send the buffered series
                sc.flush()

    next_status = clock.now() + 1.0
    try:
        while not stop.is_set():
            loop.wait()
            t0 = time.perf_counter()
            scenes = [s for s in (main_scene, push.scene() if push else None) if s is not None]
            draw(inbox.take(), scenes)
            dt = time.perf_counter() - t0
            ticks += 1
            draw_s += dt
            draw_max_s = max(draw_max_s, dt)
            now = clock.now()
            if now >= next_status:
                next_status = now + 1.0
                status.counters.update(received=inbox.received, superseded=inbox.superseded,
                                       queue_dropped=inbox.queue_dropped, **counters, **batch_counts)
                status.info.update(draw_ms_mean=round(1e3 * draw_s / max(ticks, 1), 3),
                                   draw_ms_max=round(1e3 * draw_max_s, 3))
                if main:
                    main.check_viewer()
                if push:
                    status.info.update(viewer="connected" if push.connected else "not answering")
                    status.counters["viewer_attaches"] = push.attaches
                draw_s = draw_max_s = 0.0
                ticks = 0
        scenes = [s for s in (main_scene, push.scene() if push else None) if s is not None]
        draw(inbox.take(), scenes)               # what arrived before the stop
        for sc in scenes:
            sc.flush()
    finally:
        if push:
            push.close()
        if main:
            main.close()
    log.info("drew %d messages (%d received, %d superseded by newer ones, %d dropped, %d errors)",
             counters["drawn"], inbox.received, inbox.superseded, inbox.queue_dropped,
             counters["draw_errors"])


SPEC = ServiceSpec(name="viz", config_cls=VizConfig, run=run, doc=__doc__,
                   shared_sections=("site", "mount"))
