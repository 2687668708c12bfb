"""Freshness of the topics a service subscribes to (pure: the caller passes
the time).

The registry (common/topics.py) says, per topic, the nominal publish rate
(`Topic.rate_hz`) and the longest interval a healthy publisher keeps
(`Topic.max_interval_s`). A `FreshnessMonitor` holds, per subscribed topic,
when the last message arrived and how fast they arrive, and answers from
the registry whether the topic is alive:

    fresh = FreshnessMonitor([T.TRACK_STATE, T.GIMBAL_FEEDBACK])
    fresh.seen(T.TRACK_STATE, t_now_s)          # in the subscriber callback
    fresh.alive(T.TRACK_STATE, t_now_s)         # age <= max_interval_s
    fresh.report(status, t_now_s)               # status info + a problem per dead topic

`seen` is a few float operations (called at 200 Hz on the bus thread);
nothing is allocated per message. The rate is the message count over the
last completed window of `window_s` (default 2 s), so a stopped publisher's
rate falls to 0 once it has been silent for a whole window. A topic never seen is reported as
"waiting" (not a problem until `grace_s` after the monitor started: a
service may start before its publishers); an event topic (max_interval_s 0)
has no liveness, only a rate and an age.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

from common.topics import Topic


class _Entry:
    __slots__ = ("topic", "t_last", "count", "n_win", "t_win", "rate_hz")

    def __init__(self, topic: Topic):
        self.topic = topic
        self.t_last = math.nan   # arrival time of the last message, the caller's clock (s)
        self.count = 0           # messages in all
        self.n_win = 0           # messages in the current window
        self.t_win = math.nan    # start of the current window
        self.rate_hz = 0.0       # measured over the last completed window


class FreshnessMonitor:
    """Alive, rate and age per subscribed topic, judged by the registry."""

    def __init__(self, topics: Iterable[Topic], *, window_s: float = 2.0, grace_s: float = 5.0,
                 t_start_s: float = math.nan, problem_after_s: float = 1.0):
        if not window_s > 0.0:
            raise ValueError(f"window_s={window_s!r}: must be > 0")
        self.window_s = window_s
        self.grace_s = grace_s
        self.t_start_s = t_start_s
        self.problem_after_s = problem_after_s
        self._entries: dict[str, _Entry] = {t.name: _Entry(t) for t in topics}

    @property
    def topics(self) -> list[Topic]:
        return [e.topic for e in self._entries.values()]

    def _entry(self, topic: Topic | str) -> _Entry:
        name = topic if isinstance(topic, str) else topic.name
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"topic {name!r} is not monitored; monitored: "
                           f"{', '.join(self._entries)}") from None

    def seen(self, topic: Topic | str, t_s: float) -> None:
        """A message of `topic` arrived at `t_s` (seconds, the caller's clock)."""
        e = self._entry(topic)
        e.t_last = t_s
        e.count += 1
        if e.t_win != e.t_win:   # first message: the first window starts
            e.t_win = t_s
        elif t_s - e.t_win >= self.window_s:
            self._roll(e, t_s)
        e.n_win += 1

    def _roll(self, e: _Entry, t_s: float) -> None:
        span = t_s - e.t_win
        e.rate_hz = e.n_win / span if span > 0 else 0.0
        e.n_win = 0
        e.t_win = t_s

    def age_s(self, topic: Topic | str, t_s: float) -> float:
        """Seconds since the last message (NaN: none yet)."""
        e = self._entry(topic)
        return t_s - e.t_last

    def alive(self, topic: Topic | str, t_s: float) -> bool:
        """A message arrived within the registry's max_interval_s (event topics:
        any message yet)."""
        e = self._entry(topic)
        if e.t_last != e.t_last:
            return False
        lim = e.topic.max_interval_s
        return lim <= 0.0 or t_s - e.t_last <= lim

    def rate_hz(self, topic: Topic | str, t_s: float) -> float:
        """Messages a second over the last completed window (0 once the
        publisher has stopped for a whole window)."""
        e = self._entry(topic)
        if e.t_win == e.t_win and t_s - e.t_win >= self.window_s:
            self._roll(e, t_s)
            if t_s - e.t_last >= self.window_s:   # silent for a whole window
                e.rate_hz = 0.0
        return e.rate_hz

    def summary(self, t_s: float) -> dict[str, dict[str, Any]]:
        """Per topic: alive, rate_hz, age_s, count, nominal_rate_hz, max_interval_s."""
        out = {}
        for name, e in self._entries.items():
            age = self.age_s(name, t_s)
            out[name] = {"alive": self.alive(name, t_s), "rate_hz": self.rate_hz(name, t_s),
                         "age_s": age, "count": e.count, "nominal_rate_hz": e.topic.rate_hz,
                         "max_interval_s": e.topic.max_interval_s}
        return out

    def dead(self, t_s: float) -> list[str]:
        """Periodic topics silent for longer than max(max_interval_s,
        problem_after_s) (a topic never seen only after grace_s from
        t_start_s): what the status reports as a problem. A hiccup of a
        loaded machine just over a fast topic's max_interval_s shows as STALE
        in the status info but is not a problem."""
        out = []
        in_grace = self.t_start_s == self.t_start_s and t_s - self.t_start_s < self.grace_s
        for name, e in self._entries.items():
            if e.topic.max_interval_s <= 0.0:
                continue
            if e.t_last != e.t_last:
                if not in_grace:
                    out.append(name)
            elif t_s - e.t_last > max(e.topic.max_interval_s, self.problem_after_s):
                out.append(name)
        return out

    def report(self, status, t_s: float, problems: bool = True) -> None:
        """Into a StatusReporter (common/runtime.py): info["in <topic>"] = "alive
        99.8 Hz, age 0.004 s" per topic, and (unless `problems` is False: a
        service whose own check already reports the loss) a problem naming
        each dead one."""
        for name, s in self.summary(t_s).items():
            if s["count"] == 0:
                text = "waiting (none yet)"
            else:
                state = ("alive" if s["alive"] else "STALE") if s["max_interval_s"] > 0 else "event"
                text = f"{state} {s['rate_hz']:.1f} Hz, age {s['age_s']:.3f} s"
            status.info[f"in {name}"] = text
        if not problems:
            return
        dead = self.dead(t_s)
        status.problem("inputs", None if not dead else
                       "no recent message on " + ", ".join(
                           f"{n} (expected every {self._entries[n].topic.max_interval_s:g} s)"
                           for n in dead))
