"""The ADS-B source (pure parts): Beast framing/escapes/timestamps, Mode S
parity, pyModeS's documented example messages, CPR global and local
decoding against worked values, SBS lines, QNH, selection by ICAO and by
flight number, and the simulator's stream through the ingest core."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from common.codec.adsb import (BEAST_CLOCK_HZ, AdsbIngestCore, BeastFramer, CprTrack, beast_encode,
                               cpr_encode, encode_airborne_position, encode_identification,
                               encode_operational_status, encode_velocity, modes_crc,
                               parse_sbs_line, pressure_altitude_to_msl_m, sbs_line)
from common.estimation.target import TargetSelector

T0 = 1_790_000_000_000_000_000

# pyModeS's documented examples (the "1090 MHz riddle" book, pyModeS README / docs)
EVEN = "8D40621D58C382D690C8AC2863A7"     # airborne position, even, 38000 ft
ODD = "8D40621D58C386435CC412692AD6"      # the same aircraft, odd
IDENT = "8D4840D6202CC371C32CE0576098"    # identification: KLM1023
VELOCITY = "8D485020994409940838175B284F"  # ground speed 159 kt, track 182.88 deg, -832 ft/min


def test_mode_s_parity_of_the_documented_messages():
    for h in (EVEN, ODD, IDENT, VELOCITY):
        b = bytes.fromhex(h)
        assert modes_crc(b[:11]) == int.from_bytes(b[11:], "big")
    bad = bytearray.fromhex(EVEN)
    bad[6] ^= 0x04
    assert modes_crc(bytes(bad[:11])) != int.from_bytes(bad[11:], "big")


def test_beast_framing_escapes_timestamps_and_errors():
    payload = bytes.fromhex(EVEN)
    ticks = 0x1A1A00001A2B                # 0x1A bytes in the timestamp must be escaped
    fr = beast_encode(payload, ticks, signal=0x1A)
    assert fr.count(b"\x1a\x1a") == 4 and fr[:2] == b"\x1a\x33"     # 3 in the timestamp, the signal
    stream = (b"junk" + fr + beast_encode(bytes.fromhex("5D484FDEA248F5"), 5)       # a short frame
              + b"\x1a\x34" + bytes(21)                                               # status: skipped
              + fr[:11] + b"\x1a\x33" + fr[2:]                                        # cut short by a new frame
              + b"\x1a\x39garbage" + fr)                                              # an unknown type
    for cut in range(1, len(stream)):
        f = BeastFramer()
        got = f.feed(stream[:cut]) + f.feed(stream[cut:])
        assert [g.kind for g in got] == [0x33, 0x32, 0x33, 0x33], cut
        assert got[0].ticks == ticks and got[0].signal == 0x1A and got[0].payload == payload
        assert got[0].raw == fr and got[2].payload == payload
        assert f.escape_errors == 1 and f.other_types == 1 and f.bytes_discarded > 0


def test_documented_examples_decode_through_the_core():
    core = AdsbIngestCore("beast", receiver=(52.258, 3.918))
    feed = [(IDENT, 0), (VELOCITY, 0), (EVEN, 1 * BEAST_CLOCK_HZ), (ODD, 2 * BEAST_CLOCK_HZ)]
    fixes = []
    for k, (h, ticks) in enumerate(feed):
        fixes += core.feed(T0 + k * 10**9 + 1_000_000, beast_encode(bytes.fromhex(h), ticks)).fixes
    assert core.aircraft["4840d6"].callsign == "KLM1023"
    v = core.aircraft["485020"]
    assert v.geo_minus_baro_ft == 550.0
    gs = math.hypot(v.vel_enu[0], v.vel_enu[1]) / 0.514444
    assert gs == pytest.approx(159.2, abs=0.5)
    assert math.degrees(math.atan2(v.vel_enu[0], v.vel_enu[1])) % 360 == pytest.approx(182.88, abs=0.01)
    assert v.vel_enu[2] == pytest.approx(-832 * 0.3048 / 60)
    # the even/odd pair resolves globally (the odd message is the newer one)
    (f,) = fixes
    assert f.target_id == "40621d" and f.source == "adsb" and f.time_source == "receiver"
    assert f.lat_deg == pytest.approx(52.26578, abs=1e-5) and f.lon_deg == pytest.approx(3.93891, abs=1e-5)
    # 38000 ft pressure altitude at QNH 1013.25 is 11582.4 m; no GNSS difference known for this one
    assert f.alt_msl_m == pytest.approx(38000 * 0.3048, abs=0.01) and math.isnan(f.alt_hae_m)
    assert f.h_acc_m == pytest.approx(185.2 / 2)          # NUCp 7 (TC 11): HPL < 0.1 NM


def test_cpr_global_and_local_against_worked_values():
    # worked example (mode-s.org): the even frame above, YZ 93000, XZ 51372; the odd 74158, 50194.
    # Global, odd newer: j = floor(59*93000/2^17 - 60*74158/2^17 + 0.5) = floor(41.86 - 33.95 + 0.5) = 8;
    # lat_odd = 360/59 * (8 + 74158/2^17) = 6.1017 * 8.5658 = 52.26578; NL = 36;
    # m = floor(51372*35/2^17 - 50194*36/2^17 + 0.5) = 0 ... lon = 360/35 * (0 + 50194/2^17) = 3.93891
    t = CprTrack(ref=None)
    assert t.add(0.0, False, 93000, 51372) is None       # one message: not positioned
    lat, lon = t.add(1.0, True, 74158, 50194)
    assert lat == pytest.approx(52.26578, abs=1e-5) and lon == pytest.approx(3.93891, abs=1e-5)
    # local, against a reference within half a zone: the even frame alone ->
    # lat = 6 * (j + 93000/2^17), j = floor(52.258/6) + floor(0.5 + mod(52.258, 6)/6 - 93000/2^17) = 8
    # -> 6 * 8.70953 = 52.25720; NL(52.2572) = 36, dlon = 10, m = 0 -> 10 * 51372/2^17 = 3.91937
    t2 = CprTrack(ref=(52.258, 3.918))
    t2.last = (0.0, 52.258, 3.918)
    lat2, lon2 = t2.add(0.5, False, 93000, 51372)
    assert lat2 == pytest.approx(52.2572021484375, abs=1e-9) and lon2 == pytest.approx(3.91937255859375, abs=1e-9)
    # our encoder gives the same YZ/XZ back
    assert cpr_encode(52.2572021484375, 3.91937255859375, False) == (93000, 51372)


def test_cpr_pair_across_a_zone_boundary_does_not_resolve_until_a_good_pair():
    # NL changes at 51.8934 deg: an even frame north of it and an odd one south do not resolve
    t = CprTrack(ref=(51.9, 4.0))
    e = cpr_encode(51.8990, 4.0, False)
    o = cpr_encode(51.8880, 4.0, True)
    assert t.add(0.0, False, *e) is None
    assert t.add(1.0, True, *o) is None and t.unresolved == 1
    o2 = cpr_encode(51.8985, 4.0005, True)                 # the next odd one, north of the boundary
    lat, lon = t.add(2.0, True, *o2)
    assert lat == pytest.approx(51.8985, abs=1e-4) and lon == pytest.approx(4.0005, abs=1e-4)
    # a pair too far apart in time is not a pair
    t3 = CprTrack(ref=None)
    t3.add(0.0, False, *cpr_encode(52.0, 5.0, False))
    assert t3.add(11.0, True, *cpr_encode(52.0, 5.0, True)) is None


def test_cpr_pair_that_disagrees_with_the_receiver_is_refused():
    # a correct pair of an aircraft 2 deg (222 km) north of the receiver: fine; but a receiver
    # reference more than 180 NM away aliases the local decode: the pair is refused
    t = CprTrack(ref=(50.0, 5.0))
    t.add(0.0, False, *cpr_encode(52.0, 5.0, False))
    assert t.add(1.0, True, *cpr_encode(52.0, 5.0, True)) is not None
    far = CprTrack(ref=(46.5, 5.0))                         # 611 km: beyond local decoding's reach
    far.add(0.0, False, *cpr_encode(52.0, 5.0, False))
    assert far.add(1.0, True, *cpr_encode(52.0, 5.0, True)) is None and far.mismatched == 1


def test_beast_bad_parity_counted_and_beast_timestamps_map_to_our_clock():
    core = AdsbIngestCore("beast", receiver=(52.0, 5.0))
    rng = random.Random(2)
    fixes, true_t = [], {}
    ok = 0
    for k in range(40):
        t_true = k * 0.5
        fr = encode_airborne_position("4ca001", 52.0 + k * 1e-4, 5.0, 3000, odd=k % 2 == 1)
        if k == 7:
            fr = bytearray(fr)
            fr[5] ^= 0x01                                    # a bit error: parity fails
            fr = bytes(fr)
        else:
            ok += 1
        t_rx = T0 + int((t_true + 0.02 + rng.random() * 0.2) * 1e9)   # TCP delivery jitter
        out = core.feed(t_rx, beast_encode(fr, int(t_true * BEAST_CLOCK_HZ) + 12345)).fixes
        for f in out:
            true_t[id(f)] = T0 + int(t_true * 1e9)
        fixes += out
    assert core.crc_errors == 1 and core.messages_ok == ok
    # stamps follow the receiver's counter, not the jittered arrivals: stamp - true time is the
    # fastest delivery seen so far (20 ms + the least jitter), never the jitter of the message
    lag = [(f.t_sample_ns - true_t[id(f)]) * 1e-9 for f in fixes]
    assert all(0.02 - 1e-6 <= x <= 0.22 for x in lag)
    assert all(b <= a + 1e-9 for a, b in zip(lag, lag[1:]))
    assert lag[-1] < 0.03
    assert all(f.t_rx_ns >= f.t_sample_ns for f in fixes)


def test_sbs_lines_qnh_and_malformed_lines():
    core = AdsbIngestCore("sbs", qnh_hpa=1023.25)
    lines = [sbs_line(1, "4ca2b3", callsign="KLM1234"),
             sbs_line(4, "4ca2b3", gs_kt=100.0, track_deg=90.0, vr_fpm=600.0),
             "MSG,3,1,1,4CA2B3,1,2026/12/18,10:00:00.000,2026/12/18,10:00:00.000,,3000,,,52.10000,5.20000,,,0,0,0,0\r\n",
             "MSG,3,1,1,ZZZZZZ,1,,,,,,3000,,,52.1,5.2,,,0,0,0,0\r\n",        # not an ICAO address
             "MSG,3,1,1,4CA2B3,1,,,,,,3000,,,north,5.2,,,0,0,0,0\r\n",       # not a number
             "garbage without commas\r\n",
             "STA,,5,179,400AE7,10103,2008/11/28,14:58:51.153,2008/11/28,14:58:51.153,RM\r\n"]
    data = "".join(lines).encode()
    fixes = []
    for i in range(0, len(data), 13):
        fixes += core.feed(T0 + i, data[i:i + 13]).fixes
    (f,) = fixes
    assert core.malformed == 4
    assert f.target_id == "4ca2b3" and f.target_name == "KLM1234" and f.time_source == "receiver"
    assert f.lat_deg == 52.1 and f.lon_deg == 5.2
    assert f.alt_msl_m == pytest.approx(pressure_altitude_to_msl_m(3000, 1023.25))
    assert f.alt_msl_m - 3000 * 0.3048 == pytest.approx(82.3, abs=1.5)      # ~8 m per hPa
    assert f.vel_enu_mps == pytest.approx((100 * 0.514444, 0.0, 600 * 0.3048 / 60), abs=1e-6)
    with pytest.raises(ValueError, match="ICAO"):
        parse_sbs_line("MSG,3,1,1,XYZ,1,,,,,,3000,,,52.1,5.2,,,0,0,0,0")


def test_pressure_altitude_conversion():
    assert pressure_altitude_to_msl_m(0, 1013.25) == pytest.approx(0.0, abs=1e-6)
    assert pressure_altitude_to_msl_m(10000, 1013.25) == pytest.approx(3048.0, abs=1e-3)
    per_hpa = (pressure_altitude_to_msl_m(2000, 1023.25) - pressure_altitude_to_msl_m(2000, 1013.25)) / 10
    assert 8.0 < per_hpa < 8.8
    assert pressure_altitude_to_msl_m(2000, 1003.25) < 2000 * 0.3048


def test_gnss_height_and_learned_difference():
    core = AdsbIngestCore("beast", receiver=(52.0, 5.0))
    # TC 20: the GNSS height (HAE) is carried directly
    core.feed(T0, beast_encode(encode_airborne_position("aaaaaa", 52.01, 5.0, 1500 / 0.3048, False, tc=20)))
    (g,) = core.feed(T0 + 10**9, beast_encode(encode_airborne_position("aaaaaa", 52.01, 5.0, 1500 / 0.3048,
                                                                       True, tc=20))).fixes
    assert g.alt_hae_m == pytest.approx(1500, abs=1.0) and math.isnan(g.alt_msl_m)
    # baro + the aircraft's GNSS - baro difference (BDS 0,9) -> HAE; with NACp from TC 31
    core.feed(T0, beast_encode(encode_velocity("bbbbbb", 30.0, 40.0, 0.0, geo_minus_baro_ft=150)))
    core.feed(T0, beast_encode(encode_operational_status("bbbbbb", 10)))
    core.feed(T0, beast_encode(encode_airborne_position("bbbbbb", 52.02, 5.0, 2000, False)))
    (b,) = core.feed(T0 + 5 * 10**8, beast_encode(encode_airborne_position("bbbbbb", 52.02, 5.0, 2000,
                                                                           True))).fixes
    assert b.alt_hae_m == pytest.approx(2150 * 0.3048, abs=0.1) and b.h_acc_m == pytest.approx(5.0)
    assert b.vel_enu_mps[:2] == pytest.approx((30.0, 40.0), abs=0.3)


def test_selection_by_icao_and_by_flight_number_with_several_aircraft():
    core = AdsbIngestCore("beast", receiver=(52.0, 5.0))
    planes = {"4ca001": ("TRK001", 52.01), "4ca101": ("KLM1023", 52.05), "4ca102": ("EZY85MH", 51.95)}
    fixes = []
    for k in range(6):
        for icao, (cs, lat) in planes.items():
            t = T0 + k * 10**9
            if k == 0:
                core.feed(t, beast_encode(encode_identification(icao, cs)))
            fixes += core.feed(t, beast_encode(encode_airborne_position(icao, lat, 5.0, 5000, k % 2 == 1))).fixes
    assert {f.target_id for f in fixes} == set(planes)
    by_icao = TargetSelector("adsb", "4CA101")
    assert {f.lat_deg.__round__(2) for f in fixes if by_icao.matches(f.source, f.target_id, f.target_name)} == {52.05}
    by_flight = TargetSelector("adsb", "ezy85mh")
    chosen = [f for f in fixes if by_flight.matches(f.source, f.target_id, f.target_name)]
    assert chosen and all(f.target_id == "4ca102" for f in chosen)
    tg = {t.target_id: t for t in core.targets(T0 + 6 * 10**9, 6.0)}
    assert tg["4ca101"].target_name == "KLM1023" and tg["4ca101"].state == "airborne"
    assert tg["4ca001"].alt_msl_m == pytest.approx(5000 * 0.3048, abs=0.1)


def test_simulator_stream_positions_every_aircraft_near_truth():
    from common.models.scenario import load_scenario
    from common.models.adsb_traffic import FOLLOWED_ICAO, AdsbSim
    sc = load_scenario("adsb_approach")
    sim = AdsbSim(sc, T0)
    sim.advance(30.0)
    core = AdsbIngestCore("beast", receiver=(sc.site.lat_deg, sc.site.lon_deg))
    sbs = AdsbIngestCore("sbs")
    fixes, sfixes = [], []
    for t_arr, beast, line in sim.due(1e9):
        fixes += core.feed(T0 + int(t_arr * 1e9), beast).fixes
        sfixes += sbs.feed(T0 + int(t_arr * 1e9), line).fixes
    assert {f.target_id for f in fixes} == {a.icao for a in sim.aircraft}
    assert {f.target_id for f in sfixes} == {a.icao for a in sim.aircraft}
    mine = [f for f in fixes if f.target_id == FOLLOWED_ICAO]
    assert 20 <= len(mine) <= 31 and mine[-1].target_name == "TRK001"
    site = sc.site_obj
    traj = sc.make_trajectory()
    for f in mine:
        p = np.asarray(traj.state((f.t_sample_ns - T0) * 1e-9).pos_enu_m).reshape(3)
        e, n, u = site.geodetic_to_enu_tuple(f.lat_deg, f.lon_deg, f.alt_hae_m)
        assert math.hypot(e - p[0], n - p[1]) < 30.0 and abs(u - p[2]) < 30.0
    assert core.crc_errors == sim.link.stats.corrupted


def test_deploy_configs_for_the_sources_build_and_carry_the_adsb_tuning():
    from common.config import build, load_toml
    from common.estimation.adsb_tuning import ADSB_ESTIMATOR
    from services.estimator.service import EstimatorConfig
    from services.ingest.service import IngestConfig
    from tests.conftest import ROOT
    site = load_toml(ROOT / "deploy" / "config" / "site.toml").get("site", {})
    for name, source in (("adsb", "adsb"), ("mavlink", "mavlink")):
        t = load_toml(ROOT / "deploy" / "config" / f"{name}.toml")
        ing = build(IngestConfig, {**t["ingest"], "site": site}, "ingest")
        est = build(EstimatorConfig, {**t["estimator"], "site": site}, "estimator")
        assert ing.source == source and est.target_source == source
    est = build(EstimatorConfig, load_toml(ROOT / "deploy" / "config" / "adsb.toml")["estimator"], "estimator")
    assert est.filter == ADSB_ESTIMATOR


def test_adsb_fixes_through_the_tuned_filter_a_jump_is_gated_and_a_silence_coasts_then_loses():
    from common.estimation.adsb_tuning import ADSB_ESTIMATOR
    from common.estimation.ekf import TrackFilter
    from common.estimation.fixes import FixConverter
    from common.geodesy import Site
    site = Site(52.0, 5.0, 0.0)
    conv = FixConverter(site, 0.0)
    kf = TrackFilter(ADSB_ESTIMATOR)
    core = AdsbIngestCore("beast", receiver=(52.0, 5.0))
    core.feed(T0, beast_encode(encode_operational_status("4ca001", 9)))
    lat0, v_deg_s = 52.01, 50.0 / 111_250.0             # northbound at 50 m/s
    results = []
    for k in range(30):
        t = k * 1.0
        lat = lat0 + v_deg_s * t + (0.01 if k == 20 else 0.0)     # fix 20: 1.1 km off
        core.feed(T0 + int(t * 1e9), beast_encode(encode_velocity("4ca001", 0.0, 50.0, 0.0, 0)))
        for f in core.feed(T0 + int(t * 1e9) + 1000,
                           beast_encode(encode_airborne_position("4ca001", lat, 5.0, 3000, k % 2 == 1))).fixes:
            fi = conv.convert(f, None)
            results.append((k, kf.update_fix(fi, fi.t_sample_s)))
    assert kf.status == "tracking"
    gated = [(k, r.gate) for k, r in results if not r.accepted]
    assert gated == [(20, "mahalanobis")], gated
    t_last = (T0 * 1e-9) + 29.0
    assert kf.status_at(t_last + 2.0) == "tracking"            # a 2 s gap is normal for ADS-B
    assert kf.status_at(t_last + 4.0) == "coasting"
    assert kf.status_at(t_last + 21.0) == "lost"
