"""Pointing accuracy against truth on the scenario suite: ours vs the original.

    tracker bench tracking                 the suite (7 scenarios x 5 seeds x 2 gimbal fits):
                                           ours, the original at its shipped 0.3 s and
                                           recommended 0.5 s lead, and the two floors; the
                                           oracle original from the sweep cache when present;
                                           prints the tables and the targets, writes plots
    tracker bench tracking --sweep         the original's lead 0..1 s (0.05 s steps) and our
                                           parameters around the defaults (cached; the
                                           default run then shows the oracle original)
    tracker bench tracking --sources       circle and flyby with the beacon (v2, 10 Hz) and
                                           other telemetry sources (MAVLink at 5 Hz, ADS-B at
                                           1 Hz) in one table, the same GPS errors for each
    tracker bench tracking --outages       the radio silent for 2, 5 and 10 s on the circle and
                                           the figure-8: time back on target after the first
                                           frame, excess RMS after, in-frame during (ours, and
                                           ours with the outage handling off)
    tracker bench tracking --real          a subset through the real multi-process system
                                           (tracker sim), compared with the fast path
    tracker bench tracking --optical       the camera in the loop (optical fusion, locked zoom)
                                           vs GPS-only and the l1l5 reference, on the seven
                                           scenarios and the optical ones (clouds, sun, birds,
                                           a second aircraft), with the latency-jitter sensitivity
    tracker bench tracking --real --optical  the real system with the camera (camera simulator,
                                           optical service) vs the optical fast path
    options: --seeds N, --jobs N, --scenarios a,b, --fits fast,slow, --gps l1|l1l5,
             --plots DIR (default out/bench-tracking), --no-plots, --markdown FILE,
             --fresh (ignore the cache)

Scores the camera boresight (the simulated gimbal's true shaft angles through
the mount) against the true direction of the target: RMS / p95 / max total
and per axis, time in the camera's FOV at the zoom the zoom scheduler
chose, the command's lag and its RMS angular acceleration. Results are
cached under out/bench-cache/tracking/ by a hash of the code and the
configuration. Method and results: docs/tracking-benchmark.md.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
import sys
import time
from pathlib import Path

from bench.machine import machine_line
from bench.tracking import report as R
from bench.tracking import suite as U
from bench.tracking.cache import ROOT
from bench.tracking.configs import (ORIGINAL_RECOMMENDED_LEAD_S, ORIGINAL_SHIPPED_LEAD_S,
                                    ORIGINAL_SWEEP_LEADS_S, gimbal_floor, original, ours, ours_on,
                                    ours_with)

OUT_DIR = ROOT / "out" / "bench-tracking"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sweep", action="store_true", help="run the sweeps (the original's lead, our parameters)")
    p.add_argument("--real", action="store_true", help="compare the fast path with the real system (tracker sim)")
    p.add_argument("--optical", action="store_true",
                   help="the camera in the loop (optical fusion) vs GPS-only, with the optical scenarios")
    p.add_argument("--outages", action="store_true",
                   help="radio outages of 2, 5 and 10 s on the circle and the figure-8 vs the same seeds without")
    p.add_argument("--sources", action="store_true",
                   help="the beacon beside MAVLink (5 Hz) and ADS-B (1 Hz) sources (circle, flyby)")
    p.add_argument("--real-scenarios", default="circle,flyby", help="scenarios for --real (default circle,flyby)")
    p.add_argument("--real-duration", type=float, default=None,
                   help="seconds of each --real run (default: the suite's; 45 keeps the circle "
                        "clear of the azimuth unwind the real system's later start reaches)")
    p.add_argument("--seeds", type=int, default=U.N_SEEDS, help=f"seeds per scenario (default {U.N_SEEDS})")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--scenarios", default="", help="comma-separated subset of the suite")
    p.add_argument("--fits", default=",".join(U.FITS), help="gimbal plant fits (default fast,slow)")
    p.add_argument("--gps", default="l1", choices=sorted(U.SUITES),
                   help="l1: the scenarios as bundled; l1l5: a dual-frequency receiver (0.1 m bias)")
    p.add_argument("--plots", default=str(OUT_DIR), help="directory for the plots")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--markdown", default="", help="also write the tables to this markdown file")
    p.add_argument("--fresh", action="store_true", help="ignore cached results (run everything again)")


def _specs(args):
    suite = U.SUITES[args.gps]
    if not args.scenarios:
        return suite
    names = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    by = {s.name: s for s in suite}
    bad = [n for n in names if n not in by]
    if bad:
        raise SystemExit(f"tracker bench tracking: unknown scenario(s) {', '.join(bad)}; "
                         f"suite: {', '.join(by)}")
    return tuple(by[n] for n in names)


def our_sweep() -> list:
    """Our parameters, one at a time around the defaults (see the docs for why these)."""
    from common.estimation.ekf import EstimatorParams
    from common.pointing.law import PointingParams
    d, e = PointingParams(), EstimatorParams()
    out = []
    for lat in (0.0, 0.05, 0.15, 0.2):
        out.append(ours_with(f"ours[latency_s={lat}]", f"ours, latency_s {lat}", latency_s=lat,
                             **_pp_except(d, "latency_s")))
    for wn in (2.0, 4.0, 6.0):
        out.append(ours_with(f"ours[wn_rad_s={wn}]", f"ours, wn {wn}", wn_rad_s=wn, **_pp_except(d, "wn_rad_s")))
    out.append(ours_with("ours[rate_feedforward=False,latency_s=0.42]", "ours without feed-forward (wn 3, lead 0.42 s)",
                         rate_feedforward=False, latency_s=0.42, **_pp_except(d, "rate_feedforward", "latency_s")))
    out.append(ours_with("ours[gimbal_lag_s=0.1,latency_s=0]", "ours, gimbal_lag_s 0.1 instead of lead",
                         gimbal_lag_s=0.1, latency_s=0.0, **_pp_except(d, "gimbal_lag_s", "latency_s")))
    from dataclasses import replace
    for q in (0.5, 2.0):
        out.append(ours_with(f"ours[q_accel_h={q}]", f"ours, q_accel_h {q}",
                             estimator=replace(e, q_accel_h_m2_s3=q), **_pp_except(d)))
    out.append(ours_with("ours[accel_tau_s=0]", "ours, constant-velocity prediction (accel_tau_s 0)",
                         estimator=replace(e, accel_tau_s=0.0), **_pp_except(d)))
    out.append(ours_with("ours[fixed lead 0.1]", "ours, lead_mode fixed", lead_mode="fixed",
                         **_pp_except(d, "lead_mode")))
    out.append(ours_with("ours[v1 frames]", "ours with the original's v1 beacon", frames_version=1,
                         **_pp_except(d)))
    return out


def _pp_except(p, *names) -> dict:
    from dataclasses import asdict
    return {k: v for k, v in asdict(p).items() if k not in names}


def _main_configs():
    return [ours(), original(ORIGINAL_SHIPPED_LEAD_S), original(ORIGINAL_RECOMMENDED_LEAD_S), gimbal_floor()]


def _print(text, md_parts):
    print(text)
    md_parts.append(text)


def run_suite(args) -> int:
    specs = _specs(args)
    fits = tuple(f for f in args.fits.split(",") if f)
    names = [s.name for s in specs]
    t0 = time.monotonic()
    configs = _main_configs()
    results = U.run(configs, specs, args.seeds, fits, jobs=args.jobs, fresh=args.fresh)
    t_run = time.monotonic() - t0
    # the oracle original, from the sweep cache if it is complete
    have, missing = U.plan([original(x) for x in ORIGINAL_SWEEP_LEADS_S], specs, args.seeds, fits,
                           gps_floor=False)
    sweep_complete = not missing
    if sweep_complete:
        results += have
    agg = U.aggregate(results)
    oracle = R.oracle_leads(agg, names, fits) if sweep_complete else {}
    md: list[str] = []
    _print(f"# tracking benchmark ({args.gps} GPS): {len(specs)} scenarios x {args.seeds} seeds x "
           f"{len(fits)} gimbal fits", md)
    _print(f"{machine_line()}; suite run {t_run:.0f} s (jobs {args.jobs}; cached results reused)\n", md)
    if not sweep_complete:
        _print("(no complete sweep cache: run `tracker bench tracking --sweep` for the oracle original)\n", md)
    _print("## RMS pointing error vs truth, degrees (pooled over seeds)\n", md)
    _print(R.rms_table(agg, fits, oracle, specs=specs), md)
    _print("\n## Every figure\n", md)
    rows = [("ours", "**ours**"), (R.SHIPPED, "original 0.3 s (shipped)"),
            (R.RECOMMENDED, "original 0.5 s (recommended)"), (R.GIMBAL_FLOOR, "gimbal floor")]
    _print(R.detail_table(agg, fits, rows, oracle, specs=specs), md)
    _print("\n" + R.floor_table(agg, specs), md)
    _print("\n## Targets\n", md)
    for ok, text in R.check_targets(agg, fits, oracle, specs=specs):
        _print(f"- [{'x' if ok else ' '}] {text}", md)
    if args.markdown:
        Path(args.markdown).write_text("\n".join(md) + "\n")
        print(f"\nmarkdown: {args.markdown}")
    if not args.no_plots:
        out = Path(args.plots)
        for spec in specs:
            series = {}
            for fit in fits:
                sf = {}
                lines = [("ours", ours().key()), ("original 0.3 s", original(ORIGINAL_SHIPPED_LEAD_S).key())]
                orc = oracle.get((spec.name, fit))
                if orc:
                    lines.append((f"original oracle ({orc[0]:.2f} s)", original(orc[0]).key()))
                lines.append(("gimbal floor", gimbal_floor().key()))
                for label, key in lines:
                    s = U.series_for(spec, key, fit)
                    if s is not None:
                        sf[label] = (s["t_s"], s["err_deg"])
                s = U.series_for(spec, {"name": U.GPS_FLOOR}, "-")
                if s is not None:
                    sf["GPS-bias floor"] = (s["t_s"], s["err_deg"])
                series[fit] = sf
            path = out / f"{spec.name}{'' if args.gps == 'l1' else '-' + args.gps}.png"
            R.plot_scenario(path, spec, series, f"{spec.name}: {spec.note}")
        print(f"plots: {out}/")
    return 0


def run_sweep(args) -> int:
    specs = _specs(args)
    fits = tuple(f for f in args.fits.split(",") if f)
    t0 = time.monotonic()
    orig = [original(x) for x in ORIGINAL_SWEEP_LEADS_S]
    mine = our_sweep()
    results = U.run(orig + mine + [ours(), gimbal_floor()], specs, args.seeds, fits, jobs=args.jobs,
                    label="sweep", fresh=args.fresh)
    agg = U.aggregate(results)
    print(f"# sweeps ({args.gps} GPS), {machine_line()}; {time.monotonic() - t0:.0f} s\n")
    print("## the original: RMS error (deg) vs lead\n")
    print(R.sweep_table(agg, specs, fits, [(f"{x:.2f}", original(x).name) for x in ORIGINAL_SWEEP_LEADS_S]))
    print("\n## ours: one parameter at a time around the defaults (RMS deg / cmd accel deg/s^2)\n")
    print(R.variant_table(agg, specs, fits, [("ours (defaults)", "ours")] +
                          [(c.label, c.name) for c in mine]))
    return 0


def run_real(args) -> int:
    from bench.tracking import real
    names = [s.strip() for s in args.real_scenarios.split(",") if s.strip()]
    specs = [U.SUITE_BY_NAME[n] for n in names]
    if args.optical:
        from bench.tracking.configs import optical
        res = real.compare_optical(specs, optical(), Path(args.plots), args.real_duration)
    else:
        res = real.compare(specs, ours(), Path(args.plots), args.real_duration)
    (Path(args.plots) / "real-vs-fast.json").write_text(json.dumps(
        [{k: v for k, v in r.items() if k != "rows"} for r in res], indent=1, default=str))
    bad = [r["scenario"] for r in res if not r["agree"]]
    print("real vs fast: " + ("all figures within tolerance" if not bad else f"DISAGREE on {', '.join(bad)}"))
    return 0


SOURCE_SCENARIOS = ("circle", "flyby")


def source_configs() -> list:
    """The beacon beside the other sources: ours on each, same defaults; ADS-B
    also with its own tuning (common/estimation/adsb_tuning.py) when present."""
    cfgs = [ours(), ours_on("mavlink", 5.0, label="ours, MAVLink GLOBAL_POSITION_INT 5 Hz")]
    try:
        from common.estimation.adsb_tuning import ADSB_ESTIMATOR
        cfgs += [ours_on("adsb", 1.0, label="ours, ADS-B 1 Hz (beacon tuning)"),
                 replace(ours_on("adsb", 1.0, ADSB_ESTIMATOR, "ours, ADS-B 1 Hz (ADS-B tuning)"),
                         name="ours-adsb-1hz-tuned")]
    except ImportError:
        pass
    return cfgs


def run_sources(args) -> int:
    names = [s.strip() for s in (args.scenarios or ",".join(SOURCE_SCENARIOS)).split(",") if s.strip()]
    specs = tuple(U.SUITE_BY_NAME[n] for n in names)
    fits = tuple(f for f in args.fits.split(",") if f)
    t0 = time.monotonic()
    cfgs = source_configs()
    results = U.run(cfgs + [gimbal_floor()], specs, args.seeds, fits, jobs=args.jobs,
                    label="sources", fresh=args.fresh)
    agg = U.aggregate(results)
    md: list[str] = []
    _print(f"# tracking with other telemetry sources: {len(specs)} scenarios x {args.seeds} seeds x "
           f"{len(fits)} fits\n{machine_line()}; {time.monotonic() - t0:.0f} s\n", md)
    rows = [("ours", "ours, MRS beacon v2 10 Hz")] + [(c.name, c.label) for c in cfgs[1:]] + \
        [(R.GIMBAL_FLOOR, "gimbal floor")]
    _print(R.detail_table(agg, fits, rows, {}, specs=specs), md)
    _print("\n" + R.floor_table(agg, specs), md)
    if args.markdown:
        Path(args.markdown).write_text("\n".join(md) + "\n")
    return 0


def main(args) -> int:
    if args.real:
        return run_real(args)
    if args.optical:
        from bench.tracking import optical_report
        return optical_report.run(args)
    if args.outages:
        from bench.tracking import outages
        return outages.run(args)
    if args.sources:
        return run_sources(args)
    if args.sweep:
        return run_sweep(args)
    return run_suite(args)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
