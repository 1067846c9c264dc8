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
      current: [0.0, 0.0, 0.0]   # water current at the surface, m/s (z ignored): uniform; or a river
      # current: {velocity: [-0.3, 0.0], profile: parabolic, centerline: [0, 0], width: 12,
      #           eddy_std: 0.03, eddy_time_constant: 5.0}   (mission/sim/disturbances.py: Current)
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
        sweep_radius: null       # m, the same for the runs of a sweep only (null: randomize_radius or 0.25)
        wind_factor: 0.02        # leeway: litter drift speed per unit wind speed
        release: takeoff         # takeoff: it drifts from the simulation's start; start: it is at its true
                                 # position when the plan starts (t = 0) and drifts from then on (a river:
                                 # the scenario's litter is a sighting at the start)
      litter_view:               # the fast simulation's litter detector without the camera (litter_view.py)
        rate_hz: 10              # detections per second
        max_range: 6.0           # m from robot 1's camera
        detect_prob: 0.9         # per frame, of a piece in view and not under the rope
        sigma_base: 0.03         # m, 1-σ of the located piece, + sigma_per_m per metre of range
        sigma_per_m: 0.02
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

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mission.observation import GPS_FIX_TYPES
from mission.sim.litter_view import LitterViewSettings
from planner.declare import read_settings, setting
from planner.validate import InputError, Section

ROBOTS = ("robot1", "robot2")

#: GPS defaults per receiver kind: (white+correlated noise std [m], bias std [m], correlation time [s]).
GPS_KINDS = {
    "rtk": (0.02, 0.0, 1.0),
    "gps": (0.5, 1.0, 5.0),
}
#: the fix type (config name, `mission.observation.GPS_FIX_TYPES`) each kind reports by default
GPS_KIND_FIX = {"rtk": "rtk_fixed", "gps": "fix_3d"}


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass(frozen=True)
class WindSettings:
    velocity: np.ndarray = setting(doc="steady wind, world frame (blowing towards +x for [1, 0, 0])", unit="m/s",
                                   factory=_zeros3)
    gust_std: float = setting(0.0, "standard deviation of each gust component (Gauss-Markov)", unit="m/s",
                              min=0.0, max=20.0)
    gust_time_constant: float = setting(2.0, "correlation time of the gusts", unit="s", min=0.0, max=1e3,
                                        min_exclusive=True)
    drag: float = setting(0.35, "linear aerodynamic drag of one vehicle", unit="N/(m/s)", min=0.0, max=20.0)


@dataclass(frozen=True)
class GpsSettings:
    """One robot's position sensor. `bias` None means: draw it from N(0, bias_std²) per run. The
    defaults of noise_std, bias_std, time_constant and fix are those of its `kind` (GPS_KINDS)."""
    kind: str = setting("rtk", "rtk: 0.02 m noise, no bias, rtk_fixed; gps: 0.5 m noise, 1.0 m random bias, "
                               "fix_3d", choices=tuple(GPS_KINDS))
    noise_std: float = setting(0.02, "white + correlated noise std (default by kind)", unit="m", min=0.0, max=20.0)
    bias: np.ndarray | None = setting(None, "fixed bias (world); absent: drawn from N(0, bias_std²) per run",
                                      unit="m", n=3)
    bias_std: float = setting(0.0, "std of the drawn bias (default by kind)", unit="m", min=0.0, max=20.0)
    time_constant: float = setting(1.0, "correlation time of the noise (default by kind)", unit="s", min=0.0,
                                   max=1e4, min_exclusive=True)
    fix: int = setting(GPS_FIX_TYPES["rtk_fixed"], "GPS fix type the autopilot reports (default by kind)",
                       parse=lambda s, k: GPS_FIX_TYPES[s.string(k, choices=tuple(GPS_FIX_TYPES))],
                       kind=" | ".join(GPS_FIX_TYPES))


def _gps(sec: Section) -> GpsSettings:
    """One robot's `gps:` mapping: the kind first, which sets the other keys' defaults."""
    kind = sec.string("kind", "rtk", choices=tuple(GPS_KINDS))
    noise, bias_std, tau = GPS_KINDS[kind]
    defaults = {"noise_std": noise, "bias_std": bias_std, "time_constant": tau, "fix": GPS_KIND_FIX[kind]}
    data = {**defaults, **sec.data}
    return read_settings(GpsSettings, Section(data, sec.path, sec.source))


def _gps_pair(section: Section, key: str) -> dict[str, GpsSettings]:
    with section.section(key, {}) as g:
        return {robot: _gps(g.section(robot, {})) for robot in ROBOTS}


def _events(section: Section, key: str) -> tuple[Event, ...]:
    events = []
    for i, raw in enumerate(section.sequence(key, [])):
        with Section(raw, section.key_path(key) + f"[{i}]", section.source) as ev:
            at = ev.number("at", min=0.0)
            kinds = [k for k in ("rc_switch", "kill") if ev.has(k)]
            if len(kinds) != 1:
                raise ev.error(None, "needs exactly one of 'rc_switch: ROBOT' or 'kill: ROBOT'")
            robot = ev.string(kinds[0], choices=ROBOTS)
            events.append(Event(at, kinds[0], robot))
    return tuple(sorted(events, key=lambda e: e.at))


@dataclass(frozen=True)
class _EstimateNoise:
    a: float = setting(0.05, "std of a", unit="1/m", min=0.0, max=10.0)
    b: float = setting(0.05, "std of b", min=0.0, max=10.0)
    psi: float = setting(0.01, "std of ψ", unit="rad", min=0.0, max=1.0)


def _estimate_noise(section: Section, key: str) -> tuple[float, float, float]:
    n = read_settings(_EstimateNoise, section.section(key, {}))
    return (n.a, n.b, n.psi)


@dataclass(frozen=True)
class CameraSettings:
    enabled: bool = setting(True, "false: the exact-shape estimate with noise (Monte Carlo speed)")
    width: int = setting(320, "synthetic image size (640x480 renders ~7x slower); K scales with it", unit="px",
                         min=64, max=1920)
    height: int = setting(240, "synthetic image height", unit="px", min=48, max=1080)
    depth_noise: float = setting(0.0025, "depth noise σ_z = depth_noise·z² (RealSense-like)", unit="1/m",
                                 min=0.0, max=1.0)
    estimate_noise: tuple[float, float, float] = setting(
        (0.05, 0.05, 0.01), "std of the exact-model estimate (camera off): a [1/m], b [-], psi [rad]",
        parse=_estimate_noise, kind="mapping {a, b, psi}")
    frame_drop: float = setting(0.0, "probability that a frame is lost", min=0.0, max=1.0)


@dataclass(frozen=True)
class DownwashSettings:
    induced_velocity: float = setting(6.5, "hover induced velocity sqrt(T/(2 rho A)) of a 2 kg X500", unit="m/s",
                                      min=0.0, max=50.0)
    core_radius: float = setting(0.2, "jet radius at the rotor plane", unit="m", min=0.01, max=5.0)
    spread: float = setting(0.1, "jet widening per metre of height (tan of the half-angle)", min=0.0, max=5.0)
    drift_factor: float = setting(0.05, "litter drift speed per unit air speed at the surface", min=0.0, max=1.0)


@dataclass(frozen=True)
class LitterSettings:
    radius: float = setting(0.10, "horizontal radius of the litter item", unit="m", min=0.0, max=5.0)
    relaxation_time: float = setting(1.5, "time for the litter's drift to follow a change of forcing", unit="s",
                                     min=0.01, max=1e3)
    randomize_radius: float = setting(0.0, "litter placed uniformly in a disc of this radius (per run)", unit="m",
                                      min=0.0, max=50.0)
    wind_factor: float = setting(0.02, "leeway: litter drift speed per unit wind speed", min=0.0, max=1.0)
    sweep_radius: float | None = setting(None, "sweeps (--runs N) draw each piece's true position uniformly in a "
                                               "disc of this radius around it; null: randomize_radius, or 0.25 m",
                                         unit="m", min=0.0, max=50.0)
    release: str = setting("takeoff", "takeoff: it drifts from the simulation's start; start: it is at its true "
                                      "position when the plan starts (t = 0), then drifts", choices=("takeoff", "start"))


@dataclass(frozen=True)
class CurrentSettings:
    """The water's surface current (mission.sim.disturbances.Current)."""
    velocity: np.ndarray = setting(doc="the current on the channel's centreline (its direction is the channel's)",
                                   unit="m/s", factory=_zeros3)
    profile: str = setting("uniform", "across the channel: uniform, parabolic (0 at the banks), linear (a shear)",
                           choices=("uniform", "parabolic", "linear"))
    centerline: np.ndarray = setting(doc="a point [x, y] on the channel's centreline", unit="m", n=2,
                                     factory=lambda: np.zeros(2))
    width: float = setting(10.0, "the channel's width, bank to bank (profiles other than uniform)", unit="m",
                           min=0.0, min_exclusive=True, max=1e4)
    eddy_std: float = setting(0.0, "std of each horizontal eddy component (Gauss-Markov, the whole surface)",
                              unit="m/s", min=0.0, max=5.0)
    eddy_time_constant: float = setting(5.0, "correlation time of the eddies", unit="s", min=0.0,
                                        min_exclusive=True, max=1e4)

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        vel = np.asarray(v["velocity"], float)
        v["velocity"] = np.array([vel[0], vel[1], 0.0])


def _current(section: Section, key: str) -> CurrentSettings:
    """`current: [x, y, z]` (uniform, as before) or a mapping of CurrentSettings keys."""
    raw = section.raw(key, None)
    if raw is None:
        return CurrentSettings()
    if isinstance(raw, (list, tuple)):
        v = section.vector(key, 3)
        return CurrentSettings(velocity=np.array([v[0], v[1], 0.0]))
    return read_settings(CurrentSettings, section.section(key))


@dataclass(frozen=True)
class CaptureSettings:
    contact_height: float = setting(0.08, "rope points at or below this height have their hooks in the water",
                                    unit="m", min=0.0, max=1.0)
    hook_reach: float = setting(0.05, "how far the hooks reach beyond the rope's centre line", unit="m",
                                min=0.0, max=1.0)


@dataclass(frozen=True)
class RopeSimSettings:
    segments: int = setting(40, "samples of the catenary along its length", min=8, max=1000)
    taut_stiffness: float = setting(400.0, "elastic term once the attachments are further apart than L",
                                    unit="N/m", min=1.0, max=1e6)
    max_force: float = setting(30.0, "bound of the rope force on one vehicle", unit="N", min=1.0, max=1e4)


@dataclass(frozen=True)
class Event:
    """A scripted fault: at `at` seconds after the plan's start, `kind` ('rc_switch' | 'kill') hits `robot`."""
    at: float
    kind: str
    robot: str


@dataclass(frozen=True)
class SimSettings:
    """The scenario's `simulation:` section."""

    seed: int = setting(0, "random seed of gusts, GPS noise, camera noise, frame drops", min=0, max=2**63 - 1)
    surface: str = setting("water", "water: the litter floats and drifts; grass: it stays put (camera "
                                    "background too)", choices=("water", "grass"))
    duration_margin: float = setting(3.0, "flown after the plan's last sample (hold at the end)", unit="s",
                                     min=0.0, max=600.0)
    physics_rate_hz: float = setting(50.0, "integration rate of the vehicle + rope + litter dynamics", unit="Hz",
                                     min=50.0, max=2000.0)
    camera_rate_hz: float = setting(30.0, "robot 1's RGB-D frame rate", unit="Hz", min=1.0, max=120.0)
    wind: WindSettings = setting(doc="wind", factory=WindSettings)
    current: CurrentSettings = setting(doc="water current at the surface: [x, y, z] (uniform; z ignored) or a "
                                           "mapping (a river's profile, eddies)", parse=_current,
                                       kind="[x, y, z] or mapping", factory=CurrentSettings,
                                       expand=(("", CurrentSettings),))
    gps: dict[str, GpsSettings] = setting(
        doc="per robot (robot1, robot2): the GpsSettings keys; kind sets the defaults", parse=_gps_pair,
        kind="mapping robot1/robot2 -> {kind, noise_std, bias, bias_std, time_constant, fix}",
        factory=lambda: {r: GpsSettings() for r in ROBOTS})
    camera: CameraSettings = setting(doc="robot 1's simulated camera", factory=CameraSettings)
    downwash: DownwashSettings = setting(doc="the rotors' downwash on the water", factory=DownwashSettings)
    litter: LitterSettings = setting(doc="the floating litter", factory=LitterSettings)
    capture: CaptureSettings = setting(doc="when the hooks catch the litter", factory=CaptureSettings)
    litter_view: LitterViewSettings = setting(doc="fast simulation without the camera: robot 1's litter detector "
                                                  "(mission/sim/litter_view.py)", factory=LitterViewSettings)
    rope: RopeSimSettings = setting(doc="the simulated rope", factory=RopeSimSettings)
    events: tuple[Event, ...] = setting((), "scripted faults: {at: s, rc_switch: ROBOT} or {at: s, kill: ROBOT}",
                                        parse=_events, kind="list of events")

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        if v["camera_rate_hz"] > v["physics_rate_hz"]:
            raise section.error("camera_rate_hz", f"must be <= physics_rate_hz ({v['physics_rate_hz']:g}), "
                                                  f"got {v['camera_rate_hz']:g}")

    def with_(self, **changes: Any) -> "SimSettings":
        """A copy with some fields replaced (command-line overrides, sweeps)."""
        return replace(self, **changes)


def parse_simulation(data: Any, source: str | Path | None = None, path: str = "simulation") -> SimSettings:
    """Validate the raw ``simulation:`` mapping (None = all defaults). Errors name `source` and the key."""
    return read_settings(SimSettings, Section(data, path, source))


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
