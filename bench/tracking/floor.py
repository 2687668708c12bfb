"""The physical floor of a reacquisition: how soon the gimbal plant *could* be back on target.

For one run (a command stream through one plant fit) and the first frame
after an outage at t_first, `back_floor_s` answers: what is the earliest
moment T after t_first from which the plant's true shaft angles can stay
within the "back on target" threshold (bench/tracking/outages.py: max(2 deg,
1.2 x the no-outage run's error), each axis taken alone: elevation, and
azimuth times cos(elevation)) for FLOOR_SETTLE_S, for *any* command stream
from t_first on that the safety gate passes (each axis within its slew
limit), with perfect knowledge of the target and of the plant from t_first?

It is a lower bound on what any pointing law can do on that plant: the
commands before t_first are the run's own (so the gap to close is the run's),
the plant is the fit's small-signal model (bench/tracking/composer.py
PLANT_DELAY_TICKS, common/models/gimbal_plant.py: prefilter, angle and
velocity loops) with its velocity-setpoint and voltage limits kept as
constraints (not modelled past them: a command stream that would saturate the
plant is excluded, so the floor may be a little high where saturating would
pay), the run's hold disturbance added as it happened, the threshold a box
per axis (a relaxation of the angular threshold, so the bound stays a lower
bound). Per axis it is a linear feasibility problem in the command offsets
(scipy's HiGHS; the offsets linear between knots every 40 ms and the limits
checked every 10 ms (the gate's slew limit too: the offsets change linearly between knots), for the problem's size: the grid can only raise the
floor, the limits' spacing lower it, each by a few ms), bisected over T at the 200 Hz tick;
the floor is the later axis's.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linprog

from common.models.gimbal_plant import FITS, AxisPlant, _zoh

FLOOR_SETTLE_S = 1.0     # the plant must stay within the threshold this long (settled, not a swing through)
FLOOR_MAX_S = 2.0        # the search stops here (reported as >= FLOOR_MAX_S)
FLOOR_KNOT_TICKS = 8     # the command offsets: linear between knots every 40 ms (the LP's size)
FLOOR_LIMIT_STRIDE = 2   # the plant's limits checked every 2nd tick (10 ms)
FLOOR_LP_TIME_LIMIT_S = 5.0   # one feasibility problem; past it, "not feasible" (a floor on the safe side)


def _axis_model(fit: str, axis: str, dt: float):
    p = FITS[fit][axis]
    ap = AxisPlant(p, hold_noise=False, resonance=False, rng=None)
    phi, gam = _zoh(ap._A, ap._B, dt)
    return p, ap, phi, gam


def _linear_states(phi, gam, ap, ce: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """States x_i (before ce_i takes effect) of the noiseless linear loop."""
    n = len(ce)
    xs = np.empty((n, len(x0)))
    x = x0.copy()
    for i in range(n):
        xs[i] = x
        x = phi @ x + gam * ce[i]
    return xs


def axis_floor_ticks(fit: str, axis: str, dt: float, delay: int, cmd: np.ndarray,
                     theta: np.ndarray, target: np.ndarray, thr: np.ndarray, k0: int,
                     slew_rad_s: float, angle0: float = 0.0, upper_ticks: int | None = None) -> int | None:
    """Ticks after k0 until the axis can be settled within thr (rad, per tick) of
    target; None if not within FLOOR_MAX_S (or upper_ticks, a time known to be
    feasible). cmd: the run's gate commands; theta: the run's true shaft angles
    (hold disturbance included)."""
    p, ap, phi, gam = _axis_model(fit, axis, dt)
    nst = phi.shape[0]
    ce = np.concatenate([np.full(delay, angle0), cmd[:-delay]]) if delay else cmd.copy()
    x0 = np.zeros(nst)
    x0[ap._ith] = angle0
    if ap._ixf is not None:
        x0[ap._ixf] = angle0
    settle = int(round(FLOOR_SETTLE_S / dt))
    tmax = int(round(FLOOR_MAX_S / dt))
    n_var = tmax + settle + 1
    k_end = min(len(cmd), k0 + n_var + delay + 1)
    n_var = k_end - k0 - delay - 1
    if n_var <= settle:
        return None
    xs = _linear_states(phi, gam, ap, ce[:k_end], x0)
    # H[m] = phi^(m-1) gam: a unit command offset at tick j moves the state at tick j + delay + m
    H = np.zeros((n_var + 1, nst))
    v = gam.copy()
    for m in range(1, n_var + 1):
        H[m] = v
        v = phi @ v
    ith, iom = ap._ith, ap._iom
    # row i (tick k0 + delay + 1 + r): state offset = sum_j H[r + 1 - j] delta_j, j <= r
    r_idx = np.arange(n_var)
    lag = r_idx[:, None] - r_idx[None, :] + 1          # m for (row r, variable j)
    mask = lag >= 1
    Hm = np.where(mask[:, :, None], H[np.clip(lag, 0, n_var)], 0.0)   # (rows, vars, nst)
    ticks = k0 + delay + 1 + r_idx                    # the tick each row describes
    th_rows = Hm[:, :, ith]
    base_err = theta[ticks] - target[ticks]
    # limits of the cascade (linear in state and command): velocity setpoint and voltage
    kp, kv = ap._kp, ap._kv
    gu, gx = ap._gu, ap._gx
    a_rows, a_lo, a_hi = [], [], []
    # c_i = gu ce_i + gx xf_i; ce_i (tick i) = cmd_{i - delay}: variable index i - delay - k0 = r + 1
    ce_of = np.zeros((n_var, n_var))
    for r in range(n_var - 1):
        ce_of[r, r + 1] = 1.0
    c_rows = gu * ce_of + (gx * Hm[:, :, ap._ixf] if ap._ixf is not None else 0.0)
    c_run = gu * ce[ticks] + (gx * xs[ticks, ap._ixf] if ap._ixf is not None else 0.0)
    wsp_rows = kp * (c_rows - th_rows)
    wsp_run = kp * (c_run - xs[ticks, ith])
    if math.isfinite(p.vel_limit_rad_s):
        a_rows.append(wsp_rows)
        a_lo.append(-p.vel_limit_rad_s - wsp_run)
        a_hi.append(p.vel_limit_rad_s - wsp_run)
    om_rows = Hm[:, :, iom]
    om_run = xs[ticks, iom]
    alpha_rows = kv * (wsp_rows - om_rows)
    alpha_run = kv * (wsp_run - om_run)
    vq_rows = alpha_rows / p.accel_per_volt_rad_s2 + p.backemf_v_per_rad_s * om_rows
    vq_run = p.vq_hold_v + alpha_run / p.accel_per_volt_rad_s2 + p.backemf_v_per_rad_s * om_run
    a_rows.append(vq_rows)
    a_lo.append(-p.volt_limit_v - vq_run)
    a_hi.append(p.volt_limit_v - vq_run)
    # slew: |cmd_j + delta_j - cmd_{j-1} - delta_{j-1}| <= slew dt
    s = slew_rad_s * dt
    D = np.eye(n_var) - np.eye(n_var, k=-1)
    dc = cmd[k0:k0 + n_var] - cmd[k0 - 1:k0 + n_var - 1]
    a_rows.append(D)
    a_lo.append(-s - dc)
    a_hi.append(s - dc)
    A_lim = np.vstack(a_rows)
    lo_lim = np.concatenate(a_lo)
    hi_lim = np.concatenate(a_hi)
    # the command offsets on a grid: linear between knots every FLOOR_KNOT_TICKS ticks
    knots = np.arange(0, n_var + FLOOR_KNOT_TICKS, FLOOR_KNOT_TICKS)
    M = np.zeros((n_var, len(knots)))
    for j in range(n_var):
        q, r = divmod(j, FLOOR_KNOT_TICKS)
        w = r / FLOOR_KNOT_TICKS
        M[j, q] += 1.0 - w
        if w > 0.0:
            M[j, q + 1] += w
    th_rows = th_rows @ M
    A_lim = A_lim @ M

    def feasible(t_ticks: int) -> bool:
        rows = slice(max(0, t_ticks - delay - 1), max(0, t_ticks - delay - 1) + settle)
        A_e = th_rows[rows]
        if A_e.shape[0] < settle:
            return False
        lo_e = -thr[ticks[rows]] - base_err[rows]
        hi_e = thr[ticks[rows]] - base_err[rows]
        last = rows.stop
        sel = _rows_upto(A_lim.shape[0] // n_var, n_var, last)
        sel = sel[(sel % n_var) % FLOOR_LIMIT_STRIDE == 0]
        A = np.vstack([A_e, A_lim[sel]])
        lo = np.concatenate([lo_e, lo_lim[sel]])
        hi = np.concatenate([hi_e, hi_lim[sel]])
        nk = int(np.searchsorted(knots, last)) + 1
        A = A[:, :nk]
        res = linprog(np.zeros(nk), A_ub=np.vstack([A, -A]), b_ub=np.concatenate([hi, -lo]),
                      bounds=[(None, None)] * nk, method="highs",
                      options={"time_limit": FLOOR_LP_TIME_LIMIT_S})
        return res.status == 0    # a time limit counts as infeasible: the floor can only rise

    if feasible(0):
        return 0
    hi_t = tmax if upper_ticks is None else min(tmax, upper_ticks)
    if not feasible(hi_t):
        return None
    lo_t = 0
    while hi_t - lo_t > 1:
        mid = (lo_t + hi_t) // 2
        if feasible(mid):
            hi_t = mid
        else:
            lo_t = mid
    return hi_t


def _rows_upto(n_blocks: int, n_var: int, last: int) -> np.ndarray:
    """Indices of the first `last` rows of each of n_blocks stacked n_var-row blocks."""
    return np.concatenate([np.arange(b * n_var, b * n_var + last) for b in range(n_blocks)])


def back_floor_s(fit: str, dt: float, delay: int, cmd_el: np.ndarray, cmd_az: np.ndarray,
                 el: np.ndarray, az: np.ndarray, tgt_el: np.ndarray, tgt_az: np.ndarray,
                 thr_rad: np.ndarray, t_first_s: float, slew_el_rad_s: float,
                 slew_az_rad_s: float, upper_s: float | None = None) -> float:
    """The floor (s from t_first) for both axes: the later one; NaN past FLOOR_MAX_S.
    upper_s: a time the search need not look past (e.g. what the law achieved)."""
    k0 = int(math.ceil(t_first_s / dt - 1e-9))
    d_az = np.angle(np.exp(1j * (az - tgt_az)))
    out = []
    for axis, cmd, theta, tgt, thr, slew in (
            ("el", cmd_el, el, tgt_el, thr_rad, slew_el_rad_s),
            ("az", cmd_az, az, az - d_az, thr_rad / np.maximum(np.cos(tgt_el), 1e-3), slew_az_rad_s)):
        up = None if upper_s is None or not math.isfinite(upper_s) else int(math.ceil(upper_s / dt)) + 1
        k = axis_floor_ticks(fit, axis, dt, delay, cmd, theta, tgt, thr, k0, slew, upper_ticks=up)
        if k is None:
            return math.nan
        out.append(k * dt + (k0 * dt - t_first_s))
    return max(out)
