"""Gimbal feedback parser on hostile streams (issue #26): v1 frames carry no
CRC, so plausibility and framing are all there is. Written from the issue:
an inserted byte must not yield a frame with shifted fields (however the
bytes arrive), a first frame whose timestamp's low byte is 0x0A is
a frame and not a text line "F", v2 frames with NaN or infinite values are
refused, and the output does not depend on how the bytes were split."""

from __future__ import annotations

import math
import random
import struct

import pytest

from common.codec.gimbal_link import (
    Feedback, FeedbackParser, TextLine, encode_feedback_v1, encode_feedback_v2)


def v1_frames(n, ts0=1_000_000, step=5000, seed=0):
    rng = random.Random(seed)
    out = []
    for k in range(n):
        out.append(encode_feedback_v1((ts0 + k * step) & 0xFFFFFFFF, rng.uniform(-1, 1),
                                      rng.uniform(-3, 3), rng.uniform(-9, 9), rng.uniform(-9, 9)))
    return out


def key(raw: bytes) -> tuple:
    return struct.unpack("<BIffff", raw)[1:]


def decode(data: bytes, sizes=None):
    p = FeedbackParser()
    out = []
    if sizes:
        i = 0
        for k in sizes:
            out += p.feed(data[i:i + k])
            i += k
    else:
        out += p.feed(data)
    out += p.flush()
    return out, p


def fb_key(f: Feedback) -> tuple:
    return (f.timestamp_us, f.el_rad, f.az_rad, f.vq_el_v, f.vq_az_v)


def test_a_byte_inserted_inside_a_frame_never_yields_shifted_fields():
    frames = v1_frames(10)
    sent = {key(f) for f in frames}
    for victim in (0, 4, 9):
        for at in range(1, 21):
            for byte in (0x00, 0x46, 0x0A, 0x7F, 0xAA):
                fr = list(frames)
                fr[victim] = fr[victim][:at] + bytes([byte]) + fr[victim][at:]
                data = b"".join(fr)
                for sizes in (None, [1] * len(data), [21] * (len(data) // 21 + 1)):
                    out, _ = decode(data, sizes)
                    got = [fb_key(x) for x in out if isinstance(x, Feedback)]
                    bad = [g for g in got if g not in sent]
                    assert not bad, (victim, at, hex(byte), sizes and sizes[0], bad[:1])
                    # the frames around the damage are all still there
                    assert len(got) >= len(frames) - 2, (victim, at, hex(byte))


def test_a_first_frame_with_timestamp_low_byte_0x0a_is_a_frame_not_a_text_line():
    for ts0 in (0x0A, 0x1234560A, 0xFFFFFF0A):
        frames = v1_frames(6, ts0=ts0)
        assert frames[0][1] == 0x0A
        for sizes in (None, [1] * 200, [5] * 40):
            out, p = decode(b"".join(frames), sizes)
            assert [fb_key(x) for x in out] == [key(f) for f in frames], (hex(ts0), sizes and sizes[0])
            assert not any(isinstance(x, TextLine) for x in out)
            assert p.text_lines == 0


@pytest.mark.parametrize("field", ["el_rad", "az_rad", "vq_el_v", "vq_az_v"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_v2_frames_with_nan_or_infinite_values_are_refused(field, bad):
    good = dict(timestamp_us=1000, el_rad=0.1, az_rad=0.2, vq_el_v=1.0, vq_az_v=2.0)
    frames = [encode_feedback_v2(**dict(good, timestamp_us=1000 + 5000 * k, seq=k)) for k in range(3)]
    frames[1] = encode_feedback_v2(**dict(good, timestamp_us=6000, seq=1, **{field: bad}))
    out, p = decode(b"".join(frames))
    assert [x.seq for x in out if isinstance(x, Feedback)] == [0, 2]
    assert p.implausible_rejected >= 1


def test_output_does_not_depend_on_how_the_bytes_were_split():
    from bench.fuzz.mutate import mutate, splits
    rng = random.Random(26)
    for trial in range(400):
        frames = v1_frames(rng.randint(1, 12), ts0=rng.randrange(1 << 32), seed=trial)
        parts = []
        for f in frames:
            parts.append(f)
            if rng.random() < 0.15:
                parts.append(b"SPIKE [A] #3\r\n")
        data = mutate(rng, b"".join(parts))
        ref = [repr(x) for x in decode(data)[0]]
        for _ in range(3):
            got = [repr(x) for x in decode(data, splits(rng, len(data)))[0]]
            assert got == ref, trial
