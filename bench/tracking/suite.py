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
from dataclasses import asdict, dataclass, replace

import numpy as np

from common.models.scenario import load_scenario
from common.progress import Progress

from bench.tracking import cache
from bench.tracking import composer as C
from bench.tracking import scoring as S
from bench.tracking import optical as O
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
    scene: O.OpticalScene = O.OpticalScene()   # what the camera sees (optical configurations)
    sun_on_target: bool = False                # put the sun where the target is at t = 0
    base: str = ""                             # the bundled scenario, when the name is new

    def load(self):
        sc = load_scenario(self.base or self.name, list(self.overrides))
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

# The optical scenarios: the camera's troubles on top of a scenario of the suite
# (the GPS, link and gimbal are the base scenario's, seed for seed).
OPTICAL_EXTRA = (
    ScenarioSpec("cloud_5s", 60.0, dynamic=True, base="circle",
                 note="the circle; a cloud hides the target for 5 s at t = 30 s",
                 scene=O.OpticalScene(clouds=((30.0, 5.0),))),
    ScenarioSpec("cloud_20s", 60.0, dynamic=True, base="circle",
                 note="the circle; a cloud hides the target for 20 s at t = 30 s",
                 scene=O.OpticalScene(clouds=((30.0, 20.0),))),
    ScenarioSpec("sun", base="hover", note="hover with the sun behind the target (glare)",
                 sun_on_target=True, scene=O.OpticalScene(sun_radius_deg=3.0)),
    ScenarioSpec("birds", 60.0, dynamic=True, base="circle",
                 note="the circle; birds cross the target's blob: the detection pulled toward one in 19 of "
                      "1600 frames, by <= 0.72 px (the real detector's, measured)",
                 scene=O.OpticalScene(birds_p=O.MERGED_BIRDS_P)),
    ScenarioSpec("second_aircraft", base="flyby", dynamic=True,
                 note="the flyby; a second aircraft crosses through the target's image at t = 20 s",
                 scene=O.OpticalScene(second_t_s=20.0, second_miss_deg=0.02)),
)
OPTICAL_SUITE = SUITE + OPTICAL_EXTRA
SUITE_BY_NAME.update({s.name: s for s in OPTICAL_EXTRA})

# The same suite with a dual-frequency (L1/L5) receiver: CEP 0.6 m, of which
# 0.5 m per axis is white, so the slowly varying bias (what no ground
# software removes) is ~0.1 m instead of ~2 m. Not one of the issue's
# scenarios: it shows the ground software's own share, which the L1 bias
# hides in the main suite.
L1L5_OVERRIDES = ("gps.cep_m=0.6", "gps.white_sigma_m=0.5")
SUITE_L1L5 = tuple(replace(s, overrides=s.overrides + L1L5_OVERRIDES) for s in SUITE)
SUITES = {"l1": SUITE, "l1l5": SUITE_L1L5, "optical": OPTICAL_SUITE}
DYNAMIC = tuple(s.name for s in SUITE if s.dynamic)


def seeds_for(sc, n: int = N_SEEDS) -> list[int]:
    """Seeds of a scenario: its own, then +1000, +2000, ..."""
    return [sc.seed + SEED_STRIDE * i for i in range(n)]


GPS_FLOOR = "floor-gps"


def _streams(sc, configs) -> dict:
    """One fix stream per (source, frame version or rate) the configurations need."""
    out = {}
    for c in configs:
        if c.kind in ("tracker", "optical"):
            k = C.stream_key(sc, c)
            if k not in out:
                out[k] = C.source_stream(sc, c)
    return out


def run_group(task) -> list[dict]:
    """One (scenario, seed): every configuration asked for, every fit."""
    spec, seed_index, seed, configs, fits, code, with_series = task
    sc = C.with_seed_fit(spec.load(), seed=seed)
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    dt = 1.0 / C.TICK_HZ
    pos, vel = C.truth_at(sc, t)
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
        key = cache.entry_key(code, sc, seed, spec_key(spec, {"name": GPS_FLOOR}), "-")
        series = ({"t_s": t[m][::SERIES_DECIMATE], "err_deg": fl[::SERIES_DECIMATE]}
                  if with_series else None)
        cache.store(key, res, series)
        out.append(res)
    configs = [c for c in configs if c is not None]
    streams = _streams(sc, configs)
    errs = {}
    perfect = {}     # fit -> the in-frame floor's true shafts (perfect estimate, real plant)
    for cfg in configs:
        t0 = time.perf_counter()
        stream = streams.get(C.stream_key(sc, cfg)) if cfg.kind in ("tracker", "optical") else None
        chains = {}
        if cfg.kind == "optical":
            scene = _scene(spec, sc, pos, cfg)
            em = O.load_error_model()
            for fit in fits:
                chains[fit] = O.run_chain_optical(sc, cfg, stream, fit, pos, scene, em)
        else:
            ch = C.run_chain(sc, cfg, stream, truth_pos=pos)
        t_chain = time.perf_counter() - t0
        for fit in fits:
            if cfg.kind == "optical":
                ch = chains[fit]
                el, az = ch.el_true, ch.az_true
            else:
                el, az = C.run_plant(sc, fit, ch)
            hfov = C.hfov_rad(ch.zoom_pos)
            r = S.score(t, pos, el, az, ch.cmd_el_rad, ch.cmd_az_rad, hfov, dt=dt,
                        gps_bias=bias, with_series=True)
            errs[(cfg.name, fit)] = (r["series"]["err_deg"], ch)
            if not with_series:
                r.pop("series")
            if cfg.kind == "optical":
                if fit not in perfect:
                    perfect[fit] = O.run_perfect_estimate(sc, cfg, fit, pos, vel)
                r.update(_optical_figures(t, pos, el, az, ch, em, scene, perfect[fit]))
            else:
                gf = O.apparent_fraction(pos[m], hfov[m])
                r["apparent_mean"] = float(np.mean(gf))
            series = r.pop("series", None)
            if series is not None:
                series = {k: v[::SERIES_DECIMATE] for k, v in series.items()}
            r.update(scenario=spec.name, seed=seed, seed_index=seed_index, config=cfg.name,
                     fit=fit, counters={k: int(v) for k, v in ch.counters.items()},
                     t_chain_s=t_chain)
            if stream is not None:
                r["link"] = {k: int(v) for k, v in stream.link_stats.items()}
            r["_series"] = series
            out.append(r)
    _occlusion_figures(spec, t, pos, errs, out)
    for r in out:
        if r["config"] == GPS_FLOOR:
            continue
        cfg = next(c for c in configs if c.name == r["config"])
        series = r.pop("_series", None)
        cache.store(cache.entry_key(code, sc, seed, spec_key(spec, cfg.key()), r["fit"]), r, series)
    return out


def spec_key(spec, cfg_key: dict) -> dict:
    """A configuration's cache key within a suite entry: an optical scenario built
    on a bundled one (spec.base) shares its simulation but not its camera scene,
    so its name and scene are part of the key (the bundled seven keep theirs)."""
    if not spec.base:
        return cfg_key
    return {**cfg_key, "_spec": spec.name, "_scene": asdict(spec.scene),
            "_sun_on_target": spec.sun_on_target}


def _scene(spec, sc, pos, cfg) -> "O.OpticalScene":
    scene = spec.scene
    if spec.sun_on_target:
        p = pos[0]
        scene = replace(scene, sun_az_deg=float(np.degrees(np.arctan2(p[0], p[1]))),
                        sun_el_deg=float(np.degrees(np.arctan2(p[2], np.hypot(p[0], p[1])))))
    if cfg.scene_overrides:
        scene = replace(scene, **dict(cfg.scene_overrides))
    return scene


HINDSIGHT_IN_FRAME = 0.99     # issue 16: the locked zoom keeps the aircraft in frame >= 99 %


def _optical_figures(t, pos, el, az, ch, em, scene, perfect=None) -> dict:
    """In frame at today's GPS-only zoom table, the apparent size at the commanded
    zoom vs that table, time locked, the detector model used. perfect: the in-frame
    floor's true shafts (O.run_perfect_estimate: the same law and plant on the true
    state), scored at the same commanded zoom and at the table; and the lens's own
    bound on the size ratio (the tele end throughout vs the table)."""
    m = t >= S.WARMUP_S
    hf = C.hfov_rad(ch.zoom_pos)[m]
    hg = C.hfov_rad(ch.zoom_pos_gps)[m]
    bore = S.shafts_to_dirs(el[m], az[m])
    d = pos[m]
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    b_az, b_el = S._az_el(bore)
    a_cmd = O.apparent_fraction(d, hf)
    a_gps = O.apparent_fraction(d, hg)
    h_tele = float(C.hfov_rad(np.array([0x4000]))[0])
    a_tele = O.apparent_fraction(d, np.full(len(d), h_tele))
    extra = {"apparent_ratio_tele": float(np.mean(a_tele) / np.mean(a_gps)),
             "in_fov_tele": float(np.mean(S.in_fov(b_az, b_el, u, np.full(len(d), h_tele))))}
    # the hindsight bound: the largest mean size any zoom could take at >= 99 % in
    # frame, given this run's boresight errors (scoring.hindsight_zoom_bound)
    hb = S.hindsight_zoom_bound(S.narrowest_hfov(b_az, b_el, u), np.linalg.norm(d, axis=-1), h_tele,
                                float(C.hfov_rad(np.array([0]))[0]), in_frame=HINDSIGHT_IN_FRAME)
    extra["apparent_ratio_hindsight"] = hb["apparent_mean"] / float(np.mean(a_gps))
    extra["in_fov_hindsight"] = hb["in_frame"]
    if perfect is not None:
        p_az, p_el = S._az_el(S.shafts_to_dirs(perfect[0][m], perfect[1][m]))
        extra["in_fov_perfect"] = float(np.mean(S.in_fov(p_az, p_el, u, hf)))
        extra["in_fov_gps_table_perfect"] = float(np.mean(S.in_fov(p_az, p_el, u, hg)))
    return {"in_fov_gps_table": float(np.mean(S.in_fov(b_az, b_el, u, hg))), **extra,
            "apparent_mean": float(np.mean(a_cmd)), "apparent_gps_mean": float(np.mean(a_gps)),
            "apparent_ratio": float(np.mean(a_cmd) / np.mean(a_gps)),
            "locked_frac": float(np.mean(ch.locked[m])), "error_model": em.name,
            "frame_rate_hz": scene.frame_rate_hz}


def _occlusion_figures(spec, t, pos, errs, out) -> None:
    """For a scenario with clouds: per optical run, the largest setpoint step
    within 0.2 s around the occlusion (the command's error vector against the true
    direction, so the target's own motion is not a step), and how long into the
    occlusion its error stays below the GPS-only run's (1 s RMS windows)."""
    if not spec.scene.clouds:
        return
    m = t >= S.WARMUP_S
    tt = t[m]
    d = pos[m]
    u_true = d / np.linalg.norm(d, axis=-1, keepdims=True)
    lag = int(round(0.2 * C.TICK_HZ))
    for r in out:
        key = (r["config"], r["fit"])
        if key not in errs:
            continue
        err, ch = errs[key]
        u_cmd = S.shafts_to_dirs(np.asarray(ch.cmd_el_rad)[m], np.asarray(ch.cmd_az_rad)[m])
        e = u_cmd - u_true
        a0, dur = spec.scene.clouds[0]
        w = (tt >= a0 - 0.2) & (tt <= a0 + dur + 2.0)
        idx = np.nonzero(w)[0]
        idx = idx[idx + lag < len(tt)]
        step = np.linalg.norm(e[idx + lag] - e[idx], axis=-1)
        r["occl_step_max_deg"] = float(np.degrees(step.max()))
        gps = errs.get(("ours", r["fit"]))
        if gps is None or r["config"] == "ours":
            continue
        eg = gps[0]
        below = 0.0
        for j in range(int(dur)):
            ww = (tt >= a0 + j) & (tt < a0 + j + 1)
            if np.sqrt(np.mean(err[ww] ** 2)) < np.sqrt(np.mean(eg[ww] ** 2)):
                below = j + 1.0
            else:
                break
        r["occl_below_gps_s"] = below
        ww = (tt >= a0) & (tt < a0 + dur)
        r["occl_rms_deg"] = float(np.sqrt(np.mean(err[ww] ** 2)))
        r["occl_gps_rms_deg"] = float(np.sqrt(np.mean(eg[ww] ** 2)))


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
                    r = _load(cache.entry_key(code, sc, seed, spec_key(spec, {"name": GPS_FLOOR}), "-"))
                    if r is None:
                        todo.append(None)
                    else:
                        have.append(r)
                    continue
                rs = [_load(cache.entry_key(code, sc, seed, spec_key(spec, cfg.key()), f)) for f in fits]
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
    return cache.load_series(cache.entry_key(code, sc, seed, spec_key(spec, cfg_key), fit))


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
        # the optical configuration's own figures
        for k in ("in_fov_gps_table", "apparent_ratio", "apparent_mean", "apparent_gps_mean",
                  "locked_frac", "occl_rms_deg", "occl_gps_rms_deg", "in_fov_perfect",
                  "in_fov_gps_table_perfect", "apparent_ratio_tele", "apparent_ratio_hindsight",
                  "in_fov_hindsight", "in_fov_tele"):
            if all(k in r for r in rs):
                a[k] = float(np.mean([r[k] for r in rs]))
        if all("in_fov_perfect" in r for r in rs):
            a["in_fov_perfect_min"] = float(np.min([r["in_fov_perfect"] for r in rs]))
        if all("apparent_ratio" in r for r in rs):
            a["apparent_ratio_min"] = float(np.min([r["apparent_ratio"] for r in rs]))
        if all("apparent_ratio_hindsight" in r for r in rs):
            a["apparent_ratio_hindsight_min"] = float(np.min([r["apparent_ratio_hindsight"] for r in rs]))
        if all("in_fov_gps_table" in r for r in rs):
            a["in_fov_gps_table_min"] = float(np.min([r["in_fov_gps_table"] for r in rs]))
        if all("occl_step_max_deg" in r for r in rs):
            a["occl_step_max_deg"] = float(np.max([r["occl_step_max_deg"] for r in rs]))
        if all("occl_below_gps_s" in r for r in rs):
            a["occl_below_gps_s_min"] = float(np.min([r["occl_below_gps_s"] for r in rs]))
            a["occl_below_gps_s_mean"] = float(np.mean([r["occl_below_gps_s"] for r in rs]))
        for k in ("distractor", "distractor_fused", "merged", "merged_fused", "false", "false_fused",
                  "bearings_fused",
                  "bearings_rejected", "bearing_bias_resets", "real_found", "real_on_target",
                  "real_off_target", "real_merged"):
            if all(k in r.get("counters", {}) for r in rs):
                a["n_" + k] = int(sum(r["counters"][k] for r in rs))
        for k in ("distractor_max_err_px", "merged_max_err_px", "real_merged_max_pull_px"):
            if any(k in r.get("counters", {}) for r in rs):
                a[k] = float(max(r["counters"].get(k, 0) for r in rs))
        out[key] = a
    return out
