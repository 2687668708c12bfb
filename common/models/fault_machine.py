"""The gimbal controller's three-tier fault state machine (pure core), in
three modes:

- `isolated` (our firmware, firmware/lib, the default build): a halt stops
  only the faulted axis;
- `board_halt` (our firmware built with GIMBAL_FAULT_ISOLATED=0): a halt
  stops both axes, each saying so;
- `original` (the original gimbal firmware's behaviour: its text, line
  order, number formats, its tier-2 glitch path and its blocking 2 s
  runaway pause), `OriginalFaultMachine` below with its own SPEC.

The first two are the reference for the C++ re-implementation
(firmware/lib/fault_machine.{h,cpp}, FaultMode::Isolated / BoardHalt); the
two are compared tick by tick on the same velocity/angle traces
(tests/test_firmware_host.py), so the semantics below are exact. The C++
core has no `original` mode: it is our firmware, not the original's.

SPEC (isolated, board_halt)
---------------------------
Axes, in this order within a tick: elevation (label `E`), azimuth (`A`).
States per axis: RUNNING (motor enabled), GLITCH_HOLD, RUNAWAY_PAUSE,
HALTED (motor disabled in the last three). Every axis starts RUNNING, all
counters 0, watchdog disarmed.

Input per tick: time t (float seconds, converted once to integer
microseconds t_us = round(t * 1e6); every duration below is compared in
integer microseconds), and per axis the measured shaft velocity `vel`
(rad/s), angle `angle` (rad, unwrapped) and `vq` (V, only printed).
Ticks must come in non-decreasing time.

Per axis, per tick, first the sample (vel, angle, vq) is pushed into the
axis's dump ring (the last DUMP_LEN = 8 samples), then by state:

RUNNING
  1. Tier 1, spike: if |vel| > 40.0:
       spikes += 1; print `SPIKE [X] #<spikes>`; print the dump; disarm
       the watchdog; if spikes > 10 -> HALT("spikes > 10"); else enter
       GLITCH_HOLD with hold_start = t, hold_until = t + 2 000 000 us.
  2. else tier 2, runaway watchdog: if |vel| > 15.0:
       if disarmed: arm it: arm_t = t, arm_angle = angle ("armed" = the
         first tick of an unbroken run of ticks with |vel| > 15);
       else if t - arm_t >= 500 000 us and |angle - arm_angle| > 1.0:
         runaways += 1; print `RUNAWAY [X] #<runaways>`; print the dump;
         disarm; if runaways > 3 -> HALT("runaways > 3"); else enter
         RUNAWAY_PAUSE with pause_start = t, pause_until = t + 2 000 000 us.
       (Travel is the net angle change since the arming tick. High speed
       for >= 500 ms with travel <= 1 rad is a sensor glitch, not a
       runaway: it stays armed and nothing happens.)
  3. else (|vel| <= 15.0): disarm the watchdog.
GLITCH_HOLD (checkpoint when t >= hold_until)
  at a checkpoint: if |vel| < 3.0 -> RUNNING, print
    `GLITCH [X]: recovered after <ms>ms` with ms = (t - hold_start) // 1000,
    the axis resumes holding `angle`;
  else if t - hold_start >= 30 000 000 us -> HALT("glitch hold > 30s");
  else hold_until += 2 000 000 us, print
    `GLITCH [X]: hold extended, vel <vel %.3f>`.
  No spike/runaway detection while in the hold.
RUNAWAY_PAUSE
  when t >= pause_until -> RUNNING, print
    `RUNAWAY [X]: resumed after <ms>ms` (ms = (t - pause_start) // 1000),
    the axis resumes holding `angle`; watchdog disarmed.
HALTED
  permanent (power cycle); nothing is checked or printed.

HALT(reason) on axis X: X -> HALTED, print `HALT [X]: <reason>`. Then in
mode `board_halt` every other axis not yet HALTED -> HALTED too, printing
`HALT [Y]: board halted by [X]`, and that axis is not processed further in
this tick. In mode `isolated` only X halts.

The dump is the line `=FAULT DUMP [X]: vel\\tangle\\tVq` followed by one
line per ring sample, oldest first, `%.3f\\t%.4f\\t%.3f` of (vel, angle, vq).
Counters never reset. Lines are returned in the order printed.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

SPIKE_VEL_RAD_S = 40.0
RUNAWAY_VEL_RAD_S = 15.0
RUNAWAY_TIME_US = 500_000
RUNAWAY_TRAVEL_RAD = 1.0
HOLD_US = 2_000_000
RECOVER_VEL_RAD_S = 3.0
PAUSE_US = 2_000_000
MAX_RUNAWAYS = 3
MAX_SPIKES = 10
MAX_GLITCH_US = 30_000_000
DUMP_LEN = 8
MODES = ("original", "isolated", "board_halt")
OURS_MODES = ("isolated", "board_halt")
AXIS_LABELS = {"el": "E", "az": "A"}


class FaultState(enum.IntEnum):
    RUNNING = 0
    GLITCH_HOLD = 1
    RUNAWAY_PAUSE = 2
    HALTED = 3


@dataclass
class AxisFaults:
    """One axis's fault state and counters (times in integer microseconds)."""

    name: str
    state: FaultState = FaultState.RUNNING
    spikes: int = 0
    runaways: int = 0
    armed: bool = False
    arm_t_us: int = 0
    arm_angle_rad: float = 0.0
    since_us: int = 0  # hold_start / pause_start
    until_us: int = 0  # hold_until / pause_until
    ring: deque = field(default_factory=lambda: deque(maxlen=DUMP_LEN))

    @property
    def label(self) -> str:
        return AXIS_LABELS[self.name]

    @property
    def enabled(self) -> bool:
        return self.state == FaultState.RUNNING


@dataclass
class TickResult:
    """What one tick did: printed lines, states after it, and the axes that
    were re-enabled this tick with the angle (rad) they now hold."""

    lines: list
    states: dict
    resumed: dict
    pause_s: float = 0.0  # original firmware: the whole board blocked this long after the tick


@dataclass
class FaultTrace:
    """`FaultMachine.run` output: per-tick state codes (FaultState values) per axis
    and every printed line with the index of the tick that printed it."""

    el_state: np.ndarray
    az_state: np.ndarray
    lines: list  # (tick index, line)


class FaultMachine:
    """Our firmware's fault machines for both axes, `mode` 'isolated' (only
    the faulted axis halts) or 'board_halt' (tier 3 halts both axes). For
    the original firmware's machine use `make_fault_machine("original")`."""

    pause_s = 0.0  # our firmware never blocks

    def __init__(self, mode: str = "isolated"):
        if mode not in OURS_MODES:
            raise ValueError(f"mode={mode!r}: allowed {', '.join(OURS_MODES)} "
                             "(the original firmware's machine: make_fault_machine('original'))")
        self.mode = mode
        self.el = AxisFaults("el")
        self.az = AxisFaults("az")
        self._t_us: int | None = None

    def axis(self, name: str) -> AxisFaults:
        if name not in AXIS_LABELS:
            raise ValueError(f"axis={name!r}: allowed el, az")
        return self.el if name == "el" else self.az

    @property
    def board_halted(self) -> bool:
        """True when, in mode board_halt, the board has stopped (any axis HALTED)."""
        return self.mode == "board_halt" and FaultState.HALTED in (self.el.state, self.az.state)

    def tick(self, t_s: float, vel_el_rad_s: float, angle_el_rad: float,
             vel_az_rad_s: float, angle_az_rad: float,
             vq_el_v: float = math.nan, vq_az_v: float = math.nan) -> TickResult:
        t_us = int(round(t_s * 1e6))
        if self._t_us is not None and t_us < self._t_us:
            raise ValueError(f"t_s={t_s!r}: before the previous tick")
        self._t_us = t_us
        lines: list[str] = []
        resumed: dict[str, float] = {}
        for ax, vel, ang, vq in ((self.el, vel_el_rad_s, angle_el_rad, vq_el_v),
                                 (self.az, vel_az_rad_s, angle_az_rad, vq_az_v)):
            if ax.state == FaultState.HALTED:
                continue
            ax.ring.append((float(vel), float(ang), float(vq)))
            self._tick_axis(ax, t_us, float(vel), float(ang), lines, resumed)
        return TickResult(lines, {"el": self.el.state, "az": self.az.state}, resumed)

    def run(self, t_s, vel_el_rad_s, angle_el_rad, vel_az_rad_s, angle_az_rad,
            vq_el_v=math.nan, vq_az_v=math.nan) -> FaultTrace:
        """Tick through whole arrays (scalars broadcast)."""
        t = np.asarray(t_s, dtype=float)
        arrs = [np.broadcast_to(np.asarray(x, dtype=float), t.shape)
                for x in (vel_el_rad_s, angle_el_rad, vel_az_rad_s, angle_az_rad, vq_el_v, vq_az_v)]
        es = np.empty(t.size, dtype=np.int8)
        as_ = np.empty(t.size, dtype=np.int8)
        lines = []
        for i in range(t.size):
            r = self.tick(t[i], *(a[i] for a in arrs))
            es[i], as_[i] = r.states["el"], r.states["az"]
            lines.extend((i, ln) for ln in r.lines)
        return FaultTrace(es, as_, lines)

    # -- internals ------------------------------------------------------
    def _dump(self, ax: AxisFaults, lines: list) -> None:
        lines.append(f"=FAULT DUMP [{ax.label}]: vel\tangle\tVq")
        lines.extend(f"{v:.3f}\t{a:.4f}\t{q:.3f}" for v, a, q in ax.ring)

    def _halt(self, ax: AxisFaults, reason: str, lines: list) -> None:
        ax.state = FaultState.HALTED
        ax.armed = False
        lines.append(f"HALT [{ax.label}]: {reason}")
        if self.mode == "board_halt":
            for other in (self.el, self.az):
                if other is not ax and other.state != FaultState.HALTED:
                    other.state = FaultState.HALTED
                    other.armed = False
                    lines.append(f"HALT [{other.label}]: board halted by [{ax.label}]")

    def _tick_axis(self, ax: AxisFaults, t: int, vel: float, ang: float,
                   lines: list, resumed: dict) -> None:
        av = abs(vel)
        if ax.state == FaultState.RUNNING:
            if av > SPIKE_VEL_RAD_S:
                ax.spikes += 1
                lines.append(f"SPIKE [{ax.label}] #{ax.spikes}")
                self._dump(ax, lines)
                ax.armed = False
                if ax.spikes > MAX_SPIKES:
                    self._halt(ax, f"spikes > {MAX_SPIKES}", lines)
                else:
                    ax.state = FaultState.GLITCH_HOLD
                    ax.since_us, ax.until_us = t, t + HOLD_US
            elif av > RUNAWAY_VEL_RAD_S:
                if not ax.armed:
                    ax.armed, ax.arm_t_us, ax.arm_angle_rad = True, t, ang
                elif (t - ax.arm_t_us >= RUNAWAY_TIME_US
                      and abs(ang - ax.arm_angle_rad) > RUNAWAY_TRAVEL_RAD):
                    ax.runaways += 1
                    lines.append(f"RUNAWAY [{ax.label}] #{ax.runaways}")
                    self._dump(ax, lines)
                    ax.armed = False
                    if ax.runaways > MAX_RUNAWAYS:
                        self._halt(ax, f"runaways > {MAX_RUNAWAYS}", lines)
                    else:
                        ax.state = FaultState.RUNAWAY_PAUSE
                        ax.since_us, ax.until_us = t, t + PAUSE_US
            else:
                ax.armed = False
        elif ax.state == FaultState.GLITCH_HOLD:
            if t >= ax.until_us:
                if av < RECOVER_VEL_RAD_S:
                    ax.state = FaultState.RUNNING
                    lines.append(f"GLITCH [{ax.label}]: recovered after {(t - ax.since_us) // 1000}ms")
                    resumed[ax.name] = ang
                elif t - ax.since_us >= MAX_GLITCH_US:
                    self._halt(ax, "glitch hold > 30s", lines)
                else:
                    ax.until_us += HOLD_US
                    lines.append(f"GLITCH [{ax.label}]: hold extended, vel {vel:.3f}")
        elif ax.state == FaultState.RUNAWAY_PAUSE:
            if t >= ax.until_us:
                ax.state = FaultState.RUNNING
                ax.armed = False
                lines.append(f"RUNAWAY [{ax.label}]: resumed after {(t - ax.since_us) // 1000}ms")
                resumed[ax.name] = ang


# -- the original gimbal firmware ---------------------------------------------

ORIGINAL_SPEC = """
SPEC (original)
---------------
What the original gimbal controller's fault logic does (its runFaultLogic,
called per axis, elevation `E` then azimuth `A`, once per control tick after
the command parser). Times are its millis(): now_ms = t_us // 1000.

Per axis: spikes, glitches, runaways (separate counters, never reset),
`tracking` (runaway watchdog running), start_angle, last_safe_ms, and in a
glitch hold hold_start_ms, total_start_ms, extensions. A ring of the last 8
samples (vel, angle, vq), zero-filled at boot, is written on every tick the
axis is not in a glitch hold.

GLITCH_HOLD (motor disabled; checked before anything else, no sample taken):
  if now - total_start >= 30 000: print
    `GLITCH [X]: no recovery in 30s, vel=<vel> — physical sensor fault suspected. Halted.`
    and the whole board stops (HALT);
  elif now - hold_start >= 2 000: if |vel| < 3.0: the axis re-enables
    holding its current angle, last_safe = now, print
    `GLITCH [X]: recovered after <now - total_start>ms, <extensions> extensions`;
    else extensions += 1, hold_start = now, print
    `GLITCH [X]: extending hold #<extensions> vel=<vel> total=<now - total_start>ms`.
RUNNING: take the sample, then
  1. |vel| > 40: print the dump, spikes += 1, print `SPIKE [X] #<spikes>`;
     spikes > 10: print `SPIKE [X]: too many, halted — check SPI wiring/EMI`, HALT;
     else enter the glitch hold (hold_start = total_start = last_safe = now,
     extensions = 0, watchdog off).
  2. else |vel| > 15: if not tracking: start_angle = angle, tracking. Then if
     now - last_safe > 500 (last_safe: the last tick at or below 15 rad/s):
     travel = |angle - start_angle|;
       travel < 1.0 (tier-2 glitch): print the dump, glitches += 1, print
         `GLITCH [X] #<glitches> travel=<travel>`; glitches > 10: print
         `GLITCH [X]: too many, halted — check SPI wiring/EMI`, HALT; else
         enter the glitch hold;
       else (runaway): motor off, print the dump, runaways += 1, print
         `RUNAWAY [X] #<runaways>`; runaways > 3: print `RUNAWAY [X]: halted`,
         HALT; else print `RUNAWAY [X]: recovering` and the whole board
         blocks for 2 000 ms (delay(2000): no control of either axis, no
         command parsing, no feedback); then the axis re-enables holding the
         angle it had at the runaway tick (read before the pause),
         last_safe = now + 2 000, watchdog off. The other axis, if processed
         after it in the same tick, sees the clock 2 s later.
  3. else: last_safe = now, watchdog off.
HALT: the board stops for good (while(1)): both axes HALTED, nothing more is
  printed or checked, no more feedback.

The dump: `=FAULT DUMP [X]: vel\\tangle\\tVq`, the 8 ring samples oldest first
(zeros where the ring was never written), `=END DUMP`. Every number printed
(dump values, vel=, travel=) is Arduino Print's float with 2 decimals
(`arduino_float`). No start-up text at all.
"""

ORIGINAL_PAUSE_MS = 2000
ORIGINAL_RUNAWAY_MS = 500
ORIGINAL_HOLD_MS = 2000
ORIGINAL_HALT_MS = 30_000
MAX_GLITCHES = 10


def arduino_float(x: float, digits: int = 2) -> str:
    """A float as Arduino's (Teensy's) Print::printFloat writes it: 'nan',
    'inf', 'ovf' beyond +-4294967040, a '-' for any negative value (so -0.001
    prints '-0.00'), rounding by adding 0.5e-digits in double, then truncating."""
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf"
    if x > 4294967040.0 or x < -4294967040.0:
        return "ovf"
    sign = ""
    if x < 0.0:
        sign, x = "-", -x
    rounding = 0.5
    for _ in range(digits):
        rounding *= 0.1
    x += rounding
    int_part = int(x)
    rem = x - int_part
    out = [sign, str(int_part)]
    if digits > 0:
        out.append(".")
        for _ in range(digits):
            rem *= 10.0
            d = int(rem)
            out.append(chr(48 + d))
            rem -= d
    return "".join(out)


@dataclass
class OriginalAxis:
    """One axis of the original firmware's fault logic (times in ms)."""

    name: str
    state: FaultState = FaultState.RUNNING
    spikes: int = 0
    glitches: int = 0
    runaways: int = 0
    tracking: bool = False
    start_angle_rad: float = 0.0
    last_safe_ms: int = 0
    hold_start_ms: int = 0
    total_start_ms: int = 0
    extensions: int = 0
    ring: list = field(default_factory=lambda: [(0.0, 0.0, 0.0)] * DUMP_LEN)
    head: int = 0

    @property
    def label(self) -> str:
        return AXIS_LABELS[self.name]

    @property
    def enabled(self) -> bool:
        return self.state == FaultState.RUNNING

    @property
    def armed(self) -> bool:
        return self.tracking


class OriginalFaultMachine:
    """The original gimbal firmware's fault logic for both axes (mode
    'original'); semantics: ORIGINAL_SPEC. `tick` returns a TickResult whose
    `pause_s` is 2.0 when the board blocked after this tick (the caller must
    not tick again, read commands or send feedback until then) and whose
    `resumed` maps an axis re-enabled this tick to the angle it now holds."""

    mode = "original"
    __doc__ = (__doc__ or "") + ORIGINAL_SPEC

    def __init__(self):
        self.el = OriginalAxis("el")
        self.az = OriginalAxis("az")
        self.halted = False
        self._t_us: int | None = None
        self._started = False

    def axis(self, name: str) -> OriginalAxis:
        if name not in AXIS_LABELS:
            raise ValueError(f"axis={name!r}: allowed el, az")
        return self.el if name == "el" else self.az

    @property
    def board_halted(self) -> bool:
        return self.halted

    def tick(self, t_s: float, vel_el_rad_s: float, angle_el_rad: float,
             vel_az_rad_s: float, angle_az_rad: float,
             vq_el_v: float = math.nan, vq_az_v: float = math.nan) -> TickResult:
        t_us = int(round(t_s * 1e6))
        if self._t_us is not None and t_us < self._t_us:
            raise ValueError(f"t_s={t_s!r}: before the previous tick")
        self._t_us = t_us
        now = t_us // 1000
        if not self._started:  # setup() seeds last_safe_time = millis()
            self._started = True
            self.el.last_safe_ms = self.az.last_safe_ms = now
        lines: list[str] = []
        resumed: dict[str, float] = {}
        pause_ms = 0
        if not self.halted:
            for ax, vel, ang, vq in ((self.el, vel_el_rad_s, angle_el_rad, vq_el_v),
                                     (self.az, vel_az_rad_s, angle_az_rad, vq_az_v)):
                p = self._tick_axis(ax, now + pause_ms, float(vel), float(ang), float(vq),
                                    lines, resumed)
                pause_ms += p
                if self.halted:
                    break
        if pause_ms:
            self._t_us = t_us + pause_ms * 1000
        return TickResult(lines, {"el": self.el.state, "az": self.az.state}, resumed,
                          pause_ms / 1000.0)

    def run(self, t_s, vel_el_rad_s, angle_el_rad, vel_az_rad_s, angle_az_rad,
            vq_el_v=math.nan, vq_az_v=math.nan) -> FaultTrace:
        """Tick through whole arrays (scalars broadcast); ticks that fall inside
        a blocking pause are skipped (the board was not running), their states
        recorded as RUNAWAY_PAUSE for the paused axis."""
        t = np.asarray(t_s, dtype=float)
        arrs = [np.broadcast_to(np.asarray(x, dtype=float), t.shape)
                for x in (vel_el_rad_s, angle_el_rad, vel_az_rad_s, angle_az_rad, vq_el_v, vq_az_v)]
        es = np.empty(t.size, dtype=np.int8)
        as_ = np.empty(t.size, dtype=np.int8)
        lines = []
        busy_until_us = -1
        paused = {"el": False, "az": False}
        for i in range(t.size):
            if int(round(t[i] * 1e6)) < busy_until_us:
                es[i] = FaultState.RUNAWAY_PAUSE if paused["el"] else self.el.state
                as_[i] = FaultState.RUNAWAY_PAUSE if paused["az"] else self.az.state
                continue
            r = self.tick(t[i], *(a[i] for a in arrs))
            if r.pause_s:
                busy_until_us = self._t_us
                paused = {n: any(ln.startswith(f"RUNAWAY [{AXIS_LABELS[n]}]: recovering")
                                 for ln in r.lines) for n in paused}
            es[i], as_[i] = r.states["el"], r.states["az"]
            lines.extend((i, ln) for ln in r.lines)
        return FaultTrace(es, as_, lines)

    # -- internals ------------------------------------------------------
    def _dump(self, ax: OriginalAxis, lines: list) -> None:
        lines.append(f"=FAULT DUMP [{ax.label}]: vel\tangle\tVq")
        for k in range(DUMP_LEN):
            v, a, q = ax.ring[(ax.head + k) % DUMP_LEN]
            lines.append(f"{arduino_float(v)}\t{arduino_float(a)}\t{arduino_float(q)}")
        lines.append("=END DUMP")

    def _halt(self, lines: list, text: str) -> None:
        lines.append(text)
        self.halted = True
        for ax in (self.el, self.az):
            ax.state = FaultState.HALTED
            ax.tracking = False

    @staticmethod
    def _enter_hold(ax: OriginalAxis, now: int) -> None:
        ax.state = FaultState.GLITCH_HOLD
        ax.hold_start_ms = ax.total_start_ms = ax.last_safe_ms = now
        ax.extensions = 0
        ax.tracking = False

    def _tick_axis(self, ax: OriginalAxis, now: int, vel: float, ang: float, vq: float,
                   lines: list, resumed: dict) -> int:
        """One runFaultLogic call; returns the ms the board then blocked."""
        x = ax.label
        av = abs(vel)
        if ax.state == FaultState.GLITCH_HOLD:
            if now - ax.total_start_ms >= ORIGINAL_HALT_MS:
                self._halt(lines, f"GLITCH [{x}]: no recovery in {ORIGINAL_HALT_MS // 1000}s, "
                                  f"vel={arduino_float(vel)} \u2014 physical sensor fault suspected. Halted.")
            elif now - ax.hold_start_ms >= ORIGINAL_HOLD_MS:
                if av < RECOVER_VEL_RAD_S:
                    ax.state = FaultState.RUNNING
                    ax.last_safe_ms = now
                    resumed[ax.name] = ang
                    lines.append(f"GLITCH [{x}]: recovered after {now - ax.total_start_ms}ms, "
                                 f"{ax.extensions} extensions")
                else:
                    ax.extensions = (ax.extensions + 1) & 0xFF
                    ax.hold_start_ms = now
                    lines.append(f"GLITCH [{x}]: extending hold #{ax.extensions} "
                                 f"vel={arduino_float(vel)} total={now - ax.total_start_ms}ms")
            return 0
        ax.ring[ax.head] = (vel, ang, vq)
        ax.head = (ax.head + 1) % DUMP_LEN
        if av > SPIKE_VEL_RAD_S:
            self._dump(ax, lines)
            ax.spikes = min(ax.spikes + 1, 255)
            lines.append(f"SPIKE [{x}] #{ax.spikes}")
            if ax.spikes > MAX_SPIKES:
                self._halt(lines, f"SPIKE [{x}]: too many, halted \u2014 check SPI wiring/EMI")
            else:
                self._enter_hold(ax, now)
            return 0
        if av > RUNAWAY_VEL_RAD_S:
            if not ax.tracking:
                ax.start_angle_rad = ang
                ax.tracking = True
            if now - ax.last_safe_ms > ORIGINAL_RUNAWAY_MS:
                travel = abs(ang - ax.start_angle_rad)
                if travel < RUNAWAY_TRAVEL_RAD:
                    self._dump(ax, lines)
                    ax.glitches = min(ax.glitches + 1, 255)
                    lines.append(f"GLITCH [{x}] #{ax.glitches} travel={arduino_float(travel)}")
                    if ax.glitches > MAX_GLITCHES:
                        self._halt(lines, f"GLITCH [{x}]: too many, halted \u2014 check SPI wiring/EMI")
                    else:
                        self._enter_hold(ax, now)
                    return 0
                self._dump(ax, lines)
                ax.runaways = min(ax.runaways + 1, 255)
                lines.append(f"RUNAWAY [{x}] #{ax.runaways}")
                if ax.runaways > MAX_RUNAWAYS:
                    self._halt(lines, f"RUNAWAY [{x}]: halted")
                    return 0
                lines.append(f"RUNAWAY [{x}]: recovering")
                ax.last_safe_ms = now + ORIGINAL_PAUSE_MS
                ax.tracking = False
                resumed[ax.name] = ang  # the angle read before the pause
                return ORIGINAL_PAUSE_MS
            return 0
        ax.last_safe_ms = now
        ax.tracking = False
        return 0


def make_fault_machine(mode: str = "isolated"):
    """The fault machine of `mode` (MODES): our firmware's FaultMachine for
    'isolated' / 'board_halt', the original's OriginalFaultMachine for 'original'."""
    if mode == "original":
        return OriginalFaultMachine()
    return FaultMachine(mode)
