"""The scenario file (DESIGN.md §8): rope, robot limits, litter, weights and the hook reference.

Read with `planner.validate.Section`: every key is type- and range-checked, unknown keys are errors
naming the dotted key and the file. Units are SI and the world frame W (x north, y west, z up);
angles are degrees in the file (keys ending in `_deg`) and radians in code.

    rope:    {length: 2.8, mass: 0.25, hook_length: 0.30, attach_offset: 0.12}   # m, kg, m, m
    robots:  {mass: 2.0, min_separation: 0.8, min_height: 1.0, max_roll_deg: 15,
              max_separation_rate: null,   # m/s; null = the paper's per-step problem
              max_yaw_rate_deg: 30}        # deg/s, optional: sharper turns of the travel direction are errors
    litter:  [-3.6, 7.0, 0.0]              # one piece: its prior position (believed = true, sigma 0.5 m)
    litter:                                # or several pieces, each
      - {prior: [-3.6, 7.0, 0.0],          #   where it is believed to float when the plan starts (m)
         sigma: 0.5,                       #   that belief's stated 1-σ per horizontal axis (m)
         true: [-3.1, 7.4, 0.0],           #   simulation only: where it really is (absent: the prior)
         drift: [-0.3, 0.0],               #   optional: its believed drift (m/s; a river's measured current)
         drift_sigma: 0.1}                 #   and that belief's 1-σ (m/s)
    weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
    hook_reference:
      rate_hz: 50
      start: [-3.6, 3.0, 0.0]
      litter_tolerance: 0.5                # m, optional: `until: litter` must pass this close
      max_accel: 0.25                      # m/s², optional: start and end at rest, blend velocity changes
                                           # with |acceleration| <= max_accel; null = velocity steps (as given)
      segments:
        - {line: {velocity: [0, 0.5, 0], until: litter}}          # or duration: s
        - {arc: {center: [0, 0], speed: 0.5, angle_deg: 90}}       # or until: litter; direction: ccw|cw
        - {waypoints: {points: [[1, 2, 0], [3, 2, 0]], speed: 0.5}}  # until: litter allowed too
    simulation: {...}    # optional, kept as a raw mapping for `mission simulate` (validated there)
    description: "..."   # optional free text

The whole file is kept (JSON-normalised) in `Scenario.raw`, which the plan echoes.
"""
from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from planner.reference import ArcSpec, LineSpec, SegmentSpec, WaypointsSpec
from planner.declare import read_settings, setting
from planner.validate import InputError, Section, check_vector, load_yaml


@dataclass(frozen=True)
class RopeParams:
    length: float = setting(doc="L, the rope between the attachment points", unit="m", min=0.0, min_exclusive=True)
    mass: float = setting(doc="m, the rope's mass", unit="kg", min=0.0, min_exclusive=True)
    hook_length: float = setting(doc="L_hook, the middle piece carrying the hooks", unit="m", min=0.0,
                                 min_exclusive=True)
    attach_offset: float = setting(doc="z_att, robot CoM above its attachment point", unit="m", min=0.0)

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        if v["hook_length"] >= v["length"]:
            raise section.error("hook_length", f"must be shorter than rope.length ({v['length']:g} m), "
                                               f"got {v['hook_length']:g}")


@dataclass(frozen=True)
class RobotLimits:
    mass: float = setting(doc="M, the mass of each robot", unit="kg", min=0.0, min_exclusive=True)
    min_separation: float = setting(doc="d_min, closest the robots may come", unit="m", min=0.0, min_exclusive=True)
    min_height: float = setting(doc="h_min, lowest allowed CoM height (world z)", unit="m")
    max_roll_deg: float = setting(doc="φ_max, largest roll the rope may pull a robot to", unit="deg", min=0.0,
                                  min_exclusive=True, max=45.0)
    max_separation_rate: float | None = setting(None, "|ḋ| limit; null = the paper's per-step problem",
                                                unit="m/s", min=0.0, min_exclusive=True)
    max_yaw_rate_deg: float = setting(30.0, "sharper turns of the travel direction are errors", unit="deg/s",
                                      min=0.0, min_exclusive=True, max=360.0)

    @property
    def max_roll(self) -> float:
        """φ_max [rad]."""
        return math.radians(self.max_roll_deg)

    @property
    def max_yaw_rate(self) -> float:
        """[rad/s]."""
        return math.radians(self.max_yaw_rate_deg)


#: the stated 1-σ [m] of a litter position given without one (a position given by hand)
DEFAULT_PRIOR_SIGMA = 0.5


@dataclass(frozen=True)
class LitterPiece:
    """One piece of floating litter, at the plan's start (t = 0): the planner's belief and the truth."""

    prior: np.ndarray = setting(doc="where it is believed to float when the plan starts (world; the planner's "
                                    "litter, the litter tracker's seed)", unit="m", n=3)
    sigma: float = setting(DEFAULT_PRIOR_SIGMA, "the prior's stated uncertainty, 1-σ per horizontal axis",
                           unit="m", min=0.0, min_exclusive=True, max=100.0)
    true: np.ndarray | None = setting(None, "simulation only: where it really floats when the plan starts; "
                                            "absent: at the prior (sweeps draw it around the prior)", unit="m", n=3)
    drift: np.ndarray | None = setting(None, "its believed drift velocity [vx, vy] (e.g. the river's measured "
                                             "current); absent: the litter tracker's prior current", unit="m/s", n=2)
    drift_sigma: float | None = setting(None, "1-σ of that drift, per axis; absent: the tracker's sigma_current",
                                        unit="m/s", min=0.0, min_exclusive=True, max=10.0)

    @property
    def truth(self) -> np.ndarray:
        """The true position at t = 0 [m, W] (the prior when none is given)."""
        return np.asarray(self.prior if self.true is None else self.true, float)


def _litter(section: Section, key: str) -> tuple[LitterPiece, ...]:
    """`litter: [x, y, z]` (one piece at its prior, as before) or a list of LitterPiece mappings."""
    raw = section.raw(key)
    path = section.key_path(key)
    if isinstance(raw, (list, tuple)) and raw and not isinstance(raw[0], dict):
        return (LitterPiece(prior=check_vector(raw, 3, path, section.source)),)
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, (list, tuple)) or not raw:
        raise InputError("must be [x, y, z] or a list of {prior, sigma, true}", path, section.source)
    return tuple(read_settings(LitterPiece, Section(item, f"{path}[{i}]", section.source))
                 for i, item in enumerate(raw))


@dataclass(frozen=True)
class Weights:
    w: float = setting(doc="weight of the unused hook width", unit="N/m", min=0.0)
    k_gr: float = setting(doc="sigmoid steepness", unit="1/m", min=0.0)
    k_pos: float = setting(doc="distance where the sigmoid passes w/2", unit="m", min=0.0)


#: Default hook_reference.max_accel [m/s²]: a 0.5 m/s sweep is reached from rest in 3 s over 0.75 m.
DEFAULT_MAX_ACCEL = 0.25


def _center(section: Section, key: str) -> np.ndarray:
    raw = section.raw(key)
    n = len(raw) if isinstance(raw, (list, tuple)) and len(raw) in (2, 3) else 3
    return check_vector(raw, n, section.key_path(key), section.source)[:2]


def _points(section: Section, key: str) -> np.ndarray:
    raw = section.sequence(key, min_len=1)
    return np.array([check_vector(p, 3, f"{section.key_path(key)}[{i}]", section.source) for i, p in enumerate(raw)])


def _until():
    return setting(None, "litter: end where the hook passes closest to the litter", choices=("litter",))


class _EndsAtLitterOr:
    """A segment that ends after its own length (the key `_length` names) or, with `until: litter`,
    where the hook passes closest to the litter: one of the two, never both."""

    _length: ClassVar[str]

    @classmethod
    def _check(cls, v: dict, seg: Section) -> None:
        until, name = v["until"] == "litter", cls._length
        if until and v[name] is not None:
            raise seg.error(name, "give either until: litter or " + name + ", not both")
        if not until and v[name] is None:
            raise seg.error(None, f"needs {name} or until: litter")


@dataclass(frozen=True)
class _Line(_EndsAtLitterOr):
    """`{line: {...}}`: constant velocity for a duration, or until closest to the litter."""

    _length: ClassVar[str] = "duration"
    velocity: np.ndarray = setting(doc="the hook's velocity (world)", unit="m/s", n=3)
    until: str | None = _until()
    duration: float | None = setting(None, "how long (or until: litter)", unit="s", min=0.0, min_exclusive=True)


@dataclass(frozen=True)
class _Arc(_EndsAtLitterOr):
    """`{arc: {...}}`: a horizontal circle about a vertical axis."""

    _length: ClassVar[str] = "angle_deg"
    center: np.ndarray = setting(doc="the axis [x, y] (a z is ignored)", unit="m", parse=_center,
                                 kind="list of 2 numbers")
    speed: float = setting(doc="the hook's speed along the arc", unit="m/s", min=0.0, min_exclusive=True)
    direction: str = setting("ccw", "seen from above", choices=("ccw", "cw"))
    until: str | None = _until()
    angle_deg: float | None = setting(None, "the angle swept (or until: litter)", unit="deg", min=0.0,
                                      min_exclusive=True)


@dataclass(frozen=True)
class _Waypoints:
    """`{waypoints: {...}}`: a smooth path through points."""

    points: np.ndarray = setting(doc="[[x, y, z], ...] (world), at least one", unit="m", parse=_points,
                                 kind="list of [x, y, z]")
    speed: float = setting(doc="the hook's speed", unit="m/s", min=0.0, min_exclusive=True)
    until: str | None = _until()


#: the segment kinds of hook_reference.segments and their keys (docs: mission config --explain scenario)
SEGMENT_KINDS = {"line": _Line, "arc": _Arc, "waypoints": _Waypoints}


def _segment(item: Any, key: str, source: str | None) -> SegmentSpec:
    kinds = tuple(SEGMENT_KINDS)
    if not isinstance(item, dict) or len(item) != 1 or next(iter(item)) not in kinds:
        got = list(item) if isinstance(item, dict) else type(item).__name__
        raise InputError(f"must be a mapping with exactly one of {', '.join(kinds)}, got {got}", key, source)
    kind = next(iter(item))
    seg = Section(item[kind], f"{key}.{kind}", source)
    k = read_settings(SEGMENT_KINDS[kind], seg)
    until = k.until == "litter"
    if kind == "line":
        return LineSpec(k.velocity, k.duration, until, seg.path)
    if kind == "arc":
        return ArcSpec(k.center, k.speed, math.radians(k.angle_deg) if k.angle_deg is not None else None,
                       1 if k.direction == "ccw" else -1, until, seg.path)
    return WaypointsSpec(k.points, k.speed, until, seg.path)


def _segments(section: Section, key: str) -> tuple[SegmentSpec, ...]:
    raw = section.sequence(key, min_len=1)
    return tuple(_segment(item, f"{section.key_path(key)}[{i}]", section.source) for i, item in enumerate(raw))


@dataclass(frozen=True)
class HookReferenceSpec:
    rate_hz: float = setting(doc="sample rate of the plan", unit="Hz", min=1.0, max=1000.0)
    start: np.ndarray = setting(doc="where the hook starts (world)", unit="m", n=3)
    segments: tuple[SegmentSpec, ...] = setting(doc="line / arc / waypoints segments, chained from start",
                                                parse=_segments, kind="list of segments",
                                                expand=(("[].line", _Line), ("[].arc", _Arc),
                                                        ("[].waypoints", _Waypoints)))
    litter_tolerance: float = setting(0.5, "`until: litter` must pass this close", unit="m", min=0.0,
                                      min_exclusive=True)
    max_accel: float | None = setting(DEFAULT_MAX_ACCEL, "start and end at rest, blend velocity changes with "
                                                         "|acceleration| <= this; null = velocity steps",
                                      unit="m/s²", min=0.0, min_exclusive=True, max=20.0)


def _simulation(section: Section, key: str) -> dict:
    """Kept raw: `mission simulate` validates it (mission.sim.settings)."""
    value = section.raw(key, {})
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise section.error(key, f"must be a mapping of keys, got {type(value).__name__}")
    return copy.deepcopy(value)


@dataclass
class Scenario:
    rope: RopeParams = setting(doc="the rope")
    robots: RobotLimits = setting(doc="limits of both robots")
    litter: tuple[LitterPiece, ...] = setting(doc="the litter: [x, y, z] (one piece at its prior) or a list of "
                                                  "{prior, sigma, true}", parse=_litter,
                                              kind="[x, y, z] or list of pieces", expand=(("[]", LitterPiece),))
    weights: Weights = setting(doc="the planner's weights")
    hook_reference: HookReferenceSpec = setting(doc="the hook's planned path")
    simulation: dict = setting(doc="the simulated world (validated by mission simulate; see simulation.*)",
                               parse=_simulation, kind="mapping", factory=dict)
    description: str = setting("", "free text")
    raw: dict = field(default_factory=dict)  # the whole input, JSON-normalised (echoed in the plan)
    source: str | None = None

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        rope, robots = v["rope"], v["robots"]
        if robots.min_separation >= rope.length:
            raise InputError(
                f"the rope ({rope.length:g} m) is not longer than robots.min_separation "
                f"({robots.min_separation:g} m): the robots cannot keep that distance", "rope.length", section.source)

    @property
    def litter_prior(self) -> np.ndarray:
        """The first piece's prior position [m, W]: what `until: litter` aims at."""
        return np.asarray(self.litter[0].prior, float)

    @property
    def litter_priors(self) -> np.ndarray:
        """Every piece's prior position (K,3) [m, W]."""
        return np.array([p.prior for p in self.litter], float)

    @property
    def litter_true(self) -> np.ndarray:
        """Every piece's true position at the plan's start (K,3) [m, W] (the simulator's litter)."""
        return np.array([p.truth for p in self.litter], float)

    @classmethod
    def from_dict(cls, data: Any, source: str | Path | None = None) -> "Scenario":
        """Validate a parsed scenario mapping; `InputError` names `source` and the dotted key."""
        src = str(source) if source is not None else None
        return read_settings(cls, Section(data, "", src), raw=_json_normalise(data), source=src)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file."""
    return Scenario.from_dict(load_yaml(path), path)


# --------------------------------------------------------------------------------------------------
def _json_normalise(data: Any) -> dict:
    """A deep copy that survives JSON unchanged (YAML dates etc. become strings)."""
    return json.loads(json.dumps(data, default=str))


__all__ = ["Scenario", "LitterPiece", "DEFAULT_PRIOR_SIGMA", "RopeParams", "RobotLimits", "Weights", "HookReferenceSpec", "load_scenario", "DEFAULT_MAX_ACCEL"]
