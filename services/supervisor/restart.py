"""The restart policy of `tracker up` (pure core): when a child that exited
is restarted, after what delay, and when it is marked failed.
"""

from __future__ import annotations

import signal
from collections import deque
from dataclasses import dataclass

from services.supervisor.profile import (
    RESTART_MODES,
    RestartPolicy,
)


@dataclass(frozen=True)
class Decision:
    action: str         # "restart" | "fail" | "done" | "stopped"
    delay_s: float = 0.0
    reason: str = ""


def describe_exit(rc: int | None) -> str:
    if rc is None:
        return "still running"
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    if rc == 2:
        return "exit 2 (configuration error)"
    return f"exit {rc}"


class RestartTracker:
    """One supervised process's lifecycle and restart decisions, given
    explicit times (seconds on any monotonic clock).

    states: pending (never started) -> running -> backoff (restart at
    `next_start_s`) -> running ...; failed (too many crashes within the
    window: not restarted); exited (restart mode allows no restart);
    stopped (the supervisor is shutting down).
    """

    def __init__(self, name: str, policy: RestartPolicy, restart: str = "always"):
        if restart not in RESTART_MODES:
            raise ValueError(f"restart={restart!r}: allowed {', '.join(RESTART_MODES)}")
        self.name = name
        self.policy = policy
        self.restart = restart
        self.state = "pending"
        self.starts = 0
        self.consecutive = 0
        self.crash_times: deque[float] = deque()
        self.last_exit: int | None = None
        self.started_at_s: float | None = None
        self.next_start_s: float | None = None
        self.reason = ""

    @property
    def restarts(self) -> int:
        return max(self.starts - 1, 0)

    def started(self, t_s: float) -> None:
        self.state = "running"
        self.starts += 1
        self.started_at_s = t_s
        self.next_start_s = None

    def recent_crashes(self, t_s: float) -> int:
        w = self.policy.crash_window_s
        while self.crash_times and self.crash_times[0] <= t_s - w:
            self.crash_times.popleft()
        return len(self.crash_times)

    def exited(self, t_s: float, rc: int | None) -> Decision:
        """The process ended with return code `rc` at `t_s`: what next."""
        self.last_exit = rc
        ran_s = t_s - (self.started_at_s if self.started_at_s is not None else t_s)
        if self.state == "stopped":
            return Decision("stopped", reason=f"{describe_exit(rc)} while stopping")
        if self.restart == "never" or (self.restart == "on-failure" and rc == 0):
            self.state = "exited"
            self.reason = f"{describe_exit(rc)}; restart={self.restart}: not restarted"
            return Decision("done", reason=self.reason)
        if ran_s >= self.policy.stable_after_s:
            self.consecutive = 0
        self.consecutive += 1
        self.crash_times.append(t_s)
        n = self.recent_crashes(t_s)
        if n >= self.policy.max_crashes:
            self.state = "failed"
            self.next_start_s = None
            self.reason = (f"{n} crashes within {self.policy.crash_window_s:g} s, last "
                           f"{describe_exit(rc)}: marked failed, not restarted")
            return Decision("fail", reason=self.reason)
        delay = self.policy.delay_s(self.consecutive)
        self.state = "backoff"
        self.next_start_s = t_s + delay
        self.reason = (f"{describe_exit(rc)} after {ran_s:.1f} s; restart in {delay:.2f} s "
                       f"(crash {n} of {self.policy.max_crashes} allowed in "
                       f"{self.policy.crash_window_s:g} s)")
        return Decision("restart", delay, self.reason)

    def due(self, t_s: float) -> bool:
        """True when a start is due: first start, or a backoff that has run out."""
        if self.state == "pending":
            return True
        return self.state == "backoff" and self.next_start_s is not None and t_s >= self.next_start_s

    def request_restart(self, t_s: float) -> None:
        """An operator asked for a restart (e.g. after fixing a failed service's
        config): the crash history is forgotten and a start is due now."""
        self.crash_times.clear()
        self.consecutive = 0
        if self.state in ("failed", "exited", "backoff", "pending"):
            self.state = "backoff"
            self.next_start_s = t_s

    def stopping(self) -> None:
        self.state = "stopped"
        self.next_start_s = None
