"""Fuzz harness for the byte parsers (issue #26): a seeded mutator per
parser, every input run in a child process under a time limit and a memory
cap, so a hang or a blow-up is reported and cannot take the runner down.

    targets.py   one target per parser: builds an input from a seed (valid
                 traffic, then mutated), runs the parser, and returns its
                 wrong acceptances (frames out of noise, shifted frames,
                 records not in the file, split-dependent output)
    mutate.py    the seeded mutator (bit flips, byte writes, inserts,
                 deletes, duplicated spans, stray sync patterns, truncation)
    worker.py    the child process: runs seeds, reports one line per input
    harness.py   the parent: time limit per input, restarts a child that
                 hung or died, counts crashes / hangs / wrong acceptances
    cli.py       `tracker bench fuzz`: a long run, one table row per parser

A short run of every target is part of the test suite (tests/test_fuzz.py).
Every finding prints its seed: `tracker bench fuzz --target T --seed N
--inputs 1 --show` reproduces it.
"""
