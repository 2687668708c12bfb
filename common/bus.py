"""The Zenoh bus layer: the one way to open a session, typed publishers and
subscribers over the topic registry, liveliness, and waiting for peers.

Sessions
    `BusConfig` says how to reach the network: mode (client | peer | router),
    connect / listen endpoints, an optional Zenoh JSON5 config file, and
    command-line overrides (`--connect`, `--listen`, `--zenoh-config`,
    `--mode`, `--site`, `--host`). The default is a client of the host's
    router on tcp/127.0.0.1:7447 (`tracker router` / `tracker up` host one),
    multicast scouting off. A client whose router is not up yet keeps trying
    (`open_session(..., stop=...)`), and once connected rejoins a restarted
    router by itself (fast retry settings below).

Delivery classes (see common/topics.py)
    control: CongestionControl.DROP + express (latest wins)
    data:    CongestionControl.BLOCK (reliable, for the logger and events)
    bulk:    CongestionControl.DROP, not express, low priority (viewer images)

Callbacks
    A subscriber's callback runs on Zenoh's own receive thread when the
    subscription is `direct` (saves a thread hand-off per message: ~20 us of
    CPU and a wake-up); use it for callbacks that only compute and publish.
    Otherwise (the default) Zenoh hands each sample to a Python thread of
    its own first, so a callback that blocks (a terminal, a full pipe)
    never stalls the network.

Latest value on request
    A publisher of a topic the registry marks `latest_on_request` also
    answers a Zenoh get on its key with the last message it put.
    `Bus.latest_reader(topic, period_s)`
    asks at most once per period and never waits: a service that needs only
    a recent value of a fast topic (pointing: the gimbal's 200 Hz feedback;
    zoom: the 200 Hz setpoints) then costs the bus a few messages a second
    instead of one per sample.

Batches (topics marked `batched`)
    A publisher of a batched topic also queues every payload it puts (a
    bounded queue: a sample that finds it full is dropped from the batches,
    counted in `BusCounters.batch_overflow`, and never waits). One thread
    per process (`_Batcher`) sends each publisher's queue about every
    BATCH_PERIOD_S as a `SampleBatch` on `batch/<topic>`, reliably (BLOCK):
    a slow recorder or viewer can stall that thread, never the control loop
    that puts. Nothing is sent while no one subscribes to the batch topic.
    `Bus.subscribe_batches(topic, cb)` hands the receiver every sample of
    every batch, with its peeked header (seq, t_sample_ns, t_pub_ns).

Decoding never raises into a service: a payload that fails validation is
dropped and counted in `BusCounters.decode_errors`, with the last reason
kept for the service's status.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import math
import os
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import zenoh

from common import topics as T
from common.messages import DecodeError, Message, Peeked, SampleBatch, peek_header, peek_seq

log = logging.getLogger("bus")

DEFAULT_ROUTER_PORT = 7447
DEFAULT_CONNECT = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"
MODES = ("client", "peer", "router")
# Reconnect quickly after a router restart or a link outage: retry every
# 50 ms at first, never less often than every 100 ms. After a partition the
# link is back within one attempt's timeout plus one retry period of the
# moment it returns (an attempt made during the partition lost its SYN and
# waits out ROUTER_CONNECT_TIMEOUT_MS): at most 0.3 + 0.1 s.
RETRY = {"period_init_ms": 50, "period_max_ms": 100, "period_increase_factor": 1.5}
FAST_RETRY = json.dumps(RETRY)
# Routers (the links between hosts): a router that hears nothing from
# another for LEASE_MS declares the link dead (keep-alives every LEASE_MS /
# KEEP_ALIVE), so a partition longer than that ends with a fresh connection
# the moment the link is back, instead of a stalled TCP stream waiting out its
# retransmission backoff. A handshake that does not complete within
# OPEN_TIMEOUT_MS is abandoned and retried (Zenoh bounds a connection attempt
# by it as well as by ROUTER_CONNECT_TIMEOUT_MS). Clients (a host's services
# on loopback) keep Zenoh's lease: a client starved of CPU for a second on a
# busy machine must not be dropped. Measured in tests/test_netns.py (a 5 s
# silent partition; docs/deploy.md section 5a).
LEASE_MS = 2000
KEEP_ALIVE = 4
OPEN_TIMEOUT_MS = 300
# A reliable ("data" class, CongestionControl.BLOCK) message that a router
# cannot queue towards another router for this long closes that transport
# (Zenoh's default: 5 s). The router forwards a client's messages in order on
# one task, so while one of them waits for room on the link to a dead peer,
# everything that client sends waits too, the messages to this host's own
# services included: with the default, the tripod's pointing -> gimbal
# setpoints stopped for ~4.4 s in a partition (the gimbal's dead-man held).
BLOCK_WAIT_BEFORE_CLOSE_US = 100_000
LINK_TIMING = {"transport": {"link": {"tx": {"lease": LEASE_MS, "keep_alive": KEEP_ALIVE,
                                             "queue": {"congestion_control": {"block": {
                                                 "wait_before_close": BLOCK_WAIT_BEFORE_CLOSE_US}}}}},
                             "unicast": {"open_timeout": OPEN_TIMEOUT_MS,
                                         "accept_timeout": OPEN_TIMEOUT_MS}}}
# A router's attempt to reach another router is abandoned after this long and
# made again (a TCP connect whose SYN was lost would otherwise wait for the
# kernel's SYN retransmission, 1 s then 3 s then 7 s after the first).
# 0.3 s: a TCP and Zenoh handshake is four round trips, so a field link up to
# ~70 ms round trip still connects at the first attempt.
ROUTER_CONNECT_TIMEOUT_MS = 300


ENDPOINT_RULE = (
    "Where the endpoints and the mode come from, for each of connect, listen and mode: "
    "an explicit value wins (--connect/--listen/--mode, else TRACKER_CONNECT for connect, "
    "else the [bus] table of the service's config); else the Zenoh config file's own "
    "(--zenoh-config); else the default (a client connecting to "
    f"{DEFAULT_CONNECT}). Every command says at start which it uses and why.")


def _zenoh_file_value(conf: "zenoh.Config", key: str, mode: str):
    """The value `key` has in a Zenoh config file, or None when the file does
    not set it (a mode-dependent value, {router: [...], peer: [...]}, is read
    for `mode`)."""
    try:
        v = json.loads(conf.get_json(key))
        default = json.loads(zenoh.Config().get_json(key))
    except Exception:   # noqa: BLE001 - a key Zenoh does not know: the file cannot set it
        return None
    if v is None or v == default:
        return None
    if isinstance(v, dict):
        v = v.get(mode)
        return list(v) if isinstance(v, list) and v else None
    return v


@dataclass
class BusConfig:
    """How this process joins the Zenoh network.

    `mode`, `connect` and `listen` left as None are taken from the Zenoh
    config file when it sets them, else from the defaults (ENDPOINT_RULE);
    after construction they always hold the values in use, and `origin`
    says where each came from (for the start-up line, `describe()`)."""

    site: str = "sim"
    host: str = field(default_factory=lambda: socket.gethostname().split(".")[0] or "host")
    mode: str | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    zenoh_config: str = ""          # path to a Zenoh JSON5 file, applied first
    multicast: bool = False
    origin: dict = field(default_factory=dict, compare=False)   # key -> where its value came from

    def __post_init__(self) -> None:
        for key in ("site", "host", "zenoh_config") + (("mode",) if self.mode is not None else ()):
            v = getattr(self, key)
            if not isinstance(v, str):
                raise ValueError(f"bus.{key}={v!r}: expected a string")
        if not isinstance(self.multicast, bool):
            raise ValueError(f"bus.multicast={self.multicast!r}: expected true or false")
        T.check_name("bus.site", self.site)
        self.host = self.host.replace("_", "-") if self.host else "host"
        T.check_name("bus.host", self.host)
        if self.zenoh_config and not os.path.isfile(self.zenoh_config):
            raise ValueError(f"bus.zenoh_config={self.zenoh_config!r}: no such file")
        file_conf = None
        if self.zenoh_config:
            try:
                file_conf = zenoh.Config.from_file(self.zenoh_config)
            except Exception as e:   # noqa: BLE001 - Zenoh's parser says what is wrong
                raise ValueError(f"bus.zenoh_config={self.zenoh_config!r}: not a valid Zenoh "
                                 f"config: {e}") from None
        self._file_keys: set[str] = set()
        from_file = f"the Zenoh config {self.zenoh_config}"
        if self.mode is None:
            v = _zenoh_file_value(file_conf, "mode", "") if file_conf else None
            if isinstance(v, str):
                self.mode, self.origin["mode"] = v, from_file
                self._file_keys.add("mode")
            else:
                self.mode, self.origin["mode"] = "client", "default"
        else:
            self.origin.setdefault("mode", "configuration")
        if self.mode not in MODES:
            raise ValueError(f"bus.mode={self.mode!r} ({self.origin['mode']}): allowed {MODES}")
        for key in ("connect", "listen"):
            eps = getattr(self, key)
            if eps is None:
                v = _zenoh_file_value(file_conf, f"{key}/endpoints", self.mode) if file_conf else None
                if isinstance(v, list) and v:
                    eps = [str(e) for e in v]
                    self.origin[key] = from_file
                    self._file_keys.add(key)
                else:
                    eps = self._default_endpoints(key)
                    self.origin[key] = "default"
            else:
                self.origin.setdefault(key, "configuration")
            if isinstance(eps, str):
                eps = [e for e in eps.split(",") if e]
            if not isinstance(eps, (list, tuple)) or not all(isinstance(e, str) for e in eps):
                raise ValueError(f"bus.{key}={eps!r}: expected a list of endpoints such as "
                                 f"[\"{DEFAULT_CONNECT}\"]")
            eps = list(eps)
            setattr(self, key, eps)
            for ep in eps:
                if "/" not in ep:
                    raise ValueError(f"bus.{key} endpoint {ep!r} ({self.origin[key]}): expected "
                                     f"<proto>/<address>, e.g. {DEFAULT_CONNECT}")

    def _default_endpoints(self, key: str) -> list[str]:
        if key == "connect":
            return [] if self.mode == "router" else [DEFAULT_CONNECT]
        return [DEFAULT_CONNECT] if self.mode == "router" else []

    def describe(self) -> str:
        """One line: the mode and endpoints in use, and where each came from."""
        def part(key: str) -> str:
            eps = getattr(self, key)
            return f"{key} {','.join(eps) if eps else 'none'} ({self.origin.get(key, '?')})"
        return f"Zenoh {self.mode} ({self.origin.get('mode', '?')}), {part('connect')}, {part('listen')}"

    def zenoh_config_obj(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.zenoh_config) if self.zenoh_config else zenoh.Config()
        if "mode" not in self._file_keys:
            conf.insert_json5("mode", json.dumps(self.mode))
        if "connect" not in self._file_keys and (self.connect or self.origin.get("connect") != "default"):
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if "listen" not in self._file_keys and self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if not self.zenoh_config:
            conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
            conf.insert_json5("connect/retry", FAST_RETRY)
            conf.insert_json5("listen/retry", FAST_RETRY)
            if self.mode == "router":
                for key, value in _flatten(LINK_TIMING):
                    conf.insert_json5(key, json.dumps(value))
                conf.insert_json5("connect/timeout_ms", json.dumps(ROUTER_CONNECT_TIMEOUT_MS))
        return conf


def _flatten(tree: dict, prefix: str = ""):
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", v


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The shared --connect/--listen/--zenoh-config/--mode/--site/--host options."""
    g = p.add_argument_group("bus (Zenoh)", ENDPOINT_RULE)
    g.add_argument("--site", help="site name: keys live under tracker/<site>/ (default: config or 'sim')")
    g.add_argument("--host", help="this host's name in status keys (default: hostname)")
    g.add_argument("--mode", choices=MODES, help="Zenoh mode (default: the Zenoh config file's, else client)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (default: the Zenoh config file's, "
                        f"else {DEFAULT_CONNECT})")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (default: the Zenoh config file's, else none)")
    g.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")


_BUS_KEYS = {"site", "host", "mode", "connect", "listen", "zenoh_config", "multicast"}
_ARG_ORIGIN = {"mode": "--mode", "connect": "--connect", "listen": "--listen"}


def bus_config_from_args(args: argparse.Namespace, base: dict | None = None,
                         base_origin: str = "the [bus] table") -> BusConfig:
    """Merge a config-file [bus] table (`base`) with the environment
    (TRACKER_SITE, TRACKER_CONNECT) and command-line options, later ones
    winning; see ENDPOINT_RULE for endpoints the three leave unset."""
    if base is not None and not isinstance(base, dict):
        raise ValueError(f"bus: expected a table ([bus] with keys such as connect, site), "
                         f"got {type(base).__name__} {base!r}")
    d = dict(base or {})
    origin = {k: f"{base_origin} {k}" for k in ("mode", "connect", "listen") if k in d}
    if os.environ.get("TRACKER_SITE"):
        d["site"] = os.environ["TRACKER_SITE"]
    if os.environ.get("TRACKER_CONNECT"):
        d["connect"] = os.environ["TRACKER_CONNECT"].split(",")
        origin["connect"] = "TRACKER_CONNECT"
    for k in ("site", "host", "mode", "connect", "listen", "zenoh_config"):
        v = getattr(args, k, None)
        if v:
            d[k] = v
            if k in _ARG_ORIGIN:
                origin[k] = _ARG_ORIGIN[k]
    unknown = sorted(set(d) - _BUS_KEYS)
    if unknown:
        raise ValueError(f"bus.{unknown[0]}: unknown key; allowed: {', '.join(sorted(_BUS_KEYS))}")
    return BusConfig(**d, origin=origin)


# Zenoh's runtime threads (read by Zenoh from the environment when the first
# session opens): receiving, accepting, the network tasks and the
# application's run on one worker thread, sending on one of its own, instead
# of a pool of several threads each. Fewer threads hand each message to one
# another: measured here 20-25 % less chain latency and 13-20 % less CPU for
# the services, with no more messages lost (docs/performance.md). Sending
# keeps its own thread: with sending on the shared thread too, a burst of
# latest-wins puts waited for the thread and was dropped; and a subscriber
# callback running on the receive thread (`direct`) that waits in a reliable
# put can still count on the sender to drain the queue. An operator who sets
# ZENOH_RUNTIME keeps theirs.
ZENOH_RUNTIME_DEFAULT = ("(rx: (handover: app), acc: (handover: app), net: (handover: app), "
                         "app: (worker_threads: 1), tx: (worker_threads: 1))")


#
# Not for a router: it carries the links between hosts, and closing a link
# that died in a partition can block the thread that closes it (Zenoh sets
# SO_LINGER, 10 s, on its TCP sockets: the close of a socket with data still
# unacknowledged waits for the peer, i.e. for the first retransmission that
# gets through after the link returns, seconds later with TCP's backoff).
# With one worker that stalled everything (keep-alives to the host's own
# clients, and the reconnection); on Zenoh's default pools (one accept
# thread) the far router's log showed its accept task silent for 1.5 s after
# the link returned, the connections made meanwhile never read (2 of 3
# three-host runs: first fresh command 1.97-1.98 s after). A router gets two workers per
# pool (ROUTER_ZENOH_RUNTIME): a close blocked on one leaves the other to
# accept and route. An operator who sets ZENOH_RUNTIME keeps theirs.
ROUTER_ZENOH_RUNTIME = ("(acc: (worker_threads: 2), net: (worker_threads: 2), "
                        "rx: (worker_threads: 2), tx: (worker_threads: 2))")


def _configure_runtime(mode: str) -> None:
    if mode == "router":
        if os.environ.get("ZENOH_RUNTIME") in (None, "", ZENOH_RUNTIME_DEFAULT):
            os.environ["ZENOH_RUNTIME"] = ROUTER_ZENOH_RUNTIME   # ours (or inherited from tracker up)
        return
    if os.environ.get("ZENOH_RUNTIME") == ROUTER_ZENOH_RUNTIME:
        del os.environ["ZENOH_RUNTIME"]     # a router's, inherited: the services' own below
    if not os.environ.get("ZENOH_RUNTIME"):   # unset, or empty (Zenoh panics on "")
        os.environ["ZENOH_RUNTIME"] = ZENOH_RUNTIME_DEFAULT


def open_session(cfg: BusConfig, *, stop: threading.Event | None = None,
                 retry_log_s: float = 5.0) -> zenoh.Session | None:
    """Open a Zenoh session. A client that cannot reach its router keeps
    retrying (logging once every `retry_log_s`) until `stop` is set, then
    returns None. Without `stop`, one attempt; errors raise."""
    _configure_runtime(cfg.mode)
    log.info("%s", cfg.describe())
    conf = cfg.zenoh_config_obj()
    if stop is None:
        return zenoh.open(conf)
    delay = 0.1
    last_log = 0.0
    while not stop.is_set():
        try:
            return zenoh.open(conf)
        except zenoh.ZError as e:
            now = time.monotonic()
            if now - last_log >= retry_log_s:
                log.warning("cannot reach Zenoh at %s (%s, %s); retrying",
                            ",".join(cfg.connect) or "(no endpoint)", cfg.origin.get("connect", "?"), e)
                last_log = now
            stop.wait(delay)
            delay = min(delay * 1.5, 1.0)
            conf = cfg.zenoh_config_obj()
    return None


_thread_flags = threading.local()


def _keep_thread_state() -> None:
    """Called first in every callback that runs on a Zenoh thread: keep this
    thread's Python thread state for the life of the thread. Without it,
    CPython creates and destroys a thread state (and maps and unmaps its
    frame stack) around every single callback: about a fifth of the CPU a
    received message costs (tracker bench bus).

    The invariant it relies on (CPython 3.11, the version pyproject allows;
    tests/test_bus_thread_state.py checks it): zenoh-python enters each
    callback with PyGILState_Ensure, which finds the GIL released
    (PyGILState_UNLOCKED), and leaves with PyGILState_Release of that state.
    The extra Ensure here is never released, so the thread's gilstate counter
    stays >= 1 and Release never deletes the state; Release still drops the
    GIL, because the state it was given is UNLOCKED. So each Zenoh thread
    (a fixed, small pool) holds one detached thread state for its life; the
    states are freed at interpreter shutdown with the interpreter's others.
    A later CPython that deletes a thread's state when its OS thread ends,
    or changes PyGILState's counting, must be re-checked before
    requires-python admits it."""
    if not getattr(_thread_flags, "kept", False):
        _thread_flags.kept = True
        try:
            ctypes.pythonapi.PyGILState_Ensure()   # never released: the state stays
        except AttributeError:                     # not CPython: nothing to keep
            pass


@dataclass
class BusCounters:
    msgs_in: int = 0
    msgs_out: int = 0
    decode_errors: int = 0
    seq_gaps: int = 0
    publisher_restarts: int = 0
    batch_overflow: int = 0       # samples not batched: their publisher's batch queue was full
    batches_out: int = 0
    last_decode_error: str = ""

    def count_undecodable(self, where: str, e: Exception) -> None:
        """A payload that failed validation (or worse): dropped, counted, named."""
        self.decode_errors += 1
        self.last_decode_error = (f"{where}: {e}" if isinstance(e, DecodeError)
                                  else f"{where}: {type(e).__name__}: {e}")


class TypedPublisher:
    """Publishes messages of one topic: sets seq and t_pub_ns, encodes, puts."""

    def __init__(self, bus: "Bus", topic: T.Topic, key: str):
        self.topic = topic
        self.key = key
        self._bus = bus
        self._latest_payload: bytes | None = None
        self._queryable = None
        self.latest_requests = 0
        qos = topic.qos
        self._pub = bus.session.declare_publisher(
            key,
            congestion_control=(zenoh.CongestionControl.BLOCK if qos == "data"
                                else zenoh.CongestionControl.DROP),
            express=(qos == "control"),
            priority={"control": zenoh.Priority.REAL_TIME, "data": zenoh.Priority.DATA,
                      "bulk": zenoh.Priority.DATA_LOW}[qos],
        )
        self.seq = 0
        self._msg_type = topic.msg
        self._lock = threading.Lock()
        self._batch: BatchQueue | None = bus._batch_queue(self) if topic.batched else None
        if topic.latest_on_request:
            self._queryable = bus.session.declare_queryable(
                key, zenoh.handlers.Callback(self._on_latest_query, indirect=False))

    def _on_latest_query(self, query) -> None:
        """A get on this key: answer with the last message put (if any)."""
        _keep_thread_state()
        self.latest_requests += 1
        payload = self._latest_payload
        if payload is None:
            return
        try:
            query.reply(self.key, payload)
        except Exception as e:  # the querier went away, the session is closing
            log.debug("%s: latest-value reply failed: %s", self.key, e)

    def put(self, msg: Message) -> Message:
        if type(msg) is not self._msg_type and not isinstance(msg, self._msg_type):
            raise TypeError(f"{self.key}: expected {self.topic.msg.__name__}, got {type(msg).__name__}")
        with self._lock:
            seq = self.seq = self.seq + 1
            msg.seq = seq
            t = msg.t_pub_ns = time.time_ns()
            if msg.t_sample_ns == 0:
                msg.t_sample_ns = t
            payload = msg.encode()
            self._pub.put(payload)
            self._latest_payload = payload
            if self._batch is not None:
                self._batch.append(payload)
        self._bus.counters.msgs_out += 1
        return msg

    def put_raw(self, payload: bytes) -> None:
        """Republish an already-encoded payload unchanged (replay); it goes
        into the topic's batches too."""
        self._pub.put(payload)
        if self._batch is not None:
            self._batch.append(payload)
        self._bus.counters.msgs_out += 1

    @property
    def has_subscribers(self) -> bool:
        """Someone receives what this publisher puts: a subscriber of its key,
        or (a batched topic) of its batches."""
        if self._pub.matching_status.matching:
            return True
        return self._batch is not None and self._batch.has_subscribers

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.has_subscribers:
                return True
            time.sleep(0.02)
        return self.has_subscribers

    def undeclare(self) -> None:
        for entity in (self._queryable, self._pub):
            if entity is None:
                continue
            try:
                entity.undeclare()
            except Exception:  # session already closed
                pass


BATCH_QUEUE_CAP = 4096          # samples per publisher waiting for the batch thread (~20 s at 200 Hz)
BATCH_MAX_SAMPLES = 512         # per SampleBatch message (a backlog goes out in several)
BATCH_MAX_BYTES = 1 << 20


class BatchQueue:
    """One batched publisher's samples waiting for the batch thread."""

    def __init__(self, bus: "Bus", topic: T.Topic, key: str, cap: int = BATCH_QUEUE_CAP):
        self.topic = topic
        self._bus = bus
        self.cap = cap
        self._q: list[bytes] = []
        self._lock = threading.Lock()
        self.overflow = 0
        self.sent = 0
        self._pub = bus.batch_publisher(topic, key)

    def append(self, payload: bytes) -> None:
        """The publisher's side: never waits (a full queue drops and counts)."""
        with self._lock:
            if len(self._q) >= self.cap:
                self.overflow += 1
                self._bus.counters.batch_overflow += 1
                return
            self._q.append(payload)

    @property
    def has_subscribers(self) -> bool:
        return self._pub.has_subscribers

    def flush(self) -> int:
        """The batch thread's side: send what is queued; returns samples sent."""
        with self._lock:
            items, self._q = self._q, []
        if not items:
            return 0
        pub = self._pub
        if not pub.has_subscribers:
            return 0            # no recorder, no viewer: nothing to keep
        i, n = 0, len(items)
        while i < n:
            j, size = i, 0
            while j < n and j - i < BATCH_MAX_SAMPLES and (size < BATCH_MAX_BYTES or j == i):
                size += len(items[j])
                j += 1
            pub.put(SampleBatch(topic=self.topic.name, samples=items[i:j], overflow=self.overflow))
            self._bus.counters.batches_out += 1
            i = j
        self.sent += n
        return n


class _Batcher:
    """The one thread per process that sends the batch queues."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.queues: list[BatchQueue] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._th = threading.Thread(target=self._run, name="bus-batches", daemon=True)
        self._th.start()

    def add(self, q: BatchQueue) -> None:
        with self._lock:
            self.queues.append(q)

    def flush(self) -> None:
        with self._lock:
            queues = list(self.queues)
        for q in queues:
            try:
                q.flush()
            except Exception as e:   # the session is closing
                log.debug("%s: batch not sent: %s", q.topic.name, e)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.flush()

    def close(self) -> None:
        """Send what is queued, then stop."""
        self._stop.set()
        self._th.join(timeout=2.0)
        self.flush()


@dataclass(frozen=True, slots=True)
class BatchSample:
    """One sample out of a SampleBatch, as `subscribe_batches` hands it over."""

    topic: str            # registry name of the sample's topic
    seq: int
    t_sample_ns: int
    t_pub_ns: int
    payload: bytes        # the message exactly as it went out on the topic


class _SeqTracker:
    __slots__ = ("last",)

    def __init__(self):
        self.last: dict[str, int] = {}


class TypedSubscriber:
    """Decodes one topic (or a wildcard of per-service topics), validates,
    counts gaps per key, and hands messages to a callback or a bounded queue.

    The callback runs on a Zenoh thread (its receive thread itself when
    `direct`): keep it short (store, compute, publish; never wait on I/O).
    With `queue_len`, messages are kept (oldest dropped when full, counted)
    for the service loop to `drain()`; `wake` (an Event) is set on arrival.
    """

    def __init__(self, bus: "Bus", topic: T.Topic, key: str,
                 callback: Callable[[Message, str], None] | None = None,
                 queue_len: int = 0, wake: threading.Event | None = None,
                 raw: bool = False, decode: bool = True, direct: bool = False):
        self.topic = topic
        self.key = key
        self._bus = bus
        self._cb = callback
        self._wake = wake
        self._raw = raw or not decode
        self._decode = decode
        self._direct = direct
        self.queue: deque | None = deque(maxlen=queue_len) if queue_len else None
        self.dropped = 0
        self.received = 0
        self.latest: Message | None = None
        self._last_seq: dict[str, int] = {}
        self._sub = bus.session.declare_subscriber(
            key, zenoh.handlers.Callback(self._on_sample, indirect=not direct))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._direct and not getattr(_thread_flags, "kept", False):
            _keep_thread_state()
        payload = sample.payload.to_bytes()
        key = str(sample.key_expr)
        try:
            if not self._decode:
                seq = peek_seq(payload)
                msg = Peeked(seq) if seq is not None else self.topic.msg.decode(payload)
            else:
                msg = self.topic.msg.decode(payload)
        except Exception as e:  # never let a bad sample reach the service loop
            self._bus.counters.count_undecodable(key, e)
            return
        # the callback first (a control-chain service publishes from it), then
        # the counters, the sequence check and the queue (they change nothing
        # the callback sees: it gets the message and its key)
        cb = self._cb
        if cb is not None:
            try:
                cb((msg, payload) if self._raw else msg, key)
            except Exception:
                log.exception("subscriber callback for %s failed", key)
        counters = self._bus.counters
        counters.msgs_in += 1
        self.received += 1
        seq = msg.seq
        last = self._last_seq.get(key)
        if last is not None:
            if seq > last + 1:
                counters.seq_gaps += seq - last - 1
            elif seq <= last and seq <= 1:
                counters.publisher_restarts += 1
        self._last_seq[key] = seq
        self.latest = msg
        if self.queue is not None:
            if len(self.queue) == self.queue.maxlen:
                self.dropped += 1
            self.queue.append((msg, payload) if self._raw else msg)
        if self._wake is not None:
            self._wake.set()

    def drain(self) -> list:
        q = self.queue
        if not q:
            return []
        out = []
        pop = q.popleft
        while q:
            out.append(pop())
        return out

    def undeclare(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


class LatestReader:
    """The latest message of a fast topic, fetched on request from its
    publisher's latest-value queryable (topics marked `latest_on_request`)
    instead of receiving every sample.

    `poll()` sends a get when the last one is at least `period_s` old and
    returns at once; the reply lands in `latest` on Zenoh's thread.
    `age_s()` is how long ago the latest reply arrived (inf before one).
    Replies that fail validation are dropped and counted like a
    subscriber's (`bus.counters.decode_errors`)."""

    def __init__(self, bus: "Bus", topic: T.Topic, key: str, period_s: float, clock=None):
        # clock: the service's (common/runtime.py; None: time.monotonic), which stamps replies
        self._now = time.monotonic if clock is None else clock.now
        if not topic.latest_on_request:
            raise ValueError(f"{topic.name}: its publishers do not answer latest-value gets "
                             f"(not latest_on_request in common/topics.py)")
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"{topic.name}: latest_reader period_s={period_s!r}: must be > 0")
        self.topic = topic
        self.key = key
        self.period_s = period_s
        self._bus = bus
        self.latest: Message | None = None
        self.t_mono_s = -math.inf
        self.received = 0
        self.requests = 0
        self._t_asked = -math.inf

    def poll(self, t_mono_s: float | None = None) -> None:
        t = self._now() if t_mono_s is None else t_mono_s
        if t - self._t_asked < self.period_s:
            return
        self._t_asked = t
        self.requests += 1
        try:
            self._bus.session.get(self.key, zenoh.handlers.Callback(self._on_reply, indirect=False),
                                  timeout=max(self.period_s, 0.05))
        except zenoh.ZError as e:  # session closing
            log.debug("%s: latest-value request failed: %s", self.key, e)

    def _on_reply(self, reply) -> None:
        _keep_thread_state()
        sample = reply.ok
        if sample is None:
            return
        bus = self._bus
        try:
            msg = self.topic.msg.decode(sample.payload.to_bytes())
        except Exception as e:  # DecodeError or worse: never into the service
            bus.counters.count_undecodable(f"{self.key} (latest)", e)
            return
        bus.counters.msgs_in += 1
        self.received += 1
        self.latest = msg
        self.t_mono_s = self._now()

    def age_s(self, t_mono_s: float | None = None) -> float:
        t = self._now() if t_mono_s is None else t_mono_s
        return t - self.t_mono_s


class Bus:
    """A service's handle on the network: the session plus site, host and
    instance, typed publishers/subscribers from the registry, its liveliness
    token and shared counters."""

    def __init__(self, session: zenoh.Session, cfg: BusConfig, instance: str = ""):
        self.session = session
        self.cfg = cfg
        self.site = cfg.site
        self.host = cfg.host
        self.instance = T.check_name("instance", instance) if instance else ""
        self.counters = BusCounters()
        self._token = None
        self._entities: list = []
        self._batcher: _Batcher | None = None
        self._batcher_lock = threading.Lock()

    def _batch_queue(self, pub: TypedPublisher) -> BatchQueue:
        """A batched publisher's queue (common/topics.py `batched`), sent by
        this process's batch thread (started with the first one)."""
        with self._batcher_lock:
            if self._batcher is None:
                self._batcher = _Batcher(T.BATCH_PERIOD_S)
        q = BatchQueue(self, pub.topic, pub.key)
        self._batcher.add(q)
        return q

    # -- publish / subscribe -------------------------------------------------
    def publisher(self, topic: T.Topic, *, source: str | None = None) -> TypedPublisher:
        """A topic marked latest_on_request is also served on request. A
        per-source topic is published under `source` (common/topics.py)."""
        key = topic.key(self.site, host=self.host, instance=self.instance, source=source)
        p = TypedPublisher(self, topic, key)
        self._entities.append(p)
        return p

    def batch_publisher(self, topic: T.Topic, key: str) -> TypedPublisher:
        """The publisher of the batches of a batched topic's publisher on
        `key`: the same key under batch/ (a per-source topic's batches are
        per source too: batch/radio/raw/mavlink)."""
        root = f"{T.ROOT}/{self.site}/"
        if not key.startswith(root):
            raise ValueError(f"{key}: not a key of site {self.site!r}")
        p = TypedPublisher(self, T.BATCH_OF[topic.name], root + T.BATCH_PREFIX + key[len(root):])
        self._entities.append(p)
        return p

    def latest_reader(self, topic: T.Topic, period_s: float, *, host: str | None = None,
                      instance: str | None = None, clock=None) -> LatestReader:
        """The latest message of `topic`, asked for at most every `period_s`
        (see LatestReader); the topic must be marked latest_on_request.
        `clock`: the service's clock (None: the monotonic clock)."""
        return LatestReader(self, topic, topic.key(self.site, host=host, instance=instance), period_s,
                            clock)

    def subscribe(self, topic: T.Topic, callback=None, *, queue_len: int = 0,
                  wake: threading.Event | None = None, host: str | None = None,
                  instance: str | None = None, raw: bool = False,
                  decode: bool = True, direct: bool = False) -> TypedSubscriber:
        """raw: hand over (msg, payload). decode=False: (Peeked(seq), payload)
        without decoding (validation then happens where it is read back).
        direct: run the callback on Zenoh's receive thread (see the module doc).
        A per-source topic is subscribed for every source."""
        key = topic.key(self.site, host=host, instance=instance, source="*")
        s = TypedSubscriber(self, topic, key, callback, queue_len, wake, raw, decode, direct)
        self._entities.append(s)
        return s

    def subscribe_batches(self, topic: T.Topic, callback: Callable[[list[BatchSample], str], None],
                          *, direct: bool = True) -> TypedSubscriber:
        """Every sample of batched `topic` from its batches: `callback(samples,
        key)` once per batch with the BatchSample list, in publish order, and
        the key the samples went out on (e.g. tracker/<site>/radio/raw/mavlink). A
        sample whose header cannot be read is dropped and counted
        (decode_errors); a missing batch shows as a gap in the samples' seq."""
        bt = T.BATCH_OF.get(topic.name)
        if bt is None:
            raise ValueError(f"{topic.name}: not a batched topic (common/topics.py)")
        name = topic.name
        counters = self.counters
        batch_root = f"{T.ROOT}/{self.site}/{T.BATCH_PREFIX}"
        sample_root = f"{T.ROOT}/{self.site}/"

        def on_batch(b: SampleBatch, key: str) -> None:
            if b.topic != name:
                counters.count_undecodable(key, DecodeError(f"batch of {b.topic!r} on {name}'s key"))
                return
            if key.startswith(batch_root):     # the samples' own key (per source)
                key = sample_root + key[len(batch_root):]
            out = []
            for payload in b.samples:
                h = peek_header(payload)
                if h is None:
                    counters.count_undecodable(f"{key} (sample)", DecodeError("no message header"))
                    continue
                out.append(BatchSample(name, h[0], h[1], h[2], payload))
            if out:
                callback(out, key)

        return self.subscribe(bt, on_batch, direct=direct)

    # -- liveliness ---------------------------------------------------------------
    def declare_alive(self) -> None:
        """Declare this service's liveliness token (`tracker status` finds it)."""
        if not self.instance:
            raise ValueError("declare_alive needs an instance name")
        self._token = self.session.liveliness().declare_token(
            T.alive_key(self.site, self.host, self.instance))

    def alive(self, timeout_s: float = 1.0) -> list[tuple[str, str]]:
        """(host, instance) of every live service at this site."""
        out = []
        try:
            replies = self.session.liveliness().get(T.alive_key(self.site), timeout=timeout_s)
            for r in replies:
                if r.ok is not None:
                    parts = str(r.ok.key_expr).split("/")
                    out.append((parts[-2], parts[-1]))
        except zenoh.ZError as e:
            log.debug("liveliness query failed: %s", e)
        return sorted(set(out))

    def wait_for_alive(self, instances: list[str], timeout_s: float) -> bool:
        """Wait until every named service instance is alive (any host)."""
        deadline = time.monotonic() + timeout_s
        want = set(instances)
        while True:
            have = {inst for _, inst in self.alive(timeout_s=0.5)}
            if want <= have:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def close(self) -> None:
        if self._batcher is not None:
            self._batcher.close()     # the last samples go out first
            self._batcher = None
        for e in reversed(self._entities):
            e.undeclare()
        self._entities.clear()
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
            self._token = None


def wait_until(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
    """Poll `pred` until true or timeout; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def router_config(listen: list[str] | None, connect: list[str] | None = None,
                  zenoh_config: str = "") -> BusConfig:
    """Config for a router process (`tracker router`): endpoints left None
    come from the Zenoh config file, else the defaults (listen on
    DEFAULT_CONNECT, connect to nobody)."""
    origin = {"mode": "tracker router"}
    if listen:
        origin["listen"] = "--listen"
    if connect:
        origin["connect"] = "--connect"
    return BusConfig(mode="router", listen=listen or None, connect=connect or None,
                     zenoh_config=zenoh_config, origin=origin)
