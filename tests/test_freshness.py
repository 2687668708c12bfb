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


# -- the sample's own age (pointing's staleness) -------------------------------------------
def test_sample_age_is_judged_against_the_limit_and_a_late_arrival_is_stale():
    """GIVEN a monitor judging track/state's sample age against 0.3 s
    WHEN samples arrive on time, then one arrives on time but 0.5 s old
    THEN the verdict follows the newest sample's own time, not the arrival:
    fresh within 0.3 s, stale past it, stale for an old sample however
    regularly it arrives; an older sample never replaces a newer one."""
    f = FreshnessMonitor([T.TRACK_STATE], sample_age_limits={"track/state": 0.3})
    assert f.sample_verdict(T.TRACK_STATE, 0.0)[1]                # none yet: stale
    f.seen(T.TRACK_STATE, 100.0, t_sample_s=10.0)
    assert f.sample_verdict(T.TRACK_STATE, 10.29) == (pytest.approx(0.29), False)
    age, stale = f.sample_verdict(T.TRACK_STATE, 10.31)
    assert stale and age == pytest.approx(0.31)
    f.seen(T.TRACK_STATE, 100.01, t_sample_s=9.0)                 # older: latest wins
    assert f.sample_age_s(T.TRACK_STATE, 10.0) == pytest.approx(0.0)
    f.seen(T.TRACK_STATE, 100.02, t_sample_s=11.0)
    assert f.alive(T.TRACK_STATE, 100.03)                          # arrivals on time ...
    assert f.sample_verdict(T.TRACK_STATE, 11.5)[1]                # ... a 0.5 s old sample: stale
    f.set_sample_age_limit(T.TRACK_STATE, 1.0)                     # a live parameter change
    assert not f.sample_verdict(T.TRACK_STATE, 11.5)[1]
    with pytest.raises(ValueError, match="must be > 0"):
        f.set_sample_age_limit(T.TRACK_STATE, 0.0)


def test_the_status_shows_the_sample_age_and_its_limit():
    f = FreshnessMonitor([T.TRACK_STATE], t_start_s=0.0, sample_age_limits={"track/state": 0.3})
    st = _Status()
    f.seen(T.TRACK_STATE, 1.0, t_sample_s=50.0)
    f.report(st, 1.01, t_sample_now_s=50.02)
    assert st.info["in track/state"].endswith("sample age 0.020 s (limit 0.3 s)")
    f.report(st, 1.01, t_sample_now_s=50.5)
    assert "sample age 0.500 s (STALE, limit 0.3 s)" in st.info["in track/state"]


# -- per-source timing (radio/fix of ADS-B at ~1 Hz) -------------------------------------------
def test_the_registry_gives_each_source_its_timing():
    assert T.RADIO_FIX.max_interval_for("mrs") == T.RADIO_FIX.max_interval_for(None) == 0.5
    assert T.RADIO_FIX.max_interval_for("mavlink") == 0.5
    assert T.RADIO_FIX.max_interval_for("adsb") == T.ADSB_MAX_INTERVAL_S == 3.0
    assert T.RADIO_FIX.rate_for("adsb") == 1.0 and T.RADIO_FIX.rate_for("mrs") == 10.0
    assert T.RADIO_FIX.source_name("adsb") == "radio/fix/adsb" and T.RADIO_FIX.source_name("mrs") == "radio/fix"
    assert T.BATCH_OF["radio/fix"].max_interval_for("adsb") == pytest.approx(3.0 + 3 * T.BATCH_PERIOD_S)
    for t in T.TOPICS:                       # every source's rate leaves a margin under its limit
        for src, rate, mi in t.source_timing:
            assert not rate or not mi or 1.0 / rate < mi, (t.name, src)
    with pytest.raises(ValueError, match=r"x/y \(adsb\).*no margin"):
        T._t("x/y", T.m.BeaconFix, 0.5, False, "data", per_source=True,
             source_timing=(("adsb", 0.2, 3.0),))


def test_an_adsb_source_at_its_normal_rate_is_not_stale():
    """GIVEN an estimator-like monitor expecting radio/fix of ADS-B
    WHEN an aircraft's fixes come at 1 Hz with a 2 s gap (a missed squitter)
    THEN radio/fix/adsb stays alive and no problem is reported; a beacon heard
    beside it is shown (by its own 0.5 s) but its silence is no problem;
    silent for longer than 3 s the ADS-B source is named with its limit."""
    f = FreshnessMonitor([(T.RADIO_FIX, "adsb")], t_start_s=0.0)
    st = _Status()
    t = 0.0
    for t in (1.0, 2.0, 3.0, 5.0, 6.0):
        f.seen(T.RADIO_FIX, t, source="adsb")
        assert f.alive("radio/fix/adsb", t + 0.99)
    assert f.alive("radio/fix/adsb", 5.0 + 0.0) and f.alive("radio/fix/adsb", 3.0 + 1.99)
    f.seen(T.RADIO_FIX, 6.0, source="mrs")        # another source: shown, not expected
    f.report(st, 7.9)
    assert st.info["in radio/fix/adsb"].startswith("alive")
    assert st.info["in radio/fix"].startswith("STALE") and "inputs" not in st.problems
    f.report(st, 9.5)
    assert st.problems["inputs"] == "no recent message on radio/fix/adsb (expected every 3 s)"
    f.expect_source(T.RADIO_FIX, "mrs")           # the target source changed (live)
    f.report(st, 9.5)
    assert "radio/fix (expected every 0.5 s)" in st.problems["inputs"]
    assert "adsb" not in st.problems["inputs"]


def test_hostile_source_names_cannot_grow_the_monitor():
    f = FreshnessMonitor([(T.RADIO_FIX, "mrs")])
    for i in range(100):
        f.seen(T.RADIO_FIX, float(i), source=f"s{i}")
    assert len(f.names) == FreshnessMonitor.MAX_SOURCES
    f.show_only(T.RADIO_FIX)
    assert f.dead(1000.0) == []
