"""Gimbal service: setpoints -> the gimbal controller's serial port, behind a
safety gate; feedback frames and firmware text -> the bus.

Subscribes:
    pointing/setpoint  GimbalSetpoint  each one is gated and written at once
Publishes:
    gimbal/command     GimbalCommand   every command written (E/A lines), with the
                                       setpoint and track sample it came from
    gimbal/feedback    GimbalFeedback  every feedback frame (v1 21-byte or v2); the latest
                                       one also on request (pointing asks at 10 Hz)
    gimbal/event       GimbalEvent     firmware text lines (fault dumps, SPIKE,
                                       GLITCH, ...), gate refusals and state changes,
                                       port problems
    svc/<host>/<instance>/status, .../params

The port (USB CDC, 115 200 baud, common/codec/gimbal_link.py) gets `E<rad>\\n`
and `A<rad>\\n` lines with 6 decimals, never an exponent, on each new setpoint;
a fill-in command (the gate's tick: hold, soft start, slew limit) only when
no setpoint arrived for (1 + fill_in_slack) periods of rate_hz (7.5 ms at
200 Hz), then every period while none arrives. A setpoint stream at about
rate_hz (the pointing law's 200 Hz) so gets one command per setpoint, not a
fill-in each time a setpoint is a little late. Nothing reaches it except through the
safety gate (common/pointing/safety_gate.py): non-finite or out-of-travel
setpoints are refused, the slew rate is limited, and when setpoints stop
for longer than dead_man_s (250 ms) it stops following and holds the last
commanded position. Disarmed, it writes nothing. Arming soft-starts from the
measured position. Status says why it holds or refuses. A USB replug is
survived (the port is reopened).

The device behind the port is reached through a backend
(services/gimbal/backend.py), chosen by `firmware`: "ours" honours unwrapped
angles; "original" takes every command modulo one turn from the shaft's
current angle and counts turns from its power-on reading, so the backend
learns that turn offset (from the feedback at start, or el_turns / az_turns),
converts feedback to cable angles (the travel limits protect the real
cable) and never sends a step the nearest-turn rule would reverse. What the
board says about itself is checked against `firmware`: a mismatch stops the
commands and says why. Feedback plausibility comes from the travel limits
and the turn offset; a consistent run outside them re-learns the range
(event kind "feedback_range").

Config ([gimbal] table, plus the shared [travel] table):
    port = "/dev/ttyACM0"   device path or pyserial URL
    firmware = "ours"       the controller's firmware: "ours" | "original"
    learn_turn_offset = true   original: learn the turn offset from the feedback at start
    el_turns = 0, az_turns = 0 original, learn_turn_offset = false: its turn count (whole turns)
    feedback_margin_rad = 6.283  plausible feedback: travel (+ turn offset) widened by this
    baud = 115200
    rate_hz = 200
    fill_in_slack = 0.5     # a fill-in after (1 + this) periods without a setpoint
    armed = false           start armed (else: tracker param set gimbal.armed true)
    safety = {...}          SafetyParams (slew_el_rad_s, slew_az_rad_s, dead_man_s,
                            soft_start_s, feedback_timeout_s, max_tick_dt_s)
    travel = {...}          TravelLimits, the same table pointing plans with
Live parameters: armed, safety fields, travel.<field>.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field, replace

from common import messages as M
from common import topics as T
from common.bus import Bus
from common.codec.gimbal_link import Feedback, FaultState
from common.freshness import FreshnessMonitor
from common.params import ParamRange, declared, param
from common.pointing.mount import TravelLimits
from common.pointing.safety_gate import SafetyGate, SafetyParams
from common.runtime import PacedLoop, ServiceContext, ServiceSpec
from common.serialport import SerialLink
from services.gimbal.backend import FIRMWARES, BackendNote, make_backend

log = logging.getLogger("gimbal")


@declared
@dataclass
class GimbalConfig:
    port: str = "/dev/ttyACM0"
    baud: int = param(115200, 300, 4_000_000)
    rate_hz: float = param(200.0, 50.0, 2000.0, "Hz")
    fill_in_slack: float = param(0.5, 0.0, 4.0)
    armed: bool = False
    reopen_interval_s: float = param(1.0, 0.05, 60.0, "s")
    firmware: str = "ours"
    learn_turn_offset: bool = True
    el_turns: int = 0
    az_turns: int = 0
    feedback_margin_rad: float = param(2.0 * math.pi, 0.0, 100.0, "rad")
    safety: SafetyParams = field(default_factory=SafetyParams)
    travel: TravelLimits = field(default_factory=TravelLimits)

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port='': give a device path or pyserial URL, e.g. /dev/ttyACM0")
        if self.firmware not in FIRMWARES:
            raise ValueError(f"firmware={self.firmware!r}: allowed {', '.join(FIRMWARES)}")
        for k in ("el_turns", "az_turns"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or not -10 <= v <= 10:
                raise ValueError(f"{k}={v!r}: whole turns, -10..10")


def _fault_name(state: int) -> str:
    return FaultState(state).name.lower() if state >= 0 else ""


def feedback_msg(fb: Feedback, t_rx_ns: int) -> M.GimbalFeedback:
    return M.GimbalFeedback(
        t_sample_ns=t_rx_ns, el_shaft_rad=fb.el_rad, az_shaft_rad=fb.az_rad, vq_el_v=fb.vq_el_v,
        vq_az_v=fb.vq_az_v, timestamp_us=fb.timestamp_us, frame_version=fb.version,
        fault_el=_fault_name(fb.el_state), fault_az=_fault_name(fb.az_state))


_new = object.__new__


def command_msg(cmd, line: bytes, reason: str) -> M.GimbalCommand:
    """The gimbal/command message of a command the gate let through (`cmd`, a
    SafetyGate Command) once its line is written; `reason`: the gate's, for a
    hold. Its slots are filled in place (no keyword __init__ per command on
    the chain; tests/test_chain_messages.py checks it against the keyword-built
    message)."""
    m = _new(M.GimbalCommand)
    m.seq = 0
    m.t_sample_ns = 0
    m.t_pub_ns = 0
    m.el_shaft_rad = cmd.el_rad
    m.az_shaft_rad = cmd.az_rad
    m.line = line.decode()
    m.state = cmd.state
    m.reason = reason if cmd.hold else ""
    src = cmd.source
    if src is not None:
        m.setpoint_seq = src.seq
        m.setpoint_t_pub_ns = src.t_pub_ns
        m.track_seq = src.track_seq
        m.fix_t_rx_ns = src.fix_t_rx_ns
    else:
        m.setpoint_seq = -1
        m.setpoint_t_pub_ns = 0
        m.track_seq = -1
        m.fix_t_rx_ns = 0
    return m


def run(cfg: GimbalConfig, bus: Bus, *, stop: threading.Event, ctx: ServiceContext) -> None:
    clock = ctx.clock     # the service's clock (common/runtime.py): loops, timers, stamps
    status = ctx.status
    safety = replace(cfg.safety, start_armed=cfg.armed)
    gate = SafetyGate(safety, cfg.travel)
    lock = ctx.params.lock
    current = {"safety": safety, "travel": cfg.travel}

    def set_safety(p):
        current["safety"] = p
        gate.set_params(p)

    def set_travel(p):
        current["travel"] = p
        gate.set_limits(p)
        backend.set_travel(p)

    def set_armed(v: bool):
        (gate.arm if v else gate.disarm)(clock.now())

    ctx.params.add_table(SafetyParams, lambda: current["safety"], set_safety)
    ctx.params.add_table(TravelLimits, lambda: current["travel"], set_travel, "travel.")
    ctx.params.add("armed", lambda: gate.armed, set_armed,
                   ParamRange(0, 1, "", "armed: commands reach the gimbal", "bool"))
    ctx.params.serve()  # saved parameters are not restored for the gimbal: it starts as configured

    link = SerialLink(cfg.port, cfg.baud, reopen_interval_s=cfg.reopen_interval_s, name="gimbal",
                      read_timeout_s=0.05)
    pub_cmd = bus.publisher(T.GIMBAL_COMMAND)
    pub_fb = bus.publisher(T.GIMBAL_FEEDBACK)
    pub_ev = bus.publisher(T.GIMBAL_EVENT)
    backend = make_backend(cfg.firmware, cfg.travel, margin_rad=cfg.feedback_margin_rad,
                           learn_turn_offset=cfg.learn_turn_offset, el_turns=cfg.el_turns,
                           az_turns=cfg.az_turns)
    parser = backend.parser
    log.info("gimbal firmware %s%s", cfg.firmware,
             "" if cfg.firmware == "ours" else
             (": turn offset learned from the feedback at start" if cfg.learn_turn_offset
              else f": turn offset el {cfg.el_turns}, az {cfg.az_turns} turn(s) as configured"))
    counts = {"feedback_frames": 0, "firmware_lines": 0, "commands_written": 0, "write_failures": 0,
              "setpoints_in": 0, "setpoints_refused": 0, "commands_blocked": 0,
              "fill_in_commands": 0}

    def reader() -> None:
        was_open = False
        while not stop.is_set():
            data = link.read_some()
            if link.is_open != was_open:
                was_open = link.is_open
                pub_ev.put(M.GimbalEvent(kind="port", text=f"port {cfg.port} "
                                         f"{'open' if was_open else 'closed: ' + link.last_error}"))
                if was_open:
                    backend.reset()  # resynchronise from scratch on a new connection
            if not data:
                continue
            t_rx = clock.time_ns()
            for item in backend.feed(data):
                if isinstance(item, Feedback):
                    counts["feedback_frames"] += 1
                    with lock:
                        gate.on_feedback(clock.now(), item.el_rad, item.az_rad)
                    pub_fb.put(feedback_msg(item, t_rx))
                elif isinstance(item, BackendNote):
                    level = logging.INFO if item.kind == "turn_offset" else logging.WARNING
                    if item.kind == "firmware_mismatch":
                        level = logging.ERROR
                    log.log(level, "%s", item.text)
                    kind = "feedback_range" if item.kind == "range_relearned" else item.kind
                    pub_ev.put(M.GimbalEvent(t_sample_ns=t_rx, kind=kind, text=item.text))
                else:
                    counts["firmware_lines"] += 1
                    log.info("firmware: %s", item.text)
                    pub_ev.put(M.GimbalEvent(t_sample_ns=t_rx, kind="firmware_text", text=item.text))

    th = threading.Thread(target=reader, name="gimbal-reader", daemon=True)
    th.start()
    loop = PacedLoop(cfg.rate_hz, stop=stop, clock=clock)
    status.loops.append(loop)
    fill_in_after_s = (1.0 + cfg.fill_in_slack) / cfg.rate_hz

    def write_command(cmd, on_setpoint: bool) -> None:
        if not backend.ready:
            counts["commands_blocked"] += 1
            return
        line = backend.command_line(cmd.el_rad, cmd.az_rad)
        if not link.write(line):
            counts["write_failures"] += 1
            return
        pub_cmd.put(command_msg(cmd, line, gate.reason))
        # the bookkeeping after the publish (under the lock: the loop's next tick waits for it)
        counts["commands_written"] += 1
        if on_setpoint:
            loop.note_output(fill_in_after_s)   # the next fill-in only if no setpoint comes by then
        else:
            counts["fill_in_commands"] += 1
            loop.note_output()

    def step(sp=None) -> None:
        """Offer a setpoint (if any) to the gate, tick it, write what it allows.
        Runs on each setpoint as it arrives (the bus's thread) and on the loop's
        ticks, always under the lock, so lines never interleave."""
        with lock:
            t = clock.now()
            if sp is not None:
                ok, why = gate.on_setpoint(t, sp)
                if not ok:
                    counts["setpoints_refused"] += 1
                    pub_ev.put(M.GimbalEvent(kind="refused", text=why))
            cmd = gate.tick(t)
            if cmd is not None:
                write_command(cmd, sp is not None)
            if sp is not None:          # the arrival's bookkeeping after the command
                counts["setpoints_in"] += 1
                fresh.seen(T.POINTING_SETPOINT, t)
            events = gate.drain_events()
        for ev in events:
            if ev.kind == "state":
                log.info("gate %s: %s", ev.state, ev.reason)
            else:
                log.warning("refused: %s", ev.reason)
            pub_ev.put(M.GimbalEvent(kind=ev.kind, text=f"{ev.state}: {ev.reason}"))

    # setpoint arrivals judged by the registry (status info only: the hold on
    # missing setpoints is the safety gate's dead-man, dead_man_s, and its
    # "gate" problem)
    fresh = FreshnessMonitor([T.POINTING_SETPOINT], t_start_s=clock.now())
    setpoints = bus.subscribe(T.POINTING_SETPOINT, lambda sp, _k: step(sp), direct=True)
    status.state = "running"
    t_next_status = 0.0
    try:
        while not stop.is_set():
            if loop.wait():
                step()
            if clock.now() >= t_next_status:
                t_next_status = clock.now() + 0.2
                status.counters.update(counts, feedback_implausible=parser.implausible_rejected,
                                       feedback_bytes_discarded=parser.bytes_discarded,
                                       feedback_range_rejected=parser.range_rejected,
                                       feedback_range_relearned=parser.range_relearned)
                status.info.update(gate_state=gate.state, armed=gate.armed, port_open=link.is_open,
                                   **backend.info())
                with lock:
                    fresh.report(status, clock.now(), problems=False)
                status.problem("port", link.last_error or None)
                status.problem("firmware", backend.blocked or None)
                status.problem("halted", f"controller halted: {backend.halted}" if backend.halted else None)
                status.problem("turn_offset", None if backend.ready or backend.blocked else
                               "waiting for feedback to learn the original firmware's turn offset")
                status.problem("gate", gate.reason if gate.state in ("holding", "waiting") and gate.armed
                               else None)
    finally:
        setpoints.undeclare()
        stop.set()
        th.join(timeout=1.0)
        link.close()


SPEC = ServiceSpec(name="gimbal", config_cls=GimbalConfig, run=run, doc=__doc__,
                   shared_sections=("travel",))
