"""`tracker point`: manual pointing (take over from the track, visibly, and hand back).

    tracker point --az DEG --el DEG          point at a direction (azimuth clockwise from true
                                             north, elevation above the horizon) through the
                                             mount model
    tracker point --az DEG --el DEG --shaft  raw shaft angles (before the mount is calibrated)
    tracker point --release                  hand back to the track
    tracker point --jog [--step DEG]         jog in the terminal: arrow keys move by the step,
                                             + / - change the step, r releases, q quits
                                             (manual pointing stays on), h help

Each request is a ManualRequest on pointing/manual (common/topics.py); the
pointing service applies it, logs it, and its setpoints then carry mode
"manual" and who took over ("manual pointing by alice@laptop"). This
command prints what the pointing service reports on pointing/setpoint. On
release pointing hands back smoothly (its filter restarts from the manual
position; the lost-link core rate-limits the move, the gimbal's slew limit
still applies).

Jog moves shaft angles by the step, with the mount's signs read from the
pointing service so that "up" is up and "right" is clockwise.
Portable: termios/tty on POSIX, msvcrt on Windows.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import time

from common.bus import Bus, add_bus_arguments, bus_config_from_args, open_session
from common.manual_link import Link, fmt_setpoint, mount_signs, who

STEPS_DEG = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)

HELP = ("arrows: move by the step   + / -: bigger / smaller step   r: release to the track   "
        "q: quit (stays manual)   h: this help")


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--release", action="store_true", help="hand back to the track")
    g.add_argument("--jog", action="store_true", help="jog with the arrow keys in this terminal")
    p.add_argument("--az", type=float, metavar="DEG", help="azimuth (deg, clockwise from true north)")
    p.add_argument("--el", type=float, metavar="DEG", help="elevation (deg above the horizon)")
    p.add_argument("--shaft", action="store_true", help="--az/--el are raw shaft angles (deg)")
    p.add_argument("--step", type=float, default=1.0, metavar="DEG", help="jog step (default 1 deg)")
    p.add_argument("--by", default="", help="who is pointing (default user@host)")
    p.add_argument("--instance", default="pointing", help="the pointing service instance (for its signs)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for pointing to answer")
    add_bus_arguments(p)


# ---- jog: keys -> requests (pure, testable) -----------------------------------------
def decode_keys(buf: str) -> list[str]:
    """Terminal input -> tokens: up, down, left, right, bigger, smaller, release, quit, help.
    POSIX escape sequences (ESC [ A / ESC O A) and Windows msvcrt prefixes
    ('\\xe0' or '\\x00' then H P K M) are both understood."""
    out = []
    i = 0
    arrows = {"A": "up", "B": "down", "C": "right", "D": "left"}
    win = {"H": "up", "P": "down", "M": "right", "K": "left"}
    keys = {"+": "bigger", "=": "bigger", "-": "smaller", "_": "smaller", "r": "release", "R": "release",
            "q": "quit", "Q": "quit", "\x03": "quit", "h": "help", "?": "help"}
    while i < len(buf):
        c = buf[i]
        if c == "\x1b" and i + 2 < len(buf) and buf[i + 1] in "[O" and buf[i + 2] in arrows:
            out.append(arrows[buf[i + 2]])
            i += 3
            continue
        if c in "\xe0\x00" and i + 1 < len(buf) and buf[i + 1] in win:
            out.append(win[buf[i + 1]])
            i += 2
            continue
        if c in keys:
            out.append(keys[c])
        i += 1
    return out


class JogSession:
    """Turns key tokens into ManualRequests (`send(**fields)`)."""

    def __init__(self, send, step_deg: float = 1.0, signs: tuple[int, int] = (1, 1)):
        self.send = send
        self.az_sign, self.el_sign = signs
        self.i_step = min(range(len(STEPS_DEG)), key=lambda i: abs(STEPS_DEG[i] - step_deg))
        self.done = False

    @property
    def step_deg(self) -> float:
        return STEPS_DEG[self.i_step]

    def handle(self, token: str) -> str:
        s = math.radians(self.step_deg)
        moves = {"up": (0.0, self.el_sign * s), "down": (0.0, -self.el_sign * s),
                 "right": (self.az_sign * s, 0.0), "left": (-self.az_sign * s, 0.0)}
        if token in moves:
            d_az, d_el = moves[token]
            self.send(action="jog", d_az_rad=d_az, d_el_rad=d_el)
            return f"jog {token} {self.step_deg:g} deg"
        if token == "bigger":
            self.i_step = min(self.i_step + 1, len(STEPS_DEG) - 1)
            return f"step {self.step_deg:g} deg"
        if token == "smaller":
            self.i_step = max(self.i_step - 1, 0)
            return f"step {self.step_deg:g} deg"
        if token == "release":
            self.send(action="release")
            return "released: back to the track"
        if token == "quit":
            self.done = True
            return "quit"
        return HELP


class RawTerminal:
    """Reads keys without echo or line buffering (POSIX termios, Windows msvcrt)."""

    def __enter__(self):
        if os.name == "nt":
            import msvcrt
            self._msvcrt = msvcrt
            return self
        import termios
        import tty
        self._fd = sys.stdin.fileno()
        self._old = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)
        return self

    def read(self, timeout_s: float) -> str:
        if os.name == "nt":
            deadline = time.monotonic() + timeout_s
            buf = ""
            while time.monotonic() < deadline or buf:
                if not self._msvcrt.kbhit():
                    if buf:
                        break
                    time.sleep(0.02)
                    continue
                buf += self._msvcrt.getwch()
            return buf
        r, _, _ = select.select([self._fd], [], [], timeout_s)
        if not r:
            return ""
        return os.read(self._fd, 64).decode(errors="replace")

    def __exit__(self, *exc):
        if os.name != "nt":
            import termios
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._old)
        return False


def run_jog(link: Link, session: JogSession, term, out=sys.stdout) -> None:
    """The jog loop: keys from `term.read(timeout)`, a status line from pointing."""
    print(HELP, file=out, flush=True)
    last_line = ""
    t_jog = None
    hinted = False
    while not session.done:
        buf = term.read(0.1)
        for tok in decode_keys(buf):
            msg = session.handle(tok)
            print(f"\r\x1b[K{msg}", file=out, flush=True)
            last_line = ""            # redraw the status line below the message
            if tok in ("up", "down", "left", "right") and t_jog is None:
                t_jog = time.monotonic()
            if session.done:
                break
        sp = link.latest
        if (t_jog is not None and not hinted and time.monotonic() - t_jog > 1.5
                and (sp is None or sp.mode != "manual")):
            print("\r\x1b[Kpointing did not take over: it has no position to jog from (no track and no "
                  "gimbal feedback yet?); `tracker point --az A --el E --shaft` first", file=out, flush=True)
            hinted = True
            last_line = ""
        line = f"step {session.step_deg:g} deg | pointing: {fmt_setpoint(sp) if sp else '(no setpoint yet)'}"
        if line != last_line:
            print(f"\r\x1b[K{line}", end="", file=out, flush=True)
            last_line = line
    print(file=out)


def _open(args) -> Bus:
    cfg = bus_config_from_args(args)
    return Bus(open_session(cfg), cfg, "")


def main(args) -> int:
    if not args.release and not args.jog and (args.az is None or args.el is None):
        print("tracker point: give --az and --el, or --release, or --jog", file=sys.stderr)
        return 2
    bus = _open(args)
    link = Link(bus, who(args.by, bus.host))
    try:
        if not link.wait_ready(args.timeout):
            print(f"no pointing service listens on pointing/manual at site {bus.site!r}", file=sys.stderr)
            return 1
        if args.jog:
            if not sys.stdin.isatty():
                print("tracker point --jog needs a terminal", file=sys.stderr)
                return 2
            signs = mount_signs(bus, args.instance)
            with RawTerminal() as term:
                run_jog(link, JogSession(link.send, args.step, signs), term)
            sp = link.latest
            if sp is not None and sp.mode == "manual" and sp.reason != "handing back to the track":
                print("still in manual pointing: `tracker point --release` hands back to the track")
            return 0
        if args.release:
            link.send(action="release")
            sp = link.wait_for(lambda s: s.mode != "manual", args.timeout)
            if sp is None:
                last = link.latest
                if last is None or time.time_ns() - last.t_pub_ns > 0.5e9:
                    print("pointing: released; no track yet, so it sends no setpoints (the gimbal holds)")
                    return 0
                print("pointing did not hand back (was it in manual?)", file=sys.stderr)
                return 1
            print(f"pointing: {fmt_setpoint(sp)}")
            return 0
        frame = "shaft" if args.shaft else "world"
        link.send(action="point", frame=frame, az_rad=math.radians(args.az), el_rad=math.radians(args.el))
        sp = link.wait_for(lambda s: s.mode == "manual" and link.by in s.reason, args.timeout)
        if sp is None:
            print("pointing did not take over (see its log)", file=sys.stderr)
            return 1
        print(f"pointing: {fmt_setpoint(sp)}")
        print("`tracker point --release` hands back to the track")
        return 0
    finally:
        bus.close()
        bus.session.close()
