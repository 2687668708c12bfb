"""The estimator's parameters for following a manned aircraft by its ADS-B (pure).

ADS-B positions differ from the beacon's in three ways (docs/wire/adsb.md,
docs/estimation-and-pointing.md):

- rate: one airborne position per aircraft every 0.5 s nominally, received
  at ~1-2 Hz, with gaps of 1-2 s (missed squitters, the even/odd
  alternation) -> coast only after 3 s without a fix, lost after 20 s;
  2 fixes to initialise (a second fix is a second away);
- accuracy: 25-100 m (NACp 8-10: EPU 10-93 m), reported per aircraft ->
  the measurement noise comes from the reported accuracy (h_acc = EPU / 2),
  with a floor of (5 m)^2 for the CPR quantisation (~5 m); heights are
  barometric (25 ft steps, QNH) -> the vertical is trusted less;
- targets: manned aircraft, 30-130 m/s, turning at up to ~3 m/s^2 (rate-one
  turns) -> more process noise horizontally than the beacon's default (the
  prediction bridges a second, not 0.1 s), the acceleration gate at 2 g,
  the range gate at 150 km, history 5 s for late squitters.

ADSB_ESTIMATOR is what `tracker sim --source adsb` configures and the
tracking benchmark's "ADS-B tuning" row scores; `estimator_filter_toml`
writes it as the [estimator.filter] table.
"""

from __future__ import annotations

from dataclasses import asdict, replace

from common.estimation.ekf import G0_MPS2, EstimatorParams

ADSB_ESTIMATOR = replace(
    EstimatorParams(),
    q_accel_h_m2_s3=4.0,
    q_accel_v_m2_s3=1.0,
    r_pos_h_m2=400.0,          # (20 m)^2 when an aircraft reports no accuracy
    r_pos_v_m2=900.0,
    r_vel_h_m2_s2=4.0,
    r_vel_v_m2_s2=4.0,
    r_pos_min_m2=25.0,
    r_vel_min_m2_s2=0.25,
    accel_max_mps2=2.0 * G0_MPS2,
    accel_min_dt_s=0.5,
    range_max_m=150_000.0,
    init_fixes=2,
    init_vel_var_m2_s2=2500.0,
    coast_after_s=3.0,
    lost_after_s=20.0,
    history_s=5.0,
    max_future_s=0.5,
    accel_tau_s=2.0,
    accel_horizon_s=4.0,
)


def estimator_filter_toml(p: EstimatorParams) -> str:
    """`p` as an [estimator.filter] TOML table."""
    lines = ["[estimator.filter]"]
    for k, v in asdict(p).items():
        lines.append(f"{k} = {'true' if v is True else 'false' if v is False else repr(v)}")
    return "\n".join(lines) + "\n"
