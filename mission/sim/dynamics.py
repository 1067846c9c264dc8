"""Point-mass multicopter with a PX4-like cascaded position controller (pure: no I/O, no clock).

Frame: the vehicle's local NED (x north, y east, z down, metres), origin at its EKF origin; yaw ψ_ned
from north towards east (rad). Time is whatever the caller steps with (s).

Controller (as PX4's multicopter position controller, `mc_pos_control`, with its default gains):

    v_sp = v_ff + K_p ∘ (p_sp - p̂)                        clipped to the speed limits (horizontal norm, up, down)
    a_sp = a_ff + K_v ∘ (v_sp - v) + K_i ∘ ∫(v_sp - v) dt  clipped to the acceleration limits (anti-windup)

where p̂ = p + b is the *estimated* position (b = an estimator bias, e.g. a GPS glitch: the vehicle
flies so that its estimate is on the setpoint, so the true vehicle moves by -b). A NaN component
of p_sp means "not position-controlled" on that axis (as PX4's trajectory setpoint): velocity control
with v_sp = v_ff there (0 if v_ff is NaN too); NaN feed-forwards count as 0.

Plant: the achieved thrust acceleration a_T follows a_sp - g with a first-order lag τ (attitude and
motor response); with the motors off a_T = 0 (a disarmed vehicle falls):

    m v̇ = m (a_T + g) + F_drag + F_ext,   F_drag = -c (v - v_wind),   g = (0, 0, +9.81) in NED
    ṗ = v

The integral term makes a steady external force (rope tension, steady wind) produce no steady
position error, as on the real vehicle. The ground is the plane z = ground_down: the vehicle cannot
sink below it, and on it horizontal motion stops (props on the ground, no sliding).

Yaw: ψ̇ = clip(K_ψ · wrap(ψ_sp - ψ) + ψ̇_ff, ±ψ̇_max).

Integration: semi-implicit Euler with sub-steps of at most `max_substep` s, so `step(dt)` is stable
for any dt a caller chooses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.frames import wrap_angle

GRAVITY = 9.81  # m/s²
_G_NED = np.array([0.0, 0.0, GRAVITY])


wrap_pi = wrap_angle  # [-π, π), one definition for the project (planner.frames)


@dataclass(frozen=True)
class VehicleParams:
    """Physical and controller parameters. Defaults: a 2 kg quadrotor with PX4's default gains."""

    mass_kg: float = 2.0
    pos_gain_xy: float = 0.95  # 1/s       MPC_XY_P
    pos_gain_z: float = 1.0  # 1/s         MPC_Z_P
    vel_gain_xy: float = 1.8  # 1/s        MPC_XY_VEL_P_ACC
    vel_int_xy: float = 0.4  # 1/s²        MPC_XY_VEL_I_ACC
    vel_gain_z: float = 4.0  # 1/s         MPC_Z_VEL_P_ACC
    vel_int_z: float = 2.0  # 1/s²         MPC_Z_VEL_I_ACC
    max_speed_xy: float = 5.0  # m/s       MPC_XY_VEL_MAX (lowered for a rope payload)
    max_speed_up: float = 3.0  # m/s       MPC_Z_VEL_MAX_UP
    max_speed_down: float = 1.5  # m/s     MPC_Z_VEL_MAX_DN
    max_accel_xy: float = 5.0  # m/s²      ≈ g·tan(27°), below MPC_TILTMAX_AIR
    max_accel_up: float = 4.0  # m/s²      thrust margin above hover
    max_accel_down: float = 3.0  # m/s²    below hover thrust
    yaw_gain: float = 2.8  # 1/s           MC_YAW_P
    max_yaw_rate: float = math.radians(60.0)  # rad/s  MPC_YAWRAUTO_MAX-like
    thrust_time_constant: float = 0.08  # s  attitude + motor lag
    drag_coeff: float = 0.3  # N·s/m       linear aerodynamic drag
    max_substep: float = 0.005  # s

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"VehicleParams.{name}: must be a finite number, got {value!r}")
        positive = ("mass_kg", "max_speed_xy", "max_speed_up", "max_speed_down", "max_accel_xy",
                    "max_accel_up", "max_accel_down", "max_yaw_rate", "thrust_time_constant", "max_substep")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name}: must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class ModelState:
    """Snapshot of the TRUE state in local NED (m, m/s, m/s², rad, rad/s)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray  # total acceleration of the body, last step
    thrust_accel: np.ndarray  # a_T: thrust per unit mass (points mostly up, i.e. negative z)
    yaw: float
    yaw_rate: float
    motors_on: bool
    on_ground: bool

    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad (NED/FRD 3-2-1 Euler angles) that point the thrust along a_T."""
        return attitude_from_thrust(self.thrust_accel, self.yaw)


def attitude_from_thrust(thrust_accel_ned: np.ndarray, yaw: float) -> tuple[float, float, float]:
    """Roll and pitch (rad) of a body whose -z_B axis is along `thrust_accel_ned`, with heading `yaw`.

    Rotate the thrust into the heading frame (x forward, y right, z down); the body z axis is
    z_B = -a_T/|a_T|, and for 3-2-1 angles z_B = (cosφ sinθ, -sinφ, cosφ cosθ) in that frame.
    """
    a = np.asarray(thrust_accel_ned, dtype=float)
    n = float(np.linalg.norm(a))
    if n < 1e-9:
        return 0.0, 0.0, yaw
    c, s = math.cos(yaw), math.sin(yaw)
    fx, fy, fz = c * a[0] + s * a[1], -s * a[0] + c * a[1], a[2]
    zb = -np.array([fx, fy, fz]) / n
    roll = math.asin(max(-1.0, min(1.0, -zb[1])))
    pitch = math.atan2(zb[0], zb[2])
    return roll, pitch, yaw


@dataclass
class Setpoint:
    """What the position controller tracks (local NED). NaN = not controlled on that axis/quantity."""

    position: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    velocity: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    acceleration: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # feed-forward, m/s²
    yaw: float = math.nan
    yaw_rate: float = math.nan
    #: optional tighter limits (m/s) for this setpoint, e.g. PX4's takeoff/landing speeds
    max_speed_up: float | None = None
    max_speed_down: float | None = None


class VehicleModel:
    """One multicopter: `set_setpoint`, `set_motors`, `step(dt, force)`, read `state()`.

    Usable standalone (fast simulation) or inside the MAVLink mock (real time).
    """

    def __init__(self, params: VehicleParams | None = None, position_ned=(0.0, 0.0, 0.0), yaw: float = 0.0,
                 ground_down: float = 0.0):
        self.params = params or VehicleParams()
        self.ground_down = float(ground_down)
        self._p = np.array(position_ned, dtype=float).reshape(3)
        if self._p[2] > self.ground_down:
            self._p[2] = self.ground_down
        self._v = np.zeros(3)
        self._a = np.zeros(3)
        self._aT = np.zeros(3)  # motors off: no thrust
        self._yaw = wrap_pi(float(yaw))
        self._yaw_rate = 0.0
        self._integral = np.zeros(3)
        self._motors = False
        self.setpoint = Setpoint()
        #: estimator bias b (m): the controller sees p + b (GPS glitch)
        self.position_bias = np.zeros(3)
        #: air velocity (m/s, NED) for the drag force
        self.wind_velocity = np.zeros(3)

    # -- commands -------------------------------------------------------------------------------
    def set_setpoint(self, setpoint: Setpoint) -> None:
        self.setpoint = setpoint

    def set_motors(self, on: bool) -> None:
        """Motors on (armed) or off. Switching on resets the integrator, as PX4 does at arming."""
        if on and not self._motors:
            self._integral[:] = 0.0
        self._motors = bool(on)

    # -- state ----------------------------------------------------------------------------------
    @property
    def on_ground(self) -> bool:
        return self._p[2] >= self.ground_down - 1e-3 and self._v[2] >= -1e-3

    def state(self) -> ModelState:
        return ModelState(self._p.copy(), self._v.copy(), self._a.copy(), self._aT.copy(), self._yaw,
                          self._yaw_rate, self._motors, self.on_ground)

    def estimated_position(self) -> np.ndarray:
        return self._p + self.position_bias

    # -- physics --------------------------------------------------------------------------------
    def step(self, dt: float, external_force_ned=None) -> ModelState:
        """Advance by dt seconds under an external force (N, NED) held constant over dt."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a finite number >= 0, got {dt}")
        force = np.zeros(3) if external_force_ned is None else np.asarray(external_force_ned, dtype=float).reshape(3)
        if not np.all(np.isfinite(force)):
            raise ValueError(f"external force must be finite, got {force}")
        n = max(1, math.ceil(dt / self.params.max_substep - 1e-9))
        h = dt / n
        for _ in range(n):
            self._substep(h, force)
        return self.state()

    def _accel_setpoint(self, h: float) -> np.ndarray:
        P = self.params
        sp = self.setpoint
        p_hat = self._p + self.position_bias
        kp = np.array([P.pos_gain_xy, P.pos_gain_xy, P.pos_gain_z])
        v_ff = np.where(np.isnan(sp.velocity), 0.0, sp.velocity)
        err = np.where(np.isnan(sp.position), 0.0, sp.position - p_hat)
        v_sp = v_ff + kp * err
        # speed limits: horizontal norm, then vertical up/down (NED: up is negative z)
        hn = math.hypot(v_sp[0], v_sp[1])
        if hn > P.max_speed_xy:
            v_sp[:2] *= P.max_speed_xy / hn
        up = P.max_speed_up if sp.max_speed_up is None else min(P.max_speed_up, sp.max_speed_up)
        down = P.max_speed_down if sp.max_speed_down is None else min(P.max_speed_down, sp.max_speed_down)
        v_sp[2] = min(max(v_sp[2], -up), down)
        e_v = v_sp - self._v
        kv = np.array([P.vel_gain_xy, P.vel_gain_xy, P.vel_gain_z])
        ki = np.array([P.vel_int_xy, P.vel_int_xy, P.vel_int_z])
        a_ff = np.where(np.isnan(sp.acceleration), 0.0, sp.acceleration)
        a_sp = a_ff + kv * e_v + self._integral
        # hover compensation is implicit: a_T = a_sp - g below
        a_lim = self._limit_accel(a_sp)
        # anti-windup: integrate only while not saturated in the error's direction
        sat = np.abs(a_lim - a_sp) > 1e-9
        grow = np.sign(e_v) == np.sign(a_sp)
        self._integral += np.where(sat & grow, 0.0, ki * e_v * h)
        return a_lim

    def _limit_accel(self, a: np.ndarray) -> np.ndarray:
        P = self.params
        a = a.copy()
        hn = math.hypot(a[0], a[1])
        if hn > P.max_accel_xy:
            a[:2] *= P.max_accel_xy / hn
        a[2] = min(max(a[2], -P.max_accel_up), P.max_accel_down)
        return a

    def _substep(self, h: float, force: np.ndarray) -> None:
        P = self.params
        sp = self.setpoint
        if self._motors:
            a_target = self._accel_setpoint(h) - _G_NED
            alpha = h / (P.thrust_time_constant + h)
            self._aT = self._aT + alpha * (a_target - self._aT)
        else:
            self._aT = np.zeros(3)
            self._integral[:] = 0.0
        drag = -P.drag_coeff * (self._v - self.wind_velocity)
        acc = self._aT + _G_NED + (drag + force) / P.mass_kg
        v = self._v + h * acc
        p = self._p + h * v
        if p[2] >= self.ground_down:  # ground contact: no sinking, no sliding
            p[2] = self.ground_down
            if v[2] > 0.0:
                v[2] = 0.0
            if acc[2] >= 0.0 or not self._motors:
                v[:2] = 0.0
                p[:2] = self._p[:2]
                # resting on the ground: nothing to integrate horizontally, and never push down
                self._integral[:2] = 0.0
                self._integral[2] = min(self._integral[2], 0.0)
        self._a = (v - self._v) / h
        self._v, self._p = v, p
        # yaw (only while flying with motors on; on the ground the vehicle does not turn)
        rate = 0.0
        if self._motors:
            if not math.isnan(sp.yaw):
                rate += P.yaw_gain * wrap_pi(sp.yaw - self._yaw)
            if not math.isnan(sp.yaw_rate):
                rate += sp.yaw_rate
            rate = min(max(rate, -P.max_yaw_rate), P.max_yaw_rate)
        self._yaw_rate = rate
        self._yaw = wrap_pi(self._yaw + h * rate)
