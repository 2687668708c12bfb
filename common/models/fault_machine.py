"""The gimbal firmware's per-axis three-tier fault state machine (pure core).

This file is the reference for the C++ re-implementation (firmware/lib);
the two are compared on the same velocity/angle traces, so the semantics
below are exact.

SPEC
----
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
mode `original` (today's firmware: while(1) stops the board) every other
axis not yet HALTED -> HALTED too, printing `HALT [Y]: board halted by [X]`,
and that axis is not processed further in this tick. In mode `isolated`
only X halts.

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
MODES = ("original", "isolated")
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


@dataclass
class FaultTrace:
    """`FaultMachine.run` output: per-tick state codes (FaultState values) per axis
    and every printed line with the index of the tick that printed it."""

    el_state: np.ndarray
    az_state: np.ndarray
    lines: list  # (tick index, line)


class FaultMachine:
    """Both axes' fault machines, `mode` 'original' (tier 3 halts both axes)
    or 'isolated' (only the faulted axis halts)."""

    def __init__(self, mode: str = "original"):
        if mode not in MODES:
            raise ValueError(f"mode={mode!r}: allowed {', '.join(MODES)}")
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
        """True when, in mode original, the board has stopped (any axis HALTED)."""
        return self.mode == "original" and FaultState.HALTED in (self.el.state, self.az.state)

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
        if self.mode == "original":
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
