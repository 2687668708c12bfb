"""Field set-up cores (pure): site survey, sun position, sightings, mount alignment solve.

No I/O here except parsing text handed in; `services/align/cli.py` is the
shell (`tracker align survey|sight|solve`). Conventions as everywhere
(docs/conventions.md): ENU at the site, azimuth clockwise from true north,
elevation up from the local horizontal, radians in the cores (degrees only
in human-facing fields that say so: `*_deg`).

1. Survey (`survey_enu`, `survey_fixes`)
   The mean of N seconds of beacon fixes, with an uncertainty that is
   honest about GPS errors being correlated over tens of seconds. Model,
   per axis: error = b(t) + w(t), b a first-order Gauss-Markov process
   (correlation time tau: `corr_time_h_s`, `corr_time_v_s`), w white.
   The variance of the mean of n fixes at times t_i is

       Var(mean) = sigma_b^2 g + sigma_w^2 / n,
       g = (1/n^2) sum_i sum_j exp(-|t_i - t_j| / tau)     (O(n) recursion)

   g -> 2 tau / T for T >> tau, so 10 minutes of fixes at 10 Hz give about
   5 independent samples, not 6000. sigma_w comes from the fix-to-fix
   differences. sigma_b cannot be measured from a record only a few tau
   long (the record does not see its own slow error), so it is a weighted
   combination of a prior (the receiver's reported h_acc / v_acc, taken as
   a per-axis 1-sigma as the estimator does, or HDOP x `uere_m`) with
   `prior_dof` degrees of freedom and the record's own variance corrected
   for the part the mean absorbs, (s^2 - sigma_w^2) / (1 - g), with
   1/g - 1 degrees of freedom. tau is the configured value, or the
   record's integrated autocorrelation time if that is longer. The
   effective number of independent samples is reported
   (n_eff = (sigma_b^2 + sigma_w^2) / Var(mean)) with the naive
   s / sqrt(n) for comparison. Fixes further than `outlier_k` robust sigmas
   from the median are dropped and counted.

2. Sun position (`sun_position`): NOAA's solar calculator (after Meeus,
   Astronomical Algorithms, ch. 25), +-0.01 deg for 1800-2100, with NOAA's
   atmospheric refraction scaled by pressure and temperature. Checked in
   tests/test_align.py against Meeus' example 25.a, the NOAA spreadsheet,
   the NREL SPA paper's example and SPA values.

3. Sightings (`Sighting`, `read_sightings`, `reference_direction`): a
   reference direction (a landmark's lat/lon/alt, the sun at a time, the
   beacon's averaged position, or a given az/el) and the shaft angles
   measured while the camera pointed at it. File format in
   docs/field-setup.md (TOML `[[sighting]]` tables or CSV with a header).

4. Alignment solve (`solve_mount`): weighted least squares (Gauss-Newton
   with Levenberg damping) of the mount model of common/pointing/mount.py
   (az_offset_rad, el_offset_rad, tilt_east_rad, tilt_north_rad, optionally
   az_scale / el_scale; signs fixed) to the sightings. Residuals are on-sky
   angles: elevation, and azimuth times cos(elevation). Weak priors keep
   the problem well posed (tilts 0 +- `tilt_prior_rad`, scales 1 +-
   `scale_prior`); the observability check uses the data alone: each
   eigen-direction of the normal matrix with a standard deviation above
   `warn_std_deg` (or none at all) is reported as the parameter
   combination the sightings cannot determine, with a hint about what
   geometry would (sightings at several azimuths for the tilt, at several
   elevations for el_scale). Per sighting: residuals, normalised residual,
   and a warning for outliers; parameter standard deviations (a priori
   sigmas scaled by the variance factor chi^2/dof when that exceeds 1); and
   whether another choice of signs fits much better.
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from datetime import datetime, timezone

import numpy as np
import tomlkit
from scipy.optimize import least_squares

from common.geodesy import Site, az_el_to_unit_enu
from common.pointing.mount import MountParams, wrap_pi

DEG = math.pi / 180.0


# =============================================================================
# 1. Survey
# =============================================================================
@dataclass(frozen=True)
class SurveyParams:
    """How a survey averages (see the module docstring)."""

    corr_time_h_s: float = 60.0      # GPS error correlation time, horizontal
    corr_time_v_s: float = 90.0      # vertical
    prior_sigma_h_m: float = math.nan  # per-axis horizontal sigma of one fix (nan: from h_acc / HDOP)
    prior_sigma_v_m: float = math.nan  # vertical (nan: from v_acc / 2 x horizontal)
    uere_m: float = 2.5              # sigma per unit HDOP when fixes carry no h_acc (v1)
    prior_dof: float = 2.0           # weight of the prior sigma, in degrees of freedom
    outlier_k: float = 6.0           # drop fixes further than this many robust sigmas from the median
    pivot_offset_enu_m: tuple = (0.0, 0.0, 0.0)  # surveyed point -> gimbal pivot (E, N, U), m

    def __post_init__(self) -> None:
        for name, lo, hi in (("corr_time_h_s", 1.0, 3600.0), ("corr_time_v_s", 1.0, 3600.0),
                             ("uere_m", 0.1, 100.0), ("prior_dof", 0.0, 1000.0), ("outlier_k", 2.0, 100.0)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{name}={v!r}: allowed {lo}..{hi}")
        for name in ("prior_sigma_h_m", "prior_sigma_v_m"):
            v = getattr(self, name)
            if not math.isnan(v) and not 0.01 <= v <= 1000.0:
                raise ValueError(f"{name}={v!r}: allowed 0.01..1000 m (or nan: from the fixes)")
        off = tuple(float(x) for x in self.pivot_offset_enu_m)
        if len(off) != 3 or not all(math.isfinite(x) and abs(x) <= 100.0 for x in off):
            raise ValueError(f"pivot_offset_enu_m={self.pivot_offset_enu_m!r}: 3 numbers within +-100 m")
        object.__setattr__(self, "pivot_offset_enu_m", off)


@dataclass(frozen=True)
class AxisStats:
    """The survey's statistics on one ENU axis (m)."""

    mean_m: float
    sigma_m: float            # honest 1-sigma of the mean
    naive_sigma_m: float      # s / sqrt(n): what ignoring the correlation would claim
    sample_sigma_m: float     # s: scatter of the fixes about the mean
    white_sigma_m: float
    bias_sigma_m: float       # sigma_b used
    prior_sigma_m: float
    corr_time_s: float        # tau used
    acf_time_s: float         # the record's integrated autocorrelation time
    n_eff: float


@dataclass(frozen=True)
class SurveyResult:
    """A surveyed position: the mean (ENU relative to `ref`, and geodetic
    once converted) with a per-axis honest 1-sigma."""

    n_fixes: int
    n_used: int
    n_rejected: int
    duration_s: float
    axes: tuple               # AxisStats for E, N, U
    warnings: tuple = ()
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_hae_m: float = math.nan
    alt_msl_m: float = math.nan
    geoid_sep_m: float = math.nan
    height_datum: str = "hae"     # the datum the fixes' heights were in
    pivot_lat_deg: float = math.nan
    pivot_lon_deg: float = math.nan
    pivot_height_m: float = math.nan  # in height_datum
    pivot_offset_enu_m: tuple = (0.0, 0.0, 0.0)

    @property
    def mean_enu_m(self) -> tuple:
        return tuple(a.mean_m for a in self.axes)

    @property
    def sigma_enu_m(self) -> tuple:
        return tuple(a.sigma_m for a in self.axes)

    @property
    def n_eff(self) -> float:
        return min(self.axes[0].n_eff, self.axes[1].n_eff)


def gm_mean_factor(t_s, tau_s: float) -> float:
    """g = (1/n^2) sum_ij exp(-|t_i - t_j| / tau): the variance of the mean of a
    unit-variance Gauss-Markov process sampled at the (sorted) times t_s."""
    t = np.sort(np.asarray(t_s, dtype=float))
    n = t.size
    if n == 0:
        return math.nan
    # S = n + 2 sum_i sum_{j<i} exp(-(t_i - t_j)/tau); A_i = e^{-dt_i/tau} (A_{i-1} + 1)
    decay = np.exp(-np.diff(t) / tau_s)
    a = 0.0
    s = 0.0
    for d in decay:
        a = d * (a + 1.0)
        s += a
    return (n + 2.0 * s) / (n * n)


def integrated_autocorr_time(x, dt_s: float, c: float = 5.0) -> float:
    """Integrated autocorrelation time (s) of a regularly sampled series
    (Sokal's automatic window: the smallest M with M >= c tau(M))."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = x.size
    if n < 8 or not np.any(x):
        return 0.0
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n]
    acf /= acf[0]
    tau = 0.5
    for m in range(1, n):
        tau += acf[m]
        if m >= c * tau:
            break
    return max(tau, 0.5) * dt_s


def _robust_sigma(x) -> float:
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return math.nan
    return 1.4826 * float(np.median(np.abs(x - np.median(x))))


def survey_enu(t_s, enu_m, params: SurveyParams | None = None, *, h_acc_m=None, v_acc_m=None,
               hdop=None) -> SurveyResult:
    """Average fixes given in ENU (m) at times t_s (s), with their reported
    accuracies (per fix, or None). The honest uncertainty of the mean per
    axis (module docstring)."""
    p = params or SurveyParams()
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(enu_m, dtype=float).reshape(-1, 3)
    n0 = t.size
    if n0 < 2:
        raise ValueError(f"survey: {n0} fix(es); need at least 2")
    order = np.argsort(t)
    t, x = t[order], x[order]
    ha = np.asarray(h_acc_m, dtype=float)[order] if h_acc_m is not None else np.full(n0, np.nan)
    va = np.asarray(v_acc_m, dtype=float)[order] if v_acc_m is not None else np.full(n0, np.nan)
    hd = np.asarray(hdop, dtype=float)[order] if hdop is not None else np.full(n0, np.nan)
    # robust outlier rejection (multipath jumps)
    keep = np.ones(n0, dtype=bool)
    for k in range(3):
        rs = max(_robust_sigma(x[:, k]), 0.05)
        keep &= np.abs(x[:, k] - np.median(x[:, k])) <= p.outlier_k * rs
    t, x, ha, va, hd = t[keep], x[keep], ha[keep], va[keep], hd[keep]
    n = t.size
    if n < 2:
        raise ValueError("survey: fewer than 2 fixes left after outlier rejection")
    warnings = []
    if n0 - n:
        warnings.append(f"{n0 - n} of {n0} fixes dropped as outliers (> {p.outlier_k:g} robust sigma "
                        f"from the median)")
    duration = float(t[-1] - t[0])
    dts = np.diff(t)
    dt_med = float(np.median(dts)) if dts.size else 0.1
    # prior per-axis sigma of one fix
    hacc_med = float(np.nanmedian(ha)) if np.any(np.isfinite(ha)) else math.nan
    vacc_med = float(np.nanmedian(va)) if np.any(np.isfinite(va)) else math.nan
    hdop_med = float(np.nanmedian(hd)) if np.any(np.isfinite(hd)) else math.nan
    if not math.isnan(p.prior_sigma_h_m):
        prior_h = p.prior_sigma_h_m
    elif math.isfinite(hacc_med) and hacc_med < 1000.0:
        prior_h = hacc_med
    elif math.isfinite(hdop_med) and hdop_med < 50.0:
        prior_h = p.uere_m * hdop_med
    else:
        prior_h = p.uere_m
        warnings.append(f"fixes carry no accuracy or HDOP: assuming {p.uere_m:g} m per axis")
    if not math.isnan(p.prior_sigma_v_m):
        prior_v = p.prior_sigma_v_m
    elif math.isfinite(vacc_med) and vacc_med < 1000.0:
        prior_v = vacc_med
    else:
        prior_v = 2.0 * prior_h
    axes = []
    close = dts <= 3.0 * dt_med
    for k in range(3):
        xk = x[:, k]
        tau_cfg = p.corr_time_v_s if k == 2 else p.corr_time_h_s
        prior = prior_v if k == 2 else prior_h
        mean = float(np.mean(xk))
        s2 = float(np.var(xk, ddof=1))
        d = np.diff(xk)[close]
        sw2 = (_robust_sigma(d) ** 2) / 2.0 if d.size >= 4 else 0.0
        sw2 = min(sw2, s2)
        acf_t = integrated_autocorr_time(xk, dt_med)
        tau = max(tau_cfg, acf_t)
        g = gm_mean_factor(t, tau)
        nu_data = max(1.0 / g - 1.0, 0.0)
        sb2_data = max(s2 - sw2 * (1.0 - 1.0 / n), 0.0) / max(1.0 - g, 1e-6)
        sb2_prior = max(prior * prior - sw2, 0.25 * prior * prior)
        w0 = p.prior_dof
        sb2 = (w0 * sb2_prior + nu_data * sb2_data) / (w0 + nu_data) if (w0 + nu_data) > 0 else sb2_data
        var_mean = sb2 * g + sw2 / n
        n_eff = (sb2 + sw2) / var_mean if var_mean > 0 else float(n)
        axes.append(AxisStats(mean, math.sqrt(var_mean), math.sqrt(s2 / n), math.sqrt(s2), math.sqrt(sw2),
                              math.sqrt(sb2), prior, tau, acf_t, n_eff))
    tau_h = axes[0].corr_time_s
    if duration < 3.0 * tau_h:
        warnings.append(f"the average spans {duration:.0f} s, less than 3 correlation times "
                        f"({3 * tau_h:.0f} s): the receiver's slowly varying error dominates; survey 10 "
                        f"minutes or more for ~1 m")
    for k, name in enumerate("ENU"):
        a = axes[k]
        if a.corr_time_s > (p.corr_time_v_s if k == 2 else p.corr_time_h_s) * 1.01:
            warnings.append(f"{name}: the fixes are correlated over {a.acf_time_s:.0f} s, longer than the "
                            f"configured {p.corr_time_v_s if k == 2 else p.corr_time_h_s:g} s: using it")
    return SurveyResult(n_fixes=n0, n_used=n, n_rejected=n0 - n, duration_s=duration, axes=tuple(axes),
                        warnings=tuple(warnings), pivot_offset_enu_m=p.pivot_offset_enu_m)


@dataclass(frozen=True)
class SurveyFix:
    """One beacon fix for the survey (from a BeaconFix)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_hae_m: float = math.nan
    alt_msl_m: float = math.nan
    h_acc_m: float = math.nan
    v_acc_m: float = math.nan
    hdop: float = math.nan
    valid: bool = True

    @classmethod
    def from_beacon_fix(cls, m) -> "SurveyFix":
        """From a common.messages.BeaconFix (sample time in s)."""
        return cls(m.t_sample_ns * 1e-9, m.lat_deg, m.lon_deg, m.alt_hae_m, m.alt_msl_m, m.h_acc_m,
                   m.v_acc_m, m.hdop, bool(m.fix_valid))


def survey_fixes(fixes, params: SurveyParams | None = None, geoid_sep_m: float = math.nan) -> SurveyResult:
    """Survey from geodetic fixes: the mean position (and the gimbal pivot,
    with the configured offset) in lat/lon/height, with the honest sigma.

    Heights: HAE when the fixes carry it (v2), else MSL (v1). The geoid
    separation N = HAE - MSL is taken from fixes that carry both, else
    `geoid_sep_m` (nan: unknown; then heights stay in the fixes' datum)."""
    p = params or SurveyParams()
    good = [f for f in fixes if f.valid and math.isfinite(f.lat_deg) and math.isfinite(f.lon_deg)]
    n_invalid = len(fixes) - len(good)
    if len(good) < 2:
        raise ValueError(f"survey: {len(good)} valid fix(es) (of {len(fixes)}); need at least 2")
    hae = np.array([f.alt_hae_m for f in good])
    msl = np.array([f.alt_msl_m for f in good])
    if np.mean(np.isfinite(hae)) >= 0.5:
        datum, h = "hae", hae
    elif np.mean(np.isfinite(msl)) >= 0.5:
        datum, h = "msl", msl
    else:
        raise ValueError("survey: the fixes carry no height (a v1 beacon above 327 m MSL saturates): "
                         "enter the height by hand")
    both = np.isfinite(hae) & np.isfinite(msl)
    n_sep = float(np.median(hae[both] - msl[both])) if np.any(both) else geoid_sep_m
    ok = np.isfinite(h)
    good = [f for f, o in zip(good, ok) if o]
    h = h[ok]
    f0 = good[0]
    ref = Site(f0.lat_deg, f0.lon_deg, float(h[0]), "hae")  # local frame; the datum is carried through
    lat = np.array([f.lat_deg for f in good])
    lon = np.array([f.lon_deg for f in good])
    enu = ref.geodetic_to_enu(lat, lon, h)
    res = survey_enu([f.t_s for f in good], enu, p, h_acc_m=[f.h_acc_m for f in good],
                     v_acc_m=[f.v_acc_m for f in good], hdop=[f.hdop for f in good])
    mean = np.array(res.mean_enu_m)
    la, lo, hh = ref.enu_to_geodetic(mean)
    pla, plo, ph = ref.enu_to_geodetic(mean + np.asarray(p.pivot_offset_enu_m))
    warnings = list(res.warnings)
    if n_invalid:
        warnings.insert(0, f"{n_invalid} fix(es) without a valid 3D fix ignored")
    if datum == "msl" and not math.isfinite(n_sep):
        warnings.append("heights are MSL (v1 fixes) and the geoid separation is unknown: set "
                        "geoid_sep_m in [site] (HAE = MSL + N)")
    alt_hae = float(hh) if datum == "hae" else (float(hh) + n_sep if math.isfinite(n_sep) else math.nan)
    alt_msl = float(hh) if datum == "msl" else (float(hh) - n_sep if math.isfinite(n_sep) else math.nan)
    return replace(res, n_fixes=len(fixes), warnings=tuple(warnings), lat_deg=float(la), lon_deg=float(lo),
                   alt_hae_m=alt_hae, alt_msl_m=alt_msl, geoid_sep_m=n_sep, height_datum=datum,
                   pivot_lat_deg=float(pla), pivot_lon_deg=float(plo), pivot_height_m=float(ph))


def survey_site_table(res: SurveyResult) -> dict:
    """The [site] table for the host configuration: the gimbal pivot (the
    origin of the ENU frame, deploy/config/site.toml)."""
    t = {"lat_deg": round(res.pivot_lat_deg, 9), "lon_deg": round(res.pivot_lon_deg, 9),
         "height_m": round(res.pivot_height_m, 3), "height_datum": res.height_datum}
    if math.isfinite(res.geoid_sep_m):
        t["geoid_sep_m"] = round(res.geoid_sep_m, 3)
    return t


# =============================================================================
# 2. Sun position (NOAA / Meeus)
# =============================================================================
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


# =============================================================================
# 3. Sightings
# =============================================================================
SIGHTING_KINDS = ("landmark", "sun", "beacon", "direction")
DEFAULT_SIGMA_DEG = {"landmark": 0.05, "sun": 0.1, "beacon": 0.05, "direction": 0.05}
SUN_WARNING = ("WARNING: never point the camera at the sun without a solar filter: it can destroy "
               "the sensor (and eyes at the eyepiece). Use a full-aperture solar filter, or sight "
               "the sun by its shadow/projection and record an offset sighting.")


@dataclass(frozen=True)
class Sighting:
    """One sighting: where the reference is, and the shaft angles read while
    the camera's crosshair was on it (format: docs/field-setup.md)."""

    kind: str
    el_shaft_rad: float
    az_shaft_rad: float
    name: str = ""
    lat_deg: float = math.nan        # landmark / beacon
    lon_deg: float = math.nan
    alt_m: float = math.nan
    alt_datum: str = "msl"           # "msl" | "hae"
    pos_sigma_m: float = 0.0         # position uncertainty of the reference (beacon: its survey sigma)
    t_utc: str = ""                  # sun: when (ISO 8601 UTC)
    az_deg: float = math.nan         # direction: given directly
    el_deg: float = math.nan
    sigma_deg: float = math.nan      # pointing sigma (nan: DEFAULT_SIGMA_DEG[kind])
    pressure_hpa: float = 1010.0     # sun: for refraction
    temp_c: float = 10.0

    def __post_init__(self) -> None:
        if self.kind not in SIGHTING_KINDS:
            raise ValueError(f"sighting {self.name!r}: kind={self.kind!r}: allowed {', '.join(SIGHTING_KINDS)}")
        for k in ("el_shaft_rad", "az_shaft_rad"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"sighting {self.name!r}: {k}={v!r}: must be a finite number")
        if self.kind in ("landmark", "beacon"):
            if not (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg) and math.isfinite(self.alt_m)):
                raise ValueError(f"sighting {self.name!r} ({self.kind}): needs lat_deg, lon_deg and alt_m")
            if self.alt_datum not in ("msl", "hae"):
                raise ValueError(f"sighting {self.name!r}: alt_datum={self.alt_datum!r}: allowed msl, hae")
        if self.kind == "sun":
            parse_utc(self.t_utc)
        if self.kind == "direction" and not (math.isfinite(self.az_deg) and math.isfinite(self.el_deg)):
            raise ValueError(f"sighting {self.name!r} (direction): needs az_deg and el_deg")
        if not math.isnan(self.sigma_deg) and not 0.0 < self.sigma_deg <= 30.0:
            raise ValueError(f"sighting {self.name!r}: sigma_deg={self.sigma_deg!r}: allowed 0..30")

    @property
    def label(self) -> str:
        return self.name or self.kind

    def to_dict(self) -> dict:
        """Only the fields that matter for its kind (for writing files)."""
        d = {"kind": self.kind}
        if self.name:
            d["name"] = self.name
        if self.kind in ("landmark", "beacon"):
            d.update(lat_deg=self.lat_deg, lon_deg=self.lon_deg, alt_m=self.alt_m, alt_datum=self.alt_datum)
            if self.pos_sigma_m:
                d["pos_sigma_m"] = self.pos_sigma_m
        if self.kind == "sun":
            d.update(t_utc=self.t_utc, pressure_hpa=self.pressure_hpa, temp_c=self.temp_c)
        if self.kind == "direction":
            d.update(az_deg=self.az_deg, el_deg=self.el_deg)
        d.update(el_shaft_rad=self.el_shaft_rad, az_shaft_rad=self.az_shaft_rad)
        if not math.isnan(self.sigma_deg):
            d["sigma_deg"] = self.sigma_deg
        return d


_SIGHTING_FIELDS = {f.name: f.type for f in fields(Sighting)}


def _shown(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else f"{r[:40]}...({len(r)} characters)"


def _number(v, key: str) -> float:
    """A finite number from a TOML value or CSV text; ValueError naming the key."""
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError(f"{key}={_shown(v)}: expected a number")
    try:
        x = float(v)
    except (ValueError, OverflowError):
        raise ValueError(f"{key}={_shown(v)}: expected a number") from None
    if not math.isfinite(x) and not (isinstance(v, str) and v.strip().lower() == "nan"):
        raise ValueError(f"{key}={_shown(v)}: expected a finite number")
    return x


def sighting_from_dict(d: dict, where: str = "") -> Sighting:
    """A sighting from a TOML table or CSV row: unknown keys are refused;
    *_deg shaft angles (el_shaft_deg, az_shaft_deg) are accepted too. Every
    refusal is a ValueError naming the key, the value and what is allowed."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}expected a table ([[sighting]] with kind, el_shaft_rad, "
                         f"az_shaft_rad, ...), got {_shown(d)}")
    kw = {}
    for k, v in d.items():
        if v is None or (isinstance(v, str) and v.strip() == "" and k != "name"):
            continue
        if k in ("el_shaft_deg", "az_shaft_deg"):
            k, v = k.replace("_deg", "_rad"), _number(v, f"{where}{k}") * DEG
        if k not in _SIGHTING_FIELDS:
            raise ValueError(f"{where}{k}: unknown key; allowed: {', '.join(sorted(_SIGHTING_FIELDS))}, "
                             f"el_shaft_deg, az_shaft_deg")
        typ = _SIGHTING_FIELDS[k]
        if typ in ("float", float):
            v = _number(v, f"{where}{k}")
        else:
            if not isinstance(v, (str, int, float)) or isinstance(v, bool) and k != "name":
                raise ValueError(f"{where}{k}={_shown(v)}: expected text")
            v = str(v)
        kw[k] = v
    for req in ("kind", "el_shaft_rad", "az_shaft_rad"):
        if req not in kw:
            raise ValueError(f"{where}{req}: missing")
    try:
        return Sighting(**kw)
    except ValueError as e:
        raise ValueError(f"{where}{e}") from None


def read_sightings(text: str, fmt: str = "toml") -> tuple[list[Sighting], dict]:
    """Parse a sightings file. Returns (sightings, site table or {}).

    TOML: `[[sighting]]` tables, optionally a `[site]` table (Site fields);
    CSV: a header row naming the columns (same keys), one sighting a row."""
    if fmt == "csv":
        try:
            rows = list(csv.DictReader(io.StringIO(text)))
        except csv.Error as e:
            raise ValueError(f"not a readable CSV file: {e} (a field is limited to "
                             f"{csv.field_size_limit()} characters)") from None
        out = []
        for i, r in enumerate(rows):
            if None in r:
                raise ValueError(f"row {i + 2}: more fields than the header names")
            out.append(sighting_from_dict(r, f"row {i + 2}: "))
        return out, {}
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"not valid TOML: {e}") from None
    for k in data:
        if k not in ("sighting", "site"):
            raise ValueError(f"{k}: unknown table; a sightings file has [[sighting]] tables and an "
                             f"optional [site]")
    rows = data.get("sighting", [])
    if not isinstance(rows, list):
        raise ValueError("sighting: expected [[sighting]] tables")
    site = data.get("site", {})
    if not isinstance(site, dict):
        raise ValueError(f"site={_shown(site)}: expected a table [site]")
    return [sighting_from_dict(r, f"sighting {i + 1}: ") for i, r in enumerate(rows)], dict(site)


def sighting_toml(s: Sighting, comment: str = "") -> str:
    """A `[[sighting]]` block to append to a TOML sightings file."""
    lines = ["", "[[sighting]]"]
    if comment:
        lines.insert(1, f"# {comment}")
    for k, v in s.to_dict().items():
        lines.append(f"{k} = {tomlkit.item(v).as_string()}")   # nan is TOML too: an unset field
    return "\n".join(lines) + "\n"


CSV_COLUMNS = ("kind", "name", "lat_deg", "lon_deg", "alt_m", "alt_datum", "pos_sigma_m", "t_utc",
               "az_deg", "el_deg", "el_shaft_rad", "az_shaft_rad", "sigma_deg", "pressure_hpa", "temp_c")


def sighting_csv_row(s: Sighting) -> dict:
    d = s.to_dict()
    return {c: d.get(c, "") for c in CSV_COLUMNS}


def reference_direction(s: Sighting, site: Site, pivot_enu_m=(0.0, 0.0, 0.0)) -> tuple:
    """(unit ENU direction from the pivot, reference sigma (rad), range m or nan)."""
    if s.kind in ("landmark", "beacon"):
        alt_hae = s.alt_m if s.alt_datum == "hae" else site.msl_to_hae(s.alt_m)
        d = site.geodetic_to_enu(s.lat_deg, s.lon_deg, alt_hae) - np.asarray(pivot_enu_m, dtype=float)
        rng = float(np.linalg.norm(d))
        if rng < 1.0:
            raise ValueError(f"sighting {s.label!r}: the reference is {rng:.2f} m from the pivot")
        return d / rng, math.atan2(s.pos_sigma_m, rng), rng
    if s.kind == "sun":
        sp = sun_position(s.t_utc, site.lat_deg, site.lon_deg, s.pressure_hpa, s.temp_c)
        return sp.unit_enu(), 0.0, math.nan
    return az_el_to_unit_enu(s.az_deg * DEG, s.el_deg * DEG), 0.0, math.nan


# =============================================================================
# 4. Alignment solve
# =============================================================================
GEOMETRY_DILUTION_WARN = 5.0   # a combination this many times worse than the noise allows: geometry
BASE_PARAMS = ("az_offset_rad", "el_offset_rad", "tilt_east_rad", "tilt_north_rad")
SCALE_PARAMS = ("az_scale", "el_scale")


def _base_angles(u: np.ndarray, te: float, tn: float) -> tuple:
    """Unit ENU rows -> (el_b, az_b) in the base frame tilted by R_be = Rx(te) Ry(tn)
    (exactly common/pointing/mount.py)."""
    ce, se, cn, sn = math.cos(te), math.sin(te), math.cos(tn), math.sin(tn)
    r = np.array([[cn, 0.0, sn], [se * sn, ce, -se * cn], [-ce * sn, se, ce * cn]])
    b = u @ r          # rows of R_eb u = (R_be^T u)^T = u^T R_be
    return np.arctan2(b[:, 2], np.hypot(b[:, 0], b[:, 1])), np.arctan2(b[:, 0], b[:, 1])


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class SightingResidual:
    name: str
    kind: str
    d_el_deg: float          # measured - model, elevation
    d_xel_deg: float         # cross-elevation (azimuth x cos el)
    total_deg: float
    sigma_deg: float
    normalised: float        # total / sigma
    az_deg: float            # reference direction
    el_deg: float


@dataclass
class AlignResult:
    params: MountParams | None
    fitted: tuple
    values: dict
    std: dict                 # posterior 1-sigma per fitted parameter (rad or ratio)
    residuals: list
    rms_deg: float
    chi2: float
    dof: int
    variance_factor: float
    warnings: list = field(default_factory=list)
    unobservable: list = field(default_factory=list)  # (combination text, data-only sigma deg)
    sign_check: dict = field(default_factory=dict)
    cov: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.params is not None


def _combination(names, v) -> str:
    terms = [(abs(c), c, n) for c, n in zip(v, names) if abs(c) >= 0.15]
    terms.sort(reverse=True)
    out = []
    for i, (_, c, n) in enumerate(terms):
        sign = "-" if c < 0 else ("+" if i else "")
        out.append(f"{sign}{abs(c):.2f} {n}")
    return " ".join(out)


def _fit(u, meas_el, meas_az, w, base: MountParams, names, priors, max_iter=100):
    """Weighted least squares within the mount model's bounds (scipy's trust-region
    reflective solver). Returns (x, J_data, J_full, r_data_fn, cost)."""
    p0 = {n: getattr(base, n) for n in ("az_offset_rad", "el_offset_rad", "tilt_east_rad", "tilt_north_rad",
                                         "az_scale", "el_scale")}
    ks_el_sign = base.el_sign
    ks_az_sign = base.az_sign

    def unpack(x):
        q = dict(p0)
        q.update(zip(names, x))
        return q

    def resid(x):
        q = unpack(x)
        el_b, az_b = _base_angles(u, q["tilt_east_rad"], q["tilt_north_rad"])
        el_meas_b = q["el_offset_rad"] + meas_el / (ks_el_sign * q["el_scale"])
        az_meas_b = q["az_offset_rad"] + meas_az / (ks_az_sign * q["az_scale"])
        r_el = (el_meas_b - el_b) * w
        r_az = _wrap(az_meas_b - az_b) * np.cos(el_b) * w
        return np.concatenate([r_el, r_az])

    def full(x):
        r = resid(x)
        pr = [(x[i] - mu) / sg for i, (mu, sg) in enumerate(priors) if sg is not None]
        return np.concatenate([r, np.asarray(pr, dtype=float)])

    def jac(fn, x):
        f0 = fn(x)
        J = np.empty((f0.size, x.size))
        for i in range(x.size):
            h = 1e-7 * max(1.0, abs(x[i]))
            xp, xm = x.copy(), x.copy()
            xp[i] += h
            xm[i] -= h
            J[:, i] = (fn(xp) - fn(xm)) / (2 * h)
        return J

    x = np.array([p0[n] for n in names], dtype=float)
    # the mount model's ranges (common/pointing/mount.py): the fit stays inside them
    # (an upside-down base, tilt pi, would otherwise fit flipped signs)
    bounds = {"tilt_east_rad": (-0.2, 0.2), "tilt_north_rad": (-0.2, 0.2), "az_scale": (0.5, 2.0),
              "el_scale": (0.5, 2.0), "el_offset_rad": (-math.pi / 2, math.pi / 2)}
    lo = np.array([bounds.get(n, (-math.inf, math.inf))[0] for n in names])
    hi = np.array([bounds.get(n, (-math.inf, math.inf))[1] for n in names])
    # inside the bounds (strictly: the trust-region reflective method starts from an interior point)
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    x = np.clip(x, lo + 1e-9 * span, hi - 1e-9 * span)
    sol = least_squares(full, x, jac=lambda z: jac(full, z), bounds=(lo, hi), method="trf",
                        x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=50 * max_iter)
    x = sol.x
    cost = float(np.sum(full(x) ** 2))
    return x, jac(resid, x), jac(full, x), resid, cost


def solve_mount(sightings, site: Site, pivot_enu_m=(0.0, 0.0, 0.0), base: MountParams | None = None, *,
                fit_tilt: bool = True, fit_scale: bool = False, tilt_prior_rad: float = 0.1,
                scale_prior: float = 0.1, warn_std_deg: float = 0.1, outlier_sigma: float = 3.7,
                check_signs: bool = True) -> AlignResult:
    """Fit the mount model to sightings (module docstring). `base` gives the
    signs (and the values of parameters not fitted)."""
    base = base or MountParams()
    sightings = list(sightings)
    names = list(BASE_PARAMS if fit_tilt else BASE_PARAMS[:2])
    if fit_scale:
        names += list(SCALE_PARAMS)
    warnings: list[str] = []
    n = len(sightings)
    if n == 0:
        raise ValueError("no sightings")
    dirs, sig, labels, kinds = [], [], [], []
    for s in sightings:
        u, s_ref, rng = reference_direction(s, site, pivot_enu_m)
        s_pt = (s.sigma_deg if not math.isnan(s.sigma_deg) else DEFAULT_SIGMA_DEG[s.kind]) * DEG
        dirs.append(u)
        sig.append(math.hypot(s_pt, s_ref))
        labels.append(s.label)
        kinds.append(s.kind)
        if math.isfinite(rng) and rng < 30.0:
            warnings.append(f"sighting {s.label!r} is only {rng:.1f} m away: the pivot offset and the "
                            f"camera's offset from the pivot matter; sight references 100 m or more away")
        if s.kind == "sun":
            sp = sun_position(s.t_utc, site.lat_deg, site.lon_deg, s.pressure_hpa, s.temp_c)
            if sp.el_deg < 0.0:
                warnings.append(f"sighting {s.label!r}: the sun is {sp.el_deg:.2f} deg below the horizon "
                                f"at {s.t_utc}: wrong time or time zone?")
            elif sp.el_deg < 5.0:
                warnings.append(f"sighting {s.label!r}: the sun is only {sp.el_deg:.1f} deg up: refraction "
                                f"is uncertain there (+-0.1 deg)")
    u = np.array(dirs)
    sig = np.array(sig)
    w = 1.0 / sig
    meas_el = np.array([s.el_shaft_rad for s in sightings])
    meas_az = np.array([s.az_shaft_rad for s in sightings])
    ref_az = np.degrees(np.arctan2(u[:, 0], u[:, 1])) % 360.0
    ref_el = np.degrees(np.arctan2(u[:, 2], np.hypot(u[:, 0], u[:, 1])))
    # starting values: circular mean of the azimuth offsets, mean elevation offset
    base0 = replace(base, tilt_east_rad=0.0 if fit_tilt else base.tilt_east_rad,
                    tilt_north_rad=0.0 if fit_tilt else base.tilt_north_rad,
                    az_scale=1.0 if fit_scale else base.az_scale, el_scale=1.0 if fit_scale else base.el_scale)
    el_b0, az_b0 = _base_angles(u, base0.tilt_east_rad, base0.tilt_north_rad)
    d_az = az_b0 - meas_az / (base.az_sign * base0.az_scale)
    base0 = replace(base0, az_offset_rad=float(math.atan2(np.mean(np.sin(d_az)), np.mean(np.cos(d_az)))),
                    el_offset_rad=float(np.clip(np.mean(el_b0 - meas_el / (base.el_sign * base0.el_scale)),
                                                -1.5, 1.5)))
    priors = []
    for nm in names:
        if nm.startswith("tilt"):
            priors.append((0.0, tilt_prior_rad))
        elif nm.endswith("scale"):
            priors.append((1.0, scale_prior))
        else:
            priors.append((0.0, None))
    x, J_data, J_full, resid, _ = _fit(u, meas_el, meas_az, w, base0, names, priors)
    r = resid(x)
    chi2 = float(np.sum(r ** 2))
    dof = 2 * n - len(names)
    vf = chi2 / dof if dof > 0 else math.nan
    scale = max(vf, 1.0) if dof > 0 else 1.0
    A_full = J_full.T @ J_full
    cov = np.linalg.inv(A_full) * scale
    std = {nm: float(math.sqrt(cov[i, i])) for i, nm in enumerate(names)}
    values = {nm: float(x[i]) for i, nm in enumerate(names)}
    # observability from the data alone -----------------------------------------
    unobs = []
    A = J_data.T @ J_data
    lam, vec = np.linalg.eigh(A)
    lam_max = float(max(lam.max(), 1e-300))
    # geometric dilution: a combination's sigma against what n sightings of median sigma give
    sig_med = float(np.median(sig))
    for i in range(len(names)):
        li = float(lam[i])
        sd = math.inf if li <= lam_max * 1e-12 else math.sqrt(scale / li)
        if sd <= warn_std_deg * DEG:
            continue
        comb = _combination(names, vec[:, i])
        dilution = sd * math.sqrt(n) / (sig_med * math.sqrt(scale))
        if math.isinf(sd):
            unobs.append((comb, math.inf))
            warnings.append(f"the geometry cannot determine {comb} (no information in the sightings)")
        elif dilution > GEOMETRY_DILUTION_WARN:
            unobs.append((comb, math.degrees(sd)))
            warnings.append(f"the geometry determines {comb} only to {math.degrees(sd):.2f} deg "
                            f"({dilution:.0f} x the sightings' noise): add sightings in other directions")
        else:
            warnings.append(f"{comb} is determined to {math.degrees(sd):.2f} deg (> {warn_std_deg:g} deg) by "
                            f"the sightings' noise ({math.degrees(sig_med):.2f} deg each): zoom in, "
                            f"sight more carefully or add sightings")
    for i, nm in enumerate(names):
        mu, sg = priors[i]
        if sg is not None and std[nm] > 0.5 * sg:
            warnings.append(f"{nm} is set by its prior ({mu:g} +- {sg:g}), not by the sightings: "
                            + ("assumed level" if nm.startswith("tilt") else "assumed exact"))
    # hints about the geometry
    if n > 1:
        srt = np.sort(ref_az)
        gaps = np.diff(np.concatenate([srt, srt[:1] + 360.0]))
        az_span = 360.0 - float(np.max(gaps))
    else:
        az_span = 0.0
    if fit_tilt and az_span < 60.0:
        warnings.append(f"all sightings lie within {az_span:.0f} deg of azimuth: the base tilt is not "
                        f"observable there; sight references at azimuths at least 90 deg apart "
                        f"(3 or more around the horizon)")
    if fit_scale and float(np.ptp(ref_el)) < 10.0:
        warnings.append(f"the sightings span only {float(np.ptp(ref_el)):.1f} deg of elevation: el_scale "
                        f"needs references at different elevations (the sun high, a landmark low)")
    if 2 * n < len(names):
        warnings.append(f"{n} sighting(s) give {2 * n} equations for {len(names)} parameters")
    # residuals per sighting
    el_b, az_b = _base_angles(u, *(values.get("tilt_east_rad", base0.tilt_east_rad),
                                   values.get("tilt_north_rad", base0.tilt_north_rad)))
    res = []
    for i in range(n):
        d_el = r[i] / w[i]
        d_x = r[n + i] / w[i]
        tot = math.hypot(d_el, d_x)
        res.append(SightingResidual(labels[i], kinds[i], math.degrees(d_el), math.degrees(d_x),
                                    math.degrees(tot), math.degrees(sig[i]), tot / sig[i],
                                    float(ref_az[i]), float(ref_el[i])))
        if dof > 0 and tot / sig[i] > outlier_sigma:
            warnings.append(f"sighting {labels[i]!r}: residual {math.degrees(tot):.3f} deg is "
                            f"{tot / sig[i]:.1f} sigma: mis-sighted, wrong reference or wrong time?")
    rms = math.degrees(math.sqrt(np.mean([(q.d_el_deg * DEG) ** 2 + (q.d_xel_deg * DEG) ** 2 for q in res])))
    # the result as MountParams
    kw = {nm: values[nm] for nm in names}
    kw["az_offset_rad"] = wrap_pi(kw["az_offset_rad"])
    params = None
    try:
        params = replace(base0, **kw)
    except ValueError as e:
        warnings.append(f"the fit is outside the mount model's range: {e}; level the mount and check "
                        f"the signs and the sightings")
    for nm, (lo_b, hi_b) in (("tilt_east_rad", (-0.2, 0.2)), ("tilt_north_rad", (-0.2, 0.2)),
                             ("az_scale", (0.5, 2.0)), ("el_scale", (0.5, 2.0))):
        if nm in values and not lo_b + 1e-9 < values[nm] < hi_b - 1e-9:
            warnings.append(f"{nm} = {values[nm]:.4g} is at the model's limit ({lo_b:g}..{hi_b:g}): the "
                            f"sightings do not fit this mount model (signs? an inverted mount? "
                            f"a bad sighting?)")
    out = AlignResult(params, tuple(names), values, std, res, rms, chi2, dof, vf, warnings, unobs, {}, cov)
    if check_signs and n >= 2:
        rms_by = {}
        for s_az in (1, -1):
            for s_el in (1, -1):
                if (s_az, s_el) == (base.az_sign, base.el_sign):
                    rms_by[(s_az, s_el)] = rms
                    continue
                alt = solve_mount(sightings, site, pivot_enu_m, replace(base, az_sign=s_az, el_sign=s_el),
                                  fit_tilt=fit_tilt, fit_scale=fit_scale, tilt_prior_rad=tilt_prior_rad,
                                  scale_prior=scale_prior, warn_std_deg=warn_std_deg, check_signs=False)
                rms_by[(s_az, s_el)] = alt.rms_deg if alt.ok else math.inf
        out.sign_check = rms_by
        best = min(rms_by, key=rms_by.get)
        if best != (base.az_sign, base.el_sign) and rms_by[best] < 0.25 * rms and \
                rms > 3.0 * float(np.median(np.degrees(sig))):
            warnings.insert(0, f"the signs look wrong: az_sign={best[0]}, el_sign={best[1]} fits with RMS "
                            f"{rms_by[best]:.3f} deg against {rms:.3f} deg; set [mount] az_sign/el_sign "
                            f"and solve again")
    return out


def mount_table(params: MountParams) -> dict:
    """The [mount] table for the host configuration."""
    return {f.name: getattr(params, f.name) for f in fields(MountParams)}
