"""One stage of the bare zenoh-python chain that `tracker bench latency
--mode chain` runs beside ours as the floor: no project code, only zenoh
and the standard library, so the figures are what Zenoh from Python costs
for the chain's hops on this machine.

    python bench/zenoh_floor_relay.py first  ENDPOINT KEY_OUT SIZE --pty PATH --frame-len N
    python bench/zenoh_floor_relay.py relay  ENDPOINT KEY_OUT SIZE --key-in KEY
    python bench/zenoh_floor_relay.py last   ENDPOINT KEY_OUT SIZE --key-in KEY --pty PATH

first: reads fixed-length frames from a pty (one select + one read per
chunk, like the ingest service), puts a SIZE-byte payload per frame; relay:
puts a SIZE-byte payload from its subscriber callback on Zenoh's thread (as
the estimator and pointing services do); last: writes a command line to a
pty from its callback, then puts. Every payload carries, as int64s, the
frame index and each stage's time stamps (time.time_ns): the read time and
the put times, padded to SIZE bytes. Zenoh configuration as the project's
clients: client mode, the given router endpoint, multicast scouting off;
control-class publishers (drop, express, real-time priority). The runtime
threads come from ZENOH_RUNTIME in the environment (the parent sets the
project's).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import struct
import sys
import threading
import time

import zenoh


def _config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def _pad(stamps: list[int], size: int) -> bytes:
    body = struct.pack(f"<B{len(stamps)}q", len(stamps), *stamps)
    return body + b"\0" * max(0, size - len(body))


def _stamps(payload: bytes) -> list[int]:
    n = payload[0]
    return list(struct.unpack_from(f"<{n}q", payload, 1))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=("first", "relay", "last"))
    p.add_argument("endpoint")
    p.add_argument("key_out")
    p.add_argument("size", type=int)
    p.add_argument("--key-in")
    p.add_argument("--pty")
    p.add_argument("--frame-len", type=int, default=0)
    a = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(_config(a.endpoint))
    pub = session.declare_publisher(a.key_out, congestion_control=zenoh.CongestionControl.DROP,
                                    express=True, priority=zenoh.Priority.REAL_TIME)
    token = session.liveliness().declare_token(f"floor/alive/{a.role}/{a.key_out.replace('/', '_')}")
    size = a.size
    if a.role == "first":
        fd = os.open(a.pty, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        buf = b""
        while not stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.2)
            if not r:
                continue
            try:
                buf += os.read(fd, 4096)
            except BlockingIOError:
                continue
            t_rx = time.time_ns()
            while len(buf) >= a.frame_len:
                frame, buf = buf[:a.frame_len], buf[a.frame_len:]
                idx = int.from_bytes(frame[:4], "little")
                pub.put(_pad([idx, t_rx, time.time_ns()], size))
    else:
        out_fd = os.open(a.pty, os.O_RDWR | os.O_NOCTTY) if a.role == "last" else None

        def on_sample(sample) -> None:
            st = _stamps(sample.payload.to_bytes())
            if out_fd is not None:
                os.write(out_fd, b"E0.123456\nA-0.654321\n")
            st.append(time.time_ns())
            pub.put(_pad(st, size))

        sub = session.declare_subscriber(a.key_in, zenoh.handlers.Callback(on_sample, indirect=False))
        while not stop.wait(0.2):
            pass
        sub.undeclare()
    token.undeclare()
    pub.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
