"""The tracking benchmark (`tracker bench tracking`): pointing accuracy against
truth on the scenario suite, ours vs the original ground station.

    configs.py   the configurations (ours = the defaults; the original, pinned;
                 the gimbal floor) and the original's flat earth
    composer.py  the fast path: the real cores composed in simulated time
    scoring.py   boresight vs truth, in-FOV, lag, command smoothness, GPS floor
    suite.py     scenarios x seeds x configurations x fits, worker processes
    cache.py     results cached under out/bench-cache/tracking/ by a code+config hash
    report.py    tables, target checks, plots
    real.py      the real path: `tracker sim` scored from its flight log
    cli.py       the command

Method and results: docs/tracking-benchmark.md.
"""
