"""Builders shared by the safety and runner-core tests: telemetry, observations, a simple plan.

The plan is an analytic stand-in with the interface the core uses (`duration`, `digest()`,
`robot1` / `robot2` with `sample(t) -> (position, velocity, yaw)`), so expected setpoints can be
computed independently: two robots side by side along y, flying north at a constant speed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.observation import Correction, Observation, PeerPose, Telemetry
from mission.runner_core import CoreSettings, CorrectionLimits, TransitSettings
from mission.safety import Geofence, SafetyLimits


def telemetry(position=(0.0, 0.0, 2.0), **kw) -> Telemetry:
    base = dict(position=np.asarray(position, float), velocity=np.zeros(3), yaw=0.0, flight_mode="POSCTL",
                armed=True, in_air=True, gps_fix_type=3, battery_percent=80.0, connected=True,
                ekf_origin_known=True, age=0.0)
    base.update(kw)
    base["position"] = np.asarray(base["position"], float)
    return Telemetry(**base)


def peer(position=(0.0, -1.5, 2.0), age=0.02, yaw=0.0, state=None) -> PeerPose:
    return PeerPose(np.asarray(position, float), yaw, age, state)


def observation(tel=None, peer_pose=None, alive=True, **kw) -> Observation:
    return Observation(telemetry=tel, peer=peer_pose, peer_alive=alive, **kw)


@dataclass
class LineTrajectory:
    start: np.ndarray
    velocity: np.ndarray
    yaw: float
    duration: float

    def sample(self, t: float):
        t = min(max(t, 0.0), self.duration)
        return self.start + self.velocity * t, self.velocity.copy(), self.yaw


class LinePlan:
    """Robot 1 at y = +d/2, robot 2 at y = -d/2 (world), both flying at `velocity` for `duration` s."""

    def __init__(self, start=(0.0, 0.0, 2.0), velocity=(0.5, 0.0, 0.0), d=1.5, duration=10.0,
                 yaw=0.0, tag="plan-a"):
        c, v = np.asarray(start, float), np.asarray(velocity, float)
        y = np.array([0.0, d / 2, 0.0])
        self.robot1 = LineTrajectory(c + y, v, yaw, duration)
        self.robot2 = LineTrajectory(c - y, v, yaw, duration)
        self.duration = duration
        self._digest = f"{tag}-{hash((tuple(c), tuple(v), d, duration, yaw)) & 0xffffffff:08x}" + "0" * 40

    def digest(self) -> str:
        return self._digest


def limits(**kw) -> SafetyLimits:
    base = dict(geofence=Geofence.box((-20.0, -20.0), (20.0, 20.0), 0.4, 15.0), min_separation=0.8,
                tracking_error_max=1.0, tracking_error_time=2.0, battery_min_percent=30.0, gps_fix_min=3,
                peer_freeze_after=0.3, peer_abort_after=2.0, clock_skew_max=0.05, start_lead_max=30.0,
                telemetry_timeout=1.0)
    base.update(kw)
    return SafetyLimits(**base)


def settings(robot=1, auto_takeoff=False, limits_kw=None, **kw) -> CoreSettings:
    return CoreSettings(robot=robot, limits=limits(**(limits_kw or {})),
                        transit=kw.pop("transit", TransitSettings(speed=0.5, accel=0.5, yaw_rate=math.radians(30),
                                                                  arrive_radius=0.3, arrive_yaw=math.radians(10),
                                                                  timeout_margin=15.0, offboard_timeout=3.0)),
                        corrections=kw.pop("corrections", CorrectionLimits(max_norm=0.5, rate_max=0.3,
                                                                           stale_after=0.5)),
                        auto_takeoff=auto_takeoff, **kw)


def correction(delta, age=0.01) -> Correction:
    return Correction(np.asarray(delta, float), age)


def real_plan(line: "LinePlan", rate_hz: float = 50.0):
    """The same motion as a real `planner.plan.Plan`, built through its file format (`from_dict`)."""
    from planner.plan import FORMAT, Plan

    n = int(round(line.duration * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    def traj(tr):
        P = np.array([tr.sample(x)[0] for x in t])
        V = np.array([tr.sample(x)[1] for x in t])
        return {"position": P.tolist(), "velocity": V.tolist(), "yaw": [tr.yaw] * n}
    from planner.rope import u_from_separation

    r1, r2 = traj(line.robot1), traj(line.robot2)
    d = float(np.linalg.norm(line.robot1.start - line.robot2.start))
    a = float(u_from_separation(d, 2.8)) / d            # the 2.8 m rope's parabola over d (the plan rules check it)
    hook = (0.5 * (np.array(r1["position"]) + np.array(r2["position"])) - [0, 0, 0.12 + a * d * d / 4]).tolist()
    const = lambda v: [float(v)] * n
    return Plan.from_dict({
        "format": FORMAT, "rate_hz": rate_hz, "t": t.tolist(), "hook": hook,
        "hook_velocity": [line.robot1.velocity.tolist()] * n, "a": const(a), "d": const(d),
        "psi": const(line.robot1.yaw), "tension": const(1.3), "roll_deg": const(3.0), "w_gr": const(0.0),
        "d_max": const(2.0), "robot1": r1, "robot2": r2,
        "servo_reference": {"a": const(a), "b": const(a * d), "psi": const(line.robot1.yaw)},
        "scenario": {}, "rope_length": 2.8, "attach_offset": 0.12,
    })
