"""The simulated world: two PX4 vehicles coupled by the rope, wind, GPS errors and the litter.

Pure stepping (no I/O, no clock): `World.step(dt)` advances everything by dt seconds. Positions are in
the world frame W (x north, y west, z up, origin at the RTK base; the water surface is z = 0). Each
vehicle's `mission.sim.px4.Px4Vehicle` works in its local NED frame; here every EKF origin is the
base at water level, so W -> NED is n = x, e = -y, d = -z and yaw_NED = -ψ (DESIGN.md §2). (The
MAVLink mock exercises distinct EKF origins; the fast simulation has no link to get them wrong on.)

Per step, in this order:
  1. wind gusts and GPS error processes advance; each vehicle's estimator bias is its GPS error
     (PX4 flies its estimate onto the setpoint, so the true vehicle is off by minus the error);
  2. the rope (catenary through the current attachment points, `rope_coupling`) gives the end forces;
  3. each vehicle steps its PX4 mode logic + point-mass dynamics under rope force + wind drag;
  4. the rope is re-solved at the new attachments (for the camera, the litter and the record);
  5. the current's eddies advance; every piece of litter drifts (downwash of both vehicles, wind, the
     current where it floats) and may be caught by the hooks.

Several pieces of litter float in one world (`litter_position` (K,3)); `litter` is the first (one
piece, as before), `pieces` all of them. With `simulation.litter.release: start` they are held until
`release_litter()` (the fast simulation calls it at the plan's start).
"""
from __future__ import annotations

import numpy as np

from mission.sim.disturbances import Current, Gps, Wind
from mission.sim.dynamics import VehicleModel, VehicleParams
from mission.sim.litter import Litter
from mission.sim.px4 import Px4Vehicle
from mission.sim.rope_coupling import RopeState, attachment_point, rope_state
from mission.sim.settings import ROBOTS, SimSettings

_FLIP = np.array([1.0, -1.0, -1.0])   # W <-> NED with a common origin (an involution)


def world_to_ned(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) * _FLIP


ned_to_world = world_to_ned


class World:
    """Everything physical. The vehicles start at `starts` (W), motors off; the ground/water is z = 0."""

    def __init__(self, settings: SimSettings, starts: dict[str, np.ndarray], litter_position: np.ndarray,
                 rope_length: float, rope_mass: float, hook_length: float, attach_offset: float,
                 robot_mass: float, rng: np.random.Generator):
        self.settings = settings
        self.rope_length, self.rope_mass = float(rope_length), float(rope_mass)
        self.hook_length, self.attach_offset = float(hook_length), float(attach_offset)
        self.t = 0.0
        # One integration sub-step per physics step (thrust lag 80 ms, so ≤ 20 ms steps stay accurate).
        params = VehicleParams(mass_kg=robot_mass, drag_coeff=settings.wind.drag,
                               max_substep=min(1.0 / settings.physics_rate_hz, 0.02) + 1e-9)
        self.vehicles: dict[str, Px4Vehicle] = {}
        for robot in ROBOTS:
            p = np.asarray(starts[robot], float).copy()
            model = VehicleModel(params, position_ned=world_to_ned(p), yaw=0.0, ground_down=0.0)
            self.vehicles[robot] = Px4Vehicle(model=model)
        self.wind = Wind(settings.wind, rng)
        self.gps = {robot: Gps(settings.gps[robot], rng) for robot in ROBOTS}
        self._cache: dict = {}
        # the eddies draw from the world's generator only when there are any (other runs' draws unchanged)
        self.current = Current(settings.current, rng)
        release = settings.litter.release == "takeoff"
        self.pieces = [Litter(p, settings.litter, settings.downwash, settings.capture, self.current, hook_length,
                              floating=settings.surface == "water", released=release)
                       for p in np.atleast_2d(np.asarray(litter_position, float))]
        self.litter = self.pieces[0]
        self.caught_now: list[int] = []
        self._apply_estimates()
        self.rope: RopeState = self._solve_rope()

    # -- true state, world frame (cached per step: the models only change in `step`) ----------------
    def _state(self, robot: str):
        st = self._cache.get(robot)
        if st is None:
            st = self._cache[robot] = self.vehicles[robot].model.state()
        return st

    def position(self, robot: str) -> np.ndarray:
        return ned_to_world(self._state(robot).position)

    def velocity(self, robot: str) -> np.ndarray:
        return ned_to_world(self._state(robot).velocity)

    def yaw(self, robot: str) -> float:
        return -self._state(robot).yaw

    def roll(self, robot: str) -> float:
        return self._state(robot).attitude()[0]

    def body_up(self, robot: str) -> np.ndarray:
        """z_B in W: along the thrust a_T (which points up, -d in NED); vertical when the motors are off."""
        a = self._state(robot).thrust_accel
        n = float(np.linalg.norm(a))
        return np.array([0.0, 0.0, 1.0]) if n < 1e-6 else ned_to_world(a) / n

    def attachment(self, robot: str) -> np.ndarray:
        key = ("attachment", robot)
        a = self._cache.get(key)
        if a is None:
            a = self._cache[key] = attachment_point(self.position(robot), self.body_up(robot), self.attach_offset)
        return a.copy()

    def estimated_position(self, robot: str) -> np.ndarray:
        """What the robot's own EKF (GPS) says, world frame."""
        return self.position(robot) + self.gps[robot].error

    # -- stepping -----------------------------------------------------------------------------------
    def _apply_estimates(self) -> None:
        for robot, veh in self.vehicles.items():
            veh.model.position_bias = world_to_ned(self.gps[robot].error)
            veh.model.wind_velocity = world_to_ned(self.wind.velocity)

    def _solve_rope(self) -> RopeState:
        return rope_state(self.attachment("robot1"), self.attachment("robot2"), self.rope_length, self.rope_mass,
                          self.settings.rope)

    def release_litter(self) -> None:
        """Let every piece drift from now on (`simulation.litter.release: start`, at the plan's start)."""
        for piece in self.pieces:
            piece.released = True

    @property
    def caught_count(self) -> int:
        return sum(p.state.captured for p in self.pieces)

    def step(self, dt: float) -> bool:
        """Advance by dt [s]; True at the step where a piece of litter is caught (`caught_now`: which)."""
        self.wind.step(dt)
        for g in self.gps.values():
            g.step(dt)
        self._apply_estimates()
        # (A caught item's weight is neglected, as in the paper: the rope's 0.25 kg dominates.)
        forces = {"robot1": self.rope.f1, "robot2": self.rope.f2}
        for robot, veh in self.vehicles.items():
            veh.step(dt, world_to_ned(forces[robot]))
        self._cache = {}
        self.rope = self._solve_rope()
        robots = np.stack([self.position(r) for r in ROBOTS])
        self.current.step(dt)
        self.caught_now = [i for i, piece in enumerate(self.pieces)
                           if piece.step(self.t, dt, robots, self.wind.velocity, self.rope.points, self.rope.middle)]
        self.t += dt
        return bool(self.caught_now)

    @property
    def separation(self) -> float:
        return float(np.linalg.norm(self.position("robot1") - self.position("robot2")))

