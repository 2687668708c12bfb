"""Result cache of the tracking benchmark: JSON under out/bench-cache/tracking/.

One file per (scenario, seed, configuration, gimbal fit), named by a hash of
everything the result depends on: the code (the source of every core the
composer runs and of the composer itself), the scenario (all its fields),
the seed, the fit and the configuration's parameters. Change any of them
and the entry is simply not found; stale entries are never read. Series
for the plots (seed 0) are kept beside them as .npz.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CACHE_DIR = ROOT / "out" / "bench-cache" / "tracking"

# the code a result depends on (relative to the repository root): the numerics;
# not the message containers or the parameter validation, which other work
# touches often without changing a number
CODE_FILES = (
    "bench/tracking/composer.py", "bench/tracking/configs.py", "bench/tracking/scoring.py",
    "common/estimation/ekf.py", "common/estimation/fixes.py",
    "common/pointing/law.py", "common/pointing/mount.py", "common/pointing/safety_gate.py",
    "common/filters.py", "common/zoom.py", "common/radio.py", "common/codec/beacon.py",
    "common/geodesy.py", "common/gpstime.py",
    "common/models/__init__.py", "common/models/scenario.py", "common/models/trajectory.py",
    "common/models/gps_error.py", "common/models/radio_link.py", "common/models/gimbal_plant.py",
    "common/models/camera_zoom.py", "common/estimation/fusion.py", "bench/tracking/optical.py",
    "common/optical/error_model.json",
)
# from the beacon frames only the frame generator the composer runs; from
# the suite module only the runner of one (scenario, seed) (not the tables)
CODE_OBJECTS = (("common.models.beacon_frames", "BeaconSim"), ("bench.tracking.suite", "run_group"))


def code_hash() -> str:
    h = hashlib.sha256()
    for rel in CODE_FILES:
        p = ROOT / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.exists() else b"<missing>")
    import importlib
    import inspect
    for mod, name in CODE_OBJECTS:
        h.update(inspect.getsource(getattr(importlib.import_module(mod), name)).encode())
    return h.hexdigest()[:16]


def _jsonable(x):
    if hasattr(x, "__dataclass_fields__"):
        return asdict(x)
    return str(x)


def entry_key(code: str, scenario, seed: int, config_key: dict, fit: str) -> str:
    blob = json.dumps({"code": code, "scenario": asdict(scenario), "seed": seed,
                       "config": config_key, "fit": fit}, sort_keys=True, default=_jsonable)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def load(key: str) -> dict | None:
    p = CACHE_DIR / f"{key}.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def store(key: str, result: dict, series: dict | None = None) -> None:
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    p = CACHE_DIR / f"{key}.json"
    tmp = p.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(result, sort_keys=True))
    os.replace(tmp, p)
    if series is not None:
        np.savez_compressed(CACHE_DIR / f"{key}.npz", **series)


def load_series(key: str) -> dict | None:
    p = CACHE_DIR / f"{key}.npz"
    if not p.exists():
        return None
    with np.load(p) as z:
        return {k: z[k] for k in z.files}
