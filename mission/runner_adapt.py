"""Pure pieces of the runner shell (mission/runner.py): frame conversion at the vehicle boundary,
link messages <-> core inputs, the absolute-deadline schedule and its jitter statistics.

No I/O and no clock: times come in as arguments. Frames: the core works in the world frame W
(x north, y west, z up; yaw ψ from north, CCW about up; metres, radians). The vehicle speaks its
own PX4 local NED, whose origin is ITS EKF origin; `mission.frames.WorldNedTransform(base,
ekf_origin)` is the only place the two meet:

    telemetry:  p_W = ned_to_world(p_ned),  v_W = ned_vec_to_world(v_ned),  ψ = -yaw_ned
    setpoint:   p_ned = world_to_ned(p_W),  v_ned = world_vec_to_ned(v_W),  yaw_ned = -ψ

Schedule: tick k is due at t_k = t_start + k·T (T = 1/rate). The shell sleeps until t_k, so the
period does not drift with the work done in a tick; a tick that is late by more than one period
skips the missed deadlines (it never bursts to catch up: PX4 wants the newest setpoint, not a
backlog). Jitter = wake-up time - deadline (s, >= 0 up to the event loop's resolution).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from mission.frames import GeoPoint, WorldNedTransform, yaw_ned_to_world
from mission.observation import GPS_FIX_TYPES, Abort, Command, Prepare, Start, Telemetry
from mission.setpoints import Setpoint

#: Runner states in which a robot no longer follows the plan; a peer in one of them stops us too.
PEER_HALTED = frozenset({"aborted", "passive"})
_FIX_NAMES = {v: k for k, v in GPS_FIX_TYPES.items()}


# -- frames at the vehicle boundary ------------------------------------------------------------------
class FrameCache:
    """The W <-> NED transform of one vehicle, rebuilt only when its EKF origin changes."""

    def __init__(self, base: GeoPoint):
        self.base = base
        self.origin: Optional[GeoPoint] = None
        self.transform: Optional[WorldNedTransform] = None
        self.changes = 0                 # EKF origin changes seen after the first (EKF resets)

    def update(self, origin: Optional[GeoPoint]) -> Optional[WorldNedTransform]:
        if origin is None:
            return self.transform
        if origin != self.origin:
            if self.origin is not None:
                self.changes += 1
            self.origin, self.transform = origin, WorldNedTransform(self.base, origin)
        return self.transform


def telemetry_from_state(vs: Any, transform: Optional[WorldNedTransform], now_mono: float) -> Telemetry:
    """A `mission.vehicle.VehicleState` (local NED) -> the core's world-frame `Telemetry`.

    Without a transform (EKF origin unknown) the position is NaN and `ekf_origin_known` False: the
    core then waits (no setpoint can be converted either). `now_mono`: time.monotonic() now (s); the
    telemetry age is the time since the state's last position update (`position_time`), inf before one."""
    if transform is not None and vs.position_ned is not None:
        p = transform.ned_to_world(np.asarray(vs.position_ned, float))
        v = transform.ned_vec_to_world(np.asarray(vs.velocity_ned, float))
    else:
        p = v = np.full(3, np.nan)
    bat = getattr(vs, "battery_fraction", None)
    bat = None if bat is None or not math.isfinite(bat) else 100.0 * float(bat)
    t_pos = getattr(vs, "position_time", None)
    age = max(0.0, now_mono - float(t_pos)) if t_pos is not None and math.isfinite(t_pos) else math.inf
    yaw = float(yaw_ned_to_world(vs.yaw_ned)) if vs.yaw_ned is not None and math.isfinite(vs.yaw_ned) else 0.0
    return Telemetry(position=p, velocity=v, yaw=yaw, flight_mode=str(vs.flight_mode),
                     armed=bool(vs.armed), in_air=bool(vs.in_air), gps_fix_type=int(vs.gps_fix_type),
                     battery_percent=bat, connected=bool(vs.connected),
                     ekf_origin_known=transform is not None and bool(np.all(np.isfinite(p))), age=age,
                     failsafe=getattr(vs, "failsafe_text", None), mode_fresh=bool(getattr(vs, "mode_fresh", True)),
                     stream_problems=tuple(getattr(vs, "stream_problems", ()) or ()),
                     datum=None if transform is None else (float(transform.base.alt_m),
                                                           float(transform.ekf_origin.alt_m)))


def setpoint_to_ned(sp: Setpoint, transform: WorldNedTransform) -> tuple[np.ndarray, np.ndarray, float]:
    """World setpoint -> (position NED m, velocity NED m/s, yaw NED rad) of this vehicle."""
    return (transform.world_to_ned(np.asarray(sp.position, float)),
            transform.world_vec_to_ned(np.asarray(sp.velocity, float)),
            float(transform.yaw_world_to_ned(sp.yaw)))


def gps_fix_name(fix_type: Optional[int]) -> str:
    return "" if fix_type is None else _FIX_NAMES.get(int(fix_type), str(fix_type))


# -- link messages -> core commands ------------------------------------------------------------------
def command_from_message(cmd: Any) -> Command:
    """An accepted `mission.link.messages.Command` -> the core's Prepare / Start / Abort."""
    if cmd.kind == "prepare":
        return Prepare(cmd.plan_digest)
    if cmd.kind == "start":
        return Start(float(cmd.t0), cmd.plan_digest)
    if cmd.kind == "abort":
        return Abort(cmd.reason or "abort from the ground", origin="ground")
    raise ValueError(f"unknown command kind {cmd.kind!r}")


@dataclass
class PeerHaltWatch:
    """Turns the peer's reported state into an abort for us: the rope ties the two robots, so when
    the peer aborts or its pilot takes over, this robot must stop following the plan too.

    The peer's abort is forwarded when it is *news*: we saw the peer in another state during this
    run, or we are already flying (commanding/ready). A peer found halted from a previous run when
    this runner starts does not abort a robot that is still on the ground; it will refuse prepare
    anyway (the peer does not answer commands) and the ground shows why."""

    peer: int
    seen_active: bool = False
    forwarded: bool = False

    def observe(self, reported: Optional[tuple[str, str]], pose_state: Optional[str],
                own_active: bool) -> Optional[Abort]:
        """`update` on the peer's state as both link channels tell it: `reported` = (state, reason) of
        its latest State message (None: none yet), `pose_state` = the state its latest pose carries
        (None: no pose). The State message wins, except when the pose already shows a halt the State
        message does not (a lost or late State: the halt must not wait for it). Every shell (the
        field runner, both simulations) calls this, so the peer's halt is one decision."""
        state, reason = reported if reported is not None else (pose_state, "")
        if pose_state in PEER_HALTED and (reported is None or reported[0] != pose_state):
            state, reason = pose_state, ""
        return self.update(state or None, reason, own_active)

    def update(self, peer_state: Optional[str], peer_reason: str, own_active: bool) -> Optional[Abort]:
        if peer_state is None or self.forwarded:
            return None
        if peer_state not in PEER_HALTED:
            self.seen_active = True
            return None
        if not (self.seen_active or own_active):
            return None
        self.forwarded = True
        why = f": {peer_reason}" if peer_reason else ""
        return Abort(f"robot {self.peer} is {peer_state}{why}", origin="peer")


# -- schedule ----------------------------------------------------------------------------------------
@dataclass
class DeadlineSchedule:
    """Absolute deadlines t_start + k·period; `next_deadline(now)` skips the ones already missed."""

    period: float
    start: float
    k: int = 0
    skipped: int = 0

    def __post_init__(self):
        if not self.period > 0:
            raise ValueError(f"period must be > 0, got {self.period}")

    @property
    def deadline(self) -> float:
        return self.start + self.k * self.period

    def advance(self, now: float) -> float:
        """Move to the next deadline after the current one that is not already past; returns it."""
        self.k += 1
        late = now - self.deadline
        if late > self.period:
            missed = int(late // self.period)
            self.k += missed
            self.skipped += missed
        return self.deadline


@dataclass
class JitterStats:
    """Lateness samples (s) of the ticks; percentiles in ms."""

    samples: list = field(default_factory=list)
    max_samples: int = 200_000

    def add(self, lateness: float) -> None:
        if len(self.samples) < self.max_samples:
            self.samples.append(float(lateness))

    def summary(self) -> dict:
        if not self.samples:
            return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
        a = np.asarray(self.samples) * 1e3
        return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
                "max_ms": float(a.max())}


@dataclass
class RateLimiter:
    """At most one event per `min_interval` s (the Correction messages at <= 30 Hz)."""

    min_interval: float
    last: Optional[float] = None

    def ready(self, now: float) -> bool:
        if self.last is not None and now - self.last < self.min_interval - 1e-9:
            return False
        self.last = now
        return True


__all__ = ["FrameCache", "telemetry_from_state", "setpoint_to_ned", "gps_fix_name", "command_from_message",
           "PeerHaltWatch", "DeadlineSchedule", "JitterStats", "RateLimiter", "PEER_HALTED"]
