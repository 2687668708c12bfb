"""Tables, target checks and plots of the tracking benchmark (no simulation here)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.tracking.configs import (ORIGINAL_RECOMMENDED_LEAD_S, ORIGINAL_SHIPPED_LEAD_S,
                                    ORIGINAL_SWEEP_LEADS_S, original)
from bench.tracking.suite import DYNAMIC, GPS_FLOOR, SUITE

SHIPPED = original(ORIGINAL_SHIPPED_LEAD_S).name
RECOMMENDED = original(ORIGINAL_RECOMMENDED_LEAD_S).name
GIMBAL_FLOOR = "floor-gimbal"


def oracle_leads(agg: dict, scenarios, fits) -> dict:
    """(scenario, fit) -> (best lead s, its config name), from the swept original
    configurations present in `agg` (all of the sweep grid must be there)."""
    out = {}
    for sc in scenarios:
        for fit in fits:
            best = None
            for lead in ORIGINAL_SWEEP_LEADS_S:
                a = agg.get((sc, original(lead).name, fit))
                if a is None:
                    best = None
                    break
                if best is None or a["rms_deg"] < best[2]:
                    best = (lead, original(lead).name, a["rms_deg"])
            if best is not None:
                out[(sc, fit)] = best[:2]
    return out


def _f(x, nd=2):
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def rms_table(agg: dict, fits, oracle: dict, ours: str = "ours", specs=SUITE) -> str:
    """One row per scenario and fit: RMS pointing error, degrees."""
    head = ("| scenario | fit | GPS-bias floor | gimbal floor | **ours** | original 0.3 s (shipped) | "
            "original 0.5 s (recommended) | original oracle (lead) | ours / oracle | ours / shipped |")
    lines = [head, "|" + "---|" * 10]
    for spec in specs:
        for fit in fits:
            g = agg.get((spec.name, GPS_FLOOR, "-"), {}).get("rms_deg")
            gf = agg.get((spec.name, GIMBAL_FLOOR, fit), {}).get("rms_deg")
            o = agg.get((spec.name, ours, fit), {}).get("rms_deg")
            s = agg.get((spec.name, SHIPPED, fit), {}).get("rms_deg")
            r = agg.get((spec.name, RECOMMENDED, fit), {}).get("rms_deg")
            orc = oracle.get((spec.name, fit))
            ov = agg.get((spec.name, orc[1], fit), {}).get("rms_deg") if orc else None
            lines.append(
                f"| {spec.name} | {fit} | {_f(g)} | {_f(gf)} | **{_f(o)}** | {_f(s)} | {_f(r)} | "
                f"{_f(ov)}{f' ({orc[0]:.2f} s)' if orc else ''} | "
                f"{_f(o / ov) if o and ov else '—'} | {_f(o / s) if o and s else '—'} |")
    return "\n".join(lines)


def detail_table(agg: dict, fits, configs: list[tuple[str, str]], oracle: dict, specs=SUITE) -> str:
    """Every figure of every configuration: RMS, p95, max, per axis, in FOV, lag, command."""
    head = ("| scenario | fit | configuration | RMS ° | p95 ° | max ° | el RMS ° | az RMS ° | "
            "in FOV % (worst seed) | lag s | cmd accel RMS °/s² | seeds |")
    lines = [head, "|" + "---|" * 12]
    for spec in specs:
        for fit in fits:
            rows = list(configs)
            orc = oracle.get((spec.name, fit))
            if orc:
                rows.append((orc[1], f"original oracle ({orc[0]:.2f} s)"))
            for name, label in rows:
                a = agg.get((spec.name, name, fit))
                if a is None:
                    continue
                lines.append(
                    f"| {spec.name} | {fit} | {label} | {_f(a['rms_deg'])} | {_f(a['p95_deg'])} | "
                    f"{_f(a['max_deg'])} | {_f(a.get('rms_el_deg'))} | {_f(a.get('rms_az_deg'))} | "
                    f"{_f(100 * a['in_fov'], 1)} ({_f(100 * a['in_fov_min'], 1)}) | "
                    f"{_f(a.get('lag_s'), 3)} | {_f(a.get('cmd_acc_rms_deg_s2'), 2)} | {a['n_seeds']} |")
    return "\n".join(lines)


def check_targets(agg: dict, fits, oracle: dict, ours: str = "ours", specs=SUITE) -> list[tuple[bool, str]]:
    """The issue's targets, each (met, text with the numbers)."""
    out = []
    for spec in specs:
        sc = spec.name
        for fit in fits:
            o = agg.get((sc, ours, fit))
            if o is None:
                continue
            orc = oracle.get((sc, fit))
            ov = agg.get((sc, orc[1], fit)) if orc else None
            s = agg.get((sc, SHIPPED, fit))
            g = agg.get((sc, GPS_FLOOR, "-"), {}).get("rms_deg", math.nan)
            where = f"{sc}/{fit}"
            if ov:
                lim = 0.7 if sc in ("degraded_link", "gps_trouble") else 1.1
                ok = o["rms_deg"] <= lim * ov["rms_deg"]
                out.append((ok, f"{where}: ours {o['rms_deg']:.2f}° <= {lim}x oracle original "
                                f"{ov['rms_deg']:.2f}° (= {lim * ov['rms_deg']:.2f}°; GPS-bias floor "
                                f"{g:.2f}°)"))
            if sc in DYNAMIC and s:
                ok = o["rms_deg"] <= 0.5 * s["rms_deg"]
                out.append((ok, f"{where}: ours {o['rms_deg']:.2f}° <= 0.5x shipped original "
                                f"{s['rms_deg']:.2f}° (= {0.5 * s['rms_deg']:.2f}°; GPS-bias floor "
                                f"{g:.2f}°{', below the floor: impossible' if 0.5 * s['rms_deg'] < g else ''})"))
            if sc != "gps_trouble":
                ok = o["in_fov"] >= 0.99
                gf = agg.get((sc, GPS_FLOOR, "-"), {}).get("in_fov", math.nan)
                out.append((ok, f"{where}: target in FOV {100 * o['in_fov']:.2f} % >= 99 % "
                                f"(worst seed {100 * o['in_fov_min']:.2f} %; a perfect gimbal on the "
                                f"GPS fix: {100 * gf:.1f} %{', so impossible' if gf < 0.99 else ''})"))
            if s:
                ok = o["cmd_acc_rms_deg_s2"] <= s["cmd_acc_rms_deg_s2"] * 1.0 + 1e-9
                out.append((ok, f"{where}: command accel RMS {o['cmd_acc_rms_deg_s2']:.2f} °/s² <= "
                                f"shipped original's {s['cmd_acc_rms_deg_s2']:.2f} °/s²"))
    return out


def floor_table(agg: dict, specs=SUITE) -> str:
    """The GPS-bias floor per scenario: RMS, p95, and the time in FOV of a perfect
    gimbal pointed at the GPS fix (true position + bias)."""
    lines = ["| scenario | GPS-bias floor RMS ° | p95 ° | max ° | in FOV of a perfect gimbal on the fix % |",
             "|---|---|---|---|---|"]
    for spec in specs:
        a = agg.get((spec.name, GPS_FLOOR, "-"))
        if a:
            lines.append(f"| {spec.name} | {_f(a['rms_deg'])} | {_f(a['p95_deg'])} | {_f(a['max_deg'])} | "
                         f"{_f(100 * a.get('in_fov', math.nan), 1)} |")
    return "\n".join(lines)


def sweep_table(agg: dict, specs, fits, cols: list[tuple[str, str]]) -> str:
    """RMS (deg) per scenario and fit (rows) for each configuration (columns); best in bold."""
    lines = ["| scenario | fit | " + " | ".join(c for c, _ in cols) + " |",
             "|" + "---|" * (2 + len(cols))]
    for spec in specs:
        for fit in fits:
            vals = [agg.get((spec.name, n, fit), {}).get("rms_deg") for _, n in cols]
            fin = [v for v in vals if v is not None]
            best = min(fin) if fin else None
            cells = [("**" + _f(v) + "**") if v is not None and v == best else _f(v) for v in vals]
            lines.append(f"| {spec.name} | {fit} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def variant_table(agg: dict, specs, fits, rows: list[tuple[str, str]]) -> str:
    """Per configuration (rows): RMS / cmd accel per scenario and fit (columns)."""
    cols = [(s.name, f) for s in specs for f in fits]
    lines = ["| configuration | " + " | ".join(f"{s} {f}" for s, f in cols) + " |",
             "|" + "---|" * (1 + len(cols))]
    for label, name in rows:
        cells = []
        for s, f in cols:
            a = agg.get((s, name, f))
            cells.append(f"{a['rms_deg']:.2f} / {a['cmd_acc_rms_deg_s2']:.2f}" if a else "—")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_scenario(path: Path, spec, series: dict, title: str) -> None:
    """One figure per scenario: total pointing error vs time, seed 0, per fit
    (series: {fit: {label: (t, err)}})."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fits = list(series)
    fig, axes = plt.subplots(len(fits), 1, figsize=(10, 3.2 * len(fits)), sharex=True, squeeze=False)
    styles = {"ours": dict(color="C0", lw=1.2, zorder=5),
              "original 0.3 s": dict(color="C3", lw=0.8, alpha=0.85),
              "original oracle": dict(color="C1", lw=0.8, alpha=0.9),
              "GPS-bias floor": dict(color="0.35", lw=0.9, ls="--"),
              "gimbal floor": dict(color="C2", lw=0.7, alpha=0.7)}
    for ax, fit in zip(axes[:, 0], fits):
        for i, (label, (t, e)) in enumerate(series[fit].items()):
            st = styles.get(label.split(" (")[0], dict(lw=0.8, alpha=0.85, color=f"C{i + 4}"))
            ax.plot(t, e, label=label, **st)
        ax.set_ylabel("error (°)")
        ax.set_title(f"{title} — gimbal fit {fit}", fontsize=10)
        ax.grid(alpha=0.3)
        top = max(np.percentile(e, 99.5) for t, e in series[fit].values())
        ax.set_ylim(0, max(1.0, 1.15 * top))
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
