"""`tracker align`: field set-up (docs/field-setup.md).

    tracker align survey --seconds 600 [--write site.toml] [--pivot-offset E,N,U]
        average the beacon's fixes (radio/fix) with the beacon on the tripod; print the
        position with an honest uncertainty (GPS errors are correlated over tens of
        seconds: 10 minutes is ~5 independent samples, not 6000) and write the gimbal
        pivot (surveyed point + offset) as the [site] table of a host config file
    tracker align sight (--landmark LAT,LON,ALT | --sun | --beacon | --direction AZ,EL)
                        --sightings FILE [--name NAME] [--shafts EL_DEG,AZ_DEG]
        read the gimbal's shaft angles (gimbal/feedback, averaged) while the camera's
        crosshair is on the reference, and append a sighting to FILE (.toml or .csv)
    tracker align solve --sightings FILE -c site.toml [--fit-scale] [--apply] [--save FILE]
        fit the mount model (azimuth and elevation offsets, base tilt, optionally encoder
        scales); print residuals per sighting, parameter sigmas and warnings about what
        the geometry cannot determine; --apply sets the result (the whole [mount] table)
        live on the pointing service (which applies and keeps it), --save writes the
        [mount] table
    tracker align where (--landmark LAT,LON,ALT | --sun | --direction AZ,EL) -c site.toml [--point]
        the reference's azimuth/elevation from the site (and the shaft angles the
        current calibration gives); --point sends the camera there (tracker point)

Negative numbers in a triple need '=': --landmark=-33.86,151.21,20.
Sightings of the sun: never without a solar filter (see the warning it prints).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

from common import align as A
from common import config as C
from common import topics as T
from common.bus import Bus, add_bus_arguments, bus_config_from_args, open_session
from common.geodesy import Site
from common.pointing.mount import MountModel, MountParams
from services.align.tomlfile import set_table

DEG = math.pi / 180.0


def _numbers(n: int, what: str):
    """An argparse type: `n` comma-separated numbers."""
    def parse(s: str) -> tuple:
        try:
            v = tuple(float(x) for x in s.split(","))
        except ValueError:
            v = ()
        if len(v) != n:
            raise argparse.ArgumentTypeError(f"{s!r}: expected {what} numbers "
                                             f"{','.join('abc'[:n])}")
        return v
    return parse


_triple = _numbers(3, "three")
_pair = _numbers(2, "two")


def _reference_args(p, with_beacon: bool) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--landmark", type=_triple, metavar="LAT,LON,ALT",
                   help="a surveyed landmark (deg, deg, m above --datum)")
    g.add_argument("--sun", action="store_true", help="the sun now (or at --time)")
    if with_beacon:
        g.add_argument("--beacon", action="store_true",
                       help="the beacon held still at a distance (its fixes averaged for --seconds)")
    g.add_argument("--direction", type=_pair, metavar="AZ,EL", help="a known direction (deg)")
    p.add_argument("--datum", choices=("msl", "hae"), default="msl", help="landmark height datum (default msl)")
    p.add_argument("--time", help="sun: UTC time, ISO 8601 (default now)")
    p.add_argument("--pressure", type=float, default=1010.0, help="sun: air pressure, hPa (refraction)")
    p.add_argument("--temp", type=float, default=10.0, help="sun: air temperature, deg C (refraction)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="align_cmd", metavar="survey|sight|solve|where")

    s = sub.add_parser("survey", help="average the beacon's fixes: the site position, honestly",
                       description=A.__doc__.split("2. Sun")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--seconds", type=float, default=600.0, help="how long to average (default 600)")
    s.add_argument("--write", metavar="FILE", help="write the pivot position as [site] into this TOML file")
    s.add_argument("--pivot-offset", type=_triple, default=(0.0, 0.0, 0.0), metavar="E,N,U",
                   help="from the surveyed point (the beacon's antenna) to the gimbal pivot, m ENU")
    s.add_argument("--corr-time", type=float, default=60.0, metavar="S",
                   help="GPS error correlation time, horizontal (vertical: 1.5x); default 60 s")
    s.add_argument("--geoid-sep", type=float, default=math.nan, metavar="M",
                   help="geoid separation N at the site when the fixes carry only MSL heights (v1)")
    s.add_argument("--beacon-id", type=int, default=-1, help="only this v2 beacon id (-1: any)")
    add_bus_arguments(s)
    s.set_defaults(align_func=cmd_survey)

    g = sub.add_parser("sight", help="record a sighting: reference + the gimbal's shaft angles")
    _reference_args(g, with_beacon=True)
    g.add_argument("--sightings", required=True, metavar="FILE", help="append to this file (.toml or .csv)")
    g.add_argument("--name", default="", help="what was sighted")
    g.add_argument("--sigma-deg", type=float, default=math.nan, help="pointing sigma of this sighting (deg)")
    g.add_argument("--shafts", type=_pair, metavar="EL_DEG,AZ_DEG",
                   help="shaft angles typed in (deg) instead of read from gimbal/feedback")
    g.add_argument("--average", type=float, default=1.0, metavar="S", help="feedback averaging time (default 1 s)")
    g.add_argument("--seconds", type=float, default=10.0, help="beacon: fix averaging time (default 10 s)")
    g.add_argument("-c", "--config", action="append", metavar="FILE",
                   help="host config (for [site]/[mount]: prints what the current calibration predicts)")
    add_bus_arguments(g)
    g.set_defaults(align_func=cmd_sight)

    v = sub.add_parser("solve", help="fit the mount model to the sightings")
    v.add_argument("--sightings", required=True, metavar="FILE")
    v.add_argument("-c", "--config", action="append", metavar="FILE",
                   help="host config file(s): [site], [mount] (signs), [pointing.law] pivot_*")
    v.add_argument("--fit-scale", action="store_true", help="also fit the encoder scales")
    v.add_argument("--no-tilt", action="store_true", help="do not fit the base tilt (levelled by hand)")
    v.add_argument("--apply", action="store_true", help="set the result live on the pointing service")
    v.add_argument("--save", metavar="FILE", help="write the result as [mount] into this TOML file")
    v.add_argument("--instance", default="pointing", help="pointing service instance for --apply")
    v.add_argument("--json", action="store_true", help="print the result as JSON")
    add_bus_arguments(v)
    v.set_defaults(align_func=cmd_solve)

    w = sub.add_parser("where", help="azimuth/elevation of a reference from the site")
    _reference_args(w, with_beacon=False)
    w.add_argument("-c", "--config", action="append", metavar="FILE", help="host config: [site], [mount]")
    w.add_argument("--point", action="store_true", help="point the camera there (manual pointing)")
    add_bus_arguments(w)
    w.set_defaults(align_func=cmd_where)


# ---- helpers ------------------------------------------------------------------------
def load_host_config(paths) -> dict:
    table: dict = {}
    from common.runtime import merge_tables
    for p in paths or []:
        table = merge_tables(table, C.load_toml(p))
    return table


def site_from(table: dict, where: str = "config") -> Site | None:
    s = table.get("site")
    if not s:
        return None
    try:
        return C.build(Site, s, "site")
    except C.ConfigError as e:
        raise SystemExit(f"{where}: {e}") from None


def mount_from(table: dict) -> MountParams:
    try:
        return C.build(MountParams, table.get("mount", {}), "mount")
    except C.ConfigError as e:
        raise SystemExit(f"config: {e}") from None


def pivot_from(table: dict) -> tuple:
    law = table.get("pointing", {}).get("law", {})
    return tuple(float(law.get(k, 0.0)) for k in ("pivot_e_m", "pivot_n_m", "pivot_u_m"))


def _open(args) -> Bus:
    cfg = bus_config_from_args(args)
    return Bus(open_session(cfg), cfg, "")


def _close(bus: Bus) -> None:
    bus.close()
    bus.session.close()


def collect(bus: Bus, topic, seconds: float, pred=None, progress=None) -> list:
    """Messages of `topic` for `seconds` (those `pred` accepts)."""
    got = []
    lock = threading.Lock()

    def cb(m, _k):
        if pred is None or pred(m):
            with lock:
                got.append(m)

    sub = bus.subscribe(topic, cb)
    t0 = time.monotonic()
    next_report = 10.0
    try:
        while True:
            el = time.monotonic() - t0
            if el >= seconds:
                break
            time.sleep(min(0.1, seconds - el))
            if progress and el >= next_report:
                with lock:
                    progress(el, list(got))
                next_report += 10.0
    finally:
        sub.undeclare()
    with lock:
        return list(got)


def _fmt_site(res: A.SurveyResult) -> str:
    h = res.pivot_height_m
    n = f", geoid separation {res.geoid_sep_m:.2f} m" if math.isfinite(res.geoid_sep_m) else ""
    return (f"lat {res.pivot_lat_deg:.8f} deg, lon {res.pivot_lon_deg:.8f} deg, height {h:.2f} m "
            f"{res.height_datum.upper()}{n}")


def print_survey(res: A.SurveyResult, out=sys.stdout) -> None:
    e, n, u = res.axes
    print(f"survey: {res.n_used} fixes over {res.duration_s:.0f} s ({res.n_rejected} rejected)", file=out)
    off = res.pivot_offset_enu_m
    print(f"  surveyed point: lat {res.lat_deg:.8f} deg, lon {res.lon_deg:.8f} deg", file=out)
    print(f"  gimbal pivot (offset E {off[0]:+.2f} N {off[1]:+.2f} U {off[2]:+.2f} m): {_fmt_site(res)}",
          file=out)
    print(f"  1-sigma: E {e.sigma_m:.2f} m, N {n.sigma_m:.2f} m, U {u.sigma_m:.2f} m "
          f"(about {res.n_eff:.1f} independent samples; ignoring the correlation would claim "
          f"{e.naive_sigma_m:.3f} m)", file=out)
    print(f"  scatter of the fixes: E {e.sample_sigma_m:.2f} m, N {n.sample_sigma_m:.2f} m, "
          f"U {u.sample_sigma_m:.2f} m; correlation time used {e.corr_time_s:.0f} s (h), "
          f"{u.corr_time_s:.0f} s (v)", file=out)
    for w in res.warnings:
        print(f"  WARNING: {w}", file=out)


# ---- survey -------------------------------------------------------------------------
def cmd_survey(args) -> int:
    try:
        params = A.SurveyParams(corr_time_h_s=args.corr_time, corr_time_v_s=1.5 * args.corr_time,
                                pivot_offset_enu_m=args.pivot_offset)
    except ValueError as e:
        print(f"tracker align survey: {e}", file=sys.stderr)
        return 2
    bus = _open(args)
    print(f"surveying for {args.seconds:.0f} s: keep the beacon still on the tripod "
          f"(site {bus.site!r}) ...", flush=True)

    def pred(m):
        return args.beacon_id < 0 or m.beacon_id < 0 or m.beacon_id == args.beacon_id

    def progress(el, fixes):
        valid = [A.SurveyFix.from_beacon_fix(m) for m in fixes]
        msg = f"  {el:4.0f} s: {len(valid)} fixes"
        try:
            r = A.survey_fixes(valid, params, args.geoid_sep)
            msg += f", so far 1-sigma E {r.axes[0].sigma_m:.2f} N {r.axes[1].sigma_m:.2f} U {r.axes[2].sigma_m:.2f} m"
        except ValueError:
            pass
        print(msg, flush=True)

    try:
        fixes = collect(bus, T.RADIO_FIX, args.seconds, pred, progress)
    finally:
        _close(bus)
    try:
        res = A.survey_fixes([A.SurveyFix.from_beacon_fix(m) for m in fixes], params, args.geoid_sep)
    except ValueError as e:
        print(f"tracker align survey: {e} (is ingest running and the beacon on?)", file=sys.stderr)
        return 1
    print_survey(res)
    if args.write:
        when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        e, n, u = res.axes
        off = res.pivot_offset_enu_m
        try:
            set_table(args.write, "site", A.survey_site_table(res), comments=[
                f"surveyed {when}: {res.n_used} fixes over {res.duration_s:.0f} s, 1-sigma "
                f"E {e.sigma_m:.2f} N {n.sigma_m:.2f} U {u.sigma_m:.2f} m",
                f"the gimbal pivot: surveyed point + offset E {off[0]:g} N {off[1]:g} U {off[2]:g} m"])
        except ValueError as ex:
            print(f"tracker align survey: {ex}", file=sys.stderr)
            return 1
        print(f"wrote [site] to {args.write} (previous file kept as {args.write}.bak); copy it to every "
              f"host and restart the estimator and viz")
    return 0


# ---- sight ------------------------------------------------------------------------------
def read_shafts(bus: Bus, seconds: float, timeout_s: float = 3.0) -> tuple:
    """Mean measured (el, az) shaft angles over `seconds` of gimbal/feedback, and their spread."""
    fb = collect(bus, T.GIMBAL_FEEDBACK, max(seconds, 0.05))
    if not fb:
        fb = collect(bus, T.GIMBAL_FEEDBACK, timeout_s)
    if not fb:
        raise SystemExit("no gimbal/feedback: is the gimbal service running and the controller on?")
    el = [m.el_shaft_rad for m in fb]
    az = [m.az_shaft_rad for m in fb]
    mean = (sum(el) / len(el), sum(az) / len(az))
    spread = max(max(el) - min(el), max(az) - min(az))
    return mean, spread, len(fb)


def _sun_time(args) -> str:
    if args.time:
        return datetime.fromtimestamp(A.parse_utc(args.time), timezone.utc).isoformat().replace("+00:00", "Z")
    return datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def cmd_sight(args) -> int:
    table = load_host_config(args.config)
    site = site_from(table)
    mount = MountModel(mount_from(table))
    kw = dict(name=args.name, sigma_deg=args.sigma_deg)
    if args.sun:
        print(A.SUN_WARNING, file=sys.stderr)
    need_bus = args.shafts is None or args.beacon
    bus = _open(args) if need_bus else None
    try:
        if args.landmark:
            kw.update(kind="landmark", lat_deg=args.landmark[0], lon_deg=args.landmark[1],
                      alt_m=args.landmark[2], alt_datum=args.datum)
        elif args.direction:
            kw.update(kind="direction", az_deg=args.direction[0], el_deg=args.direction[1])
        elif args.beacon:
            print(f"averaging the beacon's fixes for {args.seconds:.0f} s: hold it still ...", flush=True)
            fixes = [A.SurveyFix.from_beacon_fix(m) for m in collect(bus, T.RADIO_FIX, args.seconds)]
            try:
                r = A.survey_fixes(fixes, A.SurveyParams())
            except ValueError as e:
                print(f"tracker align sight --beacon: {e}", file=sys.stderr)
                return 1
            sig_h = max(r.axes[0].sigma_m, r.axes[1].sigma_m)
            datum = r.height_datum
            kw.update(kind="beacon", lat_deg=r.lat_deg, lon_deg=r.lon_deg,
                      alt_m=r.alt_hae_m if datum == "hae" else r.alt_msl_m, alt_datum=datum,
                      pos_sigma_m=round(math.hypot(sig_h, r.axes[2].sigma_m), 3))
            print(f"beacon at lat {r.lat_deg:.7f} lon {r.lon_deg:.7f}, 1-sigma {kw['pos_sigma_m']:.2f} m "
                  f"(at 100 m that is {math.degrees(kw['pos_sigma_m'] / 100.0):.2f} deg: sight it far away)")
        else:
            kw.update(kind="sun", t_utc=_sun_time(args), pressure_hpa=args.pressure, temp_c=args.temp)
        if args.shafts is not None:
            el, az = args.shafts[0] * DEG, args.shafts[1] * DEG
        else:
            (el, az), spread, nfb = read_shafts(bus, args.average)
            if kw["kind"] == "sun" and not args.time:
                kw["t_utc"] = _sun_time(args)   # the time the shafts were read
            if spread > 0.02 * DEG:
                print(f"WARNING: the gimbal moved {math.degrees(spread):.3f} deg while reading: hold "
                      f"still and sight again", file=sys.stderr)
        s = A.Sighting(el_shaft_rad=el, az_shaft_rad=az, **kw)
    except ValueError as e:
        print(f"tracker align sight: {e}", file=sys.stderr)
        return 2
    finally:
        if bus is not None:
            _close(bus)
    path = Path(args.sightings)
    if path.suffix.lower() == ".csv":
        new = not path.exists() or path.stat().st_size == 0
        with path.open("a", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=A.CSV_COLUMNS)
            if new:
                wr.writeheader()
            wr.writerow(A.sighting_csv_row(s))
    else:
        when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
        with path.open("a") as f:
            f.write(A.sighting_toml(s, f"recorded {when}"))
    print(f"sighting {s.label!r} ({s.kind}): shafts el {math.degrees(el):.3f} deg, "
          f"az {math.degrees(az):.3f} deg -> {path}")
    if site is not None:
        u, _, rng = A.reference_direction(s, site)
        az_w = math.degrees(math.atan2(u[0], u[1])) % 360.0
        el_w = math.degrees(math.atan2(u[2], math.hypot(u[0], u[1])))
        pe, pa = mount.direction_to_shafts(tuple(u))
        period = mount.az_period_rad
        pa += round((az - pa) / period) * period
        rng_s = f", {rng:.0f} m" if math.isfinite(rng) else ""
        print(f"  reference: az {az_w:.3f} deg, el {el_w:.3f} deg{rng_s}; the current calibration "
              f"points there at el {math.degrees(pe):.3f} az {math.degrees(pa):.3f} "
              f"(off by el {math.degrees(el - pe):+.3f}, az {math.degrees(az - pa):+.3f} deg)")
    return 0


# ---- solve ----------------------------------------------------------------------------------
def print_result(res: A.AlignResult, out=sys.stdout) -> None:
    print(f"alignment solve: {len(res.residuals)} sightings, RMS residual {res.rms_deg:.3f} deg, "
          f"chi2/dof {res.variance_factor:.2f} ({res.dof} dof)", file=out)
    print(f"  {'sighting':<22} {'kind':<9} {'az':>8} {'el':>7} {'d_el':>8} {'d_xel':>8} {'total':>7} {'/sigma':>6}",
          file=out)
    for r in res.residuals:
        print(f"  {r.name[:22]:<22} {r.kind:<9} {r.az_deg:8.2f} {r.el_deg:7.2f} {r.d_el_deg:+8.3f} "
              f"{r.d_xel_deg:+8.3f} {r.total_deg:7.3f} {r.normalised:6.1f}", file=out)
    print("  parameters (1-sigma):", file=out)
    for nm in res.fitted:
        v, s = res.values[nm], res.std[nm]
        if nm.endswith("_rad"):
            print(f"    {nm:<16} {v:+.6f} rad ({math.degrees(v):+.3f} deg +- {math.degrees(s):.3f} deg)", file=out)
        else:
            print(f"    {nm:<16} {v:.6f} +- {s:.6f}", file=out)
    for w in res.warnings:
        print(f"  WARNING: {w}", file=out)


def result_json(res: A.AlignResult) -> dict:
    return {"ok": res.ok, "values": res.values, "std": res.std, "rms_deg": res.rms_deg, "dof": res.dof,
            "variance_factor": res.variance_factor, "warnings": res.warnings,
            "unobservable": [{"combination": c, "sigma_deg": s} for c, s in res.unobservable],
            "residuals": [vars(r) for r in res.residuals],
            "mount": A.mount_table(res.params) if res.params else None}


def cmd_solve(args) -> int:
    table = load_host_config(args.config)
    try:
        sightings, file_site = A.read_sightings(Path(args.sightings).read_text(),
                                                "csv" if args.sightings.lower().endswith(".csv") else "toml")
    except (OSError, ValueError) as e:
        print(f"tracker align solve: {args.sightings}: {e}", file=sys.stderr)
        return 2
    site = site_from(table) or (C.build(Site, file_site, "site") if file_site else None)
    if site is None:
        print("tracker align solve: no [site]: give the host config with -c (or a [site] table in the "
              "sightings file)", file=sys.stderr)
        return 2
    base = mount_from(table)
    try:
        res = A.solve_mount(sightings, site, pivot_from(table), base, fit_tilt=not args.no_tilt,
                            fit_scale=args.fit_scale)
    except ValueError as e:
        print(f"tracker align solve: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result_json(res), default=float))
    else:
        print_result(res)
    if not res.ok:
        return 1
    rc = 0
    if args.save:
        when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        try:
            set_table(args.save, "mount", A.mount_table(res.params), comments=[
                f"solved {when} from {len(sightings)} sightings ({args.sightings}), RMS {res.rms_deg:.3f} deg"])
            print(f"wrote [mount] to {args.save}")
        except ValueError as e:
            print(f"tracker align solve: {e}", file=sys.stderr)
            rc = 1
    if args.apply:
        from common.param_client import param_query
        bus = _open(args)
        try:
            # the whole [mount] table: the fitted values and the signs/scales the solve assumed
            for nm, v in A.mount_table(res.params).items():
                replies = param_query(bus, args.instance, "set", f"mount.{nm}", repr(v))
                if not replies:
                    print(f"no pointing service {args.instance!r} answered at site {bus.site!r}", file=sys.stderr)
                    return 1
                for r in replies:
                    if r.get("ok"):
                        print(f"{args.instance}.mount.{nm} = {r.get('params', {}).get('mount.' + nm)}  (applied)")
                    else:
                        print(f"{r.get('key')}: refused: {r.get('error')}", file=sys.stderr)
                        rc = 1
        finally:
            _close(bus)
    return rc


# ---- where --------------------------------------------------------------------------------------
def cmd_where(args) -> int:
    table = load_host_config(args.config)
    site = site_from(table)
    if site is None and not args.direction:
        print("tracker align where: needs the host config with a [site] table (-c FILE)", file=sys.stderr)
        return 2
    mount = MountModel(mount_from(table))
    if args.landmark:
        s = A.Sighting("landmark", 0.0, 0.0, lat_deg=args.landmark[0], lon_deg=args.landmark[1],
                       alt_m=args.landmark[2], alt_datum=args.datum)
    elif args.sun:
        print(A.SUN_WARNING, file=sys.stderr)
        s = A.Sighting("sun", 0.0, 0.0, t_utc=_sun_time(args), pressure_hpa=args.pressure, temp_c=args.temp)
    else:
        s = A.Sighting("direction", 0.0, 0.0, az_deg=args.direction[0], el_deg=args.direction[1])
    u, _, rng = A.reference_direction(s, site or Site(0.0, 0.0, 0.0), pivot_from(table))
    az_w = math.degrees(math.atan2(u[0], u[1])) % 360.0
    el_w = math.degrees(math.atan2(u[2], math.hypot(u[0], u[1])))
    pe, pa = mount.direction_to_shafts(tuple(u))
    rng_s = f", range {rng:.0f} m" if math.isfinite(rng) else ""
    print(f"{s.kind}: az {az_w:.3f} deg, el {el_w:.3f} deg{rng_s}; shafts with the current calibration: "
          f"el {math.degrees(pe):.3f} deg, az {math.degrees(pa):.3f} deg")
    if args.point:
        from common.manual_link import Link, fmt_setpoint, who
        bus = _open(args)
        try:
            link = Link(bus, who("", bus.host))
            if not link.wait_ready(3.0):
                print("no pointing service listens on pointing/manual", file=sys.stderr)
                return 1
            link.send(action="point", frame="world", az_rad=az_w * DEG, el_rad=el_w * DEG)
            sp = link.wait_for(lambda m: m.mode == "manual", 3.0)
            print(f"pointing: {fmt_setpoint(sp)}" if sp else "pointing did not take over", flush=True)
            print("`tracker point --release` hands back to the track")
        finally:
            _close(bus)
    return 0


def main(args) -> int:
    f = getattr(args, "align_func", None)
    if f is None:
        print(__doc__)
        return 2
    return int(f(args) or 0)
