"""The service runtime: one way to run a service process.

    run_service(spec, argv)
        parse the shared arguments (config file, --set overrides, bus
        options), build the service's typed config, install SIGINT/SIGTERM
        handlers, open the Zenoh session (retrying until the router is up),
        declare the liveliness token, start the 1 Hz status publisher and the
        live-parameter queryable, call `spec.run(cfg, bus, stop=stop, ctx=ctx)`,
        and close everything cleanly.

    PacedLoop(rate_hz, wake=event)
        the one paced loop: fixed rate from a monotonic clock, optionally
        woken early by an arriving message; counts overruns and keeps the
        tick jitter for status.

    MonotonicClock / ManualClock
        the service's clock (`ctx.clock`): `now()` monotonic seconds for
        loops, timers and the freshness monitor, `time_ns()` the station
        time stamped on messages, `wait(event, timeout_s)`. run_service gives
        the real one; a test runs a service's `run` with a ManualClock
        (blocking=True) and steps it in simulated time.

    Status(bus, service)
        counters and info a service sets; published once a second as
        ServiceStatus with the bus counters (messages in/out, sequence gaps,
        decode errors) and the loop's (overruns, jitter).

    LiveParams
        named, range-checked parameters settable from any host through
        `tracker param get|set <instance>.<name> <value>`; applied at once,
        published on svc/<host>/<instance>/params, logged, and kept in a
        state file across restarts.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from common import config as C
from common import messages as M
from common import topics as T
from common.bus import Bus, BusConfig, add_bus_arguments, bus_config_from_args, open_session
from common.params import ParamRange, coerce_param, live_ranges, replace_param

log = logging.getLogger("runtime")


def setup_logging(name: str, level: str | None = None) -> None:
    lvl = (level or os.environ.get("TRACKER_LOG", "INFO")).upper()
    logging.basicConfig(
        level=getattr(logging, lvl, logging.INFO),
        format=f"%(asctime)s %(levelname)-7s {name}: %(message)s",
        datefmt="%H:%M:%S",
    )
    if os.environ.get("RUST_LOG"):
        # Zenoh's own log (its transports, links, routing) for field diagnosis,
        # e.g. RUST_LOG=zenoh::net::runtime::orchestrator=debug
        import zenoh
        zenoh.try_init_log_from_env()


def install_stop_handlers(stop: threading.Event) -> None:
    """SIGINT/SIGTERM set `stop` (the service loop then winds down)."""

    def handler(signum, _frame):
        if not stop.is_set():
            log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


class MonotonicClock:
    """The real clock of a paced loop and a service: time.monotonic() seconds
    (`now`), the station time in ns (`time_ns`: time.time_ns()); `wait`
    blocks on an event for at most timeout_s and says whether it was set."""

    def now(self) -> float:
        return time.monotonic()

    def time_ns(self) -> int:
        return time.time_ns()

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return event.wait(timeout_s)


class ManualClock:
    """A clock that moves only when told (tests, stepped runs): `advance(dt)`.

    Single-threaded (the default): a wait that is not woken moves the time to
    its end at once. `blocking=True` (a service's threads stepped by a test):
    a wait blocks until the event is set or another thread has advanced the
    time to its end (or `release()` ends every wait: shutting down).
    `time_ns()` is the station time: epoch_ns + now() in ns."""

    POLL_S = 0.002      # how often a blocking wait looks at its event (real time)

    def __init__(self, t0_s: float = 0.0, *, epoch_ns: int = 0, blocking: bool = False) -> None:
        self.t_s = t0_s
        self.epoch_ns = epoch_ns
        self.blocking = blocking
        self._cond = threading.Condition()
        self._released = False

    def now(self) -> float:
        return self.t_s

    def time_ns(self) -> int:
        return self.epoch_ns + round(self.t_s * 1e9)

    def advance(self, dt_s: float) -> None:
        with self._cond:
            self.t_s += dt_s
            self._cond.notify_all()

    def release(self) -> None:
        """Every wait, now and later, returns at once (blocking mode: shut down)."""
        with self._cond:
            self._released = True
            self._cond.notify_all()

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        if event.is_set():
            return True
        if not self.blocking:
            self.t_s += max(timeout_s, 0.0)
            return event.is_set()
        with self._cond:
            t_end = self.t_s + max(timeout_s, 0.0)
            while not event.is_set() and self.t_s < t_end and not self._released:
                self._cond.wait(self.POLL_S)
        return event.is_set()


MONOTONIC = MonotonicClock()


class PacedLoop:
    """Fixed-rate loop on the monotonic clock that can wake early.

    `wait()` blocks until the next tick or until `wake` is set (an arriving
    message); it returns True for a tick and False for a wake. A tick later
    than one period counts as an overrun (the schedule then re-anchors
    instead of bursting to catch up). `note_output()` re-anchors the schedule
    after a message-driven output, so a service that must publish "on each
    message and at least at R Hz" does exactly that. `clock` (default the
    monotonic clock) gives the time and the waiting: a ManualClock steps a
    loop without real time passing.
    """

    def __init__(self, rate_hz: float, wake: threading.Event | None = None,
                 stop: threading.Event | None = None, clock: MonotonicClock | ManualClock = MONOTONIC):
        if not math.isfinite(rate_hz) or rate_hz <= 0:
            raise ValueError(f"rate_hz={rate_hz!r}: must be > 0")
        self.period_s = 1.0 / rate_hz
        self.wake = wake or threading.Event()
        self.stop = stop
        self.clock = clock
        self._next = clock.now() + self.period_s
        self.ticks = 0
        self.wakes = 0
        self.overruns = 0
        self.jitter_max_s = 0.0
        self._jitter_sum_s = 0.0

    def wait(self) -> bool:
        while True:
            now = self.clock.now()
            remaining = self._next - now
            if remaining <= 0:
                late = -remaining
                self.ticks += 1
                self._jitter_sum_s += late
                if late > self.jitter_max_s:
                    self.jitter_max_s = late
                if late > self.period_s:
                    self.overruns += 1
                    self._next = now + self.period_s
                else:
                    self._next += self.period_s
                return True
            if self.clock.wait(self.wake, remaining):
                self.wake.clear()
                self.wakes += 1
                return False
            if self.stop is not None and self.stop.is_set():
                return True

    def note_output(self, after_s: float | None = None) -> None:
        """The service just produced its output (e.g. on a woken message): the
        next periodic tick is due one period (or `after_s`) from now. Outputs
        then come at least at rate_hz without doubling up right after a
        message-driven one."""
        self._next = self.clock.now() + (self.period_s if after_s is None else after_s)

    @property
    def jitter_mean_s(self) -> float:
        return self._jitter_sum_s / self.ticks if self.ticks else 0.0

    def reset_jitter(self) -> None:
        self.jitter_max_s = 0.0
        self._jitter_sum_s = 0.0
        self.ticks = 0


class Status:
    """A service's health: counters and info, published once a second."""

    def __init__(self, bus: Bus, service: str, clock: MonotonicClock | ManualClock = MONOTONIC):
        self.bus = bus
        self.service = service
        self.clock = clock
        self.counters: dict[str, int] = {}
        self.info: dict[str, Any] = {}
        self.problems: dict[str, str] = {}
        self._problem_logged: dict[str, float] = {}
        self.loops: list[PacedLoop] = []
        self._batch_overflow_seen = 0
        self.state = "starting"
        self._t0 = clock.now()
        self._pub = bus.publisher(T.SVC_STATUS)

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    PROBLEM_RELOG_S = 30.0

    def problem(self, key: str, text: str | None) -> None:
        """Set (or clear with None) a current problem. Logged when it appears
        and when it clears; while it persists with a changing text (counts),
        at most once every PROBLEM_RELOG_S. Status always has the latest text."""
        old = self.problems.get(key)
        now = self.clock.now()
        if text is None:
            if old is not None:
                del self.problems[key]
                self._problem_logged.pop(key, None)
                log.info("%s: resolved: %s", self.service, old)
            return
        self.problems[key] = text
        last = self._problem_logged.get(key)
        if old is None or (old != text and (last is None or now - last >= self.PROBLEM_RELOG_S)):
            self._problem_logged[key] = now
            log.warning("%s: %s", self.service, text)

    def snapshot(self) -> M.ServiceStatus:
        c = self.bus.counters
        counters = dict(self.counters)
        counters.update(msgs_in=c.msgs_in, msgs_out=c.msgs_out, decode_errors=c.decode_errors,
                        seq_gaps=c.seq_gaps)
        if c.batches_out or c.batch_overflow:
            counters.update(batches_out=c.batches_out, batch_overflow=c.batch_overflow)
            new = c.batch_overflow - self._batch_overflow_seen
            self._batch_overflow_seen = c.batch_overflow
            self.problem("batch_overflow", f"batch queue full: {new} samples in the last second not "
                         f"sent to recorders and viewers ({c.batch_overflow} since start)"
                         if new else None)
        info = {k: v for k, v in self.info.items() if isinstance(v, (str, int, float, bool))}
        for i, lp in enumerate(self.loops):
            sfx = "" if i == 0 else str(i)
            counters[f"loop_overruns{sfx}"] = lp.overruns
            info[f"loop_jitter_mean_ms{sfx}"] = round(lp.jitter_mean_s * 1e3, 3)
            info[f"loop_jitter_max_ms{sfx}"] = round(lp.jitter_max_s * 1e3, 3)
            lp.reset_jitter()
        if c.last_decode_error:
            info["last_decode_error"] = c.last_decode_error[:200]
        state = self.state
        if state == "running" and self.problems:
            state = "degraded"
        return M.ServiceStatus(
            service=self.service, instance=self.bus.instance, host=self.bus.host, pid=os.getpid(),
            state=state, uptime_s=self.clock.now() - self._t0, counters=counters, info=info,
            problems=list(self.problems.values()))

    def publish(self) -> None:
        self._pub.put(self.snapshot())

    def run_publisher(self, stop: threading.Event,
                      period_s: float = 1.0 / T.SVC_STATUS.rate_hz) -> threading.Thread:
        def loop():
            while not self.clock.wait(stop, period_s):
                try:
                    self.publish()
                except Exception as e:  # the session may be closing
                    log.debug("status publish failed: %s", e)

        th = threading.Thread(target=loop, name=f"{self.service}-status", daemon=True)
        th.start()
        return th


# ---- live parameters ----------------------------------------------------------
@dataclass
class Param:
    """One live parameter: how to read it, apply it, and its allowed range."""

    name: str
    get: Callable[[], Any]
    set: Callable[[Any], None]
    range: ParamRange

    def validate(self, value):
        return coerce_param({self.name: self.range}, self.name, value)


PARAM_REQUEST_KEYS = ("op", "name", "value", "by")


def parse_param_request(query) -> dict:
    """One parameter request: {op, name, value, by}, from the query's JSON
    payload (what `tracker param` sends) or from its selector parameters
    (`?op=set;name=...;value=...`). A request names at most one parameter and
    one value: a repeated key, an unknown key or a value that is not text is
    refused (raises ValueError saying which), so a value can never smuggle in
    a second name (`value=0.5;name=other` in a selector)."""
    payload = query.payload
    raw = payload.to_bytes() if payload is not None else b""
    if raw:
        try:
            req = json.loads(raw)
        except ValueError:
            raise ValueError("parameter request: the payload is not JSON") from None
        if not isinstance(req, dict):
            raise ValueError("parameter request: expected a JSON object {op, name, value, by}")
        items = list(req.items())
    else:
        text = str(query.parameters)
        items = []
        for part in (p for p in text.replace("&", ";").split(";") if p):
            k, sep, v = part.partition("=")
            items.append((k, v))
    out: dict = {}
    for k, v in items:
        if k not in PARAM_REQUEST_KEYS:
            raise ValueError(f"parameter request: unknown key {k!r}; allowed: "
                             f"{', '.join(PARAM_REQUEST_KEYS)}")
        if k in out:
            raise ValueError(f"parameter request: {k!r} given twice: a request names one "
                             f"parameter and one value")
        if not isinstance(v, str):
            raise ValueError(f"parameter request: {k} must be text, got {type(v).__name__}")
        out[k] = v
    return out


class LiveParams:
    """A service's live-tunable parameters, served on a Zenoh queryable.

    Query `tracker/<site>/svc/<host>/<instance>/param` with a JSON payload
    {"op": "get"} or {"op": "set", "name": n, "value": v, "by": host}
    (or the same as selector parameters, `?op=get`); replies are JSON
    {ok, params | error}. See parse_param_request.
    Accepted sets are applied at once (the setter runs under `lock`, which
    the service loop also holds while it steps its core), published as
    ParamState, logged and saved to the state file, which is read back at the
    next start.
    """

    def __init__(self, bus: Bus, service: str, state_dir: str | None = None):
        self.bus = bus
        self.service = service
        self.params: dict[str, Param] = {}
        self.lock = threading.RLock()
        sd = state_dir or os.environ.get("TRACKER_STATE_DIR") or str(
            Path.home() / ".local" / "state" / "tracker")
        self.state_path = Path(sd) / bus.site / f"{bus.instance or service}.params.json"
        self._pub = bus.publisher(T.SVC_PARAMS)
        self._queryable = None

    def add(self, name: str, get, set_, rng: ParamRange) -> None:
        self.params[name] = Param(name, get, set_, rng)

    def add_table(self, ranges, get_params: Callable[[], Any],
                  set_params: Callable[[Any], None], prefix: str = "") -> None:
        """Expose the live fields of a frozen params dataclass: `ranges` is the
        `declared` dataclass itself (its fields declared ``live=True``, see
        common/params.py) or a dict of ParamRange; a set replaces the whole
        dataclass (validated) through `set_params`."""
        if not isinstance(ranges, dict):
            ranges = live_ranges(ranges)
        for name, rng in ranges.items():
            self.add(prefix + name, (lambda n=name: getattr(get_params(), n)),
                     (lambda v, n=name: set_params(replace_param(get_params(), n, v))), rng)

    def declarations(self) -> dict[str, str]:
        """Each parameter's declaration in words (allowed values, unit: meaning),
        from the field's one declaration (common/params.py); `tracker param get`
        prints it beside the value."""
        return {n: f"{p.range.describe()}" + (f": {p.range.doc}" if p.range.doc else "")
                for n, p in self.params.items()}

    def values(self) -> dict[str, Any]:
        return {n: p.get() for n, p in self.params.items()}

    def set(self, name: str, value, by: str = "") -> Any:
        p = self.params.get(name)
        if p is None:
            raise ValueError(f"unknown parameter {name!r}; known: {', '.join(sorted(self.params))}")
        v = p.validate(value)
        with self.lock:
            p.set(v)
        log.info("%s: parameter %s = %r (by %s)", self.service, name, v, by or "?")
        self._save()
        self.publish([name], by)
        return v

    def publish(self, changed=(), by: str = "") -> None:
        vals = {k: v for k, v in self.values().items() if isinstance(v, (int, float, str, bool))}
        self._pub.put(M.ParamState(service=self.service, instance=self.bus.instance, params=vals,
                                   changed=list(changed), by=by))

    def load_saved(self) -> None:
        """Apply parameters saved by a previous run (invalid ones are skipped, logged)."""
        try:
            saved = json.loads(self.state_path.read_text())
        except FileNotFoundError:
            return
        except (OSError, ValueError) as e:
            log.warning("%s: cannot read saved parameters %s: %s", self.service, self.state_path, e)
            return
        for name, v in saved.items():
            p = self.params.get(name)
            if p is None:
                continue
            try:
                with self.lock:
                    p.set(p.validate(v))
                log.info("%s: restored parameter %s = %r", self.service, name, v)
            except (ValueError, TypeError, ArithmeticError) as e:
                log.warning("%s: saved parameter ignored: %s", self.service, e)

    def _save(self) -> None:
        try:
            self.state_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.state_path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.values(), indent=1, default=str))
            os.replace(tmp, self.state_path)
        except OSError as e:
            log.error("%s: cannot save parameters to %s: %s", self.service, self.state_path, e)

    def serve(self) -> None:
        key = T.param_query_key(self.bus.site, self.bus.host, self.bus.instance)
        self._queryable = self.bus.session.declare_queryable(key, self._on_query)
        self.publish([], "startup")

    def _on_query(self, query) -> None:
        try:
            params = parse_param_request(query)
        except ValueError as e:
            params = {"op": "refused", "error": str(e)}
        op = params.get("op", "get")
        try:
            if op == "refused":
                body = {"ok": False, "error": params["error"]}
            elif op == "get":
                body = {"ok": True, "params": self.values(), "declared": self.declarations()}
            elif op == "set":
                v = self.set(params.get("name", ""), params.get("value", ""), params.get("by", ""))
                body = {"ok": True, "params": self.values(), "set": {params.get("name"): v}}
            else:
                body = {"ok": False, "error": f"unknown op {op!r}: use get or set"}
        except ValueError as e:
            body = {"ok": False, "error": str(e)}
        except Exception as e:  # report, never crash the service
            body = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        try:
            query.reply(query.key_expr, json.dumps(body, default=str))
        except Exception as e:
            log.debug("param reply failed: %s", e)

    def close(self) -> None:
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:
                pass


# ---- running a service ----------------------------------------------------------
@dataclass
class ServiceContext:
    """What run_service hands a service besides its config and bus: its
    status, live parameters, arguments, and the clock its loops, timers,
    freshness monitor and message stamps read (the real one; a ManualClock
    steps the service in simulated time)."""

    status: Status
    params: LiveParams
    args: argparse.Namespace | None = None
    clock: MonotonicClock | ManualClock = MONOTONIC


@dataclass
class ServiceSpec:
    name: str
    config_cls: type
    run: Callable[..., None]
    doc: str = ""
    config_section: str = ""   # TOML table holding this service's config (default: name)
    # top-level tables shared by several services (e.g. "site", "mount", "travel"): used for
    # the config field of the same name unless the service's own table sets it
    shared_sections: tuple = ()


def add_service_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", metavar="FILE", action="append",
                   help="TOML config file(s); later files override earlier ones")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override a config value, e.g. --set latency_s=0.5 or bus.site=field")
    p.add_argument("--instance", help="service instance name (default: the service name)")
    p.add_argument("--state-dir", help="where live parameters are kept across restarts")
    p.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING (default INFO)")
    add_bus_arguments(p)


def merge_tables(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def load_service_config(spec: ServiceSpec, args: argparse.Namespace) -> tuple[Any, BusConfig]:
    """Read config files + overrides: [bus] and [<service>] tables."""
    table: dict = {}
    for path in args.config or []:
        table = merge_tables(table, C.load_toml(path))
    overrides = []
    section = spec.config_section or spec.name
    for ov in args.set or []:
        key = ov.split("=", 1)[0]
        if key.startswith("bus.") or key.startswith(section + ".") or \
                key.split(".")[0] in spec.shared_sections:
            overrides.append(ov)
        else:
            overrides.append(f"{section}.{ov}")
    table = C.apply_overrides(table, overrides)
    for name in (section, "bus", *spec.shared_sections):
        if name in table and not isinstance(table[name], dict):
            raise C.ConfigError(f"{name}={C._short(table[name])}: expected a table "
                                f"([{name}] with its keys)")
    svc_table = dict(table.get(section, {}))
    for shared in spec.shared_sections:
        if shared in table and shared not in svc_table:
            svc_table[shared] = table[shared]
    cfg = C.build(spec.config_cls, svc_table, section)
    bus_table = table.get("bus", {})
    try:
        bus_cfg = bus_config_from_args(args, bus_table)
    except ValueError as e:
        raise C.ConfigError(str(e)) from None
    return cfg, bus_cfg


def freeze_startup_heap() -> None:
    """Move everything alive after start-up (modules, the Zenoh session, the
    config) out of the cyclic GC's reach (gc.freeze): a full collection then
    walks only what the service allocated since, instead of tens of thousands
    of start-up objects, and a collection that lands in a control-chain
    callback costs that much less (`tracker bench hotpath` counts them and
    their cost). Cycles made later are still collected."""
    gc.collect()
    gc.freeze()


def run_service(spec: ServiceSpec, argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=f"tracker run {spec.name}", description=spec.doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_service_arguments(p)
    args = p.parse_args(argv)
    setup_logging(args.instance or spec.name, args.log_level)
    try:
        cfg, bus_cfg = load_service_config(spec, args)
    except C.ConfigError as e:
        log.error("configuration error: %s", e)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    session = open_session(bus_cfg, stop=stop)
    if session is None:
        return 0
    bus = Bus(session, bus_cfg, args.instance or spec.name)
    status = Status(bus, spec.name)
    params = LiveParams(bus, spec.name, args.state_dir)
    ctx = ServiceContext(status=status, params=params, args=args)
    rc = 0
    try:
        bus.declare_alive()
        status.run_publisher(stop)
        log.info("started on host %s, site %s (%s %s)", bus.host, bus.site, bus_cfg.mode,
                 ",".join(bus_cfg.connect or bus_cfg.listen))
        freeze_startup_heap()
        spec.run(cfg, bus, stop=stop, ctx=ctx)
    except C.ConfigError as e:
        log.error("configuration error: %s", e)
        rc = 2
    except Exception:
        log.exception("service failed")
        rc = 1
    finally:
        stop.set()
        status.state = "stopping"
        try:
            status.publish()
        except Exception:
            pass
        params.close()
        bus.close()
        try:
            session.close()
        except Exception:
            pass
        log.info("stopped")
    return rc
