"""Messages (validation on decode), the topic registry, config loading, the paced loop."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import config as C
from common import messages as M
from common import topics as T
from common.runtime import ManualClock, PacedLoop


def test_round_trip_every_message_type():
    for name, cls in M.MESSAGE_TYPES.items():
        m = cls(seq=5, t_sample_ns=123, t_pub_ns=456)
        back = cls.decode(m.encode())
        for f, _ in cls._SPEC:
            a, b = getattr(m, f), getattr(back, f)
            if isinstance(a, float) and math.isnan(a):
                assert math.isnan(b), (name, f)
            elif isinstance(a, tuple):
                assert all((math.isnan(x) and math.isnan(y)) or x == y for x, y in zip(a, b)), (name, f)
            else:
                assert a == b, (name, f)


def test_decode_rejects_bad_payloads_with_reasons():
    good = M.BeaconFix(lat_deg=1.0, lon_deg=2.0).to_dict()
    cases = {
        "not msgpack": b"\xc1\xc1\xc1",
        "not a map": msgpack.packb([1, 2, 3]),
        "missing field 'lat_deg'": msgpack.packb({k: v for k, v in good.items() if k != "lat_deg"}),
        "expected finite float": msgpack.packb({**good, "lat_deg": float("inf")}),
        "expected int": msgpack.packb({**good, "frame_id": "7"}),
        "schema version": msgpack.packb({**good, "_v": 99}),
        "expected 3 floats": msgpack.packb({**good, "vel_enu_mps": [1.0, 2.0]}),
    }
    for reason, payload in cases.items():
        with pytest.raises(M.DecodeError) as e:
            M.BeaconFix.decode(payload)
        assert reason in str(e.value), (reason, str(e.value))
    # NaN allowed where the field says unknown
    ok = M.BeaconFix.decode(msgpack.packb({**good, "alt_msl_m": float("nan")}))
    assert math.isnan(ok.alt_msl_m)
    # extra fields are tolerated
    assert M.BeaconFix.decode(msgpack.packb({**good, "future_field": 1})).lat_deg == 1.0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_decode_random_bytes_only_raises_decode_error(data):
    for cls in (M.BeaconFix, M.TrackState, M.ServiceStatus):
        try:
            cls.decode(data)
        except M.DecodeError:
            pass


def test_registry_keys_and_lookup():
    assert T.TRACK_STATE.key("field1") == "tracker/field1/track/state"
    assert T.SVC_STATUS.key("s", host="mast", instance="ingest") == "tracker/s/svc/mast/ingest/status"
    assert T.SVC_STATUS.key("s") == "tracker/s/svc/*/*/status"
    assert T.topic_for_key("tracker/s/pointing/setpoint") == ("s", T.POINTING_SETPOINT)
    assert T.topic_for_key("tracker/s/svc/mast/ingest/status") == ("s", T.SVC_STATUS)
    assert T.topic_for_key("other/s/x") is None
    names = [t.name for t in T.TOPICS]
    assert len(names) == len(set(names))
    for t in T.TOPICS:
        assert t.qos in ("control", "data", "bulk")
        assert t.msg.__name__ in M.MESSAGE_TYPES
    # control topics are the latest-wins ones of the design
    assert {t.name for t in T.TOPICS if t.qos == "control"} >= {
        "track/state", "pointing/setpoint", "gimbal/feedback"}
    # the estimator fuses every detection: reliable; viewer images never delay control
    assert T.OPTICAL_DETECTION.qos == "data" and T.OPTICAL_PREVIEW.qos == "bulk"
    assert not T.OPTICAL_PREVIEW.logged and T.OPTICAL_DETECTION.logged
    with pytest.raises(ValueError):
        T.check_name("site", "bad/site")


@dataclass
class _Inner:
    wn_rad_s: float = 6.0

    def __post_init__(self):
        C.check_range("wn_rad_s", self.wn_rad_s, 1.0, 30.0)


@dataclass
class _Cfg:
    port: str = "/dev/x"
    baud: int = 115200
    armed: bool = False
    inner: _Inner = None

    def __post_init__(self):
        if self.inner is None:
            self.inner = _Inner()


def test_config_errors_name_key_value_and_allowed(tmp_path):
    assert C.build(_Cfg, {"baud": 9600, "inner": {"wn_rad_s": 8}}).inner.wn_rad_s == 8.0
    with pytest.raises(C.ConfigError, match=r"svc.baud='fast': expected an integer"):
        C.build(_Cfg, {"baud": "fast"}, "svc")
    with pytest.raises(C.ConfigError, match=r"svc.nope: unknown key; allowed: armed, baud, inner, port"):
        C.build(_Cfg, {"nope": 1}, "svc")
    with pytest.raises(C.ConfigError, match=r"wn_rad_s=50.0: allowed 1.0..30.0"):
        C.build(_Cfg, {"inner": {"wn_rad_s": 50}}, "svc")
    with pytest.raises(C.ConfigError, match="expected true or false"):
        C.build(_Cfg, {"armed": 1}, "svc")
    p = tmp_path / "bad.toml"
    p.write_text("x = = 1")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.load_toml(p)
    with pytest.raises(C.ConfigError, match="no such file"):
        C.load_toml(tmp_path / "missing.toml")
    t = C.apply_overrides({}, ["svc.inner.wn_rad_s=9.5", "svc.port=/dev/ttyACM0"])
    assert t == {"svc": {"inner": {"wn_rad_s": 9.5}, "port": "/dev/ttyACM0"}}


def test_paced_loop_ticks_wakes_and_counts_overruns():
    clk = ManualClock()
    wake = threading.Event()
    loop = PacedLoop(100.0, wake=wake, clock=clk)
    assert loop.wait() and clk.now() == pytest.approx(0.01)     # a tick each period
    assert loop.wait() and clk.now() == pytest.approx(0.02)
    wake.set()                                                   # a message arrives
    assert loop.wait() is False and not wake.is_set() and clk.now() == pytest.approx(0.02)
    assert loop.wait() and clk.now() == pytest.approx(0.03)      # the schedule is kept
    assert (loop.ticks, loop.wakes, loop.overruns) == (3, 1, 0)
    clk.advance(0.05)  # a stalled iteration is an overrun, then the schedule re-anchors
    assert loop.wait() and loop.overruns == 1 and clk.now() == pytest.approx(0.08)
    assert loop.jitter_max_s == pytest.approx(0.04)
    assert loop.wait() and clk.now() == pytest.approx(0.09)      # no burst to catch up


def test_paced_loop_on_the_real_clock_wakes_on_an_event():
    wake = threading.Event()
    loop = PacedLoop(0.1, wake=wake)                             # a 10 s period
    threading.Timer(0.05, wake.set).start()
    assert loop.wait() is False and loop.wakes == 1 and loop.ticks == 0


class _NoteWhileWaiting(ManualClock):
    """Another thread notes an output while the loop waits (the first wait)."""

    def __init__(self, note):
        super().__init__()
        self.note = note

    def wait(self, event, timeout_s):
        note, self.note = self.note, None
        if note is not None:
            note()
        return super().wait(event, timeout_s)


def test_paced_loop_output_defers_the_next_tick():
    """The gimbal's fill-in rule: after an output noted with after_s, the
    next tick comes after_s later (not one period), even when another thread
    notes it while the loop already waits; then ticks resume at the period."""
    clk = ManualClock()
    loop = PacedLoop(2.0, clock=clk)                             # a 0.5 s period
    assert loop.wait() and clk.now() == pytest.approx(0.5)
    loop.note_output(0.15)
    assert loop.wait() and clk.now() == pytest.approx(0.65)
    assert loop.wait() and clk.now() == pytest.approx(1.15)      # then one period
    clk = _NoteWhileWaiting(lambda: loop.note_output(0.8))
    loop = PacedLoop(2.0, clock=clk)
    assert loop.wait() and clk.now() == pytest.approx(0.8)       # not at 0.5: noted while waiting
    assert loop.wait() and clk.now() == pytest.approx(1.3)


def test_bus_message_docs_are_current():
    import importlib.util
    from tests.conftest import ROOT
    spec = importlib.util.spec_from_file_location("gen", ROOT / "scripts" / "gen_message_docs.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    current = (ROOT / "docs" / "wire" / "bus-messages.md").read_text()
    assert current == gen.render(), "run: .venv/bin/python scripts/gen_message_docs.py"


def test_service_docs_are_current():
    import importlib.util
    from tests.conftest import ROOT
    spec = importlib.util.spec_from_file_location("gen_svc", ROOT / "scripts" / "gen_service_docs.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert (ROOT / "docs" / "services.md").read_text() == gen.render(), \
        "run: .venv/bin/python scripts/gen_service_docs.py"


def test_peek_header_reads_seq_and_times_of_every_message_type():
    for cls in M.MESSAGE_TYPES.values():
        for seq, ts, tp in ((0, 0, 0), (1, -5, 7), (70_000, -2**40, 2**62), (5_000_000_000, 1, 2**63 - 1)):
            assert M.peek_header(cls(seq=seq, t_sample_ns=ts, t_pub_ns=tp).encode()) == (seq, ts, tp)
    good = M.TrackState(seq=3, t_sample_ns=1, t_pub_ns=2).encode()
    for bad in (b"", b"\x90", good[:-len(good) + 12], msgpack.packb({"t_sample_ns": 1, "seq": 1}),
                msgpack.packb({"seq": -1, "t_sample_ns": 1, "t_pub_ns": 2}),
                msgpack.packb({"seq": 1.5, "t_sample_ns": 1, "t_pub_ns": 2})):
        assert M.peek_header(bad) is None, bad


def test_peek_seq_reads_the_header_of_every_message_type():
    for cls in M.MESSAGE_TYPES.values():
        for seq in (0, 1, 127, 128, 255, 256, 65535, 70_000, 5_000_000_000):
            assert M.peek_seq(cls(seq=seq).encode()) == seq
    assert M.peek_seq(msgpack.packb({"other": 1})) is None
    assert M.peek_seq(b"") is None and M.peek_seq(b"\x93\x01\x02\x03") is None


# ---- hostile payloads (issue #26) ------------------------------------------
def test_schema_version_must_be_the_int_not_true_or_one_point_zero():
    good = M.BeaconFix(seq=3).to_dict()
    assert M.BeaconFix.from_dict(dict(good)).seq == 3
    for bad in (True, 1.0, "1", None, [1]):
        d = dict(good, _v=bad)
        with pytest.raises(M.DecodeError, match="schema version"):
            M.BeaconFix.decode(msgpack.packb(d))


def test_peek_seq_on_truncated_payloads_returns_none_at_every_cut():
    for seq in (5, 200, 40_000, 5_000_000_000):
        p = M.TrackState(seq=seq).encode()
        assert M.peek_seq(p) == seq
        for cut in range(len(p)):
            assert M.peek_seq(p[:cut]) is None, (seq, cut)


def test_peek_seq_refuses_garbage_after_the_field_or_after_the_map():
    assert M.peek_seq(b"\x81\xa3seq\x05") == 5                      # a whole one-field map
    assert M.peek_seq(b"\x81\xa3seq\x05\xc1\xc1") is None            # garbage after the map
    assert M.peek_seq(b"\x82\xa3seq\x05\xc1") is None                # garbage where key 2 belongs
    assert M.peek_seq(b"\x82\xa3seq\x05") is None                    # second entry missing
    assert M.peek_seq(b"\x81\xa3seq\xcd\x01") is None                # uint16 cut short
    assert M.peek_seq(b"\x81\xa3seq\xff") is None                    # negative fixint: not a seq
    assert M.peek_seq(b"\x81\xa3seq\xa1x") is None                   # a str is not a seq
    assert M.peek_seq(M.BeaconFix(seq=9).encode() + b"\x00") is None


def test_peek_seq_never_raises_on_random_bytes():
    import random
    rng = random.Random(26)
    base = M.TrackState(seq=1234).encode()
    for _ in range(3000):
        b = bytearray(base[:rng.randrange(len(base) + 1)])
        for _ in range(rng.randrange(4)):
            if b:
                b[rng.randrange(len(b))] = rng.randrange(256)
        got = M.peek_seq(bytes(b))
        if got is not None:       # only for a payload that is one well-formed map
            assert b[0] in range(0x81, 0x90) or b[0] == 0xDE
            try:   # structurally one complete object (field checks are decode()'s job)
                msgpack.unpackb(bytes(b), strict_map_key=False)
            except (msgpack.ExtraData, msgpack.OutOfData, msgpack.FormatError, msgpack.StackError):
                raise
            except (TypeError, ValueError):
                pass              # an unhashable key, invalid UTF-8: decode() refuses those


def _generic_encode(m) -> bytes:
    d = {name: getattr(m, name) for name, _ in type(m)._SPEC}
    d["_v"] = type(m).SCHEMA_VERSION
    return msgpack.packb(d, use_bin_type=True)


def _outcome(cls, d):
    """(fields of the message, or the error's text) of from_dict via `path`."""
    try:
        m = cls.from_dict(d)
    except Exception as e:  # noqa: BLE001 - the error is what is compared
        return ("error", type(e).__name__, str(e))
    return ("ok", type(m).__name__, repr([(f, getattr(m, f)) for f, _ in cls._SPEC]))


def _generic_outcome(cls, d):
    try:
        m = cls._generic_from_dict(d)
    except Exception as e:  # noqa: BLE001
        return ("error", type(e).__name__, str(e))
    return ("ok", type(m).__name__, repr([(f, getattr(m, f)) for f, _ in cls._SPEC]))


def test_compiled_encode_writes_the_generic_bytes_for_every_message_type():
    for cls in M.MESSAGE_TYPES.values():
        m = cls(seq=70000, t_sample_ns=2**62, t_pub_ns=-5)
        assert m.encode() == _generic_encode(m), cls.__name__
        assert list(m.to_dict())[:3] == ["seq", "t_sample_ns", "t_pub_ns"]
        assert list(m.to_dict())[-1] == "_v"


_ODD_VALUES = [0, 1, -1, 2**63 - 1, -2**63, 1.5, -0.0, math.nan, math.inf, -math.inf, True, False, None, "x", "",
               b"\x00", [], [1.0, 2.0, 3.0], [1, 2, 3], [1.0, math.nan, 3.0], [1.0, math.inf, 0.0],
               [1.0, 2.0], (1.0, 2.0, 3.0), [True, 1.0, 2.0], {"a": 1}, {"a": "b"}, {"a": [1]}, ["a"],
               [b"z"], [1.0] * 36]


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(sorted(M.MESSAGE_TYPES)), st.data())
def test_compiled_decode_accepts_and_refuses_exactly_as_the_generic_checks(name, data):
    """Every field replaced (or removed) with odd values, the schema version
    too: the compiled decoder gives the same message, or the same error."""
    cls = M.MESSAGE_TYPES[name]
    d = cls(seq=3, t_sample_ns=4, t_pub_ns=5).to_dict()
    d = msgpack.unpackb(msgpack.packb(d, use_bin_type=True), raw=False)   # as off the wire
    names = [f for f, _ in cls._SPEC] + ["_v"]
    for f in data.draw(st.lists(st.sampled_from(names), max_size=3)):
        if data.draw(st.booleans()):
            d.pop(f, None)
        else:
            d[f] = data.draw(st.sampled_from(_ODD_VALUES))
    assert _outcome(cls, d) == _generic_outcome(cls, d)
    payload = msgpack.packb(d, use_bin_type=True)
    try:
        via_wire = ("ok", repr([(f, getattr(cls.decode(payload), f)) for f, _ in cls._SPEC]))
    except M.DecodeError as e:
        via_wire = ("error", str(e))
    try:
        generic = ("ok", repr([(f, getattr(cls._generic_from_dict(msgpack.unpackb(payload, raw=False)), f))
                               for f, _ in cls._SPEC]))
    except M.DecodeError as e:
        generic = ("error", str(e))
    assert via_wire == generic


def test_compiled_decode_of_the_chain_messages_as_the_services_fill_them():
    now = 1_800_000_000_000_000_000
    hdr = dict(seq=123456, t_sample_ns=now, t_pub_ns=now)
    msgs = [M.BeaconFix(**hdr, beacon_id=1, frame_id=40000, frame_version=2, time_source="gps",
                        t_rx_ns=now, t_gps_ns=now, lat_deg=47.001, lon_deg=8.001, alt_msl_m=552.1,
                        alt_hae_m=math.nan, vel_enu_mps=(0.1, 20.0, -0.3), fix_valid=True),
            M.TrackState(**hdr, status="tracking", pos_enu_m=(40.1, 500.2, 100.3),
                         cov_m=[0.1, math.nan] * 18, gps_bias_enu_m=(0.5, -0.25, 0.0)),
            M.GimbalSetpoint(**hdr, el_shaft_rad=0.2, az_shaft_rad=-7.0, mode="track", notes="a,b"),
            M.GimbalCommand(**hdr, line="E0.200000\nA0.080000\n", state="following"),
            M.SampleBatch(topic="track/state", samples=[b"a", b"bc"], overflow=2)]
    for m in msgs:
        d = msgpack.unpackb(m.encode(), raw=False)
        assert _outcome(type(m), d) == _generic_outcome(type(m), d)
        assert type(m)._fast_from_dict(d) is not None, type(m).__name__   # the compiled path took it
