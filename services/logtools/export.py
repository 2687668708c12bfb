"""`tracker log export`: MRSLOG03 -> CSV (one file per topic), MCAP (JSON
messages with a JSON schema per topic, opens in Foxglove) or a Rerun
recording (the viz scene, common/scene.py).

CSV columns: t_recv_ns, topic (the concrete key), then the message fields
flattened: 3-vectors and float lists as name[0], name[1], ...; maps as
name.key (the union of the keys seen); string lists joined with "; "; bytes
as hex; NaN as "nan"; booleans as true/false.

MCAP: one channel per concrete topic key (per-service topics get the
host/instance from the message), message encoding "json", schema encoding
"jsonschema" (one schema per message type, from common/messages.py field
kinds); NaN is written as null, bytes as base64; log_time = the logger's
receive time, publish_time = the message's t_pub_ns, sequence = its seq.
The log header goes into an MCAP metadata record "mrslog".
"""

from __future__ import annotations

import base64
import csv
import json
import logging
import math
import os
from pathlib import Path

from common import config as C
from common import topics as T
from common.progress import Progress
from services.logtools.records import LogSet, json_schema, json_value

log = logging.getLogger("logtools")


# ---------------------------------------------------------------- CSV
def _csv_file_name(topic: T.Topic) -> str:
    return topic.name.replace("/{host}/{instance}", "").replace("/", "_") + ".csv"


def _fmt(kind: str, v):
    if kind in ("F", "FN"):
        return "nan" if math.isnan(v) else repr(v)
    if kind == "B":
        return "true" if v else "false"
    if kind == "BY":
        return v.hex()
    return v


def _columns(msg_cls, shapes: dict) -> list[tuple[str, str, str, object]]:
    """(column name, field name, kind, index or key) for each flattened field."""
    cols = []
    for name, kind in msg_cls._SPEC:
        if kind in ("V3", "V3N"):
            cols += [(f"{name}[{i}]", name, kind, i) for i in range(3)]
        elif kind == "FL":
            cols += [(f"{name}[{i}]", name, kind, i) for i in range(shapes.get(name, 0))]
        elif kind in ("DI", "DS"):
            cols += [(f"{name}.{k}", name, kind, k) for k in sorted(shapes.get(name, ()))]
        else:
            cols.append((name, name, kind, None))
    return cols


def _row(msg, cols) -> list:
    out = []
    for _col, name, kind, sub in cols:
        v = getattr(msg, name)
        if kind in ("V3", "V3N", "FL"):
            x = v[sub] if sub < len(v) else math.nan
            out.append("nan" if math.isnan(x) else repr(x))
        elif kind in ("DI", "DS"):
            x = v.get(sub, "")
            if isinstance(x, bool):
                out.append("true" if x else "false")
            elif isinstance(x, float):
                out.append("nan" if math.isnan(x) else repr(x))
            else:
                out.append(x)
        elif kind == "LS":
            out.append("; ".join(v))
        else:
            out.append(_fmt(kind, v))
    return out


def export_csv(logs: LogSet, out_dir: str, names: set[str] | None = None) -> dict[str, int]:
    """One CSV per topic in out_dir; returns rows per file name."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    # pass 1: shapes of variable fields (list lengths, map keys) and the record count
    shapes: dict[str, dict] = {}
    total = 0
    for rec in logs.decoded(names):
        total += 1
        spec = rec.msg._SPEC
        sh = shapes.setdefault(rec.topic.name, {})
        for fname, kind in spec:
            if kind == "FL":
                sh[fname] = max(sh.get(fname, 0), len(getattr(rec.msg, fname)))
            elif kind in ("DI", "DS"):
                sh.setdefault(fname, set()).update(getattr(rec.msg, fname).keys())
    logs.summary = type(logs.summary)()          # pass 2 counts again
    files: dict[str, tuple] = {}
    rows: dict[str, int] = {}
    try:
        with Progress(total, "export csv", "records") as prog:
            for rec in logs.decoded(names):
                t = rec.topic
                f = files.get(t.name)
                if f is None:
                    fn = _csv_file_name(t)
                    fh = open(d / fn, "w", newline="")
                    w = csv.writer(fh)
                    cols = _columns(t.msg, shapes.get(t.name, {}))
                    w.writerow(["t_recv_ns", "topic"] + [c[0] for c in cols])
                    f = files[t.name] = (fh, w, cols, fn)
                    rows[fn] = 0
                fh, w, cols, fn = f
                w.writerow([rec.t_recv_ns, rec.name] + _row(rec.msg, cols))
                rows[fn] += 1
                prog.update(1)
    finally:
        for fh, *_ in files.values():
            fh.close()
    return rows


# ---------------------------------------------------------------- MCAP
def message_json(msg) -> bytes:
    d = {}
    for name, kind in msg._SPEC:
        v = getattr(msg, name)
        if kind == "BY":
            d[name] = base64.b64encode(v).decode("ascii")
        else:
            d[name] = json_value(kind, v)
    return json.dumps(d, allow_nan=False, separators=(",", ":")).encode()


def export_mcap(logs: LogSet, out_path: str, names: set[str] | None = None,
                total: int | None = None) -> dict[str, int]:
    """Write an MCAP file; returns messages per channel (topic)."""
    from mcap.writer import CompressionType, Writer

    h = logs.header
    if total is None:
        total = logs.count_records()
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    with open(out_path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD if _has_zstd() else CompressionType.NONE)
        w.start(profile="", library="beacon-tracker log export")
        w.add_metadata("mrslog", {
            "site": h.site, "host": h.host, "t_start_ns": str(h.t_start_ns), "gps_week": str(h.gps_week),
            "gps_leap_s": str(h.gps_leap_s), "session": h.session, "writer": h.writer,
            "files": ", ".join(os.path.basename(p) for p in logs.paths)})
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        with Progress(total, "export mcap", "records") as prog:
            for rec in logs.decoded(names):
                prog.update(1)
                cls = rec.topic.msg
                sid = schemas.get(cls.__name__)
                if sid is None:
                    sid = schemas[cls.__name__] = w.register_schema(
                        name=f"beacon_tracker.{cls.__name__}", encoding="jsonschema",
                        data=json.dumps(json_schema(cls)).encode())
                cid = channels.get(rec.name)
                if cid is None:
                    cid = channels[rec.name] = w.register_channel(
                        topic=rec.name, message_encoding="json", schema_id=sid,
                        metadata={"registry_topic": rec.topic.name, "qos": rec.topic.qos,
                                  "schema_version": str(cls.SCHEMA_VERSION)})
                m = rec.msg
                w.add_message(channel_id=cid, log_time=rec.t_recv_ns, data=message_json(m),
                              publish_time=m.t_pub_ns if m.t_pub_ns > 0 else rec.t_recv_ns,
                              sequence=m.seq & 0xFFFFFFFF)
                counts[rec.name] = counts.get(rec.name, 0) + 1
        w.finish()
    return counts


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
        return True
    except ImportError:
        return False


# ---------------------------------------------------------------- Rerun
def site_and_mount(config_files: list[str] | None, lat: float | None, lon: float | None,
                   height_hae: float | None, logs: LogSet):
    """The site (ENU origin) and mount calibration to draw with: [site] and
    [mount] tables of config files (as the services read them), overridden
    by --site-lat/--site-lon/--site-height; without any, the first fix."""
    from common.geodesy import Site
    from common.pointing.mount import MountParams

    table: dict = {}
    for p in config_files or []:
        from common.runtime import merge_tables
        table = merge_tables(table, C.load_toml(p))
    site_t = dict(table.get("site") or table.get("estimator", {}).get("site", {}) or {})
    if lat is not None:
        site_t["lat_deg"] = lat
    if lon is not None:
        site_t["lon_deg"] = lon
    if height_hae is not None:
        site_t.update(height_m=height_hae, height_datum="hae")
    if "lat_deg" not in site_t or "lon_deg" not in site_t:
        for rec in logs.decoded({T.RADIO_FIX.name}):
            m = rec.msg
            alt = m.alt_hae_m if not math.isnan(m.alt_hae_m) else 0.0
            site_t = {"lat_deg": m.lat_deg, "lon_deg": m.lon_deg, "height_m": alt}
            log.warning("no site given (-c CONFIG with a [site] table, or --site-lat/--site-lon): "
                        "drawing around the first fix (%.6f, %.6f); tracks and pointing are "
                        "relative to the real site and will be offset", m.lat_deg, m.lon_deg)
            break
        else:
            site_t = {"lat_deg": 0.0, "lon_deg": 0.0, "height_m": 0.0}
        logs.summary = type(logs.summary)()
    site = C.build(Site, site_t, "site")
    mount = C.build(MountParams, table.get("mount", {}), "mount") if table.get("mount") else None
    return site, mount


def export_rrd(logs: LogSet, out_path: str, names: set[str] | None, site, mount,
               total: int | None = None, max_rate_hz: float = 30.0) -> dict[str, int]:
    try:
        from common import scene
    except ImportError as e:
        raise RuntimeError(f"rrd export needs common/scene.py ({e})") from None
    if total is None:
        total = logs.count_records()
    prog = Progress(total, "export rrd", "records")

    def records():
        for rec in logs.decoded(names):
            prog.update(1)
            yield rec.topic.name, rec.msg, rec.t_recv_ns

    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    try:
        sc = scene.write_rrd(out_path, records(), site, mount, max_rate_hz=max_rate_hz,
                             recording_name=f"{logs.header.site} {os.path.basename(logs.paths[0])}")
    finally:
        prog.close()
    return dict(sc.counts)
