"""The scenario suite and the runner: scenarios x seeds x configurations x fits.

Work is grouped by (scenario, seed): the beacon/link/ingest stream of each
frame version, the truth and the GPS-bias floor are computed once and
shared by every configuration of the group (common random numbers: the
same GPS errors, link events and gimbal hold noise for each). Groups run in
worker processes (`jobs`); each (scenario, seed, configuration, fit)
result is cached (bench/tracking/cache.py) and read back instead of
recomputed.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass, replace

import numpy as np

from common.models.scenario import load_scenario
from common.progress import Progress

from bench.tracking import cache
from bench.tracking import composer as C
from bench.tracking import scoring as S
from bench.tracking.configs import TrackerConfig

FITS = ("fast", "slow")
N_SEEDS = 5
SEED_STRIDE = 1000
SERIES_DECIMATE = 4   # plot series at 50 Hz


@dataclass(frozen=True)
class ScenarioSpec:
    """A suite entry: a bundled scenario, optionally shortened.

    The two circling scenarios run 60 s (two laps): longer, the azimuth winds
    past the default +-720 deg travel and the unwind (a 4 s slew away from
    the target, the same for every configuration) would swamp the comparison."""

    name: str
    duration_s: float | None = None
    dynamic: bool = False
    note: str = ""
    overrides: tuple = ()

    def load(self):
        sc = load_scenario(self.name, list(self.overrides))
        if self.duration_s is not None:
            sc = replace(sc, duration_s=float(self.duration_s))
        return sc


SUITE = (
    ScenarioSpec("hover", note="hover at 100 m, v1-pattern 112 Hz frames"),
    ScenarioSpec("flyby", dynamic=True, note="15 m/s pass, 50 m abeam"),
    ScenarioSpec("circle", 60.0, dynamic=True, note="r = 100 m at 20 m/s (60 s: two laps)"),
    ScenarioSpec("figure8", dynamic=True, note="figure-eight, 3 m/s^2 turns"),
    ScenarioSpec("crossing_fast", dynamic=True, note="30 m/s pass at 80 m"),
    ScenarioSpec("degraded_link", 60.0, note="circle over a lossy, jittery link (60 s)"),
    ScenarioSpec("gps_trouble", note="figure-eight, multipath jumps, HDOP spikes, 3 s dropout"),
)
SUITE_BY_NAME = {s.name: s for s in SUITE}

# The same suite with a dual-frequency (L1/L5) receiver: CEP 0.6 m, of which
# 0.5 m per axis is white, so the slowly varying bias (what no ground
# software removes) is ~0.1 m instead of ~2 m. Not one of the issue's
# scenarios: it shows the ground software's own share, which the L1 bias
# hides in the main suite.
L1L5_OVERRIDES = ("gps.cep_m=0.6", "gps.white_sigma_m=0.5")
SUITE_L1L5 = tuple(replace(s, overrides=s.overrides + L1L5_OVERRIDES) for s in SUITE)
SUITES = {"l1": SUITE, "l1l5": SUITE_L1L5}
DYNAMIC = tuple(s.name for s in SUITE if s.dynamic)


def seeds_for(sc, n: int = N_SEEDS) -> list[int]:
    """Seeds of a scenario: its own, then +1000, +2000, ..."""
    return [sc.seed + SEED_STRIDE * i for i in range(n)]


GPS_FLOOR = "floor-gps"


def _versions(sc, configs) -> set:
    out = set()
    for c in configs:
        if c.kind == "tracker":
            out.add(c.frames_version or sc.frames.version)
    return out


def run_group(task) -> list[dict]:
    """One (scenario, seed): every configuration asked for, every fit."""
    spec, seed_index, seed, configs, fits, code, with_series = task
    sc = C.with_seed_fit(spec.load(), seed=seed)
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    dt = 1.0 / C.TICK_HZ
    pos, _vel = C.truth_at(sc, t)
    bias = C.gps_bias_at(sc, t)
    out = []
    m = t >= S.WARMUP_S
    want_floor = any(c is None for c in configs)
    if want_floor:
        fl = S.gps_floor_deg(pos, bias)[m]
        fov = S.gps_floor_in_fov(pos[m], bias[m], C.ideal_hfov_rad(np.linalg.norm(pos[m], axis=-1)))
        res = {"scenario": spec.name, "seed": seed, "seed_index": seed_index, "config": GPS_FLOOR,
               "fit": "-", "rms_deg": float(np.sqrt(np.mean(fl * fl))),
               "p95_deg": float(np.percentile(fl, 95)), "max_deg": float(np.max(fl)),
               "mean_deg": float(np.mean(fl)), "in_fov": float(np.mean(fov))}
        key = cache.entry_key(code, sc, seed, {"name": GPS_FLOOR}, "-")
        series = ({"t_s": t[m][::SERIES_DECIMATE], "err_deg": fl[::SERIES_DECIMATE]}
                  if with_series else None)
        cache.store(key, res, series)
        out.append(res)
    configs = [c for c in configs if c is not None]
    streams = {v: C.beacon_stream(sc, v) for v in _versions(sc, configs)}
    for cfg in configs:
        t0 = time.perf_counter()
        stream = streams.get(cfg.frames_version or sc.frames.version) if cfg.kind == "tracker" else None
        ch = C.run_chain(sc, cfg, stream, truth_pos=pos)
        hfov = C.hfov_rad(ch.zoom_pos)
        t_chain = time.perf_counter() - t0
        for fit in fits:
            el, az = C.run_plant(sc, fit, ch)
            r = S.score(t, pos, el, az, ch.cmd_el_rad, ch.cmd_az_rad, hfov, dt=dt,
                        gps_bias=bias, with_series=with_series)
            series = r.pop("series", None)
            if series is not None:
                series = {k: v[::SERIES_DECIMATE] for k, v in series.items()}
            r.update(scenario=spec.name, seed=seed, seed_index=seed_index, config=cfg.name,
                     fit=fit, counters={k: int(v) for k, v in ch.counters.items()},
                     t_chain_s=t_chain)
            if stream is not None:
                r["link"] = {k: int(v) for k, v in stream.link_stats.items()}
            cache.store(cache.entry_key(code, sc, seed, cfg.key(), fit), r, series)
            out.append(r)
    return out


def plan(configs: list[TrackerConfig], specs=SUITE, n_seeds: int = N_SEEDS, fits=FITS,
         code: str | None = None, gps_floor: bool = True, series_seed0: bool = True,
         fresh: bool = False):
    """(cached results, tasks to run). A config in `configs` may be None for the GPS floor.
    fresh: ignore the cache (everything is run, and stored again)."""
    code = code or cache.code_hash()
    _load = (lambda key: None) if fresh else cache.load
    have, tasks = [], []
    for spec in specs:
        base = spec.load()
        for i, seed in enumerate(seeds_for(base, n_seeds)):
            sc = C.with_seed_fit(base, seed=seed)
            todo = []
            wanted = ([None] if gps_floor else []) + list(configs)
            for cfg in wanted:
                if cfg is None:
                    r = _load(cache.entry_key(code, sc, seed, {"name": GPS_FLOOR}, "-"))
                    if r is None:
                        todo.append(None)
                    else:
                        have.append(r)
                    continue
                rs = [_load(cache.entry_key(code, sc, seed, cfg.key(), f)) for f in fits]
                if any(r is None for r in rs):
                    todo.append(cfg)
                else:
                    have.extend(rs)
            if todo:
                tasks.append((spec, i, seed, todo, tuple(fits), code, series_seed0 and i == 0))
    return have, tasks


def _task_weight(task) -> float:
    spec, _, _, configs, fits, _, _ = task
    d = spec.duration_s or spec.load().duration_s
    return d * sum((1 + len(fits)) if c is not None else 0.2 for c in configs)


def run(configs: list[TrackerConfig], specs=SUITE, n_seeds: int = N_SEEDS, fits=FITS,
        jobs: int = 2, label: str = "tracking", gps_floor: bool = True,
        fresh: bool = False) -> list[dict]:
    """Every (scenario, seed, config, fit) result, from the cache or computed."""
    code = cache.code_hash()
    have, tasks = plan(configs, specs, n_seeds, fits, code, gps_floor, fresh=fresh)
    if not tasks:
        return have
    total = sum(_task_weight(t) for t in tasks)
    results = list(have)
    with Progress(total, label=f"{label}: {len(tasks)} scenario-seeds to run") as prog:
        if jobs <= 1:
            for task in tasks:
                results.extend(run_group(task))
                prog.update(_task_weight(task))
        else:
            ctx = mp.get_context("fork")
            with ctx.Pool(jobs) as pool:
                for task, res in zip(tasks, pool.imap(run_group, tasks)):
                    results.extend(res)
                    prog.update(_task_weight(task))
    return results


def series_for(spec: "ScenarioSpec", cfg_key: dict, fit: str, code: str | None = None) -> dict | None:
    """The cached plot series (seed index 0) of one configuration and fit."""
    code = code or cache.code_hash()
    base = spec.load()
    seed = seeds_for(base, 1)[0]
    sc = C.with_seed_fit(base, seed=seed)
    return cache.load_series(cache.entry_key(code, sc, seed, cfg_key, fit))


def aggregate(results: list[dict]) -> dict:
    """(scenario, config, fit) -> figures pooled over seeds: RMS figures as the RMS
    of the per-seed RMS (equal-length runs: the pooled RMS), p95 and lag as means,
    max as the max, in-FOV as the mean; plus the seed-to-seed std of RMS."""
    groups: dict = {}
    seen = set()
    for r in results:
        k = (r["scenario"], r["seed"], r["config"], r["fit"])
        if k in seen:   # the same result from two lists (e.g. the sweep and the suite)
            continue
        seen.add(k)
        groups.setdefault((r["scenario"], r["config"], r["fit"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        rms = np.array([r["rms_deg"] for r in rs])
        a = {"n_seeds": len(rs), "rms_deg": float(np.sqrt(np.mean(rms**2))),
             "rms_seed_std_deg": float(np.std(rms)),
             "p95_deg": float(np.mean([r["p95_deg"] for r in rs])),
             "max_deg": float(np.max([r["max_deg"] for r in rs]))}
        for k in ("rms_el_deg", "rms_az_deg", "cmd_acc_rms_deg_s2", "sw_rms_deg"):
            if k in rs[0]:
                a[k] = float(np.sqrt(np.mean([r[k] ** 2 for r in rs])))
        for k in ("in_fov", "lag_s", "hfov_mean_deg"):
            if k in rs[0]:
                a[k] = float(np.mean([r[k] for r in rs]))
        if "in_fov" in rs[0]:
            a["in_fov_min"] = float(np.min([r["in_fov"] for r in rs]))
        out[key] = a
    return out
