"""The simulators' "original" modes behave as the original boards do (the
gimbal controller's fault text, order, number formats, blocking pause and
nearest-turn commands), and the "ours" modes keep our firmware's behaviour.
Everything runs in simulated time on the pure cores; expected values are
worked out by hand from the original firmware's rules (docs/wire/gimbal-link.md)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from common.models.fault_machine import (
    DUMP_LEN, FaultMachine, FaultState, OriginalFaultMachine, arduino_float, make_fault_machine)
from common.models.gimbal_board import (
    TICK_S, BoardConfig, GimbalBoard, OriginalLineParser, c_atof, nearest_turn, turn_offset)
from common.models.gimbal_plant import GimbalPlant, GimbalPlantConfig

EM = "\u2014"
DT = 0.001  # 1 kHz fault-machine ticks


def tick_all(fm, t, vel_el, ang_el, vel_az=0.0, ang_az=0.0, vq=0.0):
    """Tick `fm` at each time in t; returns [(t, line)] and the pauses seen."""
    lines, pauses = [], []
    busy = -1.0
    for k, tk in enumerate(t):
        if tk < busy - 1e-9:
            continue
        def at(x):
            return x[k] if isinstance(x, np.ndarray) else x
        r = fm.tick(tk, at(vel_el), at(ang_el), at(vel_az), at(ang_az), vq, vq)
        lines += [(round(tk, 6), ln) for ln in r.lines]
        if r.pause_s:
            pauses.append((round(tk, 6), r.pause_s))
            busy = tk + r.pause_s
    return lines, pauses


# -- number format ---------------------------------------------------------------

def test_arduino_float_format():
    assert arduino_float(25.0) == "25.00"
    assert arduino_float(0.125) == "0.13"  # adds 0.005 then truncates (Python's %.2f gives 0.12)
    assert arduino_float(-0.001) == "-0.00"  # a '-' for any negative value
    assert arduino_float(-0.0) == "0.00"
    assert arduino_float(-3.14159) == "-3.14"
    assert arduino_float(math.nan) == "nan" and arduino_float(math.inf) == "inf"
    assert arduino_float(5e9) == "ovf"


# -- the original fault machine: text, order, formats -----------------------------

def test_spike_dump_comes_first_in_the_originals_format_then_hold_and_recovery():
    fm = OriginalFaultMachine()
    t = np.arange(0.0, 4.0, DT)
    vel = np.zeros_like(t)
    vel[1000] = 50.0  # t = 1.000 s
    ang = np.full_like(t, 0.25)
    lines, pauses = tick_all(fm, t, vel, ang, vq=0.46)
    text = [ln for _, ln in lines]
    # the dump first: header, the 8 ring samples oldest first (2 decimals), the end marker
    assert text[0] == "=FAULT DUMP [E]: vel\tangle\tVq"
    assert text[1:1 + DUMP_LEN] == ["0.00\t0.25\t0.46"] * 7 + ["50.00\t0.25\t0.46"]
    assert text[1 + DUMP_LEN] == "=END DUMP"
    assert text[2 + DUMP_LEN] == "SPIKE [E] #1"  # the event line after the dump
    assert lines[2 + DUMP_LEN][0] == 1.0
    # 2 s later |vel| < 3: recovered, with the original's wording
    assert lines[3 + DUMP_LEN] == (3.0, "GLITCH [E]: recovered after 2000ms, 0 extensions")
    assert len(lines) == 4 + DUMP_LEN and pauses == []


def test_a_ring_that_was_never_filled_dumps_zeros():
    fm = OriginalFaultMachine()
    r = fm.tick(0.0, 41.0, 1.5, 0.0, 0.0, -2.0, 0.0)
    assert r.lines[1:DUMP_LEN + 1] == ["0.00\t0.00\t0.00"] * 7 + ["41.00\t1.50\t-2.00"]


def test_hold_extensions_and_the_thirty_second_halt_with_em_dash():
    fm = OriginalFaultMachine()
    t = np.arange(0.0, 40.0, DT)
    vel = np.where(t > 1.0, 25.0, 0.0)  # spike at 1.001 s (25 < 40: a spike needs > 40)
    vel[1001] = 45.0
    lines, _ = tick_all(fm, t, vel, 0.0)
    text = [ln for _, ln in lines]
    i = text.index("SPIKE [E] #1")
    # hold from 1.001 s; checkpoints every 2 s while |vel| >= 3
    assert lines[i + 1] == (3.001, "GLITCH [E]: extending hold #1 vel=25.00 total=2000ms")
    assert lines[i + 2] == (5.001, "GLITCH [E]: extending hold #2 vel=25.00 total=4000ms")
    assert text[i + 14] == "GLITCH [E]: extending hold #14 vel=25.00 total=28000ms"
    # 30 000 ms after the hold began: halted, the whole board
    assert lines[i + 15] == (31.001, f"GLITCH [E]: no recovery in 30s, vel=25.00 {EM} "
                                     "physical sensor fault suspected. Halted.")
    assert len(lines) == i + 16  # nothing after a halt
    assert fm.board_halted and fm.el.state == fm.az.state == FaultState.HALTED


def test_eleven_spikes_halt_with_the_wiring_hint():
    fm = OriginalFaultMachine()
    t = np.arange(0.0, 30.0, DT)
    vel = np.zeros_like(t)
    for k in range(11):
        vel[int(round((1.0 + 2.5 * k) / DT))] = -60.0
    lines, _ = tick_all(fm, t, 0.0, 0.0, vel, 0.0)
    text = [ln for _, ln in lines]
    assert [ln for ln in text if ln.startswith("SPIKE [A] #")] == [f"SPIKE [A] #{k}" for k in range(1, 12)]
    assert text.count("=END DUMP") == 11
    assert text.count("GLITCH [A]: recovered after 2000ms, 0 extensions") == 10
    assert text[-2:] == ["SPIKE [A] #11", f"SPIKE [A]: too many, halted {EM} check SPI wiring/EMI"]
    assert lines[-1][0] == 26.0 and fm.board_halted


def test_tier2_glitch_high_speed_little_travel():
    """|vel| > 15 for more than 500 ms with < 1 rad of travel: the original's
    tier-2 glitch path (dump, GLITCH #n travel=, a hold); the 11th halts."""
    fm = OriginalFaultMachine()
    # 20 rad/s reported, angle creeping 0.3 rad/s: travel 0.15 rad after 0.501 s
    t = np.arange(0.0, 0.7, DT)
    vel = np.where(t >= 0.1, 20.0, 0.0)
    ang = np.where(t >= 0.1, 0.3 * (t - 0.1), 0.0)
    lines, _ = tick_all(fm, t, vel, ang)
    # last safe tick 0.099 s; fires on the first tick with now - last_safe > 500 ms: 0.600 s
    text = [ln for _, ln in lines]
    assert text[0] == "=FAULT DUMP [E]: vel\tangle\tVq" and text[9] == "=END DUMP"
    assert lines[10] == (0.6, "GLITCH [E] #1 travel=0.15")  # 0.3 * 0.5 rad (tracking armed at 0.1 s)
    assert fm.el.state == FaultState.GLITCH_HOLD
    # ten more, each after the previous hold recovered: the 11th halts
    fm = OriginalFaultMachine()
    t = np.arange(0.0, 11 * 3.0, DT)
    phase = np.mod(t, 3.0)
    vel = np.where(phase < 0.6, 20.0, 0.0)
    lines, _ = tick_all(fm, t, 0.0, 0.0, vel, 0.0)
    text = [ln for _, ln in lines]
    assert sum(ln.startswith("GLITCH [A] #") for ln in text) == 11
    assert text[-1] == f"GLITCH [A]: too many, halted {EM} check SPI wiring/EMI"


def test_runaway_recovering_blocks_the_whole_board_for_two_seconds_then_halts_on_the_fourth():
    fm = OriginalFaultMachine()
    t = np.arange(0.0, 40.0, DT)
    run = (np.mod(t, 6.0) >= 1.0) & (np.mod(t, 6.0) < 2.0)
    vel = np.where(run, 20.0, 0.0)
    ang = np.cumsum(vel) * DT
    lines, pauses = tick_all(fm, t, vel, ang, 0.5, 0.0)
    text = [ln for _, ln in lines]
    # armed on the first fast tick (1.000 s, last safe 0.999 s); fires at 1.500 s
    i = text.index("RUNAWAY [E] #1")
    assert text[i - 1] == "=END DUMP" and text[i + 1] == "RUNAWAY [E]: recovering"
    assert lines[i][0] == 1.5
    assert pauses[0] == (1.5, 2.0)
    assert [ln for ln in text if ln.startswith("RUNAWAY [E] #")] == [f"RUNAWAY [E] #{k}" for k in (1, 2, 3, 4)]
    assert text[-1] == "RUNAWAY [E]: halted" and fm.board_halted
    assert len(pauses) == 3  # the fourth halts instead of pausing
    # no "HALT [..]" lines, no banner-style text: only the original's wording
    assert not any(ln.startswith("HALT") for ln in text)


def test_the_pause_delays_the_other_axis_clock():
    """After delay(2000) in elevation's check, azimuth's check in the same
    tick reads millis() 2 s later: a fast azimuth trips at once."""
    fm = OriginalFaultMachine()
    for k in range(600):
        t = k * DT
        r = fm.tick(t, 20.0 if t >= 0.05 else 0.0, 3.0 * t, 16.0 if t >= 0.3 else 0.0, 0.0)
        if r.pause_s:
            break
    assert t == pytest.approx(0.55)  # elevation: last safe 0.049 s, fires at 0.550 s
    i = r.lines.index("RUNAWAY [E]: recovering")
    # azimuth's check ran at 2.550 s: last safe 0.299 s, > 500 ms, no travel: a tier-2 glitch
    assert r.lines[i + 1] == "=FAULT DUMP [A]: vel\tangle\tVq"
    assert r.lines[-1] == "GLITCH [A] #1 travel=0.00" and r.pause_s == 2.0


def test_our_modes_keep_our_firmwares_text():
    fm = make_fault_machine("isolated")
    assert isinstance(fm, FaultMachine)
    r = fm.tick(0.0, 50.0, 0.0, 0.0, 0.0, 0.46, 0.0)
    assert r.lines[0] == "SPIKE [E] #1" and r.lines[1] == "=FAULT DUMP [E]: vel\tangle\tVq"
    assert r.lines[2] == "50.000\t0.0000\t0.460" and r.pause_s == 0.0
    with pytest.raises(ValueError, match="make_fault_machine"):
        FaultMachine("original")


# -- nearest-turn commands, boot angle, the original's line parser -----------------

def test_nearest_turn_rule_by_hand():
    # A100 from 0.3 rad: 100 - 0.3 = 99.7; minus 16 turns (100.531) = -0.831; 0.3 - 0.831
    assert nearest_turn(100.0, 0.3) == pytest.approx(-0.531, abs=5e-4)
    assert nearest_turn(7.0, 0.0) == pytest.approx(7.0 - 2 * math.pi, abs=1e-6)
    assert nearest_turn(0.0, 6.2) == pytest.approx(2 * math.pi, abs=1e-6)  # home from a boot at 6.2
    assert turn_offset(6.2) == pytest.approx(2 * math.pi) and turn_offset(3.0) == 0.0


def test_the_originals_line_parser():
    p = OriginalLineParser()
    got = p.feed(b"A-12.3456789012\nEjunk\nA1e-1\rE\nX5\nE0.5")
    # 11 bytes kept: "A-12.345678"; atof("junk") = 0; exponent read; "E" alone ignored; no '\n' yet
    assert got[0] == ("az", pytest.approx(-12.345678, abs=1e-5))
    assert got[1:] == [("el", 0.0), ("az", pytest.approx(0.1))]
    assert p.feed(b"\n") == [("el", 0.5)]
    assert c_atof(b"  -2.5xyz") == -2.5 and c_atof(b"") == 0.0


def board(firmware="original", boot_az=0.0, fault_mode=None, feedback_version=1):
    cfg = BoardConfig(firmware=firmware, feedback_version=feedback_version, boot_az_rad=boot_az)
    el0, az0 = GimbalBoard.true_boot_angles(cfg)
    plant = GimbalPlant(GimbalPlantConfig(hold_noise=False, el0_rad=el0, az0_rad=az0))
    mode = fault_mode or ("original" if firmware == "original" else "isolated")
    return GimbalBoard(cfg, plant, make_fault_machine(mode))


def run_board(b, t_from, t_to, commands=None):
    """Step the board on its 5 ms grid; commands {t: bytes}. Returns
    [(t, text_bytes, frame_or_None)] per step."""
    out = []
    commands = dict(commands or {})
    k0, k1 = int(round(t_from / TICK_S)), int(round(t_to / TICK_S))
    for k in range(k0, k1):
        t = k * TICK_S
        rx = b"".join(v for tc, v in list(commands.items()) if tc <= t + 1e-9)
        for tc in [tc for tc in commands if tc <= t + 1e-9]:
            del commands[tc]
        n0 = b.frames_sent
        data = b.step(t, rx)
        frame = None
        if b.frames_sent > n0:
            frame, data = data[-21:], data[:-21]
        out.append((t, data, frame))
    return out


def az_of(frame):
    return struct.unpack("<BIffff", frame)[3]


def test_boot_angle_near_two_pi_reads_two_pi_at_home_and_commands_take_the_nearest_turn():
    b = board(boot_az=6.2)
    steps = run_board(b, 0.0, 2.0)
    assert steps[0][1] == b""  # no start-up text at all
    assert az_of(steps[-1][2]) == pytest.approx(2 * math.pi, abs=0.002)  # home is 2 pi in its count
    assert b.sample.az_rad == pytest.approx(0.0, abs=0.002)  # ... and 0 for real
    # A100: nearest equivalent of 100 to 6.283 is 100 - 15 turns = 5.752 (true -0.531)
    steps = run_board(b, 2.0, 4.0, {2.0: b"A100.000000\n"})
    assert az_of(steps[-1][2]) == pytest.approx(100 - 15 * 2 * math.pi, abs=0.002)
    assert b.sample.az_rad == pytest.approx(-0.531, abs=0.003)
    # an unwrapped command one turn up (A12.0 from 5.752) is taken as 12 - 2 pi = 5.717: no turn
    steps = run_board(b, 4.0, 6.0, {4.0: b"A12.000000\n"})
    assert az_of(steps[-1][2]) == pytest.approx(12.0 - 2 * math.pi, abs=0.002)


def test_ours_honours_unwrapped_commands_and_prints_its_start_up_lines():
    b = board("ours")
    assert b.startup_bytes().split(b"\r\n")[:4] == [
        b"gimbal controller: feedback v1, per-axis fault isolation",
        b"CAL [E]: initFOC ok, zero_electric_angle 3.7300, direction 1",
        b"CAL [A]: initFOC ok, zero_electric_angle 4.1300, direction 1", b"READY"]
    assert board("original").startup_bytes() == b""
    steps = run_board(b, 0.0, 3.0, {0.1: b"A7.000000\n"})
    assert az_of(steps[-1][2]) == pytest.approx(7.0, abs=0.002)  # a full turn and more, as asked
    with pytest.raises(ValueError, match="boot_az_rad"):
        BoardConfig(firmware="ours", boot_az_rad=6.2)
    with pytest.raises(ValueError, match="v1"):
        BoardConfig(firmware="original", feedback_version=2)


def test_original_runaway_pauses_the_whole_board_for_two_seconds():
    b = board(boot_az=0.0)
    b.inject(1.0, "runaway", "az")
    steps = run_board(b, 0.0, 6.0, {2.5: b"E0.200000\n"})
    i = next(k for k, s in enumerate(steps) if b"RUNAWAY [A]: recovering" in s[1])
    t_rec = steps[i][0]
    text = steps[i][1].decode()
    assert text.index("=FAULT DUMP [A]") < text.index("=END DUMP") < text.index("RUNAWAY [A] #1")
    assert 1.4 < t_rec < 1.7
    # nothing at all from the board for 2 s: no frames, no text
    assert steps[i][2] is None
    paused = [s for s in steps if t_rec < s[0] < t_rec + 2.0 - 1e-9]
    assert len(paused) == 399 and all(s[1] == b"" and s[2] is None for s in paused)
    after = [s for s in steps if s[0] >= t_rec + 2.0 - 1e-9]
    assert after[0][2] is not None  # frames again right after the pause
    # the elevation command sent during the pause is read after it
    assert b.commanded["el"] == pytest.approx(0.2)


def test_ours_runaway_pauses_one_axis_and_keeps_talking():
    b = board("ours")
    b.inject(1.0, "runaway", "az")
    steps = run_board(b, 0.0, 5.0)
    i = next(k for k, s in enumerate(steps) if b"RUNAWAY [A] #1" in s[1])
    assert steps[i][1].decode().startswith("RUNAWAY [A] #1\r\n=FAULT DUMP [A]")
    assert all(s[2] is not None for s in steps)  # a frame every tick
    assert any(b"RUNAWAY [A]: resumed after 2000ms" in s[1] for s in steps)


# -- the beacon: quantisation, the clamp, the two streams ------------------------

from common.codec.beacon import FrameDecoder, encode_v1  # noqa: E402
from common.models.scenario import load_scenario  # noqa: E402

V1 = struct.Struct("<HIiihhhhhhhBB")


def v1_fields(**kw):
    base = dict(frame_id=1, timestamp_ms=0, lat_deg=47.3977419, lon_deg=8.5455939, alt_msl_m=0.0,
                fix_type=3, h_acc_m=1.0)
    base.update(kw)
    return V1.unpack(encode_v1(**base)[2:32])


def test_original_quantisation_truncates_every_field_by_hand():
    f = v1_fields(quantise="original", alt_msl_m=123.459, vel_ned_mps=(1.239, -2.0019, -0.0159),
                  quat_xyz=(0.5, -0.12345, 0.99999), h_acc_m=4.49)
    # lat/lon: the receiver's 1e-7 deg integers, sent as they are
    assert f[2:4] == (473977419, 85455939)
    # 123459 mm / 10 -> 12345 cm (toward zero; ours rounds to 12346)
    assert f[4] == 12345
    # 1239 mm/s -> 1.239 * 100 = 123.9 -> 123; -2002 -> -200.2 -> -200; -16 -> -1.6 -> -1
    assert f[5:8] == (123, -200, -1)
    # 0.5 * 32767 = 16383.5 -> 16383; -0.12345 * 32767 = -4045.08 -> -4045; 32766.67 -> 32766
    assert f[8:11] == (16383, -4045, 32766)
    # HDOP nibble: 4.49 m / 3 * 2 = 2.993 -> 2 (HDOP 1.0); fix type 3 in the high nibble
    assert f[11] == (3 << 4) | 2
    ours = v1_fields(quantise="ours", alt_msl_m=123.459, vel_ned_mps=(1.239, -2.0019, -0.0159),
                     quat_xyz=(0.5, -0.12345, 0.99999), hdop=1.5)
    assert ours[4:11] == (12346, 124, -200, -2, 16384, -4045, 32767) and ours[11] == (3 << 4) | 3


@pytest.mark.parametrize("h_acc_m,nibble", [(0.0, 0), (1.4, 0), (1.5, 1), (2.25, 1), (3.0, 2),
                                             (4.5, 3), (22.5, 15), (30.0, 15), (4294967.295, 15)])
def test_original_hdop_nibble_from_hacc(h_acc_m, nibble):
    # min(floor(2 hAcc / 3 m), 15): HDOP = hAcc / 3 m in half steps, 7.5 at most
    assert v1_fields(quantise="original", h_acc_m=h_acc_m)[11] & 0x0F == nibble


def test_altitude_clamp_at_the_int16_extremes_and_only_they_mean_clamped():
    for q in ("ours", "original"):
        assert v1_fields(quantise=q, alt_msl_m=-400.0)[4] == -32768
        assert v1_fields(quantise=q, alt_msl_m=400.0)[4] == 32767
    dec = FrameDecoder()
    (low,) = dec.feed(encode_v1(frame_id=1, timestamp_ms=0, lat_deg=0, lon_deg=0, alt_msl_m=-400.0))
    (real,) = dec.feed(encode_v1(frame_id=2, timestamp_ms=0, lat_deg=0, lon_deg=0, alt_msl_m=-327.67))
    (high,) = dec.feed(encode_v1(frame_id=3, timestamp_ms=0, lat_deg=0, lon_deg=0, alt_msl_m=327.67))
    assert low.alt_saturated and math.isnan(low.alt_msl_m)
    assert not real.alt_saturated and real.alt_msl_m == pytest.approx(-327.67)
    assert high.alt_saturated and math.isnan(high.alt_msl_m)
    with pytest.raises(ValueError, match="h_acc_m"):
        encode_v1(frame_id=1, timestamp_ms=0, lat_deg=0, lon_deg=0, alt_msl_m=0, quantise="original")


def test_original_beacon_two_streams_share_one_counter_and_send_fresh_frames_without_a_fix():
    from common.models.beacon_frames import BOOT_MS, BeaconSim

    sc = load_scenario("circle", ['frames.firmware="original"', "frames.version=1"])
    t, fresh, idx = sc.frames.schedule(1.0)
    # IMU samples k/112 s seen by the first 4 ms loop after them: loops 0, 3, 5, 7, 9, 12, ...
    att_t = t[~fresh]
    assert np.allclose(att_t[:6], [0.0, 0.012, 0.020, 0.028, 0.036, 0.048])
    assert att_t.size == 112
    # fresh frames every 25 loops = 100 ms, whether or not a fix arrived
    assert np.allclose(t[fresh], np.arange(10) * 0.1)
    # in loop 0 the attitude frame goes first, then the fresh one
    assert list(fresh[:2]) == [False, True] and t[0] == t[1] == 0.0
    sim = BeaconSim(sc, 0, 230400)
    frames = [f for j in range(t.size) for f in FrameDecoder().feed(sim._frame(j))]
    assert [f.frame_id for f in frames] == list(range(t.size))  # one counter for both streams
    assert [f.gps_fresh for f in frames] == list(fresh)
    first_fresh = frames[1]
    assert first_fresh.gps_fresh and first_fresh.fix_type == 0  # fresh, before any fix (fix at 30 ms)
    assert first_fresh.lat_deg == 0.0 and first_fresh.timestamp_ms == BOOT_MS
    later = [f for f in frames if f.gps_fresh][1:]
    assert all(f.fix_type == 3 for f in later)
    assert all(f.timestamp_ms == BOOT_MS + round(tt * 1000) for f, tt in zip(frames, t))


def test_our_112hz_pattern_marks_the_first_frame_after_each_fix():
    sc = load_scenario("circle", ['frames.pattern="112hz"', "frames.version=1"])
    t, fresh, idx = sc.frames.schedule(1.0)
    # fixes reach the beacon at 0.03 + 0.1 k s; the next frame (j / 112 s) is fresh
    want = [int(math.ceil((0.03 + 0.1 * k) * 112 - 1e-9)) for k in range(10)]
    assert list(np.flatnonzero(fresh)) == want
    assert list(idx[fresh]) == list(range(10))
    with pytest.raises(Exception, match="only v1"):
        load_scenario("circle", ['frames.firmware="original"', "frames.version=2"])
