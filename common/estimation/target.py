"""Which target the estimator follows (pure).

Every ingest service publishes every target it hears (a beacon, each
MAVLink vehicle on a link, each ADS-B aircraft in range), each fix naming
its `source` and `target_id` (and, for ADS-B, `target_name`, the flight
number). The estimator fuses the fixes of one target only:

    source  "mrs" | "mavlink" | "adsb"
    id      mrs: the v2 beacon id ("" = any beacon; the older `beacon_id`
            setting applies too); mavlink: the system id; adsb: the ICAO
            address (6 hex digits) or the flight number. "" = the first
            target of that source heard, kept until the setting changes
            (logged, so the operator sees which one it took).

Matching is case-insensitive. `select()` changes the target; the caller
restarts the track (a new target's first fix would otherwise be gated as
a jump).
"""

from __future__ import annotations

SOURCES = ("mrs", "mavlink", "adsb")


class TargetSelector:
    def __init__(self, source: str = "mrs", target_id: str = "", beacon_id: int = -1):
        self.beacon_id = beacon_id
        self.select(source, target_id)

    def select(self, source: str, target_id: str) -> None:
        if source not in SOURCES:
            raise ValueError(f"target_source={source!r}: allowed {', '.join(SOURCES)}")
        self.source = source
        self.target_id = str(target_id).strip()
        self._want = self.target_id.lower()
        self.locked: str = ""          # the id taken when target_id is "" (first heard)

    @property
    def label(self) -> str:
        return f"{self.source}:{self.target_id or self.locked or '*'}"

    def matches(self, source: str, target_id: str, target_name: str = "",
                beacon_id: int = -1) -> bool:
        """True when a fix of (source, target_id, target_name) is the target.
        Sets `locked` (and `just_locked`) when an empty id takes the first one."""
        self.just_locked = False
        if source != self.source:
            return False
        if source == "mrs":
            if self.beacon_id >= 0 and beacon_id >= 0 and beacon_id != self.beacon_id:
                return False
            return not self._want or not target_id or target_id.lower() == self._want
        tid = target_id.lower()
        if self._want:
            return tid == self._want or (bool(target_name)
                                         and target_name.strip().lower() == self._want)
        if not self.locked:
            self.locked = tid
            self.just_locked = True
        return tid == self.locked
