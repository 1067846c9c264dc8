"""The mock autopilot serves PX4's parameters as PX4 does, read and written through MAVSDK's own param
plugin (mavsdk.asyncio.plugins.param.ParamAsync, the native binding), and the modelled ones change
how it flies.

What the tests hold it to (cited):
- PX4 src/modules/mavlink/mavlink_parameters.cpp: INT32 values travel bytewise in the float field
  (`memcpy(&msg.param_value, &param_value, ...)`), type MAVLINK_TYPE_INT32_T / FLOAT; a PARAM_SET
  whose type differs from the parameter's is ignored ("param types mismatch"); PARAM_REQUEST_LIST is
  answered with _HASH_CHECK (index -1) first; an unknown name gets PARAM_ERROR DOES_NOT_EXIST.
- MAVSDK src/mavsdk/core/mavlink_parameter_client.cpp: PX4 values are decoded bitwise;
  get_param_int accepts int8/16/32 only and get_param_float REAL32 only (else WRONG_TYPE); a set
  succeeds only when the autopilot echoes the value; _HASH_CHECK (index 65535) is ignored.
- PX4 commander_params.c: COM_OF_LOSS_T (float, 1.0 s), COM_OBL_RC_ACT (int32, 0 = Position mode,
  4 = Land mode, 5 = Hold mode).
"""
import asyncio
import contextlib
import time

import pytest
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult

from mission.sim import params as P
from mission.sim.px4 import Px4Params
from tests.fixtures.autopilot import mavsdk_system

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]


@contextlib.asynccontextmanager
async def param_plugin(ap):
    async with mavsdk_system(ap) as system:
        plugin = ParamAsync(system)
        offboard = OffboardAsync(system)
        try:
            yield plugin, offboard
        finally:
            plugin.destroy()
            offboard.destroy()


async def test_reads_px4_defaults_with_their_types(mock_vehicle_factory):
    ap = mock_vehicle_factory(sysid=2, px4_params=P.px4_default_params())
    async with param_plugin(ap) as (param, _):
        assert await param.get_param_int("COM_OBL_RC_ACT") == 0        # Position mode, not Hold
        assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        assert await param.get_param_int("COM_RC_OVERRIDE") == 1       # sticks do not end Offboard
        assert await param.get_param_int("COM_RC_IN_MODE") == 3
        assert await param.get_param_int("NAV_RCL_ACT") == 2           # Return on RC loss
        assert await param.get_param_int("MAV_SYS_ID") == 2            # this mock's sysid
        assert await param.get_param_int("SER_TEL2_BAUD") == 921600   # bytewise: a cast would not decode
        assert await param.get_param_int("MAV_1_MODE") == 2            # Onboard
        assert await param.get_param_float("RTL_RETURN_ALT") == pytest.approx(60.0)
        with pytest.raises(ParamError) as err:
            await param.get_param_float("COM_OBL_RC_ACT")               # an INT32 is not a float
        assert err.value.result == ParamResult.WRONG_TYPE


async def test_get_all_params_lists_the_table_without_the_hash(mock_vehicle_factory):
    ap = mock_vehicle_factory()
    async with param_plugin(ap) as (param, _):
        everything = await param.get_all_params()
    ints = {p.name: p.value for p in everything.int_params}
    floats = {p.name: p.value for p in everything.float_params}
    assert set(ints) | set(floats) == set(P.PX4_PARAMS)
    assert P.HASH_CHECK not in ints and P.HASH_CHECK not in floats
    assert {n for n, s in P.PX4_PARAMS.items() if s.type == P.INT32} == set(ints)
    assert ints["RC_MAP_FLTMODE"] == P.RADIO_SETUP["RC_MAP_FLTMODE"]
    assert ints["SER_TEL1_BAUD"] == 57600 and ints["MAV_1_CONFIG"] == 0


async def test_set_changes_the_value_and_the_model(mock_vehicle_factory):
    ap = mock_vehicle_factory()
    async with param_plugin(ap) as (param, _):
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        await param.set_param_float("COM_OF_LOSS_T", 0.5)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 4
    assert ap.param("COM_OBL_RC_ACT") == 4
    assert ap.px4_vehicle.params.offboard_loss_mode == "LAND"
    assert ap.px4_vehicle.params.offboard_loss_timeout_s == pytest.approx(0.5)


async def test_wrong_type_or_range_or_name_is_refused_and_nothing_changes(mock_vehicle_factory):
    ap = mock_vehicle_factory()
    before = ap.param("COM_OBL_RC_ACT")
    async with param_plugin(ap) as (param, _):
        with pytest.raises(ParamError) as wrong_type:   # REAL32 write to an INT32: PX4 ignores it
            await param.set_param_float("COM_OBL_RC_ACT", 5.0)
        with pytest.raises(ParamError) as out_of_range:  # outside 0..7: the mock echoes the kept value
            await param.set_param_int("COM_OBL_RC_ACT", 9)
        with pytest.raises(ParamError) as unknown:      # PX4 answers PARAM_ERROR DOES_NOT_EXIST
            await param.get_param_int("NO_SUCH_PARAM")
    assert wrong_type.value.result == ParamResult.TIMEOUT
    assert out_of_range.value.result == ParamResult.TIMEOUT
    assert unknown.value.result == ParamResult.DOES_NOT_EXIST
    assert ap.param("COM_OBL_RC_ACT") == before


async def test_offboard_loss_flies_the_action_the_parameters_say(mock_vehicle_factory):
    """COM_OBL_RC_ACT = 4 (Land) and COM_OF_LOSS_T = 0.5 s, set through MAVSDK: when the setpoints stop
    arriving the mock lands, after the timeout and not before."""
    ap = mock_vehicle_factory(px4_params=Px4Params(offboard_loss_mode="HOLD"))
    async with param_plugin(ap) as (param, offboard):
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        await param.set_param_float("COM_OF_LOSS_T", 0.5)
        assert ap.pilot_takeoff(2.0).accepted
        deadline = time.monotonic() + 15
        while ap.true_position_ned()[2] > -1.9:
            assert time.monotonic() < deadline, "the pilot's climb did not finish"
            await asyncio.sleep(0.1)
        p = ap.true_position_ned()
        await offboard.set_position_ned(PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), 0.0))
        await asyncio.sleep(1.5)              # PX4 wants the stream for more than 1 s before OFFBOARD
        await offboard.start()
        deadline = time.monotonic() + 5
        while ap.mode != "OFFBOARD":
            assert time.monotonic() < deadline
            await asyncio.sleep(0.05)
        ap.link_loss(3.0, send=False, receive=True)   # the setpoints stop reaching the vehicle
        lost = time.monotonic()
        while ap.mode == "OFFBOARD":
            assert time.monotonic() - lost < 3.0, "no offboard-loss failsafe"
            await asyncio.sleep(0.02)
        assert time.monotonic() - ap.last_setpoint_time >= 0.45   # not before COM_OF_LOSS_T (0.5 s)
        assert ap.mode == "LAND"
        await asyncio.sleep(3.2)              # the link is back; MAVSDK's stream must not matter now
        with contextlib.suppress(Exception):
            await offboard.stop()


def test_rc_switch_needs_a_mapped_switch_and_rc_input(mock_vehicle_factory):
    ap = mock_vehicle_factory()
    assert ap.rc_mode_switch("POSCTL").accepted
    ap.set_param("COM_RC_IN_MODE", 4)        # stick input disabled
    out = ap.rc_mode_switch("HOLD")
    assert not out.accepted and "COM_RC_IN_MODE 4" in out.reason and ap.mode == "POSCTL"
    ap.set_param("COM_RC_IN_MODE", 3)
    ap.set_param("RC_MAP_FLTMODE", 0)
    assert "RC_MAP_FLTMODE 0" in ap.rc_mode_switch("HOLD").reason
