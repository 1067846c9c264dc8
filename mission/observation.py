"""What the runner's pure core sees on one tick, and the commands it can receive.

Everything here is in the WORLD frame W (origin at the RTK base, x north, y west, z up; yaw ψ from
north, counter-clockwise about up, radians). The async shell (mission/runner.py) converts the
vehicle's PX4 local NED telemetry into W through that vehicle's own EKF origin (mission/frames.py)
before building an `Observation`, and converts the core's world-frame setpoint back to NED. The core
never sees NED: the geofence, the peer's pose and the plan are all world-frame quantities, so one
conversion at the boundary is the only place the frames can go wrong.

Ages are seconds since the quantity was last received, measured by the shell on its own clock; all
times (`now`, `t0`) are seconds on the shared wall clock (both robots GPS/NTP synchronised; the
disagreement is measured by the link and reported as `peer_clock_offset`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Protocol, Sequence, Union

import numpy as np

#: MAVSDK telemetry FixType values (mavsdk.plugins.telemetry.FixType), by config name.
GPS_FIX_TYPES: dict[str, int] = {
    "no_gps": 0, "no_fix": 1, "fix_2d": 2, "fix_3d": 3, "fix_dgps": 4, "rtk_float": 5, "rtk_fixed": 6,
}

#: The flight mode name (MAVSDK FlightMode enum member name) in which PX4 follows our setpoints.
OFFBOARD = "OFFBOARD"


class Trajectory(Protocol):
    """One robot's planned trajectory (planner/plan.py `RobotTrajectory`), world frame."""

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(position (3,) m, velocity (3,) m/s, yaw rad) at plan time t s (0 = start)."""
        ...


class PlanLike(Protocol):
    """What the core needs from a `planner.plan.Plan`."""

    duration: float

    def digest(self) -> str: ...


@dataclass(frozen=True)
class Telemetry:
    """Own vehicle state, already converted to the world frame by the shell."""

    position: np.ndarray                 # (3,) m, world
    velocity: np.ndarray                 # (3,) m/s, world
    yaw: float                           # rad, world (ψ from north, CCW about up)
    flight_mode: str                     # MAVSDK FlightMode member name: "OFFBOARD", "HOLD", "POSCTL", ...
    armed: bool
    in_air: bool                         # landed state IN_AIR
    gps_fix_type: int                    # MAVSDK FixType value 0..6 (see GPS_FIX_TYPES)
    battery_percent: Optional[float]     # 0..100, None when the autopilot does not report it
    connected: bool                      # MAVSDK is_connected (drops 3 s after heartbeats stop)
    ekf_origin_known: bool               # the vehicle's EKF origin is known (needed for W <-> NED)
    age: float = 0.0                     # s since the last position update
    failsafe: Optional[str] = None       # a recent PX4 STATUSTEXT naming a failsafe (None: none seen)
    mode_fresh: bool = True              # flight_mode heard in a recent heartbeat after the last telemetry gap
    stream_problems: tuple = ()          # telemetry streams arriving below what the runner needs (texts)
    #: (world_origin.alt_m, the vehicle's EKF origin altitude), both m AMSL -- PX4's origin and
    #: altitudes are AMSL, so the config's must be too; None when the origin is not known
    datum: Optional[tuple] = None


@dataclass(frozen=True)
class PeerPose:
    """The other robot's latest pose, as it published it (world frame)."""

    position: np.ndarray                 # (3,) m
    yaw: float                           # rad
    age: float                           # s since received
    state: Optional[str] = None          # the peer's runner state value, when known


@dataclass(frozen=True)
class Correction:
    """The latest shape visual-servoing correction Δp for THIS robot (world frame)."""

    delta: np.ndarray                    # (3,) m, added to the planned position
    age: float                           # s since it was computed / received


@dataclass(frozen=True)
class Prepare:
    """Ground command: take over (offboard) and fly to the plan's start pose."""

    digest: Optional[str] = None         # the plan the ground means; None = the one we hold


@dataclass(frozen=True)
class Start:
    """Ground command: execute the plan from the common start time t0 (wall clock, s)."""

    t0: float
    digest: Optional[str] = None


@dataclass(frozen=True)
class Abort:
    """Abort request from the ground, the peer or the shell itself."""

    reason: str
    origin: str = "ground"               # "ground", "peer", "local"


Command = Union[Prepare, Start, Abort]


@dataclass(frozen=True)
class ActionFailure:
    """The shell reports that an action the core asked for failed (e.g. offboard start refused)."""

    action: str                          # an `Action` value
    message: str


@dataclass(frozen=True)
class Observation:
    """Everything the core sees on one tick. `None` means never received."""

    telemetry: Optional[Telemetry] = None
    peer: Optional[PeerPose] = None
    peer_alive: bool = False             # the peer's liveliness token is present
    peer_clock_offset: Optional[float] = None   # s, peer clock minus ours, measured by the link
    #: s, the peer's clock minus ours as shown by its authentic poses that the link refused for their
    #: time (stale or from the future: a stepped clock), lately; None when none were
    peer_refused_skew: Optional[float] = None
    correction: Optional[Correction] = None
    commands: Sequence[Command] = ()
    plan: Optional[Any] = None           # a PlanLike with robot trajectories, or None
    failed_actions: Sequence[ActionFailure] = field(default_factory=tuple)
    #: the peer's verdicts on plans, by digest: True = its check passed (or it holds that plan),
    #: False = it refused it. A checked plan is held only once the peer's verdict on it is True.
    peer_plan_votes: Mapping[str, bool] = field(default_factory=dict)
    #: a standing fault of this robot's own shell (e.g. the flight log cannot be written): the core
    #: aborts once (HOLD when commanding) and refuses prepare while it lasts
    fault: Optional[str] = None
    #: a plan amendment received in flight, already composed and checked by the shell's worker
    #: (mission/amendments.py `VettedAmendment`); None: none new
    amendment: Optional[Any] = None
    #: the digest of the plan the peer says it flies (its State), None when not known: after an
    #: amendment's switch both must fly the same one (mission/runner_core.py)
    peer_plan_digest: Optional[str] = None
