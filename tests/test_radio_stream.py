"""The simulators' real-time radio loop (services/sim/shell.py run_radio_stream)
says when it fell behind: a simulator not scheduled for a while stops the
radio, and its status must show that, so a gap in the fixes downstream is
not blamed on ingest, the bus or the estimator."""

from __future__ import annotations

import logging
import threading
import time

from common.models.beacon_frames import BeaconSim
from common.models.scenario import load_scenario
from services.sim.shell import WRITE_LATE_S, run_radio_stream

STALL_S = 0.6          # > STALL_LOG_S (0.5 s): one stall of the writing process


class _Counters:
    def __init__(self):
        self.counters: dict[str, int] = {}


class _Truth:
    def __init__(self):
        self.t_sample_ns: list[int] = []

    def put(self, msg) -> None:
        self.t_sample_ns.append(msg.t_sample_ns)


def _run(stall_after_writes: int | None, duration_s: float = 1.5):
    sim = BeaconSim(load_scenario("circle"), time.time_ns(), 230400)
    written: list[tuple[float, bytes]] = []

    def write(b: bytes) -> None:
        written.append((time.monotonic(), b))
        if stall_after_writes is not None and len(written) == stall_after_writes:
            time.sleep(STALL_S)        # this process not scheduled (a starved machine)

    status, truth = _Counters(), _Truth()
    dropped = run_radio_stream(sim, write, stop=threading.Event(), duration_s=duration_s,
                               pub_truth=truth, truth_rate_hz=100.0, status=status,
                               generated_key="frames_generated", generated=lambda: sim.frames_sent)
    return status.counters, written, truth, dropped


def test_a_stalled_stream_counts_and_logs_its_late_writes(caplog):
    caplog.set_level(logging.WARNING, logger="sim")
    c, written, truth, dropped = _run(stall_after_writes=3)
    assert dropped == 0
    # the frames due during the stall went out late, at once after it
    assert c["writes_late"] >= 1
    assert c["write_late_max_ms"] >= round((STALL_S - WRITE_LATE_S) * 1e3)
    assert any("behind real time" in r.getMessage() for r in caplog.records)
    # nothing lost: every frame the model generated and the link delivered was written
    # (the link model may lose or duplicate a few; 10 Hz for 1.5 s is ~15)
    assert len(written) >= c["link_delivered"] - 1 >= 10
    # sim/truth kept its rate over the run: every 10 ms sample, the ones due during
    # the stall published after it, up to the last frame written (how far past that
    # the loop got before its 1.5 s were up depends on the machine's load)
    steps_ms = {round((b - a) / 1e6, 3) for a, b in zip(truth.t_sample_ns, truth.t_sample_ns[1:])}
    assert steps_ms == {10.0}
    span_s = (truth.t_sample_ns[-1] - truth.t_sample_ns[0]) / 1e9
    assert span_s >= written[-1][0] - written[0][0] > STALL_S


def test_frame_to_fix_is_the_message_the_keyword_constructor_builds():
    """frame_to_fix fills the BeaconFix's slots in place: every field as the
    keyword constructor sets it, the same bytes on the wire (v1 and v2, the
    saturated v1 altitude, a frame without a fix)."""
    from common import gpstime
    from common.codec.beacon import FrameDecoder, encode_v1, encode_v2
    from common.messages import BeaconFix
    from common.radio import frame_to_fix
    t_rx = 1_800_000_000_123_456_789
    frames = [encode_v2(beacon_id=3, frame_id=9, timestamp_ms=77, itow_ms=123_456, lat_deg=47.1,
                        lon_deg=8.2, alt_hae_m=650.0, alt_msl_m=600.0, vel_ned_mps=(1.5, -2.0, 0.25),
                        fix_type=3),
              encode_v2(beacon_id=0, frame_id=1, timestamp_ms=1, itow_ms=604_799_999, lat_deg=-33.0,
                        lon_deg=-70.0, alt_hae_m=10.0, alt_msl_m=5.0, fix_type=2, gnss_fix_ok=False),
              encode_v1(frame_id=4, timestamp_ms=5, lat_deg=47.0, lon_deg=8.0, alt_msl_m=1000.0),
              encode_v1(frame_id=5, timestamp_ms=6, lat_deg=47.0, lon_deg=8.0, alt_msl_m=100.0,
                        vel_ned_mps=(3.0, 4.0, -1.0), fix_type=4)]
    for raw in frames:
        (f,) = FrameDecoder().feed(raw)
        for leap in (18, 0):
            m = frame_to_fix(f, t_rx, t_rx - 5_000_000_000, leap)
            v2 = f.version >= 2
            t_gps = gpstime.itow_to_gps_ns(f.itow_ms, t_rx - 5_000_000_000, leap) if v2 else -1
            vn, ve, vd = f.vel_ned_mps
            ref = BeaconFix(
                t_sample_ns=gpstime.gps_ns_to_unix_ns(t_gps, leap) if v2 else t_rx,
                beacon_id=f.beacon_id, frame_id=f.frame_id, frame_version=f.version,
                time_source="gps" if v2 else "arrival", t_rx_ns=t_rx, t_gps_ns=t_gps,
                timestamp_ms=f.timestamp_ms, lat_deg=f.lat_deg, lon_deg=f.lon_deg,
                alt_msl_m=f.alt_msl_m, alt_hae_m=f.alt_hae_m, alt_saturated=f.alt_saturated,
                vel_enu_mps=(ve, vn, -vd), fix_type=f.fix_type, fix_valid=f.fix_valid, hdop=f.hdop,
                h_acc_m=f.h_acc_m, v_acc_m=f.v_acc_m, s_acc_mps=f.s_acc_mps, num_sv=f.num_sv,
                source="mrs", target_id=str(f.beacon_id) if f.beacon_id != -1 else "")
            assert type(m) is BeaconFix
            assert m.encode() == ref.encode()           # every field (an unset slot would raise)
            assert repr(m) == repr(ref)
            assert type(m.fix_valid) is bool
