"""The safety supervisor: which conditions freeze the corrections, abort the run, or refuse a command.

Pure rules (no clock, no I/O; `now` is an argument, seconds). World frame W throughout (x north,
y west, z up, metres). Each rule is a small function or class tested on its own; `SafetySupervisor`
combines them for the runner core.

While the runner commands the vehicle (transit, ready, executing, finished):

=====================  ==========================================================  ==========
rule                   condition                                                   response
=====================  ==========================================================  ==========
peer_silent            liveliness token gone, or the peer's pose older than        FREEZE
                       ``peer_freeze_after``
peer_silent            ... for longer than ``peer_abort_after``                    ABORT
separation             ‖p_self - p_peer‖ < ``min_separation`` (3-D, fresh pose)    ABORT
geofence               own position or own setpoint outside the polygon/box or     ABORT
                       the altitude band [z_min, z_max]
tracking_error         ‖p - p_setpoint‖ > ``tracking_error_max`` continuously for  ABORT
                       longer than ``tracking_error_time``
battery                remaining charge below ``battery_min_percent``              ABORT
gps                    fix type below ``gps_fix_min`` (e.g. RTK lost)              ABORT
autopilot              MAVSDK link lost, or no position for ``telemetry_timeout``  ABORT
=====================  ==========================================================  ==========

Refusals (the command is answered with the reasons and the state does not change):

- prepare: not in the air, battery / GPS below limits, peer silent, separation or geofence already
  violated, the straight-line transit would cross the fence (concave polygon), or the two transits
  would pass closer than ``min_separation``;
- start: t0 already past or more than ``start_lead_max`` ahead ("plan not valid for now"), the
  command names another plan, the clocks of the two robots disagree by more than ``clock_skew_max``
  or the disagreement is unknown, battery / GPS / peer as for prepare;
- plan: the plan rules of mission/plan_rules.py (own trajectory in the geofence, the separation band,
  speed, acceleration, feed-forward, time base, NaN, hook and rope model, the rope's constants),
  checked when the plan arrives, so a bad plan is refused on the ground.

A missing battery reading refuses prepare/start but does not abort a flight (a telemetry glitch must
not drop the rope); a missing peer pose while commanding counts as silence from the first tick seen.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np

from mission.observation import GPS_FIX_TYPES, Observation
from mission.plan_rules import PlanArrays, PlanRuleLimits, Refusal, check_plan
from planner.declare import setting

# ---------------------------------------------------------------------------------------------
# Geofence
# ---------------------------------------------------------------------------------------------


def _segments_cross(p1, p2, q1, q2) -> bool:
    """Proper intersection of segments p1p2 and q1q2 (2-D), excluding shared endpoints."""

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


@dataclass(frozen=True)
class Geofence:
    """A horizontal polygon (world x, y; metres) and an altitude band [z_min, z_max] (world z, m).

    A point is inside when its (x, y) is inside the polygon (even-odd ray casting; points exactly on
    an edge count as inside) and z_min <= z <= z_max.
    """

    polygon: np.ndarray   # (N, 2), N >= 3, simple (no self-intersection)
    z_min: float
    z_max: float

    def __post_init__(self):
        poly = np.asarray(self.polygon, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
            raise ValueError("geofence polygon needs at least 3 (x, y) vertices")
        if not self.z_min < self.z_max:
            raise ValueError(f"geofence z_min ({self.z_min}) must be below z_max ({self.z_max})")
        n = len(poly)
        for i in range(n):
            for j in range(i + 2, n):
                if i == 0 and j == n - 1:
                    continue  # neighbours through the closing edge
                if _segments_cross(poly[i], poly[(i + 1) % n], poly[j], poly[(j + 1) % n]):
                    raise ValueError(f"geofence polygon edges {i} and {j} cross each other")
        x, y = poly[:, 0], poly[:, 1]
        if abs(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) < 1e-9:
            raise ValueError("geofence polygon has zero area")
        object.__setattr__(self, "polygon", poly)

    @classmethod
    def box(cls, xy_min: Sequence[float], xy_max: Sequence[float], z_min: float, z_max: float) -> "Geofence":
        (x0, y0), (x1, y1) = xy_min, xy_max
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"geofence box min {list(xy_min)} must be below max {list(xy_max)} in x and y")
        return cls(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float), z_min, z_max)

    def contains_xy(self, x: float, y: float) -> bool:
        poly = self.polygon
        inside = False
        n = len(poly)
        for i in range(n):
            (xa, ya), (xb, yb) = poly[i], poly[(i + 1) % n]
            # On an edge: inside (a robot exactly on the fence line is not yet outside).
            cross = (xb - xa) * (y - ya) - (yb - ya) * (x - xa)
            if abs(cross) <= 1e-12 * max(1.0, abs(xb - xa) + abs(yb - ya)) and \
                    min(xa, xb) - 1e-12 <= x <= max(xa, xb) + 1e-12 and min(ya, yb) - 1e-12 <= y <= max(ya, yb) + 1e-12:
                return True
            if (ya > y) != (yb > y):
                x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
                if x < x_cross:
                    inside = not inside
        return inside

    def contains_many(self, points: np.ndarray) -> np.ndarray:
        """`contains` for many world points (N, 3) at once (vectorised over the points)."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        x, y = P[:, 0], P[:, 1]
        inside = np.zeros(len(P), dtype=bool)
        on_edge = np.zeros(len(P), dtype=bool)
        poly = self.polygon
        for (xa, ya), (xb, yb) in zip(poly, np.roll(poly, -1, axis=0)):
            cross = (xb - xa) * (y - ya) - (yb - ya) * (x - xa)
            tol = 1e-12 * max(1.0, abs(xb - xa) + abs(yb - ya))
            on_edge |= ((np.abs(cross) <= tol) & (x >= min(xa, xb) - 1e-12) & (x <= max(xa, xb) + 1e-12)
                        & (y >= min(ya, yb) - 1e-12) & (y <= max(ya, yb) + 1e-12))
            straddles = (ya > y) != (yb > y)
            if yb != ya:
                x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
                inside ^= straddles & (x < x_cross)
        return (inside | on_edge) & (P[:, 2] >= self.z_min) & (P[:, 2] <= self.z_max)

    def contains(self, p: Sequence[float]) -> bool:
        """Whether the world point p = (x, y, z) is inside the fence."""
        return bool(self.z_min <= p[2] <= self.z_max) and self.contains_xy(float(p[0]), float(p[1]))

    def violation(self, p: Sequence[float]) -> Optional[str]:
        """Why p is outside (altitude band or polygon), or None when inside."""
        if p[2] < self.z_min:
            return f"altitude {p[2]:.2f} m below the geofence floor {self.z_min:.2f} m"
        if p[2] > self.z_max:
            return f"altitude {p[2]:.2f} m above the geofence ceiling {self.z_max:.2f} m"
        if not self.contains_xy(float(p[0]), float(p[1])):
            return f"position ({p[0]:.2f}, {p[1]:.2f}) m outside the geofence polygon"
        return None


# ---------------------------------------------------------------------------------------------
# Limits
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the supervisor (SI units). Parsed from the `limits:` section of a robot config
    (mission/config.py: the geofence and the gps_fix_min name are read there)."""

    geofence: Geofence = setting(doc="where the robot may fly: z_min, z_max and a box or a polygon",
                                 kind="mapping {z_min, z_max, box: {min, max} | polygon}")
    min_separation: float = setting(0.8, "3-D distance between the two robots", unit="m", min=0.1, max=10.0)
    tracking_error_max: float = setting(1.0, "distance from the commanded position", unit="m",
                                        key="tracking_error.max", min=0.05, max=20.0)
    tracking_error_time: float = setting(2.0, "the error may exceed the limit this long before an abort",
                                         unit="s", key="tracking_error.duration", min=0.0, max=60.0)
    battery_min_percent: float = setting(30.0, "abort below this charge", unit="%", min=0.0, max=100.0)
    gps_fix_min: int = setting(GPS_FIX_TYPES["fix_3d"], "the worst GPS fix allowed (default fix_3d)",
                               kind=" | ".join(tuple(GPS_FIX_TYPES)[2:]))
    peer_freeze_after: float = setting(0.3, "peer silence before corrections freeze", unit="s",
                                       key="peer_timeout.freeze_after", min=0.0, min_exclusive=True, max=10.0)
    peer_abort_after: float = setting(0.8, "without an authenticated pose before an abort: the bound on "
                                           "detecting a dead peer whatever is forged on the link", unit="s",
                                      key="peer_timeout.abort_after", min=0.0, min_exclusive=True, max=60.0)
    peer_lost_abort_after: float = setting(0.3, "after the peer's liveliness was lost before an abort", unit="s",
                                           key="peer_timeout.lost_abort_after", min=0.0, max=60.0)
    clock_skew_max: float = setting(0.05, "|peer clock - own clock| allowed at start and in flight", unit="s",
                                    min=0.0, min_exclusive=True, max=5.0)
    start_commit_s: float = setting(0.5, "after t0 by which the peer must be seen executing", unit="s",
                                    min=0.05, max=5.0)
    amend_vote_margin: float = setting(0.3, "both robots' verdicts on a plan amendment must be in this long before "
                                            "its switch, else it is dropped as late (the plan flown stays)",
                                       unit="s", min=0.0, max=10.0)
    start_lead_max: float = setting(30.0, "t0 may be at most this far ahead of now", unit="s", min=1.0, max=600.0)
    telemetry_timeout: float = setting(1.0, "without a position update = autopilot lost", unit="s", min=0.05,
                                       max=10.0)
    plan: PlanRuleLimits = setting(doc="the plan rules' margins and the vehicle's max speed/accel",
                                   kind="mapping", factory=PlanRuleLimits)
    takeover_distance: float = setting(1.0, "the first setpoint when taking control at most this far away",
                                       unit="m", min=0.05, max=50.0)
    setpoint_tolerance: float = setting(0.02, "added to the setpoint guard's (max_speed + correction rate)·Δt",
                                        unit="m", min=0.0, max=1.0)
    datum_tolerance: float = setting(10.0, "|world_origin.alt_m - the vehicle's EKF origin altitude|, both AMSL: "
                                           "prepare and start are refused beyond it", unit="m", min=0.1, max=1000.0)

    @classmethod
    def _check(cls, v: dict, section) -> None:
        if v["peer_abort_after"] < v["peer_freeze_after"]:
            raise section.error("peer_timeout.abort_after", f"must be >= freeze_after ({v['peer_freeze_after']:g}),"
                                                            f" got {v['peer_abort_after']:g}")
        if v["peer_lost_abort_after"] > v["peer_abort_after"]:
            raise section.error("peer_timeout.lost_abort_after", f"must be <= abort_after "
                                f"({v['peer_abort_after']:g}), got {v['peer_lost_abort_after']:g}")


class Response(str, enum.Enum):
    FREEZE = "freeze"     # hold the current correction, accept no new ones
    ABORT = "abort"       # hold position (PX4 HOLD), tell the peer


@dataclass(frozen=True)
class Violation:
    rule: str             # "peer_silent", "separation", "geofence", ...
    response: Response
    reason: str           # human-readable, names the values and the limit


# ---------------------------------------------------------------------------------------------
# Rules
# ---------------------------------------------------------------------------------------------


def separation_violation(p_self: np.ndarray, p_peer: np.ndarray, min_separation: float) -> Optional[str]:
    """Distance between the two robots below the safety minimum (3-D, metres)."""
    dist = float(np.linalg.norm(np.asarray(p_self, float) - np.asarray(p_peer, float)))
    if dist < min_separation:
        return f"separation {dist:.2f} m below limits.min_separation {min_separation:.2f} m"
    return None


def datum_violation(datum: Optional[tuple], tolerance: float) -> Optional[str]:
    """The world origin's altitude and the vehicle's EKF origin altitude (both m AMSL, as PX4 reports
    its origin) further apart than `tolerance`: a wrong datum (e.g. an ellipsoidal height, ~50 m off
    the geoid in Spain) or a wrong world_origin -- every setpoint would be that far off in z."""
    if datum is None:
        return None
    world, ekf = (float(x) for x in datum)
    if not (math.isfinite(world) and math.isfinite(ekf)) or abs(world - ekf) > tolerance:
        return (f"world_origin.alt_m is {world:.1f} m AMSL but the vehicle's EKF origin is at {ekf:.1f} m AMSL: "
                f"{abs(world - ekf):.1f} m apart (limits.datum_tolerance {tolerance:g} m); set world_origin.alt_m "
                "to the base's AMSL altitude (not its ellipsoidal height)")
    return None


def battery_violation(percent: Optional[float], minimum: float) -> Optional[str]:
    if percent is None or not math.isfinite(percent):
        return None
    if percent < minimum:
        return f"battery {percent:.0f}% below limits.battery_min_percent {minimum:.0f}%"
    return None


def gps_violation(fix_type: int, minimum: int) -> Optional[str]:
    if fix_type < minimum:
        names = {v: k for k, v in GPS_FIX_TYPES.items()}
        return f"GPS fix {names.get(fix_type, fix_type)} below limits.gps_fix_min {names.get(minimum, minimum)}"
    return None


def clock_violation(offset: Optional[float], maximum: float) -> Optional[str]:
    """The two robots' clocks disagree (or the disagreement has not been measured)."""
    if offset is None or not math.isfinite(offset):
        return "clock offset to the peer unknown (no time exchange yet)"
    if abs(offset) > maximum:
        return f"clocks of the two robots disagree by {offset * 1e3:.0f} ms (limits.clock_skew_max {maximum * 1e3:.0f} ms)"
    return None


def start_time_violation(t0: float, now: float, lead_max: float) -> Optional[str]:
    """A start time t0 that is past cannot be met by both robots; one far ahead is likely a mistake."""
    if not math.isfinite(t0):
        return "start time t0 is not a finite number"
    if t0 < now:
        return f"start time t0 is {now - t0:.3f} s in the past"
    if t0 - now > lead_max:
        return f"start time t0 is {t0 - now:.1f} s ahead (limits.start_lead_max {lead_max:.0f} s)"
    return None


class TrackingErrorRule:
    """‖p - p_sp‖ above `limit` continuously for longer than `duration` → violation."""

    def __init__(self, limit: float, duration: float):
        self.limit, self.duration = limit, duration
        self._since: Optional[float] = None

    def reset(self) -> None:
        self._since = None

    def check(self, now: float, position: np.ndarray, setpoint: Optional[np.ndarray]) -> Optional[str]:
        if setpoint is None:
            self._since = None
            return None
        err = float(np.linalg.norm(np.asarray(position, float) - np.asarray(setpoint, float)))
        if err <= self.limit:
            self._since = None
            return None
        if self._since is None:
            self._since = now
        if now - self._since > self.duration:
            return (f"tracking error {err:.2f} m above limits.tracking_error_max {self.limit:.2f} m "
                    f"for {now - self._since:.1f} s")
        return None


class PeerWatchdog:
    """Peer silence from liveliness and the pose age: FREEZE at once, ABORT after `abort_after`, or
    after `lost_abort_after` when the peer's liveliness is lost.

    Lost liveliness is definite: the peer's Zenoh session is gone (a crash or kill is seen within
    milliseconds, a frozen peer within the link lease), so the abort comes quickly and both robots
    hold within a second. Stale poses from a peer that is still alive are most often a loaded link or
    CPU, so they get the longer `abort_after`.

    The silence lasts max(pose age, time since the first silent tick): the pose age counts from the
    last pose received, the second term covers a peer never heard from or one whose liveliness
    dropped while its last pose is still young.
    """

    def __init__(self, freeze_after: float, abort_after: float, lost_abort_after: Optional[float] = None):
        self.freeze_after, self.abort_after = freeze_after, abort_after
        self.lost_abort_after = abort_after if lost_abort_after is None else lost_abort_after
        self._since: Optional[float] = None

    def reset(self) -> None:
        self._since = None

    def check(self, now: float, alive: bool, pose_age: Optional[float],
              refused_skew: Optional[float] = None) -> Optional[Violation]:
        """`refused_skew` (s): the peer's clock minus ours shown by its authentic poses refused for
        their time; named in the reason, since then the clocks, not the peer, stopped its poses."""
        silent = (not alive) or pose_age is None or pose_age > self.freeze_after
        if not silent:
            self._since = None
            return None
        if self._since is None:
            self._since = now
        silence = max(now - self._since, pose_age if pose_age is not None else 0.0)
        what = "liveliness lost" if not alive else ("no pose received" if pose_age is None else "pose stale")
        if alive and refused_skew is not None:
            what += (f": its authentic poses are refused for their time, the clocks of the two robots disagree "
                     f"by {refused_skew:+.1f} s")
        limit, key = ((self.lost_abort_after, "lost_abort_after") if not alive else (self.abort_after, "abort_after"))
        if silence > limit:
            return Violation("peer_silent", Response.ABORT,
                             f"peer silent for {silence:.1f} s ({what}; limits.peer_timeout.{key} {limit:g} s)")
        return Violation("peer_silent", Response.FREEZE, f"peer silent for {silence:.2f} s ({what}): corrections frozen")


# ---------------------------------------------------------------------------------------------
# Supervisor
# ---------------------------------------------------------------------------------------------


class SafetySupervisor:
    """All flight rules and refusals with the thresholds of one robot's config."""

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self.tracking = TrackingErrorRule(limits.tracking_error_max, limits.tracking_error_time)
        self.peer = PeerWatchdog(limits.peer_freeze_after, limits.peer_abort_after, limits.peer_lost_abort_after)

    def reset(self) -> None:
        """Forget the durations (called when the runner starts or stops commanding)."""
        self.tracking.reset()
        self.peer.reset()

    def freeze_corrections(self, now: float, obs: Observation) -> bool:
        """Peer silent (any duration): hold the applied correction. Same timer as `check`."""
        return self.peer.check(now, obs.peer_alive, obs.peer.age if obs.peer is not None else None,
                               obs.peer_refused_skew) is not None

    def check(self, now: float, obs: Observation, setpoint: Optional[np.ndarray]) -> list[Violation]:
        """Flight rules while commanding. `setpoint`: the world position last sent to the vehicle."""
        lim = self.limits
        out: list[Violation] = []
        tel = obs.telemetry
        if tel is None or not tel.connected or tel.age > lim.telemetry_timeout:
            why = "no telemetry" if tel is None else ("autopilot link lost" if not tel.connected
                                                       else f"no position update for {tel.age:.1f} s")
            out.append(Violation("autopilot", Response.ABORT, why))
        peer = self.peer.check(now, obs.peer_alive, obs.peer.age if obs.peer is not None else None,
                               obs.peer_refused_skew)
        if peer is not None:
            out.append(peer)
        if tel is None:
            return out
        if obs.peer is not None and obs.peer_alive and obs.peer.age <= lim.peer_freeze_after:
            why = separation_violation(tel.position, obs.peer.position, lim.min_separation)
            if why:
                out.append(Violation("separation", Response.ABORT, why))
        why = lim.geofence.violation(tel.position)
        if why:
            out.append(Violation("geofence", Response.ABORT, why))
        elif setpoint is not None and (why := lim.geofence.violation(setpoint)):
            out.append(Violation("geofence", Response.ABORT, "setpoint: " + why))
        why = self.tracking.check(now, tel.position, setpoint)
        if why:
            out.append(Violation("tracking_error", Response.ABORT, why))
        why = battery_violation(tel.battery_percent, lim.battery_min_percent)
        if why:
            out.append(Violation("battery", Response.ABORT, why))
        why = gps_violation(tel.gps_fix_type, lim.gps_fix_min)
        if why:
            out.append(Violation("gps", Response.ABORT, why))
        return out

    # -- refusals ------------------------------------------------------------------------------
    def _common_refusals(self, obs: Observation) -> list[str]:
        lim = self.limits
        out = []
        tel = obs.telemetry
        if tel is None or not tel.connected:
            return ["autopilot not connected"]
        if tel.battery_percent is None or not math.isfinite(tel.battery_percent):
            out.append("battery level unknown")
        elif why := battery_violation(tel.battery_percent, lim.battery_min_percent):
            out.append(why)
        if why := gps_violation(tel.gps_fix_type, lim.gps_fix_min):
            out.append(why)
        if why := datum_violation(tel.datum, lim.datum_tolerance):
            out.append(why)
        if not obs.peer_alive or obs.peer is None or obs.peer.age > lim.peer_freeze_after:
            out.append("peer not heard from" if obs.peer is None or not obs.peer_alive
                       else f"peer pose {obs.peer.age:.1f} s old")
        elif why := separation_violation(tel.position, obs.peer.position, lim.min_separation):
            out.append(why)
        if why := lim.geofence.violation(tel.position):
            out.append(why)
        return out

    def refuse_prepare(self, obs: Observation, transit_min_distance: Optional[float] = None) -> list[str]:
        """Reasons not to take over and fly to the start pose (empty = go).

        `transit_min_distance`: the closest approach of the two robots during both straight-line
        transits (computed by the core from the plan's start poses and the peer's position).
        """
        tel = obs.telemetry
        out = []
        if tel is not None and not (tel.in_air and tel.armed):
            out.append("not in the air (the pilot takes off first)")
        out += self._common_refusals(obs)
        if transit_min_distance is not None and transit_min_distance < self.limits.min_separation:
            out.append(f"the two transits to the start poses would pass {transit_min_distance:.2f} m apart "
                       f"(limits.min_separation {self.limits.min_separation:.2f} m): fly the robots to their sides first")
        return out

    def path_leaves_fence(self, points) -> Optional[str]:
        """Why a path (sequence of world points) leaves the geofence, or None (e.g. a transit line
        across the notch of a concave fence)."""
        for p in points:
            if why := self.limits.geofence.violation(p):
                return "the transit to the start pose would leave the geofence: " + why
        return None

    def refuse_start(self, now: float, obs: Observation, t0: float) -> list[str]:
        """Reasons not to start at t0 (empty = go). The plan digest is checked by the core."""
        out = []
        if why := start_time_violation(t0, now, self.limits.start_lead_max):
            out.append(why)
        if why := clock_violation(obs.peer_clock_offset, self.limits.clock_skew_max):
            out.append(why)
        return out + self._common_refusals(obs)

    def check_plan(self, plan: "PlanArrays", robot: int,
                   rope_constants: Optional[Mapping[str, float]] = None) -> list[Refusal]:
        """The plan rules (mission/plan_rules.py) with this robot's limits: every reason to refuse
        `plan` (empty = accept), each naming its rule and the first sample time it fails at."""
        lim = self.limits
        return check_plan(plan, robot, lim.geofence, lim.min_separation, lim.plan, rope_constants)
