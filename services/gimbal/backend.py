"""The seam between the gimbal service and its device (pure core, no I/O):
one backend per controller firmware, as ArduPilot's AP_Mount has one per
gimbal type.

A backend formats commands (cable angles in, the device's line out), parses
the device's byte stream (frames converted to cable angles, text lines,
notes for the operator), says what the device is and can do, and checks
what the board says about itself against the configuration.

- `OursBackend` (`firmware = "ours"`, firmware/gimbal): honours unwrapped
  angles, so commands and feedback are the cable angles as they are.
- `OriginalBackend` (`firmware = "original"`): the original firmware takes
  every command modulo one turn relative to the shaft's current angle and
  counts its unwrapped angle from the encoder reading at power-on. The
  backend learns that turn offset (at start from the feedback, the board
  having homed to its nearest-turn zero at power-on; or as configured:
  `el_turns` / `az_turns` with `learn_turn_offset = false`), keeps it across
  runaway recoveries and reconnections (re-learns only when the board's
  clock restarts: a reboot), converts feedback to cable angles (so the
  safety gate's travel limits protect the real cable), and never sends a
  command more than NEAREST_TURN_MAX_STEP_RAD from the measured shaft (a
  jump of half a turn or more would be taken the other way round).

Both derive the feedback parser's plausible angle ranges from the travel
limits and the turn offset (plus `margin_rad`), not a fixed number.
"""

from __future__ import annotations

import math
import re
import statistics
from dataclasses import dataclass, replace

from common.codec.gimbal_link import (
    Feedback, FeedbackParser, ParserNote, TextLine, format_command_pair)
from common.pointing.mount import TravelLimits

FIRMWARES = ("ours", "original")
TWO_PI = 2.0 * math.pi
# The original re-targets to the nearest equivalent angle every tick: a
# command within pi of the shaft is followed the short (intended) way. Half a
# radian of margin covers the feedback's age and the shaft's motion meanwhile.
NEAREST_TURN_MAX_STEP_RAD = math.pi - 0.5
LEARN_FRAMES = 10  # frames whose median sets the original's turn offset
REBOOT_BACKSTEP_US = 1_000_000
LEARN_RANGE_RAD = (-100.0, 100.0)  # the command limit: plausible while the turn count is unknown

_OUR_BANNER = re.compile(r"^gimbal controller: feedback v\d")
# lines only the original prints (its wording, docs/wire/gimbal-link.md)
_ORIGINAL_ONLY = re.compile(r"^=END DUMP$|\]: recovering$|\]: extending hold #|"
                            r" extensions$|\] #\d+ travel=")
_HALT_OURS = re.compile(r"^HALT \[[EA]\]: ")
_HALT_ORIGINAL = re.compile(r"\]: halted$|, halted \u2014 |\. Halted\.$")


@dataclass(frozen=True, slots=True)
class BackendNote:
    """Something the backend concluded for the operator: kind 'turn_offset'
    (learned), 'firmware_mismatch' (the board is not what the configuration
    says: commands stop), 'halted' (the board reported a permanent halt),
    'range_relearned' (the parser widened its plausible angle range)."""

    kind: str
    text: str


class GimbalBackend:
    """Common part: the parser with derived ranges, identification, halts."""

    firmware = ""
    honours_unwrapped = True     # takes an unwrapped angle as it is
    reports_fault_state = False  # v1 frames carry no fault state (v2 do)

    def __init__(self, travel: TravelLimits, *, margin_rad: float = TWO_PI,
                 max_gap_us: int = 2_000_000):
        if not (math.isfinite(margin_rad) and margin_rad >= 0.0):
            raise ValueError(f"margin_rad={margin_rad!r}: must be a finite angle >= 0 rad")
        self.margin_rad = margin_rad
        self.travel = travel
        self.offset = {"el": 0.0, "az": 0.0}
        self.parser = FeedbackParser(max_gap_us=max_gap_us, relearn_margin_rad=margin_rad)
        self.blocked = ""  # non-empty: do not drive (why)
        self.halted = ""
        self._update_ranges()

    # -- configuration ------------------------------------------------------
    def ranges(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Plausible (el, az) feedback ranges in the firmware's own angles."""
        t, m, o = self.travel, self.margin_rad, self.offset
        return ((t.el_min_rad + o["el"] - m, t.el_max_rad + o["el"] + m),
                (t.az_min_rad + o["az"] - m, t.az_max_rad + o["az"] + m))

    def _update_ranges(self) -> None:
        self.parser.set_angle_ranges(*self.ranges())

    def set_travel(self, travel: TravelLimits) -> None:
        self.travel = travel
        self._update_ranges()

    @property
    def ready(self) -> bool:
        """May commands be sent (nothing blocks, the angles are known)?"""
        return not self.blocked

    def reset(self) -> None:
        """A new connection: the parser starts over (what was learned stays)."""
        self.parser.reset()
        self._update_ranges()

    # -- commands -----------------------------------------------------------
    def command_line(self, el_rad: float, az_rad: float, meas=None) -> bytes:
        """The line(s) for cable angles (el_rad, az_rad); meas: the latest
        measured cable angles (el, az) or None."""
        return format_command_pair(el_rad, az_rad)

    # -- the byte stream ----------------------------------------------------
    def feed(self, data: bytes) -> list:
        """Frames in cable angles, TextLines, BackendNotes, in stream order."""
        out = []
        for item in self.parser.feed(data):
            if isinstance(item, Feedback):
                out.extend(self._on_frame(item))
            elif isinstance(item, TextLine):
                out.append(item)
                out.extend(self._on_text(item.text))
            elif isinstance(item, ParserNote):
                out.append(BackendNote(item.kind, item.text))
        return out

    def _on_frame(self, fb: Feedback) -> list:
        if fb.version == 2 and self.firmware == "original" and not self.blocked:
            return [self._mismatch("the board sends v2 feedback frames, which only our firmware does")]
        return [fb]

    def _on_text(self, text: str) -> list:
        notes = []
        if not self.blocked:
            if self.firmware == "original" and _OUR_BANNER.match(text):
                notes.append(self._mismatch(f"the board says {text!r} (our firmware's start-up line)"))
            elif self.firmware == "ours" and _ORIGINAL_ONLY.search(text):
                notes.append(self._mismatch(f"the board printed {text!r}, which only the original "
                                            "firmware prints"))
        if not self.halted and (_HALT_OURS.match(text) or _HALT_ORIGINAL.search(text)):
            self.halted = text
            notes.append(BackendNote("halted", f"the gimbal controller halted: {text} "
                                     "(power cycle it)"))
        return notes

    def _mismatch(self, why: str) -> BackendNote:
        other = "ours" if self.firmware == "original" else "original"
        self.blocked = (f"firmware mismatch: configured [gimbal] firmware = {self.firmware!r}, but {why}; "
                        f"set firmware = {other!r} and restart (commands stopped)")
        return BackendNote("firmware_mismatch", self.blocked)

    def info(self) -> dict:
        return {"firmware": self.firmware, "turn_offset_el_rad": self.offset["el"],
                "turn_offset_az_rad": self.offset["az"]}


class OursBackend(GimbalBackend):
    firmware = "ours"
    honours_unwrapped = True

    def _on_frame(self, fb: Feedback) -> list:
        if fb.version == 2:
            self.reports_fault_state = True
        return super()._on_frame(fb)


class OriginalBackend(GimbalBackend):
    firmware = "original"
    honours_unwrapped = False

    def __init__(self, travel: TravelLimits, *, margin_rad: float = TWO_PI,
                 learn_turn_offset: bool = True, el_turns: int = 0, az_turns: int = 0):
        # its blocking 2 s runaway pause: the next frame comes a little more than 2 s later
        super().__init__(travel, margin_rad=margin_rad, max_gap_us=3_000_000)
        for k, v in (("el_turns", el_turns), ("az_turns", az_turns)):
            if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 10:
                raise ValueError(f"{k}={v!r}: whole turns, -10..10")
        self.learn = learn_turn_offset
        self.offset = {"el": el_turns * TWO_PI, "az": az_turns * TWO_PI}
        self.learned = not learn_turn_offset
        self._samples: list = []
        self._last_ts: int | None = None
        self.commands_limited = 0
        self._meas_fw: tuple[float, float] | None = None
        self._update_ranges()

    def _update_ranges(self) -> None:
        if not getattr(self, "learned", True):
            # until the offset is known, any turn count is plausible
            self.parser.set_angle_ranges(LEARN_RANGE_RAD, LEARN_RANGE_RAD)
        else:
            super()._update_ranges()

    @property
    def ready(self) -> bool:
        return self.learned and not self.blocked

    def command_line(self, el_rad: float, az_rad: float, meas=None) -> bytes:
        el_fw, az_fw = el_rad + self.offset["el"], az_rad + self.offset["az"]
        if self._meas_fw is not None:
            lim = NEAREST_TURN_MAX_STEP_RAD
            m_el, m_az = self._meas_fw
            limited = False
            if abs(el_fw - m_el) > lim:
                el_fw, limited = m_el + math.copysign(lim, el_fw - m_el), True
            if abs(az_fw - m_az) > lim:
                az_fw, limited = m_az + math.copysign(lim, az_fw - m_az), True
            self.commands_limited += limited
        return format_command_pair(el_fw, az_fw)

    def _on_frame(self, fb: Feedback) -> list:
        out = super()._on_frame(fb)
        if not out or not isinstance(out[0], Feedback):
            return out
        notes = []
        ts = fb.timestamp_us
        if self._last_ts is not None and self.learn:
            back = (self._last_ts - ts) & 0xFFFFFFFF
            if REBOOT_BACKSTEP_US < back < 0x80000000:  # micros() restarted: the board rebooted
                self.learned = False
                self._samples = []
                self._update_ranges()
                notes.append(BackendNote("turn_offset", "the board rebooted (its clock went back "
                                         f"{back / 1e6:.1f} s): re-learning its turn offset"))
        self._last_ts = ts
        self._meas_fw = (fb.el_rad, fb.az_rad)
        if not self.learned:
            self._samples.append((fb.el_rad, fb.az_rad))
            if len(self._samples) < LEARN_FRAMES:
                return notes  # not published until the turn count is known
            el_med = statistics.median(s[0] for s in self._samples)
            az_med = statistics.median(s[1] for s in self._samples)
            self.offset = {"el": TWO_PI * round(el_med / TWO_PI), "az": TWO_PI * round(az_med / TWO_PI)}
            self.learned = True
            self._samples = []
            self._update_ranges()
            notes.append(BackendNote("turn_offset", (
                f"original firmware: turn offset el {self.offset['el']:+.4f} rad, az "
                f"{self.offset['az']:+.4f} rad ({round(self.offset['az'] / TWO_PI):+d} turn(s)), learned "
                f"from its feedback at start (el {el_med:.3f}, az {az_med:.3f} rad), taking the board to "
                "have homed at power-on; if it had not, set learn_turn_offset = false and "
                "el_turns / az_turns")))
        return notes + [replace(fb, el_rad=fb.el_rad - self.offset["el"],
                                az_rad=fb.az_rad - self.offset["az"])]

    def info(self) -> dict:
        d = super().info()
        d.update(turn_offset_learned=self.learned, commands_limited_nearest_turn=self.commands_limited)
        return d


def make_backend(firmware: str, travel: TravelLimits, *, margin_rad: float = TWO_PI,
                 learn_turn_offset: bool = True, el_turns: int = 0, az_turns: int = 0) -> GimbalBackend:
    if firmware == "ours":
        return OursBackend(travel, margin_rad=margin_rad)
    if firmware == "original":
        return OriginalBackend(travel, margin_rad=margin_rad, learn_turn_offset=learn_turn_offset,
                               el_turns=el_turns, az_turns=az_turns)
    raise ValueError(f"firmware={firmware!r}: allowed {', '.join(FIRMWARES)}")
