"""The PX4 parameter table (mission/sim/params.py), pure: PX4's defaults and types, its bytewise
encoding of INT32 values, its refusal of a PARAM_SET of the wrong type, and the mapping of the
modelled parameters onto the mock's `Px4Params`. Defaults are PX4 v1.15's PARAM_DEFINE_* values
(src/modules/commander/commander_params.c, navigator/rtl_params.c, navigator/geofence_params.c,
rc_update/params.c, mavlink/module.yaml)."""
import struct

import pytest

from mission.sim import params as P
from mission.sim.px4 import Px4Params


@pytest.mark.parametrize("name, type_, default", [
    ("COM_OF_LOSS_T", P.REAL32, 1.0), ("COM_OBL_RC_ACT", P.INT32, 0), ("COM_RC_OVERRIDE", P.INT32, 1),
    ("COM_RC_IN_MODE", P.INT32, 3), ("NAV_DLL_ACT", P.INT32, 0), ("NAV_RCL_ACT", P.INT32, 2),
    ("COM_RCL_EXCEPT", P.INT32, 0), ("RC_MAP_FLTMODE", P.INT32, 0), ("RC_MAP_OFFB_SW", P.INT32, 0),
    ("MAV_SYS_ID", P.INT32, 1), ("MAV_0_CONFIG", P.INT32, 101), ("MAV_1_CONFIG", P.INT32, 0),
    ("MAV_1_MODE", P.INT32, 2), ("SER_TEL2_BAUD", P.INT32, 921600), ("GF_ACTION", P.INT32, 2),
    ("RTL_RETURN_ALT", P.REAL32, 60.0), ("EKF2_GPS_CTRL", P.INT32, 7), ("COM_FLTMODE1", P.INT32, -1),
])
def test_px4_defaults_and_types(name, type_, default):
    spec = P.PX4_PARAMS[name]
    assert (spec.type, spec.default) == (type_, default)
    assert P.ParamTable()[name] == default


def test_int32_travels_bytewise_and_real32_as_is():
    raw = P.encode(921600, P.INT32)
    assert struct.pack("<f", raw) == struct.pack("<i", 921600)   # the int's bytes, not 921600.0
    assert raw != 921600.0 and P.decode(raw, P.INT32) == 921600
    assert P.decode(P.encode(-1, P.INT32), P.INT32) == -1
    assert P.encode(0.5, P.REAL32) == 0.5
    value, mav_type = P.ParamTable().wire("COM_OBL_RC_ACT")
    assert mav_type == P.INT32 and P.decode(value, mav_type) == 0


def test_set_checks_type_range_and_the_model():
    t = P.ParamTable()
    assert t.set_from_wire("COM_OBL_RC_ACT", P.encode(5, P.INT32), P.INT32) and t["COM_OBL_RC_ACT"] == 5
    assert not t.set_from_wire("COM_OBL_RC_ACT", 3.0, P.REAL32) and t["COM_OBL_RC_ACT"] == 5  # types mismatch
    with pytest.raises(ValueError, match=r"COM_OBL_RC_ACT: must be in \[0, 7\]"):
        t.set("COM_OBL_RC_ACT", 8)
    with pytest.raises(ValueError, match="INT32"):
        t.set("NAV_DLL_ACT", 1.5)
    with pytest.raises(ValueError, match="COM_LOW_BAT_ACT"):   # 1 is no PX4 value any more
        t.set("COM_LOW_BAT_ACT", 1)
    with pytest.raises(KeyError):
        t.set("NOPE", 1)


def test_the_modelled_parameters_drive_px4params_both_ways():
    t = P.ParamTable({"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 0.5, "COM_LOW_BAT_ACT": 2})
    p = t.px4_params()
    assert (p.offboard_loss_mode, p.offboard_loss_timeout_s, p.low_battery_action) == ("HOLD", 0.5, "LAND")
    assert P.px4_default_params().offboard_loss_mode == "POSCTL"     # PX4: Position mode on offboard loss
    assert P.px4_default_params().rtl_altitude_m == 60.0
    mock = P.ParamTable.for_mock(Px4Params(offboard_loss_mode="HOLD", offboard_loss_timeout_s=0.3), sysid=2)
    assert mock["COM_OBL_RC_ACT"] == 5 and mock["COM_OF_LOSS_T"] == pytest.approx(0.3) and mock["MAV_SYS_ID"] == 2
    assert mock["RC_MAP_FLTMODE"] == P.RADIO_SETUP["RC_MAP_FLTMODE"]


def test_names_fit_mavlink_and_indices_follow_the_name_order():
    t = P.ParamTable()
    assert t.names == sorted(t.names) and all(len(n) <= 16 for n in t.names)
    assert t.name_at(t.index("MAV_SYS_ID")) == "MAV_SYS_ID" and t.name_at(len(t)) is None


def test_rc_switch_unavailable_names_the_parameter():
    assert P.rc_switch_unavailable(P.ParamTable(P.RADIO_SETUP)) == ""
    assert "RC_MAP_FLTMODE 0" in P.rc_switch_unavailable(P.ParamTable())
    assert "COM_RC_IN_MODE 1" in P.rc_switch_unavailable(P.ParamTable({**P.RADIO_SETUP, "COM_RC_IN_MODE": 1}))
