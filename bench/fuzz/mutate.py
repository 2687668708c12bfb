"""The seeded mutator shared by every fuzz target."""

from __future__ import annotations

import random

# byte patterns that start something in one of the protocols: syncs and headers
SYNCS = (b"\xaa\x55", b"\xaa\x56", b"\xaa\x56\xc8", b"\xaa\x47", b"F", b"\r\n", b"\xc1\xe5",
         b"MRSLOG03\x01\x00", b"\x90\x41\xff", b"\x90\x40\xff", b"\xff", b"\x0a")


def mutate(rng: random.Random, data: bytes, n_ops: int | None = None,
           extra_patterns: tuple[bytes, ...] = (), origin: list | None = None) -> bytes:
    """`data` with 1..6 (or n_ops) random edits. With `origin` (a list), it
    is filled with, per output byte, the index in `data` it stands at (-1:
    inserted): edits in place (flips, writes, overwrites, swaps) keep the
    index, so a frame that is still where it was but damaged maps to its
    own consecutive indices, and a shifted one does not."""
    b = bytearray(data)
    src = list(range(len(data)))
    pats = SYNCS + tuple(extra_patterns)
    for _ in range(n_ops if n_ops is not None else rng.randint(1, 6)):
        op = rng.randrange(9)
        n = len(b)
        p = rng.randrange(n + 1)
        if op == 0 and n:                                  # flip one bit
            b[p % n] ^= 1 << rng.randrange(8)
        elif op == 1 and n:                                # write a random byte
            b[p % n] = rng.randrange(256)
        elif op == 2:                                      # insert random bytes
            k = rng.choice((1, 1, 2, 3, 8, 40))
            b[p:p] = rng.randbytes(k)
            src[p:p] = [-1] * k
        elif op == 3 and n:                                # delete a span
            k = rng.choice((1, 1, 2, 5, 21, 34))
            del b[p:p + k]
            del src[p:p + k]
        elif op == 4 and n:                                # duplicate a span
            q = rng.randrange(n)
            k = rng.randint(1, 64)
            b[p:p] = b[q:q + k]
            src[p:p] = src[q:q + k]
        elif op == 5:                                      # a stray sync / header
            pat = rng.choice(pats)
            b[p:p] = pat
            src[p:p] = [-1] * len(pat)
        elif op == 6 and n:                                # truncate
            k = rng.randrange(n)
            del b[k:]
            del src[k:]
        elif op == 7 and n:                                # overwrite with a pattern
            pat = rng.choice(pats)[:n - p]
            b[p:p + len(pat)] = pat
        elif op == 8 and n > 4:                            # swap two spans
            q = rng.randrange(n)
            a, c = sorted((p % n, q))
            k = min(rng.randint(1, 8), c - a, n - c)
            if k > 0:
                b[a:a + k], b[c:c + k] = b[c:c + k], b[a:a + k]
    if origin is not None:
        origin[:] = src
    return bytes(b)


def splits(rng: random.Random, n: int) -> list[int]:
    """Chunk sizes covering n bytes (how a serial port hands them over)."""
    out, left = [], n
    while left > 0:
        k = min(left, rng.choice((1, 2, 3, 7, 16, 21, 34, 56, 64, 200, 4096)))
        out.append(k)
        left -= k
    return out


def feed_in_chunks(feed, data: bytes, sizes: list[int]) -> list:
    out, i = [], 0
    for k in sizes:
        out += feed(data[i:i + k])
        i += k
    return out
