"""GPS time of week -> GPS time: the nearest week to the reference clock."""

import random

from common import gpstime as G

W = G.WEEK_NS


def _nearest_by_search(itow_ms: int, t_ref_unix_ns: int, leap_s: int = 18) -> int:
    """The definition: of the weeks ref-1, ref, ref+1, the first nearest to ref."""
    ref = G.unix_ns_to_gps_ns(t_ref_unix_ns, leap_s)
    week = ref // W
    best = None
    for w in (week - 1, week, week + 1):
        t = w * W + itow_ms * 1_000_000
        if best is None or abs(t - ref) < abs(best - ref):
            best = t
    return best


def test_itow_resolves_the_week_nearest_the_reference():
    ref_gps = 2300 * W + 1_000_000_000          # 1 s into week 2300
    t_ref = G.gps_ns_to_unix_ns(ref_gps)
    assert G.itow_to_gps_ns(2_000, t_ref) == 2300 * W + 2_000_000_000
    # a fix from the end of the previous week (the reference has rolled over)
    assert G.itow_to_gps_ns(604_799_000, t_ref) == 2299 * W + 604_799_000_000_000
    # a reference late in the week, a fix just after the rollover
    t_ref_late = G.gps_ns_to_unix_ns(2300 * W + W - 500_000_000)
    assert G.itow_to_gps_ns(100, t_ref_late) == 2301 * W + 100_000_000


def test_itow_closed_form_matches_the_search_including_ties_and_odd_inputs():
    rnd = random.Random(21)
    for _ in range(20000):
        t_ref = rnd.randrange(0, 4 * 10**18)
        itow = rnd.choice([rnd.randrange(0, 604_800_000), 0, 604_799_999, 302_400_000,
                           rnd.randrange(-10**9, 2 * 10**9)])      # outside a week: the search
        if rnd.random() < 0.3:    # a reference exactly half a week (or 1 ns off it) from the fix
            ref = G.unix_ns_to_gps_ns(t_ref)
            off = rnd.choice([W // 2, -W // 2, W // 2 - 1, -W // 2 + 1, -W // 2 - 1, W // 2 + 1])
            t_ref = G.gps_ns_to_unix_ns((ref // W) * W + (itow * 1_000_000 - off) % W)
        leap = rnd.choice([18, 0, 37])
        assert G.itow_to_gps_ns(itow, t_ref, leap) == _nearest_by_search(itow, t_ref, leap), (itow, t_ref)
