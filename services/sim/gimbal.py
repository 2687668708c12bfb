"""The gimbal controller on a serial port: speaks the gimbal firmware's protocol.

A thin real-time shell over the pure cores: the gimbal plant
(common/models/gimbal_plant.py, fit `fast` or `slow`, hold noise, optional
4.9 Hz resonance, 14-bit encoder quantisation) and the per-axis three-tier
fault machine (common/models/fault_machine.py, mode `original` or
`isolated`). It reads `E<rad>\\n` / `A<rad>\\n` lines (common/codec/gimbal_link.py,
garbage and bad numbers rejected and counted), writes 21-byte `F` feedback
frames (or our v2 frames with --feedback v2) at 200 Hz, and interleaves the
ASCII text the real firmware prints: start-up calibration lines, fault
dumps, SPIKE / GLITCH / RUNAWAY / HALT messages. The true shaft angles are
published on sim/gimbal.

Faults can be injected: --fault spike:el:5.0 (an encoder spike on
elevation at t = 5 s), --fault runaway:az:8.0 (azimuth loses control at 8 s
for 1.5 s).

Output: a pty pair; prints "gimbal pty: <path>" (the path the gimbal service
opens), or uses --device.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
import time
from dataclasses import replace

from common import messages as M
from common import topics as T
from common.codec.gimbal_link import CommandParser, encode_feedback_v1, encode_feedback_v2
from common.models.fault_machine import FaultState
from common.models.scenario import DEFAULT_SCENARIO, load_scenario
from common.runtime import PacedLoop, install_stop_handlers, setup_logging
from services.sim.shell import add_sim_arguments, start_sim

log = logging.getLogger("sim-gimbal")

FEEDBACK_RATE_HZ = 200.0
TICK_S = 1.0 / FEEDBACK_RATE_HZ
STARTUP_LINES = (
    "MRS gimbal controller (simulated)",
    "MOT: Enable driver.",
    "MOT: Align sensor.",
    "MOT: Success: 0 [E]",
    "MOT: Success: 0 [A]",
    "Calibration done: pp check OK, zero electric angle 2.84 [E], 1.97 [A]",
    "Ready.",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help="scenario whose [gimbal] section sets fit, noise, resonance, fault mode")
    p.add_argument("--fit", choices=("fast", "slow"), help="plant fit (default: the scenario's)")
    p.add_argument("--fault-mode", choices=("original", "isolated"), help="fault machine mode")
    p.add_argument("--no-noise", action="store_true", help="no hold noise")
    p.add_argument("--resonance", action="store_true", help="model the 4.9 Hz elevation resonance")
    p.add_argument("--feedback", choices=("v1", "v2"), default="v1",
                   help="feedback frame version (v1: the original 21-byte frame)")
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
        g = replace(g, fit=args.fit or g.fit, fault_mode=args.fault_mode or g.fault_mode,
                    hold_noise=g.hold_noise and not args.no_noise,
                    resonance=g.resonance or args.resonance)
        scenario = replace(scenario, gimbal=g)
        faults = _parse_faults(args.fault)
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
    plant = scenario.make_gimbal_plant()
    faults_machine = scenario.make_fault_machine()
    parser = CommandParser()
    out = bytearray()
    for line in STARTUP_LINES:
        out += line.encode() + b"\r\n"
    log.info("gimbal plant fit %s, fault mode %s, feedback %s", g.fit, g.fault_mode, args.feedback)
    loop = PacedLoop(FEEDBACK_RATE_HZ, stop=stop)
    status.loops.append(loop)
    t0 = time.monotonic()
    boot_us = 1_500_000
    n_fb = 0
    fb_seq = 0
    runaway_until = {}
    k_done = -1
    last_cmd = {"el": 0.0, "az": 0.0}
    bytes_dropped = 0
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
            # commands that arrived since the last tick take effect now
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, OSError):
                data = b""
            cmd_el = cmd_az = None
            for c in parser.feed(data) if data else ():
                if c.axis == "E":
                    cmd_el = last_cmd["el"] = c.angle_rad
                else:
                    cmd_az = last_cmd["az"] = c.angle_rad
            while faults and faults[0][0] <= t:
                _, kind, axis = faults.pop(0)
                ax = plant.axis(axis)
                if kind == "spike":
                    ax.encoder_offset_rad += 0.6  # one tick's jump reads as > 40 rad/s
                    runaway_until[("spike", axis)] = t + 1.0 / FEEDBACK_RATE_HZ
                else:
                    ax.runaway_vel_rad_s = 25.0
                    runaway_until[("runaway", axis)] = t + 1.5
                log.warning("injected %s on %s at %.2f s", kind, axis, t)
            for key, until in list(runaway_until.items()):
                if t >= until:
                    kind, axis = key
                    ax = plant.axis(axis)
                    if kind == "spike":
                        ax.encoder_offset_rad -= 0.6
                    else:
                        ax.runaway_vel_rad_s = None
                    del runaway_until[key]
            s = plant.step(t, cmd_el, cmd_az)
            res = faults_machine.tick(t, s.el_vel_meas_rad_s, s.el_meas_rad,
                                      s.az_vel_meas_rad_s, s.az_meas_rad, s.el_vq_v, s.az_vq_v)
            for name in ("el", "az"):
                ax = plant.axis(name)
                ax.enabled = faults_machine.axis(name).state == FaultState.RUNNING
            for name in res.resumed:
                plant.axis(name).hold_here()
            for line in res.lines:
                out += line.encode() + b"\r\n"
            ts_us = (boot_us + int(t * 1e6)) & 0xFFFFFFFF
            if args.feedback == "v1":
                out += encode_feedback_v1(ts_us, s.el_meas_rad, s.az_meas_rad, s.el_vq_v, s.az_vq_v)
            else:
                fe, fa = faults_machine.el, faults_machine.az
                fb_seq += 1
                out += encode_feedback_v2(
                    timestamp_us=ts_us, el_rad=s.el_meas_rad, az_rad=s.az_meas_rad,
                    vq_el_v=s.el_vq_v, vq_az_v=s.az_vq_v, seq=fb_seq,
                    el_vel_rad_s=s.el_vel_meas_rad_s, az_vel_rad_s=s.az_vel_meas_rad_s,
                    el_target_rad=last_cmd["el"], az_target_rad=last_cmd["az"],
                    el_state=int(fe.state), az_state=int(fa.state), el_runaways=fe.runaways,
                    az_runaways=fa.runaways, el_spikes=fe.spikes, az_spikes=fa.spikes,
                    cmd_ok=parser.stats.lines_ok, cmd_rejected=parser.stats.rejected)
            n_fb += 1
            try:
                n = os.write(fd, bytes(out))
                del out[:n]
            except BlockingIOError:
                bytes_dropped += len(out)
                out.clear()
            except OSError:
                out.clear()
            if n_fb % 2 == 0:
                pub.put(M.SimGimbal(
                    el_shaft_rad=s.el_rad, az_shaft_rad=s.az_rad, el_rate_rad_s=s.el_vel_rad_s,
                    az_rate_rad_s=s.az_vel_rad_s, state_el=faults_machine.el.state.name.lower(),
                    state_az=faults_machine.az.state.name.lower()))
            if n_fb % 200 == 0:
                st = parser.stats
                status.counters.update(feedback_frames=n_fb, command_lines_rejected=st.rejected,
                                       bytes_dropped_no_reader=bytes_dropped)
                status.info.update(state_el=faults_machine.el.state.name,
                                   state_az=faults_machine.az.state.name)
    finally:
        stop.set()
        sb.close()
        os.close(fd)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
