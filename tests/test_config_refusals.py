"""Every bad configuration, parameter and sighting input is refused with a
message naming the key, the value and what is allowed, never a traceback
(issue: configuration, live parameters and the registry). The cases are
the fuzz campaign's findings, reached as a user would: `tracker run
<service> -c FILE`, `--set`, `tracker param set`, `tracker align solve`."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import align as A
from common import config as C
from common.runtime import add_service_arguments, load_service_config, parse_param_request
from services.cli import SERVICES, _service_spec

ROOT = Path(__file__).resolve().parents[1]
HUGE = "1" + "0" * 400


def _load(service: str, toml_text: str = "", sets: tuple = ()):
    spec = _service_spec(service)
    p = argparse.ArgumentParser()
    add_service_arguments(p)
    argv = []
    if toml_text:
        path = Path(_load.tmp) / f"{service}.toml"
        path.write_text(toml_text)
        argv += ["-c", str(path)]
    for s in sets:
        argv += ["--set", s]
    return load_service_config(spec, p.parse_args(argv))


@pytest.fixture(autouse=True)
def _tmp(tmp_path, monkeypatch):
    _load.tmp = tmp_path
    monkeypatch.delenv("TRACKER_CONNECT", raising=False)
    monkeypatch.delenv("TRACKER_SITE", raising=False)


@pytest.mark.parametrize("text, match", [
    (f"[pointing.law]\nlatency_s = {HUGE}\n", r"pointing\.law\.latency_s=1000.*expected a finite number"),
    ("pointing = 5\n", r"pointing=5: expected a table"),
    ("bus = 5\n", r"bus=5: expected a table"),
    ('bus = "x"\n', r"bus='x': expected a table"),
    ("[bus]\ncolour = 1\n", r"bus\.colour: unknown key"),
    ("[bus]\nhost = 5\n", r"bus\.host=5"),
    ("[bus]\nconnect = 5\n", r"bus\.connect=5"),
    ("[bus]\nzenoh_config = 5\n", r"bus\.zenoh_config=5"),
    ("mount = 3\n", r"mount=3: expected a table"),
])
def test_hostile_values_in_a_service_config_are_refused_by_name(text, match):
    with pytest.raises(C.ConfigError, match=match):
        _load("pointing", text)


def test_a_huge_integer_in_a_float_override_names_the_key():
    with pytest.raises(C.ConfigError, match=r"law\.latency_s=1000.*finite number"):
        _load("pointing", sets=(f"law.latency_s={HUGE}",))


def test_a_missing_site_table_is_named_with_what_to_give():
    with pytest.raises(C.ConfigError, match=r"the \[site\] table is missing: .*deploy/config/site\.toml"):
        _load("viz", sets=("serve=true",))
    cfg, _ = _load("viz", (ROOT / "deploy" / "config" / "site.toml").read_text(), ("serve=true",))
    assert cfg.serve is True


def test_the_readme_viewer_command_runs_as_written(tmp_path):
    """README, "Connecting the viewer": the save form runs for a moment
    against no router (it retries) and stops cleanly on SIGINT, with no
    configuration error; the form without the [site] table says what to give."""
    readme = (ROOT / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if ln.startswith("tracker run viz -c ")
                and "save=" in ln)
    argv = line.split("#")[0].split()[1:]
    argv = [a.strip("'") for a in argv]
    argv = [a.replace('"flight.rrd"', f'"{tmp_path / "flight.rrd"}"') for a in argv]
    p = subprocess.Popen([sys.executable, "-m", "services.cli", *argv,
                          "--connect", "tcp/127.0.0.1:9"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out = ""
        import time
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "cannot reach Zenoh" not in out:
            line_ = p.stdout.readline()
            if not line_:
                break
            out += line_
        assert "cannot reach Zenoh" in out, out
        assert "configuration error" not in out
    finally:
        p.send_signal(2)
        p.wait(20)
    r = subprocess.run([sys.executable, "-m", "services.cli", "run", "viz", "--set", "serve=true"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "the [site] table is missing" in r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr


# ---- live parameters: one parameter and one value per request ------------------------------
class _Q:
    def __init__(self, parameters: str = "", payload: bytes = b""):
        self.parameters = parameters
        self.payload = _P(payload) if payload else None


class _P:
    def __init__(self, b):
        self.b = b

    def to_bytes(self):
        return self.b


def test_a_parameter_request_names_one_parameter_and_one_value():
    # what `tracker param set pointing.latency_s "0.5;name=lead_s;value=2"` sent as a selector
    with pytest.raises(ValueError, match="'name' given twice"):
        parse_param_request(_Q("op=set;name=latency_s;value=0.5;name=lead_s;value=2"))
    with pytest.raises(ValueError, match="unknown key 'colour'"):
        parse_param_request(_Q("op=get;colour=red"))
    # the JSON payload carries any value whole
    req = parse_param_request(_Q(payload=json.dumps({"op": "set", "name": "latency_s",
                                                     "value": "0.5;name=lead_s;value=2"}).encode()))
    assert req == {"op": "set", "name": "latency_s", "value": "0.5;name=lead_s;value=2"}
    with pytest.raises(ValueError, match="value must be text"):
        parse_param_request(_Q(payload=b'{"op": "set", "name": "x", "value": [1]}'))
    with pytest.raises(ValueError, match="not JSON"):
        parse_param_request(_Q(payload=b"\xff"))


def test_live_parameter_values_that_overflow_are_refused_by_name():
    from common.pointing.law import PointingParams
    from common.params import replace_param
    with pytest.raises(ValueError, match=r"latency_s=1000.*must be a number"):
        replace_param(PointingParams(), "latency_s", int(HUGE))
    with pytest.raises(ValueError, match=r"latency_s='1000.*characters\): must be within"):
        replace_param(PointingParams(), "latency_s", HUGE + ".0e5000")


# ---- sighting files (tracker align solve) --------------------------------------------------
@pytest.mark.parametrize("text, fmt, match", [
    ("sighting = [1, 2]\n", "toml", r"sighting 1: expected a table"),
    ("[[sighting]]\nkind = 'sun'\nel_shaft_rad = {a = 1}\naz_shaft_rad = 0.1\n", "toml",
     r"sighting 1: el_shaft_rad=\{'a': 1\}: expected a number"),
    (f"[[sighting]]\nkind = 'sun'\nel_shaft_rad = {HUGE}\naz_shaft_rad = 0.1\n", "toml",
     r"sighting 1: el_shaft_rad=1000.*expected a number"),
    ("[[sighting]]\nkind = 'direction'\nel_shaft_deg = 'abc'\naz_shaft_rad = 0.1\n", "toml",
     r"sighting 1: el_shaft_deg='abc': expected a number"),
    ("[[sighting]]\nkind = 'sun'\nt_utc = '0001-01-01T00:00:00+23:59'\nel_shaft_rad = 0.5\n"
     "az_shaft_rad = 0.1\n", "toml", r"allowed 1900-2100 UTC"),
    ("kind,el_shaft_rad,az_shaft_rad\nsun," + "1" * (200 * 1024) + ",0.1\n", "csv",
     r"not a readable CSV file"),
    ("site = 3\n", "toml", r"site=3: expected a table"),
])
def test_hostile_sighting_files_are_refused_by_name(text, fmt, match):
    with pytest.raises(ValueError, match=match):
        A.read_sightings(text, fmt)


# ---- every service's config from random TOML: a valid config or a message naming a key ------
_scalar = st.one_of(st.booleans(), st.integers(min_value=-10**500, max_value=10**500),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_value = st.recursive(_scalar, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                        st.dictionaries(st.text(max_size=6), inner,
                                                                        max_size=3)),
                      max_leaves=6)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(service=st.sampled_from(sorted(SERVICES)), data=st.data())
def test_random_configs_build_or_name_a_key(service, data):
    spec = _service_spec(service)
    section = spec.config_section or spec.name
    import dataclasses
    import typing
    hints = typing.get_type_hints(spec.config_cls)
    names = [f.name for f in dataclasses.fields(spec.config_cls)]
    table: dict = {}
    for _ in range(data.draw(st.integers(1, 4))):
        k = data.draw(st.sampled_from(names + ["bogus"]))
        sub = hints.get(k)
        if sub is not None and dataclasses.is_dataclass(sub) and data.draw(st.booleans()):
            inner = [g.name for g in dataclasses.fields(sub)]
            table[k] = {data.draw(st.sampled_from(inner)): data.draw(_value)}
        else:
            table[k] = data.draw(_value)
    top = {section: table}
    if data.draw(st.booleans()):
        top["bus"] = data.draw(_value)
    try:
        args = argparse.Namespace(config=None, set=[])
        # load_service_config reads files; feed the table through an override-free path
        from common import runtime as R
        orig = C.load_toml
        R.C.load_toml = lambda _p: top   # noqa: E731 - the table stands for a file's contents
        try:
            args.config = ["<random>"]
            for k in ("site", "host", "mode", "connect", "listen", "zenoh_config"):
                setattr(args, k, None)
            load_service_config(spec, args)
        finally:
            R.C.load_toml = orig
    except C.ConfigError as e:
        msg = str(e)
        assert msg and ("=" in msg or ":" in msg), msg


# ---- the last hand checks, on the one declaration (#23 item 1) ---------------------------
_SCENARIO = """seed = 1
duration_s = 10
[site]
lat_deg = 52.0
lon_deg = 0.1
height_m = 10.0
[trajectory]
kind = "{kind}"
{line}
"""


@pytest.mark.parametrize("kind, line, match", [
    ("circle", "radius_m = -1", r"trajectory.*radius_m=-1: allowed > 0.0 m$"),
    ("circle", "radius_m = 0", r"radius_m=0: allowed > 0.0 m"),
    ("circle", 'speed_mps = "20"', r"speed_mps='20': must be a number > 0.0 m/s"),
    ("circle", f"speed_mps = {HUGE}", r"speed_mps=1000.*characters\): must be a number > 0.0 m/s"),
    ("circle", "phase_deg = nan", r"phase_deg=nan: must be within a finite number \(deg\)"),
    ("circle", "phase_deg = true", r"phase_deg=True: must be a finite number \(deg\)"),
    ("flyby", "abeam_m = inf", r"abeam_m=inf: must be within a finite number \(m\)"),
    ("hover", "drift_m = 101", r"drift_m=101: allowed 0.0..100.0 m"),
    ("hover", "drift_period_s = -5", r"drift_period_s=-5: allowed > 0.0 s"),
    ("figure8", "peak_lateral_accel_mps2 = 0", r"peak_lateral_accel_mps2=0: allowed \(0.0..50.0 m/s\^2 \(above 0.0\)"),
    ("figure8", "peak_lateral_accel_mps2 = 51", r"peak_lateral_accel_mps2=51: allowed \(0.0..50.0"),
    ("climb_dive", "vertical_period_s = 0", r"vertical_period_s=0: allowed > 0.0 s"),
    ("climb_dive", "up_min_m = 200", r"up_max_m=120.0: must be >= up_min_m=200.0"),
    ("waypoints", "speed_mps = -3", r"speed_mps=-3: allowed > 0.0 m/s"),
])
def test_bad_trajectory_numbers_are_refused_by_their_declaration(tmp_path, kind, line, match):
    """GIVEN a scenario file with one bad trajectory number (negative, zero, text,
    400 digits, NaN, inf, a boolean, out of range, crossing another field)
    WHEN it is loaded as `tracker sim --scenario FILE` loads it
    THEN a ConfigError names the file, the key, the value and what is allowed."""
    from common.models.scenario import load_scenario
    p = tmp_path / "bad.toml"
    p.write_text(_SCENARIO.format(kind=kind, line=line))
    with pytest.raises(C.ConfigError) as e:
        load_scenario(str(p))
    assert str(e.value).startswith("bad.toml: "), e.value
    assert __import__("re").search(match, str(e.value)), e.value


def test_a_good_trajectory_keeps_its_values():
    from common.models.trajectory import Circle, Hover
    c = Circle(radius_m=100, speed_mps=20)            # ints: stored as floats, same motion
    assert c.radius_m == 100.0 and isinstance(c.radius_m, float)
    assert Circle.FIELD_RANGES["radius_m"].describe() == "> 0.0 m"
    assert Hover().drift_m == 0.0


@pytest.mark.parametrize("text, match", [
    ("[viz.scene]\ngrid_spacing_m = 1.0\n", r"viz\.scene: grid_spacing_m=1.0: allowed 2.5..500.0 m"),
    ("[viz.scene]\ngrid_extent_m = 100.0\ngrid_spacing_m = 200.0\n",
     r"grid_spacing_m=200.0: allowed 0.5..100.0 m"),
    ("[viz.scene]\ngrid_spacing_m = 'x'\n", r"grid_spacing_m='x'"),
    ("[viz.scene]\ngrid_spacing_m = 0.0\n", r"grid_spacing_m=0.0: allowed \(0.0..100000.0 m"),
])
def test_the_scene_grid_spacing_is_checked_against_its_extent_by_name(text, match):
    """GIVEN a [viz.scene] whose grid_spacing_m does not fit grid_extent_m (a bound
    that follows another field) WHEN the viz config is built THEN the refusal names
    the key, the value and the allowed range computed from the extent."""
    with pytest.raises(C.ConfigError, match=match):
        _load("viz", "[site]\nlat_deg = 1.0\nlon_deg = 2.0\nheight_m = 3.0\n" + text)


def test_scene_arguments_are_refused_by_name():
    from common.scene import Decimator
    for bad, match in ((0.0, r"max_rate_hz=0.0: allowed 0.01..1000000.0 Hz"),
                       ("30", r"max_rate_hz='30': must be a number in 0.01..1000000.0 Hz"),
                       (float("nan"), r"max_rate_hz=nan"), (True, r"max_rate_hz=True")):
        with pytest.raises(ValueError, match=match):
            Decimator(bad)
    assert Decimator(30).period_ns == int(1e9 / 30)


@pytest.mark.parametrize("text, match", [
    ('[services.ingest]\nkind = "daemon"\n', r"kind='daemon': allowed '', run, sim"),
    ('[services.ingest]\nkind = 5\n', r"services.ingest.kind=5: expected a string"),
    ('[services.ingest]\nrole = "boss"\n', r"role='boss': allowed '', supervisor, ingest"),
    ('[secure]\ncerts_dir = "/c"\nrole = "router"\n', r"role='router': allowed supervisor, ingest"),
    ('[secure]\ncerts_dir = "/c"\n[services.sim-beacon]\n',
     r"services.sim-beacon.role='': allowed supervisor, .*simulators have no role of their own"),
])
def test_supervisor_kind_and_role_are_refused_by_their_declaration(tmp_path, text, match):
    """GIVEN a host profile with a bad kind or role (declared choices; a simulator's
    missing role only matters with [secure]) WHEN it is loaded THEN the refusal
    names the file, the key, the value and the allowed values."""
    from services.supervisor.profile import load_profile
    p = tmp_path / "host.toml"
    p.write_text(text)
    with pytest.raises(C.ConfigError, match=match) as e:
        load_profile(p)
    assert str(p) in str(e.value)
