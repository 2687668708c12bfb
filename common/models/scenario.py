"""Scenario files: typed, validated simulation set-ups loaded from TOML.

A scenario fixes everything a simulated run depends on: the site, the
target's trajectory, the GPS error model, the radio link, the beacon's frame
format and pattern, the gimbal plant options, the IMU generator, a seed and
a duration. Same file + same seed = the same run.

    sc = load_scenario("circle")                 # common/scenarios/circle.toml
    sc = load_scenario("my.toml", ["link.loss_good=0.1"])  # a path, dotted overrides
    traj, gps, link = sc.make_trajectory(), sc.make_gps(), sc.make_link()

Every key is checked: an unknown key, a wrong type or a bad value raises
`ConfigError` (a ValueError) naming the file, the dotted key, the value and
what is allowed. The format, key by key, is in docs/simulators.md.

Seeds: each model takes its own section's `seed` if set, else the
scenario's `seed`; inside a model every error source has its own named
stream, so e.g. changing `link.seed` never changes a GPS error.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from common.config import ConfigError, apply_overrides, build, load_toml
from common.geodesy import HEIGHT_DATUMS, Site
from common.models.camera_render import OpticalConfig
from common.models.fault_machine import MODES as FAULT_MODES
from common.models.fault_machine import make_fault_machine
from common.models.gimbal_board import FIRMWARES as BOARD_FIRMWARES
from common.models.gimbal_board import BoardConfig, GimbalBoard
from common.models.gimbal_plant import FIT_NAMES, GimbalPlant, GimbalPlantConfig
from common.models.gps_error import GpsErrorConfig, GpsErrorModel
from common.models.imu import ImuConfig
from common.models.radio_link import LinkConfig, RadioLink
from common.models.trajectory import TRAJECTORY_KINDS, Trajectory, make_trajectory
from common.params import declared, param

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = "circle"
FRAME_VERSIONS = (1, 2)
FRAME_PATTERNS = ("10hz", "112hz")
BEACON_FIRMWARES = ("ours", "original")
ORIGINAL_BEACON_LOOP_S = 0.004  # the original airborne firmware's main loop (250 Hz)


@dataclass(frozen=True)
class SiteConfig:
    """Ground-station position: height_m above `height_datum` ('hae' | 'msl');
    geoid_sep_m is N at the site (HAE = MSL + N)."""

    lat_deg: float
    lon_deg: float
    height_m: float
    height_datum: str = "hae"
    geoid_sep_m: float = 0.0

    def __post_init__(self):
        if self.height_datum not in HEIGHT_DATUMS:
            raise ValueError(f"height_datum={self.height_datum!r}: allowed {', '.join(HEIGHT_DATUMS)}")
        if not math.isfinite(self.geoid_sep_m) or not -120.0 <= self.geoid_sep_m <= 100.0:
            raise ValueError(f"geoid_sep_m={self.geoid_sep_m!r}: allowed -120..100 m")
        self.to_site()  # validates lat/lon/height, naming the key

    def to_site(self) -> Site:
        return Site(self.lat_deg, self.lon_deg, self.height_m, self.height_datum, self.geoid_sep_m)

    def toml(self) -> str:
        """This site as the shared `[site]` table of a service config file."""
        return (f"[site]\nlat_deg = {self.lat_deg!r}\nlon_deg = {self.lon_deg!r}\n"
                f"height_m = {self.height_m!r}\nheight_datum = \"{self.height_datum}\"\n"
                f"geoid_sep_m = {self.geoid_sep_m!r}\n")


@dataclass(frozen=True)
class TrajectoryConfig:
    """[trajectory]: `kind` plus that kind's parameters (common.models.trajectory)."""

    kind: str
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        self.build()

    def build(self) -> Trajectory:
        return make_trajectory(self.kind, **self.params)


@dataclass(frozen=True)
class FramesConfig:
    """[frames]: the beacon's firmware, frame version and rate pattern.

    firmware 'ours' (firmware/airborne): pattern '10hz': one frame per GPS
    fix (every 100 ms), all fresh; '112hz': attitude frames at
    attitude_rate_hz, the first frame after each new fix marked fresh (the
    others repeat it). Frames are rounded to the nearest LSB.
    firmware 'original' (the original airborne firmware; v1 only, `pattern`
    not used): its 4 ms main loop sends two streams sharing one frame-id
    counter: an attitude frame (gps_fresh = 0) in the first loop after each
    IMU sample (attitude_rate_hz), and a gps_fresh = 1 frame every
    `fresh_every` loops (25: every 100 ms) with whatever GPS data it holds,
    new or not, fix or none; both carry the latest GPS data; fields are
    truncated toward zero and HDOP comes from hAcc (common/codec/beacon.py).
    fix_age_s: delay from a GPS epoch to the first frame able to carry it."""

    version: int = 2
    pattern: str = "10hz"
    firmware: str = "ours"
    beacon_id: int = 1
    fix_age_s: float = 0.03
    attitude_rate_hz: float = 112.0
    fresh_every: int = 25

    def __post_init__(self):
        if self.version not in FRAME_VERSIONS:
            raise ValueError(f"version={self.version!r}: allowed 1, 2")
        if self.pattern not in FRAME_PATTERNS:
            raise ValueError(f"pattern={self.pattern!r}: allowed {', '.join(FRAME_PATTERNS)}")
        if self.firmware not in BEACON_FIRMWARES:
            raise ValueError(f"firmware={self.firmware!r}: allowed {', '.join(BEACON_FIRMWARES)}")
        if self.firmware == "original" and self.version != 1:
            raise ValueError(f"version={self.version!r}: the original beacon firmware sends only v1 frames")
        if not isinstance(self.beacon_id, int) or not 0 <= self.beacon_id <= 0xFFFF:
            raise ValueError(f"beacon_id={self.beacon_id!r}: allowed integer 0..65535")
        if not 0.0 <= self.fix_age_s <= 0.099:
            raise ValueError(f"fix_age_s={self.fix_age_s!r}: allowed 0..0.099 s")
        if not 10.0 <= self.attitude_rate_hz <= 1000.0:
            raise ValueError(f"attitude_rate_hz={self.attitude_rate_hz!r}: allowed 10..1000")
        if not isinstance(self.fresh_every, int) or not 1 <= self.fresh_every <= 1000:
            raise ValueError(f"fresh_every={self.fresh_every!r}: allowed integer 1..1000")

    def schedule(self, duration_s: float, gps_rate_hz: float = 10.0):
        """Frame send times over [0, duration_s): (t_s, fresh, fix_index) arrays,
        in send order (the index is the frame id). fix_index is the GPS fix each
        frame carries (-1: none yet)."""
        def latest_fix(t):
            idx = np.floor((t - self.fix_age_s) * gps_rate_hz + 1e-9).astype(int)
            idx[t < self.fix_age_s] = -1
            return idx

        if self.firmware == "original":
            loop_s = ORIGINAL_BEACON_LOOP_S
            n_loops = int(math.ceil(duration_s / loop_s - 1e-9))
            k = np.arange(int(math.ceil(duration_s * self.attitude_rate_hz - 1e-9)))
            # the loop that first sees IMU sample k (new_IMU_aval is a flag: one frame per loop)
            att_loops = np.unique(np.ceil(k / self.attitude_rate_hz / loop_s - 1e-9).astype(int))
            att_loops = att_loops[att_loops < n_loops]
            fresh_loops = np.arange(0, n_loops, self.fresh_every)
            loops = np.concatenate([att_loops, fresh_loops])
            fresh = np.concatenate([np.zeros(att_loops.size, bool), np.ones(fresh_loops.size, bool)])
            order = np.lexsort((fresh, loops))  # same loop: the attitude frame goes first
            loops, fresh = loops[order], fresh[order]
            t = loops * loop_s
            # the attitude frame is sent before this loop's read_gps(): it carries the
            # data read in the previous loop; the fresh frame the data read in this one
            idx = latest_fix(np.where(fresh, t, t - loop_s))
            return t, fresh, idx
        if self.pattern == "10hz":
            k = np.arange(int(math.ceil(duration_s * gps_rate_hz - 1e-9)))
            t = k / gps_rate_hz + self.fix_age_s
            keep = t < duration_s
            return t[keep], np.ones(int(keep.sum()), dtype=bool), k[keep]
        j = np.arange(int(math.ceil(duration_s * self.attitude_rate_hz - 1e-9)))
        t = j / self.attitude_rate_hz
        idx = latest_fix(t)
        # fresh on the first frame after each new fix (our firmware's on_gps -> next frame)
        fresh = (idx >= 0) & (idx != np.concatenate([[-1], idx[:-1]]))
        return t, fresh, idx


SOURCE_KINDS = ("mrs", "mavlink", "adsb")


@declared
@dataclass(frozen=True)
class SourceSection:
    """[source]: which telemetry the target sends (`tracker sim` starts that
    simulator and points the ingest service at it).

    kind 'mrs': the beacon radio ([frames]); 'mavlink': an autopilot's
    MAVLink telemetry (services/sim/mavlink.py): GLOBAL_POSITION_INT at
    rate_hz, GPS_RAW_INT, attitude and heartbeats, as system `system_id`,
    with a second vehicle (`second_vehicle`) on the same link; 'adsb': the
    aircraft's ADS-B as a dump1090-style receiver serves it (services/sim/adsb.py),
    positions at rate_hz, with `other_aircraft` more aircraft in range.
    baud: the telemetry radio's serial rate (mavlink); adsb_format: which of
    the receiver's two streams `tracker sim` points the ingest at ("beast" |
    "sbs")."""

    kind: str = param("mrs", choices=SOURCE_KINDS, doc="the target's telemetry")
    rate_hz: float = param(5.0, 0.2, 50, "Hz", "position message rate (mavlink, adsb)")
    system_id: int = param(1, 1, 250, "", "MAVLink system id")
    second_vehicle: bool = True
    baud: int = param(57600, 1200, 4_000_000, "baud", "the telemetry radio's serial rate (mavlink)")
    other_aircraft: int = param(3, 0, 50, "", "more aircraft in range (adsb)")
    adsb_format: str = param("beast", choices=("beast", "sbs"), doc="the receiver stream the ingest reads")


@dataclass(frozen=True)
class GimbalSection:
    """[gimbal]: plant fit ('fast' | 'slow'), hold noise, 4.9 Hz resonance,
    the simulated controller's firmware ('ours' | 'original',
    common/models/gimbal_board.py), its fault-machine mode (ours: 'isolated' |
    'board_halt', default 'isolated'; the original: 'original', the default
    for it) and the original's encoder readings at power-on (boot_el_rad,
    boot_az_rad, 0 <= x < 2 pi)."""

    fit: str = "fast"
    hold_noise: bool = True
    resonance: bool = False
    firmware: str = "ours"
    fault_mode: str | None = None
    boot_el_rad: float = 0.0
    boot_az_rad: float = 0.0
    seed: int | None = None

    def __post_init__(self):
        if self.fit not in FIT_NAMES:
            raise ValueError(f"fit={self.fit!r}: allowed {', '.join(FIT_NAMES)}")
        if self.firmware not in BOARD_FIRMWARES:
            raise ValueError(f"firmware={self.firmware!r}: allowed {', '.join(BOARD_FIRMWARES)}")
        if self.fault_mode is None:
            object.__setattr__(self, "fault_mode", "original" if self.firmware == "original" else "isolated")
        if self.fault_mode not in FAULT_MODES:
            raise ValueError(f"fault_mode={self.fault_mode!r}: allowed {', '.join(FAULT_MODES)}")
        if (self.fault_mode == "original") != (self.firmware == "original"):
            raise ValueError(f"fault_mode={self.fault_mode!r} with firmware={self.firmware!r}: the "
                             "original firmware has fault mode 'original', ours 'isolated' or 'board_halt'")
        self.board_config(1)  # validates the boot angles, naming the key
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"seed={self.seed!r}: must be an integer >= 0 (or absent)")

    def board_config(self, feedback_version: int) -> BoardConfig:
        return BoardConfig(firmware=self.firmware, feedback_version=feedback_version,
                           boot_el_rad=self.boot_el_rad, boot_az_rad=self.boot_az_rad)


@dataclass(frozen=True)
class TruthSample:
    """Ground truth at t_s (arrays (n,) / (n, 3)): ENU at the site plus geodetic."""

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    acc_enu_mps2: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_hae_m: np.ndarray
    alt_msl_m: np.ndarray


@declared
@dataclass(frozen=True)
class Scenario:
    """A whole simulation set-up (see the module docstring and docs/simulators.md)."""

    name: str
    seed: int
    duration_s: float = param(lo=0, hi=86400, unit="s", lo_open=True, doc="simulated time")
    site: SiteConfig
    trajectory: TrajectoryConfig
    gps: GpsErrorConfig = field(default_factory=GpsErrorConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    gimbal: GimbalSection = field(default_factory=GimbalSection)
    imu: ImuConfig = field(default_factory=ImuConfig)
    optical: OpticalConfig = field(default_factory=OpticalConfig)
    source: SourceSection = field(default_factory=SourceSection)
    truth_rate_hz: float = param(100.0, 100, 2000, "Hz", "sim/truth rate")
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", self.name):
            raise ValueError(f"name={self.name!r}: allowed 1-64 characters A-Z a-z 0-9 _ . -")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: must be an integer >= 0")

    # -- model factories ------------------------------------------------
    @cached_property
    def site_obj(self) -> Site:
        return self.site.to_site()

    def make_trajectory(self) -> Trajectory:
        return self.trajectory.build()

    def make_gps(self) -> GpsErrorModel:
        return GpsErrorModel(self.gps, seed=self.seed)

    def make_link(self) -> RadioLink:
        return RadioLink(self.link, seed=self.seed)

    def make_gimbal_plant(self, el0_rad: float = 0.0, az0_rad: float = 0.0) -> GimbalPlant:
        g = self.gimbal
        return GimbalPlant(GimbalPlantConfig(
            fit=g.fit, hold_noise=g.hold_noise, resonance=g.resonance,
            seed=self.seed if g.seed is None else g.seed, el0_rad=el0_rad, az0_rad=az0_rad))

    def make_fault_machine(self):
        return make_fault_machine(self.gimbal.fault_mode)

    def make_gimbal_board(self, feedback_version: int = 1) -> GimbalBoard:
        """The simulated gimbal controller (plant + fault machine + firmware)."""
        cfg = self.gimbal.board_config(feedback_version)
        el0, az0 = GimbalBoard.true_boot_angles(cfg)
        return GimbalBoard(cfg, self.make_gimbal_plant(el0, az0), self.make_fault_machine())

    # -- truth ------------------------------------------------------------
    def truth_times(self) -> np.ndarray:
        """The truth sample times over the run, at truth_rate_hz."""
        n = int(math.floor(self.duration_s * self.truth_rate_hz + 1e-9))
        return np.arange(n) / self.truth_rate_hz

    def truth(self, t_s=None, trajectory: Trajectory | None = None) -> TruthSample:
        """Truth at t_s (default: truth_times()), with lat/lon and both heights."""
        t = self.truth_times() if t_s is None else np.asarray(t_s, dtype=float)
        s = (trajectory or self.make_trajectory()).state(t)
        lat, lon, hae = self.site_obj.enu_to_geodetic(s.pos_enu_m)
        hae = np.asarray(hae)
        return TruthSample(t, s.pos_enu_m, s.vel_enu_mps, s.acc_enu_mps2, np.asarray(lat),
                           np.asarray(lon), hae, self.site_obj.hae_to_msl(hae))


_SECTIONS = {"site": SiteConfig, "gps": GpsErrorConfig, "link": LinkConfig,
             "frames": FramesConfig, "gimbal": GimbalSection, "imu": ImuConfig,
             "optical": OpticalConfig,
             "source": SourceSection}
_TOP_KEYS = ("name", "description", "seed", "duration_s", "truth_rate_hz", "trajectory", *_SECTIONS)


def _dotted(e: Exception, where: str) -> str:
    """'gps: cep_m=-1: ...' -> 'gps.cep_m=-1: ...' (build() prefixes with 'where: ')."""
    msg = str(e)
    head = f"{where}: "
    if msg.startswith(head):
        rest = msg[len(head):]
        if rest.startswith(f"{where} "):  # Site's own messages say "site lat_deg=..."
            rest = rest[len(where) + 1:]
        if re.match(r"[A-Za-z_][\w\[\]]*[=:]", rest):
            return f"{where}.{rest}"
    return msg


def scenario_from_table(table: dict, name: str = "scenario") -> Scenario:
    """Build a Scenario from a parsed TOML table (raises ConfigError naming the key)."""
    t = dict(table)
    for k in t:
        if k not in _TOP_KEYS:
            raise ConfigError(f"{k}: unknown key; allowed: {', '.join(_TOP_KEYS)}")
    for k in ("seed", "duration_s", "site", "trajectory"):
        if k not in t:
            raise ConfigError(f"{k}: missing (required keys: seed, duration_s, [site], [trajectory])")
    kw = {}
    for sec, cls in _SECTIONS.items():
        if sec in t:
            if not isinstance(t[sec], dict):
                raise ConfigError(f"{sec}={t[sec]!r}: expected a table [{sec}]")
            try:
                kw[sec] = build(cls, t[sec], sec)
            except (ValueError, TypeError) as e:
                raise ConfigError(_dotted(e, sec)) from None
    tr = t["trajectory"]
    if not isinstance(tr, dict):
        raise ConfigError(f"trajectory={tr!r}: expected a table [trajectory]")
    tr = dict(tr)
    kind = tr.pop("kind", None)
    if kind is None:
        raise ConfigError(f"trajectory.kind: missing; allowed {', '.join(TRAJECTORY_KINDS)}")
    try:
        kw["trajectory"] = TrajectoryConfig(kind, tr)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"trajectory.{e}") from None
    top = {k: t[k] for k in ("seed", "duration_s", "truth_rate_hz", "description") if k in t}
    for k in ("duration_s", "truth_rate_hz"):
        if k in top and type(top[k]) in (int, float):
            top[k] = float(top[k])
    if "description" in top and not isinstance(top["description"], str):
        raise ConfigError(f"description={top['description']!r}: expected a string")
    try:
        return Scenario(name=t.get("name", name), **top, **kw)
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e)) from None


def list_scenarios() -> list[str]:
    """Names of the bundled scenarios (common/scenarios/*.toml)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(path_or_name: str | Path) -> Path:
    """A path as given, or a bare name resolved to common/scenarios/<name>.toml."""
    p = Path(path_or_name)
    if p.suffix == ".toml" or p.is_file() or len(p.parts) > 1:
        return p
    q = SCENARIO_DIR / f"{path_or_name}.toml"
    if not q.is_file():
        raise ConfigError(f"scenario {str(path_or_name)!r}: no such scenario; bundled: "
                          f"{', '.join(list_scenarios())}")
    return q


def load_scenario(path_or_name: str | Path = DEFAULT_SCENARIO, overrides: list[str] | None = None) -> Scenario:
    """Load a scenario file (a path, or a bundled name), applying `a.b=value` overrides."""
    p = scenario_path(path_or_name)
    table = load_toml(p)
    if overrides:
        table = apply_overrides(table, overrides)
    try:
        return scenario_from_table(table, name=p.stem)
    except ConfigError as e:
        raise ConfigError(f"{p.name}: {e}") from None
