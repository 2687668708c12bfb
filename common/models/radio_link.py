"""XBee 802.15.4 radio link model (transparent serial), pure core.

`RadioLink.transmit(t_send_s, frame_bytes)` says what reaches the ground
radio's serial output for one frame handed to the airborne radio at
t_send_s: a list of 0, 1 or 2 deliveries `(t_arrive_s, bytes)`, sorted by
arrival time, possibly with flipped bits. Model:

- latency: a base that wanders (Ornstein-Uhlenbeck, correlation
  `latency_tau_s`) within [latency_min_s, latency_max_s] (7-12 ms), plus a
  per-frame uniform jitter of +-`jitter_s` (3 ms), plus a per-frame uniform
  extra delay in [0, `extra_jitter_s`] (a congested link), never below the
  frame's own wire time at `baud`;
- loss: Gilbert-Elliott two-state chain in *time* (so bursts last the same
  whatever the frame rate): a Good state losing each frame with
  probability `loss_good` and a Bad (burst) state losing with `loss_bad`;
  the chain spends a long-run fraction `bad_fraction` of the time in Bad,
  with mean burst length `bad_mean_s` (exponential sojourns). Mean loss
  rate (`mean_loss_rate`) = (1 - f) loss_good + f loss_bad;
- duplicates (`duplicate_prob`): a MAC retry after a lost ACK delivers the
  frame a second time, `duplicate_delay_s` x U(0.1, 1) later;
- late frames (`late_prob`): an extra U(late_min_s, late_max_s) delay, so
  the frame arrives after later ones (reordered);
- corruption (`corrupt_prob`, per delivery): 1..`corrupt_max_bits` bit
  flips at uniform random positions.

Each of these draws from its own named stream ("link.latency",
"link.jitter", "link.loss", "link.burst", "link.dup", "link.late",
"link.corrupt") a fixed number of values per call (the burst chain: per
state change), so the result is deterministic given the seed and the
sequence of calls, and the link never touches the GPS model's streams.

`t_arrive_s` is when the frame's first byte leaves the ground radio; the
real-time shell writes deliveries in arrival order, paced by
`SerialPacer` / `wire_time_s` (a pty does not pace itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.models import rng_stream

BITS_PER_BYTE_8N1 = 10


def wire_time_s(n_bytes: int, baud: int = 230400, bits_per_byte: int = BITS_PER_BYTE_8N1) -> float:
    """Time n_bytes take on a UART at `baud` (8N1: 10 bits per byte)."""
    if baud <= 0:
        raise ValueError(f"baud={baud!r}: must be > 0")
    return n_bytes * bits_per_byte / baud


@dataclass
class SerialPacer:
    """Schedules writes on one serial line so they never outrun the baud rate.

    `schedule(t_ready_s, n_bytes)` -> (t_start_s, t_end_s): the write starts
    when the bytes are ready and the line is free, and occupies the line for
    wire_time_s(n_bytes)."""

    baud: int = 230400
    busy_until_s: float = -math.inf

    def schedule(self, t_ready_s: float, n_bytes: int) -> tuple[float, float]:
        start = max(t_ready_s, self.busy_until_s)
        self.busy_until_s = start + wire_time_s(n_bytes, self.baud)
        return start, self.busy_until_s


def earliest_event_s(next_send_s: float, arrivals: list) -> float:
    """When a simulated source next has something to do: its next scheduled
    transmission (inf when there is none) or the earliest delivery waiting
    in its arrival heap (a heapq of tuples whose first item is the arrival
    time, s), whichever comes first."""
    return float(min(next_send_s, arrivals[0][0]) if arrivals else next_send_s)


def _prob(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
        raise ValueError(f"{name}={v!r}: allowed 0..1")


def _nonneg(name, v, hi=60.0):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0.0 <= v <= hi:
        raise ValueError(f"{name}={v!r}: allowed 0..{hi} s")


@dataclass(frozen=True)
class LinkConfig:
    """Radio link parameters (see the module docstring). Times in seconds."""

    baud: int = 230400
    latency_min_s: float = 0.007
    latency_max_s: float = 0.012
    latency_tau_s: float = 5.0
    jitter_s: float = 0.003
    extra_jitter_s: float = 0.0
    loss_good: float = 0.005
    loss_bad: float = 0.0
    bad_fraction: float = 0.0
    bad_mean_s: float = 0.5
    duplicate_prob: float = 0.001
    duplicate_delay_s: float = 0.02
    late_prob: float = 0.0
    late_min_s: float = 0.05
    late_max_s: float = 0.3
    corrupt_prob: float = 0.0005
    corrupt_max_bits: int = 3
    seed: int | None = None

    def __post_init__(self):
        if not isinstance(self.baud, int) or not 1200 <= self.baud <= 4_000_000:
            raise ValueError(f"baud={self.baud!r}: allowed integer 1200..4000000")
        _nonneg("latency_min_s", self.latency_min_s, 5.0)
        _nonneg("latency_max_s", self.latency_max_s, 5.0)
        if self.latency_max_s < self.latency_min_s:
            raise ValueError(
                f"latency_max_s={self.latency_max_s!r}: must be >= latency_min_s={self.latency_min_s!r}"
            )
        if not isinstance(self.latency_tau_s, (int, float)) or not 0.01 <= self.latency_tau_s <= 3600:
            raise ValueError(f"latency_tau_s={self.latency_tau_s!r}: allowed 0.01..3600 s")
        _nonneg("jitter_s", self.jitter_s, 1.0)
        _nonneg("extra_jitter_s", self.extra_jitter_s, 10.0)
        for k in ("loss_good", "loss_bad", "duplicate_prob", "late_prob", "corrupt_prob"):
            _prob(k, getattr(self, k))
        if isinstance(self.bad_fraction, bool) or not isinstance(self.bad_fraction, (int, float)) \
                or not 0.0 <= self.bad_fraction < 1.0:
            raise ValueError(f"bad_fraction={self.bad_fraction!r}: allowed 0 <= f < 1")
        if not isinstance(self.bad_mean_s, (int, float)) or not 0.001 <= self.bad_mean_s <= 600:
            raise ValueError(f"bad_mean_s={self.bad_mean_s!r}: allowed 0.001..600 s")
        _nonneg("duplicate_delay_s", self.duplicate_delay_s, 10.0)
        _nonneg("late_min_s", self.late_min_s, 60.0)
        _nonneg("late_max_s", self.late_max_s, 60.0)
        if self.late_max_s < self.late_min_s:
            raise ValueError(f"late_max_s={self.late_max_s!r}: must be >= late_min_s={self.late_min_s!r}")
        if not isinstance(self.corrupt_max_bits, int) or not 1 <= self.corrupt_max_bits <= 64:
            raise ValueError(f"corrupt_max_bits={self.corrupt_max_bits!r}: allowed integer 1..64")
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"seed={self.seed!r}: must be an integer >= 0 (or absent)")

    @property
    def mean_loss_rate(self) -> float:
        """Long-run fraction of frames lost."""
        f = self.bad_fraction
        return (1.0 - f) * self.loss_good + f * self.loss_bad

    @property
    def good_mean_s(self) -> float:
        """Mean time between bursts (inf when bad_fraction is 0)."""
        f = self.bad_fraction
        return math.inf if f == 0 else self.bad_mean_s * (1.0 - f) / f


@dataclass
class LinkStats:
    sent: int = 0
    lost: int = 0
    delivered: int = 0
    duplicated: int = 0
    late: int = 0
    corrupted: int = 0


class RadioLink:
    """The link, stepped by `transmit` calls in non-decreasing t_send_s."""

    def __init__(self, config: LinkConfig | None = None, seed: int = 0):
        self.cfg = config or LinkConfig()
        self.seed = self.cfg.seed if self.cfg.seed is not None else seed
        self._rng = {n: rng_stream(self.seed, f"link.{n}")
                     for n in ("latency", "jitter", "loss", "burst", "dup", "late", "corrupt")}
        c = self.cfg
        self._lat_mean = 0.5 * (c.latency_min_s + c.latency_max_s)
        self._lat_sigma = (c.latency_max_s - c.latency_min_s) / 4.0
        self._lat = self._lat_mean + self._lat_sigma * float(self._rng["latency"].standard_normal())
        self._t_last: float | None = None
        # burst chain: start in its stationary distribution
        self._bad = bool(self._rng["burst"].random() < c.bad_fraction)
        self._t_switch: float | None = None
        self.stats = LinkStats()

    @property
    def in_burst(self) -> bool:
        return self._bad

    def _advance_chain(self, t: float) -> None:
        c = self.cfg
        if c.bad_fraction == 0.0:
            self._bad = False
            return
        r = self._rng["burst"]
        if self._t_switch is None:
            mean = c.bad_mean_s if self._bad else c.good_mean_s
            self._t_switch = t + float(r.exponential(mean))
        while t >= self._t_switch:
            self._bad = not self._bad
            mean = c.bad_mean_s if self._bad else c.good_mean_s
            self._t_switch += float(r.exponential(mean))

    def _latency(self, t: float, n_bytes: int) -> float:
        c = self.cfg
        r = self._rng
        z = float(r["latency"].standard_normal())
        if self._t_last is not None:
            a = math.exp(-(t - self._t_last) / c.latency_tau_s)
            self._lat = self._lat_mean + (self._lat - self._lat_mean) * a + \
                self._lat_sigma * math.sqrt(max(0.0, 1.0 - a * a)) * z
        base = min(c.latency_max_s, max(c.latency_min_s, self._lat))
        j1, j2 = r["jitter"].random(2)
        lat = base + c.jitter_s * (2.0 * j1 - 1.0) + c.extra_jitter_s * j2
        return max(lat, wire_time_s(n_bytes, c.baud))

    def _corrupt(self, data: bytes, u) -> tuple[bytes, bool]:
        c = self.cfg
        if u[0] >= c.corrupt_prob or not data:
            return data, False
        nbits = 1 + int(u[1] * c.corrupt_max_bits)
        b = bytearray(data)
        for i in range(nbits):
            pos = int(u[2 + i] * len(b) * 8)
            b[pos // 8] ^= 1 << (pos % 8)
        return bytes(b), True

    def transmit(self, t_send_s: float, frame_bytes: bytes) -> list[tuple[float, bytes]]:
        """Deliveries (t_arrive_s, bytes) of one frame sent at t_send_s, by arrival time."""
        if self._t_last is not None and t_send_s < self._t_last:
            raise ValueError(f"t_send_s={t_send_s!r}: before the previous transmit at {self._t_last!r}")
        c, r = self.cfg, self._rng
        data = bytes(frame_bytes)
        self._advance_chain(t_send_s)
        lat = self._latency(t_send_s, len(data))
        self._t_last = t_send_s
        u_loss = float(r["loss"].random())
        u_dup = r["dup"].random(2)
        u_late = r["late"].random(2)
        u_cor = r["corrupt"].random((2, 2 + c.corrupt_max_bits))
        self.stats.sent += 1
        if u_loss < (c.loss_bad if self._bad else c.loss_good):
            self.stats.lost += 1
            return []
        t1 = t_send_s + lat
        if u_late[0] < c.late_prob:
            t1 += c.late_min_s + (c.late_max_s - c.late_min_s) * float(u_late[1])
            self.stats.late += 1
        out = []
        d1, bad1 = self._corrupt(data, u_cor[0])
        out.append((t1, d1))
        self.stats.corrupted += bad1
        if u_dup[0] < c.duplicate_prob:
            d2, bad2 = self._corrupt(data, u_cor[1])
            out.append((t1 + c.duplicate_delay_s * (0.1 + 0.9 * float(u_dup[1])), d2))
            self.stats.duplicated += 1
            self.stats.corrupted += bad2
        self.stats.delivered += len(out)
        return out
