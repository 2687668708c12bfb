"""Radio outages: the beacon's radio silent for 2, 5 and 10 s, against the same run without.

    tracker bench tracking --outages [--seeds N] [--scenarios circle,figure8] [--fits fast,slow]

For each scenario (circle, figure8; 60 s), seed and outage length, the fast
path (bench/tracking/composer.py) runs twice on the same beacon stream: as it
is, and with every frame that would reach the ground in
[OUTAGE_START_S, OUTAGE_START_S + length) removed (the radio silent: same GPS
errors, same link events before and after). Each command stream goes through
both gimbal plant fits (the same hold disturbance for both runs of a seed).

Figures per outage (degrees, seconds), boresight vs the true line of sight:

- ``back_s``: from the first frame after the outage (its arrival at the ground)
  until the boresight is back on target: within max(2 deg, 1.2 x the error of
  the run without the outage at the same moment), and staying so for
  BACK_HOLD_S (a swing passing through the target is not "back");
- ``excess_rms_deg``: RMS error over the BACK_WINDOW_S after that moment minus
  the RMS error of the run without the outage over the same ticks;
- ``in_fov_out``: fraction of the outage during which the target is inside the
  camera's frame, at the zoom the zoom scheduler chose (the GPS-only zoom
  rule of the suite: bench/tracking/composer.py zoom_params), beside the same
  fraction without the outage;
- ``max_out_deg``: the largest error during the outage;
- ``floor_s`` (ours, where back_s > FLOOR_FROM_S): the plant's own floor for
  back_s (bench/tracking/floor.py): the earliest that plant fit could be
  settled on target for 1 s with any command stream the safety gate passes
  from the first frame on, knowing the target and the plant exactly. Above
  TARGET_BACK_S the target is blocked by the plant; below it, by the law.
- ``back_law_s`` (same cases): back_s of the same outage with pointing fed,
  from the first frame on, the estimate of the run without the outage
  (bench/tracking/composer.py run_chain estimate_from): what the pointing law
  and the plant take on their own; back_s minus it is what the estimate after
  the outage costs.

Configurations: ours (the defaults of common/) and, to show what each part of
the outage handling brings, ours with it switched off (CONFIGS). Not cached:
the whole run is ~2 s per chain.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from dataclasses import dataclass, replace

import numpy as np

from bench.machine import machine_line
from bench.tracking import composer as C
from bench.tracking import scoring as S
from bench.tracking import suite as U
from bench.tracking.configs import ours

OUTAGE_SCENARIOS = ("circle", "figure8")
OUTAGE_LENGTHS_S = (2.0, 5.0, 10.0)
OUTAGE_START_S = 25.0
DURATION_S = 60.0
BACK_DEG = 2.0
BACK_RATIO = 1.2
BACK_HOLD_S = 0.25
BACK_WINDOW_S = 10.0
N_SEEDS = 3

# targets of issue 27
TARGET_BACK_S = 1.0
TARGET_EXCESS_DEG = 0.2
TARGET_IN_FOV_5S = 0.95


# the plant's floor (bench/tracking/floor.py) is computed where the law missed the target
FLOOR_FROM_S = TARGET_BACK_S


@dataclass(frozen=True)
class OutageFigures:
    back_s: float
    excess_rms_deg: float
    in_fov_out: float
    in_fov_out_base: float
    max_out_deg: float
    floor_s: float = math.nan    # the plant's floor for back_s (NaN: not computed)
    back_law_s: float = math.nan  # back_s with the no-outage run's estimate from the first frame


def silence(stream: C.FixStream, t0_s: float, length_s: float) -> tuple:
    """The stream without the frames that arrive in [t0, t0 + length): (stream, t_first_after)."""
    keep = [i for i, t in enumerate(stream.t_rx_s) if not t0_s <= t < t0_s + length_s]
    t_rx = [stream.t_rx_s[i] for i in keep]
    fixes = [stream.fixes[i] for i in keep]
    after = [t for t in t_rx if t >= t0_s + length_s]
    return (replace(stream, t_rx_s=t_rx, fixes=fixes), after[0] if after else math.nan)


def back_time(t: np.ndarray, err: np.ndarray, err_base: np.ndarray, t_first: float) -> float:
    """Seconds from t_first until err is within max(2 deg, 1.2 x err_base) and stays so
    for BACK_HOLD_S; NaN if never."""
    ok = err <= np.maximum(BACK_DEG, BACK_RATIO * err_base)
    dt = t[1] - t[0]
    need = int(round(BACK_HOLD_S / dt))
    start = int(np.searchsorted(t, t_first))
    run = 0
    for k in range(start, len(t)):
        run = run + 1 if ok[k] else 0
        if run >= need:
            return float(t[k - need + 1] - t_first)
    return math.nan


def figures(t, err, err_base, fov, fov_base, t0, length, t_first) -> OutageFigures:
    back = back_time(t, err, err_base, t_first)
    if math.isfinite(back):
        w = (t >= t_first + back) & (t < t_first + back + BACK_WINDOW_S)
        excess = float(np.sqrt(np.mean(err[w] ** 2)) - np.sqrt(np.mean(err_base[w] ** 2)))
    else:
        excess = math.nan
    o = (t >= t0) & (t < t0 + length)
    return OutageFigures(back, excess, float(np.mean(fov[o])), float(np.mean(fov_base[o])),
                         float(np.max(err[o])))


def _errors(sc, t, pos, ch, fit, plant: list | None = None):
    el, az = C.run_plant(sc, fit, ch)
    bore = S.shafts_to_dirs(el, az)
    u = pos / np.linalg.norm(pos, axis=-1, keepdims=True)
    from common.geodesy import angle_between_rad
    err = angle_between_rad(bore, u) * S.DEG
    b_az, b_el = S._az_el(bore)
    fov = S.in_fov(b_az, b_el, u, C.hfov_rad(ch.zoom_pos))
    if plant is not None:
        plant[:] = [el, az]
    return err, fov


def floor_for(sc, cfg, t, pos, ch, fit, plant, err_base, t_first, back_s) -> float:
    """The plant's floor for back_s (bench/tracking/floor.py) on this run: the
    earliest the fit could be settled on target with any command the gate
    passes from the first frame on. The default mount (shafts = base angles)."""
    from bench.tracking.floor import back_floor_s
    u = pos / np.linalg.norm(pos, axis=-1, keepdims=True)
    t_az, t_el = S._az_el(u)
    thr = np.radians(np.maximum(BACK_DEG, BACK_RATIO * err_base))
    el, az = plant
    return back_floor_s(fit, 1.0 / C.TICK_HZ, C.PLANT_DELAY_TICKS, ch.cmd_el_rad, ch.cmd_az_rad,
                        el, az, t_el, t_az, thr, t_first, cfg.safety.slew_el_rad_s,
                        cfg.safety.slew_az_rad_s, upper_s=back_s)


def run_seed(task) -> list:
    """One (scenario, seed, configuration): the baseline and every outage, both fits."""
    name, seed, cfg, fits = task
    spec = U.SUITE_BY_NAME[name]
    sc = C.with_seed_fit(replace(spec.load(), duration_s=DURATION_S), seed=seed)
    n = C.n_ticks(sc)
    t = np.arange(n) / C.TICK_HZ
    pos, _ = C.truth_at(sc, t)
    stream = C.source_stream(sc, cfg)
    base = C.run_chain(sc, cfg, stream, truth_pos=pos)
    base_err = {f: _errors(sc, t, pos, base, f) for f in fits}
    out = []
    for length in OUTAGE_LENGTHS_S:
        st, t_first = silence(stream, OUTAGE_START_S, length)
        ch = C.run_chain(sc, cfg, st, truth_pos=pos)
        ch_law = None
        for f in fits:
            plant: list = []
            err, fov = _errors(sc, t, pos, ch, f, plant)
            eb, fb = base_err[f]
            fig = figures(t, err, eb, fov, fb, OUTAGE_START_S, length, t_first)
            if cfg.name != "ours[outage handling off]" and fig.back_s > FLOOR_FROM_S:
                fig = replace(fig, floor_s=floor_for(sc, cfg, t, pos, ch, f, plant, eb, t_first,
                                                     fig.back_s))
                if ch_law is None:
                    # the same outage, pointing fed the no-outage run's estimate from the
                    # first frame on: what the law and the plant alone cost
                    ch_law = C.run_chain(sc, cfg, st, truth_pos=pos, estimate_from=(t_first, stream))
                err_law, _ = _errors(sc, t, pos, ch_law, f)
                fig = replace(fig, back_law_s=back_time(t, err_law, eb, t_first))
            out.append({"scenario": name, "seed": seed, "config": cfg.name, "fit": f,
                        "length_s": length, **vars(fig)})
    return out


def ours_straight():
    """Ours with the prediction going straight on past accel_horizon_s
    (EstimatorParams.turn_horizon_s = 0: the default before the steady-turn
    prediction, docs/tracking-benchmark.md section 4b)."""
    cfg = ours()
    return replace(cfg, name="ours[straight prediction]", label="ours, straight on past the horizon",
                   estimator=replace(cfg.estimator, turn_horizon_s=0.0))


def configs() -> list:
    """Ours, ours with the outage handling switched off (the behaviour before issue 27),
    and ours with the prediction going straight on (no steady-turn prediction)."""
    from bench.tracking.configs import ours_outage_off
    return [ours(), ours_outage_off(), ours_straight()]


def run(args) -> int:
    names = [s.strip() for s in (args.scenarios or ",".join(OUTAGE_SCENARIOS)).split(",") if s.strip()]
    bad = [x for x in names if x not in U.SUITE_BY_NAME]
    if bad:
        raise SystemExit(f"tracker bench tracking --outages: unknown scenario(s) {', '.join(bad)}")
    fits = tuple(f for f in args.fits.split(",") if f)
    n_seeds = args.seeds if args.seeds != U.N_SEEDS else N_SEEDS
    cfgs = configs()
    tasks = []
    for name in names:
        sc = U.SUITE_BY_NAME[name].load()
        for seed in U.seeds_for(sc, n_seeds):
            for cfg in cfgs:
                tasks.append((name, seed, cfg, fits))
    t0 = time.monotonic()
    if args.jobs > 1:
        with mp.get_context("fork").Pool(args.jobs) as pool:
            rows = [r for part in pool.imap(run_seed, tasks) for r in part]
    else:
        rows = [r for task in tasks for r in run_seed(task)]
    lines = [f"# radio outages: {len(names)} scenarios x {n_seeds} seeds x {len(fits)} fits, "
             f"outage at t = {OUTAGE_START_S:.0f} s",
             f"{machine_line()}; {time.monotonic() - t0:.0f} s (jobs {args.jobs})", "",
             "back: s from the first frame after the outage to within max(2 deg, 1.2 x the "
             "no-outage error) for 0.25 s; excess: RMS over the 10 s after that minus the "
             "no-outage run's; in frame: during the outage (no-outage run in brackets); "
             "max: largest error during the outage. Mean over seeds [worst seed]. floor: the "
             f"plant's own floor for back (bench/tracking/floor.py), where back > {FLOOR_FROM_S} s: "
             "the worst seed's back / floor, and its floor.", "",
             "law + plant: the worst seed's back with pointing fed the no-outage run's estimate "
             "from the first frame on (what the law and the plant alone take), and back minus "
             "that (what the estimate after the outage costs).", "",
             "| config | scenario | fit | outage s | back s | excess RMS ° | in frame % | max ° | "
             "back / floor | law + plant s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    checks = []
    for cfg in cfgs:
        for name in names:
            for f in fits:
                for length in OUTAGE_LENGTHS_S:
                    rs = [r for r in rows if r["config"] == cfg.name and r["scenario"] == name
                          and r["fit"] == f and r["length_s"] == length]
                    b = np.array([r["back_s"] for r in rs])
                    e = np.array([r["excess_rms_deg"] for r in rs])
                    fo = np.array([r["in_fov_out"] for r in rs])
                    fb = np.array([r["in_fov_out_base"] for r in rs])
                    mx = np.array([r["max_out_deg"] for r in rs])
                    bw = float(np.max(b)) if np.all(np.isfinite(b)) else math.nan
                    worst = rs[int(np.argmax(np.where(np.isfinite(b), b, np.inf)))] if rs else None
                    fl = worst["floor_s"] if worst is not None else math.nan
                    ftxt = (f"{bw / fl:.1f} x ({fl:.2f} s)" if math.isfinite(fl) and fl > 0
                            else (f"floor {fl:.2f} s" if math.isfinite(fl) else ""))
                    bl = worst["back_law_s"] if worst is not None else math.nan
                    ltxt = f"{bl:.2f}" if math.isfinite(bl) else ""
                    if ltxt and math.isfinite(bw):
                        ltxt += f" (estimate {bw - bl:+.2f})"
                    lines.append(
                        f"| {cfg.name} | {name} | {f} | {length:.0f} | {np.mean(b):.2f} [{bw:.2f}] | "
                        f"{np.mean(e):+.3f} [{np.max(e):+.3f}] | {100 * np.mean(fo):.1f} "
                        f"[{100 * np.min(fo):.1f}] ({100 * np.mean(fb):.1f}) | {np.mean(mx):.1f} | {ftxt} | {ltxt} |")
                    if cfg.name == "ours":
                        why = ""
                        if not bw <= TARGET_BACK_S and math.isfinite(fl):
                            why = (f"; the plant's floor {fl:.2f} s: "
                                   + ("blocked by the plant" if fl > TARGET_BACK_S else "the plant allows it"))
                        if not bw <= TARGET_BACK_S and math.isfinite(bl):
                            why += (f"; with the no-outage estimate {bl:.2f} s: "
                                    + ("the law and the plant miss it" if bl > TARGET_BACK_S
                                       else "the estimate after the outage is what misses it"))
                        checks.append((bw <= TARGET_BACK_S, f"{name}/{f}/{length:.0f} s: back "
                                       f"{bw:.2f} s (worst seed) <= {TARGET_BACK_S} s{why}"))
                        checks.append((float(np.max(e)) <= TARGET_EXCESS_DEG,
                                       f"{name}/{f}/{length:.0f} s: excess RMS {np.max(e):+.3f} deg "
                                       f"(worst seed) <= {TARGET_EXCESS_DEG}"))
                        if name == "circle" and length == 5.0:
                            checks.append((float(np.min(fo)) >= TARGET_IN_FOV_5S,
                                           f"circle/{f}/5 s: in frame {100 * np.min(fo):.1f} % "
                                           f"(worst seed) >= {100 * TARGET_IN_FOV_5S:.0f} %"))
    lines += ["", "## Targets (ours)", ""]
    lines += [f"- [{'x' if ok else ' '}] {text}" for ok, text in checks]
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        from pathlib import Path
        Path(args.markdown).write_text(text + "\n")
    return 0
