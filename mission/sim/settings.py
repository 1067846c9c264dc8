"""The scenario's ``simulation:`` section: the world the simulator flies in, validated key by key.

The planner keeps the section raw (``scenario.simulation``, a dict); this module owns its keys.
Everything is optional; an absent section is a calm day with RTK on both robots. SI units, world
frame W (x north, y west, z up), angles nowhere. Example with every key::

    simulation:
      seed: 0                    # random seed of gusts, GPS noise, camera noise, frame drops
      surface: water             # water: the litter floats and drifts; grass: it stays put (camera
                                 # background too)
      duration_margin: 3.0       # s flown after the plan's last sample (hold at the end)
      physics_rate_hz: 50        # integration rate of the vehicle + rope + litter dynamics
      camera_rate_hz: 30         # robot 1's RGB-D frame rate
      wind:
        velocity: [1.0, 0.0, 0.0]  # steady wind, m/s, world frame (blowing towards +x)
        gust_std: 0.5            # m/s, standard deviation of each gust component (Gauss-Markov)
        gust_time_constant: 2.0  # s, correlation time of the gusts
        drag: 0.35               # N/(m/s), linear aerodynamic drag of one vehicle
      current: [0.0, 0.0, 0.0]   # water current at the surface, m/s (z ignored)
      gps:                       # per robot; kind sets defaults, explicit keys override them
        robot1: {kind: rtk}      # rtk: 0.02 m noise, no bias, fix rtk_fixed; gps: 0.5 m noise, 1.0 m
                                 # random bias, fix fix_3d
        # robot1: {kind: rtk, fix: rtk_float}   # fix: the GPS fix type the autopilot reports
        #                        # (no_gps, no_fix, fix_2d, fix_3d, fix_dgps, rtk_float, rtk_fixed)
        robot2: {kind: gps, noise_std: 0.3, bias: [0.4, -0.2, 0.0], time_constant: 5.0}
      camera:
        enabled: true            # false: the exact-shape estimate with noise (Monte Carlo speed)
        width: 320               # px, synthetic image size (640x480 renders ~7x slower); K scales with it
        height: 240
        depth_noise: 0.0025      # depth noise sigma_z = depth_noise * z^2 [m] (RealSense-like)
        estimate_noise: {a: 0.05, b: 0.05, psi: 0.01}   # std of the exact-model estimate (camera off)
        frame_drop: 0.0          # probability that a frame is lost
      downwash:
        induced_velocity: 6.5    # m/s, hover induced velocity sqrt(T/(2 rho A)) of a 2 kg X500
        core_radius: 0.2         # m, jet radius at the rotor plane
        spread: 0.1              # jet widening per metre of height (tan of the half-angle)
        drift_factor: 0.05       # litter drift speed per unit air speed at the surface
                                 # (tuned so that the water channel's w = 0 run loses the litter to
                                 # the downwash and w >= 1 catches it, as observed in the paper)
      litter:
        radius: 0.10             # m, horizontal radius of the litter item
        relaxation_time: 1.5     # s, time for the litter's drift to follow a change of forcing
        randomize_radius: 0.0    # m, litter placed uniformly in a disc of this radius (per run)
        wind_factor: 0.02        # leeway: litter drift speed per unit wind speed
      capture:
        contact_height: 0.08     # m, rope points at or below this height have their hooks in the water
                                 # (the hooks hang ~5 cm below the rope; +3 cm: the planned parabola
                                 # sags ~3 cm more than the true catenary of the same length)
        hook_reach: 0.05         # m, how far the hooks reach beyond the rope's centre line
      rope:
        segments: 40             # samples of the catenary along its length
        taut_stiffness: 400.0    # N/m, elastic term once the attachments are further apart than L
        max_force: 30.0          # N, bound of the rope force on one vehicle
      events:                    # scripted faults, in seconds from the start of the plan
        - {at: 5.0, rc_switch: robot1}   # the pilot takes over robot 1 (PX4 POSCTL)
        - {at: 7.0, kill: robot2}        # robot 2's link and runner die

The random parts (gusts, GPS noise and drawn biases — ``bias_std``, default 1 m for kind ``gps``, 0
for ``rtk`` —, camera noise, frame drops, litter placement) come from
``numpy.random.default_rng(seed)``: a run is reproducible. The vehicles fly on their GPS estimate
(PX4's EKF), so a bias displaces the true vehicle by minus the bias.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mission.observation import GPS_FIX_TYPES
from planner.validate import InputError, Section

ROBOTS = ("robot1", "robot2")

#: GPS defaults per receiver kind: (white+correlated noise std [m], bias std [m], correlation time [s]).
GPS_KINDS = {
    "rtk": (0.02, 0.0, 1.0),
    "gps": (0.5, 1.0, 5.0),
}
#: the fix type (config name, `mission.observation.GPS_FIX_TYPES`) each kind reports by default
GPS_KIND_FIX = {"rtk": "rtk_fixed", "gps": "fix_3d"}


@dataclass(frozen=True)
class WindSettings:
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gust_std: float = 0.0
    gust_time_constant: float = 2.0
    drag: float = 0.35


@dataclass(frozen=True)
class GpsSettings:
    """One robot's position sensor. `bias` None means: draw it from N(0, bias_std²) per run."""
    kind: str = "rtk"
    noise_std: float = 0.02
    bias: np.ndarray | None = None
    bias_std: float = 0.0
    time_constant: float = 1.0
    fix: int = GPS_FIX_TYPES["rtk_fixed"]   # GPS fix type the autopilot reports (MAVSDK FixType value)


@dataclass(frozen=True)
class CameraSettings:
    enabled: bool = True
    width: int = 320
    height: int = 240
    depth_noise: float = 0.0025
    estimate_noise: tuple[float, float, float] = (0.05, 0.05, 0.01)   # a [1/m], b [-], psi [rad]
    frame_drop: float = 0.0


@dataclass(frozen=True)
class DownwashSettings:
    induced_velocity: float = 6.5
    core_radius: float = 0.2
    spread: float = 0.1
    drift_factor: float = 0.05


@dataclass(frozen=True)
class LitterSettings:
    radius: float = 0.10
    relaxation_time: float = 1.5
    randomize_radius: float = 0.0
    wind_factor: float = 0.02


@dataclass(frozen=True)
class CaptureSettings:
    contact_height: float = 0.08
    hook_reach: float = 0.05


@dataclass(frozen=True)
class RopeSimSettings:
    segments: int = 40
    taut_stiffness: float = 400.0
    max_force: float = 30.0


@dataclass(frozen=True)
class Event:
    """A scripted fault: at `at` seconds after the plan's start, `kind` ('rc_switch' | 'kill') hits `robot`."""
    at: float
    kind: str
    robot: str


@dataclass(frozen=True)
class SimSettings:
    seed: int = 0
    surface: str = "water"
    duration_margin: float = 3.0
    physics_rate_hz: float = 50.0
    camera_rate_hz: float = 30.0
    wind: WindSettings = field(default_factory=WindSettings)
    current: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gps: dict[str, GpsSettings] = field(default_factory=lambda: {r: GpsSettings() for r in ROBOTS})
    camera: CameraSettings = field(default_factory=CameraSettings)
    downwash: DownwashSettings = field(default_factory=DownwashSettings)
    litter: LitterSettings = field(default_factory=LitterSettings)
    capture: CaptureSettings = field(default_factory=CaptureSettings)
    rope: RopeSimSettings = field(default_factory=RopeSimSettings)
    events: tuple[Event, ...] = ()

    def with_(self, **changes: Any) -> "SimSettings":
        """A copy with some fields replaced (command-line overrides, sweeps)."""
        return replace(self, **changes)


def _gps(sec: Section) -> GpsSettings:
    kind = sec.string("kind", "rtk", choices=tuple(GPS_KINDS))
    noise, bias_std, tau = GPS_KINDS[kind]
    bias = sec.vector("bias") if sec.has("bias") else None
    out = GpsSettings(
        kind=kind,
        noise_std=sec.number("noise_std", noise, min=0.0, max=20.0),
        bias=bias,
        bias_std=sec.number("bias_std", bias_std, min=0.0, max=20.0),
        time_constant=sec.number("time_constant", tau, min=0.0, max=1e4, min_exclusive=True),
        fix=GPS_FIX_TYPES[sec.string("fix", GPS_KIND_FIX[kind], choices=tuple(GPS_FIX_TYPES))],
    )
    sec.done()
    return out


def parse_simulation(data: Any, source: str | Path | None = None, path: str = "simulation") -> SimSettings:
    """Validate the raw ``simulation:`` mapping (None = all defaults). Errors name `source` and the key."""
    with Section(data, path, source) as sim:
        seed = sim.number("seed", 0, min=0, max=2**63 - 1, integer=True)
        surface = sim.string("surface", "water", choices=("water", "grass"))
        margin = sim.number("duration_margin", 3.0, min=0.0, max=600.0)
        physics = sim.number("physics_rate_hz", 50.0, min=50.0, max=2000.0)
        camera_rate = sim.number("camera_rate_hz", 30.0, min=1.0, max=120.0)
        if camera_rate > physics:
            raise sim.error("camera_rate_hz", f"must be <= physics_rate_hz ({physics:g}), got {camera_rate:g}")

        with sim.section("wind", {}) as w:
            wind = WindSettings(
                velocity=w.vector("velocity", default=[0.0, 0.0, 0.0]),
                gust_std=w.number("gust_std", 0.0, min=0.0, max=20.0),
                gust_time_constant=w.number("gust_time_constant", 2.0, min=0.0, max=1e3, min_exclusive=True),
                drag=w.number("drag", 0.35, min=0.0, max=20.0),
            )
        current = sim.vector("current", default=[0.0, 0.0, 0.0])
        current = np.array([current[0], current[1], 0.0])

        gps = {}
        with sim.section("gps", {}) as g:
            for robot in ROBOTS:
                gps[robot] = _gps(g.section(robot, {}))

        with sim.section("camera", {}) as c:
            est = c.section("estimate_noise", {})
            estimate_noise = (est.number("a", 0.05, min=0.0, max=10.0), est.number("b", 0.05, min=0.0, max=10.0),
                              est.number("psi", 0.01, min=0.0, max=1.0))
            est.done()
            camera = CameraSettings(
                enabled=c.boolean("enabled", True),
                width=c.number("width", 320, min=64, max=1920, integer=True),
                height=c.number("height", 240, min=48, max=1080, integer=True),
                depth_noise=c.number("depth_noise", 0.0025, min=0.0, max=1.0),
                estimate_noise=estimate_noise,
                frame_drop=c.number("frame_drop", 0.0, min=0.0, max=1.0),
            )

        with sim.section("downwash", {}) as dw:
            downwash = DownwashSettings(
                induced_velocity=dw.number("induced_velocity", 6.5, min=0.0, max=50.0),
                core_radius=dw.number("core_radius", 0.2, min=0.01, max=5.0),
                spread=dw.number("spread", 0.1, min=0.0, max=5.0),
                drift_factor=dw.number("drift_factor", 0.05, min=0.0, max=1.0),
            )

        with sim.section("litter", {}) as li:
            litter = LitterSettings(
                radius=li.number("radius", 0.10, min=0.0, max=5.0),
                relaxation_time=li.number("relaxation_time", 1.5, min=0.01, max=1e3),
                randomize_radius=li.number("randomize_radius", 0.0, min=0.0, max=50.0),
                wind_factor=li.number("wind_factor", 0.02, min=0.0, max=1.0),
            )

        with sim.section("capture", {}) as ca:
            capture = CaptureSettings(
                contact_height=ca.number("contact_height", 0.08, min=0.0, max=1.0),
                hook_reach=ca.number("hook_reach", 0.05, min=0.0, max=1.0),
            )

        with sim.section("rope", {}) as ro:
            rope = RopeSimSettings(
                segments=ro.number("segments", 40, min=8, max=1000, integer=True),
                taut_stiffness=ro.number("taut_stiffness", 400.0, min=1.0, max=1e6),
                max_force=ro.number("max_force", 30.0, min=1.0, max=1e4),
            )

        events = []
        for i, raw in enumerate(sim.sequence("events", [])):
            with Section(raw, sim.key_path("events") + f"[{i}]", source) as ev:
                at = ev.number("at", min=0.0)
                kinds = [k for k in ("rc_switch", "kill") if ev.has(k)]
                if len(kinds) != 1:
                    raise ev.error(None, "needs exactly one of 'rc_switch: ROBOT' or 'kill: ROBOT'")
                robot = ev.string(kinds[0], choices=ROBOTS)
                events.append(Event(at, kinds[0], robot))

    return SimSettings(
        seed=seed, surface=surface, duration_margin=margin, physics_rate_hz=physics, camera_rate_hz=camera_rate, wind=wind,
        current=current, gps=gps, camera=camera, downwash=downwash, litter=litter, capture=capture, rope=rope,
        events=tuple(sorted(events, key=lambda e: e.at)),
    )


def parse_event_flag(text: str) -> Event:
    """``--event 5.0:rc_switch:robot1`` -> Event. Raises InputError naming the flag."""
    parts = text.split(":")
    if len(parts) != 3:
        raise InputError(f"must be AT:KIND:ROBOT (e.g. 5.0:kill:robot2), got {text!r}", "--event")
    try:
        at = float(parts[0])
    except ValueError:
        raise InputError(f"time must be a number of seconds, got {parts[0]!r}", "--event") from None
    if parts[1] not in ("rc_switch", "kill"):
        raise InputError(f"kind must be rc_switch or kill, got {parts[1]!r}", "--event")
    if parts[2] not in ROBOTS:
        raise InputError(f"robot must be robot1 or robot2, got {parts[2]!r}", "--event")
    return Event(at, parts[1], parts[2])
