"""The MAVSDK (v4 native binding) wrapper the onboard runner uses: connect, telemetry, offboard, actions.

Frames and units: everything here is the vehicle's PX4 local NED (x north, y east, z down, m, m/s;
yaw from north clockwise, rad) plus geodetic positions (degrees, m AMSL). World-frame conversion is
`mission.frames` with this vehicle's `ekf_origin`.

    async with Vehicle("udpin://0.0.0.0:14540") as v:
        await v.connect(timeout_s=10)
        s = v.state()                                  # a VehicleState snapshot, no await
        await v.set_setpoint(p_ned, v_ned, yaw_ned)    # position + velocity feed-forward + yaw
        await v.start_offboard()
        ...
        await v.hold()

Telemetry arrives through MAVSDK subscriptions running as background tasks; `state()` reads what they
last stored. The tasks are cancelled (and MAVSDK's plugins destroyed) before the Mavsdk object is, as
a subscription's `async for` hangs forever after `destroy()` (DESIGN.md §6). Blocking MAVSDK calls
(commands, setpoints, the origin request) run in this Vehicle's own thread pool and `close()` waits
(bounded) for those still in flight before destroying MAVSDK: a call in flight at `destroy()` never
returns (measured: a HOLD to an autopilot that is gone, > 60 s), which kept the process from exiting.

MAVSDK facts this relies on (checked in the installed package): `PositionNedYaw` and `VelocityNedYaw`
take yaw in degrees and `set_position_velocity_ned` sends the position's yaw (radians on the wire);
`offboard.start()` without a setpoint fails with NO_SETPOINT_SET; `offboard.stop()` commands HOLD and
ends MAVSDK's 20 Hz setpoint stream; `offboard.is_active()` is MAVSDK's own belief only — the truth
of who flies is the flight mode in telemetry (the pilot may have switched).
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from mission.frames import GeoPoint

log = logging.getLogger(__name__)


#: close() waits this long (s) for MAVSDK calls in flight (its command timeout with retries is a few s)
CLOSE_CALLS_TIMEOUT_S = 6.0


class VehicleError(RuntimeError):
    """An autopilot operation failed. `url` names the connection, `reason` is MAVSDK's result name."""

    def __init__(self, url: str, what: str, reason: str):
        self.url, self.what, self.reason = url, what, reason
        super().__init__(f"{url}: {what}: {reason}")


@dataclass(frozen=True)
class Health:
    """MAVSDK's health flags (from SYS_STATUS and HOME_POSITION)."""

    gyrometer_calibration_ok: bool = False
    accelerometer_calibration_ok: bool = False
    magnetometer_calibration_ok: bool = False
    local_position_ok: bool = False
    global_position_ok: bool = False
    home_position_ok: bool = False
    armable: bool = False

    @property
    def all_ok(self) -> bool:
        return all(getattr(self, f) for f in self.__dataclass_fields__)


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of the vehicle as MAVSDK last reported it. None = not received yet.

    time, position_time: time.monotonic() (s) of the snapshot and of the last local-position update.
    """

    time: float
    connected: bool
    position_ned: np.ndarray | None = None  # (3,) m, local NED
    velocity_ned: np.ndarray | None = None  # (3,) m/s, local NED
    position_time: float | None = None
    yaw_ned: float | None = None  # rad
    roll: float | None = None  # rad
    pitch: float | None = None  # rad
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None  # AMSL
    relative_alt_m: float | None = None  # above home
    ekf_origin: GeoPoint | None = None
    home: GeoPoint | None = None
    flight_mode: str = "UNKNOWN"  # MAVSDK FlightMode member name: "OFFBOARD", "HOLD", "POSCTL", ...
    armed: bool = False
    in_air: bool = False
    landed_state: str = "UNKNOWN"  # MAVSDK LandedState name: ON_GROUND, IN_AIR, TAKING_OFF, LANDING
    gps_fix_type: int = 0  # MAVSDK FixType value: 0 no GPS ... 3 3D, 5 RTK float, 6 RTK fixed
    satellites: int = 0
    battery_fraction: float | None = None  # 0..1
    health: Health = field(default_factory=Health)
    status_text: str | None = None  # the autopilot's last STATUSTEXT

    @property
    def position_age(self) -> float | None:
        """Seconds since the last local-position update (None before the first)."""
        return None if self.position_time is None else self.time - self.position_time

    @property
    def battery_percent(self) -> float | None:
        return None if self.battery_fraction is None else 100.0 * self.battery_fraction


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


_mavsdk_log_routed = False


def route_mavsdk_log() -> None:
    """Send MAVSDK's own log lines to Python logging (logger "mavsdk") instead of stdout. Process-wide."""
    global _mavsdk_log_routed
    if _mavsdk_log_routed:
        return
    import mavsdk

    mlog = logging.getLogger("mavsdk")
    levels = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}

    def handler(level, message, file, line) -> bool:
        mlog.log(levels.get(int(level), logging.INFO), "%s", message)
        return True

    mavsdk.log_subscribe(handler)
    _mavsdk_log_routed = True


class Vehicle:
    """One autopilot through MAVSDK. Async context manager; `connect()` inside it.

    setpoint_watchdog_s: if set, a watchdog THREAD (independent of the asyncio loop) ends offboard with
    `offboard.stop()` (-> HOLD) when no `set_setpoint()` call came for that long while we are in
    OFFBOARD. Without it, a hung runner leaves MAVSDK re-sending its last setpoint at 20 Hz forever,
    and PX4's offboard-loss failsafe never triggers (it only sees the stream, which is alive). It acts
    only while the flight mode is OFFBOARD, so it never overrides a pilot who has taken over.
    """

    def __init__(self, url: str, *, component_type: str = "GROUND_STATION",
                 setpoint_watchdog_s: float | None = None):
        from mission.config import check_autopilot_url  # one validator for autopilot URLs

        if setpoint_watchdog_s is not None and not (math.isfinite(setpoint_watchdog_s) and setpoint_watchdog_s > 0):
            raise ValueError(f"setpoint_watchdog_s must be > 0 s or None, got {setpoint_watchdog_s}")
        self.url = check_autopilot_url(url, "autopilot_url")
        self._watchdog_s = setpoint_watchdog_s
        self._watchdog: threading.Thread | None = None
        self._watchdog_stop = threading.Event()
        self._last_setpoint_call = 0.0
        #: set by the watchdog thread when it ended offboard (s of time.monotonic()), for the runner to see
        self.watchdog_tripped_at: float | None = None
        self._component_type = component_type
        self._sdk = None
        self._system = None
        self._tel = self._act = self._off = None
        self._tasks: list[asyncio.Task] = []
        self._v: dict[str, Any] = {}
        self._connected = False
        self._offboard_started = False
        #: MAVSDK's blocking calls (commands, setpoints) run in this pool, not the loop's default
        #: executor: close() waits for the ones in flight before destroying MAVSDK (a call still in
        #: flight when Mavsdk is destroyed never returns, and the process could not exit: issue 4)
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._inflight: set[concurrent.futures.Future] = set()

    # -- lifecycle --------------------------------------------------------------------------------
    async def __aenter__(self) -> "Vehicle":
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        route_mavsdk_log()
        ctype = getattr(ComponentType, self._component_type)
        self._sdk = Mavsdk(Configuration.create_with_component_type(ctype))
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=4, thread_name_prefix="mavsdk-call")
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop the watchdog, cancel the subscriptions, destroy the plugins, then MAVSDK (in that order)."""
        self._watchdog_stop.set()
        if self._watchdog is not None:
            # polled, not joined in the default executor: MAVSDK's blocking calls (a command waiting for
            # an ack the autopilot will never send) can hold every executor thread at stop (issue 4)
            deadline = time.monotonic() + 2.0
            while self._watchdog.is_alive() and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            if self._watchdog.is_alive():
                log.error("%s: the setpoint watchdog thread did not end within 2 s", self.url)
            self._watchdog = None
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        # calls still in flight (a HOLD whose ack never comes) end with MAVSDK's own command timeout
        deadline = time.monotonic() + CLOSE_CALLS_TIMEOUT_S
        while any(not f.done() for f in self._inflight) and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        if any(not f.done() for f in self._inflight):
            log.error("%s: MAVSDK calls still in flight after %.0f s at close", self.url, CLOSE_CALLS_TIMEOUT_S)
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        for p in (self._tel, self._act, self._off):
            if p is not None:
                p.destroy()
        self._tel = self._act = self._off = None
        self._system = None
        if self._sdk is not None:
            self._sdk.destroy()
            self._sdk = None

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Listen/connect on the URL and wait for the autopilot's first heartbeat (VehicleError on timeout)."""
        from mavsdk.asyncio import MavsdkConnectionError
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        if self._sdk is None:
            raise VehicleError(self.url, "connect", "use 'async with Vehicle(url)' first")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        deadline = time.monotonic() + timeout_s
        try:
            await self._sdk.add_any_connection(self.url)
        except MavsdkConnectionError as exc:
            raise VehicleError(self.url, "cannot open the connection", str(exc)) from None
        system = await self._sdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise VehicleError(self.url, "connect", f"no autopilot heartbeat within {timeout_s:g} s")
        self._system = system
        self._connected = await system.is_connected()
        self._tel, self._act, self._off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        self._start_subscriptions()
        if self._watchdog_s is not None and self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch_setpoints, name=f"setpoint-watchdog {self.url}",
                                              daemon=True)
            self._watchdog.start()
        # the flight mode comes with the first heartbeat after discovery
        await self.wait_for(lambda s: s.flight_mode != "UNKNOWN", max(0.1, deadline - time.monotonic()),
                            "the first flight mode")

    def _watch_setpoints(self) -> None:
        """Watchdog thread: sync MAVSDK calls only (the asyncio loop may be the thing that hung)."""
        from mavsdk.plugins.offboard import OffboardError
        from mavsdk.plugins.telemetry import FlightMode

        tel, off = self._tel._plugin, self._off._plugin  # the sync plugins under the async wrappers
        period = min(0.1, self._watchdog_s / 4)
        while not self._watchdog_stop.wait(period):
            if not self._offboard_started:
                continue
            silent = time.monotonic() - self._last_setpoint_call
            if silent <= self._watchdog_s:
                continue
            self._offboard_started = False
            if tel.flight_mode() != FlightMode.OFFBOARD:
                continue  # somebody else (the pilot, a failsafe) flies it: leave it alone
            log.error("%s: no setpoint from the runner for %.2f s: ending offboard (HOLD)", self.url, silent)
            self.watchdog_tripped_at = time.monotonic()
            try:
                off.stop()
            except OffboardError as exc:
                log.error("%s: watchdog could not end offboard: %s", self.url, exc.result.name)

    # -- telemetry --------------------------------------------------------------------------------
    def _start_subscriptions(self) -> None:
        tel = self._tel
        now = time.monotonic

        def store(key: str, convert: Callable[[Any], Any] = lambda x: x, stamp: bool = False):
            def f(x):
                self._v[key] = convert(x)
                if stamp:
                    self._v[key + "_time"] = now()
            return f

        subs = [
            (tel.subscribe_position_velocity_ned, store("pv", stamp=True)),
            (tel.subscribe_position, store("position")),
            (tel.subscribe_attitude_euler, store("attitude")),
            (tel.subscribe_flight_mode, store("flight_mode", lambda m: m.name)),
            (tel.subscribe_armed, store("armed", bool)),
            (tel.subscribe_in_air, store("in_air", bool)),
            (tel.subscribe_landed_state, store("landed_state", lambda s: s.name)),
            (tel.subscribe_gps_info, store("gps")),
            (tel.subscribe_battery, store("battery")),
            (tel.subscribe_health, store("health")),
            (tel.subscribe_home, store("home")),
            (tel.subscribe_status_text, store("status_text", lambda s: s.text)),
            (self._system.is_connected_state, self._on_connected),
        ]
        for subscribe, handler in subs:
            self._tasks.append(asyncio.create_task(self._consume(subscribe, handler), name=f"mavsdk:{subscribe.__name__}"))
        self._tasks.append(asyncio.create_task(self._fetch_origin(), name="mavsdk:gps_global_origin"))

    def _on_connected(self, connected: bool) -> None:
        if connected != self._connected:
            log.warning("%s: autopilot %s", self.url, "connected" if connected else "DISCONNECTED")
        self._connected = bool(connected)

    @staticmethod
    async def _consume(subscribe, handler) -> None:
        try:
            async for value in subscribe():
                handler(value)
        except asyncio.CancelledError:
            raise
        except Exception:  # a broken subscription must be visible, never silent
            log.exception("MAVSDK subscription %s failed", getattr(subscribe, "__name__", subscribe))

    async def _fetch_origin(self) -> None:
        """GPS_GLOBAL_ORIGIN, requested until the autopilot has one (PX4 sets it with the first GPS fix)."""
        from mavsdk.asyncio.plugins.telemetry import TelemetryError

        while True:
            try:
                o = await self._blocking(self._tel._plugin.get_gps_global_origin)
                if all(map(math.isfinite, (o.latitude_deg, o.longitude_deg, o.altitude_m))):
                    self._v["ekf_origin"] = GeoPoint(o.latitude_deg, o.longitude_deg, o.altitude_m)
                    log.info("%s: EKF origin %s", self.url, self._v["ekf_origin"])
                    return
            except TelemetryError as exc:
                log.debug("%s: no EKF origin yet: %s", self.url, exc)
            await asyncio.sleep(1.0)

    def state(self) -> VehicleState:
        """The latest telemetry, as a snapshot (no I/O)."""
        v = self._v
        kw: dict[str, Any] = {}
        pv = v.get("pv")
        if pv is not None:
            kw["position_ned"] = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            kw["velocity_ned"] = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])
            kw["position_time"] = v["pv_time"]
        att = v.get("attitude")
        if att is not None:
            kw["yaw_ned"] = _rad(att.yaw_deg)
            kw["roll"] = _rad(att.roll_deg)
            kw["pitch"] = _rad(att.pitch_deg)
        pos = v.get("position")
        if pos is not None and math.isfinite(pos.latitude_deg):
            kw.update(lat_deg=pos.latitude_deg, lon_deg=pos.longitude_deg, alt_m=_finite(pos.absolute_altitude_m),
                      relative_alt_m=_finite(pos.relative_altitude_m))
        home = v.get("home")
        if home is not None and math.isfinite(home.latitude_deg):
            try:
                kw["home"] = GeoPoint(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
            except ValueError:
                pass
        gps = v.get("gps")
        if gps is not None:
            kw.update(gps_fix_type=int(gps.fix_type), satellites=int(gps.num_satellites))
        bat = v.get("battery")
        if bat is not None and _finite(bat.remaining_percent) is not None:
            kw["battery_fraction"] = min(max(bat.remaining_percent / 100.0, 0.0), 1.0)
        h = v.get("health")
        if h is not None:
            kw["health"] = Health(h.is_gyrometer_calibration_ok, h.is_accelerometer_calibration_ok,
                                  h.is_magnetometer_calibration_ok, h.is_local_position_ok, h.is_global_position_ok,
                                  h.is_home_position_ok, h.is_armable)
        for key in ("flight_mode", "armed", "in_air", "landed_state", "ekf_origin", "status_text"):
            if key in v:
                kw[key] = v[key]
        return VehicleState(time=time.monotonic(), connected=self._connected, **kw)

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float,
                       what: str = "the condition") -> VehicleState:
        """Poll `state()` (every 20 ms) until predicate(state); VehicleError naming `what` on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.state()
            if predicate(s):
                return s
            if time.monotonic() >= deadline:
                raise VehicleError(self.url, "timeout", f"no {what} within {timeout_s:g} s")
            await asyncio.sleep(0.02)

    # -- commands ---------------------------------------------------------------------------------
    def _require(self):
        if self._system is None or self._pool is None:
            raise VehicleError(self.url, "not connected", "call connect() first")

    async def _blocking(self, fn: Callable[[], Any]) -> Any:
        """fn() (a blocking MAVSDK call) in this vehicle's pool; tracked until it returns, even when
        the awaiting task is cancelled (close() waits for it)."""
        cf = self._pool.submit(fn)
        self._inflight.add(cf)
        cf.add_done_callback(self._inflight.discard)
        return await asyncio.wrap_future(cf)

    async def set_setpoint(self, position_ned, velocity_ned, yaw_ned_rad: float) -> None:
        """Position (m) + velocity feed-forward (m/s), local NED, and yaw (rad, NED). Starts MAVSDK's
        20 Hz stream of this setpoint (PX4 flies it only in OFFBOARD)."""
        from mavsdk.asyncio.plugins.offboard import OffboardError, PositionNedYaw, VelocityNedYaw

        self._require()
        p = np.asarray(position_ned, dtype=float).reshape(3)
        vel = np.asarray(velocity_ned, dtype=float).reshape(3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(vel)) and math.isfinite(yaw_ned_rad)):
            raise ValueError(f"setpoint must be finite: position {p}, velocity {vel}, yaw {yaw_ned_rad}")
        yaw_deg = math.degrees(yaw_ned_rad)
        self._last_setpoint_call = time.monotonic()
        try:
            pos, velo = PositionNedYaw(*p.tolist(), yaw_deg), VelocityNedYaw(*vel.tolist(), yaw_deg)
            await self._blocking(lambda: self._off._plugin.set_position_velocity_ned(pos, velo))
        except OffboardError as exc:
            raise VehicleError(self.url, "set setpoint", exc.result.name) from None

    async def start_offboard(self) -> None:
        """Switch to OFFBOARD (needs a setpoint first: `set_setpoint`)."""
        from mavsdk.asyncio.plugins.offboard import OffboardError

        self._require()
        try:
            await self._blocking(self._off._plugin.start)
        except OffboardError as exc:
            raise VehicleError(self.url, "start offboard", exc.result.name) from None
        self._offboard_started = True

    async def hold(self) -> None:
        """Command HOLD. If we started offboard, through `offboard.stop()`, which also ends MAVSDK's
        setpoint stream (so a later switch to OFFBOARD, e.g. by the pilot, cannot fly a stale setpoint)."""
        from mavsdk.asyncio.plugins.action import ActionError
        from mavsdk.asyncio.plugins.offboard import OffboardError

        self._require()
        try:
            if self._offboard_started:
                self._offboard_started = False
                await self._blocking(self._off._plugin.stop)
            else:
                await self._blocking(self._act._plugin.hold)
        except OffboardError as exc:
            raise VehicleError(self.url, "hold", exc.result.name) from None
        except ActionError as exc:
            raise VehicleError(self.url, "hold", exc.result.name) from None

    async def _action(self, what: str, call) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        self._require()
        try:
            await self._blocking(call)
        except ActionError as exc:
            raise VehicleError(self.url, what, exc.result.name) from None

    async def arm(self) -> None:
        await self._action("arm", self._act._plugin.arm)

    async def disarm(self) -> None:
        await self._action("disarm", self._act._plugin.disarm)

    async def land(self) -> None:
        self._offboard_started = False
        await self._action("land", self._act._plugin.land)

    async def takeoff(self, altitude_m: float) -> None:
        """Take off to altitude_m above home (sets PX4's MIS_TAKEOFF_ALT, then MAV_CMD_NAV_TAKEOFF)."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m}")
        await self._action("set takeoff altitude", lambda: self._act._plugin.set_takeoff_altitude(float(altitude_m)))
        await self._action("takeoff", self._act._plugin.takeoff)


def _rad(deg: float) -> float | None:
    return None if deg is None or not math.isfinite(deg) else math.radians(deg)


__all__ = ["Vehicle", "VehicleState", "VehicleError", "Health", "route_mavsdk_log"]
