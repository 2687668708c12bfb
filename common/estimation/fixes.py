"""BeaconFix messages -> estimator inputs (pure).

The one place where a fix from the bus becomes an EKF measurement in the
site's ENU frame: exact WGS-84 at the site, the height's datum applied
once, the fix's sample time chosen (GPS time for v2, arrival minus the
configured link latency for v1, the stamp ingest gave for the other time
sources: "boot" for MAVLink, "receiver" for ADS-B), velocity rotated exactly from the beacon's
local frame into the site's. Used by the estimator service, log replay and
the benchmarks.

A fix with no height (a v1 altitude that saturated above 327 m MSL) is
fused horizontally only: its vertical measurement is the predicted height
with a SATURATED_V_ACC_M sigma.

The site may be a common.geodesy.Site (its pure-math scalar conversions,
`geodetic_to_enu_tuple` / `ned_to_enu_vector_at_tuple`, are used) or any
object with `geodetic_to_enu`, `ned_to_enu_vector_at`, `msl_to_hae` and
`alt_hae_m` (the tracking benchmark's flat earth).
"""

from __future__ import annotations

import math

from common import messages as M
from common.estimation.ekf import FixInput, new_fix_input
from common.geodesy import Site

SATURATED_V_ACC_M = 1000.0


# the beacon's v1 link latency the estimator subtracts from a v1 frame's arrival
# time (its default v1_latency_s; the tracking bench runs the same)
V1_LATENCY_S_DEFAULT = 0.010


class FixConverter:
    def __init__(self, site: Site, v1_latency_s: float):
        self.site = site
        self.v1_latency_s = v1_latency_s

    @property
    def site(self):
        return self._site

    @site.setter
    def site(self, site) -> None:
        self._site = site
        # the scalar fast path when the site has one, else its (array) methods
        self._g2e = getattr(site, "geodetic_to_enu_tuple", None) or site.geodetic_to_enu
        self._ned = getattr(site, "ned_to_enu_vector_at_tuple", None) or site.ned_to_enu_vector_at

    @staticmethod
    def needs_predicted_up(m: M.BeaconFix) -> bool:
        """Whether `convert` uses `predicted_up_m` for this fix (it carries no
        height, HAE or MSL): the caller predicts the track only then."""
        return math.isnan(m.alt_hae_m) and math.isnan(m.alt_msl_m)

    def convert(self, m: M.BeaconFix, predicted_up_m: float | None) -> FixInput:
        site = self._site
        v_acc = m.v_acc_m
        lat, lon = m.lat_deg, m.lon_deg
        if not math.isnan(m.alt_hae_m):
            alt_hae = m.alt_hae_m
        elif not math.isnan(m.alt_msl_m):
            alt_hae = site.msl_to_hae(m.alt_msl_m)
        else:
            alt_hae = None
        if alt_hae is None:
            e, n, _ = self._g2e(lat, lon, site.alt_hae_m)
            u = predicted_up_m if predicted_up_m is not None else 0.0
            v_acc = SATURATED_V_ACC_M
        else:
            e, n, u = self._g2e(lat, lon, alt_hae)
        src = m.time_source
        if src == "arrival":
            t_s = m.t_rx_ns * 1e-9 - self.v1_latency_s
        else:       # "gps", "boot" (MAVLink boot clock mapped), "receiver" (stamped at ingest)
            t_s = m.t_sample_ns * 1e-9
        gps = src == "gps" or src == "boot"     # exact source stamps: a repeat has the same time
        ve, vn, vu = m.vel_enu_mps
        v = self._ned(lat, lon, vn, ve, -vu)
        return new_fix_input(       # a FixInput (positional: the fields in order)
            t_s, (float(e), float(n), float(u)), (float(v[0]), float(v[1]), float(v[2])),
            m.hdop, m.h_acc_m, v_acc, m.s_acc_mps, (m.seq, m.frame_id, m.t_rx_ns, m.t_sample_ns),
            gps)
