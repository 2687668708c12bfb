"""4. Alignment solve (`solve_mount`): weighted least squares (scipy's
   trust-region reflective solver, within the mount model's bounds) of the
   mount model of common/pointing/mount.py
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

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy.optimize import least_squares

from common.align.sightings import DEFAULT_SIGMA_DEG, reference_direction
from common.align.sun import sun_position
from common.align.units import DEG
from common.geodesy import Site
from common.pointing.mount import MountParams, wrap_pi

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
