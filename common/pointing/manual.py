"""Manual pointing override (pure core): the operator takes over from the
track, visibly, and hands back.

Requests (messages.ManualRequest on pointing/manual):
    point    go to az_rad/el_rad; `by` names who asked. With frame "world"
             (the default) the angles are a direction (azimuth clockwise from
             true north, elevation above the horizon) mapped through the mount
             model; with frame "shaft" they are raw shaft angles (for
             alignment sightings before the mount is calibrated).
    jog      move by d_az_rad/d_el_rad from the current manual position
             (shaft angles), taking over if not already manual
    release  hand back to the track

While manual, every setpoint the law produces is replaced by the manual
position with mode "manual" and the reason saying who took over; the
law keeps running underneath. On release the law's filter restarts at
rest from the manual position, so the return to the track is a smooth
critically-damped move, never a jump (and the gimbal's slew limit and
dead-man still apply downstream).
"""

from __future__ import annotations

import math
from dataclasses import replace

from common.pointing.mount import MountModel, TravelLimits

FRAMES = ("world", "shaft")


class ManualOverride:
    def __init__(self, limits: TravelLimits, mount: MountModel | None = None):
        self.limits = limits
        self.mount = mount or MountModel()
        self.active = False
        self.el_shaft_rad = math.nan
        self.az_shaft_rad = math.nan
        self.by = ""
        self.release_pending = False

    def set_limits(self, limits: TravelLimits) -> None:
        self.limits = limits

    def set_mount(self, mount: MountModel) -> None:
        self.mount = mount

    def request(self, req, t_s: float, last_setpoint) -> str:
        """Apply one ManualRequest; returns a line for the log."""
        who = req.by or "operator"
        if req.action == "release":
            if not self.active:
                return f"release from {who} ignored: not in manual"
            self.active = False
            self.release_pending = True
            return f"released by {who}: back to the track"
        if req.action == "jog":
            if not self.active:
                if last_setpoint is None:
                    return f"jog from {who} refused: no position to jog from yet"
                self.el_shaft_rad = last_setpoint.el_shaft_rad
                self.az_shaft_rad = last_setpoint.az_shaft_rad
            el = self.el_shaft_rad + req.d_el_rad
            az = self.az_shaft_rad + req.d_az_rad
        elif req.action == "point":
            if not (math.isfinite(req.az_rad) and math.isfinite(req.el_rad)):
                return f"point from {who} refused: az/el must be finite"
            frame = req.frame or "world"
            if frame == "shaft":
                el, az = req.el_rad, req.az_rad
            else:
                ce = math.cos(req.el_rad)
                d = (ce * math.sin(req.az_rad), ce * math.cos(req.az_rad), math.sin(req.el_rad))
                el, az = self.mount.direction_to_shafts(d)
                # nearest equivalent azimuth to where we are
                ref = self.az_shaft_rad if self.active else (
                    last_setpoint.az_shaft_rad if last_setpoint is not None else 0.0)
                period = self.mount.az_period_rad
                az += round((ref - az) / period) * period
        else:
            return f"unknown manual action {req.action!r} from {who}"
        lim = self.limits
        el_c, az_c = lim.clamp_el(el), lim.clamp_az(az)
        self.active = True
        self.release_pending = False
        self.el_shaft_rad, self.az_shaft_rad = el_c, az_c
        self.by = who
        clamp = " (clamped to travel)" if (el_c, az_c) != (el, az) else ""
        return (f"{req.action} by {who}: shafts el {math.degrees(el_c):.2f} deg, "
                f"az {math.degrees(az_c):.2f} deg{clamp}")

    def apply(self, sp, t_s: float, law=None):
        """Replace the law's setpoint while manual; on hand-back restart the
        law at the manual position (pass the law)."""
        if sp is None:
            return sp
        if self.release_pending:
            # this tick still holds the manual position; the law restarts from it
            self.release_pending = False
            if law is not None and math.isfinite(self.el_shaft_rad):
                law.reset_output(self.el_shaft_rad, self.az_shaft_rad, t_s)
            return replace(sp, el_shaft_rad=self.el_shaft_rad, az_shaft_rad=self.az_shaft_rad,
                           el_rate_rad_s=0.0, az_rate_rad_s=0.0, mode="manual",
                           reason="handing back to the track", notes=("manual",))
        if not self.active:
            return sp
        return replace(sp, el_shaft_rad=self.el_shaft_rad, az_shaft_rad=self.az_shaft_rad,
                       el_rate_rad_s=0.0, az_rate_rad_s=0.0, mode="manual",
                       reason=f"manual pointing by {self.by}", notes=("manual",))
