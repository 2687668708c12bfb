"""The sim/truth message of a simulated target (pure): one builder for every
simulator (beacon, MAVLink vehicles, ADS-B aircraft)."""

from __future__ import annotations

import numpy as np

from common import messages as M


def truth_state(site, t0_unix_ns: int, t_s: float, pos, vel, acc, gps_bias_enu_m, scenario: str,
                quat_wxyz=None) -> M.TruthState:
    """TruthState at simulated time t_s (s since t0_unix_ns): ENU position,
    velocity and acceleration of the target, its geodetic position at the
    site, the GPS error's bias and (when known) the true attitude."""
    pos = np.asarray(pos, dtype=float).reshape(3)
    lat, lon, hae = site.enu_to_geodetic(pos)
    extra = {} if quat_wxyz is None else {
        "quat_wxyz": [float(x) for x in np.asarray(quat_wxyz).reshape(4)]}
    return M.TruthState(
        t_sample_ns=t0_unix_ns + int(round(t_s * 1e9)), pos_enu_m=tuple(float(x) for x in pos),
        vel_enu_mps=tuple(float(x) for x in np.asarray(vel).reshape(3)),
        acc_enu_mps2=tuple(float(x) for x in np.asarray(acc).reshape(3)),
        lat_deg=float(lat), lon_deg=float(lon), alt_hae_m=float(hae),
        gps_bias_enu_m=gps_bias_enu_m, scenario=scenario, **extra)
