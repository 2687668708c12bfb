"""Simulators' pure model cores, stepped in simulated time (no I/O).

- `scenario`      typed scenario config loaded from TOML (`load_scenario`)
- `trajectory`    analytic ENU trajectories + attitude (body->NED quaternion)
- `gps_error`     GPS error model (Gauss-Markov bias, noise, HDOP, outliers, dropouts)
- `radio_link`    radio link model (latency, jitter, burst loss, duplicates, late, bit flips)
- `gimbal_plant`  per-axis gimbal plant (fast / slow fits), quantised encoder, Vq
- `fault_machine` the gimbal firmware's per-axis three-tier fault state machine
- `camera_zoom`   zoom position <-> field of view, zoom travel time
- `imu`           IMU / barometer traces from truth (for the firmware EKF tests)

Every model takes its randomness from named numpy streams (`rng_stream`),
so one error source never shifts another's draws. See docs/simulators.md.
"""

from __future__ import annotations

import zlib

import numpy as np


def rng_stream(seed: int, name: str) -> np.random.Generator:
    """An independent numpy Generator for one named random source.

    The stream depends only on (seed, name): adding, removing or
    reconfiguring another source never changes this one's draws.
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r}: must be a non-negative integer")
    key = zlib.crc32(name.encode("utf-8"))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(key,))))


__all__ = ["rng_stream"]
