"""`tracker targets`: every target any ingest service at the site hears.

Listens to radio/target (every source: the beacon, each MAVLink vehicle,
each ADS-B aircraft; one message a second per target) for --wait seconds
and prints one line per target: source, id, name (ADS-B flight number),
type, state, position age, and -- given the site (`-c` a config file with
the shared [site] table) -- horizontal distance, slant range, bearing and
elevation from the ground station, with the altitude and the link's rates.
Select one for the estimator with
`tracker param set estimator.target_source mavlink` and
`tracker param set estimator.target_id 2`.

Portable Python, a short-lived Zenoh client like `tracker status`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from common import topics as T
from common.bus import Bus, add_bus_arguments, bus_config_from_args, open_session
from common.config import ConfigError, build, load_toml
from common.geodesy import Site


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", help="a config file with the [site] table (for distance "
                   "and bearing)")
    p.add_argument("--wait", type=float, default=2.5, help="seconds to listen (default 2.5)")
    p.add_argument("--json", action="store_true", help="one JSON object per target")
    add_bus_arguments(p)


def load_site(path: str) -> Site:
    t = load_toml(path)
    tab = t.get("site") or (t.get("estimator") or {}).get("site")
    if not isinstance(tab, dict):
        raise ConfigError(f"{path}: no [site] table")
    return build(Site, tab, "site")


def geometry(site: Site, lat: float, lon: float, alt_msl_m: float) -> dict:
    """Distance, range, bearing, elevation of a position from the site (NaN when unknown)."""
    if not (math.isfinite(lat) and math.isfinite(lon)):
        return {}
    hae = site.msl_to_hae(alt_msl_m) if math.isfinite(alt_msl_m) else site.alt_hae_m
    e, n, u = site.geodetic_to_enu_tuple(lat, lon, hae)
    horiz = math.hypot(e, n)
    return {"distance_m": horiz, "range_m": math.sqrt(horiz * horiz + u * u),
            "bearing_deg": math.degrees(math.atan2(e, n)) % 360.0,
            "elevation_deg": math.degrees(math.atan2(u, horiz)) if math.isfinite(alt_msl_m)
            else math.nan}


def _f(v, fmt: str) -> str:
    return format(v, fmt) if isinstance(v, float) and math.isfinite(v) else "-"


def main(args) -> int:
    site = None
    if args.config:
        try:
            site = load_site(args.config)
        except (ConfigError, ValueError, OSError) as e:
            print(f"tracker targets: {e}", file=sys.stderr)
            return 2
    try:
        cfg = bus_config_from_args(args)
    except ValueError as e:
        print(f"tracker targets: {e}", file=sys.stderr)
        return 2
    bus = Bus(open_session(cfg), cfg, "")
    seen: dict[tuple, object] = {}
    bus.subscribe(T.RADIO_TARGET, lambda m, _k: seen.__setitem__((m.source, m.target_id), m))
    try:
        time.sleep(max(args.wait, 0.1))
    finally:
        bus.close()
        try:
            bus.session.close()
        except Exception:
            pass
    now = time.time_ns()
    rows = []
    for (src, tid), m in sorted(seen.items()):
        d = {"source": src, "id": tid, "name": m.target_name, "type": m.kind, "state": m.state,
             "lat_deg": m.lat_deg, "lon_deg": m.lon_deg, "alt_msl_m": m.alt_msl_m,
             "position_age_s": m.position_age_s + (now - m.t_sample_ns) * 1e-9,
             "msg_rate_hz": m.msg_rate_hz, "fix_rate_hz": m.fix_rate_hz, "lost": m.lost,
             "loss_ratio": m.loss_ratio, "h_acc_m": m.h_acc_m}
        if site is not None:
            d.update(geometry(site, m.lat_deg, m.lon_deg, m.alt_msl_m))
        rows.append(d)
    if args.json:
        for d in rows:
            print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                              for k, v in d.items()}))
        return 0
    if not rows:
        print(f"no targets heard at site {cfg.site!r} in {args.wait:g} s")
        return 1
    print(f"{'source':<8} {'id':<8} {'name':<9} {'type':<13} {'state':<16} {'pos age s':>9} "
          f"{'dist m':>8} {'brg °':>6} {'elev °':>6} {'alt MSL m':>9} {'fix/s':>6} {'loss %':>6}")
    for d in rows:
        loss = d["loss_ratio"] * 100 if math.isfinite(d["loss_ratio"]) else math.nan
        print(f"{d['source']:<8} {d['id']:<8} {d['name'][:9]:<9} {d['type'][:13]:<13} "
              f"{d['state'][:16]:<16} {_f(d['position_age_s'], '9.1f')} "
              f"{_f(d.get('distance_m', math.nan), '8.0f')} {_f(d.get('bearing_deg', math.nan), '6.1f')} "
              f"{_f(d.get('elevation_deg', math.nan), '6.1f')} {_f(d['alt_msl_m'], '9.1f')} "
              f"{_f(d['fix_rate_hz'], '6.1f')} {_f(loss, '6.1f')}")
    return 0
