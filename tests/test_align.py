"""Field set-up cores (common/align/): the alignment solve, the sun's
position against published values, the survey's honest uncertainty, the
sightings file and the `tracker align` commands that need no bus."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pymap3d
import pytest

from common.align.solve import _base_angles
from common.align import (
    SUN_WARNING,
    Sighting,
    SurveyFix,
    SurveyParams,
    gm_mean_factor,
    read_sightings,
    sighting_csv_row,
    sighting_toml,
    solve_mount,
    sun_position,
    survey_enu,
    survey_fixes,
)
from common import topics as T
from common.geodesy import Site
from common.models.gps_error import GpsErrorConfig, GpsErrorModel
from common.pointing.mount import MountModel, MountParams

DEG = math.pi / 180.0
SITE = Site(47.397742, 8.545594, 488.0, "msl", 47.4)


def unit(az_deg, el_deg):
    a, e = az_deg * DEG, el_deg * DEG
    return (math.cos(e) * math.sin(a), math.cos(e) * math.cos(a), math.sin(e))


def synthetic(mp: MountParams, dirs, sigma_deg, rng, kind="direction"):
    """Sightings of directions (az, el deg) through mount `mp`, with on-sky noise sigma_deg."""
    m = MountModel(mp)
    out = []
    for i, (az, el) in enumerate(dirs):
        e, a = m.direction_to_shafts(unit(az, el))
        if rng is not None:
            e += rng.normal() * sigma_deg * DEG * mp.el_scale * mp.el_sign
            a += rng.normal() * sigma_deg * DEG / math.cos(el * DEG) * mp.az_scale * mp.az_sign
        out.append(Sighting("direction", e, a, name=f"s{i}", az_deg=az, el_deg=el, sigma_deg=sigma_deg))
    return out


GOOD_GEOMETRY = [(5, 1.0), (50, 12.0), (95, 3.0), (140, 35.0), (185, 2.0), (230, 20.0), (275, 5.0),
                 (320, 50.0)]
TRUE = MountParams(az_offset_rad=2.1, el_offset_rad=-0.03, tilt_east_rad=0.012, tilt_north_rad=-0.02)


# -- the model the solve fits is the mount model --------------------------------------------


def test_fit_model_equals_the_mount_model():
    rng = np.random.default_rng(3)
    for _ in range(50):
        te, tn = rng.uniform(-0.2, 0.2, 2)
        m = MountModel(MountParams(tilt_east_rad=te, tilt_north_rad=tn))
        u = rng.normal(size=(20, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        el, az = _base_angles(u, te, tn)
        for k in range(20):
            bx, by, bz = m.enu_to_base(u[k])
            assert el[k] == pytest.approx(math.atan2(bz, math.hypot(bx, by)), abs=1e-12)
            assert az[k] == pytest.approx(math.atan2(bx, by), abs=1e-12)


# -- the solve ------------------------------------------------------------------------------------


def test_solve_recovers_offsets_and_tilts_within_the_reported_sigmas():
    # GIVEN 8 sightings around the horizon, 0.05 deg of pointing noise, over 200 trials
    rng = np.random.default_rng(11)
    names = ("az_offset_rad", "el_offset_rad", "tilt_east_rad", "tilt_north_rad")
    z = {n: [] for n in names}
    stds = {n: [] for n in names}
    errs = {n: [] for n in names}
    for _ in range(200):
        res = solve_mount(synthetic(TRUE, GOOD_GEOMETRY, 0.05, rng), SITE, check_signs=False)
        # no geometry warning (a 2-D residual beyond 3.7 sigma, p = 0.1 %, may be flagged)
        assert res.ok and not [w for w in res.warnings if not w.startswith("sighting")], res.warnings
        for n in names:
            e = res.values[n] - getattr(TRUE, n)
            z[n].append(e / res.std[n])
            stds[n].append(res.std[n])
            errs[n].append(e)
    for n in names:
        zz = np.abs(np.array(z[n]))
        # THEN the error is within the reported 1-sigma about 68 % of the time, never beyond 4.5
        assert 0.58 <= np.mean(zz < 1.0) <= 0.80, (n, np.mean(zz < 1.0))
        assert zz.max() < 4.5
        # and the reported sigma is what the scatter is (the noise allows no better)
        ratio = np.std(errs[n]) / np.mean(stds[n])
        assert 0.75 <= ratio <= 1.3, (n, ratio)
        # 0.05 deg sightings give the parameters to a few hundredths of a degree
        assert np.mean(stds[n]) < 0.05 * DEG


def test_solve_accuracy_scales_with_the_noise_and_pointing_is_fixed():
    rng = np.random.default_rng(5)
    for sigma in (0.01, 0.1, 0.5):
        res = solve_mount(synthetic(TRUE, GOOD_GEOMETRY, sigma, rng), SITE, check_signs=False)
        for n in ("az_offset_rad", "el_offset_rad", "tilt_east_rad", "tilt_north_rad"):
            assert abs(res.values[n] - getattr(TRUE, n)) < 4.5 * res.std[n]
            assert res.std[n] < 1.2 * sigma * DEG
        # the fitted model points within ~sigma everywhere, not only at the sightings
        fit, true = MountModel(res.params), MountModel(TRUE)
        for az in range(0, 360, 30):
            for el in (0, 30, 60):
                e, a = true.direction_to_shafts(unit(az, el))
                d = np.asarray(fit.shafts_to_direction(e, a))
                off = math.degrees(math.acos(min(1.0, float(d @ np.asarray(unit(az, el))))))
                assert off < 3.0 * sigma


def test_solve_fits_encoder_scales_when_asked():
    true = MountParams(az_offset_rad=-0.4, el_offset_rad=0.02, tilt_east_rad=-0.005,
                       tilt_north_rad=0.008, az_scale=1.02, el_scale=0.97, az_sign=-1)
    rng = np.random.default_rng(9)
    res = solve_mount(synthetic(true, GOOD_GEOMETRY + [(60, 70.0), (200, 60.0)], 0.02, rng), SITE,
                      base=MountParams(az_sign=-1), fit_scale=True, check_signs=False)
    assert res.ok
    for n in ("az_scale", "el_scale", "az_offset_rad", "tilt_north_rad"):
        assert abs(res.values[n] - getattr(true, n)) < 4.5 * res.std[n], n
    assert res.std["el_scale"] < 0.002


def test_warns_when_all_sightings_are_at_one_azimuth():
    rng = np.random.default_rng(1)
    res = solve_mount(synthetic(TRUE, [(80, 2.0), (85, 10.0), (90, 25.0), (95, 4.0)], 0.05, rng), SITE,
                      check_signs=False)
    text = "\n".join(res.warnings)
    assert "tilt is not observable" in text and "azimuths at least 90 deg apart" in text
    assert res.unobservable, "the poorly determined combination is reported"
    combo, sd = max(res.unobservable, key=lambda c: c[1])
    assert "tilt" in combo and sd > 0.1
    # two sightings in one direction: nothing at all about the tilt across it
    res = solve_mount(synthetic(TRUE, [(90, 2.0), (90, 3.0)], 0.05, rng), SITE, check_signs=False)
    text = "\n".join(res.warnings)
    assert "tilt_east_rad is set by its prior" in text and "assumed level" in text


def test_reports_the_combination_a_single_landmark_cannot_determine():
    lat, lon, h = pymap3d.aer2geodetic(30.0, 1.0, 2000.0, SITE.lat_deg, SITE.lon_deg, SITE.alt_hae_m)
    m = MountModel(TRUE)
    u = SITE.geodetic_to_enu(lat, lon, h)
    e, a = m.direction_to_shafts(tuple(u / np.linalg.norm(u)))
    s = Sighting("landmark", e, a, name="church", lat_deg=float(lat), lon_deg=float(lon),
                 alt_m=float(SITE.hae_to_msl(h)))
    res = solve_mount([s], SITE, check_signs=False)
    text = "\n".join(res.warnings)
    assert "cannot determine" in text and "2 equations for 4 parameters" in text
    # without tilt (levelled), one landmark determines both offsets exactly
    res = solve_mount([s], SITE, fit_tilt=False, base=replace_tilt(TRUE), check_signs=False)
    assert res.values["az_offset_rad"] == pytest.approx(TRUE.az_offset_rad, abs=1e-9)
    assert not any("cannot determine" in w for w in res.warnings)


def replace_tilt(p):
    from dataclasses import replace
    return replace(p, az_offset_rad=0.0, el_offset_rad=0.0)


def test_warns_el_scale_needs_elevations_and_wrong_signs_and_outliers():
    rng = np.random.default_rng(2)
    flat = [(az, 2.0) for az in range(0, 360, 45)]
    res = solve_mount(synthetic(TRUE, flat, 0.05, rng), SITE, fit_scale=True, check_signs=False)
    assert any("el_scale needs references at different elevations" in w for w in res.warnings)
    # the mount's azimuth encoder counts anticlockwise, the config says +1
    flipped = MountParams(az_offset_rad=0.3, az_sign=-1)
    res = solve_mount(synthetic(flipped, GOOD_GEOMETRY, 0.05, rng), SITE)
    assert res.warnings[0].startswith("the signs look wrong: az_sign=-1, el_sign=1")
    # one bad sighting is named
    ss = synthetic(TRUE, GOOD_GEOMETRY, 0.05, rng)
    from dataclasses import replace
    ss[3] = replace(ss[3], az_shaft_rad=ss[3].az_shaft_rad + 1.0 * DEG)
    res = solve_mount(ss, SITE, check_signs=False)
    assert any("sighting 's3'" in w and "sigma" in w for w in res.warnings)
    worst = max(res.residuals, key=lambda r: r.normalised)
    assert worst.name == "s3"


def test_landmarks_and_sun_sightings_from_a_file():
    """The whole path without a person: a TOML file of landmarks and sun sightings."""
    rng = np.random.default_rng(4)
    m = MountModel(TRUE)
    blocks = []
    for name, (az, el, r) in {"church": (20, 1.5, 2500), "mast": (130, 3, 1800), "hill": (250, 2, 4000)}.items():
        lat, lon, h = pymap3d.aer2geodetic(az, el, r, SITE.lat_deg, SITE.lon_deg, SITE.alt_hae_m)
        u = SITE.geodetic_to_enu(lat, lon, h)
        e, a = m.direction_to_shafts(tuple(u / np.linalg.norm(u)))
        blocks.append(sighting_toml(Sighting("landmark", e + rng.normal() * 0.03 * DEG, a, name=name,
                                             lat_deg=float(lat), lon_deg=float(lon),
                                             alt_m=float(SITE.hae_to_msl(h)), sigma_deg=0.05)))
    for t in ("2025-06-21T06:30:00Z", "2025-06-21T11:00:00Z", "2025-06-21T16:30:00Z"):
        sp = sun_position(t, SITE.lat_deg, SITE.lon_deg)
        e, a = m.direction_to_shafts(tuple(sp.unit_enu()))
        blocks.append(sighting_toml(Sighting("sun", e, a + rng.normal() * 0.05 * DEG, t_utc=t,
                                             name=f"sun {t[11:16]}")))
    text = "[site]\nlat_deg = 47.397742\nlon_deg = 8.545594\nheight_m = 488.0\nheight_datum = \"msl\"\n" \
           "geoid_sep_m = 47.4\n" + "".join(blocks)
    sightings, site_table = read_sightings(text)
    assert len(sightings) == 6 and site_table["lat_deg"] == 47.397742
    res = solve_mount(sightings, SITE)
    assert res.ok and not res.warnings, res.warnings
    for n in ("az_offset_rad", "el_offset_rad", "tilt_east_rad", "tilt_north_rad"):
        assert abs(res.values[n] - getattr(TRUE, n)) < 4.5 * res.std[n]
    # the same as CSV
    import csv
    import io
    buf = io.StringIO()
    from common.align import CSV_COLUMNS
    wr = csv.DictWriter(buf, fieldnames=CSV_COLUMNS)
    wr.writeheader()
    for s in sightings:
        wr.writerow(sighting_csv_row(s))
    again, _ = read_sightings(buf.getvalue(), "csv")
    assert again == sightings


def test_sighting_file_errors_name_the_key():
    with pytest.raises(ValueError, match="sighting 1: colour: unknown key"):
        read_sightings('[[sighting]]\nkind = "sun"\ncolour = "red"\n')
    with pytest.raises(ValueError, match="needs lat_deg, lon_deg and alt_m"):
        read_sightings('[[sighting]]\nkind = "landmark"\nel_shaft_rad = 0.0\naz_shaft_rad = 0.0\n')
    s, _ = read_sightings('[[sighting]]\nkind = "direction"\naz_deg = 10.0\nel_deg = 2.0\n'
                          'el_shaft_deg = 1.5\naz_shaft_deg = -20.0\n')
    assert s[0].el_shaft_rad == pytest.approx(1.5 * DEG) and s[0].az_shaft_rad == pytest.approx(-20 * DEG)


# -- the sun against published values --------------------------------------------------------------


def test_sun_meeus_example_25a():
    # Meeus, Astronomical Algorithms (2nd ed.), example 25.a: 1992 October 13.0 TD (JD 2448908.5):
    # apparent longitude 199.90895 deg, RA 13h13m31.4s = 198.38083 deg, Dec -7 47' 06" = -7.78507 deg.
    t = (2448908.5 - 2440587.5) * 86400.0
    s = sun_position(t, 0.0, 0.0)
    assert s.apparent_longitude_deg == pytest.approx(199.90895, abs=0.001)
    assert s.right_ascension_deg == pytest.approx(198.38083, abs=0.001)
    assert s.declination_deg == pytest.approx(-7.78507, abs=0.001)


def test_sun_noaa_spreadsheet():
    # NOAA ESRL/GML solar calculator spreadsheet (NOAA_Solar_Calculations_day.xls), default row:
    # 2010-06-21 00:06 local at UTC-7, lat 40, lon -105: declination 23.4383706192869, equation of
    # time -1.71536757846953 min, true elevation -26.5537621191813, refraction 0.0115456865919242,
    # apparent elevation -26.5422164325893, azimuth 1.09867118388445 deg. Same algorithm: exact.
    s = sun_position("2010-06-21T07:06:00Z", 40.0, -105.0)
    assert s.declination_deg == pytest.approx(23.4383706192869, abs=1e-7)
    assert s.equation_of_time_min == pytest.approx(-1.71536757846953, abs=1e-6)
    assert s.el_true_deg == pytest.approx(-26.5537621191813, abs=1e-6)
    assert s.refraction_deg == pytest.approx(0.0115456865919242, abs=1e-7)
    assert s.el_deg == pytest.approx(-26.5422164325893, abs=1e-6)
    assert s.az_deg == pytest.approx(1.09867118388445, abs=1e-5)


@pytest.mark.parametrize("t, lat, lon, p_hpa, t_c, az, zen", [
    # NREL SPA paper (Reda & Andreas, NREL/TP-560-34302, 2008, Table A5.1): Golden CO,
    # 2003-10-17 12:30:30 UTC-7, 820 mbar, 11 C: topocentric zenith 50.11162, azimuth 194.34024
    ("2003-10-17T19:30:30Z", 39.742476, -105.1786, 820.0, 11.0, 194.34024, 50.11162),
    # NREL SPA values (as in the test suite of klausbrunner/solarpositioning): 1000 hPa, 20 C
    ("2012-12-22T12:00:00Z", -41.0, 0.0, 1000.0, 20.0, 359.08592, 17.5658),
    ("2012-12-22T12:00:00Z", -3.0, 0.0, 1000.0, 20.0, 180.790356, 20.4285),
    ("2015-06-12T13:34:11Z", -3.107, -60.025, 1000.0, 20.0, 51.608, 44.1425),
])
def test_sun_matches_spa(t, lat, lon, p_hpa, t_c, az, zen):
    s = sun_position(t, lat, lon, p_hpa, t_c)
    assert s.az_deg == pytest.approx(az, abs=0.01)
    assert 90.0 - s.el_deg == pytest.approx(zen, abs=0.01)


@pytest.mark.parametrize("t, longitude", [
    # USNO, "Earth's Seasons and Apsides" 2024: equinoxes and solstices (to the minute), where the
    # sun's apparent longitude is 0, 90, 180, 270 deg
    ("2024-03-20T03:06:00Z", 0.0), ("2024-06-20T20:51:00Z", 90.0),
    ("2024-09-22T12:44:00Z", 180.0), ("2024-12-21T09:20:00Z", 270.0),
])
def test_sun_at_the_equinoxes_and_solstices(t, longitude):
    s = sun_position(t, 0.0, 0.0)
    assert (s.apparent_longitude_deg - longitude + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=0.01)


def test_refraction_near_the_horizon():
    # the standard ~34' at the horizon, none above 85 deg, less in thin air
    s = sun_position("2010-06-21T07:06:00Z", 40.0, -105.0)
    from common.align import refraction_deg
    assert refraction_deg(0.0) == pytest.approx(1735.0 / 3600.0 * 283.0 / 283.0, rel=1e-9)
    assert 0.47 < refraction_deg(0.0) < 0.6
    assert refraction_deg(86.0) == 0.0
    assert refraction_deg(10.0, 700.0) < refraction_deg(10.0, 1010.0)
    assert s.refraction_deg > 0
    assert "solar filter" in SUN_WARNING


# -- the survey's honest uncertainty ----------------------------------------------------------------


def test_gm_mean_factor_closed_form():
    # continuous-time limit: g = 2 (tau/T) [1 - (tau/T)(1 - exp(-T/tau))]
    t = np.arange(6000) * 0.1
    tau, T = 60.0, 600.0
    want = 2 * tau / T * (1 - tau / T * (1 - math.exp(-T / tau)))
    assert gm_mean_factor(t, tau) == pytest.approx(want, rel=0.01)


def _coverage(cfg, seconds, params, seeds):
    z, sig, naive = [], [], []
    for seed in seeds:
        e = GpsErrorModel(cfg, seed=seed).errors(int(seconds * cfg.rate_hz))
        hacc = cfg.hacc_per_hdop_m * e.hdop
        r = survey_enu(e.t_s, e.error_enu_m, params, h_acc_m=hacc, v_acc_m=cfg.vertical_ratio * hacc,
                       hdop=e.hdop)
        s = np.array(r.sigma_enu_m)
        z.append(np.array(r.mean_enu_m) / s)      # the truth is 0: the mean is the error
        sig.append(s)
        naive.append([a.naive_sigma_m for a in r.axes])
    return np.abs(np.array(z)), np.array(sig), np.array(naive)


def test_survey_uncertainty_is_honest():
    # GIVEN the simulator's GPS error model (Gauss-Markov bias, 60 s / 90 s, plus white noise)
    cfg = GpsErrorConfig()
    matched = SurveyParams(prior_sigma_h_m=cfg.horizontal_sigma_m,
                           prior_sigma_v_m=cfg.horizontal_sigma_m * cfg.vertical_ratio)
    seeds = range(120)
    z600, s600, n600 = _coverage(cfg, 600.0, matched, seeds)
    z60, s60, _ = _coverage(cfg, 60.0, matched, seeds)
    # THEN the true error is within the reported 1-sigma about 68 % of the time (E, N, U pooled)
    for z in (z600, z60):
        assert 0.60 <= np.mean(z < 1.0) <= 0.76, np.mean(z < 1.0)
        assert np.mean(z < 2.0) >= 0.90
    # and averaging 10x longer does not shrink it by sqrt(10) (correlated errors): ~0.5, not 0.32
    ratio = np.mean(s600[:, :2]) / np.mean(s60[:, :2])
    assert 0.40 < ratio < 0.65, ratio
    # while s / sqrt(n) would claim some 30x too little
    assert np.mean(s600[:, 0]) > 20.0 * np.mean(n600[:, 0])
    # with the default prior (the receiver's reported h_acc: conservative in this model) it is
    # honest or conservative, never over-confident
    zd, _, _ = _coverage(cfg, 600.0, SurveyParams(), range(120, 200))
    assert 0.62 <= np.mean(zd < 1.0) <= 0.85


def test_survey_fixes_geodetic_pivot_offset_and_geoid():
    sc_site = Site(52.0, 5.0, 2.0, "msl", 43.0)
    truth_enu = np.array([3.0, -4.0, 1.5])
    cfg = GpsErrorConfig(outlier_prob=0.002)
    e = GpsErrorModel(cfg, seed=7).errors(3000)
    pos = truth_enu + e.error_enu_m
    lat, lon, hae = sc_site.enu_to_geodetic(pos)
    fixes = [SurveyFix(float(t), float(a), float(b), float(h), float(h) - 43.0, 2.7, 5.4, 0.9)
             for t, a, b, h in zip(e.t_s, lat, lon, hae)]
    fixes.append(SurveyFix(400.0, 52.0, 5.0, valid=False))
    res = survey_fixes(fixes, SurveyParams(pivot_offset_enu_m=(0.0, 0.0, -0.4)))
    assert res.height_datum == "hae" and res.geoid_sep_m == pytest.approx(43.0)
    assert any("without a valid 3D fix" in w for w in res.warnings)
    assert res.n_rejected > 0  # the multipath jumps
    got = sc_site.geodetic_to_enu(res.lat_deg, res.lon_deg, res.alt_hae_m)
    for k in range(3):
        assert abs(got[k] - truth_enu[k]) < 4.0 * res.axes[k].sigma_m
    piv = sc_site.geodetic_to_enu(res.pivot_lat_deg, res.pivot_lon_deg, res.pivot_height_m)
    assert piv - got == pytest.approx([0.0, 0.0, -0.4], abs=1e-3)
    # v1 fixes: MSL only, geoid separation unknown -> a warning, heights stay MSL
    v1 = [SurveyFix(f.t_s, f.lat_deg, f.lon_deg, math.nan, f.alt_msl_m, math.nan, math.nan, 0.9)
          for f in fixes[:600]]
    r1 = survey_fixes(v1)
    assert r1.height_datum == "msl" and any("geoid separation is unknown" in w for w in r1.warnings)
    assert any("less than 3 correlation times" in w for w in r1.warnings)


# -- the commands that need no bus ------------------------------------------------------------------


def test_cli_sight_and_solve_write_the_mount_table(tmp_path, capsys):
    from services import cli
    site = tmp_path / "site.toml"
    site.write_text("# the site\n[site]\nlat_deg = 47.397742   # surveyed\nlon_deg = 8.545594\n"
                    "height_m = 488.0\nheight_datum = \"msl\"\ngeoid_sep_m = 47.4\n\n[mount]\n"
                    "az_offset_rad = 0.0\n\n[travel]\nel_min_rad = -0.35\n")
    sights = tmp_path / "sightings.toml"
    m = MountModel(TRUE)
    for az, el in GOOD_GEOMETRY[:5]:
        e, a = m.direction_to_shafts(unit(az, el))
        assert cli.main(["align", "sight", "--direction", f"{az},{el}", "--shafts",
                         f"{math.degrees(e)},{math.degrees(a)}", "--sightings", str(sights),
                         "--name", f"d{az}", "-c", str(site)]) == 0
    out = capsys.readouterr().out
    assert "the current calibration points there" in out
    assert cli.main(["align", "solve", "--sightings", str(sights), "-c", str(site), "--save", str(site)]) == 0
    out = capsys.readouterr().out
    assert "RMS residual" in out and "az_offset_rad" in out
    t = tomllib.loads(site.read_text())
    assert t["mount"]["az_offset_rad"] == pytest.approx(TRUE.az_offset_rad, abs=1e-4)
    assert t["mount"]["tilt_north_rad"] == pytest.approx(TRUE.tilt_north_rad, abs=1e-4)
    assert t["site"]["lat_deg"] == 47.397742 and t["travel"]["el_min_rad"] == -0.35
    assert "# surveyed" in site.read_text()          # the rest of the file is kept
    assert (tmp_path / "site.toml.bak").exists()
    # the sun warning is printed when sighting the sun
    assert cli.main(["align", "sight", "--sun", "--time", "2025-06-21T10:00:00Z", "--shafts", "40,100",
                     "--sightings", str(tmp_path / "sun.csv")]) == 0
    assert "solar filter" in capsys.readouterr().err
    s, _ = read_sightings((tmp_path / "sun.csv").read_text(), "csv")
    assert s[0].kind == "sun" and s[0].t_utc == "2025-06-21T10:00:00Z"


def test_toml_edit_refuses_an_inline_table(tmp_path):
    from services.align.tomlfile import set_table
    p = tmp_path / "h.toml"
    p.write_text('site = { lat_deg = 1.0 }\n')
    with pytest.raises(ValueError, match="set these by hand"):
        set_table(p, "site", {"lat_deg": 2.0})
    assert p.read_text() == 'site = { lat_deg = 1.0 }\n'
    q = tmp_path / "new.toml"
    set_table(q, "site", {"lat_deg": 2.0, "height_datum": "hae"}, comments=["surveyed"])
    assert tomllib.loads(q.read_text()) == {"site": {"lat_deg": 2.0, "height_datum": "hae"}}


# -- through the services: survey the simulated beacon, sight it, apply a solve live ---------------


@pytest.mark.slow
def test_survey_sight_and_apply_through_the_services(procs, bus, tmp_path):
    from common.bus import wait_until
    from common.param_client import param_query
    radio = tmp_path / "radio.pty"
    # GIVEN the beacon standing still 1.5 m above the site origin (v2 frames: HAE and MSL heights)
    procs.start("sim", "beacon", "--scenario", "hover", "--link", str(radio), "--duration", "120",
                "--set", "trajectory.center_enu_m=[0.0,0.0,1.5]", "--set", "trajectory.drift_m=0.0",
                "--set", "frames.version=2", "--set", "frames.pattern='10hz'",
                "--set", "frames.firmware='ours'", name="sim-beacon")
    assert wait_until(radio.exists, 20), procs.dump()
    host = tmp_path / "site.toml"
    host.write_text(f'[ingest]\nport = "{radio}"\n\n[mount]\naz_sign = 1\n')
    procs.start("run", "ingest", "-c", str(host), name="ingest")
    procs.start("run", "pointing", name="pointing")
    assert bus.wait_for_alive(["sim-beacon", "ingest", "pointing"], 30), procs.dump()
    fixes = []
    bus.subscribe(T.RADIO_FIX, lambda m, k: fixes.append(m))
    assert wait_until(lambda: len(fixes) > 5, 15), procs.dump()
    # WHEN surveying for 6 s with the pivot 0.3 m below the beacon's antenna
    sv = procs.start("align", "survey", "--seconds", "6", "--pivot-offset=0,0,-0.3", "--write", str(host),
                     name="survey")
    assert sv.p.wait(60) == 0, procs.dump()
    out = sv.output()
    assert "1-sigma: E" in out and "less than 3 correlation times" in out
    # THEN [site] holds the pivot, within the reported (honest: a few m after 6 s) uncertainty
    t = tomllib.loads(host.read_text())
    assert t["ingest"]["port"] == str(radio) and t["mount"]["az_sign"] == 1   # the rest kept
    s = t["site"]
    assert s["height_datum"] == "hae" and s["geoid_sep_m"] == pytest.approx(43.0, abs=0.01)
    truth = Site(52.0, 5.0, 2.0, "msl", 43.0)
    got = truth.geodetic_to_enu(s["lat_deg"], s["lon_deg"], s["height_m"])
    assert abs(got[0]) < 12.0 and abs(got[1]) < 12.0 and abs(got[2] - 1.2) < 25.0
    assert "# tracker align: surveyed" in host.read_text()
    # a beacon sighting averages its fixes and records their uncertainty
    sights = tmp_path / "sightings.toml"
    sg = procs.start("align", "sight", "--beacon", "--seconds", "3", "--shafts", "0.5,10",
                     "--sightings", str(sights), "--name", "beacon on the tripod", name="sight")
    assert sg.p.wait(60) == 0, procs.dump()
    (b,), _ = read_sightings(sights.read_text())
    assert b.kind == "beacon" and b.pos_sigma_m > 1.0 and b.el_shaft_rad == pytest.approx(0.5 * DEG)
    # a solve applied live: the pointing service takes each parameter and reports it
    m = MountModel(TRUE)
    blocks = "".join(sighting_toml(Sighting("direction", *m.direction_to_shafts(unit(az, el)),
                                            az_deg=az, el_deg=el)) for az, el in GOOD_GEOMETRY)
    sfile = tmp_path / "solve.toml"
    sfile.write_text(blocks)
    sol = procs.start("align", "solve", "--sightings", str(sfile), "-c", str(host), "--apply", name="solve")
    assert sol.p.wait(60) == 0, procs.dump()
    assert "pointing.mount.az_offset_rad = 2.1" in sol.output()
    (r,) = param_query(bus, "pointing", "get")
    assert r["params"]["mount.az_offset_rad"] == pytest.approx(TRUE.az_offset_rad, abs=1e-6)
    assert r["params"]["mount.tilt_north_rad"] == pytest.approx(TRUE.tilt_north_rad, abs=1e-6)
    # and `align where --point` sends the camera to a direction through the new calibration
    wh = procs.start("align", "where", "--direction", "30,10", "--point", "-c", str(host), name="where")
    assert wh.p.wait(60) == 0, procs.dump()
    assert "pointing: manual: manual pointing by" in wh.output()
