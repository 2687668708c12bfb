"""IMU / barometer traces from a trajectory's truth (for the airborne EKF tests).

At `rate_hz` (112 Hz, the ICM-20948 DMP rate), for times t_k = t0 + k / rate:

- quat_wxyz: the attitude body->NED (w >= 0), the DMP's quaternion
  (`quat_noise_rad` adds a small random rotation per sample, default 0);
- specific_force_body_mps2: what the accelerometer measures, body axes
  (x forward, y right, z down): f_b = R^T (a_ned - g_ned) + bias + noise,
  g_ned = (0, 0, +9.80665) (at rest level it reads (0, 0, -9.81));
- accel_ned_mps2: the DMP-style "rotated, gravity-removed" acceleration
  the airborne EKF predicts with: R f_b + g_ned = a_ned + R (bias + noise);
- baro_alt_msl_m: barometric altitude above MSL with white noise and a
  constant offset (`baro_bias_m`), the truth being the trajectory's height
  converted through the site (HAE - geoid separation);
- the truth in NED at the site: pos_ned_m, vel_ned_mps, acc_ned_mps2.

The accelerometer bias is constant per trace: `accel_bias_mps2` if given,
else drawn with sigma `accel_bias_sigma_mps2` from the "imu.bias" stream.
Noise streams: "imu.accel", "imu.baro", "imu.quat".

`generate_imu_trace` is pure; `write_imu_csv` is the only I/O (a CSV file
for the C++ tests), kept separate.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.geodesy import Site
from common.models import rng_stream
from common.models.trajectory import G0_MPS2, Trajectory, enu_to_ned, quat_from_euler, quat_to_dcm


@dataclass(frozen=True)
class ImuConfig:
    """IMU/baro generator parameters."""

    rate_hz: float = 112.0
    accel_noise_mps2: float = 0.03  # white, per axis per sample (1 sigma)
    accel_bias_sigma_mps2: float = 0.05
    accel_bias_mps2: tuple | None = None  # fixed bias (body x, y, z), overrides the draw
    baro_noise_m: float = 0.2
    baro_bias_m: float = 0.0
    quat_noise_rad: float = 0.0

    def __post_init__(self):
        if not isinstance(self.rate_hz, (int, float)) or not 1.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"rate_hz={self.rate_hz!r}: allowed 1..2000")
        for k in ("accel_noise_mps2", "accel_bias_sigma_mps2", "baro_noise_m", "quat_noise_rad"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not 0.0 <= v <= 100.0:
                raise ValueError(f"{k}={v!r}: allowed 0..100")
        if not isinstance(self.baro_bias_m, (int, float)) or not math.isfinite(self.baro_bias_m):
            raise ValueError(f"baro_bias_m={self.baro_bias_m!r}: must be a finite number")
        if self.accel_bias_mps2 is not None:
            b = tuple(self.accel_bias_mps2)
            if len(b) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in b):
                raise ValueError(f"accel_bias_mps2={self.accel_bias_mps2!r}: must be 3 finite numbers")
            object.__setattr__(self, "accel_bias_mps2", tuple(float(x) for x in b))


@dataclass
class ImuTrace:
    """Arrays of shape (n,), (n, 3) or (n, 4); see the module docstring."""

    t_s: np.ndarray
    quat_wxyz: np.ndarray
    specific_force_body_mps2: np.ndarray
    accel_ned_mps2: np.ndarray
    baro_alt_msl_m: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    acc_ned_mps2: np.ndarray
    accel_bias_mps2: np.ndarray  # (3,) the constant bias used


def _quat_mul(a, b):
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def generate_imu_trace(trajectory: Trajectory, site: Site, duration_s: float,
                       config: ImuConfig | None = None, seed: int = 0, t0_s: float = 0.0) -> ImuTrace:
    """IMU/baro samples over [t0_s, t0_s + duration_s) from the trajectory's truth."""
    c = config or ImuConfig()
    if not duration_s > 0:
        raise ValueError(f"duration_s={duration_s!r}: must be > 0")
    n = int(math.floor(duration_s * c.rate_hz + 1e-9))
    t = t0_s + np.arange(n) / c.rate_hz
    s = trajectory.state(t)
    q = trajectory.attitude_quat(t)
    R = quat_to_dcm(q)
    a_ned = enu_to_ned(s.acc_enu_mps2)
    g = np.array([0.0, 0.0, G0_MPS2])
    f_true = np.einsum("nji,nj->ni", R, a_ned - g)  # R^T (a - g)
    if c.accel_bias_mps2 is not None:
        bias = np.array(c.accel_bias_mps2)
    else:
        bias = c.accel_bias_sigma_mps2 * rng_stream(seed, "imu.bias").standard_normal(3)
    f_meas = f_true + bias + c.accel_noise_mps2 * rng_stream(seed, "imu.accel").standard_normal((n, 3))
    acc_dmp = np.einsum("nij,nj->ni", R, f_meas) + g
    q_out = q
    if c.quat_noise_rad > 0:
        e = c.quat_noise_rad * rng_stream(seed, "imu.quat").standard_normal((n, 3))
        q_out = _quat_mul(q, quat_from_euler(e[:, 2], e[:, 1], e[:, 0]))
        q_out = q_out / np.linalg.norm(q_out, axis=-1, keepdims=True)
        q_out = np.where(q_out[:, :1] < 0, -q_out, q_out)
    _, _, alt_hae = site.enu_to_geodetic(s.pos_enu_m)
    baro = site.hae_to_msl(np.asarray(alt_hae)) + c.baro_bias_m + \
        c.baro_noise_m * rng_stream(seed, "imu.baro").standard_normal(n)
    return ImuTrace(t, q_out, f_meas, acc_dmp, baro, enu_to_ned(s.pos_enu_m),
                    enu_to_ned(s.vel_enu_mps), a_ned, bias)


CSV_COLUMNS = ("t_s", "qw", "qx", "qy", "qz", "fx_mps2", "fy_mps2", "fz_mps2",
               "acc_n_mps2", "acc_e_mps2", "acc_d_mps2", "baro_alt_msl_m",
               "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps")


def write_imu_csv(path: str | Path, trace: ImuTrace) -> None:
    """Write a trace as CSV (header row CSV_COLUMNS, %.9g numbers): the only I/O here."""
    cols = np.column_stack([trace.t_s, trace.quat_wxyz, trace.specific_force_body_mps2,
                            trace.accel_ned_mps2, trace.baro_alt_msl_m, trace.pos_ned_m,
                            trace.vel_ned_mps])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for row in cols:
            w.writerow([f"{x:.9g}" for x in row])
