"""`tracker bench tracking --optical`: the camera in the loop vs GPS-only, on the
suite's seven scenarios and the optical ones, against issue 16's targets.

Runs (cached like the rest of the benchmark): ours (GPS-only) and optical on
the optical suite (the seven + clouds 5 s / 20 s, sun, birds, a second
aircraft); ours on the dual-frequency suite (the reference: what perfect
position knowledge gives); the latency-jitter sensitivity on the circle."""

from __future__ import annotations

import time
from pathlib import Path

from bench.machine import machine_line
from bench.tracking import optical as O
from bench.tracking import suite as U
from bench.tracking.configs import optical, ours
from bench.tracking.report import _f

SEVEN = tuple(s.name for s in U.SUITE)
JITTERS_S = (0.0, 0.01, 0.02, 0.05)
LATENCIES_S = ((0.05, 0.15), (0.15, 0.35))
RATIO_SCENARIOS = ("hover", "circle", "flyby")


def jitter_configs():
    out = []
    for j in JITTERS_S:
        if j:
            out.append(optical(name=f"optical[jitter={j}]", label=f"stamp jitter {j * 1000:.0f} ms",
                               stamp_jitter_s=j))
    for lo, hi in LATENCIES_S[1:]:
        out.append(optical(name=f"optical[latency={lo}-{hi}]",
                           label=f"detection latency {lo * 1000:.0f}-{hi * 1000:.0f} ms",
                           latency_min_s=lo, latency_max_s=hi))
    out.append(optical(name="optical[12.5fps]", label="12.5 frames/s", frame_rate_hz=12.5))
    return out


# the 20 s cloud's floor: the bias estimate replaced at the cloud's start (t = 30 s) by the
# exact GPS-track error, then predicted as the filter predicts it (bench/tracking/optical.py)
ORACLE_SCENARIOS = ("cloud_20s",)
ORACLE = optical(name="optical[oracle bias]", label="oracle: the exact GPS-track error at the cloud's start",
                 oracle_bias_at_s=30.0)

REAL = optical(name="optical[real detector]", label="real detector on rendered 320x180 frames, 12.5 fps",
               detector="real", frame_rate_hz=12.5)
REAL_MODEL = "optical[12.5fps]"
# the real detector with birds in its frames: random crossings (the renderer's, docs/simulators.md),
# what the fast path's merged-detection model stands in for
REAL_BIRDS = optical(name="optical[real detector, birds]",
                     label="real detector, 20 random bird crossings in 60 s", detector="real",
                     frame_rate_hz=12.5, real_birds=20)


def run(args) -> int:
    fits = tuple(f for f in args.fits.split(",") if f)
    names = [s.strip() for s in args.scenarios.split(",") if s.strip()] if args.scenarios else None
    specs = tuple(s for s in U.OPTICAL_SUITE if names is None or s.name in names)
    l1l5 = tuple(s for s in U.SUITE_L1L5 if s.name in {x.name for x in specs})
    t0 = time.monotonic()
    plain = tuple(s for s in specs if s.name not in ORACLE_SCENARIOS)
    clouds = tuple(s for s in specs if s.name in ORACLE_SCENARIOS)
    res = U.run([ours(), optical()], plain, args.seeds, fits, jobs=args.jobs, label="optical",
                fresh=args.fresh) if plain else []
    if clouds:
        res += U.run([ours(), optical(), ORACLE], clouds, args.seeds, fits, jobs=args.jobs,
                     label="optical, 20 s cloud with its oracle", fresh=args.fresh)
    agg = U.aggregate(res)
    ref = U.aggregate(U.run([ours()], l1l5, args.seeds, fits, jobs=args.jobs, label="l1l5 reference",
                            gps_floor=False, fresh=args.fresh)) if l1l5 else {}
    jit_specs = tuple(s for s in specs if s.name == "circle")
    jit = U.aggregate(U.run(jitter_configs() + [REAL, REAL_BIRDS], jit_specs, args.seeds, fits, jobs=args.jobs,
                            label="jitter, real detector", gps_floor=False,
                            fresh=args.fresh)) if jit_specs else {}
    em = O.load_error_model()
    md: list[str] = []

    def p(x=""):
        print(x)
        md.append(x)

    p(f"# optical fusion ({len(specs)} scenarios x {args.seeds} seeds x {len(fits)} gimbal fits)")
    p(f"{machine_line()}; run {time.monotonic() - t0:.0f} s (jobs {args.jobs}; cached results reused)")
    p(f"detector error model: {em.name}" + (
        " -- PROVISIONAL (bench/tracking/optical.py), not the optical service's calibrated model"
        if em.name == "provisional" else ""))
    p()
    p("## RMS pointing error vs truth, degrees (pooled over seeds), and in frame")
    p()
    p("| scenario | fit | GPS-only ° | l1l5 ref ° | **optical** ° | target ° | optical / GPS-only | "
      "in frame, GPS-only table %: l1l5 / optical (worst seed) | in frame at commanded zoom % "
      "(worst seed) | floor: perfect estimate, same zoom % (worst seed) | "
      "apparent size vs GPS-only rule: achieved (hindsight bound) | locked % | bearings fused: on a distractor; "
      "merged (pulled toward one, on the target) |")
    p("|" + "---|" * 13)
    targets = []
    for spec in specs:
        for fit in fits:
            g = agg.get((spec.name, "ours", fit), {})
            o = agg.get((spec.name, "optical", fit), {})
            r = ref.get((spec.name, "ours", fit), {})
            tgt = 1.15 * max(0.65, r["rms_deg"]) if r else None
            if spec.name in SEVEN and o and r:
                targets.append((o["rms_deg"] <= tgt,
                                f"{spec.name}/{fit}: optical {o['rms_deg']:.2f}° <= 1.15 x max(0.65, "
                                f"l1l5 {r['rms_deg']:.2f}) = {tgt:.2f}°"))
                need = min(0.995, r["in_fov"] - 0.005)
                targets.append((o["in_fov_gps_table"] >= need,
                                f"{spec.name}/{fit}: in frame at the GPS-only table "
                                f"{100 * o['in_fov_gps_table']:.2f} % >= {100 * need:.2f} %"))
                targets.append((o["in_fov"] >= 0.99,
                                f"{spec.name}/{fit}: in frame at the commanded zoom "
                                f"{100 * o['in_fov']:.2f} % >= 99 %" + (
                                    f" (floor, a perfect estimate at the same zoom: "
                                    f"{100 * o['in_fov_perfect']:.2f} %)" if "in_fov_perfect" in o else "")))
            if spec.name in RATIO_SCENARIOS and o:
                hb = o.get("apparent_ratio_hindsight")
                note = ""
                if hb is not None:
                    note = (f" (hindsight bound at >= {100 * U.HINDSIGHT_IN_FRAME:.0f} % in frame: "
                            f"{hb:.2f}x" + (", below 2x: no zoom reaches the target here" if hb < 2.0 else "") +
                            f"; the tele end throughout: {o['apparent_ratio_tele']:.2f}x at "
                            f"{100 * o['in_fov_tele']:.1f} % in frame)")
                targets.append((o["apparent_ratio"] >= 2.0,
                                f"{spec.name}/{fit}: apparent size {o['apparent_ratio']:.2f}x the "
                                f"GPS-only rule's >= 2x" + note))
            if not o:
                continue
            p(f"| {spec.name} | {fit} | {_f(g.get('rms_deg'))} | {_f(r.get('rms_deg'))} | "
              f"**{_f(o['rms_deg'])}** | {_f(tgt)} | {_f(o['rms_deg'] / g['rms_deg']) if g else '—'} | "
              f"{_f(100 * r['in_fov'], 1) if r else '—'} / {_f(100 * o['in_fov_gps_table'], 1)} "
              f"({_f(100 * o['in_fov_gps_table_min'], 1)}) | {_f(100 * o['in_fov'], 1)} "
              f"({_f(100 * o['in_fov_min'], 1)}) | "
              f"{_f(100 * o['in_fov_perfect'], 1) if 'in_fov_perfect' in o else '—'} "
              f"({_f(100 * o['in_fov_perfect_min'], 1) if 'in_fov_perfect_min' in o else '—'}) | "
              f"{_f(o['apparent_ratio'])}x ({_f(o.get('apparent_ratio_hindsight'))}x) | "
              f"{_f(100 * o['locked_frac'], 1)} | {o.get('n_distractor_fused', 0)} of "
              f"{o.get('n_distractor', 0)}; {o.get('n_merged_fused', 0)} of {o.get('n_merged', 0)} merged" +
              (f", <= {o['merged_max_err_px']:.1f} px off" if o.get("merged_max_err_px") else "") +
              f" (+{o.get('n_false_fused', 0)} of {o.get('n_false', 0)} false) |")
    p()
    p("## The locked zoom's size against its bounds (every scenario)")
    p()
    p(f"Hindsight bound: per run, the largest mean apparent size any zoom schedule could take while "
      f"keeping the aircraft in frame on >= {100 * U.HINDSIGHT_IN_FRAME:.0f} % of the ticks, given that "
      "run's own boresight errors (bench/tracking/scoring.py hindsight_zoom_bound: each tick at the "
      "largest size that keeps it in frame, up to the tele end, the lens moved instantly; the ticks "
      "given up chosen where the tele end gains most). An upper bound on any zoom, causal or not.")
    p()
    p("| scenario | fit | achieved (worst seed) | hindsight bound (worst seed) | achieved / bound | "
      "the tele end throughout | in frame at the tele end % |")
    p("|---|---|---|---|---|---|---|")
    for spec in specs:
        for fit in fits:
            o = agg.get((spec.name, "optical", fit), {})
            if not o or "apparent_ratio_hindsight" not in o:
                continue
            p(f"| {spec.name} | {fit} | {_f(o['apparent_ratio'])}x ({_f(o.get('apparent_ratio_min'))}x) | "
              f"{_f(o['apparent_ratio_hindsight'])}x ({_f(o.get('apparent_ratio_hindsight_min'))}x) | "
              f"{_f(o['apparent_ratio'] / o['apparent_ratio_hindsight'])} | "
              f"{_f(o.get('apparent_ratio_tele'))}x | {_f(100 * o.get('in_fov_tele', float('nan')), 1)} |")
    p()
    occl = [s for s in specs if s.scene.clouds]
    if occl:
        p("## Occlusions (clouds)")
        p()
        p("| scenario | fit | largest setpoint step in 0.2 s °: optical (GPS-only) | error in the "
          "occlusion, RMS °: optical / GPS-only | optical below GPS-only for, s: min / mean over seeds | "
          "floor: the exact bias at the cloud's start, below GPS-only for, s: min / mean |")
        p("|---|---|---|---|---|---|")
        for spec in occl:
            a0, dur = spec.scene.clouds[0]
            for fit in fits:
                o = agg.get((spec.name, "optical", fit), {})
                g = agg.get((spec.name, "ours", fit), {})
                q = agg.get((spec.name, ORACLE.name, fit), {})
                if not o:
                    continue
                p(f"| {spec.name} | {fit} | {_f(o.get('occl_step_max_deg'))} "
                  f"({_f(g.get('occl_step_max_deg'))}) | {_f(o.get('occl_rms_deg'))} / "
                  f"{_f(o.get('occl_gps_rms_deg'))} | {_f(o.get('occl_below_gps_s_min'), 0)} / "
                  f"{_f(o.get('occl_below_gps_s_mean'), 1)} of {dur:.0f} | " +
                  (f"{_f(q.get('occl_below_gps_s_min'), 0)} / {_f(q.get('occl_below_gps_s_mean'), 1)}"
                   if q else "—") + " |")
                if dur <= 6:
                    targets.append((o.get("occl_step_max_deg", 99) <= 1.0,
                                    f"{spec.name}/{fit}: no setpoint step above 1° within 0.2 s "
                                    f"(largest {o.get('occl_step_max_deg', float('nan')):.2f}°)"))
                else:
                    targets.append((o.get("occl_below_gps_s_min", 0) >= 10,
                                    f"{spec.name}/{fit}: error below GPS-only for >= 10 s of the "
                                    f"occlusion (every seed; worst {o.get('occl_below_gps_s_min', 0):.0f} s" +
                                    (f"; floor, the exact bias at the cloud's start: worst "
                                     f"{q.get('occl_below_gps_s_min', 0):.0f} s" if q else "") + ")"))
        p()
    for spec in specs:
        for fit in fits:
            o = agg.get((spec.name, "optical", fit), {})
            if o:
                targets.append((o.get("n_distractor_fused", 0) == 0,
                                f"{spec.name}/{fit}: no distractor bearing fused "
                                f"({o.get('n_distractor_fused', 0)} of {o.get('n_distractor', 0)} detections "
                                "nearer a distractor than the target" +
                                (f"; {o.get('n_merged_fused', 0)} merged detections fused, on the target, "
                                 f"<= {o['merged_max_err_px']:.1f} px off it, as the real detector gives them"
                                 if o.get("n_merged") else "") + ")"))
    if jit:
        p("## Sensitivity: capture-time stamp jitter, detection latency, frame rate (circle)")
        p()
        p("| configuration | fit | RMS ° | in frame at commanded zoom % | apparent size ratio |")
        p("|---|---|---|---|---|")
        rows = [("optical (defaults: no stamp jitter, 50-150 ms, 25 fps)", "optical")] + \
            [(c.label, c.name) for c in jitter_configs()]
        for label, name in rows:
            for fit in fits:
                a = (agg if name == "optical" else jit).get(("circle", name, fit))
                if a:
                    p(f"| {label} | {fit} | {_f(a['rms_deg'])} | {_f(100 * a['in_fov'], 1)} | "
                      f"{_f(a['apparent_ratio'])}x |")
        p()
    if jit:
        p("## The real detector vs the error model (circle, 12.5 fps)")
        p()
        p("The renderer draws every frame (common/models/camera_render.py, 320x180, JPEG round "
          "trip) and the optical service's own cores (common/optical: detector and lock, fed the "
          "track prior) decide; against the fast path's error model at the same frame rate.")
        p()
        p("| fit | error model RMS ° | real detector RMS ° | difference ° | allowed ° | frames found / "
          "on target / off target | in frame at commanded zoom %: model / real |")
        p("|---|---|---|---|---|---|---|")
        for fit in fits:
            a, b = jit.get(("circle", REAL_MODEL, fit)), jit.get(("circle", REAL.name, fit))
            if not (a and b):
                continue
            tol = max(0.1, 0.15 * a["rms_deg"])
            diff = abs(b["rms_deg"] - a["rms_deg"])
            p(f"| {fit} | {_f(a['rms_deg'])} | {_f(b['rms_deg'])} | {_f(diff)} | {_f(tol)} | "
              f"{b.get('n_real_found', 0)} / {b.get('n_real_on_target', 0)} / "
              f"{b.get('n_real_off_target', 0)} | {_f(100 * a['in_fov'], 1)} / {_f(100 * b['in_fov'], 1)} |")
            targets.append((diff <= tol, f"circle/{fit}: real detector {b['rms_deg']:.2f}° vs error model "
                                         f"{a['rms_deg']:.2f}° within max(0.1°, 15 %) = {tol:.2f}°"))
            targets.append((b.get("n_real_off_target", 0) == 0,
                            f"circle/{fit}: real detector: no frame found off the target "
                            f"({b.get('n_real_off_target', 0)})"))
        for fit in fits:
            c = jit.get(("circle", REAL_BIRDS.name, fit))
            if not c:
                continue
            p(f"| {fit}, with birds ({REAL_BIRDS.label}) | — | {_f(c['rms_deg'])} | — | — | "
              f"{c.get('n_real_found', 0)} / {c.get('n_real_on_target', 0)} / {c.get('n_real_off_target', 0)}; "
              f"merged (pulled > 3 sigma toward a bird) {c.get('n_real_merged', 0)}, <= "
              f"{c.get('real_merged_max_pull_px', 0.0):.2f} px in a {O.OpticalScene().real_width_px} px wide frame, fused "
              f"{c.get('n_merged_fused', 0)}; off target fused {c.get('n_distractor_fused', 0)} | "
              f"— / {_f(100 * c['in_fov'], 1)} |")
            targets.append((c.get("n_distractor_fused", 0) == 0,
                            f"circle/{fit}: real detector with birds: no bearing off the target fused "
                            f"({c.get('n_distractor_fused', 0)} of {c.get('n_real_off_target', 0)} off; "
                            f"{c.get('n_real_merged', 0)} merged frames)"))
        p()
    p("## Summary for the README (fast fit)")
    p()
    p("| scenario | GPS-only ° | dual-frequency reference ° | **with the camera** ° | in frame at the "
      "GPS-only table %: GPS-only / camera | in frame at the commanded zoom %: camera / floor (perfect "
      "estimate) | apparent size with the locked zoom (hindsight bound) |")
    p("|---|---|---|---|---|---|---|")
    for spec in specs:
        g = agg.get((spec.name, "ours", "fast"), {})
        o = agg.get((spec.name, "optical", "fast"), {})
        r = ref.get((spec.name, "ours", "fast"), {})
        if not o:
            continue
        p(f"| {spec.name} | {_f(g.get('rms_deg'))} | {_f(r.get('rms_deg'))} | **{_f(o['rms_deg'])}** | "
          f"{_f(100 * g['in_fov'], 1) if g else '—'} / {_f(100 * o['in_fov_gps_table'], 1)} | "
          f"{_f(100 * o['in_fov'], 1)} / {_f(100 * o.get('in_fov_perfect', float('nan')), 1)} | "
          f"{_f(o['apparent_ratio'])}x ({_f(o.get('apparent_ratio_hindsight'))}x) |")
    p()
    p("## Targets (issue 16)")
    p()
    for ok, text in targets:
        p(f"- [{'x' if ok else ' '}] {text}")
    if args.markdown:
        Path(args.markdown).write_text("\n".join(md) + "\n")
        print(f"\nmarkdown: {args.markdown}")
    return 0
