"""Fuzz the byte parsers (prints figures, never passes or fails): per parser,
inputs tried, crashes, hangs, wrong acceptances (frames out of noise,
shifted frames, records not in the file, split-dependent output) and the
slowest input. Every input runs in a child process under a time limit and
a memory cap.

    tracker bench fuzz [--targets beacon,gimbal,...] [--inputs N | --seconds S]
                       [--seed0 N] [--time-limit S] [--mem-cap-mb M] [--show]
    tracker bench fuzz --targets gimbal --seed0 1234 --inputs 1 --show   # one finding again
"""

from __future__ import annotations

import argparse
import os

from bench.fuzz.harness import run_campaign
from bench.fuzz.targets import PARSERS, TARGETS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--targets", default=",".join(PARSERS),
                   help=f"comma-separated, of: {', '.join(PARSERS)} (default: all)")
    p.add_argument("--inputs", type=int, default=20_000, help="inputs per target (default %(default)s)")
    p.add_argument("--seconds", type=float, default=None, help="or: this long per target")
    p.add_argument("--seed0", type=int, default=0, help="first seed (default %(default)s)")
    p.add_argument("--time-limit", type=float, default=2.0, help="per input, s (default %(default)s)")
    p.add_argument("--mem-cap-mb", type=int, default=512,
                   help="address space a child may add to its start-up size (default %(default)s)")
    p.add_argument("--show", action="store_true", help="print every finding (first 50 per target)")


def main(args) -> int:
    names = [t.strip() for t in args.targets.split(",") if t.strip()]
    bad = [t for t in names if t not in TARGETS]
    if bad:
        print(f"--targets: unknown {', '.join(bad)}; known: {', '.join(PARSERS)}")
        return 2
    print(f"fuzz: seeds from {args.seed0}, "
          + (f"{args.seconds:g} s" if args.seconds else f"{args.inputs:,d} inputs")
          + f" per target, {args.time_limit:g} s and +{args.mem_cap_mb} MiB per input, "
          f"{os.cpu_count()} CPUs shared with whatever else runs")
    print(f"{'target':15s} {'inputs':>8s} {'MB':>7s} {'crashes':>7s} {'hangs':>6s} {'wrong':>6s} "
          f"{'inputs/s':>8s}  slowest input (CPU)")
    total = 0
    for name in names:
        rep = run_campaign(name, None if args.seconds else args.inputs, seed0=args.seed0,
                           seconds=args.seconds, time_limit_s=args.time_limit,
                           mem_cap_mb=args.mem_cap_mb)
        rate = rep.inputs / rep.wall_s if rep.wall_s > 0 else 0.0
        print(f"{name:15s} {rep.inputs:8d} {rep.bytes / 1e6:7.1f} {rep.crashes:7d} {rep.hangs:6d} "
              f"{rep.wrong:6d} {rate:8.0f}  {rep.slowest_s * 1e3:.1f} ms (seed {rep.slowest_seed}, "
              f"{rep.slowest_size} B)", flush=True)
        total += rep.crashes + rep.hangs + rep.wrong
        if args.show or (rep.findings and len(names) == 1):
            for f in rep.findings:
                print(f"    {f.kind:5s} seed {f.seed}: {f.detail}")
        elif rep.findings:
            f = rep.findings[0]
            print(f"    first: {f.kind} seed {f.seed}: {f.detail[:160]}")
    print(f"findings in all: {total}" + ("" if not total else
                                       "  (rerun one: --targets T --seed0 SEED --inputs 1 --show)"))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
