"""1. Survey (`survey_enu`, `survey_fixes`)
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from common.geodesy import Site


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
