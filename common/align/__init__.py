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

4. Alignment solve (`solve_mount`): weighted least squares (scipy's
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

The package: `survey` (1), `sun` (2), `sightings` (3), `solve` (4); every
name is also importable from `common.align` itself.
"""

from common.align.sightings import (  # noqa: F401
    CSV_COLUMNS,
    DEFAULT_SIGMA_DEG,
    SIGHTING_KINDS,
    SUN_WARNING,
    Sighting,
    read_sightings,
    reference_direction,
    sighting_csv_row,
    sighting_from_dict,
    sighting_toml,
)
from common.align.solve import (  # noqa: F401
    BASE_PARAMS,
    GEOMETRY_DILUTION_WARN,
    SCALE_PARAMS,
    AlignResult,
    SightingResidual,
    mount_table,
    solve_mount,
)
from common.align.sun import (  # noqa: F401
    SUN_YEARS,
    SunPosition,
    julian_day,
    parse_utc,
    refraction_deg,
    sun_position,
)
from common.align.survey import (  # noqa: F401
    AxisStats,
    SurveyFix,
    SurveyParams,
    SurveyResult,
    gm_mean_factor,
    integrated_autocorr_time,
    survey_enu,
    survey_fixes,
    survey_site_table,
)
from common.align.units import DEG  # noqa: F401
