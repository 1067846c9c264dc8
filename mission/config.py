"""Robot config YAML (`config/robot1.yaml`, ...) -> `RobotConfig`, every key validated at start-up.

Read through `planner.validate.Section`: a wrong type, an out-of-range value, a missing required key
or an unknown key (typo) is an `InputError` naming the file and the dotted key, e.g.
``robot1.yaml: limits.geofence.z_min: must be a number, got 'low'``. Relative paths (log_dir,
camera.recording, link.key_file) are resolved against the config file's folder, so a config works
from any working directory.

Sections owned by other modules are parsed by them: ``link:`` by
`mission.link.settings.LinkSettings.from_section`, ``perception:`` by
`perception.settings.PerceptionSettings.from_section`, ``servo:`` by
`mission.servo.ServoSettings.from_section`.

Units: SI; angles in the file in degrees (keys ending in ``_deg``), radians in the dataclasses.
World frame W (x north, y west, z up; origin the RTK base given as ``world_origin``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from mission.frames import GeoPoint
from mission.link.settings import LinkSettings
from mission.observation import GPS_FIX_TYPES
from mission.runner_core import CoreSettings, CorrectionLimits, TransitSettings
from mission.plan_rules import PlanRuleLimits
from mission.safety import Geofence, SafetyLimits
from mission.litter_tracker import LitterTrackerSettings
from mission.servo import ServoSettings
from perception.settings import PerceptionSettings
from planner.declare import read_settings, setting
from planner.validate import InputError, Section, check_vector

ROLES = ("leader", "follower")
CAMERA_SOURCES = ("realsense", "recorded", "synthetic", "none")
#: where robot 1's camera + estimator run (mission.runner_perception): a child process (default: the
#: estimator's Python never holds the control loop's GIL; measured in bench/runner.py) or a thread
CAMERA_WORKERS = ("process", "thread")

_NET_URL = re.compile(r"^(udpin|udpout|tcpin|tcpout)://(?P<host>[^:/\s]+):(?P<port>\d{1,5})$")
_SERIAL_URL = re.compile(r"^serial://(?P<dev>/[^:\s]+)(:(?P<baud>\d+))?$")


def check_autopilot_url(url: str, key: str, source: Any = None) -> str:
    """A MAVSDK 4 connection URL: udpin/udpout/tcpin/tcpout://HOST:PORT or serial:///dev/X[:BAUD]."""
    if url.startswith("udp://") or url.startswith("tcp://"):
        raise InputError(f"{url!r}: the udp:// and tcp:// forms are deprecated in MAVSDK 4; use "
                         f"udpin://0.0.0.0:PORT to listen or udpout://HOST:PORT to send", key, source)
    m = _NET_URL.match(url)
    if m:
        if not 1 <= int(m["port"]) <= 65535:
            raise InputError(f"port must be 1-65535, got {m['port']}", key, source)
        return url
    m = _SERIAL_URL.match(url)
    if m:
        if m["baud"] is not None and int(m["baud"]) <= 0:
            raise InputError(f"baud rate must be positive, got {m['baud']}", key, source)
        return url
    raise InputError(f"must be udpin://IP:PORT, udpout://IP:PORT, tcpin://IP:PORT, tcpout://IP:PORT or "
                     f"serial:///dev/DEVICE:BAUD, got {url!r}", key, source)


def _base(section: Section) -> Path:
    """The folder relative paths are resolved against: the config file's."""
    return Path(section.source).resolve().parent if section.source else Path.cwd()


def _resolve(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _path(default: Optional[str]):
    """A parse function: a path relative to the config file's folder (None when absent and no default)."""
    def parse(section: Section, key: str) -> Optional[Path]:
        value = section.string(key, default)
        return None if value is None else _resolve(_base(section), value)
    return parse


@dataclass(frozen=True)
class CameraSelection:
    """Robot 1's RGB-D source: a RealSense, a recorded .npz file, the synthetic renderer, or none."""

    source: str = setting("none", "robot 1's RGB-D source", choices=CAMERA_SOURCES)
    recording: Optional[Path] = setting(None, ".npz file for source recorded (relative: to this file's folder)",
                                        parse=_path(None), kind="path")
    loop: bool = setting(False, "replay the recording from the start when it ends")
    worker: str = setting("process", "where the estimator runs: a child process (PerceptionProcess) or a thread "
                                     "(PerceptionWorker)", choices=CAMERA_WORKERS)

    @classmethod
    def _check(cls, v: dict, c: Section) -> None:
        if v["source"] == "recorded":
            if v["recording"] is None:
                raise c.error("recording", "missing (required for source: recorded): the .npz file to replay")
            if not v["recording"].is_file():
                raise c.error("recording", f"file not found: {v['recording']}")
        elif v["recording"] is not None:
            raise c.error("recording", f"only used with source: recorded (source is {v['source']!r})")


@dataclass(frozen=True)
class _WorldOrigin:
    lat_deg: float = setting(doc="latitude of the RTK base (WGS-84)", unit="deg", min=-90.0, max=90.0)
    lon_deg: float = setting(doc="longitude of the RTK base", unit="deg", min=-180.0, max=180.0)
    alt_m: float = setting(doc="altitude of the RTK base (WGS-84 ellipsoid)", unit="m", min=-1000.0, max=20000.0)


def _world_origin(section: Section, key: str) -> GeoPoint:
    o = read_settings(_WorldOrigin, section.section(key))
    return GeoPoint(o.lat_deg, o.lon_deg, o.alt_m)


def _autopilot_url(section: Section, key: str) -> str:
    return check_autopilot_url(section.string(key), section.key_path(key), section.source)


def _link(section: Section, key: str) -> LinkSettings:
    return LinkSettings.from_section(section.section(key))


@dataclass(frozen=True)
class _Box:
    min: tuple[float, float] = setting(doc="the smallest x and y (world)", unit="m", n=2)
    max: tuple[float, float] = setting(doc="the largest x and y (world)", unit="m", n=2)

    @classmethod
    def _check(cls, v: dict, b: Section) -> None:
        lo, hi = np.asarray(v["min"]), np.asarray(v["max"])
        if not (lo < hi).all():
            raise b.error("max", f"must be above min in x and y, got min {lo.tolist()} max {hi.tolist()}")


def _polygon(g: Section, key: str) -> Optional[np.ndarray]:
    if not g.has(key):
        return g.raw(key, None)
    pts = g.sequence(key, min_len=3)
    return np.array([check_vector(p, 2, f"{g.key_path(key)}[{i}]", g.source) for i, p in enumerate(pts)])


@dataclass(frozen=True)
class _GeofenceKeys:
    """limits.geofence: an altitude band and exactly one of a box or a polygon (world frame W)."""

    z_min: float = setting(doc="lowest allowed height (world z)", unit="m")
    z_max: float = setting(doc="highest allowed height (world z)", unit="m")
    box: Optional[_Box] = setting(None, "an axis-aligned box {min: [x, y], max: [x, y]}")
    polygon: Optional[np.ndarray] = setting(None, "a simple polygon [[x, y], ...] of at least 3 vertices",
                                            unit="m", parse=_polygon, kind="list of [x, y]")

    @classmethod
    def _check(cls, v: dict, g: Section) -> None:
        if v["z_max"] <= v["z_min"]:
            raise g.error("z_max", f"must be above z_min ({v['z_min']:g}), got {v['z_max']:g}")
        if (v["box"] is None) == (v["polygon"] is None):
            raise g.error(None, "needs exactly one of box: {min: [x, y], max: [x, y]} or polygon: [[x, y], ...]")


def _geofence(g: Section) -> Geofence:
    k = read_settings(_GeofenceKeys, g)
    if k.box is not None:
        return Geofence.box(np.asarray(k.box.min), np.asarray(k.box.max), k.z_min, k.z_max)
    try:
        return Geofence(k.polygon, k.z_min, k.z_max)
    except ValueError as exc:
        raise g.error("polygon", str(exc)) from None


@dataclass(frozen=True)
class _VehicleLimits:
    """`limits.max_speed` and `limits.max_accel`: kept in `PlanRuleLimits` with the `limits.plan` keys."""

    max_speed: float = setting(PlanRuleLimits.max_speed, "sample-to-sample speed and feed-forward, either robot",
                               unit="m/s", min=0.0, min_exclusive=True, max=20.0)
    max_accel: float = setting(PlanRuleLimits.max_accel, "second differences, either robot", unit="m/s²", min=0.0,
                               min_exclusive=True, max=20.0)


def _limits(section: Section, key: str) -> tuple[CorrectionLimits, SafetyLimits]:
    with section.section(key) as lim:
        corrections = read_settings(CorrectionLimits, lim.section("correction", {}))
        geofence = _geofence(lim.section("geofence"))
        fix = GPS_FIX_TYPES[lim.string("gps_fix_min", "fix_3d", choices=tuple(GPS_FIX_TYPES)[2:])]
        vehicle = read_settings(_VehicleLimits, Section({k: lim.raw(k) for k in ("max_speed", "max_accel")
                                                         if lim.has(k)}, lim.path, lim.source))
        plan = read_settings(PlanRuleLimits, lim.section("plan", {}), max_speed=vehicle.max_speed,
                             max_accel=vehicle.max_accel)
        return corrections, read_settings(SafetyLimits, lim, geofence=geofence, gps_fix_min=fix, plan=plan)


@dataclass(frozen=True)
class RobotConfig:
    """One robot's config (config/robot1.yaml, robot2.yaml, *-sim.yaml)."""

    robot: int = setting(doc="1 (the camera, +d/2 along y_T) or 2", min=1, max=2)
    autopilot_url: str = setting(doc="MAVSDK 4 connection: udpin://IP:PORT, udpout://, tcpin://, tcpout:// or "
                                     "serial:///dev/DEVICE:BAUD", parse=_autopilot_url, kind="URL")
    world_origin: GeoPoint = setting(doc="the RTK base = origin of the world frame W", parse=_world_origin,
                                     kind="mapping", expand=(("", _WorldOrigin),))
    link: LinkSettings = setting(doc="the Zenoh link", parse=_link, kind="mapping", expand=(("", LinkSettings),))
    limits: SafetyLimits = setting(doc="the supervisor's limits (and limits.correction)", parse=_limits,
                                   kind="mapping", expand=(("correction", CorrectionLimits), ("", _VehicleLimits),
                                                           ("", SafetyLimits), ("geofence", _GeofenceKeys),
                                                           ("plan", PlanRuleLimits)))
    role: str = setting(None, "leader: runs perception + servo for both (default of robot 1); follower (of "
                              "robot 2)", choices=ROLES)
    setpoint_rate_hz: float = setting(50.0, "rate of the offboard setpoints and of the runner's loop", unit="Hz",
                                      min=5.0, max=250.0)
    auto_takeoff: bool = setting(False, "simulation only: the runner arms and takes off itself")
    takeoff_altitude: float = setting(2.5, "above the take-off point (auto_takeoff)", unit="m", min=0.5, max=50.0)
    transit: TransitSettings = setting(doc="the flight to the start pose", factory=TransitSettings)
    log_dir: Path = setting(doc="flight logs (relative: to this file's folder)", parse=_path("logs"), kind="path",
                            factory=lambda: Path("logs"))
    camera: CameraSelection = setting(doc="robot 1's camera", factory=CameraSelection)
    servo: ServoSettings = setting(doc="the shape servo (leader)", factory=ServoSettings)
    perception: PerceptionSettings = setting(doc="the rope estimator (leader)", factory=PerceptionSettings)
    litter_tracker: LitterTrackerSettings = setting(doc="the floating litter's tracks (leader; mission.litter_tracker)",
                                                    factory=LitterTrackerSettings)
    corrections: CorrectionLimits = field(default_factory=CorrectionLimits)   # limits.correction, read with limits
    source: Path = field(default_factory=Path)                              # the file it was read from

    rope_constants: Any = None           # {"rope_length": m} the config states (a plan must agree), or {}

    @property
    def transit_speed(self) -> float:
        return self.transit.speed

    def core_settings(self) -> CoreSettings:
        """The settings of the pure runner core (`mission.runner_core.RunnerCore`)."""
        return CoreSettings(robot=self.robot, limits=self.limits, transit=self.transit,
                            corrections=self.corrections, auto_takeoff=self.auto_takeoff,
                            rope_constants=dict(self.rope_constants or {}))

    @classmethod
    def load(cls, path: str | Path) -> "RobotConfig":
        """Read and validate a robot config file (errors: `InputError` naming the file and key)."""
        path = Path(path)
        return cls.from_section(Section.from_yaml(path), path)

    @classmethod
    def from_section(cls, s: Section, path: Path) -> "RobotConfig":
        return read_settings(cls, s, source=path)

    @classmethod
    def _check(cls, v: dict, s: Section) -> None:
        v["corrections"], v["limits"] = v["limits"]
        v["role"] = v["role"] or ("leader" if v["robot"] == 1 else "follower")
        max_speed = v["limits"].plan.max_speed
        if v["transit"].speed > max_speed:
            raise s.error("transit.speed", f"must be <= limits.max_speed ({max_speed:g} m/s), "
                                           f"got {v['transit'].speed:g}")
        stated = s.data.get("perception") if isinstance(s.data.get("perception"), dict) else {}
        v["rope_constants"] = {"rope_length": v["perception"].rope_length} if "rope_length" in stated else {}
        if v["role"] == "leader" and v["camera"].source == "none":
            raise s.error("camera.source", "the leader runs the rope perception and needs a camera "
                                           f"(one of {', '.join(CAMERA_SOURCES[:-1])})")


__all__ = ["RobotConfig", "CameraSelection", "check_autopilot_url", "ROLES", "CAMERA_SOURCES", "CAMERA_WORKERS"]
