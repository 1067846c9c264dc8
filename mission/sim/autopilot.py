"""A PX4-free mock autopilot: real MAVLink 2 over UDP, PX4's mode logic, point-mass physics.

The imperative shell around `px4.Px4Vehicle` (pure): one thread per vehicle, in real time, that
- sends to udp HOST:PORT (MAVSDK listens with ``udpin://HOST:PORT``) from its own ephemeral port and
  answers whoever talks back, as a PX4 UDP link does;
- streams what MAVSDK needs to discover and follow a PX4 vehicle (DESIGN.md §6) at the rates of a
  PX4 MAVLink instance in **Normal mode** (TELEM1's default; PX4 src/modules/mavlink/mavlink_main.cpp,
  `configure_streams_to_default`, case MAVLINK_MODE_NORMAL: LOCAL_POSITION_NED 1 Hz, ATTITUDE 15 Hz,
  GLOBAL_POSITION_INT 5 Hz, SYS_STATUS / EXTENDED_SYS_STATE / GPS_RAW_INT 1 Hz, BATTERY_STATUS and
  HOME_POSITION 0.5 Hz) until a client asks for others with MAV_CMD_SET_MESSAGE_INTERVAL (as on PX4;
  `ONBOARD_RATES_HZ` are the rates of an "Onboard" link, for clients that cannot ask);
  GPS_GLOBAL_ORIGIN only on request (MAV_CMD_REQUEST_MESSAGE), STATUSTEXT for PX4's announcements;
- answers every COMMAND_LONG / COMMAND_INT with a COMMAND_ACK (PX4's accept/deny decisions come from
  the pure logic), flies SET_POSITION_TARGET_LOCAL_NED with its type_mask while in OFFBOARD, and
  serves PARAM_SET / PARAM_REQUEST_READ for the few PX4 parameters it models (`PARAMS`).

Each vehicle has its own EKF origin (the `home` argument, a GeoPoint: the origin of its local NED,
reported in GPS_GLOBAL_ORIGIN) and, as on PX4, a HOME_POSITION that is NOT the EKF origin: where the
vehicle stood when the mock started (PX4 sets home at arming / first fix on the ground; the EKF
origin where the estimator first had GPS). GLOBAL_POSITION_INT is its local NED position converted
with PX4's own projection (`mission.frames.ned_to_geodetic`: azimuthal equidistant on a 6 371 km
sphere, altitude = origin altitude - down), relative_alt is above HOME_POSITION.

Faults, injectable while running: `link_loss`, `deny_commands`, `rc_mode_switch`, `gps_glitch`,
`gps_fix`, `set_battery`, `wind`; `set_external_force_provider` couples vehicles (rope tension).
Ground truth for a simulation: `true_state()`, `true_position_ned()`, `true_geodetic()`.

    with MockAutopilot(14540, GeoPoint(37.41, -5.99, 30.0)) as ap:
        ...   # connect MAVSDK to udpin://127.0.0.1:14540
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import select
import socket
import threading
import time
import zlib
from typing import Callable, Iterable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mission.frames import GeoPoint, geodetic_to_ned, ned_to_geodetic
from mission.sim import params as sim_params
from mission.sim import px4
from mission.sim.dynamics import ModelState, VehicleModel, VehicleParams

log = logging.getLogger(__name__)

ForceProvider = Callable[[ModelState], "np.ndarray | Iterable[float]"]

M = mavlink2
#: default stream rates (Hz) by message id: a PX4 MAVLink instance in Normal mode (mavlink_main.cpp,
#: MAVLINK_MODE_NORMAL); GPS_GLOBAL_ORIGIN 0 = only on request
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.0,
}
#: the rates of an "Onboard" instance (trimmed for a shared CPU), for `rates_hz=ONBOARD_RATES_HZ`
ONBOARD_RATES_HZ: dict[int, float] = {
    **DEFAULT_RATES_HZ,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 30.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 30.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}
_ON_REQUEST = {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

#: the PX4 parameters served (PARAM_REQUEST_LIST/READ/SET with PX4's types and encoding): `mission.sim.params`
PARAMS = sim_params.PX4_PARAMS

_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
_GPS = M.MAV_SYS_STATUS_SENSOR_GPS
_PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
_CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
_PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release


class _Sender:
    """The file-like object pymavlink writes packed messages to."""

    def __init__(self, ap: "MockAutopilot"):
        self.ap = ap

    def write(self, buf: bytes) -> None:
        self.ap._sendto(buf)


class MessageStreams:
    """Which telemetry messages a mock streams, how often (Hz by message id), and when each is due
    next (time.monotonic() s). PX4: MAV_CMD_SET_MESSAGE_INTERVAL changes a stream (interval < 0 off,
    0 back to the default, else 1e6 / interval_us Hz, at most the physics rate); a mode or arming
    change sends HEARTBEAT at once (`now`)."""

    def __init__(self, rates_hz: dict[int, float], max_rate_hz: float):
        self.rates = dict(rates_hz)
        self.rates.setdefault(M.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0)   # PX4 streams it at 1 Hz (mavlink_main.cpp)
        self.defaults = dict(self.rates)
        self.max_rate_hz = float(max_rate_hz)
        self._next_due: dict[int, float] = {}

    def now(self, msg_id: int) -> None:
        """Send `msg_id` at the next tick."""
        self._next_due[msg_id] = 0.0

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL; False: not a stream of this autopilot (UNSUPPORTED)."""
        if msg_id not in self.defaults:
            return False
        if interval_us < 0:
            self.rates[msg_id] = 0.0
        elif interval_us == 0:
            self.rates[msg_id] = self.defaults[msg_id]
        else:
            self.rates[msg_id] = min(1e6 / interval_us, self.max_rate_hz)
        self._next_due[msg_id] = 0.0
        return True

    def due(self, now: float) -> list[int]:
        """The messages due at `now`, each scheduled again one period on (no burst after a stall)."""
        out = []
        for msg_id, rate in self.rates.items():
            if rate <= 0:
                continue
            due = self._next_due.get(msg_id, 0.0)
            if now >= due:
                out.append(msg_id)
                self._next_due[msg_id] = max(due + 1.0 / rate, now) if due else now + 1.0 / rate
        return out


class TelemetryEncoder:
    """PX4's telemetry messages of one vehicle, encoded for MAVSDK: what the vehicle `v`
    (`px4.Px4Vehicle`) reports, positions as its estimator does (`reported`: local NED, m) in the
    frame of the EKF origin `home`; HOME_POSITION is where it stood at start (`home_position`)."""

    def __init__(self, mav, home: GeoPoint, home_position: GeoPoint, sysid: int):
        self.mav, self.home, self.home_position, self.sysid = mav, home, home_position, sysid

    def encode(self, msg_id: int, v: px4.Px4Vehicle, reported: Callable[[], np.ndarray], boot_ms: int,
               unix_offset_s: float):
        """The message `msg_id`, or None (no position yet, or not a message of this autopilot)."""
        s = v.state()
        mav = self.mav
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = px4.base_mode_flags(v.mode, v.armed)
            status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
            return mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, v.custom_mode, status)
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            present = _SENSORS | _GPS | _PREARM
            health = (_SENSORS if v.health.sensors_ok else 0) | (_GPS if v.position_valid and v.health.gps_fix_type >= 3 else 0)
            health |= _PREARM if not v.arm_check() else 0
            b = v.health.battery_fraction
            return mav.sys_status_encode(present, present, health, 250, int(_cell_voltage(b) * 4 * 1000),
                                         1000 if v.armed else 50, int(round(b * 100)), 0, 0, 0, 0, 0, 0)
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state)
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not v.position_valid:
                return None
            return mav.local_position_ned_encode(boot_ms, *reported().tolist(), *s.velocity.tolist())
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not v.position_valid:
                return None
            g = ned_to_geodetic(reported(), self.home)
            hdg = int(round(math.degrees(s.yaw) * 100)) % 36000
            vel = np.clip(np.round(s.velocity * 100), -32767, 32767).astype(int).tolist()
            return mav.global_position_int_encode(boot_ms, _e7(g.lat_deg), _e7(g.lon_deg), int(round(g.alt_m * 1000)),
                                                  int(round((g.alt_m - self.home_position.alt_m) * 1000)), *vel, hdg)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = s.attitude()
            return mav.attitude_encode(boot_ms, roll, pitch, yaw, 0.0, 0.0, s.yaw_rate)
        if msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = v.health.gps_fix_type
            p = reported()
            g = ned_to_geodetic(p, self.home) if fix >= 2 else GeoPoint(0.0, 0.0, 0.0)
            eph = {6: 2, 5: 30, 4: 50, 3: 70}.get(fix, 9999)  # cm
            speed = int(round(math.hypot(s.velocity[0], s.velocity[1]) * 100))
            cog = int(round(math.degrees(math.atan2(s.velocity[1], s.velocity[0])) * 100)) % 36000
            return mav.gps_raw_int_encode(int(time.time() * 1e6), fix, _e7(g.lat_deg), _e7(g.lon_deg),
                                          int(round(g.alt_m * 1000)), eph, int(eph * 1.5), speed, cog,
                                          v.health.satellites)
        if msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            b = v.health.battery_fraction
            cells = [int(_cell_voltage(b) * 1000)] * 4 + [65535] * 6
            return mav.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                                             1000 if v.armed else 50, -1, -1, int(round(b * 100)))
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            h = self.home_position
            x, y, z = (float(c) for c in geodetic_to_ned(h, self.home))
            return mav.home_position_encode(_e7(h.lat_deg), _e7(h.lon_deg), int(round(h.alt_m * 1000)),
                                            x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(time.time() * 1e6))
        if msg_id == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            h = self.home
            return mav.gps_global_origin_encode(_e7(h.lat_deg), _e7(h.lon_deg), int(round(h.alt_m * 1000)),
                                                int(time.time() * 1e6))
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return mav.system_time_encode(int((time.time() + unix_offset_s) * 1e6), boot_ms)
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mav.autopilot_version_encode(_CAPABILITIES, _PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                0, 0, self.sysid)
        return None


class Wind:
    """Air velocity acting on a vehicle through drag (m/s, NED): a steady wind, plus a gust that
    lasts until a time (time.monotonic() s)."""

    def __init__(self):
        self.steady = np.zeros(3)
        self.gust = np.zeros(3)
        self.gust_until: float | None = None

    def set(self, v: np.ndarray, duration_s: float | None, now: float) -> np.ndarray:
        """The steady wind (duration_s None) or a gust for duration_s; the air velocity now."""
        if duration_s is None:
            self.steady = v
        else:
            self.gust, self.gust_until = v, now + duration_s
        return self.steady + (self.gust if self.gust_until is not None else 0.0)

    def expired(self, now: float) -> np.ndarray | None:
        """The steady wind once a gust has ended (None: nothing changed)."""
        if self.gust_until is None or now < self.gust_until:
            return None
        self.gust_until = None
        return self.steady.copy()


class CommandDenials:
    """MAV_CMD ids to answer with a given MAV_RESULT instead of obeying (a test's fault), each a
    number of times or until allowed again."""

    def __init__(self):
        self._deny: dict[int, list] = {}  # command id -> [result, remaining count or None]

    def deny(self, command: int, result: int, count: int | None) -> None:
        self._deny[int(command)] = [int(result), count]

    def allow(self, commands: Iterable[int] | None = None) -> None:
        for c in (list(self._deny) if commands is None else commands):
            self._deny.pop(int(c), None)

    def take(self, command: int) -> int | None:
        """The result to answer `command` with (one use counted), or None: obey it."""
        if command not in self._deny:
            return None
        result, count = self._deny[command]
        if count is not None:
            if count <= 1:
                del self._deny[command]
            else:
                self._deny[command][1] = count - 1
        return result


class ParamServer:
    """PX4's parameter protocol for one mock (mission.sim.params; PX4 src/modules/mavlink/
    mavlink_parameters.cpp): PARAM_REQUEST_LIST (the _HASH_CHECK first, then every parameter),
    PARAM_REQUEST_READ by name or index, PARAM_SET (a type mismatch is answered with nothing, a value
    outside PX4's range with the value kept), PARAM_ERROR for unknown names. A modelled parameter
    (COM_OF_LOSS_T, COM_OBL_RC_ACT, ...) is applied to the vehicle's `Px4Params` as it is set.
    Called with the mock's lock held."""

    def __init__(self, table: "sim_params.ParamTable", vehicle: px4.Px4Vehicle, mav, send, name: str):
        self.table, self.vehicle, self.mav, self.send, self.name = table, vehicle, mav, send, name

    def handle(self, msg) -> None:
        """Answer one PARAM_SET / PARAM_REQUEST_READ / PARAM_REQUEST_LIST addressed to this vehicle."""
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            self._send_hash()
            for name in self.table.names:
                self._send_value(name)
            return
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ and msg.param_index >= 0:
            name = self.table.name_at(msg.param_index)
        else:
            name = _param_name(msg.param_id)
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ and name == sim_params.HASH_CHECK:
            self._send_hash()
            return
        if name is None or name not in self.table:
            self.send(self.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  (name or "").encode(), -1 if name else msg.param_index,
                                                  M.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            return
        if mid == M.MAVLINK_MSG_ID_PARAM_SET:
            try:
                if not self.set(name, msg.param_value, msg.param_type):
                    log.info("%s: PARAM_SET %s: param types mismatch (type %d)", self.name, name, msg.param_type)
                    return  # PX4 answers a type mismatch with nothing
            except ValueError as exc:
                log.info("%s: PARAM_SET refused: %s", self.name, exc)  # answered with the value kept
        self._send_value(name)

    def set(self, name: str, value: float, wire_type: int | None = None) -> bool:
        """Store a parameter (from the wire when wire_type is given) and apply it to the vehicle;
        False: the wire type does not match (KeyError: unknown, ValueError: outside PX4's range)."""
        if wire_type is None:
            self.table.set(name, value)
        elif not self.table.set_from_wire(name, value, wire_type):
            return False
        spec = sim_params.PX4_PARAMS[name]
        if spec.field is not None:
            v = self.vehicle
            v.params = dataclasses.replace(v.params, **{spec.field: spec.to_field(self.table[name])})
        return True

    def _send_value(self, name: str) -> None:
        value, mav_type = self.table.wire(name)
        self.send(self.mav.param_value_encode(name.encode(), value, mav_type, len(self.table), self.table.index(name)))

    def _send_hash(self) -> None:
        digest = zlib.crc32(repr(sorted(self.table.as_dict().items())).encode())
        self.send(self.mav.param_value_encode(sim_params.HASH_CHECK.encode(),
                                              sim_params.encode(digest, sim_params.UINT32), sim_params.UINT32,
                                              len(self.table), 65535))


class MockAutopilot:
    """One simulated PX4 vehicle speaking MAVLink 2 over UDP. Context manager, or start()/stop().

    (About 400 lines: the socket, the thread, the lock, the commands and the injected faults share
    one state; the protocol pieces are the classes above: ParamServer, MessageStreams,
    TelemetryEncoder, CommandDenials, Wind.)

    port, host: where it sends (MAVSDK's ``udpin://host:port``). home: its EKF origin (lat, lon in
    degrees, alt in m AMSL), the origin of its local NED; it stands at `position_ned` at start (on the
    ground, disarmed, HOLD), which is its HOME_POSITION (`home_position`).
    sysid: MAVLink system id (component id 1, the autopilot). gps_noise_m: standard deviation of
    white noise on the reported position (m; the controller and the truth are not affected).
    rates_hz: overrides of DEFAULT_RATES_HZ by message id. physics_rate_hz: steps per second.
    gps_fix: the GPS_FIX_TYPE it reports from the start (3 a 3-D fix, 5 RTK float, 6 RTK fixed; the
    position it flies on is the same: the simulation's GPS errors are modelled by the world).
    params: PX4 parameter values by name (`mission.sim.params.PX4_PARAMS`) over what it serves by
    default (PX4's defaults + a radio setup, MAV_SYS_ID = sysid, the modelled ones from px4_params);
    the modelled ones (COM_OF_LOSS_T, COM_OBL_RC_ACT, ...) change how it flies, here or by PARAM_SET.
    """

    def __init__(self, port: int, home: GeoPoint, sysid: int = 1, host: str = "127.0.0.1", *,
                 px4_params: px4.Px4Params | None = None, vehicle_params: VehicleParams | None = None,
                 position_ned=(0.0, 0.0, 0.0), yaw_ned: float = 0.0, gps_noise_m: float = 0.0, seed: int | None = None,
                 rates_hz: dict[int, float] | None = None, physics_rate_hz: float = 50.0, name: str | None = None,
                 gps_fix: int = 3, params: dict[str, float] | None = None):
        if not (isinstance(port, int) and 1 <= port <= 65535):
            raise ValueError(f"port must be an integer in 1..65535, got {port!r}")
        if not (isinstance(sysid, int) and 1 <= sysid <= 254):
            raise ValueError(f"sysid must be an integer in 1..254, got {sysid!r}")
        if not isinstance(home, GeoPoint):
            raise TypeError(f"home must be a GeoPoint, got {type(home).__name__}")
        if not (gps_noise_m >= 0.0 and math.isfinite(gps_noise_m)):
            raise ValueError(f"gps_noise_m must be >= 0, got {gps_noise_m}")
        if not 5.0 <= physics_rate_hz <= 1000.0:
            raise ValueError(f"physics_rate_hz must be in [5, 1000], got {physics_rate_hz}")
        if not (isinstance(gps_fix, int) and 0 <= gps_fix <= 8):
            raise ValueError(f"gps_fix must be a GPS_FIX_TYPE 0..8, got {gps_fix!r}")
        self.port, self.host, self.sysid, self.home = port, host, sysid, home
        #: HOME_POSITION: where the vehicle stands at start (PX4: not the EKF origin)
        self.home_position = ned_to_geodetic(np.array([float(position_ned[0]), float(position_ned[1]),
                                                       max(float(position_ned[2]), 0.0)]), home)
        self.name = name or f"mock-autopilot-{sysid}@{port}"
        self.gps_noise_m = float(gps_noise_m)
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros(3)
        self._dt = 1.0 / physics_rate_hz
        model = VehicleModel(vehicle_params, position_ned=position_ned, yaw=yaw_ned,
                             ground_down=float(position_ned[2]) if position_ned[2] > 0 else 0.0)
        self._px4 = px4.Px4Vehicle(px4_params, model)
        self._px4.set_gps_fix(gps_fix)
        self._params = sim_params.ParamTable.for_mock(self._px4.params, sysid, params)
        if params:
            self._px4.params = self._params.px4_params(self._px4.params)
        self._lock = threading.RLock()
        self._streams = MessageStreams({**DEFAULT_RATES_HZ, **(rates_hz or {})}, physics_rate_hz)
        #: s added to this computer's clock in SYSTEM_TIME.time_unix_usec (PX4: GPS time; 0 = in sync)
        self.unix_time_offset_s = 0.0
        self._force_provider: ForceProvider | None = None
        self._denials = CommandDenials()
        self._mute_until = 0.0
        self._deaf_until = 0.0
        self._wind = Wind()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self.error: BaseException | None = None
        self.setpoints_received = 0
        self.last_setpoint: px4.Setpoint | None = None
        self.last_setpoint_time: float | None = None  # time.monotonic() of its arrival
        #: (time.monotonic() of arrival, NED position) of the latest setpoints, for gap measurements
        self.setpoint_log: collections.deque[tuple[float, tuple]] = collections.deque(maxlen=30000)
        #: the latest MAV_CMD ids received and STATUSTEXTs sent (bounded: a mock may run for hours)
        self.commands_received: collections.deque[int] = collections.deque(maxlen=1000)
        self.statustexts: collections.deque[str] = collections.deque(maxlen=1000)
        self._mav = mavlink2.MAVLink(_Sender(self), srcSystem=sysid, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self._param_server = ParamServer(self._params, self._px4, self._mav, self._send, self.name)
        self._telemetry = TelemetryEncoder(self._mav, home, self.home_position, sysid)

    # -- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> "MockAutopilot":
        if self._thread is not None:
            raise RuntimeError(f"{self.name}: already started")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # loopback (tests, simulation): bind there; a remote MAVSDK host: any local address
        sock.bind((self.host if self.host.startswith("127.") or self.host == "localhost" else "0.0.0.0", 0))
        sock.setblocking(False)
        self._sock = sock
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        log.debug("%s: sending to udp %s:%d", self.name, self.host, self.port)
        return self

    def stop(self) -> None:
        """Stop the thread and close the socket. Raises if the thread had died with an error."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self.error is not None:
            err, self.error = self.error, None
            raise RuntimeError(f"{self.name}: the autopilot thread failed: {err!r}") from err

    def __enter__(self) -> "MockAutopilot":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- ground truth and state ---------------------------------------------------------------------
    def true_state(self) -> ModelState:
        with self._lock:
            return self._px4.state()

    def true_position_ned(self) -> np.ndarray:
        return self.true_state().position

    def true_geodetic(self) -> GeoPoint:
        return ned_to_geodetic(self.true_position_ned(), self.home)

    @property
    def ekf_origin(self) -> GeoPoint:
        """The origin of this vehicle's local NED (GPS_GLOBAL_ORIGIN) — the `home` argument."""
        return self.home

    @property
    def rates_hz(self) -> dict[int, float]:
        """Current stream rates by MAVLink message id (changed by MAV_CMD_SET_MESSAGE_INTERVAL)."""
        with self._lock:
            return dict(self._streams.rates)

    @property
    def mode(self) -> str:
        return self._px4.mode

    @property
    def armed(self) -> bool:
        return self._px4.armed

    @property
    def px4_vehicle(self) -> px4.Px4Vehicle:
        """The pure vehicle (hold `lock` to touch it while running)."""
        return self._px4

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    # -- faults and pilot -----------------------------------------------------------------------------
    def link_loss(self, duration_s: float, send: bool = True, receive: bool = True) -> None:
        """Drop everything sent (send=True) and/or received (receive=True) for duration_s seconds."""
        if not duration_s >= 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        until = time.monotonic() + duration_s
        with self._lock:
            if send:
                self._mute_until = until
            if receive:
                self._deaf_until = until

    def deny_commands(self, commands: Iterable[int] | int, result: int = px4.DENIED, count: int | None = None) -> None:
        """Answer these MAV_CMD ids with `result` (default MAV_RESULT_DENIED), `count` times (None: until allowed)."""
        if isinstance(commands, int):
            commands = [commands]
        with self._lock:
            for c in commands:
                self._denials.deny(c, result, count)

    def allow_commands(self, commands: Iterable[int] | None = None) -> None:
        with self._lock:
            self._denials.allow(commands)

    def rc_mode_switch(self, mode: str) -> px4.Outcome:
        """The pilot flips the RC mode switch (e.g. "POSCTL"): obeyed at once, ends OFFBOARD. Refused
        (TEMPORARILY_REJECTED) when the parameters leave the pilot no switch (RC_MAP_FLTMODE 0,
        COM_RC_IN_MODE 1 or 4): what `mission check` fails on."""
        with self._lock:
            why = sim_params.rc_switch_unavailable(self._params)
            if why:
                return px4.Outcome(px4.TEMPORARILY_REJECTED, why)
            out = self._px4.rc_mode_switch(mode)
            self._streams.now(M.MAVLINK_MSG_ID_HEARTBEAT)  # PX4 announces a mode change at once
            return out

    def pilot_takeoff(self, altitude_m: float = 2.5) -> px4.Outcome:
        """The pilot arms in POSCTL and climbs to altitude_m above ground with the sticks."""
        with self._lock:
            out = self._px4.pilot_takeoff(altitude_m)
            self._streams.now(M.MAVLINK_MSG_ID_HEARTBEAT)
            return out

    def gps_glitch(self, offset_ned) -> None:
        """The position estimate jumps by offset_ned (m): reports jump, the true vehicle moves by -offset."""
        with self._lock:
            self._px4.gps_glitch(offset_ned)

    def gps_fix(self, fix_type: int, satellites: int | None = None) -> None:
        """GPS_FIX_TYPE (0 none, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed)."""
        if not 0 <= int(fix_type) <= 8:
            raise ValueError(f"fix_type must be a GPS_FIX_TYPE 0..8, got {fix_type}")
        with self._lock:
            self._px4.set_gps_fix(int(fix_type), satellites)

    def set_battery(self, fraction: float) -> None:
        with self._lock:
            self._px4.set_battery(fraction)

    def wind(self, velocity_ned, duration_s: float | None = None) -> None:
        """Air velocity (m/s, NED) acting through drag. Without duration_s: the steady wind. With it: a
        gust added to the steady wind for duration_s seconds, then gone."""
        v = np.asarray(velocity_ned, dtype=float).reshape(3)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"wind velocity must be finite, got {v}")
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"gust duration_s must be > 0, got {duration_s}")
        with self._lock:
            self._px4.model.wind_velocity = self._wind.set(v, duration_s, time.monotonic())

    def set_external_force_provider(self, provider: ForceProvider | None) -> None:
        """provider(true ModelState) -> force (N, NED) on the vehicle, called every physics step in the
        autopilot's thread, outside its lock (so it may read other vehicles' `true_state()`). Keep it fast.
        An exception in it stops this vehicle (as a crash would); `stop()` then raises it."""
        with self._lock:
            self._force_provider = provider

    def set_param(self, name: str, value: float) -> None:
        """Set one of PARAMS (as PARAM_SET would; KeyError: unknown, ValueError: outside PX4's range)."""
        with self._lock:
            self._param_server.set(name, value)

    def param(self, name: str) -> float | int:
        """The current value of one of PARAMS."""
        with self._lock:
            return self._params[name]

    # -- the thread -----------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            next_tick = time.monotonic()
            last = next_tick
            while not self._stop.is_set():
                timeout = max(0.0, next_tick - time.monotonic())
                readable, _, _ = select.select([self._sock], [], [], timeout)
                if readable:
                    self._receive()
                now = time.monotonic()
                if now >= next_tick:
                    dt = min(now - last, 0.2)  # a stalled process does not make the physics explode
                    last = now
                    self._tick(now, dt)
                    next_tick += self._dt
                    if next_tick < now:
                        next_tick = now + self._dt
        except BaseException as exc:  # noqa: BLE001 — reported by stop(), never silent
            log.exception("%s: autopilot thread failed", self.name)
            self.error = exc

    def _tick(self, now: float, dt: float) -> None:
        with self._lock:
            state, provider = self._px4.state(), self._force_provider
        # the provider runs outside our lock: coupled vehicles read each other's state from their own
        # threads, and holding our lock while waiting for theirs would deadlock
        force = None if provider is None else np.asarray(provider(state), dtype=float).reshape(3)
        with self._lock:
            self._step_and_send(now, dt, force)

    def _step_and_send(self, now: float, dt: float, force: np.ndarray | None) -> None:
        if (steady := self._wind.expired(now)) is not None:
            self._px4.model.wind_velocity = steady
        prev_mode, prev_armed = self._px4.mode, self._px4.armed
        self._px4.step(dt, force)
        if self.gps_noise_m > 0:
            self._noise = self._rng.normal(0.0, self.gps_noise_m, 3)
        if (self._px4.mode, self._px4.armed) != (prev_mode, prev_armed):
            self._streams.now(M.MAVLINK_MSG_ID_HEARTBEAT)
        for ev in self._px4.pop_events():
            self.statustexts.append(ev.text)
            self._send(self._mav.statustext_encode(ev.severity, ev.text.encode()[:50]))
        for msg_id in self._streams.due(now):
            self._send_message(msg_id)

    # -- I/O ------------------------------------------------------------------------------------------
    def _sendto(self, buf: bytes) -> None:
        if self._sock is None or time.monotonic() < self._mute_until:
            return
        try:
            self._sock.sendto(buf, (self.host, self.port))
        except OSError as exc:  # nobody listening yet (ICMP port unreachable) is normal
            log.debug("%s: send failed: %s", self.name, exc)

    def _send(self, msg) -> None:
        self._mav.send(msg)

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors surface here on Linux
                return
            if time.monotonic() < self._deaf_until:
                continue
            try:
                msgs = self._mav.parse_buffer(data) or []
            except mavlink2.MAVError as exc:
                log.debug("%s: bad MAVLink from %s: %s", self.name, addr, exc)
                continue
            for msg in msgs:
                with self._lock:
                    self._handle(msg)

    # -- incoming messages ----------------------------------------------------------------------------
    def _for_me(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.sysid)

    def _handle(self, msg) -> None:
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if self._for_me(msg):
                sp = px4.decode_position_target(msg.type_mask, msg.coordinate_frame, (msg.x, msg.y, msg.z),
                                                (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate,
                                                current_yaw=self._px4.state().yaw,
                                                acceleration=(msg.afx, msg.afy, msg.afz))
                if sp is not None:
                    self._px4.offboard_setpoint(sp)
                    self.setpoints_received += 1
                    self.last_setpoint = sp
                    self.last_setpoint_time = time.monotonic()
                    self.setpoint_log.append((self.last_setpoint_time, (msg.x, msg.y, msg.z)))
        elif mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            if self._for_me(msg):
                self._command(msg)
        elif mid in (M.MAVLINK_MSG_ID_PARAM_SET, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST):
            if self._for_me(msg):
                self._param_server.handle(msg)

    def _command(self, msg) -> None:
        cmd = msg.command
        self.commands_received.append(cmd)
        if (denied := self._denials.take(cmd)) is not None:
            self._ack(msg, denied)
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        p7 = msg.param7 if msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_LONG else msg.z
        out: px4.Outcome | int
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if round(p[0]) == 1:
                out = self._px4.arm()
            else:
                out = self._px4.disarm(force=round(p[1]) == px4.FORCE_DISARM_MAGIC)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                out = px4.UNSUPPORTED
            else:
                name = px4.mode_name(int(p[1]), int(p[2]))
                out = self._px4.set_mode(name) if name != "UNKNOWN" else px4.DENIED
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = None if not math.isfinite(p7) else p7 - self.home_position.alt_m  # param7 is AMSL
            out = self._px4.takeoff(alt)
        elif cmd == M.MAV_CMD_NAV_LAND:
            out = self._px4.land()
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            out = self._px4.set_mode("RETURN_TO_LAUNCH")
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            wanted = int(p[0])
            ok = wanted in self._streams.rates or wanted in _ON_REQUEST
            self._ack(msg, px4.ACCEPTED if ok else px4.DENIED)
            if ok:
                self._send_message(wanted)
            return
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, px4.ACCEPTED)
            self._send_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            out = px4.ACCEPTED if self._streams.set_interval(int(p[0]), p[1]) else px4.UNSUPPORTED
        else:
            out = px4.UNSUPPORTED
        if isinstance(out, px4.Outcome):
            self._ack(msg, out.result)
        else:
            self._ack(msg, out)
        self._streams.now(M.MAVLINK_MSG_ID_HEARTBEAT)  # mode/arming changes show at once

    def _ack(self, msg, result: int) -> None:
        self._send(self._mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # -- outgoing messages ----------------------------------------------------------------------------
    def _reported_position(self) -> np.ndarray:
        """Local NED as the estimator reports it: truth + estimator bias + this tick's GPS noise (the
        same sample in every message of a tick, so local and global positions agree)."""
        return self._px4.model.estimated_position() + self._noise

    def _send_message(self, msg_id: int) -> None:
        boot_ms = int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF
        msg = self._telemetry.encode(msg_id, self._px4, self._reported_position, boot_ms, self.unix_time_offset_s)
        if msg is not None:
            self._send(msg)


def _e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return raw.split("\x00", 1)[0]


def _cell_voltage(fraction: float) -> float:
    """A LiPo cell's resting voltage (V) at a state of charge (rough linear model 3.5–4.2 V)."""
    return 3.5 + 0.7 * min(max(fraction, 0.0), 1.0)


__all__ = ["MockAutopilot", "DEFAULT_RATES_HZ", "ONBOARD_RATES_HZ", "PARAMS", "ForceProvider"]
