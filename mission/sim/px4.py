"""PX4's flight-mode logic as seen from outside, as pure code (no I/O, no clock, no threads).

`Px4Vehicle` = the mode/arming/failsafe state machine of PX4's commander + navigator, driving a
`dynamics.VehicleModel`. Time is the vehicle's own simulated time `t` (s), advanced by `step(dt)`;
the real-time MAVLink mock steps it with wall-clock dt, the fast simulation with its own dt.

Modes: PX4 packs (main_mode, sub_mode) into HEARTBEAT.custom_mode as main << 16 | sub << 24
(px4_custom_mode.h). MAVSDK decodes them into its FlightMode names, which are the names used here
(`MODES`): OFFBOARD 6/0, HOLD = AUTO_LOITER 4/3, LAND 4/6, TAKEOFF 4/2, RETURN_TO_LAUNCH 4/5,
POSCTL 3/0, ALTCTL 2/0, MANUAL 1/0, ...

Behaviour reproduced (PX4 defaults; parameter names in `Px4Params`):
- Arming needs: landed, a valid position (GPS fix >= 3D), battery above critical, sensors healthy,
  a mode that may arm (not LAND / RETURN_TO_LAUNCH; OFFBOARD only with a live setpoint stream).
  Refusals are `TEMPORARILY_REJECTED` with PX4-like reasons. Disarming in the air is denied unless
  forced. Auto-disarm 2 s after landing (COM_DISARM_LAND), 10 s after arming without taking off
  (COM_DISARM_PRFLT).
- Offboard setpoints are recorded in every mode (they make the "offboard signal") but flown only in
  OFFBOARD. **Warm-up rule**: "PX4 enables offboard control only after receiving the signal for more
  than a second" (docs.px4.io v1.16 flight_modes/offboard): switching (or arming) into OFFBOARD is
  refused unless the setpoints have been arriving without a gap of more than 0.5 s (the documented
  2 Hz minimum) for longer than `offboard_warmup_s` (1 s), the last one within COM_OF_LOSS_T. In
  OFFBOARD, no setpoint for longer than COM_OF_LOSS_T -> the offboard-loss failsafe, **Position mode
  by default** (COM_OBL_RC_ACT = 0 "Position mode", PX4 parameter reference; docs v1.18: "PX4 will
  trigger the configured Offboard-loss failsafe action (COM_OBL_RC_ACT)"), announced with a STATUSTEXT
  that names the failsafe.
- The pilot's RC mode switch is always obeyed and ends OFFBOARD at once; PX4 announces no text for it.
- TAKEOFF climbs at MPC_TKO_SPEED to the takeoff altitude, then HOLD. LAND descends at
  MPC_LAND_SPEED, detects touchdown, disarms. RETURN_TO_LAUNCH climbs to RTL altitude, flies home, lands.
- Position loss (GPS fix < 3D for longer than the EKF's GPS timeout): position modes fail over to
  LAND (descend without horizontal position control); position modes are refused until it is back.
- Battery: warnings at BAT_LOW_THR and BAT_CRIT_THR; at critical `low_battery_action`
  (PX4 default COM_LOW_BAT_ACT = warning only), at BAT_EMERGEN_THR land unless the action is "WARN".
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from mission.sim.dynamics import ModelState, Setpoint, VehicleModel, VehicleParams


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_*."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


#: MAVSDK FlightMode name -> (main_mode, sub_mode)
MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (MainMode.MANUAL, 0),
    "ALTCTL": (MainMode.ALTCTL, 0),
    "POSCTL": (MainMode.POSCTL, 0),
    "ACRO": (MainMode.ACRO, 0),
    "OFFBOARD": (MainMode.OFFBOARD, 0),
    "STABILIZED": (MainMode.STABILIZED, 0),
    "RATTITUDE": (MainMode.RATTITUDE, 0),
    "READY": (MainMode.AUTO, AutoSubMode.READY),
    "TAKEOFF": (MainMode.AUTO, AutoSubMode.TAKEOFF),
    "HOLD": (MainMode.AUTO, AutoSubMode.LOITER),
    "MISSION": (MainMode.AUTO, AutoSubMode.MISSION),
    "RETURN_TO_LAUNCH": (MainMode.AUTO, AutoSubMode.RTL),
    "LAND": (MainMode.AUTO, AutoSubMode.LAND),
    "FOLLOW_ME": (MainMode.AUTO, AutoSubMode.FOLLOW_TARGET),
}
_NAMES = {v: k for k, v in MODES.items()}
_POSITION_MODES = {"POSCTL", "OFFBOARD", "HOLD", "TAKEOFF", "MISSION", "RETURN_TO_LAUNCH", "FOLLOW_ME", "READY"}
_NO_ARM_MODES = {"LAND", "RETURN_TO_LAUNCH"}

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 (main, sub) mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(main: int, sub: int = 0) -> str:
    """MAVSDK's name of a PX4 mode; "UNKNOWN" if it has none. Non-AUTO modes ignore the sub-mode."""
    if main != MainMode.AUTO:
        sub = 0
    return _NAMES.get((int(main), int(sub)), "UNKNOWN")


# MAV_MODE_FLAG
FLAG_CUSTOM_MODE, FLAG_AUTO, FLAG_GUIDED, FLAG_STABILIZE, FLAG_MANUAL_INPUT, FLAG_SAFETY_ARMED = 1, 4, 8, 16, 64, 128


def base_mode_flags(name: str, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 fills it: custom mode always, armed flag, and the mode's class flags."""
    flags = FLAG_CUSTOM_MODE | (FLAG_SAFETY_ARMED if armed else 0)
    main, _ = MODES[name]
    if main in (MainMode.AUTO, MainMode.OFFBOARD):
        flags |= FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE
    else:
        flags |= FLAG_MANUAL_INPUT | (0 if main in (MainMode.ACRO, MainMode.RATTITUDE) else FLAG_STABILIZE)
    return flags


# -- SET_POSITION_TARGET_LOCAL_NED ---------------------------------------------------------------
MASK_X, MASK_Y, MASK_Z, MASK_VX, MASK_VY, MASK_VZ = 1, 2, 4, 8, 16, 32
MASK_AX, MASK_AY, MASK_AZ, MASK_FORCE, MASK_YAW, MASK_YAW_RATE = 64, 128, 256, 512, 1024, 2048
FRAME_LOCAL_NED, FRAME_BODY_NED = 1, 8


def decode_position_target(type_mask: int, frame: int, position, velocity, yaw: float, yaw_rate: float,
                           current_yaw: float = 0.0, acceleration=(math.nan,) * 3) -> Setpoint | None:
    """The setpoint a SET_POSITION_TARGET_LOCAL_NED asks for; ignored fields become NaN.

    Units as on the wire: m, m/s, m/s², rad, rad/s (a force setpoint, bit 512, is not modelled: ignored). MAV_FRAME_BODY_NED velocities are rotated by the
    current yaw into local NED (MAVSDK's set_velocity_body uses that frame). Other frames: None.
    """
    p = np.array(position, dtype=float)
    v = np.array(velocity, dtype=float)
    for i, bit in enumerate((MASK_X, MASK_Y, MASK_Z)):
        if type_mask & bit:
            p[i] = np.nan
    for i, bit in enumerate((MASK_VX, MASK_VY, MASK_VZ)):
        if type_mask & bit:
            v[i] = np.nan
    a = np.array(acceleration, dtype=float)
    for i, bit in enumerate((MASK_AX, MASK_AY, MASK_AZ)):
        if type_mask & bit or type_mask & MASK_FORCE:
            a[i] = np.nan
    if frame == FRAME_BODY_NED:
        c, s = math.cos(current_yaw), math.sin(current_yaw)
        v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        a = np.array([c * a[0] - s * a[1], s * a[0] + c * a[1], a[2]])
        p[:] = np.nan
    elif frame != FRAME_LOCAL_NED:
        return None
    return Setpoint(position=p, velocity=v, acceleration=a,
                    yaw=math.nan if type_mask & MASK_YAW else float(yaw),
                    yaw_rate=math.nan if type_mask & MASK_YAW_RATE else float(yaw_rate))


def trapezoid(distance: float, v_max: float, accel: float, t: float) -> tuple[float, float, float]:
    """(distance covered m, speed m/s, acceleration m/s²) at time t (s) of a rest-to-rest move of
    `distance` (m) with speed limit v_max (m/s) and acceleration/deceleration `accel` (m/s²)."""
    if distance <= 0 or t <= 0:
        return 0.0, 0.0, 0.0
    v_peak = min(v_max, math.sqrt(accel * distance))  # a triangle if the move is too short to cruise
    t_acc = v_peak / accel
    d_acc = 0.5 * accel * t_acc**2
    t_cruise = (distance - 2 * d_acc) / v_peak
    if t < t_acc:
        return 0.5 * accel * t**2, accel * t, accel
    if t < t_acc + t_cruise:
        return d_acc + v_peak * (t - t_acc), v_peak, 0.0
    td = t - t_acc - t_cruise
    if td < t_acc:
        return distance - 0.5 * accel * (t_acc - td) ** 2, accel * (t_acc - td), -accel
    return distance, 0.0, 0.0


@dataclass(frozen=True)
class Px4Params:
    offboard_loss_timeout_s: float = 1.0  # COM_OF_LOSS_T
    offboard_loss_mode: str = "POSCTL"  # COM_OBL_RC_ACT: PX4's default 0 = Position mode (HOLD = 5)
    offboard_warmup_s: float = 1.0  # the setpoint stream must have been flowing this long before OFFBOARD
    offboard_stream_gap_s: float = 0.5  # a longer gap between setpoints restarts the warm-up (2 Hz rule)
    takeoff_altitude_m: float = 2.5  # MIS_TAKEOFF_ALT (above home)
    takeoff_speed: float = 1.5  # MPC_TKO_SPEED, m/s
    takeoff_acceptance_m: float = 0.8  # NAV_MC_ALT_RAD: takeoff "complete" within this of the altitude
    land_speed: float = 0.7  # MPC_LAND_SPEED, m/s
    rtl_altitude_m: float = 30.0  # RTL_RETURN_ALT (above home)
    disarm_after_land_s: float = 2.0  # COM_DISARM_LAND
    disarm_preflight_s: float = 10.0  # COM_DISARM_PRFLT
    battery_low: float = 0.15  # BAT_LOW_THR
    battery_critical: float = 0.07  # BAT_CRIT_THR
    battery_emergency: float = 0.05  # BAT_EMERGEN_THR
    low_battery_action: str = "WARN"  # COM_LOW_BAT_ACT at critical: WARN, RETURN_TO_LAUNCH or LAND
    gps_loss_timeout_s: float = 1.0  # EKF2 declares the position invalid after this long without a fix

    def __post_init__(self) -> None:
        if self.offboard_loss_mode not in MODES:
            raise ValueError(f"Px4Params.offboard_loss_mode: unknown mode {self.offboard_loss_mode!r}")
        if self.low_battery_action not in ("WARN", "RETURN_TO_LAUNCH", "LAND"):
            raise ValueError(f"Px4Params.low_battery_action: must be WARN, RETURN_TO_LAUNCH or LAND, "
                             f"got {self.low_battery_action!r}")
        if not self.offboard_warmup_s >= 0:
            raise ValueError(f"Px4Params.offboard_warmup_s: must be >= 0, got {self.offboard_warmup_s}")
        for name in ("offboard_loss_timeout_s", "offboard_stream_gap_s", "takeoff_altitude_m", "takeoff_speed", "land_speed",
                     "gps_loss_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Px4Params.{name}: must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Outcome:
    """Result of a command: a MAV_RESULT code and PX4's reason (empty when accepted)."""

    result: int
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


@dataclass(frozen=True)
class Event:
    """Something PX4 would announce with a STATUSTEXT."""

    t: float
    severity: int
    text: str


@dataclass
class Health:
    """Sensor and estimator health as PX4 reports it in SYS_STATUS."""

    sensors_ok: bool = True  # gyro, accel, mag, baro
    gps_fix_type: int = 3  # GPS_FIX_TYPE: 0/1 none, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed
    satellites: int = 14
    battery_fraction: float = 1.0


class Px4Vehicle:
    """PX4 modes + a `VehicleModel`. Construct, command, `step(dt, force)`, read `state()`/`mode`."""

    def __init__(self, params: Px4Params | None = None, model: VehicleModel | None = None,
                 vehicle_params: VehicleParams | None = None):
        self.params = params or Px4Params()
        self.model = model or VehicleModel(vehicle_params)
        self.health = Health()
        self.t = 0.0
        self.armed = False
        self.mode = "HOLD"
        self._events: list[Event] = []
        self._last_setpoint_t = -math.inf
        self._stream_start_t = math.inf  # when the current unbroken setpoint stream began
        self._offboard_sp: Setpoint | None = None
        self._hold_sp = self._hold_here()
        self._takeoff_target_down = 0.0
        self._mode_t = 0.0
        self._land_xy = self.model.state().position[:2].copy()
        self._touchdown_t: float | None = None
        self._armed_t = 0.0
        self._has_flown = False
        self._fix_lost_t: float | None = None
        self.position_valid = True
        self._battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._pilot_climb_down: float | None = None
        self._rtl_phase = ""

    # -- queries ----------------------------------------------------------------------------------
    def state(self) -> ModelState:
        return self.model.state()

    @property
    def custom_mode(self) -> int:
        return encode_custom_mode(*MODES[self.mode])

    @property
    def landed(self) -> bool:
        return self.model.on_ground

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE as PX4's land detector reports it."""
        if self.landed:
            return ON_GROUND
        if self.mode == "TAKEOFF" or self._pilot_climb_down is not None:
            return TAKING_OFF
        if self.mode == "LAND":
            return LANDING
        return IN_AIR

    def offboard_signal(self) -> bool:
        """True if an offboard setpoint arrived within COM_OF_LOSS_T."""
        return self.t - self._last_setpoint_t <= self.params.offboard_loss_timeout_s

    def offboard_available(self) -> bool:
        """May OFFBOARD be entered now: a live signal that has been flowing for longer than the warm-up."""
        return self.offboard_signal() and self.t - self._stream_start_t > self.params.offboard_warmup_s

    def arm_check(self) -> str:
        """Why arming would be refused now ("" if it would be accepted). Also SYS_STATUS's pre-arm bit."""
        if not self.health.sensors_ok:
            return "Arming denied: sensors not healthy"
        if not self.position_valid or self.health.gps_fix_type < 3:
            return "Arming denied: no valid global position (GPS fix)"
        if self.health.battery_fraction <= self.params.battery_critical:
            return "Arming denied: battery critically low"
        if not self.landed:
            return "Arming denied: not landed"
        if self.mode in _NO_ARM_MODES:
            return f"Arming denied: not possible in {self.mode}"
        if self.mode == "OFFBOARD" and not self.offboard_available():
            return "Arming denied: no offboard signal"
        return ""

    def pop_events(self) -> list[Event]:
        events, self._events = self._events, []
        return events

    # -- commands ---------------------------------------------------------------------------------
    def arm(self) -> Outcome:
        if self.armed:
            return Outcome(ACCEPTED)
        reason = self.arm_check()
        if reason:
            self._say(SEV_CRITICAL, reason)
            return Outcome(TEMPORARILY_REJECTED, reason)
        self.armed = True
        self._armed_t = self.t
        self._has_flown = False
        self._touchdown_t = None
        self.model.set_motors(True)
        self._enter(self.mode)  # re-capture the hold point on the ground
        self._say(SEV_INFO, "Armed by external command")
        return Outcome(ACCEPTED)

    def disarm(self, force: bool = False) -> Outcome:
        if not self.armed:
            return Outcome(ACCEPTED)
        if not self.landed and not force:
            reason = "Disarming denied: not landed"
            self._say(SEV_CRITICAL, reason)
            return Outcome(DENIED, reason)
        self._disarm("Disarmed by external command")
        return Outcome(ACCEPTED)

    def set_mode(self, name: str) -> Outcome:
        """A mode change requested over MAVLink (DO_SET_MODE)."""
        if name not in MODES:
            return Outcome(UNSUPPORTED, f"unknown mode {name!r}")
        if name == self.mode:
            return Outcome(ACCEPTED)
        if name in _POSITION_MODES and not self.position_valid:
            reason = f"{name} unavailable: no valid position"
            self._say(SEV_CRITICAL, reason)
            return Outcome(TEMPORARILY_REJECTED, reason)
        if name == "OFFBOARD" and not self.offboard_available():
            reason = "Offboard unavailable: no offboard signal"
            self._say(SEV_CRITICAL, reason)
            return Outcome(TEMPORARILY_REJECTED, reason)
        if name == "TAKEOFF" and not self.armed:
            return self.takeoff(None)
        self._enter(name)
        return Outcome(ACCEPTED)

    def takeoff(self, altitude_m: float | None) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: climb to `altitude_m` above the ground (None/NaN: MIS_TAKEOFF_ALT)."""
        if not self.armed:
            reason = "Takeoff denied: vehicle is disarmed"
            self._say(SEV_CRITICAL, reason)
            return Outcome(TEMPORARILY_REJECTED, reason)
        if not self.position_valid:
            reason = "Takeoff denied: no valid position"
            self._say(SEV_CRITICAL, reason)
            return Outcome(TEMPORARILY_REJECTED, reason)
        alt = self.params.takeoff_altitude_m if altitude_m is None or not math.isfinite(altitude_m) else altitude_m
        if alt <= 0:
            return Outcome(DENIED, f"Takeoff denied: altitude {alt} m must be > 0")
        self._takeoff_target_down = self.model.ground_down - alt
        self._enter("TAKEOFF")
        return Outcome(ACCEPTED)

    def land(self) -> Outcome:
        self._enter("LAND")
        return Outcome(ACCEPTED)

    def offboard_setpoint(self, setpoint: Setpoint) -> None:
        """An offboard setpoint (SET_POSITION_TARGET_LOCAL_NED) arrived now."""
        if self.t - self._last_setpoint_t > self.params.offboard_stream_gap_s:
            self._stream_start_t = self.t  # a new stream: the warm-up starts again
        self._last_setpoint_t = self.t
        self._offboard_sp = setpoint

    def rc_mode_switch(self, name: str) -> Outcome:
        """The pilot flips the mode switch on the RC: PX4 obeys at once (ends OFFBOARD). Only a switch
        *to* OFFBOARD without a live setpoint stream is refused, as PX4 does."""
        if name not in MODES:
            raise ValueError(f"unknown flight mode {name!r}; known: {', '.join(MODES)}")
        if name == "OFFBOARD" and not self.offboard_available():
            reason = "Offboard unavailable: no offboard signal"
            self._say(SEV_CRITICAL, reason)
            return Outcome(TEMPORARILY_REJECTED, reason)
        self._enter(name)  # PX4 sends no text for a pilot's switch
        return Outcome(ACCEPTED)

    def pilot_takeoff(self, altitude_m: float) -> Outcome:
        """The pilot arms in POSCTL and climbs with the throttle stick to `altitude_m` above ground."""
        if not altitude_m > 0:
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m}")
        self._enter("POSCTL")
        out = self.arm()
        if out.accepted:
            self._pilot_climb_down = self.model.ground_down - altitude_m
            self._mode_t = self.t
        return out

    # -- faults -----------------------------------------------------------------------------------
    def set_gps_fix(self, fix_type: int, satellites: int | None = None) -> None:
        self.health.gps_fix_type = int(fix_type)
        if satellites is not None:
            self.health.satellites = int(satellites)
        elif fix_type < 3:
            self.health.satellites = min(self.health.satellites, 3)

    def gps_glitch(self, offset_ned) -> None:
        """The position estimate jumps by `offset_ned` (m) and stays offset (the vehicle follows its estimate)."""
        self.model.position_bias = self.model.position_bias + np.asarray(offset_ned, dtype=float).reshape(3)

    def set_battery(self, fraction: float) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"battery fraction must be in [0, 1], got {fraction}")
        self.health.battery_fraction = float(fraction)

    # -- time -------------------------------------------------------------------------------------
    def step(self, dt: float, external_force_ned=None) -> ModelState:
        """Advance the vehicle by dt seconds: mode logic, failsafes, then physics."""
        self.t += dt
        self._check_position()
        self._check_battery()
        if self.mode == "OFFBOARD" and not self.offboard_signal():
            target = self.params.offboard_loss_mode
            self._say(SEV_CRITICAL, f"Failsafe activated: no offboard, {target}")  # <= 50 chars (STATUSTEXT)
            self._enter(target if self.position_valid or target not in _POSITION_MODES else "LAND")
        self.model.set_setpoint(self._current_setpoint())
        state = self.model.step(dt, external_force_ned)
        self._after_step(state)
        return self.model.state()

    # -- internals --------------------------------------------------------------------------------
    def _say(self, severity: int, text: str) -> None:
        self._events.append(Event(self.t, severity, text))
        if len(self._events) > 1000:  # nobody pops them (a fast simulation may not): keep the latest
            del self._events[:-1000]

    def _hold_here(self) -> Setpoint:
        s = self.model.state()
        p = self.model.estimated_position()
        return Setpoint(position=p.copy(), velocity=np.zeros(3), yaw=s.yaw)

    def _enter(self, name: str) -> None:
        self.mode = name
        self._mode_t = self.t
        self._pilot_climb_down = None if name != "POSCTL" else self._pilot_climb_down
        if name == "LAND":
            self._land_xy = self.model.estimated_position()[:2].copy()
            self._touchdown_t = None
        elif name == "RETURN_TO_LAUNCH":
            self._rtl_phase = "climb"
        self._hold_sp = self._hold_here()

    def _current_setpoint(self) -> Setpoint:
        P = self.params
        yaw = self._hold_sp.yaw
        if not self.position_valid and self.mode == "LAND":
            return Setpoint(velocity=np.array([0.0, 0.0, P.land_speed]), yaw=yaw, max_speed_down=P.land_speed)
        if self.mode == "OFFBOARD" and self._offboard_sp is not None:
            return self._offboard_sp
        if self.mode == "TAKEOFF":
            return self._climb_setpoint(self._takeoff_target_down)
        if self.mode == "POSCTL" and self._pilot_climb_down is not None:
            return self._climb_setpoint(self._pilot_climb_down)
        if self.mode == "LAND":
            p = np.array([self._land_xy[0], self._land_xy[1], np.nan])
            return Setpoint(position=p, velocity=np.array([0.0, 0.0, P.land_speed]), yaw=yaw,
                            max_speed_down=P.land_speed)
        if self.mode == "RETURN_TO_LAUNCH":
            return self._rtl_setpoint(yaw)
        return self._hold_sp

    def _climb_setpoint(self, target_down: float) -> Setpoint:
        """PX4's takeoff trajectory: from where the climb began up to target_down along a trapezoidal
        velocity profile (MPC_TKO_SPEED, half the vehicle's upward acceleration), velocity as feed-forward."""
        speed = self.params.takeoff_speed
        z0 = self._hold_sp.position[2]
        dist, vz, az = trapezoid(z0 - target_down, speed, 0.5 * self.model.params.max_accel_up,
                                 self.t - self._mode_t)
        p = self._hold_sp.position.copy()
        p[2] = z0 - dist
        return Setpoint(position=p, velocity=np.array([0.0, 0.0, -vz]), acceleration=np.array([0.0, 0.0, -az]),
                        yaw=self._hold_sp.yaw, max_speed_up=speed)

    def _rtl_setpoint(self, yaw: float) -> Setpoint:
        P = self.params
        p_hat = self.model.estimated_position()
        rtl_down = min(p_hat[2], self.model.ground_down - P.rtl_altitude_m)
        if self._rtl_phase == "climb":
            if p_hat[2] <= rtl_down + 0.3:
                self._rtl_phase = "return"
            return Setpoint(position=np.array([self._hold_sp.position[0], self._hold_sp.position[1], rtl_down]),
                            velocity=np.zeros(3), yaw=yaw)
        if math.hypot(p_hat[0], p_hat[1]) < 0.5:
            self._enter("LAND")
            self._land_xy = np.zeros(2)
            return self._current_setpoint()
        return Setpoint(position=np.array([0.0, 0.0, self._hold_sp.position[2]]), velocity=np.zeros(3), yaw=yaw)

    def _after_step(self, state: ModelState) -> None:
        P = self.params
        if not self.armed:
            return
        if not state.on_ground:
            self._has_flown = True
        if (self.mode == "TAKEOFF" and self.t - self._mode_t > 0.2
                and abs(self.model.estimated_position()[2] - self._takeoff_target_down) < P.takeoff_acceptance_m
                and self._climb_setpoint(self._takeoff_target_down).velocity[2] == 0.0):
            self._say(SEV_INFO, "Takeoff complete")
            self._enter("HOLD")
            self._hold_sp.position[2] = self._takeoff_target_down
        if self._pilot_climb_down is not None and abs(self.model.estimated_position()[2] - self._pilot_climb_down) < 0.1:
            self._hold_sp = self._hold_here()
            self._hold_sp.position[2] = self._pilot_climb_down
            self._pilot_climb_down = None
        if state.on_ground and self._has_flown:
            if self._touchdown_t is None:
                self._touchdown_t = self.t
                self._say(SEV_INFO, "Landing detected")
            elif self.t - self._touchdown_t >= P.disarm_after_land_s:
                self._disarm("Disarmed by landing")
        elif not state.on_ground:
            self._touchdown_t = None
        if (not self._has_flown and self._pilot_climb_down is None and self.mode != "TAKEOFF"
                and not (self.mode == "OFFBOARD" and self._offboard_sp is not None)
                and self.t - self._armed_t >= P.disarm_preflight_s):
            self._disarm("Disarmed by auto preflight disarming")

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.model.set_motors(False)
        self._pilot_climb_down = None
        self._touchdown_t = None
        self._say(SEV_INFO, text)
        if self.mode in ("LAND", "TAKEOFF", "RETURN_TO_LAUNCH"):
            self.mode = "HOLD"
        self._hold_sp = self._hold_here()

    def _check_position(self) -> None:
        P = self.params
        if self.health.gps_fix_type >= 3:
            self._fix_lost_t = None
            if not self.position_valid:
                self.position_valid = True
                self._say(SEV_NOTICE, "Global position regained")
            return
        if self._fix_lost_t is None:
            self._fix_lost_t = self.t
        if self.position_valid and self.t - self._fix_lost_t >= P.gps_loss_timeout_s:
            self.position_valid = False
            self._say(SEV_CRITICAL, "Failsafe activated: no valid position estimate")
            if self.armed and not self.landed and self.mode in _POSITION_MODES:
                self._enter("LAND")

    def _check_battery(self) -> None:
        P = self.params
        f = self.health.battery_fraction
        level = 3 if f <= P.battery_emergency else 2 if f <= P.battery_critical else 1 if f <= P.battery_low else 0
        if level <= self._battery_level:
            self._battery_level = level
            return
        self._battery_level = level
        texts = {1: "Low battery level", 2: "Critical battery level", 3: "Emergency battery level"}
        self._say(SEV_WARNING if level == 1 else SEV_CRITICAL, texts[level])
        if not self.armed or self.landed:
            return
        if level == 2 and P.low_battery_action != "WARN" and self.mode != "LAND":
            self._enter(P.low_battery_action if self.position_valid else "LAND")
        elif level == 3 and P.low_battery_action != "WARN" and self.mode != "LAND":
            self._enter("LAND")
