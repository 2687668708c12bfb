"""The gimbal controller on a serial port: speaks the gimbal firmware's protocol.

A thin real-time shell over the board core (common/models/gimbal_board.py:
the gimbal plant, fit `fast` or `slow`, hold noise, optional 4.9 Hz
resonance, 14-bit encoder; the fault machine; and the firmware's command,
feedback and text behaviour). `--firmware ours` (default) is our firmware:
unwrapped `E<rad>\\n` / `A<rad>\\n` commands (bad lines rejected and
counted), v1 21-byte `F` frames or our v2 frames (--feedback v2), its
start-up lines, fault mode `isolated` or `board_halt`. `--firmware original`
is the original firmware: no start-up text, commands taken modulo one turn
from the current shaft angle, turns counted from the encoder reading at
power-on (--boot-az / --boot-el), v1 frames, its fault text and its blocking
2 s runaway pause. The true shaft angles are published on sim/gimbal.

Faults can be injected: --fault spike:el:5.0 (an encoder spike on
elevation at t = 5 s), --fault runaway:az:8.0 (azimuth loses control at 8 s
for 1.5 s).

Output: a pty pair; prints "gimbal pty: <path>" (the path the gimbal service
opens), or uses --device.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from dataclasses import replace

from common import messages as M
from common import topics as T
from common.models.fault_machine import MODES as FAULT_MODES
from common.models.gimbal_board import FIRMWARES, TICK_S
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import PacedLoop, install_stop_handlers, setup_logging
from services.sim.shell import add_sim_arguments, start_sim

log = logging.getLogger("sim-gimbal")

FEEDBACK_RATE_HZ = 1.0 / TICK_S


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help="scenario whose [gimbal] section sets fit, noise, resonance, firmware, fault mode")
    p.add_argument("--firmware", choices=FIRMWARES, help="the controller's firmware (default: the scenario's)")
    p.add_argument("--fit", choices=("fast", "slow"), help="plant fit (default: the scenario's)")
    p.add_argument("--fault-mode", choices=FAULT_MODES,
                   help="fault machine mode (ours: isolated | board_halt; the original: original)")
    p.add_argument("--boot-az", type=float, metavar="RAD",
                   help="original firmware: its azimuth encoder reading at power-on, 0 <= x < 2 pi")
    p.add_argument("--boot-el", type=float, metavar="RAD",
                   help="original firmware: its elevation encoder reading at power-on, 0 <= x < 2 pi")
    p.add_argument("--no-noise", action="store_true", help="no hold noise")
    p.add_argument("--resonance", action="store_true", help="model the 4.9 Hz elevation resonance")
    p.add_argument("--feedback", choices=("v1", "v2"), default="v1",
                   help="feedback frame version (v1: the original 21-byte frame; the original sends only v1)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:AXIS:T_S",
                   help="inject a fault: spike:el:5.0, runaway:az:8.0 (repeatable)")
    add_sim_arguments(p)


def _parse_faults(specs):
    out = []
    for s in specs:
        try:
            kind, axis, t = s.split(":")
            t = float(t)
        except ValueError:
            raise ValueError(f"--fault {s!r}: expected KIND:AXIS:T_S, e.g. spike:el:5.0") from None
        if kind not in ("spike", "runaway") or axis not in ("el", "az") or not t >= 0:
            raise ValueError(f"--fault {s!r}: kind spike|runaway, axis el|az, time >= 0")
        out.append((t, kind, axis))
    return sorted(out)


def main(args) -> int:
    setup_logging("sim-gimbal", args.log_level)
    try:
        scenario = load_scenario(args.scenario)
        g = scenario.gimbal
        firmware = args.firmware or g.firmware
        fault_mode = args.fault_mode or (g.fault_mode if firmware == g.firmware else None)
        g = replace(g, fit=args.fit or g.fit, firmware=firmware, fault_mode=fault_mode,
                    boot_el_rad=g.boot_el_rad if args.boot_el is None else args.boot_el,
                    boot_az_rad=g.boot_az_rad if args.boot_az is None else args.boot_az,
                    hold_noise=g.hold_noise and not args.no_noise,
                    resonance=g.resonance or args.resonance)
        scenario = replace(scenario, gimbal=g)
        board = scenario.make_gimbal_board(2 if args.feedback == "v2" else 1)
        for t, kind, axis in _parse_faults(args.fault):
            board.inject(t, kind, axis)
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        started = start_sim(args, "gimbal", stop)
    except (OSError, ValueError) as e:
        log.error("%s", e)
        return 2
    if started is None:
        return 0
    fd, sb = started
    bus, status = sb.bus, sb.status
    pub = bus.publisher(T.SIM_GIMBAL)
    out = bytearray(board.startup_bytes())
    log.info("gimbal firmware %s, plant fit %s, fault mode %s, feedback %s, turn offset el %.4f az %.4f rad",
             g.firmware, g.fit, g.fault_mode, args.feedback, board.offset["el"], board.offset["az"])
    loop = PacedLoop(FEEDBACK_RATE_HZ, stop=stop)
    status.loops.append(loop)
    t0 = time.monotonic()
    n_tick = 0
    k_done = -1
    bytes_dropped = 0
    halted_logged = False
    try:
        while not stop.is_set():
            loop.wait()
            # the plant is stepped on a fixed 5 ms grid in its own time (its exact
            # discretisation is cached per step size); wall time only paces it
            k_now = int((time.monotonic() - t0) / TICK_S)
            if k_now <= k_done:
                continue
            k_done = k_now
            t = k_now * TICK_S
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, OSError):
                data = b""
            out += board.step(t, data)
            if board.halted and not halted_logged:
                halted_logged = True
                log.warning("the board halted at %.2f s (power cycle needed)", t)
            n_tick += 1
            if out:
                try:
                    n = os.write(fd, bytes(out))
                    del out[:n]
                except BlockingIOError:
                    bytes_dropped += len(out)
                    out.clear()
                except OSError:
                    out.clear()
            s = board.sample
            if n_tick % 2 == 0:
                pub.put(M.SimGimbal(
                    el_shaft_rad=s.el_rad, az_shaft_rad=s.az_rad, el_rate_rad_s=s.el_vel_rad_s,
                    az_rate_rad_s=s.az_vel_rad_s, state_el=board.axis_state("el"),
                    state_az=board.axis_state("az")))
            if n_tick % 200 == 0:
                st = board.parser.stats
                status.counters.update(feedback_frames=board.frames_sent, command_lines_rejected=st.rejected,
                                       bytes_dropped_no_reader=bytes_dropped)
                status.info.update(firmware=g.firmware, state_el=board.axis_state("el").upper(),
                                   state_az=board.axis_state("az").upper())
    finally:
        stop.set()
        sb.close()
        os.close(fd)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
