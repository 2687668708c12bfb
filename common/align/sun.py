"""2. Sun position (`sun_position`): NOAA's solar calculator (after Meeus,
   Astronomical Algorithms, ch. 25), +-0.01 deg for 1800-2100, with NOAA's
   atmospheric refraction scaled by pressure and temperature. Checked in
   tests/test_align.py against Meeus' example 25.a, the NOAA spreadsheet,
   the NREL SPA paper's example and SPA values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np

from common.align.units import DEG
from common.geodesy import az_el_to_unit_enu


def _shown(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else f"{r[:40]}...({len(r)} characters)"


@dataclass(frozen=True)
class SunPosition:
    az_deg: float              # clockwise from true north
    el_deg: float              # apparent (refracted) elevation
    el_true_deg: float         # geometric elevation
    refraction_deg: float
    declination_deg: float
    right_ascension_deg: float
    apparent_longitude_deg: float
    equation_of_time_min: float
    hour_angle_deg: float

    def unit_enu(self) -> np.ndarray:
        return az_el_to_unit_enu(self.az_deg * DEG, self.el_deg * DEG)


# The sun model (NOAA / Meeus) is checked over these years; a time outside
# them is refused rather than answered with an unverified position.
SUN_YEARS = (1900, 2100)
_SUN_T_MIN = datetime(SUN_YEARS[0], 1, 1, tzinfo=timezone.utc).timestamp()
_SUN_T_MAX = datetime(SUN_YEARS[1] + 1, 1, 1, tzinfo=timezone.utc).timestamp()


def parse_utc(t) -> float:
    """UTC time -> Unix seconds: a datetime (naive = UTC), an ISO 8601 string
    ('2025-06-21T10:00:00Z'), or a number (Unix seconds); within SUN_YEARS
    (ValueError otherwise)."""
    given = t
    if isinstance(t, (int, float)) and not isinstance(t, bool):
        try:
            ts = float(t)
        except OverflowError:
            ts = math.inf
    else:
        if isinstance(t, str):
            s = t.strip()
            if s.endswith("Z") or s.endswith("z"):
                s = s[:-1] + "+00:00"
            try:
                t = datetime.fromisoformat(s)
            except ValueError:
                raise ValueError(f"time {_shown(given)}: expected an ISO 8601 UTC time such as "
                                 f"2025-06-21T10:00:00Z") from None
        if not isinstance(t, datetime):
            raise ValueError(f"time {_shown(given)}: expected an ISO 8601 UTC time, a datetime "
                             f"or Unix seconds")
        if t.tzinfo is None:
            t = t.replace(tzinfo=timezone.utc)
        try:
            ts = t.timestamp()
        except (OverflowError, ValueError, OSError):
            ts = math.nan
    if not _SUN_T_MIN <= ts < _SUN_T_MAX:
        raise ValueError(f"time {_shown(given)}: allowed {SUN_YEARS[0]}-{SUN_YEARS[1]} UTC "
                         f"(the years the sun model is checked over)")
    return ts


def julian_day(t_unix_s: float) -> float:
    return t_unix_s / 86400.0 + 2440587.5


def refraction_deg(el_true_deg: float, pressure_hpa: float = 1010.0, temp_c: float = 10.0) -> float:
    """NOAA's atmospheric refraction (deg) at a geometric elevation, scaled
    by (P / 1010 hPa) (283 K / T)."""
    e = el_true_deg
    if e > 85.0:
        r = 0.0
    else:
        te = math.tan(e * DEG)
        if e > 5.0:
            r = 58.1 / te - 0.07 / te ** 3 + 0.000086 / te ** 5
        elif e > -0.575:
            r = 1735.0 + e * (-518.2 + e * (103.4 + e * (-12.79 + e * 0.711)))
        else:
            r = -20.772 / te
    return r / 3600.0 * (pressure_hpa / 1010.0) * (283.0 / (273.0 + temp_c))


def sun_position(t, lat_deg: float, lon_deg: float, pressure_hpa: float = 1010.0,
                 temp_c: float = 10.0, refraction: bool = True) -> SunPosition:
    """The sun's azimuth/elevation seen from (lat, lon) at UTC time t (see
    `parse_utc`). NOAA solar calculator equations; UT is used for TT (the
    ~70 s difference moves the sun by 0.0008 deg)."""
    jd = julian_day(parse_utc(t))
    jc = (jd - 2451545.0) / 36525.0
    l0 = (280.46646 + jc * (36000.76983 + jc * 0.0003032)) % 360.0
    m = 357.52911 + jc * (35999.05029 - 0.0001537 * jc)
    ecc = 0.016708634 - jc * (0.000042037 + 0.0000001267 * jc)
    mr = m * DEG
    c = (math.sin(mr) * (1.914602 - jc * (0.004817 + 0.000014 * jc))
         + math.sin(2 * mr) * (0.019993 - 0.000101 * jc) + math.sin(3 * mr) * 0.000289)
    true_long = l0 + c
    omega = (125.04 - 1934.136 * jc) * DEG
    app_long = true_long - 0.00569 - 0.00478 * math.sin(omega)
    eps0 = 23.0 + (26.0 + (21.448 - jc * (46.815 + jc * (0.00059 - jc * 0.001813))) / 60.0) / 60.0
    eps = (eps0 + 0.00256 * math.cos(omega)) * DEG
    lam = app_long * DEG
    ra = math.degrees(math.atan2(math.cos(eps) * math.sin(lam), math.cos(lam))) % 360.0
    dec = math.asin(math.sin(eps) * math.sin(lam))
    y = math.tan(eps / 2.0) ** 2
    l0r = l0 * DEG
    eot = 4.0 * math.degrees(y * math.sin(2 * l0r) - 2 * ecc * math.sin(mr)
                             + 4 * ecc * y * math.sin(mr) * math.cos(2 * l0r)
                             - 0.5 * y * y * math.sin(4 * l0r) - 1.25 * ecc * ecc * math.sin(2 * mr))
    minutes_utc = ((jd + 0.5) % 1.0) * 1440.0
    tst = (minutes_utc + eot + 4.0 * lon_deg) % 1440.0
    ha = tst / 4.0 - 180.0 if tst / 4.0 >= 0.0 else tst / 4.0 + 180.0
    har = ha * DEG
    lat = lat_deg * DEG
    e_ = -math.cos(dec) * math.sin(har)
    n_ = math.sin(dec) * math.cos(lat) - math.cos(dec) * math.cos(har) * math.sin(lat)
    u_ = math.sin(dec) * math.sin(lat) + math.cos(dec) * math.cos(har) * math.cos(lat)
    el_true = math.degrees(math.atan2(u_, math.hypot(e_, n_)))
    az = math.degrees(math.atan2(e_, n_)) % 360.0
    r = refraction_deg(el_true, pressure_hpa, temp_c) if refraction else 0.0
    return SunPosition(az, el_true + r, el_true, r, math.degrees(dec), ra, app_long % 360.0, eot, ha)
