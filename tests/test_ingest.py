"""Ingest as a real process on a pty, observed over a real Zenoh router."""

from __future__ import annotations

import os
import random
import threading
import time

from common import messages as M
from common import topics as T
from common.bus import wait_until
from common.codec.beacon import encode_v1, encode_v2


def _frames(n_v1: int, n_v2: int, beacon_id: int = 7):
    out = []
    for i in range(n_v1):
        out.append(("v1", i, encode_v1(frame_id=i, timestamp_ms=1000 + 100 * i, lat_deg=47.0 + i * 1e-6,
                                       lon_deg=8.0, alt_msl_m=420.0, vel_ned_mps=(1.0, 2.0, -0.5),
                                       gps_fresh=True, hdop=1.0)))
    for i in range(n_v2):
        out.append(("v2", i, encode_v2(beacon_id=beacon_id, frame_id=i, timestamp_ms=5000 + 100 * i,
                                       itow_ms=100_000 + 100 * i, lat_deg=47.1, lon_deg=8.1 + i * 1e-6,
                                       alt_hae_m=1548.25, alt_msl_m=1500.0, vel_ned_mps=(3.0, -1.0, 0.2))))
    return out


PROBE_BEACON = 99      # another beacon's frames: its own frame-id accounting, filtered out below


def feed_probes_until_heard(master, fixes, lock, timeout_s: float = 30.0) -> int:
    """Write a probe frame (another beacon) until its fix comes back over the
    bus: the pty, the ingest and its fix publisher's route to our subscriber
    all work. Returns how many probes were written: all of them reach the
    decoder once the ingest has its port open (wait for that first)."""
    sent = [0]

    def probe() -> bool:
        with lock:
            if any(m.beacon_id == PROBE_BEACON for m in fixes):
                return True
        i = sent[0]
        os.write(master, encode_v2(beacon_id=PROBE_BEACON, frame_id=i, timestamp_ms=100 * i,
                                   itow_ms=200_000 + 100 * i, lat_deg=46.0, lon_deg=7.0,
                                   alt_hae_m=500.0, alt_msl_m=450.0))
        sent[0] += 1
        return False
    assert wait_until(probe, timeout_s, poll_s=0.1), "no probe fix came back"
    return sent[0]


def test_ingest_decodes_every_intact_frame_amid_noise(procs, bus, pty_pair):
    master, slave = pty_pair
    fixes, links, statuses = [], [], []
    lock = threading.Lock()

    def on_fixes(samples, key):
        # every fix, from radio/fix's reliable batches: the topic itself is
        # latest-wins (Zenoh DROP), which a loaded machine may thin out
        with lock:
            fixes.extend(M.BeaconFix.decode(s.payload) for s in samples)

    bus.subscribe_batches(T.RADIO_FIX, on_fixes)
    bus.subscribe(T.RADIO_LINK, lambda m, k: links.append(m))
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m))
    p = procs.start("run", "ingest", "--set", f"port={slave}")
    assert bus.wait_for_alive(["ingest"], 30), procs.dump()
    # alive is declared before the radio port is opened, and opening a port
    # flushes its input: bytes written before then never reach the decoder
    assert wait_until(lambda: any(s.service == "ingest" and s.info.get("port_open") is True
                                  for s in statuses), 30), procs.dump()
    # the ingest's fix batches must reach our subscriber before we feed
    n_probes = feed_probes_until_heard(master, fixes, lock)
    with lock:
        del fixes[:]

    rng = random.Random(1)
    frames = _frames(60, 60)
    rng.shuffle(frames)
    stream = bytearray()
    corrupted = set()
    for k, (ver, fid, fr) in enumerate(frames):
        stream += bytes(rng.randrange(256) for _ in range(rng.randrange(0, 12)))  # noise
        if k % 17 == 5:  # corrupt this frame: must be dropped, not mis-decoded
            bad = bytearray(fr)
            bad[10] ^= 0x40
            stream += bad
            corrupted.add((ver, fid))
        else:
            stream += fr
        if k % 23 == 0:
            stream += b"\xaa\x55\x01\x02"  # false sync + truncated frame
    for i in range(0, len(stream), 37):
        os.write(master, bytes(stream[i:i + 37]))
        time.sleep(0.001)

    expected = {(v, f) for v, f, _ in frames} - corrupted
    got = lambda: {("v1" if m.frame_version == 1 else "v2", m.frame_id)  # noqa: E731
                   for m in list(fixes) if m.beacon_id != PROBE_BEACON}
    assert wait_until(lambda: got() >= expected, 20), (sorted(expected - got()), procs.dump())
    assert not (got() & corrupted), "a corrupted frame was published"
    v2 = [m for m in fixes if m.frame_version == 2 and m.beacon_id != PROBE_BEACON]
    assert all(m.time_source == "gps" and m.beacon_id == 7 and m.t_gps_ns > 0 for m in v2)
    assert abs(v2[0].alt_hae_m - 1548.25) < 1e-6 and abs(v2[0].alt_msl_m - 1500.0) < 1e-6
    # NED (3, -1, 0.2) -> ENU (-1, 3, -0.2)
    assert v2[0].vel_enu_mps == (-1.0, 3.0, -0.2)
    v1 = [m for m in fixes if m.frame_version == 1]
    assert all(m.time_source == "arrival" and m.fix_valid for m in v1)
    # the status counters say what happened (the probes are intact frames too)
    n_ok = len(expected) + n_probes
    assert wait_until(lambda: any(s.service == "ingest" and s.counters.get("crc_errors", 0) >= len(corrupted)
                                  and s.counters.get("frames_ok", 0) >= n_ok for s in statuses), 30), \
        (n_ok, [s.counters for s in statuses if s.service == "ingest"][-1:])
    st = [s for s in statuses if s.service == "ingest"][-1]
    assert st.counters["frames_ok"] == n_ok
    assert st.counters["bytes_discarded"] > 0
    assert wait_until(lambda: any(ln.frames_ok == n_ok for ln in links), 30), (n_ok, links[-1:])
    assert p.alive()


def test_ingest_missing_port_reports_and_recovers(procs, bus, tmp_path):
    from common.serialport import make_pty_pair
    link_path = tmp_path / "radio"
    statuses = []
    bus.subscribe(T.SVC_STATUS, lambda m, k: statuses.append(m))
    fixes = []
    bus.subscribe(T.RADIO_FIX, lambda m, k: fixes.append(m))
    procs.start("run", "ingest", "--set", f"port='{link_path}'", "--set", "reopen_interval_s=0.2")
    assert bus.wait_for_alive(["ingest"], 30)
    assert wait_until(lambda: any("cannot open radio port" in " ".join(s.problems) for s in statuses), 10), \
        procs.dump()
    assert "cannot open radio port" in procs.all[0].output()
    # "plug in" the radio: the path appears and data flows without a restart
    master, _ = make_pty_pair(str(link_path))
    try:
        assert wait_until(lambda: any(s.info.get("port_open") is True for s in statuses[-3:]), 10)
        for i in range(5):
            os.write(master, encode_v1(frame_id=i, timestamp_ms=i * 100, lat_deg=1.0, lon_deg=2.0,
                                       alt_msl_m=3.0))
            time.sleep(0.02)
        assert wait_until(lambda: len(fixes) >= 5, 10), procs.dump()
    finally:
        os.close(master)


def test_ingest_bad_config_names_key(procs):
    p = procs.start("run", "ingest", "--set", "baud=12", "--set", "port=/dev/null")
    assert p.p.wait(30) == 2
    out = p.output()
    assert "baud=12" in out and "allowed" in out
    p2 = procs.start("run", "ingest", "--set", "bogus_key=1")
    assert p2.p.wait(30) == 2
    assert "ingest.bogus_key: unknown key" in p2.output()
