"""Exact WGS-84 geometry at a ground-station site.

Conventions (docs/conventions.md): ENU at the site (x east, y north, z up),
metres; heights say their datum. WGS-84 maths needs height above the
ellipsoid (HAE); a height given above mean sea level (MSL) is converted
once, here, with the site's geoid separation N (HAE = MSL + N), which comes
from configuration.

The forward path (geodetic -> ECEF -> ENU) is closed form and vectorised;
the reverse (ECEF -> geodetic) uses pymap3d's exact solution. Scalar
inputs take a pure-math path (`Site.geodetic_to_enu_tuple`,
`Site.ned_to_enu_vector_at_tuple`: the same formulas, ~10x faster than
numpy on 3-vectors; tests/test_replay_hot_paths.py checks them against the array
path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

HEIGHT_DATUMS = ("hae", "msl")

NAN = float("nan")
_SCALARS = (float, int, np.float64)  # exact types that take the pure-math path


def geodetic_to_ecef(lat_deg, lon_deg, alt_hae_m):
    """WGS-84 geodetic (degrees, metres above the ellipsoid) -> ECEF metres.

    Accepts scalars or numpy arrays; returns (x, y, z)."""
    lat = np.radians(lat_deg)
    lon = np.radians(lon_deg)
    sin_lat = np.sin(lat)
    cos_lat = np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    x = (n + alt_hae_m) * cos_lat * np.cos(lon)
    y = (n + alt_hae_m) * cos_lat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + alt_hae_m) * sin_lat
    return x, y, z


def ecef_to_geodetic(x_m, y_m, z_m):
    """ECEF metres -> (lat_deg, lon_deg, alt_hae_m), exact (pymap3d)."""
    lat, lon, alt = pymap3d.ecef2geodetic(x_m, y_m, z_m, deg=True)
    return lat, lon, alt


@dataclass(frozen=True)
class Site:
    """A ground-station position: the origin of the local ENU frame.

    `height_m` is measured above `height_datum` ("hae" or "msl");
    `geoid_sep_m` is the geoid undulation N at the site (HAE = MSL + N),
    needed whenever an MSL height is involved.
    """

    lat_deg: float
    lon_deg: float
    height_m: float
    height_datum: str = "hae"
    geoid_sep_m: float = 0.0
    _rot: np.ndarray = field(init=False, repr=False, compare=False)
    _ecef0: np.ndarray = field(init=False, repr=False, compare=False)
    _k: tuple = field(init=False, repr=False, compare=False)  # _rot row-major + _ecef0, floats

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat_deg <= 90.0) or not math.isfinite(self.lat_deg):
            raise ValueError(f"site lat_deg={self.lat_deg!r}: must be within -90..90")
        if not (-180.0 <= self.lon_deg <= 180.0) or not math.isfinite(self.lon_deg):
            raise ValueError(f"site lon_deg={self.lon_deg!r}: must be within -180..180")
        if self.height_datum not in HEIGHT_DATUMS:
            raise ValueError(f"site height_datum={self.height_datum!r}: allowed {HEIGHT_DATUMS}")
        if not math.isfinite(self.height_m) or not -1000.0 <= self.height_m <= 10000.0:
            raise ValueError(f"site height_m={self.height_m!r}: must be finite, -1000..10000")
        lat = math.radians(self.lat_deg)
        lon = math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        rot = np.array(
            [[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]], dtype=float
        )
        object.__setattr__(self, "_rot", rot)
        object.__setattr__(
            self, "_ecef0", np.array(geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_hae_m))
        )
        object.__setattr__(self, "_k", tuple(float(v) for v in rot.ravel()) +
                           tuple(float(v) for v in self._ecef0))

    @property
    def alt_hae_m(self) -> float:
        """Site height above the WGS-84 ellipsoid, metres."""
        if self.height_datum == "hae":
            return self.height_m
        return self.height_m + self.geoid_sep_m

    @property
    def alt_msl_m(self) -> float:
        """Site height above mean sea level, metres."""
        if self.height_datum == "msl":
            return self.height_m
        return self.height_m - self.geoid_sep_m

    def msl_to_hae(self, alt_msl_m):
        """Convert a height above MSL near the site to HAE with the site's N."""
        return alt_msl_m + self.geoid_sep_m

    def hae_to_msl(self, alt_hae_m):
        return alt_hae_m - self.geoid_sep_m

    # -- conversions ---------------------------------------------------
    def geodetic_to_enu(self, lat_deg, lon_deg, alt_hae_m) -> np.ndarray:
        """Geodetic (deg, deg, m HAE) -> ENU metres at the site.

        Scalars give shape (3,); arrays of length n give shape (n, 3)."""
        if type(lat_deg) in _SCALARS and type(lon_deg) in _SCALARS and type(alt_hae_m) in _SCALARS:
            return np.array(self.geodetic_to_enu_tuple(lat_deg, lon_deg, alt_hae_m))
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, alt_hae_m)
        d = np.stack([np.asarray(x) - self._ecef0[0], np.asarray(y) - self._ecef0[1],
                      np.asarray(z) - self._ecef0[2]], axis=-1)
        return d @ self._rot.T

    def geodetic_to_enu_tuple(self, lat_deg: float, lon_deg: float, alt_hae_m: float) -> tuple:
        """`geodetic_to_enu` for one point, pure math: (e, n, u) floats, metres."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22, x0, y0, z0 = self._k
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        try:
            sin_lat = math.sin(lat)
            cos_lat = math.cos(lat)
            cos_lon = math.cos(lon)
            sin_lon = math.sin(lon)
        except ValueError:  # an infinite angle: NaN, as numpy gives
            return (NAN, NAN, NAN)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
        dx = (n + alt_hae_m) * cos_lat * cos_lon - x0
        dy = (n + alt_hae_m) * cos_lat * sin_lon - y0
        dz = (n * (1.0 - WGS84_E2) + alt_hae_m) * sin_lat - z0
        return (dx * r00 + dy * r01 + dz * r02,
                dx * r10 + dy * r11 + dz * r12,
                dx * r20 + dy * r21 + dz * r22)

    def enu_to_geodetic(self, enu_m) -> tuple:
        """ENU metres at the site -> (lat_deg, lon_deg, alt_hae_m)."""
        enu = np.asarray(enu_m, dtype=float)
        ecef = enu @ self._rot + self._ecef0
        return ecef_to_geodetic(ecef[..., 0], ecef[..., 1], ecef[..., 2])

    def ned_to_enu_vector(self, vn, ve, vd):
        """A NED vector (e.g. velocity) at the beacon -> ENU components.

        Exact at the site; for a beacon within 20 km the local frames differ
        by < 0.2 deg, which is handled by `ned_to_enu_vector_at`."""
        return np.array([ve, vn, -vd], dtype=float)

    def ned_to_enu_vector_at(self, lat_deg, lon_deg, vn, ve, vd) -> np.ndarray:
        """A NED vector given at (lat, lon) rotated exactly into the site's ENU."""
        if type(vn) in _SCALARS and type(ve) in _SCALARS and type(vd) in _SCALARS:
            return np.array(self.ned_to_enu_vector_at_tuple(lat_deg, lon_deg, vn, ve, vd))
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # local ENU at the beacon -> ECEF, then ECEF -> site ENU
        e_loc = np.array([-so, co, 0.0])
        n_loc = np.array([-sl * co, -sl * so, cl])
        u_loc = np.array([cl * co, cl * so, sl])
        v_ecef = ve * e_loc + vn * n_loc - vd * u_loc
        return self._rot @ v_ecef

    def ned_to_enu_vector_at_tuple(self, lat_deg: float, lon_deg: float, vn: float, ve: float,
                                   vd: float) -> tuple:
        """`ned_to_enu_vector_at` for scalar components, pure math: (e, n, u) floats."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._k[:9]
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # ve * e_loc + vn * n_loc - vd * u_loc (local ENU at the beacon -> ECEF)
        vx = ve * -so + vn * (-sl * co) - vd * (cl * co)
        vy = ve * co + vn * (-sl * so) - vd * (cl * so)
        vz = ve * 0.0 + vn * cl - vd * sl
        # ECEF -> site ENU
        return (r00 * vx + r01 * vy + r02 * vz,
                r10 * vx + r11 * vy + r12 * vz,
                r20 * vx + r21 * vy + r22 * vz)


def enu_to_az_el_range(enu_m):
    """ENU vector(s) -> (azimuth_rad clockwise from north in (-pi, pi],
    elevation_rad from the local horizontal, range_m)."""
    enu = np.asarray(enu_m, dtype=float)
    e, n, u = enu[..., 0], enu[..., 1], enu[..., 2]
    horiz = np.hypot(e, n)
    return np.arctan2(e, n), np.arctan2(u, horiz), np.sqrt(horiz * horiz + u * u)


def az_el_to_unit_enu(az_rad, el_rad) -> np.ndarray:
    """Azimuth/elevation (rad) -> unit ENU direction vector(s)."""
    ce = np.cos(el_rad)
    return np.stack([ce * np.sin(az_rad), ce * np.cos(az_rad), np.sin(el_rad)], axis=-1)


def angle_between_rad(a, b):
    """Angle between direction vectors (rows), robust near 0 and pi."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)
