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

**The setpoint stream ends for good when the vehicle leaves OFFBOARD** (issue 13). MAVSDK (C++
`OffboardImpl`, mavlink/MAVSDK src/mavsdk/plugins/offboard/offboard_impl.cpp) re-sends the last
setpoint every 50 ms from its own thread; it stops only (a) on `stop()`, which commands HOLD, or (b)
in `process_heartbeat` when a heartbeat shows a mode other than OFFBOARD — but that check ignores every
heartbeat for 3 s after `start()` ("we might still be getting heartbeats from earlier"), and any later
`set_position_*` call restarts the stream. So a pilot's RC switch in the first 3 s of offboard, or one
setpoint call from a runner that had not yet seen the switch, kept a stale setpoint (with its velocity
feed-forward) flowing for 3–4 s. Here the stream is closed without any mode command by destroying the
Offboard plugin (its `deinit` stops the stream) and creating a fresh one, as soon as the flight-mode
telemetry shows the vehicle left OFFBOARD after we had it there, and `set_setpoint` refuses from then
on (`reopen_stream()` for a new run). A heartbeat carries the mode, so at most one setpoint already in
MAVSDK's hands can follow the switch.

**Commands with a lifetime** (issue 13): a mode or arming command may carry the `CommandBasis` it was
decided on (the flight mode, armed state and telemetry time it saw, and when). Right before MAVSDK is
called (in the call's own pool thread, after any wait for the pool), the basis is checked against the
telemetry now (`command_stale`): a decision older than its lifetime, telemetry that is stale now or was
stale then, or a mode / arming state that changed since, drops the command (`CommandDropped`) instead
of sending it late. MAVSDK's own retries of a command already sent (about 3 × 0.5 s) cannot be
cancelled: that bounds how late an accepted command can arrive.

**Stream rates** (issue 13): PX4 sets its stream rates by the MAVLink instance's mode; on a "Normal"
link (TELEM1's default) LOCAL_POSITION_NED comes at 1 Hz (PX4 src/modules/mavlink/mavlink_main.cpp,
`configure_streams_to_default`, MAVLINK_MODE_NORMAL). `connect()` asks for the rates in
`STREAM_RATES` with MAVSDK's `set_rate_*` calls (MAV_CMD_SET_MESSAGE_INTERVAL) and the state reports
the rates that actually arrive; `VehicleState.stream_problems` names each stream below its minimum.
"""
from __future__ import annotations

import asyncio
import collections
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


@dataclass(frozen=True)
class StreamRate:
    """A telemetry stream the runner needs: MAVSDK's set_rate_* name, the MAVLink message behind it,
    the rate asked for and the least rate (Hz) the runner can fly with."""

    key: str            # the VehicleState field group it feeds (also the `stream_rates` key)
    setter: str         # TelemetryAsync / Telemetry method
    message: str        # MAVLink message PX4 streams for it
    request_hz: float
    min_hz: float


#: What connect() asks for. LOCAL_POSITION_NED drives every tick's telemetry age and tracking check
#: (limits.telemetry_timeout); the others are status. Minima leave room for a loaded companion computer.
STREAM_RATES: tuple[StreamRate, ...] = (
    StreamRate("pv", "set_rate_position_velocity_ned", "LOCAL_POSITION_NED", 30.0, 15.0),
    StreamRate("attitude", "set_rate_attitude_euler", "ATTITUDE", 30.0, 10.0),
    StreamRate("position", "set_rate_position", "GLOBAL_POSITION_INT", 10.0, 2.0),
    StreamRate("landed_state", "set_rate_landed_state", "EXTENDED_SYS_STATE", 5.0, 1.0),
    StreamRate("health", "set_rate_health", "SYS_STATUS", 2.0, 0.5),
    StreamRate("gps", "set_rate_gps_info", "GPS_RAW_INT", 2.0, 0.5),
    StreamRate("battery", "set_rate_battery", "BATTERY_STATUS", 1.0, 0.3),
)
#: arrival rates are measured over this window (s); none is judged before a window has passed
RATE_WINDOW_S = 2.0
#: a mode/arming command decided longer ago than this (s), or on telemetry older than this, is dropped
COMMAND_LIFETIME_S = 0.5
#: the flight mode is known only from a heartbeat (PX4: 1 Hz) younger than this (s) that came after
#: the last gap in the position stream: after a link loss the position returns before the first
#: heartbeat, and until then the mode on record is the one from before the loss
HEARTBEAT_FRESH_S = 1.5
#: a pause of the position stream longer than this (s) is a gap (the mode must be heard again)
TELEMETRY_GAP_S = 0.5
#: status texts kept (with their time) for failsafe naming and refusal reasons
STATUS_TEXTS_KEPT = 50
#: a STATUSTEXT naming a failsafe counts for the mode change it explains this long (s)
FAILSAFE_TEXT_WINDOW_S = 5.0


@dataclass(frozen=True)
class CommandBasis:
    """The telemetry a mode or arming command was decided on (see the module docstring).

    flight_mode / armed: what the decision saw (None = not part of the decision);
    decided_at, telemetry_time: time.monotonic() (s) of the decision and of the position update it saw;
    lifetime_s: how long (s) the decision stays good, and how old its telemetry may be."""

    flight_mode: str | None
    armed: bool | None
    decided_at: float
    telemetry_time: float | None
    lifetime_s: float = COMMAND_LIFETIME_S

    @classmethod
    def of(cls, state: "VehicleState", lifetime_s: float = COMMAND_LIFETIME_S) -> "CommandBasis":
        """The basis of a decision taken now on `state`."""
        return cls(state.flight_mode, state.armed, state.time, state.position_time, lifetime_s)


def command_stale(basis: CommandBasis, now: "VehicleState") -> str | None:
    """Why a command decided on `basis` must not be sent given the telemetry `now` (None: send it)."""
    life = basis.lifetime_s
    if now.time - basis.decided_at > life:
        return f"decided {now.time - basis.decided_at:.2f} s ago (lifetime {life:g} s)"
    if basis.telemetry_time is None or basis.decided_at - basis.telemetry_time > life:
        return "decided on stale telemetry"
    if not now.connected:
        return "autopilot not connected"
    if now.position_age is None or now.position_age > life:
        return f"telemetry is {now.position_age if now.position_age is not None else math.inf:.2f} s old"
    if basis.flight_mode is not None and not now.mode_fresh:
        return "the flight mode has not been heard since the telemetry returned"
    if basis.flight_mode is not None and now.flight_mode != basis.flight_mode:
        return f"flight mode is {now.flight_mode} now, the decision saw {basis.flight_mode}"
    if basis.armed is not None and now.armed != basis.armed:
        return f"{'armed' if now.armed else 'disarmed'} now, the decision saw it {'armed' if basis.armed else 'disarmed'}"
    return None


def rate_problems(rates: dict[str, float], streams: tuple[StreamRate, ...] = STREAM_RATES) -> tuple[str, ...]:
    """One text per stream arriving below its minimum (rates: measured Hz by StreamRate.key)."""
    out = []
    for st in streams:
        hz = rates.get(st.key)
        if hz is not None and hz < st.min_hz:
            out.append(f"{st.message} arrives at {hz:.1f} Hz (needs >= {st.min_hz:g} Hz; "
                       f"{st.request_hz:g} Hz requested)")
    return tuple(out)


class VehicleError(RuntimeError):
    """An autopilot operation failed. `url` names the connection, `reason` is MAVSDK's result name."""

    def __init__(self, url: str, what: str, reason: str):
        self.url, self.what, self.reason = url, what, reason
        super().__init__(f"{url}: {what}: {reason}")


class CommandDropped(VehicleError):
    """A command was not sent: the telemetry it was decided on is stale or has changed."""


class StreamClosed(VehicleError):
    """The setpoint stream was closed (the vehicle left OFFBOARD, or hold/release): nothing was sent."""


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
    mode_time: float | None = None  # time.monotonic() of the last flight-mode change seen
    heartbeat_time: float | None = None  # time.monotonic() of the last heartbeat (flight-mode report)
    gap_end: float | None = None  # time.monotonic() the position stream resumed after its last gap
    stream_rates: dict = field(default_factory=dict)  # measured Hz by StreamRate.key (after RATE_WINDOW_S)
    stream_problems: tuple = ()  # rate_problems(stream_rates): streams below what the runner needs
    stream_closed: str | None = None  # why the setpoint stream is closed (None: open)
    failsafe_text: str | None = None  # the latest STATUSTEXT naming a failsafe, within FAILSAFE_TEXT_WINDOW_S

    @property
    def position_age(self) -> float | None:
        """Seconds since the last local-position update (None before the first)."""
        return None if self.position_time is None else self.time - self.position_time

    @property
    def mode_fresh(self) -> bool:
        """The flight mode on record was reported by a recent heartbeat heard after the last telemetry gap."""
        hb = self.heartbeat_time
        return (hb is not None and self.time - hb <= HEARTBEAT_FRESH_S
                and (self.gap_end is None or hb >= self.gap_end))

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
        #: serialises every call into the Offboard plugin with its replacement (close_stream)
        self._off_lock = threading.Lock()
        self._stream_closed: str | None = None   # why the setpoint stream is closed for good
        self._offboard_seen = False              # the vehicle was in OFFBOARD since the stream opened
        self._arrivals: dict[str, collections.deque] = {st.key: collections.deque(maxlen=400) for st in STREAM_RATES}
        self._rates_since: float | None = None   # when the rate requests were sent
        self.rate_requests: dict[str, str] = {}  # StreamRate.key -> MAVSDK's answer to the request
        self._status_texts: collections.deque = collections.deque(maxlen=STATUS_TEXTS_KEPT)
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
        self._tasks.append(asyncio.create_task(self._request_rates(), name="mavsdk:set_rates"))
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

        tel = self._tel._plugin  # the sync plugin under the async wrapper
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
                with self._off_lock:
                    self._stream_closed = self._stream_closed or "the setpoint watchdog ended offboard"
                    self._off._plugin.stop()
            except OffboardError as exc:
                log.error("%s: watchdog could not end offboard: %s", self.url, exc.result.name)

    # -- telemetry --------------------------------------------------------------------------------
    def _start_subscriptions(self) -> None:
        tel = self._tel
        now = time.monotonic

        arrivals = self._arrivals

        def store(key: str, convert: Callable[[Any], Any] = lambda x: x, stamp: bool = False):
            counted = arrivals.get(key)

            def f(x):
                self._v[key] = convert(x)
                t = now()
                if stamp:
                    last = self._v.get(key + "_time")
                    if last is not None and t - last > TELEMETRY_GAP_S:
                        self._v["gap_end"] = t
                    self._v[key + "_time"] = t
                if counted is not None:
                    counted.append(t)
            return f

        subs = [
            (tel.subscribe_position_velocity_ned, store("pv", stamp=True)),
            (tel.subscribe_position, store("position")),
            (tel.subscribe_attitude_euler, store("attitude")),
            (tel.subscribe_flight_mode, self._on_flight_mode),
            (tel.subscribe_armed, store("armed", bool)),
            (tel.subscribe_in_air, store("in_air", bool)),
            (tel.subscribe_landed_state, store("landed_state", lambda s: s.name)),
            (tel.subscribe_gps_info, store("gps")),
            (tel.subscribe_battery, store("battery")),
            (tel.subscribe_health, store("health")),
            (tel.subscribe_home, store("home")),
            (tel.subscribe_status_text, self._on_status_text),
            (self._system.is_connected_state, self._on_connected),
        ]
        for subscribe, handler in subs:
            self._tasks.append(asyncio.create_task(self._consume(subscribe, handler), name=f"mavsdk:{subscribe.__name__}"))
        self._tasks.append(asyncio.create_task(self._fetch_origin(), name="mavsdk:gps_global_origin"))

    def _on_flight_mode(self, mode) -> None:
        name = mode.name
        t = time.monotonic()
        self._v["heartbeat_time"] = t  # MAVSDK reports the flight mode on every heartbeat
        if name != self._v.get("flight_mode"):
            self._v["mode_time"] = t
        self._v["flight_mode"] = name
        if name == "OFFBOARD":
            self._offboard_seen = self._stream_closed is None
        elif self._offboard_seen and self._stream_closed is None:
            self._offboard_seen = False
            log.warning("%s: the vehicle left OFFBOARD (%s): setpoint stream closed", self.url, name)
            self._close_stream_soon(f"the vehicle left OFFBOARD ({name})")

    def _on_status_text(self, st) -> None:
        self._v["status_text"] = st.text
        self._status_texts.append((time.monotonic(), st.text))

    def status_texts_since(self, t: float) -> list[str]:
        """The autopilot's STATUSTEXTs received since time.monotonic() `t`, oldest first."""
        return [text for when, text in self._status_texts if when >= t]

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

    async def _request_rates(self) -> None:
        """Ask for STREAM_RATES (MAV_CMD_SET_MESSAGE_INTERVAL through MAVSDK), once each; the answers
        are kept in `rate_requests` and what arrives is measured in `state().stream_rates`."""
        from mavsdk.asyncio.plugins.telemetry import TelemetryError

        for st in STREAM_RATES:
            setter = getattr(self._tel._plugin, st.setter)
            try:
                await self._blocking(lambda: setter(st.request_hz))
                self.rate_requests[st.key] = "SUCCESS"
            except TelemetryError as exc:
                self.rate_requests[st.key] = exc.result.name
                log.warning("%s: %s at %g Hz refused: %s", self.url, st.message, st.request_hz, exc.result.name)
        self._rates_since = time.monotonic()

    def _measured_rates(self, now: float) -> dict[str, float]:
        """Arrivals per second over the last RATE_WINDOW_S, once that long has passed since the requests."""
        if self._rates_since is None or now - self._rates_since < RATE_WINDOW_S:
            return {}
        lo = now - RATE_WINDOW_S
        return {key: sum(1 for t in q if t >= lo) / RATE_WINDOW_S for key, q in self._arrivals.items()}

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
        for key in ("flight_mode", "armed", "in_air", "landed_state", "ekf_origin", "status_text", "mode_time",
                    "heartbeat_time", "gap_end"):
            if key in v:
                kw[key] = v[key]
        t = time.monotonic()
        rates = self._measured_rates(t)
        failsafe = next((text for when, text in reversed(self._status_texts)
                         if t - when <= FAILSAFE_TEXT_WINDOW_S and "failsafe" in text.lower()), None)
        return VehicleState(time=t, connected=self._connected, stream_rates=rates, stream_problems=rate_problems(rates),
                            stream_closed=self._stream_closed, failsafe_text=failsafe, **kw)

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

    def _check_basis(self, what: str, basis: CommandBasis | None) -> None:
        """Raise CommandDropped if a command decided on `basis` must not go out now (see command_stale)."""
        if basis is None:
            return
        why = command_stale(basis, self.state())
        if why is not None:
            log.warning("%s: %s dropped, not sent: %s", self.url, what, why)
            raise CommandDropped(self.url, what, f"dropped: {why}")

    def _replace_offboard_locked(self) -> None:
        """End MAVSDK's setpoint stream WITHOUT a mode command: destroy the Offboard plugin (its deinit
        stops the re-sending) and make a fresh one. Call with `_off_lock` held."""
        from mavsdk.asyncio.plugins.offboard import OffboardAsync

        if self._off is None or self._system is None:
            return
        self._off.destroy()
        self._off = OffboardAsync(self._system)

    def _close_stream_soon(self, reason: str) -> None:
        """Close the stream now for every later call; replace the plugin in a short thread of its own
        (the pool may be busy with a command waiting for its ack, and the loop must not wait)."""
        self._stream_closed = self._stream_closed or reason

        def replace():
            with self._off_lock:
                self._replace_offboard_locked()

        threading.Thread(target=replace, name=f"close-stream {self.url}", daemon=True).start()

    @property
    def stream_closed(self) -> str | None:
        """Why the setpoint stream is closed (None while open)."""
        return self._stream_closed

    def reopen_stream(self) -> None:
        """Allow setpoints again after the stream was closed (a new run on the same connection)."""
        self._stream_closed = None
        self._offboard_seen = False
        self._offboard_started = False

    async def release(self, reason: str = "released") -> None:
        """Stop streaming setpoints, with no mode change (the pilot or PX4's failsafe has the vehicle)."""
        self._require()
        self._stream_closed = self._stream_closed or reason
        self._offboard_started = False

        def replace():
            with self._off_lock:
                self._replace_offboard_locked()

        await self._blocking(replace)

    async def set_setpoint(self, position_ned, velocity_ned, yaw_ned_rad: float, acceleration_ned=None) -> None:
        """Position (m) + velocity (m/s) and acceleration (m/s², default 0) feed-forward, local NED, and
        yaw (rad, NED). Starts MAVSDK's 20 Hz stream of this setpoint (PX4 flies it only in OFFBOARD).
        StreamClosed once the stream was closed (the vehicle left OFFBOARD, hold, release)."""
        from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardError, PositionNedYaw, VelocityNedYaw

        self._require()
        p = np.asarray(position_ned, dtype=float).reshape(3)
        vel = np.asarray(velocity_ned, dtype=float).reshape(3)
        acc = np.zeros(3) if acceleration_ned is None else np.asarray(acceleration_ned, dtype=float).reshape(3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(acc))
                and math.isfinite(yaw_ned_rad)):
            raise ValueError(f"setpoint must be finite: position {p}, velocity {vel}, acceleration {acc}, "
                             f"yaw {yaw_ned_rad}")
        if self._stream_closed is not None:
            raise StreamClosed(self.url, "set setpoint", f"stream closed: {self._stream_closed}")
        yaw_deg = math.degrees(yaw_ned_rad)
        self._last_setpoint_call = time.monotonic()
        pos, velo = PositionNedYaw(*p.tolist(), yaw_deg), VelocityNedYaw(*vel.tolist(), yaw_deg)
        accel = AccelerationNed(*acc.tolist())

        def send():
            with self._off_lock:
                if self._stream_closed is not None:  # closed while this call waited for the pool
                    raise StreamClosed(self.url, "set setpoint", f"stream closed: {self._stream_closed}")
                self._off._plugin.set_position_velocity_acceleration_ned(pos, velo, accel)

        try:
            await self._blocking(send)
        except OffboardError as exc:
            raise VehicleError(self.url, "set setpoint", exc.result.name) from None

    async def start_offboard(self, basis: CommandBasis | None = None) -> None:
        """Switch to OFFBOARD (needs a setpoint first: `set_setpoint`; PX4 also wants the stream for
        more than a second). `basis`: drop the request if the telemetry it was decided on is stale."""
        from mavsdk.asyncio.plugins.offboard import OffboardError

        self._require()

        def start():
            self._check_basis("start offboard", basis)
            with self._off_lock:
                if self._stream_closed is not None:
                    raise StreamClosed(self.url, "start offboard", f"stream closed: {self._stream_closed}")
                self._off._plugin.start()

        try:
            await self._blocking(start)
        except OffboardError as exc:
            raise VehicleError(self.url, "start offboard", exc.result.name) from None
        self._offboard_started = True

    async def hold(self, basis: CommandBasis | None = None) -> None:
        """Command HOLD and end the setpoint stream for good (a later switch to OFFBOARD, e.g. by the
        pilot, cannot fly a stale setpoint). If we started offboard, through `offboard.stop()`.
        `basis`: dropped (CommandDropped) if the telemetry it was decided on is stale or changed."""
        from mavsdk.asyncio.plugins.action import ActionError
        from mavsdk.asyncio.plugins.offboard import OffboardError

        self._require()

        def hold():
            self._check_basis("hold", basis)
            with self._off_lock:
                self._stream_closed = self._stream_closed or "hold"
                if self._offboard_started:
                    self._offboard_started = False
                    self._off._plugin.stop()
                    return
                self._replace_offboard_locked()
            self._act._plugin.hold()

        try:
            await self._blocking(hold)
        except OffboardError as exc:
            raise VehicleError(self.url, "hold", exc.result.name) from None
        except ActionError as exc:
            raise VehicleError(self.url, "hold", exc.result.name) from None

    async def _action(self, what: str, call, basis: CommandBasis | None = None) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        self._require()

        def act():
            self._check_basis(what, basis)
            call()

        try:
            await self._blocking(act)
        except ActionError as exc:
            raise VehicleError(self.url, what, exc.result.name) from None

    async def arm(self, basis: CommandBasis | None = None) -> None:
        await self._action("arm", self._act._plugin.arm, basis)

    async def disarm(self, basis: CommandBasis | None = None) -> None:
        await self._action("disarm", self._act._plugin.disarm, basis)

    async def land(self, basis: CommandBasis | None = None) -> None:
        self._offboard_started = False
        await self._action("land", self._act._plugin.land, basis)

    async def takeoff(self, altitude_m: float, basis: CommandBasis | None = None) -> None:
        """Take off to altitude_m above home (sets PX4's MIS_TAKEOFF_ALT, then MAV_CMD_NAV_TAKEOFF)."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m}")
        await self._action("set takeoff altitude", lambda: self._act._plugin.set_takeoff_altitude(float(altitude_m)))
        await self._action("takeoff", self._act._plugin.takeoff, basis)


def _rad(deg: float) -> float | None:
    return None if deg is None or not math.isfinite(deg) else math.radians(deg)


__all__ = ["Vehicle", "VehicleState", "VehicleError", "CommandDropped", "StreamClosed", "CommandBasis", "command_stale",
           "StreamRate", "STREAM_RATES", "rate_problems", "Health", "route_mavsdk_log"]
