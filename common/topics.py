"""The one registry of bus topics (docs/architecture.md section 2).

Every key the system publishes is declared here with its message type, the
maximum interval between messages a healthy publisher keeps (a staleness
limit that holds for both beacon frame patterns, not a frequency), the
nominal publish rate of the topics a service publishes at a fixed rate
(`rate_hz`: the publishers' default rate), whether the logger records it,
and its delivery class:

    control  latest-wins: CongestionControl.DROP + express. A slow or remote
             subscriber can never stall the control loop.
    data     reliable, BLOCK under congestion (events, status, logging-grade
             data whose loss would be silent).
    bulk     latest-wins like control (DROP) but at low priority and not
             express: large payloads for viewers (optical/preview) that must
             never delay control traffic on a shared link.

Keys live under ``tracker/<site>/``; per-service keys (status, parameters)
name the host and the service instance:
``tracker/<site>/svc/<host>/<instance>/status``.
The logger, the viewer, ``tracker status`` and the freshness monitor
(common/freshness.py: alive, rate and age per subscribed topic in each
service's status) read this registry instead of repeating key strings or
limits.

A topic marked ``per_source`` (the radio/* topics) is published by each
ingest service under its source: the MRS beacon on the topic's own key
(``radio/fix``), any other source under a sub-key named by it
(``radio/fix/mavlink``, ``radio/fix/adsb``), so ingest processes with
different sources run at once, each with its own sequence numbers; the
messages also name their source and target in fields (a flight log keeps
those, not keys). Subscribers get every source (``radio/fix/**`` matches
``radio/fix`` itself). The sources do not publish at one rate (the beacon's
fixes at 10 Hz, an ADS-B aircraft's at ~1 Hz with gaps of 1-2 s), so a
per-source topic may declare its nominal rate and max interval per source
(`source_timing`; `Topic.rate_for(source)`, `max_interval_for(source)`);
a source it does not name has the topic's own.

A topic marked ``latest_on_request`` is also answered on a Zenoh get of its
key, with the last message put (common/bus.py: its publishers serve it, a
``LatestReader`` asks for it): for readers that need only a recent value of
a fast topic.

A topic marked ``batched`` (the fast ones, published faster than ~20 Hz,
and radio/fix: a latest-wins topic the flight log must have every sample of) is
also published in batches: every sample, in order, each with its own seq,
about every BATCH_PERIOD_S on the reliable topic ``batch/<name>``
(`SampleBatch`, see `batch_of`). Recorders and viewers (the logger, the viz)
take those instead of every sample; the control path keeps the per-sample
latest-wins topic. common/bus.py does the batching in every publisher of a
batched topic; a new topic is unbatched unless it says so.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from common import messages as m

ROOT = "tracker"
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-.]+$")


@dataclass(frozen=True)
class Topic:
    name: str                 # relative key, e.g. "radio/fix"; may contain {host}/{instance}
    msg: type
    max_interval_s: float     # 0 = event topic (no expected rate)
    logged: bool
    qos: str                  # "control" | "data" | "bulk"
    doc: str = ""
    latest_on_request: bool = False   # its publishers answer a get with the last message
    per_source: bool = False          # published per ingest source (see the module doc)
    batched: bool = False             # also published in batches on batch/<name> (fast topics)
    batch_of: str = ""                # for a batch topic: the name of the topic it batches
    rate_hz: float = 0.0              # nominal publish rate; 0 = on events / set by the source
    # per-source timing of a per-source topic: ((source, rate_hz, max_interval_s), ...);
    # a source not named has the topic's own rate_hz / max_interval_s
    source_timing: tuple = ()

    @property
    def is_per_service(self) -> bool:
        return "{" in self.name

    def _timing(self, source: str | None) -> tuple[float, float]:
        for src, rate, max_interval in self.source_timing:
            if src == (source or MRS_SOURCE):
                return rate, max_interval
        return self.rate_hz, self.max_interval_s

    def rate_for(self, source: str | None) -> float:
        """The nominal rate of `source`'s messages on this topic (None: the beacon's)."""
        return self._timing(source)[0]

    def max_interval_for(self, source: str | None) -> float:
        """The longest gap a healthy `source` keeps on this topic (None: the beacon's)."""
        return self._timing(source)[1]

    def source_name(self, source: str | None) -> str:
        """The topic's name as `source` publishes it: its own for the beacon
        (or None), <name>/<source> for any other (as in its key)."""
        if not source or source == MRS_SOURCE or not self.per_source:
            return self.name
        return f"{self.name}/{source}"

    def key(self, site: str, *, host: str | None = None, instance: str | None = None,
            source: str | None = None) -> str:
        """The full key expression for this topic at `site`. For per-service
        topics pass host and instance, or leave them out for a wildcard. For
        a per-source topic pass the publisher's source ("mrs" or None: the
        topic's own key), or `source="*"` for every source."""
        name = self.name
        if self.is_per_service:
            name = name.replace("{host}", host or "*").replace("{instance}", instance or "*")
        if source is not None and self.per_source:
            if source == "*":
                name += "/**"
            elif source != MRS_SOURCE:
                name += "/" + check_name("source", source)
        return f"{ROOT}/{site}/{name}"


MRS_SOURCE = "mrs"     # the beacon: publishes on the per-source topics' own keys


def _t(name, msg, max_interval_s, logged, qos, doc="", latest_on_request=False, per_source=False,
       batched=False, rate_hz=0.0, source_timing=()):
    for what, rate, mi in (("", rate_hz, max_interval_s),
                           *((f" ({src})", r, i) for src, r, i in source_timing)):
        if rate and mi and not 1.0 / rate < mi:
            raise ValueError(f"{name}{what}: rate_hz={rate} leaves no margin under max_interval_s={mi}")
    if source_timing and not per_source:
        raise ValueError(f"{name}: source_timing needs a per-source topic")
    return Topic(name, msg, max_interval_s, logged, qos, doc, latest_on_request, per_source, batched,
                 rate_hz=rate_hz, source_timing=tuple(source_timing))


BATCH_PREFIX = "batch/"
BATCH_PERIOD_S = 0.1          # a batched topic's samples go out about this often


def _batch_topic(t: Topic) -> Topic:
    """batch/<name>: per source like its topic (batch/radio/raw/mavlink)."""
    if t.is_per_service:
        raise ValueError(f"{t.name}: per-service topics cannot be batched")
    return Topic(BATCH_PREFIX + t.name, m.SampleBatch, t.max_interval_s + 3 * BATCH_PERIOD_S,
                 False, "data", f"every sample of {t.name}, ~{1 / BATCH_PERIOD_S:g} batches/s "
                 f"(recorders, viewers)", per_source=t.per_source, batch_of=t.name,
                 source_timing=tuple((src, 0.0, mi + 3 * BATCH_PERIOD_S if mi else 0.0)
                                     for src, _r, mi in t.source_timing))


# Per-source timing (Topic.source_timing): an ADS-B aircraft's positions come at
# ~1-2 Hz with gaps of 1-2 s (missed squitters, the even/odd alternation), so
# its radio/* topics allow 3 s (the ADS-B tuning coasts after 3 s without a fix);
# ADS-B has no attitude. The beacon (10 Hz, ~4.5 Hz in the 112 Hz pattern) and
# MAVLink (5-10 Hz) keep the topics' own 0.5 s.
ADSB_SOURCE = "adsb"
ADSB_MAX_INTERVAL_S = 3.0
RADIO_RAW = _t("radio/raw", m.RawFrame, 0.5, True, "data", "exact bytes of each intact frame",
               per_source=True, batched=True,
               source_timing=((ADSB_SOURCE, 0.0, ADSB_MAX_INTERVAL_S),))
RADIO_FIX = _t("radio/fix", m.BeaconFix, 0.5, True, "control",
               "fresh GPS fix (beacon 10 Hz, ~4.5 Hz in the 112 Hz pattern; MAVLink 5-10 Hz; "
               "ADS-B ~1-2 Hz per aircraft); batched although slower than 20 Hz: a latest-wins "
               "topic the flight log must not miss", per_source=True, batched=True,
               source_timing=(("mrs", 10.0, 0.5), ("mavlink", 5.0, 0.5),
                              (ADSB_SOURCE, 1.0, ADSB_MAX_INTERVAL_S)))
RADIO_ATTITUDE = _t("radio/attitude", m.BeaconAttitude, 0.5, True, "control", "every frame",
                    per_source=True, batched=True, source_timing=((ADSB_SOURCE, 0.0, 0.0),))
RADIO_LINK = _t("radio/link", m.LinkStats, 2.0, True, "data", "1 Hz link statistics",
                per_source=True, rate_hz=1.0)
RADIO_TARGET = _t("radio/target", m.TargetInfo, 0.0, True, "data",
                  "1 Hz per target seen (MAVLink vehicle, ADS-B aircraft): `tracker targets`",
                  per_source=True)
TRACK_STATE = _t("track/state", m.TrackState, 0.05, True, "control", "100 Hz + on each fused fix",
                 batched=True, rate_hz=100.0)
TRACK_EVENT = _t("track/event", m.TrackEvent, 0.0, True, "data", "fix accepted/rejected, status")
POINTING_SETPOINT = _t("pointing/setpoint", m.GimbalSetpoint, 0.02, True, "control",
                       "200 Hz + on each track sample; latest on request (zoom)",
                       latest_on_request=True, batched=True, rate_hz=200.0)
POINTING_MANUAL = _t("pointing/manual", m.ManualRequest, 0.0, True, "data",
                     "operator takeover / hand-back requests")
GIMBAL_COMMAND = _t("gimbal/command", m.GimbalCommand, 0.02, True, "control",
                    "what was written to the gimbal port", batched=True)
GIMBAL_FEEDBACK = _t("gimbal/feedback", m.GimbalFeedback, 0.05, True, "control",
                     "feedback frames, ~200 Hz; latest on request (pointing)",
                     latest_on_request=True, batched=True)
GIMBAL_EVENT = _t("gimbal/event", m.GimbalEvent, 0.0, True, "data", "firmware text, refusals")
ZOOM_STATE = _t("zoom/state", m.ZoomState, 1.0, True, "data", "2 Hz", rate_hz=2.0)
SIM_TRUTH = _t("sim/truth", m.TruthState, 0.05, True, "control",
               "simulation only, >= 100 Hz; latest on request (the camera simulator, per frame)",
               latest_on_request=True, batched=True)
SIM_GIMBAL = _t("sim/gimbal", m.SimGimbal, 0.05, True, "control",
                "true shaft angles (sim); latest on request (the camera simulator, per frame)",
                latest_on_request=True, batched=True)
SIM_CAMERA = _t("sim/camera", m.SimCamera, 1.0, True, "data", "true zoom (sim)")
SIM_FRAME = _t("sim/frame", m.SimFrame, 1.0, True, "data",
               "truth of each rendered video frame (sim; paired by frame_counter)")
OPTICAL_DETECTION = _t("optical/detection", m.OpticalDetection, 0.5, True, "data",
                       "one per video frame, detected or not (reliable: the estimator "
                       "fuses every detection)")
OPTICAL_PREVIEW = _t("optical/preview", m.OpticalPreview, 2.0, False, "bulk",
                     "small JPEG with the detection drawn, a few per second (viewers only)")
SVC_STATUS = _t("svc/{host}/{instance}/status", m.ServiceStatus, 2.5, True, "data",
                "1 Hz per service instance", rate_hz=1.0)
SVC_PARAMS = _t("svc/{host}/{instance}/params", m.ParamState, 0.0, True, "data",
                "live parameters, on change")

TOPICS: tuple[Topic, ...] = (
    RADIO_RAW, RADIO_FIX, RADIO_ATTITUDE, RADIO_LINK, TRACK_STATE, TRACK_EVENT,
    POINTING_SETPOINT, POINTING_MANUAL, GIMBAL_COMMAND, GIMBAL_FEEDBACK, GIMBAL_EVENT,
    ZOOM_STATE, OPTICAL_DETECTION, OPTICAL_PREVIEW, SIM_TRUTH, SIM_GIMBAL, SIM_CAMERA,
    SIM_FRAME, SVC_STATUS, SVC_PARAMS,
    RADIO_TARGET,
)
# the batch topics, derived from the flag (after every other topic: the
# logger's topic ids are positions in TOPICS)
BATCH_OF: dict[str, Topic] = {t.name: _batch_topic(t) for t in TOPICS if t.batched}
TOPICS = TOPICS + tuple(BATCH_OF.values())
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}

# Keys that are not topics (no message stream) but live in the same tree.
ALIVE = "alive/{host}/{instance}"          # liveliness token per running service
PARAM_QUERY = "svc/{host}/{instance}/param"  # queryable: get/set live parameters


def alive_key(site: str, host: str | None = None, instance: str | None = None) -> str:
    return f"{ROOT}/{site}/alive/{host or '*'}/{instance or '*'}"


def param_query_key(site: str, host: str | None = None, instance: str | None = None) -> str:
    return f"{ROOT}/{site}/svc/{host or '*'}/{instance or '*'}/param"


def check_name(what: str, value: str) -> str:
    """Validate a site/host/instance name (one key chunk)."""
    if not isinstance(value, str) or not _NAME_RE.match(value):
        raise ValueError(f"{what}={value!r}: must be a non-empty name of letters, digits, '_', '-', '.'")
    return value


def topic_for_key(key: str) -> tuple[str, Topic] | None:
    """Map a full key back to (site, Topic), or None if it is not a topic."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    site, rest = parts[1], parts[2:]
    name = "/".join(rest)
    t = BY_NAME.get(name)
    if t is not None:
        return site, t
    if len(rest) >= 3:      # a per-source topic (or its batches) under a source's sub-key
        t = BY_NAME.get("/".join(rest[:-1]))
        if t is not None and t.per_source:
            return site, t
    if len(rest) == 4 and rest[0] == "svc":
        t = BY_NAME.get(f"svc/{{host}}/{{instance}}/{rest[3]}")
        if t is not None:
            return site, t
    return None


def logged_topics() -> list[Topic]:
    return [t for t in TOPICS if t.logged]
