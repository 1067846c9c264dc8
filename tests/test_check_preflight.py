"""mission/preflight.py, pure: each rule of the preflight against PX4's real defaults and meanings
(PX4 v1.15 commander_params.c, rc_update/params.c, navigator params, mavlink/module.yaml; the
values in mission/sim/params.py) and the table's layout."""
import pytest

from mission import preflight as pf
from mission.observation import GPS_FIX_TYPES
from mission.sim.params import RADIO_SETUP, ParamTable

DEFAULTS = ParamTable(RADIO_SETUP).as_dict()   # PX4's defaults + QGroundControl's radio setup
PI = "serial:///dev/ttyAMA0:921600"


def by_name(checks):
    return {c.name.split()[-1]: c for c in checks}


def test_px4_defaults_give_only_the_documented_warns():
    checks = by_name(pf.check_params(DEFAULTS, "robot1"))
    assert {n for n, c in checks.items() if c.status != pf.PASS} == {"COM_RC_OVERRIDE", "NAV_RCL_ACT"}
    assert all(c.status == pf.WARN for n, c in checks.items() if n in ("COM_RC_OVERRIDE", "NAV_RCL_ACT"))
    assert "Position mode" in checks["COM_OBL_RC_ACT"].detail


def test_without_a_radio_setup_the_pilot_has_no_switch():
    checks = by_name(pf.check_params(ParamTable().as_dict()))
    assert checks["RC_MAP_FLTMODE"].status == pf.FAIL and "QGroundControl" in checks["RC_MAP_FLTMODE"].fix


def test_a_switch_without_a_pilot_mode_fails():
    values = {**DEFAULTS, "COM_FLTMODE1": 7, "COM_FLTMODE4": 4, "COM_FLTMODE6": 3}   # Offboard, Hold, Mission
    assert by_name(pf.check_params(values))["RC_MAP_FLTMODE"].status == pf.FAIL


@pytest.mark.parametrize("name, value, status", [
    ("COM_OF_LOSS_T", 0.5, pf.PASS), ("COM_OF_LOSS_T", 1.5, pf.FAIL), ("COM_OF_LOSS_T", 0.0, pf.FAIL),
    ("COM_OBL_RC_ACT", 5, pf.PASS), ("COM_OBL_RC_ACT", 4, pf.PASS), ("COM_OBL_RC_ACT", 2, pf.FAIL),
    ("COM_OBL_RC_ACT", 3, pf.FAIL), ("COM_OBL_RC_ACT", 6, pf.FAIL),
    ("COM_RC_OVERRIDE", 3, pf.PASS), ("COM_RC_OVERRIDE", 7, pf.WARN), ("COM_RC_OVERRIDE", 2, pf.FAIL),
    ("COM_RC_IN_MODE", 0, pf.PASS), ("COM_RC_IN_MODE", 1, pf.FAIL),
    ("COM_RCL_EXCEPT", 3, pf.PASS), ("COM_RCL_EXCEPT", 4, pf.FAIL),
    ("NAV_RCL_ACT", 1, pf.PASS), ("NAV_RCL_ACT", 3, pf.PASS), ("NAV_RCL_ACT", 6, pf.FAIL),
    ("NAV_DLL_ACT", 2, pf.WARN), ("GF_ACTION", 3, pf.WARN), ("GF_ACTION", 5, pf.PASS),
    ("COM_LOW_BAT_ACT", 3, pf.WARN), ("EKF2_GPS_CTRL", 0, pf.FAIL), ("RC_MAP_OFFB_SW", 7, pf.WARN),
])
def test_each_rule(name, value, status):
    assert by_name(pf.check_params({**DEFAULTS, name: value}))[name].status == status


def test_a_parameter_that_could_not_be_read_fails_naming_it():
    values = {**DEFAULTS, "COM_OBL_RC_ACT": None}
    c = by_name(pf.check_params(values, "robot2"))["COM_OBL_RC_ACT"]
    assert c.status == pf.FAIL and c.name == "robot2 COM_OBL_RC_ACT" and "not read" in c.detail


def test_telem_link_behind_a_serial_url():
    assert pf.check_telem(1, "udpin://0.0.0.0:14540", DEFAULTS)[0].status == pf.SKIP
    # PX4's defaults: only MAV_0 on TELEM 1 at 57600 -> nothing at the Pi's 921600
    assert pf.check_telem(1, PI, DEFAULTS)[0].status == pf.FAIL
    good = {**DEFAULTS, "MAV_1_CONFIG": 102}
    link, mode = pf.check_telem(1, PI, good)
    assert link.status == pf.PASS and "TELEM 2 at 921600" in link.detail and mode.status == pf.PASS
    assert pf.check_telem(1, PI, {**good, "MAV_1_MODE": 0})[1].status == pf.WARN
    assert pf.check_telem(1, "serial:///dev/ttyAMA0:57600", DEFAULTS)[0].status == pf.WARN  # on TELEM 1


def test_sysid():
    assert pf.check_sysid(1, 1).status == pf.PASS
    assert pf.check_sysid(2, 1).status == pf.FAIL                       # PX4's default on robot 2
    assert pf.check_sysid(2, 7).status == pf.WARN                       # cannot compare alone
    assert pf.check_sysid(2, 7, others={1: 1}).status == pf.PASS
    assert pf.check_sysid(2, 3, others={1: 3}).status == pf.FAIL
    assert pf.check_sysid(2, 2, heartbeat_sysid=1).status == pf.WARN     # set, PX4 not rebooted


def test_telemetry_rules():
    rtk_float = GPS_FIX_TYPES["rtk_float"]
    assert pf.check_gps(1, GPS_FIX_TYPES["fix_3d"], rtk_float).status == pf.FAIL
    assert pf.check_gps(1, GPS_FIX_TYPES["rtk_fixed"], rtk_float).status == pf.PASS
    assert pf.check_gps(1, None, rtk_float).status == pf.FAIL
    assert [pf.check_origin(1, d).status for d in (5.0, 500.0, 12_000.0, None)] == [pf.PASS, pf.WARN, pf.FAIL, pf.FAIL]
    assert [pf.check_battery(1, p, 30) for p in (95, 45, 20)][1].status == pf.WARN
    assert pf.check_battery(1, 20, 30).status == pf.FAIL and pf.check_battery(1, float("nan"), 30).status == pf.FAIL


def test_pi_rules():
    assert pf.check_camera(1, "realsense", 58, 2.0, 30).status == pf.PASS
    assert pf.check_camera(1, "realsense", 50, 2.0, 30).status == pf.WARN
    assert pf.check_camera(1, "realsense", 20, 2.0, 30).status == pf.FAIL
    assert pf.check_camera(1, "realsense", None, 2.0, None, "no device").status == pf.FAIL
    assert pf.check_camera(2, "none", None, 2.0, None).status == pf.SKIP
    assert pf.check_log_dir(1, "/logs", True, 10 * 2**30).status == pf.PASS
    assert pf.check_log_dir(1, "/logs", True, 2**30).status == pf.WARN
    assert pf.check_log_dir(1, "/logs", True, 2**20).status == pf.FAIL
    assert pf.check_log_dir(1, "/var/log/litter", False, None, "not writable").status == pf.FAIL
    assert pf.check_key_file("robot1", "/k", 0o100600).status == pf.PASS
    assert pf.check_key_file("robot1", "/k", 0o100640).status == pf.FAIL
    assert pf.check_clock("pi", True, 0.004, 0.05).status == pf.PASS
    assert pf.check_clock("pi", True, 0.04, 0.05).status == pf.WARN
    assert pf.check_clock("pi", False, 16.0, 0.05).status == pf.WARN
    assert pf.check_link("robot1", ["ground"], waited_s=3).status == pf.WARN
    assert pf.check_link("robot1", [], "cannot open").status == pf.FAIL


def test_exit_codes_and_table():
    ok, warn, fail = pf.Check("a", pf.PASS, "x"), pf.Check("b", pf.WARN, "y", "z"), pf.Check("c", pf.FAIL, "w", "v")
    assert pf.exit_code([ok, warn]) == 0 and pf.exit_code([ok, fail]) == 1 and pf.exit_code([ok], timed_out=True) == 3
    long = pf.Check("robot1 log_dir", pf.FAIL, "/very/" + "long/" * 40 + "path: not writable", "mkdir " * 30)
    text = pf.table([ok, long])
    assert all(len(line) <= 100 for line in text.splitlines())
    assert "fix: mkdir" in text and pf.summary([ok, warn, fail]) == "1 PASS, 1 WARN, 1 FAIL, 0 SKIP"
    with pytest.raises(ValueError):
        pf.Check("x", "MAYBE", "")
