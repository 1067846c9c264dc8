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


def _wrap(angle: float) -> float:
    """planner.frames.wrap_angle for a Python float, without numpy's per-call overhead (inner loop)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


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
        if dt == 0.0:
            return self.state()
        n = max(1, math.ceil(dt / self.params.max_substep - 1e-9))
        self._integrate(dt / n, n, [float(f) for f in force])
        return self.state()

    def _integrate(self, h: float, n: int, force: list[float]) -> None:
        """n sub-steps of h seconds. Plain floats per axis: numpy's per-call overhead on 3-vectors
        would cost ~5x more, and the fast simulation runs this in its inner loop."""
        P, sp = self.params, self.setpoint
        nan = math.isnan
        # the setpoint is constant over the step: resolve NaNs once
        pos_sp = [float(x) for x in sp.position]
        has_p = [not nan(x) for x in pos_sp]
        v_ff = [0.0 if nan(x) else float(x) for x in sp.velocity]
        a_ff = [0.0 if nan(x) else float(x) for x in sp.acceleration]
        kp = (P.pos_gain_xy, P.pos_gain_xy, P.pos_gain_z)
        kv = (P.vel_gain_xy, P.vel_gain_xy, P.vel_gain_z)
        ki = (P.vel_int_xy, P.vel_int_xy, P.vel_int_z)
        up = P.max_speed_up if sp.max_speed_up is None else min(P.max_speed_up, sp.max_speed_up)
        down = P.max_speed_down if sp.max_speed_down is None else min(P.max_speed_down, sp.max_speed_down)
        yaw_sp, yaw_rate_ff = float(sp.yaw), float(sp.yaw_rate)
        bias = [float(x) for x in self.position_bias]
        wind = [float(x) for x in self.wind_velocity]
        p, v = [float(x) for x in self._p], [float(x) for x in self._v]
        aT, integ = [float(x) for x in self._aT], [float(x) for x in self._integral]
        yaw, rate = self._yaw, 0.0
        m, c, g, ground = P.mass_kg, P.drag_coeff, GRAVITY, self.ground_down
        alpha = h / (P.thrust_time_constant + h)
        acc = [0.0, 0.0, 0.0]
        for _ in range(n):
            if self._motors:
                # position -> velocity setpoint, speed limits (horizontal norm; up/down, NED up is -z)
                vs = [v_ff[i] + (kp[i] * (pos_sp[i] - p[i] - bias[i]) if has_p[i] else 0.0) for i in range(3)]
                hn = math.hypot(vs[0], vs[1])
                if hn > P.max_speed_xy:
                    k = P.max_speed_xy / hn
                    vs[0] *= k
                    vs[1] *= k
                vs[2] = min(max(vs[2], -up), down)
                # velocity -> acceleration setpoint (PI + feed-forward), acceleration limits
                ev = [vs[i] - v[i] for i in range(3)]
                a_sp = [a_ff[i] + kv[i] * ev[i] + integ[i] for i in range(3)]
                a_lim = list(a_sp)
                hn = math.hypot(a_lim[0], a_lim[1])
                if hn > P.max_accel_xy:
                    k = P.max_accel_xy / hn
                    a_lim[0] *= k
                    a_lim[1] *= k
                a_lim[2] = min(max(a_lim[2], -P.max_accel_up), P.max_accel_down)
                for i in range(3):
                    # anti-windup: no integration while saturated in the direction the error pushes
                    saturated = abs(a_lim[i] - a_sp[i]) > 1e-9
                    if not (saturated and (ev[i] > 0) == (a_sp[i] > 0) and ev[i] != 0):
                        integ[i] += ki[i] * ev[i] * h
                # thrust follows (a_sp - g) with the attitude/motor lag; hover compensation implicit
                target = (a_lim[0], a_lim[1], a_lim[2] - g)
                aT = [aT[i] + alpha * (target[i] - aT[i]) for i in range(3)]
            else:
                aT = [0.0, 0.0, 0.0]
                integ = [0.0, 0.0, 0.0]
            gv = (0.0, 0.0, g)
            acc = [aT[i] + gv[i] + (-c * (v[i] - wind[i]) + force[i]) / m for i in range(3)]
            v_new = [v[i] + h * acc[i] for i in range(3)]
            p_new = [p[i] + h * v_new[i] for i in range(3)]
            if p_new[2] >= ground:  # ground contact: no sinking, no sliding
                p_new[2] = ground
                if v_new[2] > 0.0:
                    v_new[2] = 0.0
                if acc[2] >= 0.0 or not self._motors:
                    v_new[0] = v_new[1] = 0.0
                    p_new[0], p_new[1] = p[0], p[1]
                    # resting on the ground: nothing to integrate horizontally, and never push down
                    integ[0] = integ[1] = 0.0
                    integ[2] = min(integ[2], 0.0)
            acc = [(v_new[i] - v[i]) / h for i in range(3)]
            v, p = v_new, p_new
            # yaw (only while flying with motors on; on the ground the vehicle does not turn)
            rate = 0.0
            if self._motors:
                if not nan(yaw_sp):
                    rate += P.yaw_gain * _wrap(yaw_sp - yaw)
                if not nan(yaw_rate_ff):
                    rate += yaw_rate_ff
                rate = min(max(rate, -P.max_yaw_rate), P.max_yaw_rate)
            yaw = _wrap(yaw + h * rate)
        self._p, self._v, self._a = np.array(p), np.array(v), np.array(acc)
        self._aT, self._integral = np.array(aT), np.array(integ)
        self._yaw, self._yaw_rate = yaw, rate
