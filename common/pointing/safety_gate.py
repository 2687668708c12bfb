"""The gimbal safety gate: the last software check before the serial port (pure core).

Angles are shaft radians (after the mount model, azimuth unwrapped), times
float seconds on the gimbal service's clock. Inputs: setpoints
(`on_setpoint`), measured shaft angles from the controller's feedback
(`on_feedback`), arm/disarm. Output: at most one `Command` per `tick`.

States (``gate.state``, with ``gate.reason`` saying why):
  ``disarmed``   nothing is emitted (nothing that could move the gimbal);
  ``waiting``    armed, but no fresh feedback to start from or no setpoint yet;
                 nothing is emitted;
  ``soft_start`` ramping from the *measured* position towards the setpoint,
                 the slew limit rising linearly from 10 % to 100 % over
                 soft_start_s (entered on arm and when setpoints resume
                 after a hold);
  ``following``  the command follows the latest accepted setpoint, each axis
                 rate-limited to its slew limit;
  ``holding``    dead-man: no accepted setpoint for more than dead_man_s; the
                 last *commanded* position is repeated (``hold=True``,
                 ``source=None``: not derived from any setpoint).

Refusals: a setpoint with a non-finite angle or outside `TravelLimits` is
refused with a reason (``on_setpoint`` returns it; ``gate.last_refusal``,
an event); it neither moves the target nor feeds the dead-man timer, so a
stream of bad setpoints ends in a hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from common.params import declared, param
from common.pointing.mount import TravelLimits

SOFT_START_MIN_FRACTION = 0.1


@declared
@dataclass(frozen=True)
class SafetyParams:
    """Configuration of `SafetyGate`: each field declared with its range and unit (start_armed is not live)."""

    slew_el_rad_s: float = param(2.0, 0.01, 10.0, "rad/s", "elevation slew rate limit", live=True)
    slew_az_rad_s: float = param(3.0, 0.01, 15.0, "rad/s", "azimuth slew rate limit", live=True)
    dead_man_s: float = param(0.25, 0.02, 5.0, "s",
        "no accepted setpoint for this long -> hold", live=True)
    soft_start_s: float = param(1.0, 0.0, 30.0, "s",
        "soft-start duration (slew limit ramps 10 % -> 100 %)", live=True)
    feedback_timeout_s: float = param(0.5, 0.005, 10.0, "s",
        "feedback older than this is not a position to start from", live=True)
    max_tick_dt_s: float = param(0.05, 0.001, 1.0, "s",
        "longest interval one tick may slew over", live=True)
    start_armed: bool = param(False, 0, 1, "", "armed at start-up", "bool")


@dataclass(frozen=True, slots=True)
class Command:
    """One command for the port: shaft angles, rad.

    state: the gate state it was produced in; hold: a repeat of the last
    commanded position (dead-man); limited: slew-limited this tick; source:
    the setpoint object it was derived from (None for a hold)."""

    t_s: float
    el_rad: float
    az_rad: float
    state: str
    hold: bool
    limited: bool
    source: Any


class _CommandBuilder:
    """A Command built with plain slot stores, then made the frozen class (it
    *is* a Command), as common/pointing/law.py builds its records: the gate
    makes one on every tick. Positional, in field order."""

    __slots__ = Command.__slots__

    def __init__(self, t_s, el_rad, az_rad, state, hold, limited, source):
        self.t_s = t_s
        self.el_rad = el_rad
        self.az_rad = az_rad
        self.state = state
        self.hold = hold
        self.limited = limited
        self.source = source
        self.__class__ = Command


@dataclass(frozen=True, slots=True)
class GateEvent:
    """A state change or refusal. kind: "state" | "refused"."""

    t_s: float
    kind: str
    state: str
    reason: str


class SafetyGate:
    """See the module docstring. Typical loop::

        gate.on_feedback(t, el, az)          # on each feedback frame
        gate.on_setpoint(t, sp)              # on each setpoint (sp.el_shaft_rad, sp.az_shaft_rad)
        cmd = gate.tick(t)                   # each new setpoint and >= 200 Hz
        if cmd: write E/A lines
        for ev in gate.drain_events(): publish
    """

    def __init__(self, params: SafetyParams | None = None, limits: TravelLimits | None = None):
        self.params = params or SafetyParams()
        self.limits = limits or TravelLimits()
        self.armed = bool(self.params.start_armed)
        self.state = "waiting" if self.armed else "disarmed"
        self._reason = "armed at start: waiting for feedback" if self.armed else "disarmed"
        self.last_refusal = ""
        self.refusals = 0
        self._events: list = []
        self._fb = None          # (t, el, az)
        self._sp = None          # latest accepted setpoint object
        self._sp_pos = None      # its (el, az)
        self._t_sp = -math.inf   # when it was accepted
        self._cmd = None         # last commanded (el, az)
        self._t_tick = None
        self._t_soft = 0.0

    @property
    def reason(self) -> str:
        """Why the gate is in its state, and the latest refusal if the newest
        setpoint offered was refused (e.g. 'dead-man: no setpoint for 0.31 s',
        'refused: az 7.1 rad outside travel -4.71..4.71')."""
        parts = [r for r in (self._reason, self.last_refusal) if r]
        return "; ".join(parts)

    # -- configuration -----------------------------------------------------
    def set_params(self, params: SafetyParams) -> None:
        self.params = params

    def set_limits(self, limits: TravelLimits) -> None:
        self.limits = limits

    def drain_events(self) -> list:
        ev, self._events = self._events, []
        return ev

    # -- inputs ------------------------------------------------------------------
    def arm(self, t_s: float) -> None:
        """Arm: the next commands soft-start from the measured position."""
        if not self.armed:
            self.armed = True
            self._set(t_s, "waiting", "armed: waiting for feedback and a setpoint")

    def disarm(self, t_s: float) -> None:
        """Disarm: nothing is emitted until armed again."""
        self.armed = False
        self._set(t_s, "disarmed", "disarmed")

    def on_feedback(self, t_s: float, el_rad: float, az_rad: float) -> None:
        """Measured shaft angles (non-finite readings are ignored)."""
        if math.isfinite(el_rad) and math.isfinite(az_rad):
            self._fb = (t_s, el_rad, az_rad)

    def on_setpoint(self, t_s: float, sp: Any) -> tuple:
        """Offer a setpoint (any object with el_shaft_rad, az_shaft_rad).

        Returns (accepted, reason); reason is '' when accepted."""
        try:
            el = float(sp.el_shaft_rad)
            az = float(sp.az_shaft_rad)
        except (AttributeError, TypeError, ValueError):
            return self._refuse(t_s, f"not a setpoint: {type(sp).__name__}")
        why = self.limits.violation(el, az)
        if why:
            return self._refuse(t_s, why)
        self._sp = sp
        self._sp_pos = (el, az)
        self._t_sp = t_s
        if self.last_refusal:
            self.last_refusal = ""
        return True, ""

    # -- output ------------------------------------------------------------------
    def tick(self, t_s: float) -> Command | None:
        p = self.params
        dt = 0.0 if self._t_tick is None else t_s - self._t_tick
        self._t_tick = t_s
        dt = min(max(dt, 0.0), p.max_tick_dt_s)
        if not self.armed:
            return None
        sp_age = t_s - self._t_sp
        fresh = self._sp_pos is not None and sp_age <= p.dead_man_s
        st = self.state
        if not fresh:
            if self._cmd is None:
                self._set(t_s, "waiting", "armed: no setpoint yet" if self._sp_pos is None
                          else f"dead-man: no setpoint for {sp_age:.2f} s, nothing commanded yet")
                return None
            if st != "holding":
                self._set(t_s, "holding", f"dead-man: no setpoint for {sp_age:.2f} s")
            else:
                self._reason = f"dead-man: no setpoint for {sp_age:.2f} s"
            el, az = self._cmd
            return _CommandBuilder(t_s, el, az, "holding", True, False, None)
        # a fresh setpoint: start (soft) if not already following
        if st in ("waiting", "holding", "disarmed"):
            start = self._start_position(t_s)
            if start is None:
                self._set(t_s, "waiting", "armed: waiting for gimbal feedback")
                return None
            self._cmd = start
            self._t_soft = t_s
            self._set(t_s, "soft_start", "soft start from the measured position")
            dt = 0.0
            st = "soft_start"
        frac = 1.0
        if st == "soft_start":
            if p.soft_start_s > 0.0:
                frac = (t_s - self._t_soft) / p.soft_start_s
            if frac >= 1.0:
                frac = 1.0
                self._set(t_s, "following", "")
                st = "following"
            elif frac < SOFT_START_MIN_FRACTION:
                frac = SOFT_START_MIN_FRACTION
        tel, taz = self._sp_pos
        cel, caz = self._cmd
        lim = self.limits
        tel = lim.clamp_el(tel)   # limits may have changed since acceptance
        taz = lim.clamp_az(taz)
        mel = p.slew_el_rad_s * frac * dt
        maz = p.slew_az_rad_s * frac * dt
        limited = False
        de = tel - cel
        if de > mel:
            de, limited = mel, True
        elif de < -mel:
            de, limited = -mel, True
        da = taz - caz
        if da > maz:
            da, limited = maz, True
        elif da < -maz:
            da, limited = -maz, True
        el = lim.clamp_el(cel + de)
        az = lim.clamp_az(caz + da)
        self._cmd = (el, az)
        return _CommandBuilder(t_s, el, az, st, False, limited, self._sp)

    # -- internals -------------------------------------------------------------
    def _start_position(self, t_s: float):
        fb = self._fb
        if fb is not None and t_s - fb[0] <= self.params.feedback_timeout_s:
            return (self.limits.clamp_el(fb[1]), self.limits.clamp_az(fb[2]))
        if self.state == "holding" and self._cmd is not None:
            return self._cmd
        return None

    def _set(self, t_s: float, state: str, reason: str) -> None:
        changed = state != self.state
        self.state = state
        self._reason = reason
        if changed:
            self._events.append(GateEvent(t_s, "state", state, reason))

    def _refuse(self, t_s: float, why: str) -> tuple:
        self.refusals += 1
        self.last_refusal = f"refused: {why}"
        self._events.append(GateEvent(t_s, "refused", self.state, self.last_refusal))
        return False, self.last_refusal
