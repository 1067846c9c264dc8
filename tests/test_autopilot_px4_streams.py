"""The mock's MAVLink streams as a PX4 Normal-mode link sends them, seen by a plain pymavlink client
(not MAVSDK, not our Vehicle): what a companion computer gets before it asks for anything.

PX4 src/modules/mavlink/mavlink_main.cpp, `configure_streams_to_default`, case MAVLINK_MODE_NORMAL
(TELEM 1's default mode): LOCAL_POSITION_NED 1 Hz, ATTITUDE 15 Hz, GLOBAL_POSITION_INT 5 Hz,
SYS_STATUS / EXTENDED_SYS_STATE / GPS_RAW_INT 1 Hz, BATTERY_STATUS and HOME_POSITION 0.5 Hz; other
rates only through MAV_CMD_SET_MESSAGE_INTERVAL (511); GPS_GLOBAL_ORIGIN answered on
MAV_CMD_REQUEST_MESSAGE (512). HOME_POSITION is where the vehicle stood, not the EKF origin."""
import collections
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from mission.frames import geodetic_to_ned  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


def listen(port: int):
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)


def count(conn, seconds: float) -> collections.Counter:
    seen = collections.Counter()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            seen[m.get_type()] += 1
    return seen


def test_normal_mode_rates_until_asked_then_the_rate_asked_for(mock_vehicle_factory):
    ap = mock_vehicle_factory(position_ned=(3.0, -2.0, 0.0))
    conn = listen(ap.port)
    try:
        conn.wait_heartbeat(timeout=5)
        seen = count(conn, 4.0)
        assert 3 <= seen["LOCAL_POSITION_NED"] <= 5          # 1 Hz
        assert 50 <= seen["ATTITUDE"] <= 70                   # 15 Hz
        assert 16 <= seen["GLOBAL_POSITION_INT"] <= 24        # 5 Hz
        assert seen["GPS_GLOBAL_ORIGIN"] == 0                 # only on request
        conn.mav.command_long_send(ap.sysid, 1, 511, 0, 32, 1e6 / 30.0, 0, 0, 0, 0, 0)  # LOCAL_POSITION_NED 30 Hz
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.command == 511 and ack.result == 0
        seen = count(conn, 2.0)
        assert 50 <= seen["LOCAL_POSITION_NED"] <= 70
    finally:
        conn.close()


def test_gps_global_origin_on_request_and_home_is_not_the_ekf_origin(mock_vehicle_factory):
    ap = mock_vehicle_factory(position_ned=(3.0, -2.0, 0.0))
    conn = listen(ap.port)
    try:
        conn.wait_heartbeat(timeout=5)
        conn.mav.command_long_send(ap.sysid, 1, 512, 0, 49, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE GPS_GLOBAL_ORIGIN
        origin = conn.recv_match(type="GPS_GLOBAL_ORIGIN", blocking=True, timeout=3)
        assert origin is not None
        assert (origin.latitude / 1e7, origin.longitude / 1e7) == pytest.approx(
            (ap.ekf_origin.lat_deg, ap.ekf_origin.lon_deg), abs=1e-7)
        home = conn.recv_match(type="HOME_POSITION", blocking=True, timeout=4)
        assert home is not None
        from mission.frames import GeoPoint
        h = GeoPoint(home.latitude / 1e7, home.longitude / 1e7, home.altitude / 1e3)
        # home is where the vehicle stands: 3 m north, 2 m west of its EKF origin (PX4's local x, y, z too)
        assert geodetic_to_ned(h, ap.ekf_origin) == pytest.approx([3.0, -2.0, 0.0], abs=0.02)
        assert (home.x, home.y) == pytest.approx((3.0, -2.0), abs=0.02)
    finally:
        conn.close()
