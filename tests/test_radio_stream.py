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
