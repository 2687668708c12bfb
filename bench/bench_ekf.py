"""Benchmark: the ground track filter's predict+update cost against filterpy.

Prints figures; never passes or fails on a timing. The one assertion is a
correctness check: our filter and a straightforward filterpy implementation
of the same filter (same model, same gates) give the same decisions and the
same state and covariance to 1e-9 on the same inputs.

    .venv/bin/python bench/bench_ekf.py [--n 20000] [--repeat 3]

Measured, per fix (predict to the fix time + gates + update):
  ours            TrackFilter.update_fix (gates, measurement-time history,
                  track status and events included)
  ours+publish    the same plus state_at(t_now) (the state published at once)
  filterpy+gates  filterpy KalmanFilter predict/update with F, Q per dt and
                  the same three gates and HDOP-adaptive R in numpy
  filterpy plain  a plain filterpy KalmanFilter predict()+update(z) with
                  fixed F, Q, R and no gates (the ~16 us reference figure)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import random
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from filterpy.kalman import KalmanFilter  # noqa: E402

from common.estimation import EstimatorParams, FixInput, TrackFilter  # noqa: E402


def make_fixes(n: int, seed: int = 7) -> list:
    """A target circling at 25 m/s, 10 Hz fixes with +-10 ms jitter, 2 m / 4 m
    noise, HDOP 0.8..4, and 1 % multipath jumps of 30..80 m."""
    rng = random.Random(seed)
    out = []
    t = 0.0
    w = 25.0 / 500.0
    for i in range(n):
        t += 0.1 + rng.uniform(-0.01, 0.01)
        pos = [500.0 * math.cos(w * t) + rng.gauss(0, 2.0),
               500.0 * math.sin(w * t) + rng.gauss(0, 2.0), 120.0 + rng.gauss(0, 4.0)]
        vel = (-25.0 * math.sin(w * t) + rng.gauss(0, 0.2),
               25.0 * math.cos(w * t) + rng.gauss(0, 0.2), rng.gauss(0, 0.3))
        if i > 10 and rng.random() < 0.01:
            pos[0] += rng.uniform(30.0, 80.0)
        hdop = rng.choice([0.8, 1.2, 1.6, 2.5, 4.0])
        out.append(FixInput(t, tuple(pos), vel, hdop=hdop, fix_id=i, gps_time_known=True))
    return out


class FilterpyTrack:
    """The same filter written plainly on filterpy (state [e, n, u, ve, vn, vu])."""

    def __init__(self, p: EstimatorParams):
        self.p = p
        self.kf = KalmanFilter(dim_x=6, dim_z=6)
        self.kf.H = np.eye(6)
        self.hp = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.qd = np.array([p.q_accel_h_m2_s3, p.q_accel_h_m2_s3, p.q_accel_v_m2_s3])
        self.started = False
        self.t_acc = 0.0
        self.t_kf = 0.0
        self.ref_v = None
        self.n_acc = 0

    def _r(self, fx):
        p = self.p
        s = (fx.hdop / p.hdop_threshold) ** p.hdop_exponent if fx.hdop > p.hdop_threshold else 1.0
        return np.diag([p.r_pos_h_m2 * s, p.r_pos_h_m2 * s, p.r_pos_v_m2 * s,
                        p.r_vel_h_m2_s2, p.r_vel_h_m2_s2, p.r_vel_v_m2_s2])

    def _init(self, fx, r):
        self.kf.x = np.concatenate([fx.pos_enu_m, fx.vel_enu_mps]).reshape(6, 1)
        self.kf.P = r.copy()
        self.t_acc = self.t_kf = fx.t_sample_s
        self.ref_v = np.array(fx.vel_enu_mps)
        self.n_acc = 1
        self.started = True

    def step(self, fx):
        """Returns (accepted, gate). Position+velocity fixes only (as benchmarked)."""
        p = self.p
        r = self._r(fx)
        z = np.concatenate([fx.pos_enu_m, fx.vel_enu_mps])
        if np.linalg.norm(z[:3]) > p.range_max_m:
            return False, "range"
        if not self.started or fx.t_sample_s - self.t_acc > p.lost_after_s:
            self._init(fx, r)
            return True, ""
        dt = fx.t_sample_s - self.t_kf
        f = np.eye(6)
        f[0:3, 3:6] = dt * np.eye(3)
        q = np.zeros((6, 6))
        q[0:3, 0:3] = np.diag(self.qd * dt ** 3 / 3.0)
        q[0:3, 3:6] = q[3:6, 0:3] = np.diag(self.qd * dt ** 2 / 2.0)
        q[3:6, 3:6] = np.diag(self.qd * dt)
        self.kf.predict(F=f, Q=q)
        self.t_kf = fx.t_sample_s
        y = z[:3] - self.kf.x[:3, 0]
        s = self.hp @ self.kf.P @ self.hp.T + r[:3, :3]
        d2 = float(y @ np.linalg.solve(s, y))
        dt_acc = max(fx.t_sample_s - self.t_acc, p.accel_min_dt_s)
        gate = ""
        if np.linalg.norm(z[3:] - self.ref_v) / dt_acc > p.accel_max_mps2:
            gate = "accel"
        elif d2 > p.mahalanobis_d2_max:
            gate = "mahalanobis"
        if gate:
            if self.n_acc < p.init_fixes:
                self._init(fx, r)
                return True, gate
            return False, gate
        self.kf.update(z.reshape(6, 1), R=r)
        self.t_acc = fx.t_sample_s
        self.ref_v = z[3:].copy()
        self.n_acc += 1
        return True, ""


def plain_filterpy(fixes):
    kf = KalmanFilter(dim_x=6, dim_z=6)
    dt = 0.1
    kf.F = np.eye(6)
    kf.F[0:3, 3:6] = dt * np.eye(3)
    kf.Q = np.eye(6) * 0.01
    kf.R = np.eye(6) * 4.0
    kf.H = np.eye(6)
    kf.P *= 10.0
    zs = [np.concatenate([f.pos_enu_m, f.vel_enu_mps]).reshape(6, 1) for f in fixes]
    t0 = time.perf_counter()
    for z in zs:
        kf.predict()
        kf.update(z)
    return time.perf_counter() - t0


def check_agreement(fixes, params):
    ours, ref = TrackFilter(params), FilterpyTrack(params)
    max_dx = max_dp = 0.0
    n_rej = 0
    for fx in fixes:
        res = ours.update_fix(fx, fx.t_sample_s + 0.05)
        acc, gate = ref.step(fx)
        assert (res.accepted, res.gate) == (acc, gate), (fx.fix_id, res, acc, gate)
        n_rej += not acc
        s = ours.state_at(fx.t_sample_s)
        x = np.concatenate([s.pos_enu_m, s.vel_enu_mps])
        P = np.array(s.cov).reshape(6, 6)
        assert np.allclose(x, ref.kf.x[:, 0], rtol=1e-9, atol=1e-9), fx.fix_id
        assert np.allclose(P, ref.kf.P, rtol=1e-9, atol=1e-9), fx.fix_id
        max_dx = max(max_dx, float(np.max(np.abs(x - ref.kf.x[:, 0]))))
        max_dp = max(max_dp, float(np.max(np.abs(P - ref.kf.P))))
    return max_dx, max_dp, n_rej


def time_ours(fixes, params, publish):
    f = TrackFilter(params)
    upd = f.update_fix
    sat = f.state_at
    t0 = time.perf_counter()
    if publish:
        for fx in fixes:
            tn = fx.t_sample_s + 0.05
            upd(fx, tn)
            sat(tn)
    else:
        for fx in fixes:
            upd(fx, fx.t_sample_s + 0.05)
    return time.perf_counter() - t0


def time_predict_only(fixes, params):
    f = TrackFilter(params)
    for fx in fixes[:50]:
        f.update_fix(fx, fx.t_sample_s)
    t_end = fixes[49].t_sample_s
    ts = [t_end + 0.01 * k for k in range(len(fixes))]
    t0 = time.perf_counter()
    for t in ts:
        f.predict_to(t)
    return time.perf_counter() - t0


def time_filterpy_gated(fixes, params):
    ref = FilterpyTrack(params)
    t0 = time.perf_counter()
    for fx in fixes:
        ref.step(fx)
    return time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20_000, help="fixes per timed run")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (best is reported)")
    args = ap.parse_args(argv)
    params = EstimatorParams()
    fixes = make_fixes(args.n)
    print(f"machine: {platform.platform()}, {platform.machine()}, cpus={os.cpu_count()}, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    print(f"inputs: {args.n} fixes (10 Hz, jittered dt, 1 % multipath jumps), best of {args.repeat}")

    sys.stdout.write("checking agreement with the filterpy implementation ...")
    sys.stdout.flush()
    # agreement of the constant-velocity core (accel_tau_s = 0; filterpy has no
    # manoeuvre-aware mean); the timings below are of the defaults
    max_dx, max_dp, n_rej = check_agreement(fixes, dataclasses.replace(params, accel_tau_s=0.0))
    print(f"\rsame decisions on {args.n} fixes ({n_rej} refused); max |dx| {max_dx:.1e}, "
          f"max |dP| {max_dp:.1e} (limit 1e-9)")

    cases = [
        ("ours", lambda: time_ours(fixes, params, publish=False)),
        ("ours+publish", lambda: time_ours(fixes, params, publish=True)),
        ("ours predict_to", lambda: time_predict_only(fixes, params)),
        ("filterpy+gates", lambda: time_filterpy_gated(fixes, params)),
        ("filterpy plain", lambda: plain_filterpy(fixes)),
    ]
    us = {}
    total = len(cases) * args.repeat
    done = 0
    for name, fn in cases:
        best = math.inf
        for _ in range(args.repeat):
            done += 1
            sys.stdout.write(f"\r[{done}/{total}] timing {name:<16}")
            sys.stdout.flush()
            best = min(best, fn())
        us[name] = best / args.n * 1e6
    sys.stdout.write("\r" + " " * 40 + "\r")
    print(f"{'case':<18}{'us/step':>10}")
    for name, v in us.items():
        print(f"{name:<18}{v:>10.2f}")
    print(f"speed-up vs plain filterpy predict+update (no gates): "
          f"{us['filterpy plain'] / us['ours']:.1f}x (with publish: "
          f"{us['filterpy plain'] / us['ours+publish']:.1f}x)")
    print(f"speed-up vs filterpy with the same gates:              "
          f"{us['filterpy+gates'] / us['ours']:.1f}x")


if __name__ == "__main__":
    main()
