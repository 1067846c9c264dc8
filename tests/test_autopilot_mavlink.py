"""The mock autopilot seen through the real MAVSDK (v4 native binding) over real UDP MAVLink 2."""
import asyncio
import contextlib
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, OffboardResult, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FixType, FlightMode, LandedState, TelemetryAsync

from mission.frames import geodetic_to_ned
from mission.sim.px4 import MODES, Px4Params
from tests.fixtures.autopilot import mavsdk_system

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


class Link:
    """Real MAVSDK connected to one mock, with the three plugins the project uses."""

    def __init__(self, system):
        self.system = system
        self.tel = TelemetryAsync(system)
        self.act = ActionAsync(system)
        self.off = OffboardAsync(system)

    def close(self):
        for p in (self.tel, self.act, self.off):
            p.destroy()


@contextlib.asynccontextmanager
async def mavsdk_to(ap):
    async with mavsdk_system(ap) as system:
        link = Link(system)
        try:
            yield link
        finally:
            link.close()


#: PX4 enters OFFBOARD only after the setpoint stream has flowed for more than a second (docs v1.16)
WARMUP_S = 1.2


async def until(fn, timeout=8.0, period=0.05, what="condition"):
    """Poll async fn() until it returns a truthy value; that value, or fail after timeout."""
    deadline = time.monotonic() + timeout
    while True:
        value = await fn()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await asyncio.sleep(period)


async def first_finite(get, field, what, timeout=8.0):
    """The value of MAVSDK getter `get` once `field(value)` is finite. MAVSDK 4's telemetry getters
    return the cached last message (telemetry.py: `self._plugin.home()`), NaN until one has arrived,
    and one message type arriving says nothing about another."""
    async def finite():
        value = await get()
        return value if math.isfinite(field(value)) else None
    return await until(finite, timeout, what=what)


async def position_velocity_ned(link):
    return await first_finite(link.tel.position_velocity_ned, lambda pv: pv.position.north_m, "LOCAL_POSITION_NED")


async def wait_mode(link, mode, timeout=8.0):
    async def check():
        return await link.tel.flight_mode() == mode
    await until(check, timeout, what=f"flight mode {mode.name}")


async def test_two_vehicles_discovery_and_telemetry_agree_with_their_own_origins(mock_vehicle_factory):
    ap1 = mock_vehicle_factory(position_ned=(2.0, -3.0, 0.0))
    ap2 = mock_vehicle_factory(sysid=2, position_ned=(-1.0, 4.0, 0.0))
    ap2.gps_fix(6, satellites=22)  # RTK fixed
    assert ap1.home != ap2.home
    for ap in (ap1, ap2):
        async with mavsdk_to(ap) as link:
            assert await link.system.get_system_id() == ap.sysid
            origin = await link.tel.get_gps_global_origin()
            assert (origin.latitude_deg, origin.longitude_deg) == pytest.approx((ap.home.lat_deg, ap.home.lon_deg), abs=1e-7)
            assert origin.altitude_m == pytest.approx(ap.home.alt_m, abs=1e-3)

            pos = await first_finite(link.tel.position, lambda p: p.latitude_deg, "GLOBAL_POSITION_INT")
            pv = await position_velocity_ned(link)
            home = await first_finite(link.tel.home, lambda h: h.latitude_deg, "HOME_POSITION")
            # NED and global telemetry agree through this vehicle's origin (pymap3d reference)
            from mission.frames import GeoPoint
            geo = GeoPoint(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)
            from_global = geodetic_to_ned(geo, GeoPoint(origin.latitude_deg, origin.longitude_deg, origin.altitude_m))
            ned = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            assert from_global == pytest.approx(ned, abs=0.02)  # 1e-7 deg quantisation ~ 1 cm
            assert ned == pytest.approx(ap.true_position_ned(), abs=1e-3)
            # HOME_POSITION is where the vehicle stood at start, not the EKF origin (as on PX4)
            assert home.latitude_deg == pytest.approx(ap.home_position.lat_deg, abs=1e-7)
            assert abs(home.latitude_deg - origin.latitude_deg) > 5e-6  # 2 m north of its origin
            assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.01)

            async def healthy():
                h = await link.tel.health()
                return h.is_armable and h.is_global_position_ok and h.is_home_position_ok and h.is_gyrometer_calibration_ok
            await until(healthy, what="health ok")
            async def battery():
                b = await link.tel.battery()
                return b if math.isfinite(b.remaining_percent) else None
            assert (await until(battery, what="battery")).remaining_percent == pytest.approx(100.0, abs=1.0)
            async def gps():
                g = await link.tel.gps_info()
                return g if g.num_satellites else None
            g = await until(gps, what="gps info")
            assert g.fix_type == (FixType.RTK_FIXED if ap is ap2 else FixType.FIX_3D)
            assert await link.tel.flight_mode() == FlightMode.HOLD
            assert await link.tel.landed_state() == LandedState.ON_GROUND
            assert not await link.tel.armed()
            assert await link.system.is_connected()
            if ap is ap1:
                # every PX4 mode number decodes to the MAVSDK flight mode of the same name
                for name in MODES:
                    if name != "OFFBOARD":  # refused without setpoints; OFFBOARD is flown below
                        assert ap.rc_mode_switch(name).accepted
                        await wait_mode(link, FlightMode[name], 2.0)
                ap.rc_mode_switch("HOLD")
            # MAVSDK's set_rate_* is MAV_CMD_SET_MESSAGE_INTERVAL, honoured as PX4 does
            await link.tel.set_rate_position_velocity_ned(4.0)
            assert ap.rates_hz[32] == pytest.approx(4.0)  # LOCAL_POSITION_NED


async def test_arm_takeoff_offboard_position_velocity_and_land(mock_vehicle_factory):
    # PX4's speeds raised (MPC_TKO_SPEED, MPC_LAND_SPEED, COM_DISARM_LAND) to keep the test short
    ap = mock_vehicle_factory(px4_params=Px4Params(takeoff_speed=3.0, land_speed=2.0, disarm_after_land_s=0.3))
    async with mavsdk_to(ap) as link:
        await until(lambda: _armable(link), what="armable")
        await link.act.set_takeoff_altitude(2.0)  # PARAM_SET MIS_TAKEOFF_ALT
        await link.act.arm()
        await until(link.tel.armed, what="armed")
        await link.act.takeoff()
        await wait_mode(link, FlightMode.TAKEOFF, 3.0)
        await wait_mode(link, FlightMode.HOLD, 8.0)
        assert ap.true_position_ned()[2] == pytest.approx(-2.0, abs=0.1)
        assert await link.tel.in_air()

        with pytest.raises(OffboardError) as err:
            await link.off.start()
        assert err.value.result == OffboardResult.NO_SETPOINT_SET
        target = np.array([0.4, -0.3, -2.2])
        await link.tel.set_rate_position_velocity_ned(30.0)  # 1 Hz on PX4's Normal-mode link until asked
        await link.off.set_position_velocity_ned(PositionNedYaw(*target, 30.0), VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(WARMUP_S)
        await link.off.start()
        await wait_mode(link, FlightMode.OFFBOARD, 2.0)
        assert ap.mode == "OFFBOARD"

        async def arrived():
            pv = await link.tel.position_velocity_ned()
            p = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            return np.linalg.norm(p - target) < 0.08
        await until(arrived, 10.0, what="position setpoint reached")
        att = await link.tel.attitude_euler()
        assert att.yaw_deg == pytest.approx(30.0, abs=1.0)  # yaw went in degrees, arrived in radians
        assert ap.last_setpoint.yaw == pytest.approx(math.radians(30.0), abs=1e-6)

        # velocity setpoint (position not controlled): constant speed north
        await link.off.set_velocity_ned(VelocityNedYaw(0.8, 0.0, 0.0, 30.0))

        async def cruising():
            v = await link.tel.velocity_ned()
            return abs(v.north_m_s - 0.8) < 0.03 and abs(v.east_m_s) < 0.03
        await until(cruising, 8.0, what="velocity setpoint reached")
        assert ap.true_state().velocity[0] == pytest.approx(0.8, abs=0.03)

        await link.off.stop()
        await wait_mode(link, FlightMode.HOLD, 2.0)
        await link.act.land()
        await wait_mode(link, FlightMode.LAND, 2.0)

        async def landed_and_disarmed():
            return await link.tel.landed_state() == LandedState.ON_GROUND and not await link.tel.armed()
        await until(landed_and_disarmed, 15.0, what="landed and disarmed")


async def _armable(link):
    return (await link.tel.health()).is_armable


async def test_faults_seen_as_with_px4(mock_vehicle_factory):
    ap = mock_vehicle_factory(px4_params=Px4Params(offboard_loss_timeout_s=0.5))
    async with mavsdk_to(ap) as link:
        await link.tel.set_rate_position_velocity_ned(30.0)  # 1 Hz on PX4's Normal-mode link until asked
        await until(lambda: _armable(link), what="armable")
        # command denial injected; then PX4's own pre-arm refusal
        ap.deny_commands(400, count=1)
        with pytest.raises(ActionError) as err:
            await link.act.arm()
        assert err.value.result == ActionResult.COMMAND_DENIED
        assert not ap.armed
        ap.pilot_takeoff(1.5)
        await wait_mode(link, FlightMode.POSCTL, 2.0)
        await until(lambda: _true_alt_above(ap, 1.4), what="pilot takeoff")

        # offboard, then the pilot flips to POSCTL: MAVSDK sees it at once
        await link.off.set_position_ned(PositionNedYaw(0.0, 0.0, -1.5, 0.0))
        await asyncio.sleep(WARMUP_S)
        await link.off.start()
        await wait_mode(link, FlightMode.OFFBOARD, 2.0)
        t0 = time.monotonic()
        ap.rc_mode_switch("POSCTL")
        await wait_mode(link, FlightMode.POSCTL, 1.0)
        assert time.monotonic() - t0 < 1.0
        assert ap.mode == "POSCTL"  # MAVSDK's setpoints keep coming, PX4 ignores them
        await link.off.stop()

        # offboard loss: setpoints stop arriving -> PX4's default failsafe (COM_OBL_RC_ACT = 0:
        # Position mode) after COM_OF_LOSS_T, announced as a failsafe
        await link.off.set_position_ned(PositionNedYaw(0.0, 0.0, -1.5, 0.0))
        await asyncio.sleep(WARMUP_S)
        await link.off.start()
        await wait_mode(link, FlightMode.OFFBOARD, 2.0)
        ap.link_loss(1.5, send=False, receive=True)
        await wait_mode(link, FlightMode.POSCTL, 3.0)
        assert any("failsafe" in t.lower() and "offboard" in t.lower() for t in ap.statustexts)
        await link.off.stop()

        # (total link loss -> is_connected false: tests/test_vehicle.py)

        # GPS glitch: reported position jumps, the true vehicle moves the other way
        before = await position_velocity_ned(link)
        ap.gps_glitch([3.0, 0.0, 0.0])
        async def jumped():
            pv = await link.tel.position_velocity_ned()
            return pv.position.north_m - before.position.north_m > 2.5
        await until(jumped, 2.0, what="position jump")

        # fix lost and low battery show in telemetry
        ap.gps_fix(1)
        ap.set_battery(0.12)
        async def degraded():
            g, b = await link.tel.gps_info(), await link.tel.battery()
            return g.fix_type == FixType.NO_FIX and abs(b.remaining_percent - 12.0) < 0.6
        await until(degraded, 4.0, what="fix lost and battery low")
        await wait_mode(link, FlightMode.LAND, 3.0)  # no position -> PX4 lands


async def _true_alt_above(ap, alt):
    return -ap.true_position_ned()[2] > alt



async def test_gps_noise_is_on_the_reports_only(mock_vehicle_factory):
    ap = mock_vehicle_factory(gps_noise_m=0.5, seed=3)
    async with mavsdk_to(ap) as link:
        await link.tel.set_rate_position_velocity_ned(30.0)
        ned = []
        # aclosing: the subscription ends here, before MAVSDK is destroyed
        async with contextlib.aclosing(link.tel.subscribe_position_velocity_ned()) as updates:
            async for pv in updates:
                ned.append([pv.position.north_m, pv.position.east_m, pv.position.down_m])
                if len(ned) == 40:
                    break
        ned = np.array(ned)
        assert np.std(ned - ned.mean(axis=0)) == pytest.approx(0.5, rel=0.3)
        assert np.all(ap.true_position_ned() == 0.0)  # the vehicle itself sits still on its pad
