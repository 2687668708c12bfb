"""The registry as the source of nominal rates and max intervals, and the
freshness monitor built on it (#23 item 2)."""

import math

import pytest

from common import topics as T
from common.freshness import FreshnessMonitor


class _Status:  # what FreshnessMonitor.report writes into (StatusReporter's info/problem)
    def __init__(self):
        self.info, self.problems = {}, {}

    def problem(self, key, text):
        if text is None:
            self.problems.pop(key, None)
        else:
            self.problems[key] = text


def test_alive_rate_and_age_follow_the_registry():
    f = FreshnessMonitor([T.TRACK_STATE, T.ZOOM_STATE], t_start_s=0.0)
    assert not f.alive(T.TRACK_STATE, 0.0) and math.isnan(f.age_s(T.TRACK_STATE, 0.0))
    t = 0.0
    for i in range(400):            # 100 Hz for 4 s
        t = i * 0.01
        f.seen(T.TRACK_STATE, t)
    assert f.alive(T.TRACK_STATE, t + 0.04)                 # within max_interval_s 0.05
    assert not f.alive(T.TRACK_STATE, t + 0.06)
    assert f.age_s(T.TRACK_STATE, t + 0.02) == pytest.approx(0.02)
    assert f.rate_hz(T.TRACK_STATE, t) == pytest.approx(100.0, rel=0.02)
    assert f.rate_hz(T.TRACK_STATE, t + 5.0) == 0.0         # stopped a whole window: 0 Hz


def test_report_shows_each_topic_and_names_a_dead_one():
    f = FreshnessMonitor([T.TRACK_STATE, T.ZOOM_STATE], t_start_s=0.0, grace_s=5.0)
    st = _Status()
    f.report(st, 1.0)                                        # within the start-up grace
    assert st.info["in track/state"].startswith("waiting") and "inputs" not in st.problems
    for i in range(300):
        f.seen(T.TRACK_STATE, 1.0 + i * 0.01)
    f.seen(T.ZOOM_STATE, 3.9)
    f.report(st, 4.0)
    assert st.info["in track/state"].startswith("alive")
    assert st.info["in zoom/state"].startswith("alive")
    assert "inputs" not in st.problems
    f.report(st, 4.0 + 0.2)        # a hiccup just over 0.05 s: STALE shown, not a problem
    assert st.info["in track/state"].startswith("STALE") and "inputs" not in st.problems
    f.report(st, 6.0)              # silent for 2 s: a problem naming the topic and its limit
    assert "track/state (expected every 0.05 s)" in st.problems["inputs"]
    assert "zoom/state" in st.problems["inputs"]
    f.seen(T.TRACK_STATE, 6.0)
    f.seen(T.ZOOM_STATE, 6.0)
    f.report(st, 6.01)
    assert "inputs" not in st.problems


def test_never_seen_is_a_problem_after_the_grace_and_events_have_no_liveness():
    f = FreshnessMonitor([T.TRACK_STATE, T.TRACK_EVENT], t_start_s=0.0, grace_s=5.0)
    assert f.dead(4.0) == [] and f.dead(6.0) == ["track/state"]
    f.seen(T.TRACK_EVENT, 1.0)
    assert f.alive(T.TRACK_EVENT, 1000.0)


def test_an_unmonitored_topic_is_named():
    f = FreshnessMonitor([T.TRACK_STATE])
    with pytest.raises(KeyError, match="gimbal/feedback.*monitored: track/state"):
        f.seen(T.GIMBAL_FEEDBACK, 0.0)


def test_registry_rates_fit_their_limits_and_are_the_services_defaults():
    for t in T.TOPICS:
        if t.rate_hz and t.max_interval_s:
            assert 1.0 / t.rate_hz < t.max_interval_s, t.name
    from services.estimator.service import EstimatorConfig
    from services.pointing.service import PointingConfig
    from services.zoom.service import ZoomConfig
    assert EstimatorConfig().publish_rate_hz == T.TRACK_STATE.rate_hz == 100.0
    assert PointingConfig().rate_hz == T.POINTING_SETPOINT.rate_hz == 200.0
    assert ZoomConfig().publish_rate_hz == T.ZOOM_STATE.rate_hz == 2.0
    with pytest.raises(ValueError, match="no margin"):
        T._t("x/y", T.m.ZoomState, 0.1, False, "data", rate_hz=5.0)


def test_report_without_problems_shows_the_info_only():
    f = FreshnessMonitor([T.POINTING_SETPOINT], t_start_s=0.0)
    st = _Status()
    f.report(st, 100.0, problems=False)
    assert st.info["in pointing/setpoint"].startswith("waiting") and st.problems == {}
