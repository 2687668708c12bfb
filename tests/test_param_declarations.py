"""One declaration per value (#23 item 1): a field's range, unit, doc, kind
and live-tunability are declared once, next to the field (common/params.py
`param` + `declared`), and read by construction, config loading, live
parameters and the docs generator."""

import dataclasses
import importlib
import math

import pytest

from common import config as C
from common.params import ParamRange, declared, field_ranges, live_ranges, param, replace_param


@declared
@dataclasses.dataclass(frozen=True)
class _Demo:
    rate_hz: float = param(10.0, 1.0, 100.0, "Hz", "how often", live=True)
    count: int = param(3, 1, 9, "", "how many")
    mode: str = param("a", choices=("a", "b"), doc="which", live=True)
    on: bool = param(True, doc="switch")
    sigma_m: float = param(1.0, 0.0, 5.0, "m", "spread", lo_open=True)
    free: float = 2.0  # not declared: not checked

    def __post_init__(self):
        if self.count > 5 and self.mode == "b":
            raise ValueError("count: at most 5 in mode 'b'")


def test_declaration_is_read_from_the_field():
    r = field_ranges(_Demo)
    assert set(r) == {"rate_hz", "count", "mode", "on", "sigma_m"}
    assert r["rate_hz"] == ParamRange(1.0, 100.0, "Hz", "how often", "float", (), True, False)
    assert (r["count"].kind, r["mode"].kind, r["on"].kind) == ("int", "choice", "bool")
    assert set(live_ranges(_Demo)) == {"rate_hz", "mode"} == set(_Demo.PARAM_RANGES)


@pytest.mark.parametrize("kw, key", [({"rate_hz": 0.5}, "rate_hz"), ({"rate_hz": 10 ** 400}, "rate_hz"),
                                     ({"count": 10}, "count"), ({"count": 2.5}, "count"),
                                     ({"mode": "c"}, "mode"), ({"on": "maybe"}, "on"),
                                     ({"sigma_m": 0.0}, "sigma_m"), ({"rate_hz": math.nan}, "rate_hz")])
def test_construction_refuses_by_name(kw, key):
    with pytest.raises(ValueError) as e:
        _Demo(**kw)
    assert str(e.value).startswith(f"{key}=")


def test_cross_field_check_still_runs_after_the_declared_ones():
    with pytest.raises(ValueError, match="count"):
        _Demo(count=6, mode="b")
    assert _Demo(count=6).count == 6
    assert _Demo(rate_hz=5).rate_hz == 5.0 and type(_Demo(rate_hz=5).rate_hz) is float


def test_config_build_reads_the_declaration():
    assert C.build(_Demo, {"rate_hz": 20}).rate_hz == 20.0
    with pytest.raises(C.ConfigError, match=r"rate_hz=200"):
        C.build(_Demo, {"rate_hz": 200}, "demo")


def test_live_set_goes_through_the_declaration_and_only_live_fields():
    d = _Demo()
    assert replace_param(d, "rate_hz", "50").rate_hz == 50.0
    with pytest.raises(ValueError, match="unknown parameter 'count'"):
        replace_param(d, "count", 2)
    with pytest.raises(ValueError, match="rate_hz"):
        replace_param(d, "rate_hz", 1000)


CONVERTED = [  # module, class, the old module-level table that must be gone
    ("common.pointing.law", "PointingParams", "POINTING_PARAM_RANGES"),
    ("common.pointing.mount", "TravelLimits", "TRAVEL_PARAM_RANGES"),
    ("common.pointing.mount", "MountParams", "MOUNT_PARAM_RANGES"),
    ("common.pointing.scan", "ScanParams", "SCAN_PARAM_RANGES"),
    ("common.pointing.safety_gate", "SafetyParams", "SAFETY_PARAM_RANGES"),
    ("common.estimation.ekf", "EstimatorParams", "ESTIMATOR_PARAM_RANGES"),
    ("common.estimation.fusion", "FusionParams", "FUSION_PARAM_RANGES"),
    ("services.estimator.service", "EstimatorConfig", "TARGET_PARAM_RANGES"),
    ("services.supervisor.profile", "RestartPolicy", "-"),
    ("services.supervisor.profile", "SupervisorSection", "-"),
    ("services.pointing.service", "PointingConfig", "-"),
    ("common.optical.lock", "LockParams", "LOCK_PARAM_RANGES"),
    ("common.optical.detect", "DetectorParams", "DETECTOR_PARAM_RANGES"),
    ("common.models.gps_error", "GpsErrorConfig", "_num"),
    ("common.zoom", "ZoomSchedulerParams", "ZOOM_PARAM_RANGES"),
    ("common.zoom", "LockedZoomParams", "LOCKED_ZOOM_PARAM_RANGES"),
]


@pytest.mark.parametrize("mod, cls, table", CONVERTED)
def test_converted_classes_have_one_declaration(mod, cls, table):
    m = importlib.import_module(mod)
    assert not hasattr(m, table)  # the old table beside the dataclass is gone
    klass = getattr(m, cls)
    ranges = field_ranges(klass)
    assert ranges
    default = klass()
    for name, r in ranges.items():  # every default is inside its own declaration
        v = getattr(default, name)
        if r.kind in ("float", "int"):
            assert r.lo <= v <= r.hi, (cls, name)
        elif r.kind == "choice":
            assert v in r.choices, (cls, name)


def test_safety_start_armed_is_declared_but_not_live():
    from common.pointing.safety_gate import SafetyParams
    assert "start_armed" in field_ranges(SafetyParams)
    assert "start_armed" not in live_ranges(SafetyParams)
    assert "dead_man_s" in live_ranges(SafetyParams)


def test_estimator_v1_latency_declared_once_and_live():
    from services.estimator.service import EstimatorConfig
    r = field_ranges(EstimatorConfig)["v1_latency_s"]
    assert (r.lo, r.hi, r.unit, r.live) == (0.0, 1.0, "s", True)
    with pytest.raises(ValueError, match=r"v1_latency_s=2"):
        EstimatorConfig(v1_latency_s=2.0)


def test_supervisor_backoff_is_the_restart_policy_declaration():
    from services.supervisor.profile import RestartPolicy, SupervisorSection
    sup, pol = field_ranges(SupervisorSection), field_ranges(RestartPolicy)
    for name, r in pol.items():
        assert sup[name] == r  # the same declaration (kind filled in per class)
    defaults = SupervisorSection()
    assert defaults.policy() == RestartPolicy()
    with pytest.raises(ValueError, match=r"backoff_max_s=0.1: allowed 0.5"):
        SupervisorSection(backoff_max_s=0.1)
    with pytest.raises(ValueError, match=r"max_crashes=0: allowed 1..1000"):
        RestartPolicy(max_crashes=0)


def test_docs_generator_shows_each_declaration():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "scripts" / "gen_service_docs.py"
    spec = importlib.util.spec_from_file_location("gen_svc_decl", path)
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    page = gen.render()
    assert "| `law.latency_s` | `0.1` | 0.0..1.0 s | yes | lead time: lead = pos + vel * latency_s |" in page
    assert "| `v1_latency_s` | `0.01` | 0.0..1.0 s | yes |" in page


def test_gps_error_windows_declared_with_open_lower_bound():
    from common.models.gps_error import GpsErrorConfig, TimeWindow
    with pytest.raises(ValueError, match=r"duration_s=0.0: allowed \(0.0..10000000.0 s \(above 0.0\)"):
        TimeWindow(start_s=0.0, duration_s=0.0)
    with pytest.raises(ValueError, match=r"outlier_max_m=5.0: allowed 10.0..1000.0"):
        GpsErrorConfig(outlier_max_m=5.0)
    with pytest.raises(ValueError, match=r"num_sv_nominal=3: allowed 4..60"):
        GpsErrorConfig(num_sv_nominal=3)
