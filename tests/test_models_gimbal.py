"""Gimbal plant model: the fits reproduce the measured rows they claim (noise off),
the hold noise gives the measured RMS (noise on), limits, quantisation, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.models.gimbal_plant import (
    ENCODER_STEP_RAD,
    FITS,
    GimbalPlant,
    GimbalPlantConfig,
    quantise_angle,
)

EL_STEP_RAD = math.radians(8.6)
AZ_STEP_RAD = math.radians(11.5)


def step_response(fit: str, t_end_s: float = 6.0, dt_s: float = 0.001, **kw):
    plant = GimbalPlant(GimbalPlantConfig(fit=fit, hold_noise=False, **kw))
    t = np.arange(0.0, t_end_s, dt_s)
    return t, plant.simulate(t, EL_STEP_RAD, AZ_STEP_RAD)


def rise_and_overshoot(t, y, step):
    y = y / step

    def cross(level):
        i = int(np.argmax(y >= level))
        return t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1])

    return cross(0.9) - cross(0.1), float(y.max() - 1.0)


def apparent_zeta_wn(t, y, step):
    """zeta from the overshoot, wn from the peak-to-trough half period (as one
    would read them off a measured step)."""
    y = y / step
    ip = int(np.argmax(y))
    it = ip + int(np.argmin(y[ip:]))
    ln = math.log(y[ip] - 1.0)
    zeta = -ln / math.sqrt(math.pi**2 + ln * ln)
    wn = math.pi / (t[it] - t[ip]) / math.sqrt(1 - zeta * zeta)
    return zeta, wn


def sine_gain(fit: str, axis: str, f_hz: float, amp_rad: float = 0.05, dt_s: float = 0.005) -> float:
    """Steady-state gain of the commanded->measured angle at f_hz (noise off)."""
    plant = GimbalPlant(GimbalPlantConfig(fit=fit, hold_noise=False))
    settle_s = 4.0
    n_per = max(4, int(round(4 * f_hz)))  # ~4 s of whole periods
    t = np.arange(0.0, settle_s + n_per / f_hz, dt_s)
    u = amp_rad * np.sin(2 * math.pi * f_hz * t)
    tr = plant.simulate(t, u if axis == "el" else 0.0, u if axis == "az" else 0.0)
    y = tr.el_meas_rad if axis == "el" else tr.az_meas_rad
    m = t >= settle_s
    # the output at t[i] responds to commands up to t[i-1]: fit sin/cos at f
    basis = np.column_stack([np.sin(2 * math.pi * f_hz * t[m]), np.cos(2 * math.pi * f_hz * t[m]),
                             np.ones(m.sum())])
    c, *_ = np.linalg.lstsq(basis, y[m], rcond=None)
    return math.hypot(c[0], c[1]) / amp_rad


def bandwidth_hz(fit: str, axis: str, lo: float, hi: float) -> float:
    """-3 dB frequency by bisection on simulated sine responses."""
    g = 1 / math.sqrt(2)
    assert sine_gain(fit, axis, lo) > g > sine_gain(fit, axis, hi)
    for _ in range(9):
        mid = math.sqrt(lo * hi)
        if sine_gain(fit, axis, mid) > g:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


# --- fast fit: the measured step rows -----------------------------------------


def test_fast_fit_reproduces_measured_steps():
    t, tr = step_response("fast", t_end_s=2.0)
    rise_el, os_el = rise_and_overshoot(t, tr.el_meas_rad, EL_STEP_RAD)
    rise_az, os_az = rise_and_overshoot(t, tr.az_meas_rad, AZ_STEP_RAD)
    assert rise_el == pytest.approx(0.120, rel=0.15)
    assert 0.04 <= os_el <= 0.07
    assert rise_az == pytest.approx(0.160, rel=0.15)
    assert os_az < 0.01
    # and much closer than the tolerance: the fit is exact up to quantisation
    assert rise_el == pytest.approx(0.120, abs=0.002)
    assert rise_az == pytest.approx(0.160, abs=0.002)
    assert os_el == pytest.approx(0.056, abs=0.003)


def test_fast_fit_does_not_claim_the_slow_rows():
    # documented: the fast fit's bandwidth is ~2.85 Hz (el), far from 0.53 Hz
    assert sine_gain("fast", "el", 0.53) > 0.95


# --- slow fit: zeta / wn / bandwidth rows -------------------------------------


def test_slow_fit_reproduces_zeta_wn_from_its_step():
    t, tr = step_response("slow", t_end_s=8.0)
    # true shaft angle: the azimuth's undershoot (0.07 % of the step) is
    # below one encoder count, so its trough cannot be timed on the encoder
    z_el, wn_el = apparent_zeta_wn(t, tr.el_rad, EL_STEP_RAD)
    z_az, wn_az = apparent_zeta_wn(t, tr.az_rad, AZ_STEP_RAD)
    assert z_el == pytest.approx(0.655, rel=0.05)
    assert wn_el == pytest.approx(3.81, rel=0.05)
    assert z_az == pytest.approx(0.757, rel=0.05)
    assert wn_az == pytest.approx(10.64, rel=0.05)
    # the slow fit does not reproduce the rise-time rows (documented)
    rise_el, _ = rise_and_overshoot(t, tr.el_meas_rad, EL_STEP_RAD)
    assert rise_el > 0.5


def test_slow_fit_reproduces_bandwidth_rows():
    assert bandwidth_hz("slow", "el", 0.3, 0.9) == pytest.approx(0.53, rel=0.05)
    assert bandwidth_hz("slow", "az", 1.0, 2.5) == pytest.approx(1.65, rel=0.05)


# --- hold: noise on -------------------------------------------------------------


def test_hold_rms_and_vq_match_measured_rows():
    plant = GimbalPlant(GimbalPlantConfig(fit="fast", hold_noise=True, seed=11))
    t = np.arange(0.0, 180.0, 0.005)
    cmd_el, cmd_az = 0.3, -0.2
    tr = plant.simulate(t, cmd_el, cmd_az)
    m = t > 2.0
    err_el = np.degrees(tr.el_meas_rad[m] - cmd_el)
    err_az = np.degrees(tr.az_meas_rad[m] - cmd_az)
    rms_el = math.sqrt(np.mean(err_el**2))
    rms_az = math.sqrt(np.mean(err_az**2))
    assert rms_el == pytest.approx(0.46, rel=0.20)
    assert rms_az == pytest.approx(0.47, rel=0.20)
    assert np.mean(tr.el_vq_v[m]) == pytest.approx(0.46, abs=0.05)
    assert abs(np.mean(tr.az_vq_v[m])) < 0.05


def test_hold_noise_off_holds_exactly():
    plant = GimbalPlant(GimbalPlantConfig(hold_noise=False))
    t = np.arange(0.0, 3.0, 0.005)
    tr = plant.simulate(t, 0.3, -0.2)
    assert abs(tr.el_meas_rad[-1] - 0.3) <= ENCODER_STEP_RAD / 2 + 1e-12
    assert abs(tr.az_rad[-1] + 0.2) < 1e-6


# --- limits, quantisation, numerics ---------------------------------------------


def test_velocity_and_voltage_limits_on_a_large_step():
    plant = GimbalPlant(GimbalPlantConfig(hold_noise=False))
    t = np.arange(0.0, 2.0, 0.005)
    tr = plant.simulate(t, 1.5, 3.0)
    p_el = FITS["fast"]["el"]
    assert np.max(np.abs(tr.el_vel_rad_s)) <= p_el.vel_limit_rad_s + 1e-6
    assert np.max(np.abs(tr.el_vel_rad_s)) > 0.9 * p_el.vel_limit_rad_s  # it is reached
    assert np.max(np.abs(tr.el_vq_v)) <= 8.0 + 1e-9
    assert np.max(np.abs(tr.az_vq_v)) == pytest.approx(11.0)  # saturates
    assert tr.el_rad[-1] == pytest.approx(1.5, abs=1e-3)
    assert tr.az_rad[-1] == pytest.approx(3.0, abs=1e-3)


def test_measured_angle_is_14_bit_quantised():
    plant = GimbalPlant(GimbalPlantConfig(hold_noise=True, seed=3))
    t = np.arange(0.0, 2.0, 0.005)
    tr = plant.simulate(t, 0.123, 0.456)
    counts = tr.el_meas_rad / ENCODER_STEP_RAD
    assert np.allclose(counts, np.round(counts), atol=1e-6)
    assert np.all(np.abs(tr.el_meas_rad - tr.el_rad) <= ENCODER_STEP_RAD / 2 + 1e-12)
    assert quantise_angle(ENCODER_STEP_RAD * 0.6) == pytest.approx(ENCODER_STEP_RAD)


def test_exact_discretisation_is_step_size_independent():
    # the linear path is exact: 5 ms steps land on the 1 ms trajectory
    t1, tr1 = step_response("slow", t_end_s=1.0, dt_s=0.001)
    t5, tr5 = step_response("slow", t_end_s=1.0, dt_s=0.005)
    assert np.allclose(tr5.el_rad[1:], tr1.el_rad[5::5][: len(tr5.el_rad) - 1], atol=1e-9)
    assert np.allclose(tr5.az_rad[1:], tr1.az_rad[5::5][: len(tr5.az_rad) - 1], atol=1e-9)


def test_step_is_causal_and_matches_simulate():
    a = GimbalPlant(GimbalPlantConfig(seed=5))
    b = GimbalPlant(GimbalPlantConfig(seed=5))
    t = np.arange(0.0, 1.0, 0.005)
    cmd = 0.2 * np.sin(3 * t)
    tr = a.simulate(t, cmd, -cmd)
    rows = [b.step(ti, ci, -ci) for ti, ci in zip(t, cmd)]
    assert np.array_equal(tr.el_meas_rad, [r.el_meas_rad for r in rows])
    assert np.array_equal(tr.az_vq_v, [r.az_vq_v for r in rows])
    # a command given at t only acts after t
    c = GimbalPlant(GimbalPlantConfig(hold_noise=False))
    c.step(0.0)
    s = c.step(0.005, 1.0, 1.0)
    assert s.el_rad == 0.0 and s.az_rad == 0.0
    assert c.step(0.010).el_rad > 0.0


def test_same_seed_same_noise_other_seed_differs():
    t = np.arange(0.0, 5.0, 0.005)
    a = GimbalPlant(GimbalPlantConfig(seed=1)).simulate(t, 0.1, 0.1)
    b = GimbalPlant(GimbalPlantConfig(seed=1)).simulate(t, 0.1, 0.1)
    c = GimbalPlant(GimbalPlantConfig(seed=2)).simulate(t, 0.1, 0.1)
    assert np.array_equal(a.el_rad, b.el_rad)
    assert not np.array_equal(a.el_rad, c.el_rad)


def test_resonance_rings_at_4_9_hz():
    t = np.arange(0.0, 8.0, 0.001)
    plain = GimbalPlant(GimbalPlantConfig(hold_noise=False)).simulate(t, EL_STEP_RAD, 0.0)
    res = GimbalPlant(GimbalPlantConfig(hold_noise=False, resonance=True)).simulate(t, EL_STEP_RAD, 0.0)
    d = res.el_rad - plain.el_rad
    assert np.max(np.abs(d)) > math.radians(0.05)
    m = t > 1.0
    spec = np.abs(np.fft.rfft(d[m] * np.hanning(m.sum())))
    f = np.fft.rfftfreq(m.sum(), 0.001)
    assert f[np.argmax(spec)] == pytest.approx(4.9, abs=0.2)
    assert np.all(res.az_rad == plain.az_rad)  # elevation only


def test_fault_injection_hooks():
    plant = GimbalPlant(GimbalPlantConfig(hold_noise=False))
    plant.step(0.0, 0.0, 0.0)
    plant.az.runaway_vel_rad_s = 20.0
    for k in range(1, 101):
        s = plant.step(k * 0.005)
    assert s.az_vel_rad_s == pytest.approx(20.0, rel=0.01)
    assert s.az_vel_meas_rad_s == pytest.approx(20.0, rel=0.05)
    plant.az.enabled = False
    for k in range(101, 501):
        s = plant.step(k * 0.005)
    assert abs(s.az_vel_rad_s) < 0.1 and s.az_vq_v == 0.0
    plant.az.runaway_vel_rad_s = None
    plant.az.enabled = True
    plant.az.hold_here()
    held = s.az_meas_rad
    for k in range(501, 601):
        s = plant.step(k * 0.005)
    assert s.az_meas_rad == pytest.approx(held, abs=0.01)  # resumed at the current angle
    # an encoder glitch shows in the measured angle only
    plant.el.encoder_offset_rad = 0.5
    s = plant.step(601 * 0.005)
    assert s.el_meas_rad == pytest.approx(0.5, abs=1e-3) and abs(s.el_rad) < 1e-6
    assert s.el_vel_meas_rad_s > 40.0  # a tier-1 spike for the fault machine


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="fit"):
        GimbalPlantConfig(fit="medium")
    plant = GimbalPlant()
    plant.step(1.0)
    with pytest.raises(ValueError, match="finite"):
        plant.step(1.1, math.nan, 0.0)
    with pytest.raises(ValueError, match="before"):
        plant.step(0.5)
