"""GPS time <-> Unix time (pure).

GPS time counts from 1980-01-06T00:00:00 UTC without leap seconds; it is
ahead of UTC by the leap-second count (18 s since 2017-01-01, the value
in force; configurable where a service needs it). A v2 frame carries only
the time of week (iTOW, ms): the week comes from a reference clock (the
host's, or a log header on replay) and is chosen so the fix lands nearest
to the reference time, which resolves the week rollover.
"""

from __future__ import annotations

GPS_EPOCH_UNIX_S = 315964800          # 1980-01-06T00:00:00Z
WEEK_S = 604800
WEEK_NS = WEEK_S * 1_000_000_000
LEAP_SECONDS_DEFAULT = 18
_GPS_EPOCH_UNIX_NS = GPS_EPOCH_UNIX_S * 1_000_000_000
_HALF_WEEK_NS = WEEK_NS // 2


def unix_ns_to_gps_ns(t_unix_ns: int, leap_s: int = LEAP_SECONDS_DEFAULT) -> int:
    """Unix (UTC) ns -> ns since the GPS epoch."""
    return t_unix_ns - GPS_EPOCH_UNIX_S * 1_000_000_000 + leap_s * 1_000_000_000


def gps_ns_to_unix_ns(t_gps_ns: int, leap_s: int = LEAP_SECONDS_DEFAULT) -> int:
    return t_gps_ns + GPS_EPOCH_UNIX_S * 1_000_000_000 - leap_s * 1_000_000_000


def gps_week_of(t_unix_ns: int, leap_s: int = LEAP_SECONDS_DEFAULT) -> int:
    return unix_ns_to_gps_ns(t_unix_ns, leap_s) // WEEK_NS


def itow_to_gps_ns(itow_ms: int, t_ref_unix_ns: int, leap_s: int = LEAP_SECONDS_DEFAULT) -> int:
    """Resolve a time of week against a reference clock: returns ns since the
    GPS epoch, picking the week (ref week - 1, +0, +1) nearest to the reference
    (a tie goes to the earlier week)."""
    ref = t_ref_unix_ns - _GPS_EPOCH_UNIX_NS + leap_s * 1_000_000_000
    week = ref // WEEK_NS
    tow_ns = itow_ms * 1_000_000
    if 0 <= tow_ns < WEEK_NS:
        # the three candidates' offsets from ref are x - WEEK, x, x + WEEK with
        # x in (-WEEK, WEEK): the nearest in closed form (per sample on the ingest)
        x = tow_ns - (ref - week * WEEK_NS)
        if x >= _HALF_WEEK_NS:
            week -= 1
        elif x < -_HALF_WEEK_NS:
            week += 1
        return week * WEEK_NS + tow_ns
    return _itow_to_gps_ns_search(tow_ns, ref, week)


def _itow_to_gps_ns_search(tow_ns: int, ref: int, week: int) -> int:
    """itow_to_gps_ns for a time of week outside one week: the nearest of the three."""
    best = None
    for w in (week - 1, week, week + 1):
        t = w * WEEK_NS + tow_ns
        if best is None or abs(t - ref) < abs(best - ref):
            best = t
    return best


def gps_ns_to_itow_ms(t_gps_ns: int) -> int:
    return (t_gps_ns % WEEK_NS) // 1_000_000
