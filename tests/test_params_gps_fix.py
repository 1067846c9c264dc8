"""The mock autopilot reports the GPS fix a field config demands (RTK float/fixed), seen through the
real MAVSDK: `MockAutopilot(gps_fix=...)`, `mission autopilot --gps-fix NAME`, and the simulation's
`simulation.gps.robotN.fix` (default by receiver kind: rtk -> rtk_fixed, gps -> fix_3d).

GPS_RAW_INT.fix_type is MAVLink's GPS_FIX_TYPE (5 RTK float, 6 RTK fixed); MAVSDK's telemetry
FixType uses the same numbers (mavsdk/plugins/telemetry/telemetry.py, class FixType)."""
import asyncio
import contextlib
import io
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FixType, TelemetryAsync

from mission.observation import GPS_FIX_TYPES
from mission.sim.settings import parse_simulation
from planner.validate import InputError

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


async def reported_fix(port: int, timeout: float = 10.0) -> FixType:
    """The fix type MAVSDK reports for the autopilot sending to udp 127.0.0.1:port."""
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=timeout)
        assert system is not None, "MAVSDK did not discover the mock"
        tel = TelemetryAsync(system)
        try:
            deadline = time.monotonic() + timeout
            while True:
                g = await tel.gps_info()
                if g.num_satellites:
                    return g.fix_type
                assert time.monotonic() < deadline, "no GPS_RAW_INT reached MAVSDK"
                await asyncio.sleep(0.05)
        finally:
            tel.destroy()


@pytest.mark.parametrize("fix, expected", [(5, FixType.RTK_FLOAT), (6, FixType.RTK_FIXED), (3, FixType.FIX_3D)])
async def test_mock_reports_the_configured_fix(mock_vehicle_factory, fix, expected):
    ap = mock_vehicle_factory(gps_fix=fix)
    assert await reported_fix(ap.port) == expected


def test_mock_refuses_a_fix_type_mavlink_does_not_have():
    from mission.frames import GeoPoint
    from mission.sim.autopilot import MockAutopilot
    with pytest.raises(ValueError, match="gps_fix must be a GPS_FIX_TYPE"):
        MockAutopilot(14540, GeoPoint(37.41, -5.99, 30.0), gps_fix=9)


async def test_autopilot_command_reports_rtk_fixed_and_the_params_given(free_udp_port):
    proc = subprocess.Popen([sys.executable, "-m", "mission", "autopilot", "--port", str(free_udp_port),
                             "--home", "37.41,-5.99,30", "--gps-fix", "rtk_fixed", "--param", "COM_OBL_RC_ACT=5",
                             "--param", "com_of_loss_t=0.5"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert await reported_fix(free_udp_port, timeout=15.0) == FixType.RTK_FIXED
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{free_udp_port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            param = ParamAsync(system)
            try:
                assert await param.get_param_int("COM_OBL_RC_ACT") == 5
                assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.5)
            finally:
                param.destroy()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "GPS rtk_fixed, COM_OBL_RC_ACT=5, COM_OF_LOSS_T=0.5" in err


@pytest.mark.parametrize("param, message", [
    ("NOPE=1", "--param: must be NAME=VALUE with NAME one of"),
    ("COM_OBL_RC_ACT", "--param: must be NAME=VALUE"),
    ("COM_OBL_RC_ACT=9", "COM_OBL_RC_ACT: must be in [0, 7]"),
    ("NAV_DLL_ACT=1.5", "is an INT32 parameter"),
    ("COM_OF_LOSS_T=soon", "could not convert"),
])
def test_autopilot_command_names_a_bad_param(param, message):
    from mission.cli import main
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["autopilot", "--port", "14540", "--home", "37,-5,30", "--param", param])
    assert code == 2 and message in err.getvalue()


def test_autopilot_command_names_a_bad_fix():
    from mission.cli import main
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["autopilot", "--port", "14540", "--home", "37,-5,30", "--gps-fix", "rtk"])
    assert code == 2
    assert "--gps-fix: must be one of no_gps, no_fix, fix_2d, fix_3d, fix_dgps, rtk_float, rtk_fixed" in err.getvalue()


def test_simulation_fix_defaults_by_kind_and_can_be_set():
    s = parse_simulation({"gps": {"robot1": {"kind": "rtk"}, "robot2": {"kind": "gps"}}})
    assert (s.gps["robot1"].fix, s.gps["robot2"].fix) == (GPS_FIX_TYPES["rtk_fixed"], GPS_FIX_TYPES["fix_3d"])
    s = parse_simulation({"gps": {"robot1": {"kind": "rtk", "fix": "rtk_float"}}})
    assert s.gps["robot1"].fix == GPS_FIX_TYPES["rtk_float"] == 5
    assert parse_simulation(None).gps["robot2"].fix == GPS_FIX_TYPES["rtk_fixed"]  # a calm day with RTK on both
    with pytest.raises(InputError, match=r"simulation\.gps\.robot2\.fix"):
        parse_simulation({"gps": {"robot2": {"fix": "rtk"}}}, "s.yaml")
