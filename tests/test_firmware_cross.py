"""The firmware core on the Teensy 4.x instruction set (Cortex-M7, FPv5-D16).

`make -C firmware cross` builds firmware/lib, the unit tests, the vector
harness and both sketches for the M7; they run under QEMU's mps2-an500
board (firmware/cross/: start-up code, linker script) with semihosting:

- the C++ unit tests print the host runner's "N passed, N failed";
- a vector file written here goes through the harness (tests/vector_harness.cpp)
  on the host and on the M7: beacon frames, feedback frames, command lines,
  fault-machine traces, a gimbal-core run and a beacon-core run come out
  byte for byte the same on both, and equal to the Python codecs and the
  simulator's fault model where Python has a twin;
- the sketches (against the stubs) write the same bytes on the M7 as on the host.

Needs the ARM toolchain and QEMU (scripts/setup.sh installs them). Without
them the tests skip with the reason, unless TFW_REQUIRE_CROSS=1 (set by
scripts/run-tests.sh, so CI fails loudly instead).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.codec import beacon, gimbal_link as gl
from common.models.fault_machine import FaultMachine
from tests.test_firmware_host import fault_trace

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware"
BUILD = FW / "build"
XBUILD = BUILD / "cross"
TOOLS = ("arm-none-eabi-g++", "qemu-system-arm", "make", "g++")
APT = ("gcc-arm-none-eabi libnewlib-arm-none-eabi libstdc++-arm-none-eabi-newlib qemu-system-arm")


@pytest.fixture(scope="session")
def cross():
    """Build the host and the Cortex-M7 targets (make all cross)."""
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        msg = (f"{', '.join(missing)} not found: the cross tests need the ARM toolchain and QEMU "
               f"(scripts/setup.sh installs them; Debian: apt-get install {APT})")
        if os.environ.get("TFW_REQUIRE_CROSS") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    r = subprocess.run(["make", "-C", str(FW), "-j2", "all", "cross"], capture_output=True,
                       text=True, timeout=900)
    if r.returncode != 0:
        pytest.fail(f"firmware cross build failed (make -C firmware all cross):\n"
                    f"{r.stdout[-3000:]}\n{r.stderr[-6000:]}")
    return XBUILD


def run_m7(elf: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    """Run an mps2-an500 image under QEMU; args reach main() through semihosting."""
    for a in args:
        assert " " not in a and "," not in a, f"semihosting argument {a!r}"
    sh = ",".join(["enable=on", "target=native", f"arg={elf.name}"] + [f"arg={a}" for a in args])
    cmd = ["qemu-system-arm", "-M", "mps2-an500", "-cpu", "cortex-m7", "-nographic",
           "-monitor", "none", "-serial", "none", "-semihosting-config", sh, "-kernel", str(elf)]
    return subprocess.run(cmd, capture_output=True, timeout=timeout, stdin=subprocess.DEVNULL)


def test_unit_tests_pass_on_the_m7_with_the_host_counts(cross):
    host = subprocess.run([str(BUILD / "test_runner")], capture_output=True, text=True, timeout=120)
    m7 = run_m7(cross / "test_runner.elf")
    out = m7.stdout.decode()
    assert m7.returncode == 0, out + m7.stderr.decode()
    last = out.strip().splitlines()[-1]
    assert last == host.stdout.strip().splitlines()[-1]
    assert last.endswith(" passed, 0 failed") and int(last.split()[0]) > 100


def test_a_failing_check_fails_the_m7_run(cross, tmp_path):
    """The exit status crosses semihosting: a harness error makes QEMU exit non-zero."""
    bad = tmp_path / "bad.txt"
    bad.write_text("b1 1 2 3 4 5 6 7 8 9 10 11 52 1\nzz 1\nf1 100 3f800000\n")
    r = run_m7(cross / "vector_harness.elf", str(bad))
    lines = r.stdout.decode().splitlines()
    assert r.returncode == 1 and lines[-1] == "end 2"
    assert lines[0].startswith("b1 aa55") and "unknown or out-of-order vector tag 'zz'" in lines[1]
    assert "vector 'f1' has too few fields" in lines[3]


# -- the shared vectors --------------------------------------------------------------

def f32x(x: float) -> str:
    return "%08x" % struct.unpack("<I", struct.pack("<f", x))[0]


def f64x(x: float) -> str:
    return "%016x" % struct.unpack("<Q", struct.pack("<d", x))[0]


def f32_of(bits: int) -> float:
    return struct.unpack("<f", struct.pack("<I", bits))[0]


SPECIAL_F32 = [0.0, -0.0, math.inf, -math.inf, math.nan, f32_of(1), f32_of(0x80000001),
               f32_of(0x7F7FFFFF), f32_of(0x00800000), 1.0e-40, 3.4e38, -1.5, 0.1]


class Vectors:
    """The vector file and what Python expects for each vector line."""

    def __init__(self, seed: int = 25):
        self.rng = np.random.default_rng(seed)
        self.lines: list[str] = []
        self.expect: dict[int, str] = {}  # output line index -> exact expected text
        self.outputs = 0

    def add(self, line: str, expect: str | None = None, outputs: int = 1) -> None:
        self.lines.append(line)
        if expect is not None:
            self.expect[self.outputs] = expect
        self.outputs += outputs

    def ri(self, lo: int, hi: int) -> int:
        return int(self.rng.integers(lo, hi, endpoint=True))


def beacon_vectors(v: Vectors, n: int) -> None:
    for k in range(n):
        f = dict(frame_id=v.ri(0, 65535), timestamp_ms=v.ri(0, 2**32 - 1),
                 lat=v.ri(-900000000, 900000000), lon=v.ri(-1800000000, 1800000000),
                 alt=v.ri(-32767, 32767), vel=[v.ri(-32768, 32767) for _ in range(3)],
                 q=[v.ri(-32767, 32767) for _ in range(3)], fix=v.ri(0, 15), hdop2=v.ri(0, 15),
                 fresh=v.ri(0, 1))
        py = beacon.encode_v1(
            frame_id=f["frame_id"], timestamp_ms=f["timestamp_ms"], lat_deg=f["lat"] / 1e7,
            lon_deg=f["lon"] / 1e7, alt_msl_m=f["alt"] / 100,
            vel_ned_mps=tuple(x / 100 for x in f["vel"]), quat_xyz=tuple(x / 32767 for x in f["q"]),
            fix_type=f["fix"], hdop=f["hdop2"] / 2, gps_fresh=bool(f["fresh"]))
        fields = [f["frame_id"], f["timestamp_ms"], f["lat"], f["lon"], f["alt"], *f["vel"], *f["q"],
                  (f["fix"] << 4) | f["hdop2"], f["fresh"]]
        v.add("b1 " + " ".join(map(str, fields)), "b1 " + py.hex())
    for k in range(n):
        f = dict(beacon_id=v.ri(0, 65535), frame_id=v.ri(0, 65535), ts=v.ri(0, 2**32 - 1),
                 itow=v.ri(0, 604799999), lat=v.ri(-900000000, 900000000),
                 lon=v.ri(-1800000000, 1800000000), hae=v.ri(-500000, 9000000),
                 msl=v.ri(-500000, 9000000), vel=[v.ri(-32768, 32767) for _ in range(3)],
                 acc=[v.ri(0, 65535) for _ in range(3)], q=[v.ri(-32767, 32767) for _ in range(3)],
                 fix=v.ri(0, 5), flags=v.ri(0, 3), hdop10=v.ri(0, 255), nsv=v.ri(0, 255))
        py = beacon.encode_v2(
            beacon_id=f["beacon_id"], frame_id=f["frame_id"], timestamp_ms=f["ts"], itow_ms=f["itow"],
            lat_deg=f["lat"] / 1e7, lon_deg=f["lon"] / 1e7, alt_hae_m=f["hae"] / 1000,
            alt_msl_m=f["msl"] / 1000, vel_ned_mps=tuple(x / 100 for x in f["vel"]),
            h_acc_m=f["acc"][0] / 1000, v_acc_m=f["acc"][1] / 1000, s_acc_mps=f["acc"][2] / 1000,
            quat_xyz=tuple(x / 32767 for x in f["q"]), fix_type=f["fix"],
            gnss_fix_ok=bool(f["flags"] & 1), gps_fresh=bool(f["flags"] & 2), hdop=f["hdop10"] / 10,
            num_sv=f["nsv"])
        fields = [f["beacon_id"], f["frame_id"], f["ts"], f["itow"], f["lat"], f["lon"], f["hae"],
                  f["msl"], *f["vel"], *f["acc"], *f["q"], f["fix"], f["flags"], f["hdop10"], f["nsv"]]
        v.add("b2 " + " ".join(map(str, fields)), "b2 " + py.hex())


def pvt_fields(v: Vectors, **kw) -> list[int]:
    p = dict(itow=v.ri(0, 604799999), lat=v.ri(-900000000, 900000000),
             lon=v.ri(-1800000000, 1800000000), hae=v.ri(-600000, 9000000),
             msl=v.ri(-600000, 9000000), vn=v.ri(-400000, 400000), ve=v.ri(-400000, 400000),
             vd=v.ri(-400000, 400000), hacc=v.ri(0, 200000), vacc=v.ri(0, 200000),
             sacc=v.ri(0, 100000), fix=v.ri(0, 5), ok=v.ri(0, 1), nsv=v.ri(0, 40),
             hdop100=v.ri(0, 3000) if v.ri(0, 1) else 0)
    p.update(kw)
    return list(p.values())


def make_frame_vectors(v: Vectors, n: int) -> list[tuple[int, list[float]]]:
    """NAV-PVT + quaternion -> frame: rounding, clamping and the quaternion's
    normalisation (sqrt, division) in double on both ISAs."""
    made = []
    for k in range(n):
        version = 1 + (k % 2)
        if k < len(SPECIAL_F32):
            q = [SPECIAL_F32[k], 0.5, -0.5, 0.25]
        else:
            q = [float(np.float32(x)) for x in v.rng.normal(0, 1, 4)]
        fields = [version, v.ri(0, 65535), v.ri(0, 65535), v.ri(0, 2**32 - 1), *pvt_fields(v)]
        v.add("bm " + " ".join(map(str, fields)) + " " + " ".join(f32x(x) for x in q)
              + f" {v.ri(0, 1)}")
        made.append((version, q))
    return made


def feedback_vectors(v: Vectors, n: int) -> None:
    def f32s(m):
        out = []
        for _ in range(m):
            if v.ri(0, 5) == 0:
                out.append(SPECIAL_F32[v.ri(0, len(SPECIAL_F32) - 1)])
            else:
                out.append(float(np.float32(v.rng.normal(0, 10))))
        return out

    for _ in range(n):
        ts = v.ri(0, 2**32 - 1)
        x = f32s(4)
        v.add(f"f1 {ts} " + " ".join(f32x(a) for a in x),
              "f1 " + gl.encode_feedback_v1(ts, *x).hex())
    names = ("el_rad", "az_rad", "el_vel_rad_s", "az_vel_rad_s", "vq_el_v", "vq_az_v",
             "el_target_rad", "az_target_rad")
    ints = ("el_state", "az_state", "el_halt_reason", "az_halt_reason", "el_runaways", "az_runaways",
            "el_spikes", "az_spikes", "cmd_ok", "cmd_rejected", "flags")
    for _ in range(n):
        seq, ts = v.ri(0, 65535), v.ri(0, 2**32 - 1)
        fl = f32s(8)
        iv = [v.ri(0, 3), v.ri(0, 3), v.ri(0, 4), v.ri(0, 4), v.ri(0, 255), v.ri(0, 255),
              v.ri(0, 65535), v.ri(0, 65535), v.ri(0, 65535), v.ri(0, 65535), v.ri(0, 7)]
        py = gl.encode_feedback_v2(seq=seq, timestamp_us=ts, **dict(zip(names, fl)),
                                   **dict(zip(ints, iv)))
        v.add(f"f2 {seq} {ts} " + " ".join(f32x(a) for a in fl) + " " + " ".join(map(str, iv)),
              "f2 " + py.hex())


def command_vectors(v: Vectors, n: int) -> None:
    lines = [b"E1.5", b"A-.25\r", b"", b"\r", b"Q1", b"e1", b"Enan", b"Einf", b"E1e2", b"E1.0\x00",
             b"E 1", b"E", b"E1234567890123456", b"E100.0000001", b"E" + b"1" * 32,
             b"A-99.999999", b"E-1.23456789012345", b"A+.5", b"E7."]
    for _ in range(n):
        kind = v.ri(0, 2)
        if kind == 0:
            lines.append(gl.format_command("EA"[v.ri(0, 1)], float(v.rng.uniform(-100, 100)))[:-1])
        elif kind == 1:  # digits, signs, dots: the number grammar's edges
            body = bytes(v.rng.choice(list(b"0123456789.-+"), v.ri(0, 18)))
            lines.append(b"EA"[v.ri(0, 1):][:1] + body)
        else:
            raw = bytes(v.rng.integers(0, 256, v.ri(0, 40), dtype=np.uint8))
            lines.append(raw.replace(b"\n", b""))
    for line in lines:
        res, cmd = gl.parse_command_line(line)
        if res == gl.LineResult.OK:
            want = f"cl {int(res)} {'EA'.index(cmd.axis)} {f64x(cmd.angle_rad)}"
        else:
            want = f"cl {int(res)} 0 {f64x(0.0)}"
        v.add(f"cl {line.hex() or '-'}", want)


def fault_vectors(v: Vectors, seed: int, seconds: float, mode: str):
    t_s, vel, ang, vq = fault_trace(seed, seconds, rate_hz=1000.0)
    t_us = np.round(t_s * 1e6).astype(np.int64)
    v.add(f"fr {0 if mode == 'board_halt' else 1}", outputs=0)
    for i in range(len(t_s)):
        v.lines.append(f"ft {t_us[i]} {f32x(vel[0, i])} {f32x(ang[0, i])} {f32x(vq[0, i])} "
                       f"{f32x(vel[1, i])} {f32x(ang[1, i])} {f32x(vq[1, i])}")
    py = FaultMachine(mode).run(t_s, vel[0].astype(float), ang[0].astype(float),
                                vel[1].astype(float), ang[1].astype(float), vq[0].astype(float),
                                vq[1].astype(float))
    v.lines.append("fe")
    return py, len(t_s)


def gimbal_run_vectors(v: Vectors, seconds: float, version: int):
    """Open-loop measurements (a sweep with a resonance, a spike, a burst of
    non-finite readings) through the whole gimbal core: notches in double,
    PID and slew in float, fault lines and feedback frames."""
    v.lines.append(f"gr {version} 1")
    ground = gl.format_command("E", 0.4) + gl.format_command("A", -0.3) + b"Egarbage\nA1e5\n"
    v.lines.append("gx " + ground.hex())
    n = int(seconds * 2000)
    t = np.arange(n) / 2000.0
    el = (0.3 * np.sin(2 * np.pi * 0.5 * t) + 0.01 * np.sin(2 * np.pi * 4.85 * t)).astype(np.float32)
    az = (-0.2 * t + 0.005 * np.sin(2 * np.pi * 7 * t)).astype(np.float32)
    el_v = np.gradient(el.astype(float), t).astype(np.float32)
    az_v = np.gradient(az.astype(float), t).astype(np.float32)
    az_v[int(0.5 * 2000)] = 55.0
    el[int(1.2 * 2000):int(1.2 * 2000) + 15] = np.nan
    for i in range(n):
        if i == n // 2:
            v.lines.append("gx " + gl.format_command("E", -0.1).hex())
        v.lines.append(f"gt {1_000_000 + 500 * i} {f32x(el[i])} {f32x(el_v[i])} {f32x(az[i])} "
                       f"{f32x(az_v[i])}")
    v.lines.append("ge")
    return n


def beacon_run_vectors(v: Vectors, seconds: float, version: int):
    """The airborne core: NAV-PVT at 10 Hz, the barometer, IMU at 112 Hz
    (a level turn): the EKF in double (geodesy: sin, cos, atan2, pow)."""
    v.lines.append(f"br {version} 7 {0 if version == 2 else 100}")
    n = int(seconds * 112)
    fixes = 0
    for k in range(n):
        t = k / 112
        if k % 11 == 0:
            fixes += 1
            lat = 473977420 + int(200 * math.sin(t / 5))
            lon = 85455940 + int(300 * math.cos(t / 5))
            v.lines.append("bg " + " ".join(map(str, [
                345600000 + 100 * fixes, lat, lon, 540000 + int(1000 * t), 492600 + int(1000 * t),
                int(1500 * math.cos(t / 5)), int(-1500 * math.sin(t / 5)), -1000, 1500, 2500, 100,
                3, 1, 14, 0])))
        if k % 11 == 5:
            v.lines.append(f"bp {f64x(95000.0 - 11.0 * t)}")
        yaw = t / 5
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        f = [0.3 * math.sin(t), 0.2, -9.80665 + 0.05 * math.cos(3 * t)]
        v.lines.append(f"bi {int(t * 1000)} " + " ".join(f32x(x) for x in q + f + [1 / 112]))
    v.lines.append("be")
    return n, fixes


@pytest.fixture(scope="module")
def vector_runs(cross, tmp_path_factory):
    """Write the vector file, run it through the host and the M7 harness."""
    v = Vectors()
    beacon_vectors(v, 150)
    made = make_frame_vectors(v, 150)
    feedback_vectors(v, 150)
    command_vectors(v, 200)
    n_fixed = v.outputs
    faults = [fault_vectors(v, seed, 12.0, mode) for seed, mode in ((4, "isolated"), (5, "board_halt"))]
    gimbal_ticks = gimbal_run_vectors(v, 3.0, 2)
    beacon_imu, beacon_fixes = beacon_run_vectors(v, 4.0, 2)
    path = tmp_path_factory.mktemp("vectors") / "vectors.txt"
    path.write_text("\n".join(v.lines) + "\n")
    host = subprocess.run([str(BUILD / "vector_harness"), str(path)], capture_output=True,
                          text=True, timeout=120)
    assert host.returncode == 0, host.stdout[-2000:] + host.stderr
    m7 = run_m7(cross / "vector_harness.elf", str(path))
    assert m7.returncode == 0, m7.stdout.decode()[-2000:] + m7.stderr.decode()
    m7_lines = m7.stdout.decode().splitlines()
    return dict(v=v, made=made, n_fixed=n_fixed, faults=faults, gimbal_ticks=gimbal_ticks,
                beacon_imu=beacon_imu, beacon_fixes=beacon_fixes,
                host=host.stdout.splitlines(),
                m7=[ln for ln in m7_lines if not ln.startswith("#")],
                m7_stack={ln.split()[2]: int(ln.split()[3]) for ln in m7_lines
                          if ln.startswith("# stack ")})


def test_m7_output_is_byte_identical_to_the_host_build(vector_runs):
    """Every frame, command result, fault line and byte stream; the EKF state
    is compared in the next test."""
    host, m7 = vector_runs["host"], vector_runs["m7"]
    assert host[-1] == "end 0" and m7[-1] == "end 0"
    assert len(m7) == len(host)
    diff = [i for i, (a, b) in enumerate(zip(host, m7)) if a != b and not a.startswith("bx ")]
    assert not diff, f"first difference at output line {diff[0]}:\nhost {host[diff[0]][:300]}\n" \
                     f"m7   {m7[diff[0]][:300]}"


def unhex_f64(words: list[str]) -> list[float]:
    return [struct.unpack("<d", struct.pack("<Q", int(h, 16)))[0] for h in words]


def test_ekf_state_agrees_to_rounding_between_host_and_m7(vector_runs):
    """The airborne EKF after the beacon run: not bit for bit (newlib's libm
    rounds sin/cos/atan2/pow differently from glibc's in the last bit, and
    the filter carries that along), but to ~1e-10 of the state's size."""
    (h,) = [ln for ln in vector_runs["host"] if ln.startswith("bx ")]
    (m,) = [ln for ln in vector_runs["m7"] if ln.startswith("bx ")]
    xh, xm = np.array(unhex_f64(h.split()[1:])), np.array(unhex_f64(m.split()[1:]))
    assert np.all(np.isfinite(xm))
    assert np.allclose(xm, xh, rtol=1e-10, atol=1e-10), xm - xh


def test_frames_and_commands_equal_the_python_codecs(vector_runs):
    """b1, b2, f1, f2 bytes and command-line results as Python encodes/parses them."""
    v, m7 = vector_runs["v"], vector_runs["m7"]
    assert len(v.expect) > 700
    wrong = [(i, want, m7[i]) for i, want in v.expect.items() if m7[i] != want]
    assert not wrong, f"{len(wrong)} differ, first: {wrong[0]}"


def test_make_frame_quantisation_decodes_in_python(vector_runs):
    m7 = [ln for ln in vector_runs["m7"] if ln.startswith("bm ")]
    assert len(m7) == len(vector_runs["made"])
    for line, (version, q) in zip(m7, vector_runs["made"]):
        dec = beacon.FrameDecoder()
        (fr,) = dec.feed(bytes.fromhex(line.split()[1]))
        assert fr.version == version and dec.crc_errors == 0
        qv = np.array(q, dtype=float)
        if np.all(np.isfinite(qv)) and np.linalg.norm(qv) > 1e-9:
            qn = qv / np.linalg.norm(qv) * (1 if qv[0] >= 0 else -1)
            assert np.allclose(fr.quat_wxyz[1:], qn[1:], atol=1 / 32767 + 1e-6)
        else:  # zero, non-finite or overflowing norms quantise to the identity
            assert fr.quat_wxyz[1:] == (0.0, 0.0, 0.0) or np.allclose(fr.quat_wxyz[1:], 0)


def test_fault_machine_on_the_m7_equals_the_simulator_model(vector_runs):
    out = vector_runs["m7"]
    i = vector_runs["n_fixed"]
    for py, n in vector_runs["faults"]:
        lines, states = [], []
        while not out[i].startswith("fe "):
            tag, rest = out[i].split(" ", 1)
            if tag == "fl":
                k, text = rest.split(" ", 1)
                lines.append((int(k), text))
            else:
                states.append(tuple(int(x) for x in rest.split()))
            i += 1
        assert out[i] == f"fe {n}"
        i += 1
        want_states = [(0, int(py.el_state[0]), int(py.az_state[0]))]
        for k in range(1, n):
            if (py.el_state[k], py.az_state[k]) != (py.el_state[k - 1], py.az_state[k - 1]):
                want_states.append((k, int(py.el_state[k]), int(py.az_state[k])))
        assert states == want_states
        assert lines == py.lines
        kinds = {ln.split(" [")[0] for _, ln in py.lines}
        assert {"SPIKE", "=FAULT DUMP"} <= kinds and len(want_states) > 3


def test_gimbal_core_run_on_the_m7(vector_runs):
    out = vector_runs["m7"]
    (gs,) = [ln for ln in out if ln.startswith("gs ")]
    assert f"ge {vector_runs['gimbal_ticks']}" in out
    stream = bytes.fromhex(gs.split()[1])
    p = gl.FeedbackParser()
    got = p.feed(stream) + p.flush()
    frames = [g for g in got if isinstance(g, gl.Feedback)]
    text = [g.text for g in got if isinstance(g, gl.TextLine)]
    n = vector_runs["gimbal_ticks"] // 10
    # the frames that report a NaN sensor reading are CRC-valid but carry a
    # non-finite angle: the ground parser refuses them whole and counts them
    # (they must never reach the safety gate as a position); every other byte is used
    missing = sorted(set(range(n)) - {f.seq for f in frames})
    assert missing and p.implausible_rejected == len(missing)
    assert p.bytes_discarded == len(missing) * gl.FEEDBACK_V2_LEN
    assert [f.seq for f in frames] == [k for k in range(n) if k not in missing]
    assert text[0] == "SPIKE [A] #1" and "GLITCH [A]: recovered after 2000ms" in text
    assert frames[-1].cmd_ok == 3 and frames[-1].cmd_rejected == 2
    assert abs(frames[-1].el_target_rad + 0.1) < 1e-6
    body = struct.Struct("<BBHIffffffffBBBBBBHHHHB")   # the v2 frame after its sync (docs/wire/gimbal-link.md)
    for k in missing:                                  # the refused frames: NaN reading, not driven on it
        at = stream.index(gl.FEEDBACK_V2_SYNC + bytes([gl.FEEDBACK_V2_LENGTH_FIELD, 2]) + struct.pack("<H", k))
        v = body.unpack_from(stream, at + 2)
        assert math.isnan(v[4]) and not v[22] & 0x01
    # ... and no non-finite reading stays in the loop state afterwards (the
    # notch once kept a NaN for good: every later Vq was NaN while driven).
    assert all(math.isfinite(f.vq_el_v) and math.isfinite(f.vq_az_v) for f in frames)
    after = [f for f in frames if f.seq > missing[-1]]
    assert after and all(f.flags & 0x01 for f in after)


def test_beacon_core_run_on_the_m7(vector_runs):
    out = vector_runs["m7"]
    (bs,) = [ln for ln in out if ln.startswith("bs ")]
    dec = beacon.FrameDecoder()
    frames = dec.feed(bytes.fromhex(bs.split()[1]))
    assert dec.crc_errors == 0 and dec.bytes_discarded == 0
    assert len(frames) == vector_runs["beacon_imu"]
    fresh = [f for f in frames if f.gps_fresh]
    assert len(fresh) == vector_runs["beacon_fixes"]
    assert [f.itow_ms for f in fresh] == [345600000 + 100 * (k + 1) for k in range(len(fresh))]
    (bx,) = [ln for ln in out if ln.startswith("bx ")]
    x = unhex_f64(bx.split()[1:])
    assert all(math.isfinite(a) for a in x) and abs(x[2]) < 50  # the EKF ran and stayed sane


def test_measured_stack_agrees_with_the_static_estimate(vector_runs, cross):
    """The README's worst-case stack (cross/report.py: -fstack-usage frames
    along the call graph, our code only) against the high-water mark painted
    on the M7 stack during the runs (which includes libm and libgcc calls
    and the harness's byte sink): they agree to within the 128-byte
    resolution of the measurement, so the static figure misses no big frame."""
    r = subprocess.run([sys.executable, str(FW / "cross" / "report.py"), str(cross), "--json"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    static = {k.split(": ", 1)[1]: v["bytes"] for k, v in json.loads(r.stdout)["stack"].items()}
    measured = vector_runs["m7_stack"]
    for name in ("GimbalCore::tick", "GimbalCore::on_rx", "BeaconCore::on_imu",
                 "BeaconCore::on_gps", "BeaconCore::on_baro"):
        assert 0 < static[name] and abs(measured[name] - static[name]) <= 160, \
            (name, measured[name], static[name])


# -- the sketches against the stubs: the same bytes on both ISAs -----------------------

@pytest.mark.parametrize("sketch", ["gimbal", "airborne"])
def test_sketch_writes_the_same_bytes_on_the_m7(cross, sketch):
    """setup() and one simulated second of loop() (no ground input: QEMU's
    semihosting stdin is a terminal): USB output (stdout) and the other
    ports (stderr) equal the host build's."""
    env = {k: v for k, v in os.environ.items() if k != "TFW_STUB_STDOUT"}
    host = subprocess.run([str(BUILD / f"sketch_{sketch}"), "1"], capture_output=True,
                          timeout=60, stdin=subprocess.DEVNULL, env=env)
    assert host.returncode == 0, host.stderr[-2000:]
    m7 = run_m7(cross / f"sketch_{sketch}.elf", "1")
    assert m7.returncode == 0, m7.stderr[-2000:]
    assert len(host.stdout) > 100 and len(host.stdout) + len(host.stderr) > 5000
    assert m7.stdout == host.stdout
    assert m7.stderr == host.stderr
