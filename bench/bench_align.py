"""Field set-up figures: alignment-solve accuracy vs sighting noise and
geometry, the survey's uncertainty coverage vs duration, and the sun
position against published references (and against NREL SPA through pvlib
over 2020-2030 when pvlib is importable). Prints figures; never passes or
fails.

    python -m bench.bench_align [--trials 200] [--seeds 150]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pymap3d

from common.align import Sighting, SurveyParams, solve_mount, sun_position, survey_enu
from common.geodesy import Site
from common.models.gps_error import GpsErrorConfig, GpsErrorModel
from common.pointing.mount import MountModel, MountParams

DEG = math.pi / 180.0
SITE = Site(47.397742, 8.545594, 488.0, "msl", 47.4)
TRUE = MountParams(az_offset_rad=2.1, el_offset_rad=-0.03, tilt_east_rad=0.012, tilt_north_rad=-0.02)
NAMES = ("az_offset_rad", "el_offset_rad", "tilt_east_rad", "tilt_north_rad")


def _unit(az, el):
    a, e = az * DEG, el * DEG
    return (math.cos(e) * math.sin(a), math.cos(e) * math.cos(a), math.sin(e))


def _geometries():
    around = [("direction", (az, el)) for az, el in ((5, 1), (50, 12), (95, 3), (140, 35), (185, 2),
                                                     (230, 20), (275, 5), (320, 50))]
    field = []
    for az, el, r in ((20, 1.5, 2500), (130, 3.0, 1800), (250, 2.0, 4000)):
        field.append(("landmark", pymap3d.aer2geodetic(az, el, r, SITE.lat_deg, SITE.lon_deg, SITE.alt_hae_m)))
    for t in ("2025-06-21T06:30:00Z", "2025-06-21T11:00:00Z", "2025-06-21T16:30:00Z"):
        field.append(("sun", t))
    sector = [("direction", (az, el)) for az, el in ((80, 2), (85, 10), (90, 25), (95, 4))]
    return {"8 around the horizon": around, "3 landmarks + 3 sun": field, "4 in one 15-deg sector": sector}


def _sightings(geom, sigma_deg, rng):
    m = MountModel(TRUE)
    out = []
    for kind, ref in geom:
        if kind == "direction":
            u = _unit(*ref)
            kw = dict(az_deg=ref[0], el_deg=ref[1])
        elif kind == "landmark":
            lat, lon, h = ref
            v = SITE.geodetic_to_enu(lat, lon, h)
            u = tuple(v / np.linalg.norm(v))
            kw = dict(lat_deg=float(lat), lon_deg=float(lon), alt_m=float(SITE.hae_to_msl(h)))
        else:
            u = tuple(sun_position(ref, SITE.lat_deg, SITE.lon_deg).unit_enu())
            kw = dict(t_utc=ref)
        e, a = m.direction_to_shafts(u)
        el = math.asin(max(-1.0, min(1.0, u[2])))
        e += rng.normal() * sigma_deg * DEG
        a += rng.normal() * sigma_deg * DEG / math.cos(el)
        out.append(Sighting(kind, e, a, sigma_deg=sigma_deg, **kw))
    return out


def _sky_error(params):
    fit, true = MountModel(params), MountModel(TRUE)
    errs = []
    for az in range(0, 360, 15):
        for el in (0, 15, 30, 45, 60, 75):
            u = np.asarray(_unit(az, el))
            e, a = true.direction_to_shafts(tuple(u))
            d = np.asarray(fit.shafts_to_direction(e, a))
            errs.append(math.degrees(math.acos(min(1.0, float(d @ u)))))
    errs = np.array(errs)
    return float(np.sqrt(np.mean(errs ** 2))), float(errs.max())


def bench_solve(trials: int) -> None:
    print("alignment solve: accuracy vs sighting noise (true: az_offset 120.3 deg, el_offset -1.72, "
          "tilt_e 0.69, tilt_n -1.15 deg)")
    print(f"  {'geometry':<24} {'sigma':>6} | {'RMS err az_off':>14} {'el_off':>8} {'tilt_e':>8} {'tilt_n':>8} | "
          f"{'reported':>8} {'1s cov':>6} | {'sky RMS':>8} {'sky max':>8} | geometry warned")
    rng = np.random.default_rng(1)
    for gname, geom in _geometries().items():
        for sigma in (0.01, 0.05, 0.1, 0.3):
            err = {n: [] for n in NAMES}
            std = {n: [] for n in NAMES}
            sky = []
            warned = 0
            for _ in range(trials):
                res = solve_mount(_sightings(geom, sigma, rng), SITE, check_signs=False)
                warned += any("geometry" in w or "not observable" in w for w in res.warnings)
                for n in NAMES:
                    err[n].append(res.values[n] - getattr(TRUE, n))
                    std[n].append(res.std[n])
                sky.append(_sky_error(res.params))
            rms = {n: math.degrees(float(np.sqrt(np.mean(np.square(err[n]))))) for n in NAMES}
            rep = math.degrees(float(np.mean([np.mean(std[n]) for n in NAMES])))
            cov = float(np.mean([np.mean(np.abs(np.array(err[n])) < np.array(std[n])) for n in NAMES]))
            sky = np.array(sky)
            print(f"  {gname:<24} {sigma:6.2f} | {rms['az_offset_rad']:14.4f} {rms['el_offset_rad']:8.4f} "
                  f"{rms['tilt_east_rad']:8.4f} {rms['tilt_north_rad']:8.4f} | {rep:8.4f} {cov:6.2f} | "
                  f"{float(np.sqrt(np.mean(sky[:, 0] ** 2))):8.4f} {float(np.mean(sky[:, 1])):8.4f} | "
                  f"{warned}/{trials}")
    print("  (deg; 'reported' = mean reported 1-sigma over the 4 parameters; sky = pointing error of "
          "the fitted model over a 15-deg grid up to 75 deg elevation)")


def bench_survey(seeds: int) -> None:
    cfg = GpsErrorConfig()
    matched = SurveyParams(prior_sigma_h_m=cfg.horizontal_sigma_m,
                           prior_sigma_v_m=cfg.horizontal_sigma_m * cfg.vertical_ratio)
    print(f"\nsurvey: GPS error model {cfg.cep_m} m CEP, bias tau {cfg.bias_tau_s:g}/{cfg.bias_tau_v_s:g} s, "
          f"{seeds} seeds per row")
    print(f"  {'duration':>8} {'prior':>8} | {'1s cov E,N,U':>12} {'2s cov':>6} | {'sigma_h':>7} "
          f"{'true RMS h':>10} {'naive':>7} {'n_eff':>6}")
    for dur in (30, 60, 120, 300, 600, 1200):
        for label, p in (("model", matched), ("h_acc", SurveyParams())):
            z, sh, nv, ne, eh = [], [], [], [], []
            for seed in range(seeds):
                e = GpsErrorModel(cfg, seed=seed).errors(int(dur * cfg.rate_hz))
                hacc = cfg.hacc_per_hdop_m * e.hdop
                r = survey_enu(e.t_s, e.error_enu_m, p, h_acc_m=hacc, v_acc_m=2 * hacc, hdop=e.hdop)
                z.append(np.array(r.mean_enu_m) / np.array(r.sigma_enu_m))
                sh.append(r.axes[0].sigma_m)
                nv.append(r.axes[0].naive_sigma_m)
                ne.append(r.n_eff)
                eh.append(r.mean_enu_m[0])
            z = np.abs(np.array(z))
            print(f"  {dur:7d}s {label:>8} | {np.mean(z < 1):12.3f} {np.mean(z < 2):6.3f} | "
                  f"{np.mean(sh):7.3f} {float(np.sqrt(np.mean(np.square(eh)))):10.3f} {np.mean(nv):7.4f} "
                  f"{np.mean(ne):6.1f}")
    print("  (m; prior 'model' = the simulator's true sigma, 'h_acc' = the receiver's reported accuracy; "
          "naive = s / sqrt(n))")


REFS = [
    ("Meeus ex. 25.a RA", lambda: sun_position((2448908.5 - 2440587.5) * 86400, 0, 0).right_ascension_deg, 198.38083),
    ("Meeus ex. 25.a Dec", lambda: sun_position((2448908.5 - 2440587.5) * 86400, 0, 0).declination_deg, -7.78507),
    ("NOAA sheet azimuth", lambda: sun_position("2010-06-21T07:06:00Z", 40, -105).az_deg, 1.09867118388445),
    ("NOAA sheet elevation", lambda: sun_position("2010-06-21T07:06:00Z", 40, -105).el_deg, -26.5422164325893),
    ("SPA paper zenith", lambda: 90 - sun_position("2003-10-17T19:30:30Z", 39.742476, -105.1786, 820, 11).el_deg,
     50.11162),
    ("SPA paper azimuth", lambda: sun_position("2003-10-17T19:30:30Z", 39.742476, -105.1786, 820, 11).az_deg,
     194.34024),
    ("SPA -41 lat zenith", lambda: 90 - sun_position("2012-12-22T12:00:00Z", -41, 0, 1000, 20).el_deg, 17.5658),
    ("SPA -41 lat azimuth", lambda: sun_position("2012-12-22T12:00:00Z", -41, 0, 1000, 20).az_deg, 359.08592),
    ("SPA Amazon zenith", lambda: 90 - sun_position("2015-06-12T13:34:11Z", -3.107, -60.025, 1000, 20).el_deg,
     44.1425),
    ("SPA Amazon azimuth", lambda: sun_position("2015-06-12T13:34:11Z", -3.107, -60.025, 1000, 20).az_deg, 51.608),
    ("USNO 2024 June solstice lambda", lambda: sun_position("2024-06-20T20:51:00Z", 0, 0).apparent_longitude_deg,
     90.0),
    ("USNO 2024 Sept equinox lambda", lambda: sun_position("2024-09-22T12:44:00Z", 0, 0).apparent_longitude_deg,
     180.0),
]


def bench_sun() -> None:
    print("\nsun position against published values (deg)")
    for name, f, want in REFS:
        got = f()
        print(f"  {name:<32} {got:12.6f} {want:12.6f} {got - want:+.5f}")
    try:
        import pandas as pd
        import pvlib
    except ImportError:
        print("  (pvlib not importable: no SPA sweep)")
        return
    print("  against NREL SPA (pvlib spa_python), 2020-2030 every 37 h, sun above 0.5 deg:")
    times = pd.date_range("2020-01-01", "2030-12-31", freq="37h", tz="UTC")
    for name, lat, lon in (("Zurich", 47.4, 8.55), ("Golden", 39.742476, -105.1786), ("Sydney", -33.87, 151.21),
                           ("Equator", 0.0, 0.0), ("Tromso", 69.65, 18.96), ("Ushuaia", -54.8, -68.3)):
        ref = pvlib.solarposition.spa_python(times, lat, lon, altitude=0, pressure=101000, temperature=10,
                                             delta_t=69)
        up = ref.apparent_elevation.values > 0.5
        seps = []
        for t, re, ra in zip(times[up], ref.apparent_elevation.values[up], ref.azimuth.values[up]):
            s = sun_position(t.to_pydatetime(), lat, lon, 1010, 10)
            a, b = np.asarray(s.unit_enu()), np.asarray(_unit(ra, re))
            seps.append(math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), a @ b)))
        seps = np.array(seps)
        print(f"    {name:<8} n={seps.size:5d}  max {seps.max():.4f}  RMS {float(np.sqrt(np.mean(seps ** 2))):.4f}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, default=200, help="solves per row")
    p.add_argument("--seeds", type=int, default=150, help="GPS seeds per survey row")


def main(args) -> int:
    t0 = time.monotonic()
    bench_solve(args.trials)
    bench_survey(args.seeds)
    bench_sun()
    print(f"\n({time.monotonic() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    add_arguments(ap)
    raise SystemExit(main(ap.parse_args()))
