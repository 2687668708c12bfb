"""The span of an azimuth unwind, made visible (pure core).

The pointing law marks an unwind (note "az_unwind") only on the tick its
azimuth target jumps by one turn because the nearest equivalent angle lies
outside travel; its filtered output then takes seconds to get there, at
rates far above any target's (3.4 rad/s seen in the circle scenario), and
the camera is off target meanwhile. `UnwindWatch.apply` keeps the note on
every setpoint from that jump until the output has caught up with the
target (within done_rad) or the law stops following (a hold), and puts the
reason in the setpoint's `reason`; it counts the unwinds and the time spent
in them.
"""

from __future__ import annotations

from dataclasses import replace

UNWIND_NOTE = "az_unwind"
UNWIND_DONE_RAD = 0.05


class UnwindWatch:
    """Feed every law setpoint through `apply(sp, t_s)`. `active`, `reason`,
    `count`, `total_s(t_s)` (time spent unwinding, the current one included)."""

    def __init__(self, done_rad: float = UNWIND_DONE_RAD):
        if not done_rad > 0.0:
            raise ValueError(f"done_rad={done_rad!r}: must be > 0 rad")
        self.done_rad = done_rad
        self.active = False
        self.reason = ""
        self.count = 0
        self.t_start_s = 0.0
        self._done_s = 0.0
        self.last_duration_s = 0.0
        self._events: list[str] = []

    def total_s(self, t_s: float) -> float:
        return self._done_s + (t_s - self.t_start_s if self.active else 0.0)

    def drain_events(self) -> list[str]:
        """Operator lines since the last call (an unwind started / ended)."""
        ev, self._events = self._events, []
        return ev

    def apply(self, sp, t_s: float):
        if sp is None:
            return None
        if UNWIND_NOTE in sp.notes and not sp.holding:
            start = sp.az_shaft_rad
            target = sp.target_az_shaft_rad
            self.reason = (f"unwinding azimuth {start:.2f} -> {target:.2f} rad: the target's nearest "
                           "equivalent angle is outside travel, one turn back")
            if not self.active:
                self.active = True
                self.count += 1
                self.t_start_s = t_s
                self._events.append(self.reason)
        elif not self.active:
            return sp
        if sp.holding or abs(sp.az_shaft_rad - sp.target_az_shaft_rad) < self.done_rad:
            self.active = False
            self.last_duration_s = t_s - self.t_start_s
            self._done_s += self.last_duration_s
            self._events.append(f"azimuth unwind {'interrupted (' + sp.mode + ')' if sp.holding else 'done'} "
                                f"after {self.last_duration_s:.1f} s")
            self.reason = ""
            return sp
        notes = sp.notes if UNWIND_NOTE in sp.notes else sp.notes + (UNWIND_NOTE,)
        return replace(sp, notes=notes, reason=self.reason)
