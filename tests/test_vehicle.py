"""mission.vehicle.Vehicle (MAVSDK v4) against the mock autopilot over real UDP MAVLink."""
import asyncio
import math
import socket
import time

import numpy as np
import pytest

from mission.frames import ned_to_geodetic
from mission.sim.px4 import Px4Params
from mission.vehicle import Vehicle, VehicleError
from planner.validate import InputError

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


async def test_state_snapshot_matches_the_mock(vehicle, mock_vehicle):
    s = await vehicle.wait_for(lambda s: s.position_ned is not None and s.ekf_origin is not None
                               and s.battery_fraction is not None and s.health.all_ok and s.home is not None
                               and s.satellites > 0, 5.0, "full telemetry")
    assert s.connected and not s.armed and not s.in_air and s.landed_state == "ON_GROUND"
    assert s.flight_mode == "HOLD"
    o, h = s.ekf_origin, mock_vehicle.home
    assert (o.lat_deg, o.lon_deg) == pytest.approx((h.lat_deg, h.lon_deg), abs=1e-7)
    assert o.alt_m == pytest.approx(h.alt_m, abs=1e-3)  # MAVSDK carries it as float32
    assert s.position_ned == pytest.approx(mock_vehicle.true_position_ned(), abs=1e-3)
    geo = ned_to_geodetic(s.position_ned, s.ekf_origin)
    assert (s.lat_deg, s.lon_deg) == pytest.approx((geo.lat_deg, geo.lon_deg), abs=2e-7)
    assert s.gps_fix_type == 3 and s.battery_fraction == pytest.approx(1.0, abs=0.01)
    assert 0.0 <= s.position_age < 0.5
    assert s.yaw_ned == pytest.approx(0.0, abs=1e-3)


async def test_fly_offboard_with_feed_forward_then_hold_and_land(mock_vehicle_factory):
    ap = mock_vehicle_factory(px4_params=Px4Params(takeoff_speed=3.0, land_speed=2.0, disarm_after_land_s=0.3),
                              yaw_ned=0.3)
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
        await v.connect(10.0)
        await v.wait_for(lambda s: s.health.armable, 5.0, "armable")
        with pytest.raises(VehicleError, match="start offboard: NO_SETPOINT_SET"):
            await v.start_offboard()
        await v.arm()
        await v.takeoff(1.2)
        s = await v.wait_for(lambda s: s.flight_mode == "HOLD" and s.in_air, 8.0, "hovering after takeoff")
        assert ap.true_position_ned()[2] == pytest.approx(-1.2, abs=0.15)
        # a moving setpoint with its velocity as feed-forward: the vehicle tracks it closely
        p0 = s.position_ned.copy()
        vel = np.array([0.0, 0.6, 0.0])
        yaw = math.radians(-100.0)
        for _ in range(25):  # PX4 enters OFFBOARD only after > 1 s of setpoints
            await v.set_setpoint(p0, np.zeros(3), yaw)
            await asyncio.sleep(0.05)
        await v.start_offboard()
        await v.wait_for(lambda s: s.flight_mode == "OFFBOARD", 2.0, "OFFBOARD")
        t0 = asyncio.get_running_loop().time()
        errors = []
        while (t := asyncio.get_running_loop().time() - t0) < 3.5:
            await v.set_setpoint(p0 + vel * t, vel, yaw)
            await asyncio.sleep(0.05)
            if t > 2.0:
                errors.append(np.linalg.norm(ap.true_position_ned() - (p0 + vel * t)))
        assert max(errors) < 0.1  # without feed-forward the lag would be v/K_p ≈ 0.63 m
        assert ap.last_setpoint.velocity == pytest.approx(vel, abs=1e-6)
        assert ap.last_setpoint.yaw == pytest.approx(yaw, abs=1e-6)
        await v.wait_for(lambda s: abs(s.yaw_ned - yaw) < math.radians(2), 3.0, "yaw")
        await v.hold()
        await v.wait_for(lambda s: s.flight_mode == "HOLD", 2.0, "HOLD")
        n = ap.setpoints_received
        await asyncio.sleep(0.3)
        assert ap.setpoints_received - n <= 1  # hold() ended MAVSDK's setpoint stream
        await v.land()
        await v.wait_for(lambda s: not s.armed and s.landed_state == "ON_GROUND", 10.0, "landed")


async def test_errors_name_the_url_and_mavsdk_reason(vehicle, mock_vehicle, free_udp_port):
    mock_vehicle.deny_commands(400)
    with pytest.raises(VehicleError) as err:
        await vehicle.arm()
    assert vehicle.url in str(err.value) and err.value.reason == "COMMAND_DENIED"
    with pytest.raises(ValueError, match="finite"):
        await vehicle.set_setpoint([0, 0, np.nan], [0, 0, 0], 0.0)
    # nobody there: a timeout naming the URL
    url = f"udpin://127.0.0.1:{free_udp_port}"
    async with Vehicle(url) as lonely:
        with pytest.raises(VehicleError, match=f"{url}: connect: no autopilot heartbeat within 0.5 s"):
            await lonely.connect(0.5)
    # the port taken by someone else: MAVSDK cannot listen
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        url = f"udpin://127.0.0.1:{busy.getsockname()[1]}"
        async with Vehicle(url) as v:
            with pytest.raises(VehicleError, match=f"{url}: cannot open the connection: .*BIND_ERROR"):
                await v.connect(1.0)
    with pytest.raises(InputError, match="deprecated"):
        Vehicle("udp://:14540")


async def test_pilot_takeover_and_link_loss_show_in_state(vehicle, mock_vehicle):
    mock_vehicle.pilot_takeoff(1.0)
    await vehicle.wait_for(lambda s: s.flight_mode == "POSCTL" and s.armed, 2.0, "pilot in POSCTL")
    mock_vehicle.link_loss(3.5)
    await vehicle.wait_for(lambda s: not s.connected, 6.0, "disconnected")
    assert not await vehicle._system.is_connected()  # MAVSDK's own view agrees
    s = vehicle.state()
    assert s.position_age > 2.5  # stale telemetry is visible as such
    await vehicle.wait_for(lambda s: s.connected and s.position_age < 0.2, 6.0, "reconnected")


async def test_setpoint_watchdog_ends_offboard_when_the_runner_hangs_but_not_after_a_pilot_takeover(
        mock_vehicle_factory):
    ap = mock_vehicle_factory()
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}", setpoint_watchdog_s=0.3) as v:
        await v.connect(10.0)
        ap.pilot_takeoff(1.0)
        s = await v.wait_for(lambda s: s.in_air and s.position_ned is not None, 5.0, "in the air")
        p = s.position_ned.copy()
        for attempt in ("hang", "pilot"):
            v.reopen_stream()
            for _ in range(25):  # PX4 enters OFFBOARD only after > 1 s of setpoints
                await v.set_setpoint(p, [0.0, 0.0, 0.0], 0.0)
                await asyncio.sleep(0.05)
            await v.start_offboard()
            await v.wait_for(lambda s: s.flight_mode == "OFFBOARD", 2.0, "OFFBOARD")
            for _ in range(10):
                await v.set_setpoint(p, [0.0, 0.0, 0.0], 0.0)
                await asyncio.sleep(0.05)
            assert v.watchdog_tripped_at is None
            if attempt == "hang":
                time.sleep(1.0)  # the event loop blocked: MAVSDK alone keeps re-sending the last setpoint
                assert v.watchdog_tripped_at is not None
                await v.wait_for(lambda s: s.flight_mode == "HOLD", 2.0, "HOLD by the watchdog")
                assert ap.mode == "HOLD"
                v.watchdog_tripped_at = None
            else:
                ap.rc_mode_switch("POSCTL")
                await v.wait_for(lambda s: s.flight_mode == "POSCTL", 2.0, "POSCTL")
                await asyncio.sleep(0.8)  # no more setpoints: the watchdog must not take over from the pilot
                assert ap.mode == "POSCTL" and v.watchdog_tripped_at is None


# -- issue 13: the stream ends with OFFBOARD, commands with a lifetime, stream rates ----------------

async def _offboard_after_warmup(v, p, seconds: float = 1.2):
    """Stream setpoints for `seconds` (PX4 wants more than a second), then ask for OFFBOARD."""
    for _ in range(int(seconds / 0.05)):
        await v.set_setpoint(p, [0.0, 0.0, 0.0], 0.0)
        await asyncio.sleep(0.05)
    await v.start_offboard()
    await v.wait_for(lambda s: s.flight_mode == "OFFBOARD", 2.0, "OFFBOARD")


async def test_rc_switch_early_in_offboard_ends_mavsdks_stream_within_one_heartbeat(mock_vehicle_factory):
    """MAVSDK ignores non-OFFBOARD heartbeats for 3 s after offboard.start() (offboard_impl.cpp
    process_heartbeat) and keeps re-sending; the Vehicle closes the stream itself, measured at the
    autopilot, and refuses setpoints afterwards."""
    from mission.vehicle import StreamClosed

    ap = mock_vehicle_factory()
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
        await v.connect(10.0)
        ap.pilot_takeoff(1.0)
        s = await v.wait_for(lambda s: s.in_air and s.position_ned is not None, 5.0, "in the air")
        await _offboard_after_warmup(v, s.position_ned.copy())
        t_switch = time.monotonic()
        ap.rc_mode_switch("POSCTL")                  # 0.0 s after start(): inside MAVSDK's 3 s grace
        await v.wait_for(lambda s: s.flight_mode == "POSCTL", 1.0, "POSCTL")
        with pytest.raises(StreamClosed, match="left OFFBOARD"):
            await v.set_setpoint(s.position_ned, [0.0, 0.5, 0.0], 0.0)
        await asyncio.sleep(3.5)
        assert ap.last_setpoint_time - t_switch < 1.0   # one heartbeat period at most (measured: ms)
        assert ap.mode == "POSCTL" and v.state().stream_closed


async def test_a_hold_decided_before_a_link_loss_is_dropped_not_delivered(mock_vehicle_factory):
    from mission.vehicle import CommandBasis, CommandDropped

    ap = mock_vehicle_factory()
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
        await v.connect(10.0)
        ap.pilot_takeoff(1.0)
        s = await v.wait_for(lambda s: s.in_air and s.position_age is not None and s.position_age < 0.1,
                             5.0, "in the air")
        await _offboard_after_warmup(v, s.position_ned.copy())
        basis = CommandBasis.of(v.state())          # decided now, on fresh telemetry showing OFFBOARD
        ap.link_loss(2.0)                            # both ways
        await asyncio.sleep(0.8)
        with pytest.raises(CommandDropped, match="decided .* ago|telemetry is"):
            await v.hold(basis)
        n = len(ap.commands_received)
        await v.wait_for(lambda s: s.position_age is not None and s.position_age < 0.1, 6.0, "telemetry back")
        assert ap.mode == "POSCTL"                   # PX4's offboard-loss failsafe (COM_OBL_RC_ACT = 0)
        # the position is back before PX4's next heartbeat: the mode on record is the one before the loss
        stale_mode = v.state()
        if stale_mode.flight_mode == "OFFBOARD":
            assert not stale_mode.mode_fresh
        with pytest.raises(CommandDropped, match="not been heard|POSCTL now"):
            await v.hold(CommandBasis.of(v.state()))
        await v.wait_for(lambda s: s.mode_fresh and s.flight_mode == "POSCTL", 2.0, "the mode heard")
        with pytest.raises(CommandDropped, match="flight mode is POSCTL now"):
            await v.hold(CommandBasis(basis.flight_mode, True, time.monotonic(), time.monotonic()))
        await asyncio.sleep(1.0)
        assert [c for c in list(ap.commands_received)[n:] if c == 176] == []   # no DO_SET_MODE arrived
        assert ap.mode == "POSCTL"


async def test_stream_rates_are_asked_for_measured_and_shortfalls_named(mock_vehicle_factory):
    """A PX4 Normal-mode link streams LOCAL_POSITION_NED at 1 Hz (mavlink_main.cpp MAVLINK_MODE_NORMAL)
    until asked; the Vehicle asks (MAV_CMD_SET_MESSAGE_INTERVAL) and measures what arrives."""
    from mission.vehicle import RATE_WINDOW_S

    ap = mock_vehicle_factory()
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
        await v.connect(10.0)
        s = await v.wait_for(lambda s: "pv" in s.stream_rates, RATE_WINDOW_S + 6.0, "measured rates")
        await asyncio.sleep(RATE_WINDOW_S)
        s = v.state()
        assert s.stream_rates["pv"] == pytest.approx(30.0, rel=0.25) and s.stream_problems == ()
        assert v.rate_requests["pv"] == "SUCCESS"
    # an autopilot that refuses SET_MESSAGE_INTERVAL keeps its Normal-mode rates: named, with the rate
    ap2 = mock_vehicle_factory(sysid=2)
    ap2.deny_commands(511)
    async with Vehicle(f"udpin://127.0.0.1:{ap2.port}") as v:
        await v.connect(10.0)
        s = await v.wait_for(lambda s: s.stream_problems, RATE_WINDOW_S + 6.0, "a stream problem")
        assert v.rate_requests["pv"] != "SUCCESS"
        assert any(p.startswith("LOCAL_POSITION_NED arrives at ") and "needs >= 15 Hz" in p
                   for p in s.stream_problems), s.stream_problems
        assert s.stream_rates["pv"] <= 1.5


def test_command_stale_names_why():
    from mission.vehicle import CommandBasis, VehicleState, command_stale

    now = VehicleState(time=100.0, connected=True, position_time=99.9, flight_mode="OFFBOARD", armed=True, heartbeat_time=99.5)
    fresh = CommandBasis("OFFBOARD", True, decided_at=99.95, telemetry_time=99.9)
    assert command_stale(fresh, now) is None
    assert "ago" in command_stale(CommandBasis("OFFBOARD", True, 99.0, 98.9), now)
    assert "stale telemetry" in command_stale(CommandBasis("OFFBOARD", True, 99.95, 98.0), now)
    assert "POSCTL now" in command_stale(fresh, VehicleState(time=100.0, connected=True, position_time=99.9,
                                                             flight_mode="POSCTL", armed=True, heartbeat_time=99.5))
    assert "old" in command_stale(fresh, VehicleState(time=100.0, connected=True, position_time=98.0,
                                                      flight_mode="OFFBOARD", armed=True, heartbeat_time=99.5))
    assert "not connected" in command_stale(fresh, VehicleState(time=100.0, connected=False, position_time=99.9,
                                                                flight_mode="OFFBOARD", armed=True, heartbeat_time=99.5))
    # the position came back (gap_end) after the last heartbeat: the mode on record predates the gap
    assert "not been heard" in command_stale(fresh, VehicleState(time=100.0, connected=True, position_time=99.9,
                                                                 flight_mode="OFFBOARD", armed=True,
                                                                 heartbeat_time=99.5, gap_end=99.7))


async def test_px4s_failsafe_text_is_kept_to_name_the_mode_change(mock_vehicle_factory):
    """Setpoints stop reaching PX4 (its receive side deaf): after COM_OF_LOSS_T it takes the
    offboard-loss failsafe (Position mode by default) and says so; the state carries that text."""
    ap = mock_vehicle_factory(px4_params=Px4Params(offboard_loss_timeout_s=0.5))
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
        await v.connect(10.0)
        ap.pilot_takeoff(1.0)
        s = await v.wait_for(lambda s: s.in_air and s.position_ned is not None, 5.0, "in the air")
        await _offboard_after_warmup(v, s.position_ned.copy())
        assert v.state().failsafe_text is None
        ap.link_loss(1.5, send=False, receive=True)
        s = await v.wait_for(lambda s: s.flight_mode == "POSCTL", 3.0, "the failsafe's Position mode")
        s = await v.wait_for(lambda s: s.failsafe_text is not None, 1.0, "the failsafe's text")
        assert "failsafe" in s.failsafe_text.lower() and s.stream_closed
