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

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from mission.frames import GeoPoint
from mission.link.settings import LinkSettings
from mission.observation import GPS_FIX_TYPES
from mission.runner_core import CoreSettings, CorrectionLimits, TransitSettings
from mission.plan_rules import PlanRuleLimits
from mission.safety import Geofence, SafetyLimits
from mission.servo import ServoSettings
from perception.settings import PerceptionSettings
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


@dataclass(frozen=True)
class CameraSelection:
    """Robot 1's RGB-D source: a RealSense, a recorded .npz file, the synthetic renderer, or none."""

    source: str = "none"
    recording: Optional[Path] = None     # .npz for source "recorded"
    loop: bool = False                   # replay the recording from the start when it ends
    worker: str = "process"              # "process" (PerceptionProcess) or "thread" (PerceptionWorker)


@dataclass(frozen=True)
class RobotConfig:
    robot: int                           # 1 (camera, +d/2 along y_T) or 2
    role: str                            # "leader": runs perception + servo for both; "follower"
    autopilot_url: str
    world_origin: GeoPoint               # the RTK base = origin of the world frame W
    link: LinkSettings
    setpoint_rate_hz: float
    auto_takeoff: bool                   # simulation only: the runner arms and takes off itself
    takeoff_altitude: float              # m above the take-off point (auto_takeoff)
    transit: TransitSettings
    corrections: CorrectionLimits
    limits: SafetyLimits
    log_dir: Path
    camera: CameraSelection
    servo: ServoSettings
    perception: PerceptionSettings
    source: Path                         # the file it was read from

    @property
    def transit_speed(self) -> float:
        return self.transit.speed

    rope_constants: Any = None           # {"rope_length": m} the config states (a plan must agree), or {}

    def core_settings(self) -> CoreSettings:
        """The settings of the pure runner core (`mission.runner_core.RunnerCore`)."""
        return CoreSettings(robot=self.robot, limits=self.limits, transit=self.transit,
                            corrections=self.corrections, auto_takeoff=self.auto_takeoff,
                            rope_constants=dict(self.rope_constants or {}))

    @classmethod
    def load(cls, path: str | Path) -> "RobotConfig":
        """Read and validate a robot config file (errors: `InputError` naming the file and key)."""
        path = Path(path)
        with Section.from_yaml(path) as s:
            return cls.from_section(s, path)

    @classmethod
    def from_section(cls, s: Section, path: Path) -> "RobotConfig":
        base = path.resolve().parent
        robot = s.number("robot", min=1, max=2, integer=True)
        role = s.string("role", "leader" if robot == 1 else "follower", choices=ROLES)
        autopilot_url = check_autopilot_url(s.string("autopilot_url"), s.key_path("autopilot_url"), s.source)

        with s.section("world_origin") as o:
            lat = o.number("lat_deg", min=-90.0, max=90.0)
            lon = o.number("lon_deg", min=-180.0, max=180.0)
            alt = o.number("alt_m", min=-1000.0, max=20000.0)
        world_origin = GeoPoint(lat, lon, alt)

        link = LinkSettings.from_section(s.section("link"))
        rate = s.number("setpoint_rate_hz", 50.0, min=5.0, max=250.0)
        auto_takeoff = s.boolean("auto_takeoff", False)
        takeoff_altitude = s.number("takeoff_altitude", 2.5, min=0.5, max=50.0)

        with s.section("transit", {}) as t:
            d = TransitSettings()
            transit = TransitSettings(
                speed=t.number("speed", d.speed, min=0.0, max=5.0, min_exclusive=True),
                accel=t.number("accel", d.accel, min=0.0, max=5.0, min_exclusive=True),
                yaw_rate=math.radians(t.number("yaw_rate_deg", math.degrees(d.yaw_rate), min=0.0, max=180.0,
                                               min_exclusive=True)),
                arrive_radius=t.number("arrive_radius", d.arrive_radius, min=0.0, max=5.0, min_exclusive=True),
                arrive_yaw=math.radians(t.number("arrive_yaw_deg", math.degrees(d.arrive_yaw), min=0.0, max=180.0,
                                                 min_exclusive=True)),
                timeout_margin=t.number("timeout_margin", d.timeout_margin, min=0.0, max=600.0),
                offboard_timeout=t.number("offboard_timeout", d.offboard_timeout, min=0.1, max=30.0),
                ready_timeout=t.number("ready_timeout", d.ready_timeout, min=1.0, max=3600.0),
                peer_join_timeout=t.number("peer_join_timeout", d.peer_join_timeout, min=0.1, max=60.0),
                # PX4 enables offboard only after more than a second of setpoints (docs v1.16)
                offboard_warmup=t.number("offboard_warmup", d.offboard_warmup, min=1.0, max=10.0,
                                         min_exclusive=True),
                offboard_retry=t.number("offboard_retry", d.offboard_retry, min=0.1, max=5.0),
                start_skew=t.number("start_skew", d.start_skew, min=0.0, max=10.0),
            )

        with s.section("limits") as lim:
            corrections, limits = _limits(lim)
        if transit.speed > limits.plan.max_speed:
            raise s.error("transit.speed", f"must be <= limits.max_speed ({limits.plan.max_speed:g} m/s), "
                                           f"got {transit.speed:g}")

        log_dir = _resolve(base, s.string("log_dir", "logs"))
        camera = _camera(s.section("camera", {}), base)
        if role == "leader" and camera.source == "none":
            raise s.error("camera.source", "the leader runs the rope perception and needs a camera "
                                           f"(one of {', '.join(CAMERA_SOURCES[:-1])})")
        servo = ServoSettings.from_section(s.section("servo", {}))
        stated = s.data.get("perception") if isinstance(s.data.get("perception"), dict) else {}
        perception = PerceptionSettings.from_section(s.section("perception", {}))
        rope_constants = {"rope_length": perception.rope_length} if "rope_length" in stated else {}
        return cls(rope_constants=rope_constants, robot=robot, role=role, autopilot_url=autopilot_url, world_origin=world_origin, link=link,
                   setpoint_rate_hz=rate, auto_takeoff=auto_takeoff, takeoff_altitude=takeoff_altitude,
                   transit=transit, corrections=corrections, limits=limits, log_dir=log_dir, camera=camera,
                   servo=servo, perception=perception, source=path)


def _resolve(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _camera(c: Section, base: Path) -> CameraSelection:
    with c:
        source = c.string("source", "none", choices=CAMERA_SOURCES)
        recording = c.string("recording", None)
        loop = c.boolean("loop", False)
        worker = c.string("worker", "process", choices=CAMERA_WORKERS)
        if source == "recorded":
            if recording is None:
                raise c.error("recording", "missing (required for source: recorded): the .npz file to replay")
            path = _resolve(base, recording)
            if not path.is_file():
                raise c.error("recording", f"file not found: {path}")
            return CameraSelection(source, path, loop, worker)
        if recording is not None:
            raise c.error("recording", f"only used with source: recorded (source is {source!r})")
        return CameraSelection(source, None, loop, worker)


def _geofence(g: Section) -> Geofence:
    with g:
        z_min = g.number("z_min")
        z_max = g.number("z_max")
        if z_max <= z_min:
            raise g.error("z_max", f"must be above z_min ({z_min:g}), got {z_max:g}")
        if g.has("box") == g.has("polygon"):
            raise g.error(None, "needs exactly one of box: {min: [x, y], max: [x, y]} or polygon: [[x, y], ...]")
        if g.has("box"):
            with g.section("box") as b:
                lo, hi = b.vector("min", 2), b.vector("max", 2)
                if not (lo < hi).all():
                    raise b.error("max", f"must be above min in x and y, got min {lo.tolist()} max {hi.tolist()}")
            return Geofence.box(lo, hi, z_min, z_max)
        pts = g.sequence("polygon", min_len=3)
        key = g.key_path("polygon")
        poly = np.array([check_vector(p, 2, f"{key}[{i}]", g.source) for i, p in enumerate(pts)])
        try:
            return Geofence(poly, z_min, z_max)
        except ValueError as exc:
            raise g.error("polygon", str(exc)) from None


def _limits(lim: Section) -> tuple[CorrectionLimits, SafetyLimits]:
    dc = CorrectionLimits()
    with lim.section("correction", {}) as c:
        corrections = CorrectionLimits(
            max_norm=c.number("max", dc.max_norm, min=0.0, max=3.0),
            rate_max=c.number("rate_max", dc.rate_max, min=0.0, max=3.0),
            stale_after=c.number("stale_after", dc.stale_after, min=0.0, max=10.0, min_exclusive=True),
        )
    geofence = _geofence(lim.section("geofence"))
    d = SafetyLimits(geofence=geofence)
    with lim.section("tracking_error", {}) as te:
        tracking_max = te.number("max", d.tracking_error_max, min=0.05, max=20.0)
        tracking_time = te.number("duration", d.tracking_error_time, min=0.0, max=60.0)
    with lim.section("peer_timeout", {}) as pt:
        freeze = pt.number("freeze_after", d.peer_freeze_after, min=0.0, max=10.0, min_exclusive=True)
        abort = pt.number("abort_after", d.peer_abort_after, min=0.0, max=60.0, min_exclusive=True)
        if abort < freeze:
            raise pt.error("abort_after", f"must be >= freeze_after ({freeze:g}), got {abort:g}")
        lost_abort = pt.number("lost_abort_after", d.peer_lost_abort_after, min=0.0, max=60.0)
        if lost_abort > abort:
            raise pt.error("lost_abort_after", f"must be <= abort_after ({abort:g}), got {lost_abort:g}")
    dp = PlanRuleLimits()
    with lim.section("plan", {}) as pl:
        plan_limits = PlanRuleLimits(
            max_speed=lim.number("max_speed", dp.max_speed, min=0.0, max=20.0, min_exclusive=True),
            max_accel=lim.number("max_accel", dp.max_accel, min=0.0, max=20.0, min_exclusive=True),
            separation_margin=pl.number("separation_margin", dp.separation_margin, min=0.0, max=5.0),
            slack_margin=pl.number("slack_margin", dp.slack_margin, min=0.0, max=5.0),
            velocity_tolerance=pl.number("velocity_tolerance", dp.velocity_tolerance, min=0.0, max=5.0),
            hook_tolerance=pl.number("hook_tolerance", dp.hook_tolerance, min=0.0, max=1.0),
        )
    limits = SafetyLimits(
        geofence=geofence,
        plan=plan_limits,
        takeover_distance=lim.number("takeover_distance", d.takeover_distance, min=0.05, max=50.0),
        setpoint_tolerance=lim.number("setpoint_tolerance", d.setpoint_tolerance, min=0.0, max=1.0),
        min_separation=lim.number("min_separation", d.min_separation, min=0.1, max=10.0),
        tracking_error_max=tracking_max,
        tracking_error_time=tracking_time,
        battery_min_percent=lim.number("battery_min_percent", d.battery_min_percent, min=0.0, max=100.0),
        gps_fix_min=GPS_FIX_TYPES[lim.string("gps_fix_min", "fix_3d", choices=tuple(GPS_FIX_TYPES)[2:])],
        peer_freeze_after=freeze,
        peer_abort_after=abort,
        peer_lost_abort_after=lost_abort,
        clock_skew_max=lim.number("clock_skew_max", d.clock_skew_max, min=0.0, max=5.0, min_exclusive=True),
        start_lead_max=lim.number("start_lead_max", d.start_lead_max, min=1.0, max=600.0),
        start_commit_s=lim.number("start_commit_s", d.start_commit_s, min=0.05, max=5.0),
        telemetry_timeout=lim.number("telemetry_timeout", d.telemetry_timeout, min=0.05, max=10.0),
    )
    return corrections, limits


__all__ = ["RobotConfig", "CameraSelection", "check_autopilot_url", "ROLES", "CAMERA_SOURCES", "CAMERA_WORKERS"]
