"""The gimbal service's device seam (services/gimbal/backend.py) and the
feedback parser, against the simulated boards (common/models/gimbal_board.py)
in simulated time: the original's turn counting, feedback far from zero,
its UTF-8 halt lines, and the safety gate in front of both backends."""

from __future__ import annotations

import math
import random
import struct
from types import SimpleNamespace

import pytest

from common.codec.gimbal_link import Feedback, FeedbackParser, ParserNote, TextLine, encode_feedback_v1
from common.models.fault_machine import make_fault_machine
from common.models.gimbal_board import TICK_S, BoardConfig, GimbalBoard
from common.models.gimbal_plant import GimbalPlant, GimbalPlantConfig
from common.pointing.mount import TravelLimits
from common.pointing.safety_gate import SafetyGate, SafetyParams
from services.gimbal.backend import (
    NEAREST_TURN_MAX_STEP_RAD, BackendNote, OriginalBackend, OursBackend, make_backend)

EM = "\u2014"
TWO_PI = 2 * math.pi


def make_board(firmware="original", boot_az=0.0, feedback_version=1):
    cfg = BoardConfig(firmware=firmware, feedback_version=feedback_version, boot_az_rad=boot_az)
    el0, az0 = GimbalBoard.true_boot_angles(cfg)
    plant = GimbalPlant(GimbalPlantConfig(hold_noise=False, el0_rad=el0, az0_rad=az0))
    return GimbalBoard(cfg, plant, make_fault_machine("original" if firmware == "original" else "isolated"))


def board_stream(b, t_end, t0=0.0):
    """Run the board with no commands: (bytes per step, frames sent, its text lines)."""
    chunks, lines = [b.startup_bytes()], []
    for k in range(int(round(t0 / TICK_S)), int(round(t_end / TICK_S))):
        n0 = b.frames_sent
        data = b.step(k * TICK_S)
        chunks.append(data)
        text = data[:-21] if b.frames_sent > n0 else data
        lines += [ln.decode() for ln in text.split(b"\r\n") if ln]
    return chunks, lines


def test_feedback_far_beyond_the_travel_keeps_flowing_and_says_it_relearned():
    """A runaway leaves the original's azimuth at ~19 rad, outside the default
    travel (+-4 pi) plus margin (2 pi) = +-18.85 rad: after a run of
    consistent frames the parser re-learns the range; frames keep coming."""
    b = make_board()
    b.inject(1.0, "runaway", "az")
    chunks, lines = board_stream(b, 40.0)
    be = OriginalBackend(TravelLimits())
    items = [it for c in chunks for it in be.feed(c)]
    frames = [it for it in items if isinstance(it, Feedback)]
    notes = [it for it in items if isinstance(it, BackendNote)]
    az_end = struct.unpack("<BIffff", chunks[-1][-21:])[3]
    assert az_end > 18.9  # the firmware's count after the runaway (its turn offset is 0 here)
    # lost: the 10 frames the turn offset was learned from, and the run before the relearn
    assert b.frames_sent - len(frames) <= 10 + be.parser.relearn_after + 2
    assert be.parser.range_relearned == 1 and be.parser.range_rejected == be.parser.relearn_after - 1
    assert any(n.kind == "range_relearned" and "re-learned" in n.text for n in notes)
    assert frames[-1].az_rad == pytest.approx(az_end, abs=1e-6)
    # no junk: the text lines are exactly the board's
    assert [it.text for it in items if isinstance(it, TextLine)] == lines
    # the fixed 20 rad rule of old would lose everything from here on
    old = FeedbackParser(max_abs_angle_rad=20.0, relearn_after=10**9)
    old_frames = [it for c in chunks for it in old.feed(c) if isinstance(it, Feedback)]
    assert not any(f.az_rad > 20.0 for f in old_frames)


def test_twenty_one_radians_after_runaways_with_the_default_parser():
    # 8 000 frames at 21 rad (a board after runaways), with the parser's default ranges
    p = FeedbackParser()
    data = b"".join(encode_feedback_v1(1000 + 5000 * k, 0.1, 21.0 + 1e-4 * (k % 7), 0.5, -0.2)
                    for k in range(8000))
    got = [it for it in p.feed(data) + p.flush()]
    frames = [it for it in got if isinstance(it, Feedback)]
    assert len(frames) >= 8000 - p.relearn_after
    assert sum(isinstance(it, ParserNote) for it in got) == 1
    assert not any(isinstance(it, TextLine) for it in got)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_halt_line_arrives_whole_em_dash_included_in_any_chunking(seed):
    lines = [f"GLITCH [E]: no recovery in 30s, vel=25.00 {EM} physical sensor fault suspected. Halted.",
             f"SPIKE [A]: too many, halted {EM} check SPI wiring/EMI",
             f"GLITCH [A]: too many, halted {EM} check SPI wiring/EMI", "RUNAWAY [E]: halted",
             "=FAULT DUMP [A]: vel\tangle\tVq", "-0.00\t6.28\t0.46", "=END DUMP"]
    stream = b""
    for k in range(60):
        stream += encode_feedback_v1(5000 * k, 0.0, 6.28, 0.46, 0.0)
        if k % 8 == 3:
            stream += lines[(k // 8) % len(lines)].encode() + b"\r\n"
    rng = random.Random(seed)
    p = FeedbackParser()
    got = []
    i = 0
    while i < len(stream):  # random chunk sizes: UTF-8 sequences split across reads
        n = rng.randint(1, 30)
        got += p.feed(stream[i:i + n])
        i += n
    got += p.flush()
    want = [lines[(k // 8) % len(lines)] for k in range(60) if k % 8 == 3]
    assert [it.text for it in got if isinstance(it, TextLine)] == want
    assert sum(isinstance(it, Feedback) for it in got) >= 59
    assert p.bytes_discarded == 0


def test_the_originals_spike_halt_reaches_the_service_whole():
    b = make_board()
    for k in range(11):
        b.inject(1.0 + 2.5 * k, "spike", "az")
    chunks, lines = board_stream(b, 29.0)
    be = OriginalBackend(TravelLimits())
    items = [it for c in chunks for it in be.feed(c)]
    texts = [it.text for it in items if isinstance(it, TextLine)]
    assert texts[-1] == f"SPIKE [A]: too many, halted {EM} check SPI wiring/EMI" == lines[-1]
    assert texts == lines
    assert be.halted == texts[-1]
    assert any(isinstance(it, BackendNote) and it.kind == "halted" for it in items)


# -- the turn offset, the nearest-turn guard, mismatches ---------------------------------

def test_original_backend_learns_the_turn_offset_from_a_boot_near_two_pi():
    b = make_board(boot_az=6.2)
    chunks, _ = board_stream(b, 0.5)
    be = OriginalBackend(TravelLimits())
    items = [it for c in chunks for it in be.feed(c)]
    assert be.learned and be.offset["az"] == pytest.approx(TWO_PI) and be.offset["el"] == 0.0
    frames = [it for it in items if isinstance(it, Feedback)]
    assert frames[-1].az_rad == pytest.approx(b.sample.az_meas_rad, abs=1e-5)  # the cable angle
    assert any(isinstance(it, BackendNote) and it.kind == "turn_offset" for it in items)
    # the command goes out in the firmware's count: cable 0.5 rad -> A(2 pi + 0.5)
    line = be.command_line(0.0, 0.5)
    assert line == b"E0.000000\nA" + f"{TWO_PI + 0.5:.6f}".encode() + b"\n"
    # a step of more than NEAREST_TURN_MAX_STEP_RAD from the shaft is cut to it
    line = be.command_line(0.0, 4.0)
    az_cmd = float(line.split(b"A")[1])
    assert az_cmd == pytest.approx(be._meas_fw[1] + NEAREST_TURN_MAX_STEP_RAD, abs=1e-6)
    assert be.commands_limited == 1
    # configured instead of learned
    be2 = make_backend("original", TravelLimits(), learn_turn_offset=False, az_turns=1)
    assert be2.ready and be2.offset["az"] == TWO_PI


def test_a_board_that_is_not_what_the_config_says_stops_the_commands():
    be = OriginalBackend(TravelLimits())
    ours = make_board("ours", feedback_version=2)
    items = be.feed(ours.startup_bytes() + ours.step(0.0) + ours.step(TICK_S))
    assert be.blocked and not be.ready
    assert any(isinstance(it, BackendNote) and it.kind == "firmware_mismatch" for it in items)
    be = OursBackend(TravelLimits())
    be.feed(b"=END DUMP\r\n")
    assert "firmware mismatch" in be.blocked and "'original'" in be.blocked
    be = OursBackend(TravelLimits())
    be.feed(ours.startup_bytes())
    assert be.ready


# -- closed loop: gate + backend + board -------------------------------------------------

def closed_loop(firmware_board, backend, setpoint_az, t_end, boot_az=0.0, travel=None):
    """The gimbal service's loop in simulated time: board -> backend ->
    gate -> backend -> board, setpoints from setpoint_az(t). Returns the
    board's true azimuth per step, the refusals and the commanded cable angles."""
    travel = travel or TravelLimits()
    b = make_board(firmware_board, boot_az=boot_az)
    gate = SafetyGate(SafetyParams(start_armed=True, soft_start_s=0.2), travel)
    rx = b""
    true_az, cmds, refusals = [], [], []
    for k in range(int(round(t_end / TICK_S))):
        t = k * TICK_S
        for it in backend.feed(b.step(t, rx)):
            if isinstance(it, Feedback):
                gate.on_feedback(t, it.el_rad, it.az_rad)
        rx = b""
        ok, why = gate.on_setpoint(t, SimpleNamespace(el_shaft_rad=0.2, az_shaft_rad=setpoint_az(t)))
        if not ok:
            refusals.append(why)
        cmd = gate.tick(t)
        if cmd is not None and backend.ready:
            rx = backend.command_line(cmd.el_rad, cmd.az_rad)
            cmds.append(cmd.az_rad)
        true_az.append(b.sample.az_rad)
    return true_az, cmds, refusals


def unwind_profile(t):
    """Azimuth setpoint: wind up to 11.5 rad at 1.5 rad/s, stay 1 s, then the
    pointing law's unwind: back one turn (to 11.5 - 2 pi) at 3 rad/s, then hold."""
    if t < 1.0:
        return 0.0
    up = 1.0 + 11.5 / 1.5
    if t < up:
        return 1.5 * (t - 1.0)
    return max(11.5 - TWO_PI, 11.5 - 3.0 * max(0.0, t - up - 1.0))


def test_unwind_with_the_original_firmware_booted_near_two_pi_ends_unwound_within_travel():
    travel = TravelLimits()
    true_az, cmds, refusals = closed_loop("original", OriginalBackend(travel), unwind_profile, 17.0,
                                          boot_az=6.2)
    assert refusals == []
    assert max(true_az) <= travel.az_max_rad and min(true_az) >= travel.az_min_rad
    assert max(true_az) == pytest.approx(11.5, abs=0.05)  # wound up as asked
    assert true_az[-1] == pytest.approx(11.5 - TWO_PI, abs=0.02)  # and unwound: the real cable
    # without the backend's turn bookkeeping the same board ends a turn off
    naive, _, _ = closed_loop("original", OursBackend(travel), unwind_profile, 17.0, boot_az=6.2)
    assert abs(naive[-1] - (11.5 - TWO_PI)) > 3.0


@pytest.mark.parametrize("firmware", ["ours", "original"])
def test_the_gate_refuses_what_it_refused_before_with_both_backends(firmware):
    travel = TravelLimits(az_min_rad=-3.0, az_max_rad=3.0)

    def sp(t):
        return 0.0 if t < 1.0 else (3.5 if t < 1.5 else (float("nan") if t < 1.6 else 1.0))

    backend = make_backend(firmware, travel)
    true_az, cmds, refusals = closed_loop(firmware, backend, sp, 4.0, travel=travel,
                                          boot_az=6.2 if firmware == "original" else 0.0)
    assert len(refusals) == 120 and refusals[0] == "refused: az 3.5 rad outside travel -3.00..3.00"
    assert refusals[100:] == [refusals[100]] * 20 and "nan" in refusals[100]
    assert max(cmds) <= 3.0 and max(true_az) < 3.0
    assert true_az[-1] == pytest.approx(1.0, abs=0.02)


# -- the real processes: the gimbal service against the simulated original board ----------

@pytest.mark.slow
def test_gimbal_service_with_the_original_board_booted_near_two_pi(procs, bus, tmp_path):
    import threading
    import time

    from common import messages as M
    from common import topics as T
    from common.bus import wait_until

    got = {"fb": [], "ev": [], "simg": []}
    lock = threading.Lock()

    def rec(name):
        def f(m, _k):
            with lock:
                got[name].append(m)
        return f

    bus.subscribe(T.GIMBAL_FEEDBACK, rec("fb"))
    bus.subscribe(T.GIMBAL_EVENT, rec("ev"))
    bus.subscribe(T.SIM_GIMBAL, rec("simg"))
    link = tmp_path / "gimbal.pty"
    procs.start("sim", "gimbal", "--firmware", "original", "--boot-az", "6.2", "--no-noise",
                "--link", str(link), name="sim-gimbal")
    assert wait_until(link.exists, 30), procs.dump()
    cfg = tmp_path / "gimbal.toml"
    cfg.write_text(f'[gimbal]\nport = "{link}"\narmed = true\nfirmware = "original"\n')
    procs.start("run", "gimbal", "-c", str(cfg), name="gimbal")
    assert bus.wait_for_alive(["sim-gimbal", "gimbal"], 60), procs.dump()
    # the turn offset is learned from the feedback at start: one turn
    assert wait_until(lambda: any(e.kind == "turn_offset" for e in list(got["ev"])), 30), procs.dump()
    note = next(e for e in got["ev"] if e.kind == "turn_offset")
    assert "az +6.2832 rad" in note.text
    assert wait_until(lambda: len(got["fb"]) > 20, 10)
    assert abs(got["fb"][-1].az_shaft_rad) < 0.05  # published in cable angles: home is 0
    # a setpoint one radian round: the real shaft goes there (not a turn away)
    pub = bus.publisher(T.POINTING_SETPOINT)
    assert pub.wait_for_subscribers(10)
    t_end = time.monotonic() + 4.0
    while time.monotonic() < t_end:
        pub.put(M.GimbalSetpoint(el_shaft_rad=0.1, az_shaft_rad=1.0, mode="tracking"))
        time.sleep(0.02)
    with lock:
        simg = got["simg"][-1]
        fb = got["fb"][-1]
    assert simg.az_shaft_rad == pytest.approx(1.0, abs=0.05)
    assert fb.az_shaft_rad == pytest.approx(1.0, abs=0.05)


def test_a_reconnection_keeps_the_turn_offset_and_a_reboot_relearns_it():
    be = OriginalBackend(TravelLimits())
    frames = b"".join(encode_feedback_v1(60_000_000 + 5000 * k, 0.0, TWO_PI + 0.01, 0.0, 0.0)
                      for k in range(30))  # a minute after power-on
    be.feed(frames)
    assert be.learned and be.offset["az"] == pytest.approx(TWO_PI)
    be.reset()  # a USB replug: the board did not restart
    out = be.feed(b"".join(encode_feedback_v1(61_000_000 + 5000 * k, 0.0, TWO_PI + 0.5, 0.0, 0.0)
                           for k in range(5)))
    assert be.learned and [f.az_rad for f in out if isinstance(f, Feedback)][-1] == pytest.approx(0.5, abs=1e-6)
    # the board's clock starts again near zero: a reboot, homed one turn lower
    out = be.feed(b"".join(encode_feedback_v1(1_500_000 + 5000 * k, 0.0, 0.02, 0.0, 0.0) for k in range(30)))
    notes = [n.text for n in out if isinstance(n, BackendNote)]
    assert any("rebooted" in n for n in notes) and be.learned and be.offset["az"] == 0.0
