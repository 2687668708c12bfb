"""GPS receiver error model (u-blox NEO-M9N-like, 10 Hz NAV-PVT), pure core.

Fix k is the receiver's solution for the epoch t_k = k / rate_hz (s since
the scenario start). Its position error, in ENU at the site (m), is

    err_k = s_k (bias_k + white_k) + outlier_k

- bias: first-order Gauss-Markov per axis, correlation time `bias_tau_s`
  (horizontal) / `bias_tau_v_s` (vertical);
- white: independent Gaussian per fix;
- sizes: the horizontal per-axis sigma sqrt(bias^2 + white^2) is set by
  `cep_m` (CEP = 1.1774 sigma for a circular Gaussian) with `white_sigma_m`
  of it white; vertical sigma = `vertical_ratio` x horizontal;
- s_k = hdop_k / hdop_nominal: HDOP wanders slowly (log-HDOP Gauss-Markov,
  `hdop_wander` sigma, `hdop_tau_s`) and rises to the scheduled spikes
  (`hdop_spikes`), and the error scales with it;
- outlier: multipath jumps of `outlier_min_m`..`outlier_max_m` (random
  direction, vertical half as big) lasting 1..`outlier_max_fixes` fixes,
  at random (`outlier_prob` per fix) or scheduled (`outliers`); the
  receiver does not know (h_acc unchanged);
- dropouts, random (`dropout_per_min`, mean `dropout_mean_s`) or
  scheduled (`dropouts`): fix_type 0, gnss_fix_ok False, the position and
  velocity repeat the last valid fix, hdop 99.99, h_acc/v_acc 4294967.295 m
  (the u-blox 'no fix' value);
- velocity: white noise `vel_sigma_mps` per axis (vertical x vertical_ratio),
  scaled by s_k.

Reported accuracies: h_acc_m = hacc_per_hdop_m x hdop (the beacon firmware
assumes HDOP = hAcc / 3 m), v_acc_m = vertical_ratio x h_acc_m,
s_acc_mps = 2 x vel_sigma_mps x s_k. num_sv = round(num_sv_nominal / s_k).

Every source draws from its own named stream (`rng_stream(seed, "gps.bias")`,
"gps.white", "gps.hdop", "gps.outlier", "gps.dropout", "gps.vel") in fixed
blocks per fix, so two configurations with the same seed see identical
bias/white/velocity errors whatever their outlier or dropout settings.
Errors are generated lazily in blocks of 1000 fixes; `errors(n)` and
`fix(t_s, ...)` see the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.models import rng_stream
from common.params import declared, param

CEP_PER_SIGMA = 1.1774100225154747  # sqrt(2 ln 2): CEP of a circular Gaussian / per-axis sigma
NO_FIX_ACC_M = 4294967.295
NO_FIX_DOP = 99.99
_BLOCK = 1000


@declared
@dataclass(frozen=True)
class TimeWindow:
    """A scheduled window [start_s, start_s + duration_s)."""

    start_s: float = param(lo=0.0, hi=1e7, unit="s")
    duration_s: float = param(lo=0.0, hi=1e7, lo_open=True, unit="s")


@declared
@dataclass(frozen=True)
class HdopSpike:
    """HDOP at least `hdop` during [start_s, start_s + duration_s)."""

    start_s: float = param(lo=0.0, hi=1e7, unit="s")
    duration_s: float = param(lo=0.0, hi=1e7, lo_open=True, unit="s")
    hdop: float = param(lo=0.5, hi=50.0)


@declared
@dataclass(frozen=True)
class ScheduledOutlier:
    """A position jump `offset_enu_m` during [start_s, start_s + duration_s)."""

    start_s: float = param(lo=0.0, hi=1e7, unit="s")
    duration_s: float = param(lo=0.0, hi=60.0, lo_open=True, unit="s")
    offset_enu_m: tuple = (30.0, 0.0, 0.0)

    def __post_init__(self):
        off = tuple(self.offset_enu_m)
        if len(off) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in off):
            raise ValueError(f"offset_enu_m={self.offset_enu_m!r}: must be 3 finite numbers [e, n, u] m")
        object.__setattr__(self, "offset_enu_m", tuple(float(x) for x in off))


@declared
@dataclass(frozen=True)
class GpsErrorConfig:
    """GPS error model parameters (see the module docstring). Lengths m, times s."""

    rate_hz: float = param(10.0, 1.0, 50.0, "Hz")
    cep_m: float = param(2.5, 0.0, 100.0, "m", lo_open=True)
    white_sigma_m: float = param(0.5, 0.0, 100.0, "m")
    bias_tau_s: float = param(60.0, 0.1, 1e5, "s")
    bias_tau_v_s: float = param(90.0, 0.1, 1e5, "s")
    vertical_ratio: float = param(2.0, 0.1, 10.0)
    vel_sigma_mps: float = param(0.05, 0.0, 10.0, "m/s")
    hdop_nominal: float = param(0.9, 0.3, 20.0)
    hdop_wander: float = param(0.1, 0.0, 1.0)
    hdop_tau_s: float = param(120.0, 0.1, 1e5, "s")
    hacc_per_hdop_m: float = param(3.0, 0.1, 100.0, "m")
    num_sv_nominal: int = param(18, 4, 60)
    outlier_prob: float = param(0.0, 0.0, 1.0)
    outlier_min_m: float = param(10.0, 0.0, 1000.0, "m")
    outlier_max_m: float = param(40.0, 0.0, 1000.0, "m")
    outlier_max_fixes: int = param(3, 1, 50)
    dropout_per_min: float = param(0.0, 0.0, 60.0, "1/min")
    dropout_mean_s: float = param(2.0, 0.01, 600.0, "s")
    hdop_spikes: list[HdopSpike] = field(default_factory=list)
    dropouts: list[TimeWindow] = field(default_factory=list)
    outliers: list[ScheduledOutlier] = field(default_factory=list)
    seed: int | None = None

    def __post_init__(self):
        if self.white_sigma_m >= self.horizontal_sigma_m:
            raise ValueError(
                f"white_sigma_m={self.white_sigma_m!r}: must be < the horizontal sigma "
                f"cep_m / {CEP_PER_SIGMA:.4f} = {self.horizontal_sigma_m:.3f} m"
            )
        if self.outlier_max_m < self.outlier_min_m:
            raise ValueError(f"outlier_max_m={self.outlier_max_m!r}: allowed "
                             f"{self.outlier_min_m}..1000.0 (at least outlier_min_m)")
        for k, typ in (("hdop_spikes", HdopSpike), ("dropouts", TimeWindow), ("outliers", ScheduledOutlier)):
            v = getattr(self, k)
            items = []
            for i, it in enumerate(v):
                if isinstance(it, dict):
                    try:
                        it = typ(**it)
                    except TypeError as e:
                        raise ValueError(f"{k}[{i}]={it!r}: {e}") from None
                if not isinstance(it, typ):
                    raise ValueError(f"{k}[{i}]={it!r}: expected a table")
                items.append(it)
            object.__setattr__(self, k, items)
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"seed={self.seed!r}: must be an integer >= 0 (or absent)")

    @property
    def horizontal_sigma_m(self) -> float:
        """Per-axis horizontal error sigma (bias and white together) at nominal HDOP."""
        return self.cep_m / CEP_PER_SIGMA

    @property
    def bias_sigma_m(self) -> float:
        return math.sqrt(self.horizontal_sigma_m**2 - self.white_sigma_m**2)


@dataclass(frozen=True)
class GpsFix:
    """One NAV-PVT-like fix. Positions/velocities ENU at the site; t_s is the epoch."""

    index: int
    t_s: float
    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    hdop: float
    h_acc_m: float
    v_acc_m: float
    s_acc_mps: float
    fix_type: int
    gnss_fix_ok: bool
    num_sv: int
    outlier: bool
    dropout: bool
    bias_enu_m: np.ndarray  # the slowly varying part of the error applied (s_k * bias_k)
    error_enu_m: np.ndarray  # total position error applied (measured - truth; NaN-free)


@dataclass
class GpsErrors:
    """Per-fix error arrays for fixes 0..n-1 (shape (n,) or (n, 3)), before the truth is added."""

    t_s: np.ndarray
    bias_enu_m: np.ndarray
    white_enu_m: np.ndarray
    outlier_enu_m: np.ndarray
    vel_err_enu_mps: np.ndarray
    hdop: np.ndarray
    outlier: np.ndarray
    dropout: np.ndarray

    @property
    def error_enu_m(self) -> np.ndarray:
        """Total position error (the bias is already scaled by HDOP)."""
        return self.bias_enu_m + self.white_enu_m + self.outlier_enu_m


class GpsErrorModel:
    """Deterministic GPS errors for fix indices 0, 1, 2, ... (see module docstring)."""

    def __init__(self, config: GpsErrorConfig | None = None, seed: int = 0):
        self.cfg = config or GpsErrorConfig()
        self.seed = self.cfg.seed if self.cfg.seed is not None else seed
        names = ("bias", "white", "hdop", "outlier", "dropout", "vel")
        self._rng = {n: rng_stream(self.seed, f"gps.{n}") for n in names}
        self.dt_s = 1.0 / self.cfg.rate_hz
        c = self.cfg
        sb, wv = c.bias_sigma_m, c.vertical_ratio
        self._bias_sigma = np.array([sb, sb, sb * wv])
        self._white_sigma = np.array([c.white_sigma_m, c.white_sigma_m, c.white_sigma_m * wv])
        self._vel_sigma = np.array([1.0, 1.0, wv]) * c.vel_sigma_mps
        taus = np.array([c.bias_tau_s, c.bias_tau_s, c.bias_tau_v_s])
        self._phi = np.exp(-self.dt_s / taus)
        self._phi_h = math.exp(-self.dt_s / c.hdop_tau_s)
        # carried state between blocks
        self._bias = self._bias_sigma * self._rng["bias"].standard_normal(3)
        self._loghdop = c.hdop_wander * float(self._rng["hdop"].standard_normal())
        self._out_left = 0
        self._out_vec = np.zeros(3)
        self._drop_left = 0
        self._arrays: dict[str, list] = {k: [] for k in
                                         ("bias", "white", "outlier", "vel", "hdop", "is_out", "is_drop")}
        self._n = 0
        self._last_valid: tuple | None = None

    # -- generation -----------------------------------------------------
    def _block(self) -> None:
        c, N, dt = self.cfg, _BLOCK, self.dt_s
        k0 = self._n
        t = (k0 + np.arange(N)) * dt
        r = self._rng
        # slow processes
        wb = r["bias"].standard_normal((N, 3))
        bias = np.empty((N, 3))
        b = self._bias
        q = self._bias_sigma * np.sqrt(1.0 - self._phi**2)
        for i in range(N):
            b = self._phi * b + q * wb[i]
            bias[i] = b
        self._bias = b
        wh = r["hdop"].standard_normal(N)
        lh = np.empty(N)
        x = self._loghdop
        qh = c.hdop_wander * math.sqrt(1.0 - self._phi_h**2)
        for i in range(N):
            x = self._phi_h * x + qh * wh[i]
            lh[i] = x
        self._loghdop = x
        hdop = c.hdop_nominal * np.exp(lh)
        for sp in c.hdop_spikes:
            m = (t >= sp.start_s) & (t < sp.start_s + sp.duration_s)
            hdop[m] = np.maximum(hdop[m], sp.hdop)
        scale = hdop / c.hdop_nominal
        white = self._white_sigma * r["white"].standard_normal((N, 3))
        vel = self._vel_sigma * r["vel"].standard_normal((N, 3))
        # random outliers: per fix (u, magnitude, azimuth, vertical, length)
        ou = r["outlier"].random((N, 5))
        outl = np.zeros((N, 3))
        is_out = np.zeros(N, dtype=bool)
        for i in range(N):
            if self._out_left == 0 and ou[i, 0] < c.outlier_prob:
                mag = c.outlier_min_m + (c.outlier_max_m - c.outlier_min_m) * ou[i, 1]
                az = 2 * math.pi * ou[i, 2]
                self._out_vec = mag * np.array([math.sin(az), math.cos(az), 0.5 * (2 * ou[i, 3] - 1)])
                self._out_left = 1 + int(ou[i, 4] * c.outlier_max_fixes)
            if self._out_left > 0:
                outl[i] = self._out_vec
                is_out[i] = True
                self._out_left -= 1
        for so in c.outliers:
            m = (t >= so.start_s) & (t < so.start_s + so.duration_s)
            outl[m] += np.asarray(so.offset_enu_m)
            is_out |= m
        # random dropouts: per fix (u, exponential duration)
        du = r["dropout"].random((N, 2))
        p_drop = c.dropout_per_min / 60.0 * dt
        is_drop = np.zeros(N, dtype=bool)
        for i in range(N):
            if self._drop_left == 0 and du[i, 0] < p_drop:
                dur = -c.dropout_mean_s * math.log(max(1e-12, 1.0 - du[i, 1]))
                self._drop_left = max(1, int(round(dur / dt)))
            if self._drop_left > 0:
                is_drop[i] = True
                self._drop_left -= 1
        for w in c.dropouts:
            is_drop |= (t >= w.start_s) & (t < w.start_s + w.duration_s)
        A = self._arrays
        A["bias"].append(bias * scale[:, None])
        A["white"].append(white * scale[:, None])
        A["outlier"].append(outl)
        A["vel"].append(vel * scale[:, None])
        A["hdop"].append(hdop)
        A["is_out"].append(is_out)
        A["is_drop"].append(is_drop)
        self._n += N

    def _ensure(self, n: int) -> None:
        while self._n < n:
            self._block()

    def errors(self, n_fixes: int) -> GpsErrors:
        """Error arrays for fixes 0..n_fixes-1 (truth-independent)."""
        self._ensure(n_fixes)
        A = {k: np.concatenate(v)[:n_fixes] for k, v in self._arrays.items()}
        return GpsErrors(np.arange(n_fixes) * self.dt_s, A["bias"], A["white"], A["outlier"],
                         A["vel"], A["hdop"], A["is_out"], A["is_drop"])

    def index_of(self, t_s: float) -> int:
        """Fix index of an epoch time; t_s must lie on the rate_hz grid (1 us tolerance)."""
        k = int(round(t_s / self.dt_s))
        if k < 0 or abs(k * self.dt_s - t_s) > 1e-6:
            raise ValueError(f"t_s={t_s!r}: not a fix epoch (multiples of {self.dt_s} s from 0)")
        return k

    def fix(self, t_s: float, pos_enu_m, vel_enu_mps) -> GpsFix:
        """The fix for epoch t_s given the truth then (ENU m, m/s). Call in
        increasing time: a dropout repeats the last valid fix's position/velocity."""
        k = self.index_of(t_s)
        self._ensure(k + 1)
        blk, i = divmod(k, _BLOCK)
        A = self._arrays
        c = self.cfg
        hdop = float(A["hdop"][blk][i])
        s = hdop / c.hdop_nominal
        bias = A["bias"][blk][i]
        err = bias + A["white"][blk][i] + A["outlier"][blk][i]
        pos = np.asarray(pos_enu_m, dtype=float) + err
        vel = np.asarray(vel_enu_mps, dtype=float) + A["vel"][blk][i]
        drop = bool(A["is_drop"][blk][i])
        h_acc = c.hacc_per_hdop_m * hdop
        if drop:
            if self._last_valid is not None:
                pos, vel = self._last_valid
            return GpsFix(k, k * self.dt_s, pos.copy(), vel.copy(), NO_FIX_DOP, NO_FIX_ACC_M, NO_FIX_ACC_M,
                          NO_FIX_ACC_M, 0, False, 0, bool(A["is_out"][blk][i]), True, bias.copy(), err.copy())
        self._last_valid = (pos.copy(), vel.copy())
        return GpsFix(k, k * self.dt_s, pos, vel, hdop, h_acc, c.vertical_ratio * h_acc,
                      2.0 * c.vel_sigma_mps * s, 3, True, int(max(4, round(c.num_sv_nominal / s))),
                      bool(A["is_out"][blk][i]), False, bias.copy(), err.copy())
