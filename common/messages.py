"""Typed bus messages (docs/architecture.md sections 3 and 5).

Every message is a small slotted dataclass whose field names carry units and
frames (ENU at the ground station, heights with their datum, radians), plus
the common header:

    seq          per-publisher sequence number (set by the publisher)
    t_sample_ns  when the quantity was true (Unix ns)
    t_pub_ns     when it was sent (Unix ns, set by the publisher)

On the wire a message is a msgpack map keyed by field name with `_v`, the
message's schema version. `decode()` validates: a payload that is not a
map, has a different schema version, misses a field, has a wrong type or a
non-finite value where one is not allowed raises `DecodeError`, which the
bus layer counts and reports (it never reaches a service loop). Unknown
extra fields are ignored (tolerant of additions within a version). A field
added within a version is listed in the class's ADDED_FIELDS: a payload
written before it existed (an older publisher, an older flight log) decodes
with the field's default.

Field kinds are declared with `typing.Annotated` markers:
    F   finite float            FN  float, NaN allowed (NaN = unknown)
    V3  3 finite floats         V3N 3 floats, NaN allowed
    FL  list of floats (NaN allowed), any length
    I   int                     B   bool      S  str     BY bytes
    DI  dict str -> int         DS  dict str -> str|float|int
    LS  list of str         LBY list of bytes
"""

from __future__ import annotations

import math
import time
from dataclasses import MISSING, dataclass, field, fields
from typing import Annotated, Any, ClassVar, get_args, get_type_hints

import msgpack

NAN = math.nan


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type."""


# ---- field kinds ---------------------------------------------------------
class _Kind:
    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name


_F, _FN, _V3, _V3N, _FL, _I, _B, _S, _BY, _DI, _DS, _LS, _LBY = (
    _Kind(n) for n in ("F", "FN", "V3", "V3N", "FL", "I", "B", "S", "BY", "DI", "DS", "LS", "LBY"))

F = Annotated[float, _F]
FN = Annotated[float, _FN]
V3 = Annotated[tuple, _V3]
V3N = Annotated[tuple, _V3N]
FL = Annotated[list, _FL]
I = Annotated[int, _I]  # noqa: E741
B = Annotated[bool, _B]
S = Annotated[str, _S]
BY = Annotated[bytes, _BY]
DI = Annotated[dict, _DI]
DS = Annotated[dict, _DS]
LS = Annotated[list, _LS]
LBY = Annotated[list, _LBY]


def _is_num(x) -> bool:
    return (type(x) is float or type(x) is int)


def _check(kind: str, name: str, x):
    """Validate/normalise one field value; raise DecodeError on a bad one."""
    if kind == "F":
        if not _is_num(x) or not math.isfinite(x):
            raise DecodeError(f"field {name!r}: expected finite float, got {x!r}")
        return float(x)
    if kind == "FN":
        if not _is_num(x) or math.isinf(x):
            raise DecodeError(f"field {name!r}: expected float or NaN, got {x!r}")
        return float(x)
    if kind in ("V3", "V3N"):
        if not isinstance(x, (list, tuple)) or len(x) != 3:
            raise DecodeError(f"field {name!r}: expected 3 floats, got {x!r}")
        for v in x:
            if not _is_num(v) or math.isinf(v) or (kind == "V3" and math.isnan(v)):
                raise DecodeError(f"field {name!r}: bad component {v!r}")
        return (float(x[0]), float(x[1]), float(x[2]))
    if kind == "FL":
        if not isinstance(x, (list, tuple)) or not all(_is_num(v) and not math.isinf(v) for v in x):
            raise DecodeError(f"field {name!r}: expected list of floats")
        return [float(v) for v in x]
    if kind == "I":
        if type(x) is not int:
            raise DecodeError(f"field {name!r}: expected int, got {x!r}")
        return x
    if kind == "B":
        if type(x) is not bool:
            raise DecodeError(f"field {name!r}: expected bool, got {x!r}")
        return x
    if kind == "S":
        if type(x) is not str:
            raise DecodeError(f"field {name!r}: expected str, got {x!r}")
        return x
    if kind == "BY":
        if type(x) is not bytes:
            raise DecodeError(f"field {name!r}: expected bytes, got {type(x).__name__}")
        return x
    if kind == "DI":
        if not isinstance(x, dict) or not all(type(k) is str and type(v) is int for k, v in x.items()):
            raise DecodeError(f"field {name!r}: expected map str->int")
        return x
    if kind == "DS":
        if not isinstance(x, dict) or not all(
                type(k) is str and type(v) in (str, int, float, bool) for k, v in x.items()):
            raise DecodeError(f"field {name!r}: expected map str->scalar")
        return x
    if kind == "LS":
        if not isinstance(x, (list, tuple)) or not all(type(v) is str for v in x):
            raise DecodeError(f"field {name!r}: expected list of str")
        return list(x)
    if kind == "LBY":
        if not isinstance(x, (list, tuple)) or not all(type(v) is bytes for v in x):
            raise DecodeError(f"field {name!r}: expected list of bytes")
        return list(x)
    raise AssertionError(kind)


MESSAGE_TYPES: dict[str, type["Message"]] = {}

_packer = msgpack.Packer(use_bin_type=True)


@dataclass(slots=True, kw_only=True)
class Message:
    """Base of every bus message. Subclasses set SCHEMA_VERSION."""

    SCHEMA_VERSION: ClassVar[int] = 1
    ADDED_FIELDS: ClassVar[tuple] = ()   # fields added within the version: default when absent
    _SPEC: ClassVar[tuple] = ()
    _ADDED: ClassVar[dict] = {}

    seq: I = 0
    t_sample_ns: I = 0
    t_pub_ns: I = 0

    def to_dict(self) -> dict[str, Any]:
        """Every field by name, in declaration order, then `_v`. (Each message
        class gets a compiled version of this: `_compile_codec`.)"""
        d = {name: getattr(self, name) for name, _ in self._SPEC}
        d["_v"] = self.SCHEMA_VERSION
        return d

    def encode(self) -> bytes:
        return _packer.pack(self.to_dict())

    @classmethod
    def from_dict(cls, d: Any):
        """The validated message of an unpacked payload. The common case (every
        field present, of its exact wire type, in range) goes through the
        class's compiled checks (`_compile_codec`); anything else, and every
        error, through the generic path below, which says what is wrong."""
        if type(d) is dict and type(d.get("_v")) is int and d["_v"] == cls.SCHEMA_VERSION:
            msg = cls._fast_from_dict(d)
            if msg is not None:
                return msg
        return cls._generic_from_dict(d)

    @classmethod
    def _fast_from_dict(cls, d: dict):   # replaced per class by _compile_codec
        return None

    @classmethod
    def _generic_from_dict(cls, d: Any):
        if not isinstance(d, dict):
            raise DecodeError(f"{cls.__name__}: payload is not a map")
        v = d.get("_v")
        if type(v) is not int or v != cls.SCHEMA_VERSION:   # not True, not 1.0
            raise DecodeError(f"{cls.__name__}: schema version {v!r}, expected {cls.SCHEMA_VERSION}")
        kw = {}
        for name, kind in cls._SPEC:
            try:
                x = d[name]
            except KeyError:
                if name in cls._ADDED:
                    dv = cls._ADDED[name]
                    kw[name] = dv() if callable(dv) else dv     # a list default: its factory
                    continue
                raise DecodeError(f"{cls.__name__}: missing field {name!r}") from None
            kw[name] = _check(kind, name, x)
        return cls(**kw)

    @classmethod
    def decode(cls, payload: bytes):
        try:
            d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        except Exception as e:  # msgpack raises several types
            raise DecodeError(f"{cls.__name__}: not msgpack ({type(e).__name__})") from None
        return cls.from_dict(d)


_SEQ_KEY = b"\xa3seq"
_UINT_WIDTH = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}


def peek_seq(payload: bytes) -> int | None:
    """The `seq` header field of an encoded message without validating the
    rest (the logger counts gaps on every message it records). Messages are
    encoded with `seq` as the map's first key. Exact: returns the seq only
    if the payload is one well-formed msgpack map (nothing after it) whose
    first key is `seq` with an unsigned int value; None for anything else
    (truncated, garbage after the map, another layout) -- never raises."""
    if type(payload) is not bytes:
        try:
            payload = bytes(payload)
        except Exception:
            return None
    n = len(payload)
    if n < 6:
        return None
    b0 = payload[0]
    if 0x81 <= b0 <= 0x8F:
        i = 1
    elif b0 == 0xDE:
        i = 3
    else:
        return None
    if payload[i:i + 4] != _SEQ_KEY:
        return None
    i += 4
    if i >= n:
        return None
    v = payload[i]
    if v < 0x80:
        seq = v
    else:
        w = _UINT_WIDTH.get(v)
        if w is None or i + 1 + w > n:
            return None
        seq = int.from_bytes(payload[i + 1:i + 1 + w], "big")
    # the whole payload must be exactly one msgpack object: a truncated map
    # or bytes after it are not a message (msgpack's C parser skips it
    # without building objects: ~1.5 us for a TrackState)
    try:
        u = msgpack.Unpacker(max_buffer_size=max(n, 1024))
        u.feed(payload)
        u.skip()
        if u.tell() != n:
            return None
    except Exception:
        return None
    return seq


_HEADER_KEYS = (b"\xa3seq", b"\xabt_sample_ns", b"\xa8t_pub_ns")
_INT_WIDTH = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8, 0xD0: 1, 0xD1: 2, 0xD2: 4, 0xD3: 8}


def _peek_int(payload: bytes, i: int) -> tuple[int | None, int]:
    """A msgpack int at offset i: (value, next offset), or (None, i)."""
    v = payload[i] if len(payload) > i else 0xC1
    if v < 0x80:
        return v, i + 1
    if v >= 0xE0:
        return v - 0x100, i + 1
    n = _INT_WIDTH.get(v)
    if n is None or len(payload) < i + 1 + n:
        return None, i
    return int.from_bytes(payload[i + 1:i + 1 + n], "big", signed=v >= 0xD0), i + 1 + n


def peek_header(payload: bytes) -> tuple[int, int, int] | None:
    """(seq, t_sample_ns, t_pub_ns) of an encoded message without validating
    the rest: the common header is encoded first, in that order (the logger
    and the viewer unpack batches with it). Exact like `peek_seq`: one
    well-formed msgpack map, nothing after it; None for anything else."""
    if type(payload) is not bytes:
        try:
            payload = bytes(payload)
        except Exception:
            return None
    n = len(payload)
    b0 = payload[0] if n else 0
    if 0x83 <= b0 <= 0x8F:
        i = 1
    elif b0 == 0xDE:
        i = 3
    else:
        return None
    out = []
    for k in _HEADER_KEYS:
        if payload[i:i + len(k)] != k:
            return None
        v, i = _peek_int(payload, i + len(k))
        if v is None:
            return None
        out.append(v)
    if out[0] < 0:
        return None
    try:
        u = msgpack.Unpacker(max_buffer_size=max(n, 1024))
        u.feed(payload)
        u.skip()
        if u.tell() != n:
            return None
    except Exception:
        return None
    return out[0], out[1], out[2]


class Peeked:
    """What a subscriber that does not decode knows of a message."""

    __slots__ = ("seq",)

    def __init__(self, seq: int):
        self.seq = seq


def message(cls):
    """Class decorator: make `cls` a slotted kw-only dataclass message and
    register its field spec."""
    cls = dataclass(slots=True, kw_only=True)(cls)
    hints = get_type_hints(cls, include_extras=True)
    spec = []
    for f in fields(cls):
        args = get_args(hints[f.name])
        kinds = [a for a in args if isinstance(a, _Kind)]
        if not kinds:
            raise TypeError(f"{cls.__name__}.{f.name}: annotate with a field kind (F, FN, I, ...)")
        spec.append((f.name, kinds[0].name))
    cls._SPEC = tuple(spec)
    defaults = {f.name: (f.default_factory if f.default is MISSING else f.default) for f in fields(cls)}
    for name in cls.ADDED_FIELDS:
        d = defaults.get(name, MISSING)
        if d is MISSING or not (isinstance(d, (int, float, str, bool)) or callable(d)):
            raise TypeError(f"{cls.__name__}.{name}: an added field needs a scalar default "
                            f"or a default_factory")
    cls._ADDED = {name: defaults[name] for name in cls.ADDED_FIELDS}
    _compile_codec(cls)
    MESSAGE_TYPES[cls.__name__] = cls
    return cls


# Per field kind, the compiled check of the common case: the value `x` as
# msgpack unpacks what `encode` wrote, accepted exactly when `_check` would
# accept it and turned into what `_check` returns; anything else (an int
# where a float is expected, a tuple, a bad value) makes the compiled
# decoder return None, and the generic path then decides (and names the
# error). Kinds without an entry are checked by `_check` itself.
_FAST_CHECK = {
    "F": ("if type(x) is not float or not _isfinite(x): return None",),
    "FN": ("if type(x) is not float or x == _INF or x == _NINF: return None",),
    "V3": ("if type(x) is not list or len(x) != 3: return None",
           "a, b, c = x",
           "if type(a) is not float or type(b) is not float or type(c) is not float: return None",
           "if not (_isfinite(a) and _isfinite(b) and _isfinite(c)): return None",
           "x = (a, b, c)"),
    "V3N": ("if type(x) is not list or len(x) != 3: return None",
            "a, b, c = x",
            "if type(a) is not float or type(b) is not float or type(c) is not float: return None",
            "if a == _INF or a == _NINF or b == _INF or b == _NINF or c == _INF or c == _NINF: "
            "return None",
            "x = (a, b, c)"),
    "FL": ("if type(x) is not list: return None",
           "for a in x:",
           "    if type(a) is not float or a == _INF or a == _NINF: return None"),
    "I": ("if type(x) is not int: return None",),
    "B": ("if type(x) is not bool: return None",),
    "S": ("if type(x) is not str: return None",),
    "BY": ("if type(x) is not bytes: return None",),
}


class _NotFast(Exception):
    """A compiled decode's common-case checks failed: the generic path decides."""


def _compile_codec(cls) -> None:
    """Give a message class its own `to_dict` (one dict display of its
    fields) and `_fast_from_dict` (straight-line checks of its fields, then
    the instance filled in without the keyword call): the same bytes out and
    the same messages in as the generic loops over `_SPEC`, at a fraction of
    their cost per message (tests/test_messages_config.py compares them)."""
    names = [name for name, _ in cls._SPEC]
    for name in names:
        if not name.isidentifier():
            raise TypeError(f"{cls.__name__}.{name}: not an identifier")
    body = ", ".join(f"{n!r}: self.{n}" for n in names)
    def field_checks(not_fast: str) -> list[str]:
        # each field read from d and checked into v<i>; a value the straight-line
        # checks do not take runs `not_fast` (the generic path decides)
        out = []
        for i, (name, kind) in enumerate(cls._SPEC):
            out.append(f"        x = d[{name!r}]")
            lines = _FAST_CHECK.get(kind)
            if lines is None:
                out.append(f"        x = _check({kind!r}, {name!r}, x)")
            else:
                out.extend("        " + ln.replace("return None", not_fast) for ln in lines)
            out.append(f"        v{i} = x")
        return out

    fill = ["    o = _new(_cls)"] + [f"    o.{name} = v{i}" for i, name in enumerate(names)] + ["    return o"]
    src = [f"def to_dict(self):",
           f"    return {{{body}, '_v': {cls.SCHEMA_VERSION!r}}}",
           "",
           "def _fast_from_dict(d):",
           "    try:",
           *field_checks("return None"),
           "    except KeyError:",
           "        return None",
           *fill]
    # Message.decode with Message.from_dict's first step and _fast_from_dict's
    # checks inline: one function per message a subscriber receives (on the
    # control chain every first touch after a wake-up costs); the generic path
    # for anything else, as from_dict
    src += ["",
            "def decode(payload):",
            "    try:",
            "        d = _unpackb(payload, raw=False, strict_map_key=True)",
            "    except Exception as e:  # msgpack raises several types",
            f"        raise _DecodeError(f'{cls.__name__}: not msgpack ({{type(e).__name__}})') from None",
            "    if type(d) is not dict:",
            "        return _cls._generic_from_dict(d)",
            "    v = d.get('_v')",
            f"    if type(v) is not int or v != {cls.SCHEMA_VERSION!r}:",
            "        return _cls._generic_from_dict(d)",
            "    try:",
            *field_checks("raise _NotFast"),
            "    except (KeyError, _NotFast):",
            "        return _cls._generic_from_dict(d)",
            *fill]
    ns = {"_isfinite": math.isfinite, "_INF": math.inf, "_NINF": -math.inf, "_check": _check,
          "_new": object.__new__, "_cls": cls, "_unpackb": msgpack.unpackb, "_DecodeError": DecodeError,
          "_NotFast": _NotFast}
    exec(compile("\n".join(src), f"<message codec {cls.__name__}>", "exec"), ns)
    cls.to_dict = ns["to_dict"]
    cls._fast_from_dict = staticmethod(ns["_fast_from_dict"])
    cls.decode = staticmethod(ns["decode"])


def now_ns() -> int:
    return time.time_ns()


# ---- radio ----------------------------------------------------------------
@message
class RawFrame(Message):
    """The exact bytes of one intact radio frame (for raw replay).
    t_sample_ns = receive time of the frame's last byte. source: which
    decoder the bytes are for ("mrs" beacon frame, "mavlink" message,
    "adsb" Beast frame or SBS line)."""

    ADDED_FIELDS = ("source",)
    frame: BY = b""
    frame_version: I = 1
    source: S = "mrs"


@message
class BeaconFix(Message):
    """A fresh GPS fix from the beacon, converted at the wire boundary.

    t_sample_ns: GPS time of the fix (v2, time_source "gps") or the arrival
    time (v1, time_source "arrival": the estimator subtracts its configured
    link latency), the autopilot's boot clock mapped to ours ("boot", MAVLink)
    or the receiver's clock ("receiver", ADS-B). Velocity is ENU (from the
    frame's NED).

    source / target_id / target_name name the target: "mrs" with the v2
    beacon id ("" for v1), "mavlink" with the system id, "adsb" with the
    ICAO address (6 lower-case hex digits) and the flight number."""

    ADDED_FIELDS = ("source", "target_id", "target_name")
    beacon_id: I = -1
    frame_id: I = 0
    frame_version: I = 1
    time_source: S = "arrival"
    t_rx_ns: I = 0
    t_gps_ns: I = -1          # ns since the GPS epoch 1980-01-06 (-1 unknown)
    timestamp_ms: I = 0       # beacon millis()
    lat_deg: F = 0.0
    lon_deg: F = 0.0
    alt_msl_m: FN = NAN       # NaN when unknown or saturated (v1 above 327 m)
    alt_hae_m: FN = NAN       # NaN when the frame does not carry it (v1)
    alt_saturated: B = False
    vel_enu_mps: V3 = (0.0, 0.0, 0.0)
    fix_type: I = 0
    fix_valid: B = False
    hdop: F = 99.0
    h_acc_m: FN = NAN
    v_acc_m: FN = NAN
    s_acc_mps: FN = NAN
    num_sv: I = -1
    source: S = "mrs"
    target_id: S = ""
    target_name: S = ""


@message
class BeaconAttitude(Message):
    """Target attitude quaternion (body -> NED, w >= 0): every beacon frame,
    every MAVLink ATTITUDE_QUATERNION / ATTITUDE."""

    ADDED_FIELDS = ("source", "target_id")
    beacon_id: I = -1
    frame_id: I = 0
    quat_wxyz: FL = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    source: S = "mrs"
    target_id: S = ""


@message
class LinkStats(Message):
    """Radio link statistics, once a second (counters since start; rates
    over the last window). source: "mrs", "mavlink", "adsb"."""

    ADDED_FIELDS = ("source", "unknown_messages", "refused")

    port: S = ""
    port_open: B = False
    window_s: F = 1.0
    frame_rate_hz: F = 0.0
    fix_rate_hz: F = 0.0
    loss_ratio: FN = NAN      # lost / (received + lost) over the window
    frames_ok: I = 0
    crc_errors: I = 0
    bytes_discarded: I = 0
    lost_frames: I = 0
    duplicates: I = 0
    late_frames: I = 0
    reboots: I = 0
    frames_other_beacon: I = 0
    age_last_frame_s: FN = NAN
    source: S = "mrs"
    unknown_messages: I = 0     # intact messages of a kind/dialect we do not read
    refused: I = 0              # decoded but refused (position 0/0 or out of range, bad values)


@message
class TargetInfo(Message):
    """One target an ingest service sees (MAVLink vehicle, ADS-B aircraft,
    beacon), once a second per target: what `tracker targets` lists.
    lat/lon/alt are the last position (NaN before one); ages in seconds
    from t_sample_ns; loss counted from the source's sequence numbers
    where it has them (MAVLink: per system and component, across the
    8-bit wrap)."""

    source: S = ""
    target_id: S = ""
    target_name: S = ""       # ADS-B flight number; MAVLink: ""
    kind: S = ""              # vehicle type (MAVLink HEARTBEAT type, ADS-B category)
    state: S = ""             # MAVLink system status / armed; ADS-B: airborne | ground
    lat_deg: FN = NAN
    lon_deg: FN = NAN
    alt_msl_m: FN = NAN
    position_age_s: FN = NAN
    age_s: FN = NAN           # since the last message of any kind
    msg_rate_hz: F = 0.0
    fix_rate_hz: F = 0.0
    messages: I = 0
    lost: I = 0
    loss_ratio: FN = NAN      # over the last window
    h_acc_m: FN = NAN


# ---- track ------------------------------------------------------------------
@message
class TrackState(Message):
    """EKF track of the target, ENU at the ground station.
    cov_m: 6x6 covariance of (pos, vel), row-major, m^2 / m^2/s / m^2/s^2.
    With camera bearings fused (optical_status not "none") pos_enu_m is the
    GPS track minus the estimated GPS bias and cov_m includes the bias's."""

    status: S = "initialising"      # initialising | tracking | coasting | lost
    pos_enu_m: V3 = (0.0, 0.0, 0.0)
    vel_enu_mps: V3 = (0.0, 0.0, 0.0)
    cov_m: FL = field(default_factory=list)
    updated: B = False              # True when this sample is the result of a fused fix
    fix_seq: I = -1                 # seq of the BeaconFix last fused
    fix_frame_id: I = -1
    fix_t_sample_ns: I = 0
    fix_age_s: FN = NAN             # t_sample - last fused fix time
    fix_t_rx_ns: I = 0              # arrival time of the frame of the fix last fused (provenance)
    optical_status: S = "none"      # none (no bearing fused yet) | locked | lost
    optical_since_ns: I = 0         # capture time of the first bearing of the current lock (0: not locked)
    gps_bias_enu_m: V3 = (0.0, 0.0, 0.0)   # GPS bias estimated from camera bearings (taken out of pos_enu_m)


@message
class TrackEvent(Message):
    """Fix accepted/rejected (with the gate) and status transitions."""

    kind: S = ""        # fix_accepted | fix_rejected | status | fix_stale | fix_repeated | fix_late | reacquired
                        # | bearing_rejected | bias_reset | optical_status
    gate: S = ""        # mahalanobis | acceleration | range | invalid | beacon_id | ""
                        # (bearings: nonfinite | future | stale | no_track | mahalanobis)
    value: FN = NAN
    threshold: FN = NAN
    status: S = ""
    prev_status: S = ""
    fix_frame_id: I = -1
    fix_seq: I = -1
    pos_enu_m: V3N = (NAN, NAN, NAN)
    detail: S = ""


# ---- pointing / gimbal -------------------------------------------------------
@message
class GimbalSetpoint(Message):
    """Filtered pointing setpoint in unwrapped shaft angles (after the mount
    model). t_sample_ns: the time the setpoint is for. While `unwinding`,
    `reason` says why (the azimuth swings one turn back at the travel limit)."""

    ADDED_FIELDS = ("unwinding", "notes", "sigma_rad")

    el_shaft_rad: F = 0.0
    az_shaft_rad: F = 0.0
    el_rate_rad_s: F = 0.0
    az_rate_rad_s: F = 0.0
    lead_enu_m: V3N = (NAN, NAN, NAN)
    slant_range_m: FN = NAN
    mode: S = "hold"       # track | coast | hold | manual | scan
    reason: S = ""         # why it holds, scans, ... or unwinds
    latency_s: F = 0.0
    track_seq: I = -1
    track_t_sample_ns: I = 0
    fix_t_rx_ns: I = 0     # provenance: arrival of the frame behind the track sample
    unwinding: B = False   # the azimuth is unwinding one turn (travel limit): off target meanwhile
    notes: S = ""          # the law's notes, comma-separated: az_unwind, az_clamped, zenith, el_clamped, reacquired
    sigma_rad: FN = NAN    # the track's position 1-sigma seen from the pivot (rad; NaN: unknown/holding): zoom backs off


@message
class GimbalCommand(Message):
    """What the gimbal service actually wrote to the port."""

    el_shaft_rad: F = 0.0
    az_shaft_rad: F = 0.0
    line: S = ""
    state: S = ""          # following | soft_start | holding | disarmed
    reason: S = ""
    setpoint_seq: I = -1
    setpoint_t_pub_ns: I = 0
    track_seq: I = -1
    fix_t_rx_ns: I = 0


@message
class GimbalFeedback(Message):
    """A feedback frame from the gimbal controller (measured shaft angles)."""

    el_shaft_rad: F = 0.0
    az_shaft_rad: F = 0.0
    vq_el_v: F = 0.0
    vq_az_v: F = 0.0
    timestamp_us: I = 0
    frame_version: I = 1
    fault_el: S = ""
    fault_az: S = ""


@message
class GimbalEvent(Message):
    """Firmware text lines, safety-gate refusals and state changes."""

    kind: S = ""          # firmware_text | refused | state | port
    text: S = ""
    axis: S = ""


@message
class ZoomState(Message):
    """The zoom, published at 2 Hz and at once on each zoom command sent.

    t_sample_ns is the time the state describes (the command's send time for
    a message published on a command). The move_* fields describe the
    current zoom move as the lens model predicts it (start delay, then a
    constant rate): from move_from_pos at move_t_start_ns to zoom_cmd_pos at
    move_t_end_ns, so the FOV is known at any time (common/camera.py
    zoom_pos_at_ns / hfov_at_ns), between the camera's reports and while it
    zooms. -1 / 0 = not known yet."""

    ADDED_FIELDS = ("fov_v_rad", "zoom_est_pos", "t_cmd_ns", "t_reported_ns", "move_from_pos",
                    "move_t_start_ns", "move_t_end_ns", "move_to_pos")

    zoom_cmd_pos: I = -1
    zoom_reported_pos: I = -1
    fov_h_rad: FN = NAN          # horizontal FOV at t_sample_ns (at zoom_est_pos)
    slant_range_m: FN = NAN
    mode: S = "auto"      # auto | manual | hold
    camera_ok: B = False
    detail: S = ""
    fov_v_rad: FN = NAN          # vertical FOV at t_sample_ns (the camera's image aspect)
    zoom_est_pos: FN = NAN       # the lens model's zoom position at t_sample_ns
    t_cmd_ns: I = 0              # when zoom_cmd_pos was sent (0: none yet)
    t_reported_ns: I = 0         # when zoom_reported_pos was read from the camera
    move_from_pos: I = -1        # the current move starts here ...
    move_t_start_ns: I = 0       # ... at this time (t_cmd_ns + the lens's start delay)
    move_t_end_ns: I = 0         # and reaches move_to_pos at this time
    move_to_pos: I = -1          # where the move ends: zoom_cmd_pos, or the reported position the
                                 # lens model was re-synchronised to (-1: zoom_cmd_pos)


# ---- optical -----------------------------------------------------------------
@message
class OpticalDetection(Message):
    """One per video frame, detected or not (the optical service, docs/optical.md).

    t_sample_ns: the frame's capture time. The boresight the detection used is
    the gimbal's measured shaft angles interpolated to the capture time
    (az_shaft_rad, el_shaft_rad; NaN when no gimbal feedback covers it); the
    target's offset from that boresight is in camera axes (x right, y up,
    radians; the camera model's pixel -> camera-axes mapping at the FOV of
    the capture time), with its calibrated 1-sigma. found=False: the pixel
    and angle fields are NaN and `reason` says why (no_candidate, gated,
    ambiguous, size_jump, merged, blank, saturated, torn, wrong_size,
    zooming_blur, ...). found=True with reason "split": the target was split
    off a blob it merged with (a bird beside it; docs/optical.md); "thin":
    found by a second look inside a much larger blob (a gap between two
    clouds; docs/optical.md). Both carry a larger sigma.
    lock_state: searching | tracking | coasting | lost. track_seq: seq of
    the track/state sample used as the prior (-1: no prior)."""

    frame_counter: I = -1
    found: B = False
    centroid_x_px: FN = NAN
    centroid_y_px: FN = NAN
    size_px: FN = NAN            # apparent span of the visible blob (px)
    image_width_px: I = 0
    image_height_px: I = 0
    az_shaft_rad: FN = NAN
    el_shaft_rad: FN = NAN
    offset_x_rad: FN = NAN
    offset_y_rad: FN = NAN
    sigma_x_rad: FN = NAN
    sigma_y_rad: FN = NAN
    confidence: F = 0.0          # 0..1
    lock_state: S = "searching"  # searching | tracking | coasting | lost
    zoom_pos: I = -1
    fov_h_rad: FN = NAN
    fov_v_rad: FN = NAN
    zooming: B = False
    reason: S = ""
    track_seq: I = -1


@message
class OpticalPreview(Message):
    """A small JPEG of a recent frame for viewers (a few per second; never on
    the control path), with what the detector saw in it: the detection box
    (centroid and size), the predicted position (the prior) and the search
    radius, all in the preview image's pixels. t_sample_ns: capture time."""

    frame_counter: I = -1
    jpeg: BY = b""
    width_px: I = 0
    height_px: I = 0
    scale: F = 1.0               # preview px per source frame px
    found: B = False
    centroid_x_px: FN = NAN
    centroid_y_px: FN = NAN
    size_px: FN = NAN
    pred_x_px: FN = NAN
    pred_y_px: FN = NAN
    search_radius_px: FN = NAN
    lock_state: S = "searching"
    reason: S = ""


# ---- simulation truth -----------------------------------------------------------
@message
class TruthState(Message):
    pos_enu_m: V3 = (0.0, 0.0, 0.0)
    vel_enu_mps: V3 = (0.0, 0.0, 0.0)
    acc_enu_mps2: V3 = (0.0, 0.0, 0.0)
    lat_deg: F = 0.0
    lon_deg: F = 0.0
    alt_hae_m: F = 0.0
    ADDED_FIELDS = ("quat_wxyz",)

    gps_bias_enu_m: V3N = (NAN, NAN, NAN)
    scenario: S = ""
    # the true attitude quaternion, body -> NED, (w, x, y, z) as radio/attitude
    # carries the measured one (BeaconAttitude.quat_wxyz)
    quat_wxyz: FL = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])


@message
class SimGimbal(Message):
    el_shaft_rad: F = 0.0
    az_shaft_rad: F = 0.0
    el_rate_rad_s: F = 0.0
    az_rate_rad_s: F = 0.0
    state_el: S = ""
    state_az: S = ""


@message
class SimCamera(Message):
    zoom_pos: I = 0
    fov_h_rad: F = 1.0


@message
class SimFrame(Message):
    """Truth of one rendered camera frame (the camera simulator; pair it with
    the frame by frame_counter, which is also written into the frame's
    top-left corner: common/models/camera_render.py). t_sample_ns =
    t_capture_ns (mid-exposure); t_sent_ns when the frame left the video
    transport (capture + the simulated latency and jitter). Pixels: (0, 0) =
    centre of the top-left pixel, v down (docs/camera.md). The centroid, area
    and size are of the target's VISIBLE silhouette (NaN centroid: nothing
    visible); hidden_fraction = 1 - visible / whole silhouette (clouds, the
    frame edge); target_u/v_px: the camera model's projection of the target
    position; distractors_uv_px: [u0, v0, u1, v1, ...] of the distractors in
    the frame, their kinds in distractor_kinds (bird | aircraft | sun)."""

    frame_counter: I = 0
    t_capture_ns: I = 0
    t_sent_ns: I = 0
    width_px: I = 0
    height_px: I = 0
    fov_h_rad: F = 1.0
    zoom_pos: FN = NAN
    el_shaft_rad: F = 0.0
    az_shaft_rad: F = 0.0
    range_m: FN = NAN
    target_u_px: FN = NAN
    target_v_px: FN = NAN
    target_offset_x_rad: FN = NAN
    target_offset_y_rad: FN = NAN
    centroid_u_px: FN = NAN
    centroid_v_px: FN = NAN
    area_px: F = 0.0
    size_px: F = 0.0
    span_px: FN = NAN
    hidden_fraction: F = 1.0
    in_frame: B = False
    motion_blur_px: F = 0.0
    distractors_uv_px: FL = field(default_factory=list)
    distractor_kinds: LS = field(default_factory=list)


# ---- services --------------------------------------------------------------------
@message
class ServiceStatus(Message):
    """Once a second from every service. counters: messages in/out, seq gaps,
    drops, decode errors, loop overruns, ... info: service-specific values.
    problems: human-readable current problems (empty when healthy)."""

    service: S = ""
    instance: S = ""
    host: S = ""
    pid: I = 0
    state: S = "running"   # starting | running | degraded | stopping
    uptime_s: F = 0.0
    counters: DI = field(default_factory=dict)
    info: DS = field(default_factory=dict)
    problems: LS = field(default_factory=list)


@message
class ParamState(Message):
    """The current live parameters of a service (published on change)."""

    service: S = ""
    instance: S = ""
    params: DS = field(default_factory=dict)
    changed: LS = field(default_factory=list)
    by: S = ""


@message
class SampleBatch(Message):
    """Every sample of one batched topic (common/topics.py `batched`) that
    its publisher put since the previous batch, in order, each exactly as it
    went out on the topic (its own seq, t_sample_ns, t_pub_ns). Published
    about every 0.1 s on `batch/<topic>`, reliably, from a thread of its own:
    the publisher's queue is bounded, and samples that overflowed it are
    missing (a gap in their seq) and counted in `overflow`."""

    topic: S = ""                  # registry name of the samples' topic
    samples: LBY = field(default_factory=list)
    overflow: I = 0                # samples of this publisher not batched since it started


@message
class ManualRequest(Message):
    """Operator request to the pointing service: take over (az/el or jog) or hand back."""

    action: S = "release"     # point | jog | release
    frame: S = "world"        # world (direction, through the mount model) | shaft (raw shaft angles)
    az_rad: FN = NAN
    el_rad: FN = NAN
    d_az_rad: F = 0.0
    d_el_rad: F = 0.0
    by: S = ""
