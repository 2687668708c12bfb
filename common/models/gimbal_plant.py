"""Gimbal plant: the closed-loop dynamics of each axis as the firmware runs it (pure core).

What is modelled, per axis (elevation "el", azimuth "az"):

    u (commanded shaft angle, rad; zero-order hold between steps)
    -> command prefilter  c = (1 + lead_s s) / (1 + lag_s s) u   (slow fit only)
    -> cascade            w_sp = clamp(Kp (c - theta), +-vel_limit)      [angle loop]
                          alpha = Kv (w_sp - omega)                      [velocity loop]
    -> voltage            Vq = Vq_hold + alpha / accel_per_volt + Ke omega, clamped to
                          +-volt_limit; a clamped Vq limits alpha accordingly
    -> shaft              theta'' = alpha
    + hold disturbance    d (a seeded, 2nd-order Gauss-Markov "residual low-frequency
                          oscillation", plus a constant mean error) on the shaft angle
    + resonance (option)  r'' + 2 zr wr r' + wr^2 r = -k alpha  (4.9 Hz, elevation)
    -> encoder            AS5048A, 14 bit: measured = round(theta_true / q) q, q = 2 pi / 16384
    -> velocity estimate  (measured angle difference / dt) through a first-order low-pass
                          (Tf 5 ms, as SimpleFOC's shaft velocity)

In the unsaturated region this is linear: Kp Kv = wn^2, Kv = 2 zeta wn, so
the small-signal response is the prefilter times a 2nd-order pair (zeta, wn).

Two fits (FITS), selectable with `fit=`:

- `fast` (default): a 2nd-order pair reproducing the measured *steps*:
  elevation zeta 0.6761 (5.6 % overshoot), wn 17.127 rad/s (10-90 % rise
  0.120 s on the 8.6 deg step); azimuth critically damped (0 % overshoot),
  wn 20.987 rad/s (rise 0.160 s on the 11.5 deg step). It does NOT match the
  zeta / wn / bandwidth rows (its -3 dB bandwidth is 2.85 Hz el, 2.15 Hz az).
- `slow`: reproduces the zeta / wn rows *as measured on its step response*
  (zeta from the overshoot, wn from the peak-to-trough half period) AND the
  -3 dB bandwidth rows. A pure 2nd-order pair cannot (zeta 0.655 / wn 3.81
  gives 0.65 Hz, not 0.53 Hz; zeta 0.757 / wn 10.64 gives 1.57 Hz, not
  1.65 Hz), so each axis has a first-order command prefilter: a lag on
  elevation (lag_s 0.2416 s, pair zeta 0.5721 / wn 3.4666), a lead-lag on
  azimuth (lead 0.0299 s / lag 0.010 s, pair zeta 0.7628 / wn 10.7508; the
  zero stands for the azimuth PID's derivative on the error). Its rise
  times (0.675 s el, 0.206 s az) do NOT match the rise-time rows, and its
  overshoots are those zeta implies (6.6 % el, 2.6 % az), not 5.6 % / 0 %.

Both fits share the limits and the hold model: elevation velocity limit
8 rad/s, voltage limits 8 V (el) / 11 V (az), holding Vq 0.46 V (el, the
camera weight) / -0.01 V (az); hold noise sized for 0.46 deg (el) /
0.47 deg (az) RMS error including the -0.08 deg mean.

Numerics: each `step` integrates exactly (matrix exponential of the linear
system with the command held) over the whole interval when no limit is
active at either end of it, else in sub-steps of 0.5 ms (2 kHz, the FOC
rate) with the limits applied. A 60 s run at 200 Hz takes ~0.1-0.2 s.

Time: `step(t_s, cmd_el_rad, cmd_az_rad)` advances from the previous call's
time to t_s with the previously latched commands, then latches the new
ones (a command takes effect after t_s, as the firmware applies a command
on its next tick). The first call only sets the clock. Angles are unwrapped
shaft angles (rad), as the setpoints are.

No I/O, no wall clock: randomness comes from `rng_stream(seed, "gimbal.<axis>.hold")`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from common.models import rng_stream

ENCODER_COUNTS = 16384
ENCODER_STEP_RAD = 2.0 * math.pi / ENCODER_COUNTS
SUBSTEP_S = 0.0005  # 2 kHz: the FOC loop rate
FIT_NAMES = ("fast", "slow")
AXES = ("el", "az")


@dataclass(frozen=True)
class AxisFit:
    """Small-signal fit of one axis: prefilter (1 + lead_s s)/(1 + lag_s s) times a
    2nd-order pair (zeta, wn_rad_s). lag_s = 0 means no prefilter."""

    zeta: float
    wn_rad_s: float
    lead_s: float = 0.0
    lag_s: float = 0.0

    def __post_init__(self):
        if not 0.05 <= self.zeta <= 5.0:
            raise ValueError(f"zeta={self.zeta!r}: allowed 0.05..5")
        if not 0.1 <= self.wn_rad_s <= 500.0:
            raise ValueError(f"wn_rad_s={self.wn_rad_s!r}: allowed 0.1..500")
        if self.lag_s < 0 or self.lead_s < 0 or (self.lag_s == 0 and self.lead_s != 0):
            raise ValueError(
                f"lead_s={self.lead_s!r}, lag_s={self.lag_s!r}: must be >= 0 (a lead needs a lag)"
            )

    @property
    def kp_per_s(self) -> float:
        """Angle-loop gain (rad/s per rad of error)."""
        return self.wn_rad_s / (2.0 * self.zeta)

    @property
    def kv_per_s(self) -> float:
        """Velocity-loop gain (rad/s^2 per rad/s of velocity error)."""
        return 2.0 * self.zeta * self.wn_rad_s


@dataclass(frozen=True)
class AxisParams:
    """Everything about one axis. Angles rad, velocities rad/s, voltages V."""

    name: str
    fit: AxisFit
    volt_limit_v: float
    vq_hold_v: float
    accel_per_volt_rad_s2: float  # Kt / (R J): shaft acceleration per volt of Vq
    backemf_v_per_rad_s: float  # Ke: Vq needed per rad/s of shaft speed
    vel_limit_rad_s: float = math.inf  # velocity-setpoint limit of the cascade
    hold_rms_rad: float = 0.0  # steady-state RMS error, mean included
    hold_mean_rad: float = 0.0  # steady-state mean error (angle - command)
    hold_freq_hz: float = 0.5  # centre of the hold disturbance's spectrum
    hold_zeta: float = 0.5
    resonance_hz: float = 0.0  # 0: none
    resonance_zeta: float = 0.01  # Q = 50: a 34 dB peak
    resonance_gain: float = 0.05  # deflection per loop acceleration, x 1/wr^2
    vel_filter_tf_s: float = 0.005
    coast_tau_s: float = 0.2  # a disabled axis coasts to rest with this time constant

    @property
    def hold_sigma_rad(self) -> float:
        """Standard deviation of the hold disturbance (the RMS minus the mean)."""
        return math.sqrt(max(0.0, self.hold_rms_rad**2 - self.hold_mean_rad**2))


_DEG = math.pi / 180.0

#: fitted constants (see the module docstring and docs/simulators.md for the derivation)
_FAST_EL = AxisFit(zeta=0.6760572494811053, wn_rad_s=17.126687198168515)
_FAST_AZ = AxisFit(zeta=1.0, wn_rad_s=20.986928509237377)
_SLOW_EL = AxisFit(zeta=0.57211779, wn_rad_s=3.46660831, lag_s=0.24159069)
_SLOW_AZ = AxisFit(zeta=0.76275879, wn_rad_s=10.75075921, lead_s=0.0299139, lag_s=0.010)


def _el(fit: AxisFit) -> AxisParams:
    return AxisParams(
        name="el", fit=fit, volt_limit_v=8.0, vq_hold_v=0.46, accel_per_volt_rad_s2=25.0,
        backemf_v_per_rad_s=0.15, vel_limit_rad_s=8.0, hold_rms_rad=0.46 * _DEG,
        hold_mean_rad=-0.08 * _DEG, resonance_hz=4.9,
    )


def _az(fit: AxisFit) -> AxisParams:
    return AxisParams(
        name="az", fit=fit, volt_limit_v=11.0, vq_hold_v=-0.01, accel_per_volt_rad_s2=30.0,
        backemf_v_per_rad_s=0.2, hold_rms_rad=0.47 * _DEG, hold_mean_rad=-0.08 * _DEG,
    )


FITS: dict[str, dict[str, AxisParams]] = {
    "fast": {"el": _el(_FAST_EL), "az": _az(_FAST_AZ)},
    "slow": {"el": _el(_SLOW_EL), "az": _az(_SLOW_AZ)},
}


@dataclass(frozen=True)
class GimbalPlantConfig:
    """Plant options. `fit` 'fast'|'slow'; `hold_noise` adds the seeded hold
    disturbance and mean error; `resonance` adds the 4.9 Hz elevation mode."""

    fit: str = "fast"
    hold_noise: bool = True
    resonance: bool = False
    seed: int = 0
    el0_rad: float = 0.0
    az0_rad: float = 0.0

    def __post_init__(self):
        if self.fit not in FIT_NAMES:
            raise ValueError(f"fit={self.fit!r}: allowed {', '.join(FIT_NAMES)}")
        for k in ("hold_noise", "resonance"):
            if not isinstance(getattr(self, k), bool):
                raise ValueError(f"{k}={getattr(self, k)!r}: must be true or false")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: must be an integer >= 0")
        for k in ("el0_rad", "az0_rad"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{k}={v!r}: must be a finite number")


def quantise_angle(angle_rad):
    """AS5048A reading: the angle rounded to the nearest of 16384 counts per turn."""
    return np.round(np.asarray(angle_rad) / ENCODER_STEP_RAD) * ENCODER_STEP_RAD


def _zoh(a: np.ndarray, b: np.ndarray, dt: float):
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * dt
    m[:n, n] = b * dt
    e = expm(m)
    return e[:n, :n], e[:n, n]


class AxisPlant:
    """One axis. Linear state z = [xf (prefilter, if any), theta, omega, (r, r')].

    Use through `GimbalPlant`, or directly: `set_command(u)`, `advance(dt_s)`,
    then read `angle_rad`, `angle_meas_rad`, `vel_rad_s`, `vel_meas_rad_s`, `vq_v`.
    Fault injection for the firmware simulator: `enabled` (False: motor off,
    the axis coasts to rest), `runaway_vel_rad_s` (not None: control lost,
    the shaft spins up to that speed), `encoder_offset_rad` (added to the
    reading: an encoder glitch).
    """

    def __init__(self, p: AxisParams, *, hold_noise: bool, resonance: bool,
                 rng: np.random.Generator | None, angle0_rad: float = 0.0):
        self.p = p
        f = p.fit
        self._kp, self._kv = f.kp_per_s, f.kv_per_s
        self._has_pf = f.lag_s > 0
        self._gu = f.lead_s / f.lag_s if self._has_pf else 1.0
        self._gx = 1.0 - self._gu
        self._has_res = resonance and p.resonance_hz > 0
        self._noise = hold_noise and p.hold_sigma_rad > 0
        self._rng = rng
        self.enabled = True
        self.runaway_vel_rad_s: float | None = None
        self.encoder_offset_rad = 0.0
        # linear system
        idx = 0
        self._ixf = idx if self._has_pf else None
        idx += 1 if self._has_pf else 0
        self._ith, self._iom = idx, idx + 1
        idx += 2
        self._ir = idx if self._has_res else None
        n = idx + (2 if self._has_res else 0)
        self._n = n
        A = np.zeros((n, n))
        B = np.zeros(n)
        # alpha = kk (c - theta) - kv omega, c = gu u + gx xf
        kk = self._kp * self._kv
        arow = np.zeros(n)
        arow[self._ith] = -kk
        arow[self._iom] = -self._kv
        ab = kk * self._gu
        if self._has_pf:
            arow[self._ixf] = kk * self._gx
            A[self._ixf, self._ixf] = -1.0 / f.lag_s
            B[self._ixf] = 1.0 / f.lag_s
        A[self._ith, self._iom] = 1.0
        A[self._iom] = arow
        B[self._iom] = ab
        if self._has_res:
            wr = 2 * math.pi * p.resonance_hz
            i = self._ir
            A[i, i + 1] = 1.0
            A[i + 1, i] = -wr * wr
            A[i + 1, i + 1] = -2 * p.resonance_zeta * wr
            A[i + 1] += -p.resonance_gain * arow
            B[i + 1] = -p.resonance_gain * ab
            self._res_ab = np.array([[0.0, 1.0], [-wr * wr, -2 * p.resonance_zeta * wr]])
        self._A, self._B = A, B
        self._cache: dict[int, tuple] = {}
        self._sub_cache: dict[int, tuple] = {}
        self._noise_cache: dict[int, tuple] = {}
        # state
        self.z = [0.0] * n
        self.z[self._ith] = float(angle0_rad)
        if self._has_pf:
            self.z[self._ixf] = float(angle0_rad)
        self.u = float(angle0_rad)
        self._alpha = 0.0
        # hold disturbance d, d' (stationary start)
        self.d = [0.0, 0.0]
        if self._noise:
            wd = 2 * math.pi * p.hold_freq_hz
            s = p.hold_sigma_rad
            self.d = [s * float(rng.standard_normal()), s * wd * float(rng.standard_normal())]
        self._nbuf = np.empty((0, 2))
        self._ni = 0
        self.angle_meas_rad = self._quantise(self.angle_rad)
        self.vel_meas_rad_s = 0.0

    # -- outputs --------------------------------------------------------
    @property
    def angle_rad(self) -> float:
        """True shaft angle (rad): loop + hold disturbance + mean error + resonance."""
        a = self.z[self._ith]
        if self._has_res:
            a += self.z[self._ir]
        if self._noise:
            a += self.d[0] + self.p.hold_mean_rad
        return a

    @property
    def vel_rad_s(self) -> float:
        """True shaft velocity (rad/s)."""
        v = self.z[self._iom]
        if self._has_res:
            v += self.z[self._ir + 1]
        if self._noise:
            v += self.d[1]
        return v

    @property
    def vq_v(self) -> float:
        """Quadrature voltage the controller applies (V); 0 when disabled."""
        if not self.enabled:
            return 0.0
        p = self.p
        acc = self._alpha
        vel = self.z[self._iom]
        if self._noise:
            wd = 2 * math.pi * p.hold_freq_hz
            acc += -wd * wd * self.d[0] - 2 * p.hold_zeta * wd * self.d[1]
            vel += self.d[1]
        v = p.vq_hold_v + acc / p.accel_per_volt_rad_s2 + p.backemf_v_per_rad_s * vel
        return min(p.volt_limit_v, max(-p.volt_limit_v, v))

    def _quantise(self, a: float) -> float:
        return round((a + self.encoder_offset_rad) / ENCODER_STEP_RAD) * ENCODER_STEP_RAD

    # -- stepping -------------------------------------------------------
    def set_command(self, u_rad: float) -> None:
        if not math.isfinite(u_rad):
            raise ValueError(f"command {u_rad!r}: must be a finite angle in rad")
        self.u = float(u_rad)

    def hold_here(self) -> None:
        """Make the current measured angle the command (the firmware's 'resume at
        the current angle'), and restart the prefilter there."""
        self.u = self.angle_meas_rad
        if self._has_pf:
            self.z[self._ixf] = self.u

    def _c(self, z) -> float:
        if self._has_pf:
            return self._gu * self.u + self._gx * z[self._ixf]
        return self.u

    def _alpha_of(self, z):
        """(alpha, saturated) at state z with the latched command."""
        p = self.p
        om = z[self._iom]
        if not self.enabled:
            return -om / p.coast_tau_s, True
        if self.runaway_vel_rad_s is not None:
            return (self.runaway_vel_rad_s - om) / 0.05, True
        wsp = self._kp * (self._c(z) - z[self._ith])
        sat = False
        if wsp > p.vel_limit_rad_s:
            wsp, sat = p.vel_limit_rad_s, True
        elif wsp < -p.vel_limit_rad_s:
            wsp, sat = -p.vel_limit_rad_s, True
        a = self._kv * (wsp - om)
        vq = p.vq_hold_v + a / p.accel_per_volt_rad_s2 + p.backemf_v_per_rad_s * om
        if vq > p.volt_limit_v or vq < -p.volt_limit_v:
            vq = p.volt_limit_v if vq > 0 else -p.volt_limit_v
            a = p.accel_per_volt_rad_s2 * (vq - p.vq_hold_v - p.backemf_v_per_rad_s * om)
            sat = True
        return a, sat

    def _mats(self, dt: float):
        key = round(dt * 1e9)
        m = self._cache.get(key)
        if m is None:
            phi, gam = _zoh(self._A, self._B, dt)
            m = (tuple(tuple(r) for r in phi.tolist()), tuple(gam.tolist()))
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = m
        return m

    def _sub_mats(self, h: float):
        key = round(h * 1e9)
        m = self._sub_cache.get(key)
        if m is None:
            lag = self.p.fit.lag_s
            exf = math.exp(-h / lag) if self._has_pf else 0.0
            res = None
            if self._has_res:
                b = np.array([0.0, -self.p.resonance_gain])
                phi, gam = _zoh(self._res_ab, b, h)
                res = (phi.tolist(), gam.tolist())
            m = (exf, res)
            self._sub_cache[key] = m
        return m

    def _noise_step(self, dt: float) -> None:
        key = round(dt * 1e9)
        m = self._noise_cache.get(key)
        if m is None:
            p = self.p
            wd = 2 * math.pi * p.hold_freq_hz
            F = np.array([[0.0, 1.0], [-wd * wd, -2 * p.hold_zeta * wd]])
            q = 4 * p.hold_zeta * wd**3 * p.hold_sigma_rad**2  # white-noise PSD for that sigma
            # Van Loan: exact discrete transition and process-noise covariance
            M = np.zeros((4, 4))
            M[:2, :2] = -F * dt
            M[:2, 2:] = np.array([[0.0, 0.0], [0.0, q]]) * dt
            M[2:, 2:] = F.T * dt
            E = expm(M)
            phi = E[2:, 2:].T
            Q = phi @ E[:2, 2:]
            Q = 0.5 * (Q + Q.T)
            L = np.linalg.cholesky(Q + 1e-30 * np.eye(2))
            m = (phi.tolist(), L.tolist())
            self._noise_cache[key] = m
        (p00, p01), (p10, p11) = m[0]
        (l00, _), (l10, l11) = m[1]
        if self._ni >= len(self._nbuf):
            self._nbuf = self._rng.standard_normal((4096, 2))
            self._ni = 0
        w0, w1 = self._nbuf[self._ni]
        self._ni += 1
        d0, d1 = self.d
        self.d = [p00 * d0 + p01 * d1 + l00 * w0, p10 * d0 + p11 * d1 + l10 * w0 + l11 * w1]

    def advance(self, dt_s: float) -> None:
        """Integrate dt_s seconds with the latched command."""
        if dt_s <= 0.0:
            if dt_s < 0.0:
                raise ValueError(f"dt_s={dt_s!r}: time must not go backwards")
            return
        meas_prev = self.angle_meas_rad
        z = self.z
        _, sat0 = self._alpha_of(z)
        done = False
        if not sat0:
            phi, gam = self._mats(dt_s)
            u = self.u
            zn = [sum(r[j] * z[j] for j in range(self._n)) + g * u for r, g in zip(phi, gam)]
            a1, sat1 = self._alpha_of(zn)
            if not sat1:
                self.z, self._alpha, done = zn, a1, True
        if not done:
            self._advance_sub(dt_s)
        if self._noise:
            self._noise_step(dt_s)
        self.angle_meas_rad = self._quantise(self.angle_rad)
        raw = (self.angle_meas_rad - meas_prev) / dt_s
        k = self.p.vel_filter_tf_s / (self.p.vel_filter_tf_s + dt_s)
        self.vel_meas_rad_s = k * self.vel_meas_rad_s + (1.0 - k) * raw

    def _advance_sub(self, dt_s: float) -> None:
        n = max(1, int(math.ceil(dt_s / SUBSTEP_S - 1e-9)))
        h = dt_s / n
        exf, res = self._sub_mats(h)
        z = list(self.z)
        ith, iom, u = self._ith, self._iom, self.u
        a = 0.0
        for _ in range(n):
            a, _ = self._alpha_of(z)
            om = z[iom]
            z[ith] += om * h + 0.5 * a * h * h
            z[iom] = om + a * h
            if self._has_pf:
                i = self._ixf
                z[i] = u + (z[i] - u) * exf
            if res is not None:
                i = self._ir
                (f00, f01), (f10, f11) = res[0]
                g0, g1 = res[1]
                r0, r1 = z[i], z[i + 1]
                z[i] = f00 * r0 + f01 * r1 + g0 * a
                z[i + 1] = f10 * r0 + f11 * r1 + g1 * a
        self.z = z
        self._alpha, _ = self._alpha_of(z)


@dataclass(frozen=True)
class GimbalSample:
    """Plant output at t_s. *_rad true shaft angles, *_meas_rad encoder readings
    (quantised), velocities rad/s (true, and the firmware's filtered estimate), Vq in V."""

    t_s: float
    el_rad: float
    az_rad: float
    el_meas_rad: float
    az_meas_rad: float
    el_vel_rad_s: float
    az_vel_rad_s: float
    el_vel_meas_rad_s: float
    az_vel_meas_rad_s: float
    el_vq_v: float
    az_vq_v: float


@dataclass
class GimbalTrace:
    """`GimbalPlant.simulate` output: arrays aligned with the input times
    (same fields as GimbalSample)."""

    t_s: np.ndarray
    el_rad: np.ndarray
    az_rad: np.ndarray
    el_meas_rad: np.ndarray
    az_meas_rad: np.ndarray
    el_vel_rad_s: np.ndarray
    az_vel_rad_s: np.ndarray
    el_vel_meas_rad_s: np.ndarray
    az_vel_meas_rad_s: np.ndarray
    el_vq_v: np.ndarray
    az_vq_v: np.ndarray


@dataclass
class GimbalPlant:
    """Both axes. `step(t_s, cmd_el_rad, cmd_az_rad)` (None keeps the previous
    command) -> GimbalSample; `simulate(t_s, cmd_el_rad, cmd_az_rad)` runs whole
    arrays with the same semantics (row i is the state at t_s[i] before
    cmd[i] takes effect)."""

    config: GimbalPlantConfig = field(default_factory=GimbalPlantConfig)

    def __post_init__(self):
        c = self.config
        fit = FITS[c.fit]
        self.el = AxisPlant(fit["el"], hold_noise=c.hold_noise, resonance=c.resonance,
                            rng=rng_stream(c.seed, "gimbal.el.hold"), angle0_rad=c.el0_rad)
        self.az = AxisPlant(fit["az"], hold_noise=c.hold_noise, resonance=c.resonance,
                            rng=rng_stream(c.seed, "gimbal.az.hold"), angle0_rad=c.az0_rad)
        self.t_s: float | None = None

    def axis(self, name: str) -> AxisPlant:
        if name not in AXES:
            raise ValueError(f"axis={name!r}: allowed {', '.join(AXES)}")
        return self.el if name == "el" else self.az

    def _sample(self) -> GimbalSample:
        e, a = self.el, self.az
        return GimbalSample(self.t_s, e.angle_rad, a.angle_rad, e.angle_meas_rad, a.angle_meas_rad,
                            e.vel_rad_s, a.vel_rad_s, e.vel_meas_rad_s, a.vel_meas_rad_s,
                            e.vq_v, a.vq_v)

    def _advance(self, t_s: float) -> None:
        if self.t_s is None:
            self.t_s = float(t_s)
            return
        dt = float(t_s) - self.t_s
        if dt < -1e-12:
            raise ValueError(f"t_s={t_s!r}: before the previous step's {self.t_s!r}")
        if dt > 0:
            self.el.advance(dt)
            self.az.advance(dt)
        self.t_s = float(t_s)

    def step(self, t_s: float, cmd_el_rad: float | None = None,
             cmd_az_rad: float | None = None) -> GimbalSample:
        self._advance(t_s)
        out = self._sample()
        if cmd_el_rad is not None:
            self.el.set_command(cmd_el_rad)
        if cmd_az_rad is not None:
            self.az.set_command(cmd_az_rad)
        return out

    def simulate(self, t_s, cmd_el_rad, cmd_az_rad) -> GimbalTrace:
        t = np.asarray(t_s, dtype=float)
        ce = np.broadcast_to(np.asarray(cmd_el_rad, dtype=float), t.shape)
        ca = np.broadcast_to(np.asarray(cmd_az_rad, dtype=float), t.shape)
        out = np.empty((10, t.size))
        e, a = self.el, self.az
        for i in range(t.size):
            self._advance(t[i])
            out[:, i] = (e.angle_rad, a.angle_rad, e.angle_meas_rad, a.angle_meas_rad,
                         e.vel_rad_s, a.vel_rad_s, e.vel_meas_rad_s, a.vel_meas_rad_s,
                         e.vq_v, a.vq_v)
            e.set_command(ce[i])
            a.set_command(ca[i])
        return GimbalTrace(t.copy(), *out)
