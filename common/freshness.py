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
nothing is allocated per message of a topic's own key.

Sample age (the message's own time): a message can arrive on time and still
describe the past (a delayed or replayed sample). Where nothing may be
derived from stale data (pointing: no setpoint from an old track sample),
the monitor also keeps the newest sample time seen (`seen(..., t_sample_s=)`,
latest wins) and judges its age against a per-topic limit given by the
service (`sample_age_limits`, e.g. pointing's staleness_s):

    fresh = FreshnessMonitor([T.TRACK_STATE], sample_age_limits={"track/state": 0.3})
    fresh.seen(T.TRACK_STATE, t_mono_s, t_sample_s=ts.t_sample_ns * 1e-9)
    age_s, stale = fresh.sample_verdict(T.TRACK_STATE, t_station_s)

The verdict is `sample_age_verdict` (age = now - newest sample time; stale
when older than the limit, or none yet): the one rule, which the pointing
law applies through this monitor (or, stepped without a service, by calling
it itself). Sample times and their "now" are the message's time base (the
station clock); arrival times the caller's monotonic clock.

Per-source topics (radio/*, common/topics.py): a message of a source other
than the beacon is kept under <topic>/<source> (`seen(..., source=)`), judged
by the registry's timing for that source (`Topic.max_interval_for`): an
ADS-B aircraft at ~1 Hz is not stale where a 10 Hz beacon would be. The
monitor is given the (topic, source) pairs it expects; a source heard but not
expected is shown too, never as a problem. The rate is the message count over the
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

NAN = math.nan


def sample_age_verdict(t_sample_s: float, t_now_s: float, limit_s: float) -> tuple[float, bool]:
    """(age_s, stale) of a sample stamped `t_sample_s` at `t_now_s` (the same
    time base): stale when older than `limit_s` (NaN: no sample yet, stale)."""
    age = t_now_s - t_sample_s
    return age, not age <= limit_s


class _Entry:
    __slots__ = ("topic", "name", "nominal_rate_hz", "max_interval_s", "expected", "t_last",
                 "count", "n_win", "t_win", "rate_hz", "t_sample", "sample_limit_s")

    def __init__(self, topic: Topic, source: str | None = None, expected: bool = True):
        self.topic = topic
        self.name = topic.source_name(source)
        self.nominal_rate_hz = topic.rate_for(source)
        self.max_interval_s = topic.max_interval_for(source)
        self.expected = expected   # a problem when dead (a source heard unasked: shown only)
        self.t_last = NAN        # arrival time of the last message, the caller's clock (s)
        self.count = 0           # messages in all
        self.n_win = 0           # messages in the current window
        self.t_win = NAN         # start of the current window
        self.rate_hz = 0.0       # measured over the last completed window
        self.t_sample = NAN      # newest sample time seen (the message's time base)
        self.sample_limit_s = NAN  # sample-age limit (NaN: not judged)


class FreshnessMonitor:
    """Alive, rate and age per subscribed topic, judged by the registry."""

    def __init__(self, topics: Iterable[Topic | tuple[Topic, str]], *, window_s: float = 2.0,
                 grace_s: float = 5.0, t_start_s: float = math.nan, problem_after_s: float = 1.0,
                 sample_age_limits: dict[str, float] | None = None):
        """`topics`: each a Topic, or (Topic, source) for a per-source topic's
        source; `sample_age_limits`: {name: seconds} for the topics whose
        samples' own age is judged (see the module doc)."""
        if not window_s > 0.0:
            raise ValueError(f"window_s={window_s!r}: must be > 0")
        self.window_s = window_s
        self.grace_s = grace_s
        self.t_start_s = t_start_s
        self.problem_after_s = problem_after_s
        self._entries: dict[str, _Entry] = {}
        for t in topics:
            e = _Entry(*t) if isinstance(t, tuple) else _Entry(t)
            self._entries[e.name] = e
        for name, limit_s in (sample_age_limits or {}).items():
            self.set_sample_age_limit(name, limit_s)

    @property
    def topics(self) -> list[Topic]:
        return [e.topic for e in self._entries.values()]

    @property
    def names(self) -> list[str]:
        """The monitored names (a source's own: radio/fix/adsb)."""
        return list(self._entries)

    def _entry(self, topic: Topic | str, source: str | None = None) -> _Entry | None:
        if isinstance(topic, str):
            name = topic
        else:
            name = topic.name if source is None else topic.source_name(source)
        try:
            return self._entries[name]
        except KeyError:
            if source is not None and not isinstance(topic, str) and topic.per_source and (
                    n := sum(e.topic is topic for e in self._entries.values())):
                if n >= self.MAX_SOURCES:
                    return None     # one source too many (hostile names): not monitored
                # a source of a monitored per-source topic that was not asked for: shown only
                e = self._entries[name] = _Entry(topic, source, expected=False)
                return e
            raise KeyError(f"topic {name!r} is not monitored; monitored: "
                           f"{', '.join(self._entries)}") from None

    def show_only(self, topic: Topic | str, source: str | None = None) -> None:
        """`topic` (of `source`) is shown in the status but its silence is no
        problem (an optional input)."""
        self._entry(topic, source).expected = False

    MAX_SOURCES = 8     # entries per per-source topic (hostile source names cannot grow it)

    def expect_source(self, topic: Topic, source: str | None) -> None:
        """Of a per-source topic, `source` is the one expected (its silence a
        problem); the others are shown only (e.g. the estimator's target
        source changed)."""
        want = topic.source_name(source)
        if want not in self._entries:
            self._entries[want] = _Entry(topic, source)
        for e in self._entries.values():
            if e.topic is topic:
                e.expected = e.name == want

    def set_sample_age_limit(self, topic: Topic | str, limit_s: float) -> None:
        """Judge `topic`'s sample age against `limit_s` (a live parameter may change it)."""
        if not limit_s > 0.0:
            raise ValueError(f"sample age limit {limit_s!r}: must be > 0 s")
        self._entry(topic).sample_limit_s = limit_s

    def seen(self, topic: Topic | str, t_s: float, t_sample_s: float = NAN,
             source: str | None = None) -> None:
        """A message of `topic` (of `source`, for a per-source topic) arrived
        at `t_s` (seconds, the caller's clock), stamped `t_sample_s` (its own
        time, the station clock; the newest one is kept)."""
        e = self._entry(topic, source)
        if e is None:
            return
        e.t_last = t_s
        e.count += 1
        if not t_sample_s <= e.t_sample:     # newer (or the first, or NaN kept): latest wins
            if t_sample_s == t_sample_s:
                e.t_sample = t_sample_s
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
        lim = e.max_interval_s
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

    def sample_age_s(self, topic: Topic | str, t_now_s: float) -> float:
        """Seconds from the newest sample time seen to `t_now_s` (the samples'
        time base; NaN: none yet)."""
        return t_now_s - self._entry(topic).t_sample

    def sample_verdict(self, topic: Topic | str, t_now_s: float) -> tuple[float, bool]:
        """(age_s, stale) of the newest sample at `t_now_s` against the topic's
        sample-age limit (sample_age_verdict: stale when older, or none yet)."""
        e = self._entries.get(topic if isinstance(topic, str) else topic.name) or self._entry(topic)
        return sample_age_verdict(e.t_sample, t_now_s, e.sample_limit_s)

    def summary(self, t_s: float, t_sample_now_s: float = NAN) -> dict[str, dict[str, Any]]:
        """Per topic: alive, rate_hz, age_s, count, nominal_rate_hz,
        max_interval_s; and, where judged (given `t_sample_now_s`, the samples'
        time base), sample_age_s, sample_limit_s, sample_stale."""
        out = {}
        for name, e in self._entries.items():
            age = self.age_s(name, t_s)
            s = out[name] = {"alive": self.alive(name, t_s), "rate_hz": self.rate_hz(name, t_s),
                             "age_s": age, "count": e.count, "nominal_rate_hz": e.nominal_rate_hz,
                             "max_interval_s": e.max_interval_s}
            if e.sample_limit_s == e.sample_limit_s and t_sample_now_s == t_sample_now_s:
                s["sample_age_s"], s["sample_stale"] = self.sample_verdict(name, t_sample_now_s)
                s["sample_limit_s"] = e.sample_limit_s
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
            if e.max_interval_s <= 0.0 or not e.expected:
                continue
            if e.t_last != e.t_last:
                if not in_grace:
                    out.append(name)
            elif t_s - e.t_last > max(e.max_interval_s, self.problem_after_s):
                out.append(name)
        return out

    def report(self, status, t_s: float, problems: bool = True,
               t_sample_now_s: float = NAN) -> None:
        """Into a StatusReporter (common/runtime.py): info["in <topic>"] = "alive
        99.8 Hz, age 0.004 s" per topic (", sample age 0.012 s (limit 0.3 s)"
        where the sample age is judged and `t_sample_now_s` given), and
        (unless `problems` is False: a service whose own check already
        reports the loss) a problem naming each dead one."""
        for name, s in self.summary(t_s, t_sample_now_s).items():
            if s["count"] == 0:
                text = "waiting (none yet)"
            else:
                state = ("alive" if s["alive"] else "STALE") if s["max_interval_s"] > 0 else "event"
                text = f"{state} {s['rate_hz']:.1f} Hz, age {s['age_s']:.3f} s"
                if "sample_age_s" in s:
                    text += (f", sample age {s['sample_age_s']:.3f} s "
                             f"({'STALE, ' if s['sample_stale'] else ''}limit {s['sample_limit_s']:g} s)")
            status.info[f"in {name}"] = text
        if not problems:
            return
        dead = self.dead(t_s)
        status.problem("inputs", None if not dead else
                       "no recent message on " + ", ".join(
                           f"{n} (expected every {self._entries[n].max_interval_s:g} s)"
                           for n in dead))
