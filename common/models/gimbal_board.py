"""The gimbal controller board as its serial port sees it (pure core): command
bytes in, feedback frames and text out, in simulated time.

One `GimbalBoard` wraps the gimbal plant (common/models/gimbal_plant.py) and
a fault machine (common/models/fault_machine.py) and behaves like one of two
firmwares (`firmware`):

- `ours` (firmware/gimbal): honours unwrapped angle commands (`E<rad>` /
  `A<rad>`, common/codec/gimbal_link.CommandParser: bad lines rejected and
  counted), v1 or v2 feedback, fault mode `isolated` or `board_halt`, and
  prints its start-up lines (`gimbal controller: feedback v2, per-axis fault
  isolation`, `CAL [E]: ...`, `CAL [A]: ...`, `READY`).
- `original` (the original gimbal firmware): prints nothing at start-up;
  keeps at most 11 bytes of a command line and reads the number as C atof()
  does (junk reads as 0, an exponent is accepted); takes every command
  modulo one turn relative to the shaft's current angle, every control tick
  (the nearest equivalent angle: `A100` from a shaft at 0.3 rad goes to
  -0.531); counts its unwrapped angle from the encoder reading at power-on
  (`boot_el_rad` / `boot_az_rad`, in [0, 2 pi): a shaft at its cable-neutral
  home reading 6.2 rad is at -0.083 rad for real, and the firmware's home
  target is then 2 pi); v1 feedback only; the original fault machine with its
  blocking 2 s runaway pause (no control, no command parsing, no feedback for
  either axis; bytes sent meanwhile are read after it), and after a halt
  nothing at all.

Angles: the plant runs in true shaft angles (what sim/gimbal publishes);
the firmware's angles (feedback, commands) are the true ones plus its turn
offset (`turn_offset_rad`, 0 or 2 pi per axis for the original, 0 for ours).

Modelling limits: the control tick is the simulator's 5 ms, not the
firmware's 0.5 ms (the nearest-turn rule is applied every 5 ms); during the
original's blocking pause the axis that did not fault holds the angle it had
(its last voltage vector stays applied) and the faulted one coasts; after a
halt both coast.

Faults can be injected (`inject`): a spike (the encoder reads 0.6 rad off for
one tick: > 40 rad/s) or a runaway (the axis loses control at 25 rad/s for
1.5 s).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from common.codec.gimbal_link import CommandParser, encode_feedback_v1, encode_feedback_v2
from common.models.fault_machine import OURS_MODES, FaultState

FIRMWARES = ("ours", "original")
TICK_S = 0.005  # feedback every 10 control ticks of the firmware's 2 kHz: 200 Hz
TWO_PI = 2.0 * math.pi
ORIGINAL_LINE_BUF = 11  # the original's char buf[12]: 11 bytes and a NUL
BOOT_US = 1_500_000  # micros() when the simulator's clock starts
SPIKE_OFFSET_RAD = 0.6
RUNAWAY_VEL_RAD_S = 25.0
RUNAWAY_S = 1.5
FAULT_KINDS = ("spike", "runaway")
AXES = ("el", "az")

_ATOF = re.compile(rb"\s*([+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf(?:inity)?|nan))",
                   re.IGNORECASE)


def c_atof(text: bytes) -> float:
    """C atof(): the longest numeric prefix (after blanks), 0.0 when there is none."""
    m = _ATOF.match(text)
    if m is None:
        return 0.0
    try:
        return float(m.group(1))
    except ValueError:  # pragma: no cover - the pattern only matches what float() reads
        return 0.0


def nearest_turn(commanded_rad: float, shaft_rad: float) -> float:
    """The original's wrapNearest(): the angle equivalent to `commanded_rad`
    modulo 2 pi nearest to `shaft_rad` (delta reduced into [-pi, pi] by
    whole turns, in single precision as the firmware does)."""
    f = np.float32
    shaft = f(shaft_rad)
    delta = f(commanded_rad) - shaft
    pi, two_pi = f(math.pi), f(TWO_PI)
    while delta > pi:
        delta = f(delta - two_pi)
    while delta < -pi:
        delta = f(delta + two_pi)
    return float(f(shaft + delta))


def turn_offset(boot_rad: float) -> float:
    """The original's turn offset for a power-on encoder reading in [0, 2 pi):
    the reading minus the true angle, the true angle being the reading's
    equivalent in [-pi, pi) (the shaft boots near its cable-neutral home)."""
    true = (boot_rad + math.pi) % TWO_PI - math.pi
    return boot_rad - true


class OriginalLineParser:
    """The original's handleSerial(): bytes up to '\\n' or '\\r'; at most 11
    kept (the rest of a longer line dropped silently); a line of 2+ bytes
    starting with 'E' or 'A' sets that axis's command to atof(rest); anything
    else is ignored without a trace."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.lines_applied = 0
        self.lines_ignored = 0

    def feed(self, data: bytes) -> list[tuple[str, float]]:
        out = []
        for b in data:
            if b in (0x0A, 0x0D):
                if len(self._buf) > 1 and self._buf[0] in (0x45, 0x41):
                    out.append(("el" if self._buf[0] == 0x45 else "az",
                                float(np.float32(c_atof(bytes(self._buf[1:]))))))
                    self.lines_applied += 1
                elif len(self._buf) > 1:
                    self.lines_ignored += 1
                self._buf.clear()
            elif len(self._buf) < ORIGINAL_LINE_BUF:
                self._buf.append(b)
        return out


@dataclass(frozen=True)
class BoardConfig:
    """firmware 'ours' | 'original'; feedback_version 1 | 2 (original: 1);
    boot_el_rad / boot_az_rad: the original's encoder reading at power-on,
    0 <= x < 2 pi (ours: must be 0)."""

    firmware: str = "ours"
    feedback_version: int = 1
    boot_el_rad: float = 0.0
    boot_az_rad: float = 0.0

    def __post_init__(self):
        if self.firmware not in FIRMWARES:
            raise ValueError(f"firmware={self.firmware!r}: allowed {', '.join(FIRMWARES)}")
        if self.feedback_version not in (1, 2):
            raise ValueError(f"feedback_version={self.feedback_version!r}: allowed 1, 2")
        if self.firmware == "original" and self.feedback_version != 1:
            raise ValueError("feedback_version=2: the original firmware sends only v1 frames")
        for k in ("boot_el_rad", "boot_az_rad"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not 0.0 <= v < TWO_PI:
                raise ValueError(f"{k}={v!r}: allowed 0 <= x < 2 pi (the encoder reading at power-on)")
            if self.firmware == "ours" and v != 0.0:
                raise ValueError(f"{k}={v!r}: only the original firmware counts turns from its "
                                 "power-on reading")


class GimbalBoard:
    """One gimbal controller (see the module docstring). `plant` is a
    GimbalPlant whose el0/az0 are the true angles at power-on (use
    `true_boot_angles(cfg)`), `faults` the machine for the firmware (mode
    'original' for the original, 'isolated' / 'board_halt' for ours).

    `startup_bytes()` once, then `step(t_s, rx)` on the 5 ms grid: `rx` the
    bytes that arrived since the previous step, returns the bytes the board
    writes (text lines and at most one feedback frame)."""

    def __init__(self, cfg: BoardConfig, plant, faults):
        if (cfg.firmware == "original") != (faults.mode == "original"):
            raise ValueError(f"fault mode {faults.mode!r} does not fit firmware {cfg.firmware!r}: "
                             f"original needs 'original', ours {' or '.join(OURS_MODES)}")
        self.cfg = cfg
        self.plant = plant
        self.faults = faults
        self.original = cfg.firmware == "original"
        self.offset = {"el": turn_offset(cfg.boot_el_rad) if self.original else 0.0,
                       "az": turn_offset(cfg.boot_az_rad) if self.original else 0.0}
        self.parser = CommandParser()
        self.orig_parser = OriginalLineParser()
        # the firmware's commanded angle per axis, in its own coordinates
        if self.original:  # initAxis: home 0 by the shortest path from the boot reading
            self.commanded = {"el": nearest_turn(0.0, cfg.boot_el_rad),
                              "az": nearest_turn(0.0, cfg.boot_az_rad)}
        else:
            self.commanded = {"el": 0.0, "az": 0.0}
        self.busy_until_s = -math.inf  # original: blocked by delay(2000) until then
        self.paused_axes: set[str] = set()
        self._rx_pending = bytearray()
        self._injected: list = []  # (t_s, kind, axis)
        self._active: dict = {}  # (kind, axis) -> until_s
        self.fb_seq = 0
        self.frames_sent = 0
        self.sample = None

    # -- set-up ----------------------------------------------------------
    @staticmethod
    def true_boot_angles(cfg: BoardConfig) -> tuple[float, float]:
        """(el, az) true shaft angles at power-on for the plant."""
        if cfg.firmware != "original":
            return 0.0, 0.0
        return (cfg.boot_el_rad - turn_offset(cfg.boot_el_rad),
                cfg.boot_az_rad - turn_offset(cfg.boot_az_rad))

    def startup_bytes(self) -> bytes:
        if self.original:
            return b""  # the original prints nothing at start-up
        iso = self.faults.mode == "isolated"
        lines = (f"gimbal controller: feedback v{self.cfg.feedback_version}, "
                 f"{'per-axis fault isolation' if iso else 'whole-board halt'}",
                 "CAL [E]: initFOC ok, zero_electric_angle 3.7300, direction 1",
                 "CAL [A]: initFOC ok, zero_electric_angle 4.1300, direction 1",
                 "READY")
        return b"".join(ln.encode() + b"\r\n" for ln in lines)

    def inject(self, t_s: float, kind: str, axis: str) -> None:
        if kind not in FAULT_KINDS or axis not in AXES or not t_s >= 0:
            raise ValueError(f"fault {kind}:{axis}:{t_s}: kind spike|runaway, axis el|az, time >= 0")
        self._injected.append((float(t_s), kind, axis))
        self._injected.sort()

    # -- state -----------------------------------------------------------
    @property
    def halted(self) -> bool:
        return self.faults.board_halted if self.original else False

    def axis_state(self, name: str) -> str:
        if name in self.paused_axes:
            return "runaway_pause"
        return self.faults.axis(name).state.name.lower()

    def fw_angle(self, name: str, true_rad: float) -> float:
        """A true angle in the firmware's own (turn-offset) coordinates."""
        return true_rad + self.offset[name]

    # -- the tick --------------------------------------------------------
    def _apply_injections(self, t: float) -> None:
        while self._injected and self._injected[0][0] <= t:
            _, kind, axis = self._injected.pop(0)
            ax = self.plant.axis(axis)
            if kind == "spike":
                ax.encoder_offset_rad += SPIKE_OFFSET_RAD
                self._active[("spike", axis)] = t + TICK_S
            else:
                ax.runaway_vel_rad_s = RUNAWAY_VEL_RAD_S
                self._active[("runaway", axis)] = t + RUNAWAY_S
        for key, until in list(self._active.items()):
            if t >= until:
                kind, axis = key
                ax = self.plant.axis(axis)
                if kind == "spike":
                    ax.encoder_offset_rad -= SPIKE_OFFSET_RAD
                else:
                    ax.runaway_vel_rad_s = None
                del self._active[key]

    def step(self, t_s: float, rx: bytes = b"") -> bytes:
        self._apply_injections(t_s)
        s = self.sample = self.plant.step(t_s)
        if self.original:
            return self._step_original(t_s, s, rx)
        return self._step_ours(t_s, s, rx)

    def _step_ours(self, t: float, s, rx: bytes) -> bytes:
        out = bytearray()
        for c in self.parser.feed(rx) if rx else ():
            name = "el" if c.axis == "E" else "az"
            self.commanded[name] = c.angle_rad
            self.plant.axis(name).set_command(c.angle_rad)
        fm = self.faults
        res = fm.tick(t, s.el_vel_meas_rad_s, s.el_meas_rad, s.az_vel_meas_rad_s, s.az_meas_rad,
                      s.el_vq_v, s.az_vq_v)
        for name in AXES:
            self.plant.axis(name).enabled = fm.axis(name).state == FaultState.RUNNING
        for name in res.resumed:
            self.plant.axis(name).hold_here()
        for line in res.lines:
            out += line.encode() + b"\r\n"
        ts_us = (BOOT_US + int(round(t * 1e6))) & 0xFFFFFFFF
        if self.cfg.feedback_version == 1:
            out += encode_feedback_v1(ts_us, s.el_meas_rad, s.az_meas_rad, s.el_vq_v, s.az_vq_v)
        else:
            fe, fa = fm.el, fm.az
            self.fb_seq += 1
            st = self.parser.stats
            out += encode_feedback_v2(
                timestamp_us=ts_us, el_rad=s.el_meas_rad, az_rad=s.az_meas_rad,
                vq_el_v=s.el_vq_v, vq_az_v=s.az_vq_v, seq=self.fb_seq,
                el_vel_rad_s=s.el_vel_meas_rad_s, az_vel_rad_s=s.az_vel_meas_rad_s,
                el_target_rad=self.commanded["el"], az_target_rad=self.commanded["az"],
                el_state=int(fe.state), az_state=int(fa.state), el_runaways=fe.runaways,
                az_runaways=fa.runaways, el_spikes=fe.spikes, az_spikes=fa.spikes,
                cmd_ok=st.lines_ok, cmd_rejected=st.rejected,
                flags=(1 if fe.state == FaultState.RUNNING else 0)
                | (2 if fa.state == FaultState.RUNNING else 0)
                | (4 if fm.mode == "isolated" else 0))
        self.frames_sent += 1
        return bytes(out)

    def _step_original(self, t: float, s, rx: bytes) -> bytes:
        self._rx_pending += rx
        if self.halted:
            self._rx_pending.clear()
            return b""
        if t < self.busy_until_s - 1e-9:
            return b""  # inside delay(2000): nothing runs, input waits in the USB buffer
        if self.paused_axes:  # the pause is over: the faulted axis re-enables
            for name in self.paused_axes:
                self.plant.axis(name).enabled = True
            self.paused_axes = set()
        out = bytearray()
        for name, value in self.orig_parser.feed(bytes(self._rx_pending)):
            self.commanded[name] = value
        self._rx_pending.clear()
        meas = {"el": self.fw_angle("el", s.el_meas_rad), "az": self.fw_angle("az", s.az_meas_rad)}
        res = self.faults.tick(t, s.el_vel_meas_rad_s, meas["el"], s.az_vel_meas_rad_s, meas["az"],
                               s.el_vq_v, s.az_vq_v)
        for line in res.lines:
            out += line.encode("utf-8") + b"\r\n"
        if self.halted:
            for name in AXES:
                self.plant.axis(name).enabled = False
            return bytes(out)
        for name, angle in res.resumed.items():
            self.commanded[name] = angle
            self.plant.axis(name).hold_here()
        for name in AXES:
            ax = self.plant.axis(name)
            ax.enabled = self.faults.axis(name).state == FaultState.RUNNING
            ax.set_command(nearest_turn(self.commanded[name], meas[name]) - self.offset[name])
        if res.pause_s:
            self.busy_until_s = t + res.pause_s
            self.paused_axes = {n for n in AXES
                                if any(ln == f"RUNAWAY [{'E' if n == 'el' else 'A'}]: recovering"
                                       for ln in res.lines)}
            for name in AXES:
                ax = self.plant.axis(name)
                if name in self.paused_axes:
                    ax.enabled = False
                else:
                    ax.set_command(s.el_meas_rad if name == "el" else s.az_meas_rad)
            return bytes(out)
        ts_us = (BOOT_US + int(round(t * 1e6))) & 0xFFFFFFFF
        out += encode_feedback_v1(ts_us, meas["el"], meas["az"], s.el_vq_v, s.az_vq_v)
        self.frames_sent += 1
        return bytes(out)
