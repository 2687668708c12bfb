"""SerialLink on real pseudo-terminals: what is written arrives whole and in
order (also when the device cannot take it at once), reads return what is
there, and a missing device is an error message, not an exception."""

import os
import select
import threading
import time

from common.serialport import SerialLink, make_pty_pair


def _drain(master: int, n_bytes: int, timeout_s: float = 10.0, chunk_delay_s: float = 0.0) -> bytes:
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(out) < n_bytes and time.monotonic() < deadline:
        if select.select([master], [], [], 0.1)[0]:
            out += os.read(master, 512)
            if chunk_delay_s:
                time.sleep(chunk_delay_s)
    return bytes(out)


def test_lines_written_arrive_in_order_on_the_device_side():
    # GIVEN a link open on the slave end of a pty pair
    master, path = make_pty_pair()
    link = SerialLink(path, 115200, name="test")
    try:
        lines = [f"E{i * 0.001:.6f}\nA{-i * 0.002:.6f}\n".encode() for i in range(500)]
        # WHEN 500 command lines are written one by one
        assert all(link.write(line) for line in lines)
        # THEN the device side reads exactly those bytes, in order
        want = b"".join(lines)
        assert _drain(master, len(want)) == want
        assert link.last_error == ""
    finally:
        link.close()
        os.close(master)


def test_a_write_larger_than_the_device_takes_at_once_arrives_whole():
    # GIVEN a device that reads slowly (a pty buffers only a few KB)
    master, path = make_pty_pair()
    link = SerialLink(path, 115200, name="test")
    big = bytes(range(256)) * 256          # 64 KiB: more than the pty takes in one write
    got = {}
    reader = threading.Thread(target=lambda: got.setdefault("b", _drain(master, len(big), 30.0, 0.001)))
    reader.start()
    try:
        # WHEN it is written in one call
        ok = link.write(big)
        reader.join(timeout=35.0)
        # THEN the call succeeds and every byte arrives, in order
        assert ok
        assert got.get("b") == big
    finally:
        link.close()
        os.close(master)


def test_reads_return_what_the_device_sent():
    master, path = make_pty_pair()
    link = SerialLink(path, 115200, name="test", read_timeout_s=0.05)
    try:
        assert link.ensure_open()
        # GIVEN nothing sent: a read times out empty
        assert link.read_some() == b""
        # WHEN the device sends a frame
        os.write(master, b"\xaa\x55frame")
        data = b""
        deadline = time.monotonic() + 5.0
        while len(data) < 7 and time.monotonic() < deadline:
            data += link.read_some()
        # THEN the read returns it
        assert data == b"\xaa\x55frame"
    finally:
        link.close()
        os.close(master)


def test_a_missing_device_is_reported_by_name_and_writes_fail_cleanly(tmp_path):
    missing = str(tmp_path / "ttyUSB-missing")
    link = SerialLink(missing, 115200, name="gimbal", reopen_interval_s=0.05)
    # WHEN writing to and reading from a device that does not exist
    assert link.write(b"E0.000000\n") is False
    assert link.read_some() == b""
    # THEN the error names the port and says it retries
    assert "gimbal" in link.last_error and missing in link.last_error
    assert "retrying" in link.last_error
    assert not link.is_open
