"""Field set-up cores (pure): site survey, sun position, sightings, mount alignment solve.

No I/O here except parsing text handed in; `services/align/cli.py` is the
shell (`tracker align survey|sight|solve`). Conventions as everywhere
(docs/conventions.md): ENU at the site, azimuth clockwise from true north,
elevation up from the local horizontal, radians in the cores (degrees only
in human-facing fields that say so: `*_deg`).

1. Survey (`survey_enu`, `survey_fixes`): the mean of N seconds of beacon
   fixes with an uncertainty honest about correlated GPS errors (survey.py).
2. Sun position (`sun_position`): NOAA / Meeus with refraction (sun.py).
3. Sightings (`Sighting`, `read_sightings`, `reference_direction`): a
   reference direction and the shaft angles measured on it (sightings.py).
4. Alignment solve (`solve_mount`): the mount model fitted to sightings,
   with observability and outlier reports (solve.py).

Each module's docstring has the method.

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
