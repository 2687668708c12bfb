"""The operator's manual link to the pointing service (a Zenoh client, used by
`tracker point` and `tracker align where --point`): `Link` publishes
ManualRequests on pointing/manual and keeps the latest setpoint;
`mount_signs` reads the pointing service's live mount signs; `who` names the
operator; `fmt_setpoint` prints a setpoint in one line."""

from __future__ import annotations

import getpass
import math
import threading
import time

from common import messages as M
from common import topics as T
from common.bus import Bus
from common.param_client import param_query


def who(args_by: str, host: str) -> str:
    if args_by:
        return args_by
    try:
        user = getpass.getuser()
    except Exception:
        user = "operator"
    return f"{user}@{host}"


def fmt_setpoint(sp: M.GimbalSetpoint) -> str:
    return (f"{sp.mode}{': ' + sp.reason if sp.reason else ''} "
            f"(shafts el {math.degrees(sp.el_shaft_rad):.2f} deg, az {math.degrees(sp.az_shaft_rad):.2f} deg)")


class Link:
    """Publishes ManualRequests and keeps the latest setpoint."""

    def __init__(self, bus: Bus, by: str):
        self.bus = bus
        self.by = by
        self.latest: M.GimbalSetpoint | None = None
        self._cv = threading.Condition()
        self._sub = bus.subscribe(T.POINTING_SETPOINT, self._on_sp)
        self.pub = bus.publisher(T.POINTING_MANUAL)

    def _on_sp(self, msg, _key) -> None:
        with self._cv:
            self.latest = msg
            self._cv.notify_all()

    def wait_ready(self, timeout_s: float) -> bool:
        return self.pub.wait_for_subscribers(timeout_s)

    def send(self, **kw) -> M.ManualRequest:
        return self.pub.put(M.ManualRequest(by=self.by, **kw))

    def wait_for(self, pred, timeout_s: float) -> M.GimbalSetpoint | None:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                if self.latest is not None and pred(self.latest):
                    return self.latest
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)


def mount_signs(bus: Bus, instance: str) -> tuple[int, int]:
    """(az_sign, el_sign) from the pointing service's live parameters (1, 1 if unknown)."""
    try:
        replies = param_query(bus, instance, "get", timeout_s=2.0)
    except Exception:
        return 1, 1
    for r in replies:
        if r.get("ok"):
            ps = r.get("params", {})
            try:
                return int(ps.get("mount.az_sign", 1)), int(ps.get("mount.el_sign", 1))
            except (TypeError, ValueError):
                pass
    return 1, 1
