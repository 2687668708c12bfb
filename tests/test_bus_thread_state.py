"""The invariant behind common/bus.py `_keep_thread_state` (CPython 3.11):
callbacks on Zenoh's own threads keep one Python thread state per thread
for the thread's life, the GIL is still released between callbacks, and the
interpreter shuts down cleanly with those states alive. Run in a child
interpreter so that shutdown itself is part of what is checked."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import json, resource, threading, time, uuid
    from common import messages as M, topics as T
    from common.bus import Bus, BusConfig, open_session

    def rss_kib():
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])

    cfg = BusConfig(site="ts" + uuid.uuid4().hex[:6], host="h", mode="peer", connect=[], listen=[])
    bus = Bus(open_session(cfg), cfg, "t")
    seen_threads, got = set(), []
    done = threading.Event()
    # a Python thread spinning beside the callbacks: it only makes progress if
    # the GIL is released between them
    spins = [0]
    def spin():
        while not done.is_set():
            spins[0] += 1
            time.sleep(0)
    threading.Thread(target=spin, daemon=True).start()

    def on_msg(m, k):
        seen_threads.add(threading.get_native_id())
        got.append(m.seq)

    bus.subscribe(T.TRACK_EVENT, on_msg, direct=True)
    pub = bus.publisher(T.TRACK_EVENT)
    time.sleep(0.3)
    def burst(n):
        for i in range(n):
            pub.put(M.TrackEvent(kind="x", detail=str(i)))
        deadline = time.monotonic() + 30
        while len(got) < burst.total + n and time.monotonic() < deadline:
            time.sleep(0.01)
        burst.total += n
    burst.total = 0
    burst(500)
    rss0, spins0 = rss_kib(), spins[0]
    burst(5000)
    rss1 = rss_kib()
    # sessions opened and closed: Zenoh starts and ends tasks and links meanwhile
    for _ in range(3):
        other = open_session(BusConfig(site=cfg.site, host="h2", mode="peer", connect=[], listen=[]))
        other.close()
    burst(500)
    done.set()
    print(json.dumps({"got": len(got), "threads": len(seen_threads), "rss_growth_kib": rss1 - rss0,
                      "spins_during_callbacks": spins[0] - spins0}))
    bus.close()
    bus.session.close()
""")


def test_zenoh_callback_threads_keep_one_state_each_and_the_interpreter_exits_cleanly():
    r = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("{")][-1]
    out = json.loads(line)
    assert out["got"] == 6000, out
    # one kept thread state per Zenoh thread, not one per callback
    assert 1 <= out["threads"] <= 8, out
    # 5000 callbacks did not leave 5000 thread states (each is several KiB plus its frame stack)
    assert out["rss_growth_kib"] < 8 * 1024, out
    # the GIL was released between callbacks: the Python thread beside them ran
    assert out["spins_during_callbacks"] > 0, out
    assert "Fatal Python error" not in r.stderr and "panicked" not in r.stderr, r.stderr
