"""Fuzz targets: one per parser. `run(seed)` builds an input from the seed
(valid traffic, then mutated), runs the parser on it and returns (input
size in bytes, wrong acceptances as short descriptions). An exception
escaping `run` is a crash; the harness catches it."""

from __future__ import annotations

import math
import os
import random
import struct
import tempfile
from typing import Callable

from bench.fuzz.mutate import feed_in_chunks, mutate, splits


class Target:
    name = ""
    what = ""

    def run(self, seed: int) -> tuple[int, list[str]]:
        raise NotImplementedError


# ---------------------------------------------------------------- beacon
class BeaconTarget(Target):
    name = "beacon"
    what = "FrameDecoder on mutated v1/v2 telemetry streams, split at random"

    def __init__(self):
        from common.codec import beacon
        self.b = beacon

    def stream(self, rng: random.Random) -> tuple[bytes, set[bytes]]:
        b = self.b
        frames, ts = [], rng.randrange(1 << 31)
        for k in range(rng.randint(1, 14)):
            ts += rng.choice((9, 10, 100))
            lat, lon = rng.uniform(-89, 89), rng.uniform(-179, 179)
            if rng.random() < 0.6:
                f = b.encode_v1(frame_id=k, timestamp_ms=ts, lat_deg=lat, lon_deg=lon,
                                alt_msl_m=rng.uniform(-300, 300), fix_type=rng.choice((0, 3, 4)))
            else:
                f = b.encode_v2(beacon_id=1, frame_id=k, timestamp_ms=ts, itow_ms=rng.randrange(604_800_000),
                                lat_deg=lat, lon_deg=lon, alt_hae_m=500.0, alt_msl_m=450.0)
            frames.append(f)
        parts = []
        for f in frames:
            if rng.random() < 0.3:
                parts.append(rng.randbytes(rng.randint(1, 30)))
            parts.append(f)
        return b"".join(parts), set(frames)

    def run(self, seed):
        rng = random.Random(seed)
        data, originals = self.stream(rng)
        data = mutate(rng, data)
        whole = [f.raw for f in self.b.FrameDecoder().feed(data)]
        d = self.b.FrameDecoder()
        split = [f.raw for f in feed_in_chunks(d.feed, data, splits(rng, len(data)))]
        wrong = [f"frame out of noise / shifted at {data.find(r)}: {r[:6].hex()}.."
                 for r in whole if r not in originals]
        if split != whole:
            wrong.append(f"split-dependent: {len(split)} frames split, {len(whole)} whole")
        return len(data), wrong


# ---------------------------------------------------------------- gimbal feedback
class GimbalTarget(Target):
    name = "gimbal"
    what = "FeedbackParser on mutated v1/v2 feedback streams with text lines, split at random"

    def __init__(self):
        from common.codec import gimbal_link
        self.g = gimbal_link

    def _key(self, f) -> tuple:
        return (f.version, f.timestamp_us, f.el_rad, f.az_rad, f.vq_el_v, f.vq_az_v)

    def stream(self, rng: random.Random) -> tuple[bytes, set[int], set[tuple]]:
        """(bytes, offsets where v1 frames start, v2 frame keys)."""
        g = self.g
        parts, v1_at, v2_keys, ts, pos = [], set(), set(), rng.randrange(1 << 32), 0
        for _ in range(rng.randint(1, 16)):
            ts = (ts + rng.choice((5000, 5000, 4990, 10000))) & 0xFFFFFFFF
            el, az = rng.uniform(-1.5, 1.5), rng.uniform(-6, 6)
            vqe, vqa = rng.uniform(-12, 12), rng.uniform(-12, 12)
            if rng.random() < 0.75:
                raw = g.encode_feedback_v1(ts, el, az, vqe, vqa)
                v1_at.add(pos)
            else:
                raw = g.encode_feedback_v2(timestamp_us=ts, el_rad=el, az_rad=az, vq_el_v=vqe,
                                           vq_az_v=vqa)
                e, a = struct.unpack_from("<ff", raw, 10)        # v2: el, az at 10; Vq at 26
                qe, qa = struct.unpack_from("<ff", raw, 26)
                v2_keys.add((2, ts, e, a, qe, qa))
            parts.append(raw)
            pos += len(raw)
            if rng.random() < 0.15:
                line = rng.choice((b"SPIKE [A] #3\r\n", b"GLITCH [E]: recovered after 2000ms\r\n",
                                   b"=FAULT DUMP [E]: vel\tangle\tVq\r\n"))
                parts.append(line)
                pos += len(line)
        return b"".join(parts), v1_at, v2_keys

    def _decode(self, data: bytes, sizes: list[int] | None):
        p = self.g.FeedbackParser()
        out = feed_in_chunks(p.feed, data, sizes) if sizes else p.feed(data)
        out += p.flush()
        return out

    def run(self, seed):
        g = self.g
        rng = random.Random(seed)
        data, v1_at, v2_keys = self.stream(rng)
        origin: list[int] = []
        data = mutate(rng, data, origin=origin)
        whole = self._decode(data, None)
        split = self._decode(data, splits(rng, len(data)))
        wrong = []
        for x in whole:
            if not isinstance(x, g.Feedback):
                continue
            if x.version == 2:
                if self._key(x) not in v2_keys and repr(self._key(x)) not in map(repr, v2_keys):
                    wrong.append(f"v2 frame not in the stream: ts={x.timestamp_us}")
                continue
            # a v1 frame must be 21 bytes that stand where a frame was sent, in
            # order: damaged in place is possible (no CRC), shifted is not
            ok = False
            k = data.find(x.raw)
            while k >= 0 and not ok:
                ok = _v1_in_place(origin[k:k + 21], v1_at)
                k = data.find(x.raw, k + 1)
            if not ok:
                wrong.append(f"v1 frame not where a frame was sent (shifted/invented): ts={x.timestamp_us} "
                             f"el={x.el_rad:.4g} az={x.az_rad:.4g} vq={x.vq_el_v:.3g}/{x.vq_az_v:.3g}")
        if [repr(x) for x in split] != [repr(x) for x in whole]:
            wrong.append(f"split-dependent: {len(split)} items split, {len(whole)} whole")
        return len(data), wrong


def _v1_in_place(src: list[int], v1_at: set[int]) -> bool:
    """21 bytes that start where a v1 frame was sent, each at its own offset
    within a sent frame, except at most one damaged field (bytes from
    elsewhere inside one 4-byte field: a deletion that realigned right at
    the frame's end, which no parser can tell from damage without a CRC)."""
    if src[0] not in v1_at:
        return False
    # a byte at the right offset of some sent frame is not shifted (a deletion
    # of exactly a frame's length splices two frames: values from the next
    # frame, each at its own offset -- no parser can see that without a CRC)
    off = [m for m in range(21) if src[m] < 0 or (src[m] - m) not in v1_at]
    return not off or (len(off) <= 4 and (off[0] - 1) // 4 == (off[-1] - 1) // 4 and off[0] >= 1)


# ---------------------------------------------------------------- VISCA
class ViscaTarget(Target):
    name = "visca"
    what = "ViscaReplyParser + ViscaClient on mutated camera reply streams"

    REPLIES = ("90 41 FF", "90 42 FF", "90 51 FF", "90 52 FF", "90 50 FF", "90 50 01 02 03 04 FF",
               "90 60 02 FF", "90 60 03 FF", "90 61 04 FF", "90 62 05 FF", "90 61 41 FF",
               "90 38 FF", "88 30 02 FF", "88 01 00 01 FF", "A0 41 FF")

    def __init__(self):
        from common.codec import visca
        self.v = visca

    def run(self, seed):
        v = self.v
        rng = random.Random(seed)
        data = b"".join(bytes.fromhex(rng.choice(self.REPLIES)) for _ in range(rng.randint(1, 30)))
        data = mutate(rng, data)
        whole = list(v.ViscaReplyParser().feed(data))
        p = v.ViscaReplyParser()
        split = feed_in_chunks(p.feed, data, splits(rng, len(data)))
        wrong = []
        if split != whole:
            wrong.append(f"reply parser split-dependent: {len(split)} vs {len(whole)}")
        c = v.ViscaClient(v.ViscaClientParams())
        t = 0.0
        c.queue_init()
        chunks = splits(rng, len(data))
        i = 0
        for k in chunks:
            if rng.random() < 0.5:
                c.set_zoom_target(rng.uniform(-100, 20000))
            t += rng.choice((0.001, 0.01, 0.1, 0.6))
            c.poll(t)
            c.on_bytes(t, data[i:i + k])
            i += k
            st = c.status()
            if not set(st.executing_sockets) <= {1, 2} or c.in_camera() > 2:
                wrong.append(f"client holds sockets {st.executing_sockets}, in camera {c.in_camera()}")
                break
        return len(data), wrong


# ---------------------------------------------------------------- bus messages
class MessagesTarget(Target):
    name = "messages"
    what = "Message.decode and peek_seq on mutated bus payloads of every message type"

    def __init__(self):
        from common import messages as M
        self.M = M
        self.types = sorted(M.MESSAGE_TYPES.values(), key=lambda c: c.__name__)

    def run(self, seed):
        import msgpack
        M = self.M
        rng = random.Random(seed)
        cls = rng.choice(self.types)
        d = cls(seq=rng.choice((0, 1, 200, 70000, 2**40))).to_dict()
        r = rng.random()
        if r < 0.1:
            d["_v"] = rng.choice((True, float(cls.SCHEMA_VERSION), str(cls.SCHEMA_VERSION), None))
        elif r < 0.3 and len(d) > 2:
            k = rng.choice([k for k in d if k != "_v"])
            d[k] = rng.choice((math.nan, math.inf, -1, True, "x", b"\x00", [1.0, 2.0], {"a": 1}, None,
                               2**64 - 1))
        payload = msgpack.packb(d, use_bin_type=True)
        if rng.random() < 0.7:
            payload = mutate(rng, payload)
        wrong = []
        peek = M.peek_seq(payload)
        try:
            msg = cls.decode(payload)
        except M.DecodeError:
            msg = None
        if msg is not None:
            raw = msgpack.unpackb(payload, raw=False, strict_map_key=True)
            if type(raw.get("_v")) is not int:
                wrong.append(f"{cls.__name__} accepted with _v={raw.get('_v')!r}")
            again = cls.decode(msg.encode())
            if repr(again) != repr(msg):
                wrong.append(f"{cls.__name__} accepted a payload that does not round-trip")
            if peek is not None and peek != msg.seq:
                wrong.append(f"peek_seq {peek} != decoded seq {msg.seq}")
        if peek is not None:
            u = msgpack.Unpacker(strict_map_key=False)
            u.feed(payload)
            try:
                u.skip()
                whole = u.tell() == len(payload)
            except Exception:
                whole = False
            if not whole:
                wrong.append(f"peek_seq returned {peek} for a payload that is not one msgpack map")
        return len(payload), wrong


# ---------------------------------------------------------------- flight logs
class LogfileTarget(Target):
    name = "logfile"
    what = "LogReader and read_bulk on mutated MRSLOG03 files (damaged headers, concatenation, hostile runs)"

    def __init__(self):
        from common import logfile as lf
        self.lf = lf
        self.dir = tempfile.mkdtemp(prefix="fuzz_logfile_")
        self.path = os.path.join(self.dir, "f.mrslog")

    def _file(self, rng, topics, t0, n):
        lf = self.lf
        h = lf.LogHeader(site="s", t_start_ns=t0, gps_week=2318, host="h", writer="fuzz",
                         topics=tuple(topics))
        recs = []
        for i in range(n):
            t = rng.choice(topics)
            payload = rng.randbytes(rng.choice((0, 3, 20, 100, 700)))
            recs.append((t.key, t0 + i, payload))
        by_key = {t.key: t.id for t in topics}
        encoded = [lf.encode_record(by_key[k], t, p) for k, t, p in recs]
        return h.encode() + b"".join(encoded), list(zip(recs, encoded))

    def run(self, seed):
        lf = self.lf
        rng = random.Random(seed)
        TE = lf.TopicEntry
        a_topics = [TE(0, "radio/raw", "RawFrame", 1), TE(1, "radio/fix", "BeaconFix", 1)]
        data, recs = self._file(rng, a_topics, 1_718_000_000_000_000_000, rng.randint(0, 40))
        if rng.random() < 0.3:                              # a second file concatenated
            more, recs2 = self._file(rng, [TE(0, "gimbal/feedback", "GimbalFeedback", 1),
                                           TE(5, "zoom/state", "ZoomState", 1)],
                                     1_718_000_100_000_000_000, rng.randint(0, 20))
            data += more
            recs = recs + recs2
        if rng.random() < 0.1:                              # a hostile run of fitting headers
            at = rng.randrange(len(data) + 1)
            run_ = b"".join(struct.pack("<HHqI", lf.SYNC_U16, 1, 0, max(0, len(data) - at - 20))
                            for _ in range(rng.choice((100, 2000, 8000))))
            data = data[:at] + run_ + data[at:]
        data = mutate(rng, data, extra_patterns=(lf.MAGIC,))
        with open(self.path, "wb") as f:
            f.write(data)
        originals = {(k, t, p): enc for (k, t, p), enc in recs}
        by_tp = {(t, p): k for k, t, p in originals}
        wrong = []
        try:
            with lf.LogReader(self.path) as r:
                got = [(r.topic_table(x).get(x.topic_id), x.t_recv_ns, bytes(x.payload),
                        bool(r.headers[x.section].damage)) for x in r]
            nb = len(lf.read_bulk(self.path))
        except lf.LogFormatError:
            return len(data), wrong                         # not an MRSLOG03 file any more
        for e, t, p, damaged in got:
            key = by_tp.get((t, p))
            if key is None:
                wrong.append(f"record not in the file: t={t} {len(p)} B")
            elif e is not None and not damaged and e.key != key \
                    and data.count(originals[(key, t, p)]) == 1:
                # (a damaged header's names may be damaged too; a record the mutator
                # copied into the other file's part is named by that file's table)
                wrong.append(f"record of {key} read under another file's topic {e.key}: t={t}")
        if nb != len(got):
            wrong.append(f"read_bulk {nb} records, LogReader {len(got)}")
        return len(data), wrong


# ---------------------------------------------------------------- harness self-checks
class _SelfTestTarget(Target):
    """Hangs on seeds = 1 (mod 7), blows up memory on seeds = 2 (mod 7),
    raises on 3 (mod 7), a wrong acceptance on 4 (mod 7): what the
    harness must catch without falling over."""
    name = "_selftest"
    what = "harness self-test"

    def run(self, seed):
        k = seed % 7
        if k == 1:
            while True:
                pass
        if k == 2:
            hog = [bytearray(64 << 20) for _ in range(1000)]   # 64 GiB: past any cap
            return len(hog), []
        if k == 3:
            raise KeyError("boom")
        return 0, (["invented"] if k == 4 else [])


TARGETS: dict[str, Callable[[], Target]] = {
    "beacon": BeaconTarget,
    "gimbal": GimbalTarget,
    "visca": ViscaTarget,
    "messages": MessagesTarget,
    "logfile": LogfileTarget,
    "_selftest": _SelfTestTarget,
}
PARSERS = [k for k in TARGETS if not k.startswith("_")]
