"""The configurations the tracking benchmark compares, and the original's flat earth.

A `TrackerConfig` is everything on the ground (and the beacon's frame
version) that differs between the systems compared; the scenario (truth,
GPS errors, link, gimbal plant) is shared, so every configuration sees the
same GPS errors and link events for a seed (common random numbers).

- `ours()`: the defaults of common/ (EstimatorParams, PointingParams,
  SafetyParams, the estimator service's v1_latency_s) with our beacon's v2
  frames (GPS time): exactly what every service and `tracker sim` run.
- `original(lead_s)`: the original ground station as its paper and code
  describe it: v1 frames stamped at arrival with no latency correction,
  flat-earth geometry, the 6-state EKF with its defaults, a fixed lead
  pos + vel x lead_s and a critically damped filter at wn = 6 rad/s, no
  feed-forward. Every parameter is pinned here, so changing our defaults
  never changes the original.
- `gimbal_floor()`: no estimation at all: the gimbal is commanded straight at
  the true target (same safety gate, same plant).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from common.estimation.ekf import EstimatorParams
from common.estimation.fixes import V1_LATENCY_S_DEFAULT
from common.estimation.fusion import FusionParams
from common.pointing.law import PointingParams
from common.pointing.safety_gate import SafetyParams
from common.zoom import LockedZoomParams

KINDS = ("tracker", "gimbal_floor", "optical")
GEOMETRIES = ("wgs84", "flat")


@dataclass(frozen=True)
class TrackerConfig:
    """One configuration under test.

    name: short id (table rows, cache keys); label: text for the reader;
    frames_version: the beacon's frame version (1 or 2; None = the
    scenario's); geometry: "wgs84" (exact, common.geodesy.Site) or "flat"
    (the original's flat earth, FlatEarthSite); v1_latency_s: what the
    estimator subtracts from v1 arrival times; estimator / pointing /
    safety: the cores' parameters; kind: "tracker", "gimbal_floor" or
    "optical" (the camera in the loop, bench/tracking/optical.py; fusion,
    locked_zoom and scene_overrides apply to it); source: the
    target's telemetry ("mrs" the beacon, "mavlink", "adsb") and
    source_rate_hz its position rate (0 = the source's default)."""

    name: str
    label: str
    frames_version: int | None = 2
    geometry: str = "wgs84"
    v1_latency_s: float = V1_LATENCY_S_DEFAULT
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    pointing: PointingParams = field(default_factory=PointingParams)
    safety: SafetyParams = field(default_factory=lambda: SafetyParams(start_armed=True))
    kind: str = "tracker"
    fusion: FusionParams | None = None
    locked_zoom: LockedZoomParams | None = None
    scene_overrides: tuple = ()      # (("stamp_jitter_s", 0.02), ...) on the scenario's OpticalScene
    source: str = "mrs"
    source_rate_hz: float = 0.0
    zoom_uncertainty: bool = True    # the zoom capped by the setpoint's sigma_rad (ours; not the original's)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind={self.kind!r}: allowed {', '.join(KINDS)}")
        if self.geometry not in GEOMETRIES:
            raise ValueError(f"geometry={self.geometry!r}: allowed {', '.join(GEOMETRIES)}")
        if self.frames_version not in (None, 1, 2):
            raise ValueError(f"frames_version={self.frames_version!r}: allowed 1, 2 or None")

    def key(self) -> dict:
        """Everything that determines its results (for the cache key); not the label."""
        d = asdict(self)
        d.pop("label")
        if d["source"] == "mrs":      # the beacon: keys (and cached results) as before sources existed
            d.pop("source")
            d.pop("source_rate_hz")
        if d["zoom_uncertainty"]:
            d.pop("zoom_uncertainty")
        return d


def ours(**pointing_overrides) -> TrackerConfig:
    """Our defaults (optionally with PointingParams overrides, for sweeps)."""
    p = replace(PointingParams(), **pointing_overrides) if pointing_overrides else PointingParams()
    name = "ours" if not pointing_overrides else "ours[" + ",".join(
        f"{k}={v}" for k, v in sorted(pointing_overrides.items())) + "]"
    return TrackerConfig(name=name, label="ours (defaults, v2 frames)", frames_version=2,
                         geometry="wgs84", v1_latency_s=V1_LATENCY_S_DEFAULT,
                         estimator=EstimatorParams(), pointing=p)


def ours_outage_off() -> TrackerConfig:
    """Ours with the outage handling of issue 27 switched off: no re-seed on
    reacquisition, no following a lost track's prediction, the estimator
    restarting from the first fix after lost_after_s, its prediction going straight
    on past the acceleration horizon (the behaviour before)."""
    return replace(ours(), name="ours[outage handling off]", label="ours, outage handling off",
                   estimator=replace(EstimatorParams(), outage_memory_s=0.0, turn_horizon_s=0.0),
                   pointing=replace(PointingParams(), reacquire_reseed=False, follow_lost_s=0.0))


def ours_on(source: str, rate_hz: float, estimator: EstimatorParams | None = None,
            label: str = "") -> TrackerConfig:
    """Ours following another telemetry source at rate_hz (the estimator's
    defaults unless given: e.g. the ADS-B tuning)."""
    return replace(ours(), name=f"ours-{source}-{rate_hz:g}hz",
                   label=label or f"ours, {source} {rate_hz:g} Hz", frames_version=None,
                   source=source, source_rate_hz=float(rate_hz),
                   estimator=estimator or EstimatorParams())


def ours_with(name: str, label: str, *, estimator: EstimatorParams | None = None,
              frames_version: int | None = 2, **pointing_overrides) -> TrackerConfig:
    """A variant of ours (experiments, sweeps)."""
    return replace(ours(), name=name, label=label, frames_version=frames_version,
                   estimator=estimator or EstimatorParams(),
                   pointing=replace(PointingParams(), **pointing_overrides))


# The original ground station's estimator: the 6-state constant-velocity EKF
# as it shipped (our TrackFilter was built to its description; these are its
# values, every field pinned so that tuning our defaults never moves the
# baseline; tests/test_tracking_bench.py fails when EstimatorParams grows a
# field this table does not name).
ORIGINAL_ESTIMATOR_VALUES = dict(
    q_accel_h_m2_s3=1.0, q_accel_v_m2_s3=0.5, r_pos_h_m2=4.0, r_pos_v_m2=16.0,
    r_vel_h_m2_s2=0.04, r_vel_v_m2_s2=0.09, hdop_threshold=2.0, hdop_exponent=2.0,
    use_reported_accuracy=True, r_pos_min_m2=0.25, r_vel_min_m2_s2=0.0025,
    mahalanobis_d2_max=14.16, accel_max_mps2=5.0 * 9.80665, accel_min_dt_s=0.05,
    range_max_m=20_000.0, init_fixes=3, init_vel_var_m2_s2=100.0, coast_after_s=0.5,
    lost_after_s=5.0, history_s=2.0, max_future_s=0.2, repeat_tol_s=0.0005,
    accel_tau_s=0.0, accel_horizon_s=2.0,   # constant velocity: no manoeuvre-aware mean
    outage_memory_s=0.0,                     # a fix after lost_after_s restarts the track
    turn_horizon_s=0.0,                      # and its prediction goes straight on
    turn_steady_tau_s=3.0, turn_steady_rel=0.2, turn_q_scale=1.0,   # (no turn: these do nothing)
    reacquire_cov_fixes=0, reacquire_cov_d2_max=7.81)   # (no reacquisition: these do nothing)
ORIGINAL_ESTIMATOR = EstimatorParams(**ORIGINAL_ESTIMATOR_VALUES)

ORIGINAL_WN_RAD_S = 6.0
ORIGINAL_SHIPPED_LEAD_S = 0.3      # the cap of its UI spinbox
ORIGINAL_RECOMMENDED_LEAD_S = 0.5  # the middle of its recommended 0.4-0.7 s
ORIGINAL_SWEEP_LEADS_S = tuple(round(0.05 * k, 2) for k in range(21))  # 0 .. 1 s


def original_pointing_values(lead_s: float) -> dict:
    return dict(
        latency_s=lead_s, lead_mode="fixed", wn_rad_s=ORIGINAL_WN_RAD_S, pivot_e_m=0.0,
        pivot_n_m=0.0, pivot_u_m=0.0, el_zenith_rad=math.radians(85.0), zenith_az_rate_rad_s=1.0,
        staleness_s=0.3, follow_initialising=False, rate_feedforward=False, gimbal_lag_s=0.0,
        min_range_m=1.0,
        # it holds when the track is lost and resumes from the hold at its tracking bandwidth
        reacquire_reseed=False, reacquire_wn_rad_s=12.0, reacquire_rate_el_rad_s=1.8,
        reacquire_rate_az_rad_s=2.7, reacquire_coast_s=1.0, reacquire_coast_min_error_rad=0.0,
        follow_lost_s=0.0)


def original_pointing(lead_s: float) -> PointingParams:
    return PointingParams(**original_pointing_values(lead_s))


def original(lead_s: float, name: str | None = None, label: str | None = None) -> TrackerConfig:
    return TrackerConfig(
        name=name or f"orig@{lead_s:.2f}",
        label=label or f"original, lead {lead_s:.2f} s",
        frames_version=1, geometry="flat", v1_latency_s=0.0,
        estimator=ORIGINAL_ESTIMATOR, pointing=original_pointing(lead_s),
        safety=SafetyParams(start_armed=True), zoom_uncertainty=False)


def optical(name: str = "optical", label: str = "ours + camera (optical fusion, locked zoom)",
            *, fusion: FusionParams | None = None, locked_zoom: LockedZoomParams | None = None,
            **scene_overrides) -> TrackerConfig:
    """Our defaults with the camera in the loop: the GPS-bias filter fed by the
    detector's bearings and the zoom floor while locked (common/ defaults)."""
    return replace(ours(), name=name, label=label, kind="optical",
                   fusion=fusion or FusionParams(), locked_zoom=locked_zoom or LockedZoomParams(),
                   scene_overrides=tuple(sorted(scene_overrides.items())))


def gimbal_floor() -> TrackerConfig:
    return TrackerConfig(name="floor-gimbal", label="gimbal floor: commanded at the true target",
                         frames_version=None, kind="gimbal_floor")


# -- the original's flat earth -------------------------------------------------


class FlatEarthSite:
    """The original's flat-earth geometry, with the interface FixConverter uses.

    east = (lon - lon0) * N cos(lat0), north = (lat - lat0) * M, up = h - h0,
    with the WGS-84 radii of curvature M (meridian) and N (prime vertical)
    at the site: a tangent plane with no curvature drop and no rotation of
    the local frame. At the suite's ranges (< 1 km) it differs from exact
    WGS-84 by centimetres (the curvature drop is r^2 / 2R = 8 cm at 1 km):
    what the original loses is timing, not geometry; it is reproduced
    because the issue asks for the original as it is.
    Velocities are taken as they come (NED at the beacon = NED at the site)."""

    def __init__(self, site):
        self._site = site
        a, f = 6378137.0, 1.0 / 298.257223563
        e2 = f * (2.0 - f)
        lat0 = math.radians(site.lat_deg)
        s2 = math.sin(lat0) ** 2
        self._m = a * (1.0 - e2) / (1.0 - e2 * s2) ** 1.5
        self._n_cos = a / math.sqrt(1.0 - e2 * s2) * math.cos(lat0)
        self.lat_deg = site.lat_deg
        self.lon_deg = site.lon_deg

    @property
    def alt_hae_m(self) -> float:
        return self._site.alt_hae_m

    def msl_to_hae(self, alt_msl_m):
        return self._site.msl_to_hae(alt_msl_m)

    def geodetic_to_enu(self, lat_deg, lon_deg, alt_hae_m):
        import numpy as np
        e = math.radians(lon_deg - self.lon_deg) * self._n_cos
        n = math.radians(lat_deg - self.lat_deg) * self._m
        return np.array([e, n, alt_hae_m - self._site.alt_hae_m])

    def ned_to_enu_vector_at(self, lat_deg, lon_deg, vn, ve, vd):
        import numpy as np
        return np.array([ve, vn, -vd], dtype=float)
