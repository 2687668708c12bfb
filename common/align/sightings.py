"""3. Sightings (`Sighting`, `read_sightings`, `reference_direction`): a
   reference direction (a landmark's lat/lon/alt, the sun at a time, the
   beacon's averaged position, or a given az/el) and the shaft angles
   measured while the camera pointed at it. File format in
   docs/field-setup.md (TOML `[[sighting]]` tables or CSV with a header).
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from dataclasses import dataclass, fields

import numpy as np
import tomlkit

from common.align.sun import _shown, parse_utc, sun_position
from common.align.units import DEG
from common.geodesy import Site, az_el_to_unit_enu

SIGHTING_KINDS = ("landmark", "sun", "beacon", "direction")
DEFAULT_SIGMA_DEG = {"landmark": 0.05, "sun": 0.1, "beacon": 0.05, "direction": 0.05}
SUN_WARNING = ("WARNING: never point the camera at the sun without a solar filter: it can destroy "
               "the sensor (and eyes at the eyepiece). Use a full-aperture solar filter, or sight "
               "the sun by its shadow/projection and record an offset sighting.")


@dataclass(frozen=True)
class Sighting:
    """One sighting: where the reference is, and the shaft angles read while
    the camera's crosshair was on it (format: docs/field-setup.md)."""

    kind: str
    el_shaft_rad: float
    az_shaft_rad: float
    name: str = ""
    lat_deg: float = math.nan        # landmark / beacon
    lon_deg: float = math.nan
    alt_m: float = math.nan
    alt_datum: str = "msl"           # "msl" | "hae"
    pos_sigma_m: float = 0.0         # position uncertainty of the reference (beacon: its survey sigma)
    t_utc: str = ""                  # sun: when (ISO 8601 UTC)
    az_deg: float = math.nan         # direction: given directly
    el_deg: float = math.nan
    sigma_deg: float = math.nan      # pointing sigma (nan: DEFAULT_SIGMA_DEG[kind])
    pressure_hpa: float = 1010.0     # sun: for refraction
    temp_c: float = 10.0

    def __post_init__(self) -> None:
        if self.kind not in SIGHTING_KINDS:
            raise ValueError(f"sighting {self.name!r}: kind={self.kind!r}: allowed {', '.join(SIGHTING_KINDS)}")
        for k in ("el_shaft_rad", "az_shaft_rad"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"sighting {self.name!r}: {k}={v!r}: must be a finite number")
        if self.kind in ("landmark", "beacon"):
            if not (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg) and math.isfinite(self.alt_m)):
                raise ValueError(f"sighting {self.name!r} ({self.kind}): needs lat_deg, lon_deg and alt_m")
            if self.alt_datum not in ("msl", "hae"):
                raise ValueError(f"sighting {self.name!r}: alt_datum={self.alt_datum!r}: allowed msl, hae")
        if self.kind == "sun":
            parse_utc(self.t_utc)
        if self.kind == "direction" and not (math.isfinite(self.az_deg) and math.isfinite(self.el_deg)):
            raise ValueError(f"sighting {self.name!r} (direction): needs az_deg and el_deg")
        if not math.isnan(self.sigma_deg) and not 0.0 < self.sigma_deg <= 30.0:
            raise ValueError(f"sighting {self.name!r}: sigma_deg={self.sigma_deg!r}: allowed 0..30")

    @property
    def label(self) -> str:
        return self.name or self.kind

    def to_dict(self) -> dict:
        """Only the fields that matter for its kind (for writing files)."""
        d = {"kind": self.kind}
        if self.name:
            d["name"] = self.name
        if self.kind in ("landmark", "beacon"):
            d.update(lat_deg=self.lat_deg, lon_deg=self.lon_deg, alt_m=self.alt_m, alt_datum=self.alt_datum)
            if self.pos_sigma_m:
                d["pos_sigma_m"] = self.pos_sigma_m
        if self.kind == "sun":
            d.update(t_utc=self.t_utc, pressure_hpa=self.pressure_hpa, temp_c=self.temp_c)
        if self.kind == "direction":
            d.update(az_deg=self.az_deg, el_deg=self.el_deg)
        d.update(el_shaft_rad=self.el_shaft_rad, az_shaft_rad=self.az_shaft_rad)
        if not math.isnan(self.sigma_deg):
            d["sigma_deg"] = self.sigma_deg
        return d


_SIGHTING_FIELDS = {f.name: f.type for f in fields(Sighting)}




def _number(v, key: str) -> float:
    """A finite number from a TOML value or CSV text; ValueError naming the key."""
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError(f"{key}={_shown(v)}: expected a number")
    try:
        x = float(v)
    except (ValueError, OverflowError):
        raise ValueError(f"{key}={_shown(v)}: expected a number") from None
    if not math.isfinite(x) and not (isinstance(v, str) and v.strip().lower() == "nan"):
        raise ValueError(f"{key}={_shown(v)}: expected a finite number")
    return x


def sighting_from_dict(d: dict, where: str = "") -> Sighting:
    """A sighting from a TOML table or CSV row: unknown keys are refused;
    *_deg shaft angles (el_shaft_deg, az_shaft_deg) are accepted too. Every
    refusal is a ValueError naming the key, the value and what is allowed."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}expected a table ([[sighting]] with kind, el_shaft_rad, "
                         f"az_shaft_rad, ...), got {_shown(d)}")
    kw = {}
    for k, v in d.items():
        if v is None or (isinstance(v, str) and v.strip() == "" and k != "name"):
            continue
        if k in ("el_shaft_deg", "az_shaft_deg"):
            k, v = k.replace("_deg", "_rad"), _number(v, f"{where}{k}") * DEG
        if k not in _SIGHTING_FIELDS:
            raise ValueError(f"{where}{k}: unknown key; allowed: {', '.join(sorted(_SIGHTING_FIELDS))}, "
                             f"el_shaft_deg, az_shaft_deg")
        typ = _SIGHTING_FIELDS[k]
        if typ in ("float", float):
            v = _number(v, f"{where}{k}")
        else:
            if not isinstance(v, (str, int, float)) or isinstance(v, bool) and k != "name":
                raise ValueError(f"{where}{k}={_shown(v)}: expected text")
            v = str(v)
        kw[k] = v
    for req in ("kind", "el_shaft_rad", "az_shaft_rad"):
        if req not in kw:
            raise ValueError(f"{where}{req}: missing")
    try:
        return Sighting(**kw)
    except ValueError as e:
        raise ValueError(f"{where}{e}") from None


def read_sightings(text: str, fmt: str = "toml") -> tuple[list[Sighting], dict]:
    """Parse a sightings file. Returns (sightings, site table or {}).

    TOML: `[[sighting]]` tables, optionally a `[site]` table (Site fields);
    CSV: a header row naming the columns (same keys), one sighting a row."""
    if fmt == "csv":
        try:
            rows = list(csv.DictReader(io.StringIO(text)))
        except csv.Error as e:
            raise ValueError(f"not a readable CSV file: {e} (a field is limited to "
                             f"{csv.field_size_limit()} characters)") from None
        out = []
        for i, r in enumerate(rows):
            if None in r:
                raise ValueError(f"row {i + 2}: more fields than the header names")
            out.append(sighting_from_dict(r, f"row {i + 2}: "))
        return out, {}
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"not valid TOML: {e}") from None
    for k in data:
        if k not in ("sighting", "site"):
            raise ValueError(f"{k}: unknown table; a sightings file has [[sighting]] tables and an "
                             f"optional [site]")
    rows = data.get("sighting", [])
    if not isinstance(rows, list):
        raise ValueError("sighting: expected [[sighting]] tables")
    site = data.get("site", {})
    if not isinstance(site, dict):
        raise ValueError(f"site={_shown(site)}: expected a table [site]")
    return [sighting_from_dict(r, f"sighting {i + 1}: ") for i, r in enumerate(rows)], dict(site)


def sighting_toml(s: Sighting, comment: str = "") -> str:
    """A `[[sighting]]` block to append to a TOML sightings file."""
    lines = ["", "[[sighting]]"]
    if comment:
        lines.insert(1, f"# {comment}")
    for k, v in s.to_dict().items():
        lines.append(f"{k} = {tomlkit.item(v).as_string()}")   # nan is TOML too: an unset field
    return "\n".join(lines) + "\n"


CSV_COLUMNS = ("kind", "name", "lat_deg", "lon_deg", "alt_m", "alt_datum", "pos_sigma_m", "t_utc",
               "az_deg", "el_deg", "el_shaft_rad", "az_shaft_rad", "sigma_deg", "pressure_hpa", "temp_c")


def sighting_csv_row(s: Sighting) -> dict:
    d = s.to_dict()
    return {c: d.get(c, "") for c in CSV_COLUMNS}


def reference_direction(s: Sighting, site: Site, pivot_enu_m=(0.0, 0.0, 0.0)) -> tuple:
    """(unit ENU direction from the pivot, reference sigma (rad), range m or nan)."""
    if s.kind in ("landmark", "beacon"):
        alt_hae = s.alt_m if s.alt_datum == "hae" else site.msl_to_hae(s.alt_m)
        d = site.geodetic_to_enu(s.lat_deg, s.lon_deg, alt_hae) - np.asarray(pivot_enu_m, dtype=float)
        rng = float(np.linalg.norm(d))
        if rng < 1.0:
            raise ValueError(f"sighting {s.label!r}: the reference is {rng:.2f} m from the pivot")
        return d / rng, math.atan2(s.pos_sigma_m, rng), rng
    if s.kind == "sun":
        sp = sun_position(s.t_utc, site.lat_deg, site.lon_deg, s.pressure_hpa, s.temp_c)
        return sp.unit_enu(), 0.0, math.nan
    return az_el_to_unit_enu(s.az_deg * DEG, s.el_deg * DEG), 0.0, math.nan
