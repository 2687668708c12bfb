"""Small signal filters shared by pointing, zoom and the benchmark (pure cores).

`CriticallyDampedFilter` is the ground station's setpoint filter: a
second-order low-pass with damping ratio 1,

    x'' = wn^2 (target - x) - 2 wn x'

discretised with semi-implicit Euler (velocity first, then position with
the new velocity), as the original does at 200 Hz. Its 0->90 % step rise is
~3.89 / wn s (wn = 6 rad/s: ~650 ms). It lags a ramp by 2 / wn s, which is
what a lead or a rate feed-forward has to make up.
"""

from __future__ import annotations

import math

WN_MIN_RAD_S = 1.0
WN_MAX_RAD_S = 30.0
# largest wn * dt of one semi-implicit Euler sub-step (longer dt is sub-stepped)
WN_DT_MAX_PER_STEP = 0.15


class CriticallyDampedFilter:
    """Critically damped (zeta = 1) second-order filter, one channel.

    Works on floats or numpy arrays (elementwise). `step(target, dt_s)`
    advances by dt_s and returns the new output. `feedforward_rate` lets the
    caller pass the target's own rate, making the filter track a ramp with
    no steady lag (x'' = wn^2 (r - x) + 2 wn (r' - x')).
    """

    __slots__ = ("wn_rad_s", "x", "v")

    def __init__(self, wn_rad_s: float, x0=0.0, v0=0.0):
        self.set_wn(wn_rad_s)
        self.x = x0
        self.v = v0

    def set_wn(self, wn_rad_s: float) -> None:
        if not math.isfinite(wn_rad_s) or not WN_MIN_RAD_S <= wn_rad_s <= WN_MAX_RAD_S:
            raise ValueError(
                f"wn_rad_s={wn_rad_s!r}: must be within {WN_MIN_RAD_S}..{WN_MAX_RAD_S} rad/s"
            )
        self.wn_rad_s = float(wn_rad_s)

    def reset(self, x, v=0.0) -> None:
        self.x = x
        self.v = v

    def step(self, target, dt_s: float, feedforward_rate=0.0):
        wn = self.wn_rad_s
        # Sub-step so the semi-implicit Euler stays accurate for long dt
        # (a held loop catching up); at 200 Hz and wn <= 30, one step.
        n = max(1, int(math.ceil(dt_s * wn / WN_DT_MAX_PER_STEP)))
        h = dt_s / n
        x, v = self.x, self.v
        for _ in range(n):
            a = wn * wn * (target - x) + 2.0 * wn * (feedforward_rate - v)
            v = v + a * h
            x = x + v * h
        self.x, self.v = x, v
        return x


def rise_time_0_90_s(wn_rad_s: float) -> float:
    """Continuous-time 0->90 % step rise of the critically damped filter."""
    # (1 + wn t) exp(-wn t) = 0.1  ->  wn t = 3.8897
    return 3.88972 / wn_rad_s
