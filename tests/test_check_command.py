"""`mission check` against mock autopilots serving PX4's defaults (mission/sim/params.py, PX4 v1.15
PARAM_DEFINE_* values): PASS apart from the documented WARNs (COM_RC_OVERRIDE 1 and NAV_RCL_ACT 2 are
PX4's defaults; the ground is not running; this machine's clock may not be NTP-synchronised), and
with each dangerous parameter changed on the autopilot a FAIL naming it and exit 1.

Real MAVSDK (its param plugin) reads the mocks over UDP on 127.0.0.1; real Zenoh sessions on
loopback for the link check. The robot configs are the -sim ones with free ports."""
import contextlib
import io
import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from mission.cli import main
from mission.config import RobotConfig
from mission.frames import ned_to_geodetic
from mission.ports import free_port
from mission.sim import params as P

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

#: the WARNs a mock with PX4's defaults (+ QGroundControl's radio setup) is expected to give
DOCUMENTED_WARNS = {"COM_RC_OVERRIDE", "NAV_RCL_ACT", "link", "clock"}



def write_ground(tmp_path: Path, zenoh: dict[str, int]) -> Path:
    data = yaml.safe_load((ROOT / "config/ground-sim.yaml").read_text())
    data["link"].update(listen=[f"tcp/127.0.0.1:{zenoh['ground']}"], key_file=str(tmp_path / "link.key"),
                        generate_key=False,
                        connect=[f"tcp/127.0.0.1:{zenoh['robot1']}", f"tcp/127.0.0.1:{zenoh['robot2']}"])
    path = tmp_path / "ground.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def write_configs(tmp_path: Path, ports: dict[int, int], zenoh: dict[str, int]) -> dict[int, Path]:
    key = tmp_path / "link.key"
    key.write_text("ab" * 32 + "\n")
    key.chmod(0o600)
    out = {}
    for robot, port in ports.items():
        data = yaml.safe_load((ROOT / f"config/robot{robot}-sim.yaml").read_text())
        data["autopilot_url"] = f"udpin://127.0.0.1:{port}"
        me, other = f"robot{robot}", f"robot{3 - robot}"
        data["link"].update(listen=[f"tcp/127.0.0.1:{zenoh[me]}"], key_file=str(key), generate_key=False,
                            connect=[f"tcp/127.0.0.1:{zenoh['ground']}", f"tcp/127.0.0.1:{zenoh[other]}"])
        data["log_dir"] = str(tmp_path / "logs")
        path = tmp_path / f"robot{robot}.yaml"
        path.write_text(yaml.safe_dump(data))
        out[robot] = path
    return out


@pytest.fixture
def rig(tmp_path, mock_vehicle_factory):
    """Two mock autopilots with PX4's default parameters and the robot configs that point at them."""
    origin = RobotConfig.load(ROOT / "config/robot1-sim.yaml").world_origin
    homes = {r: ned_to_geodetic(np.array([3.0 * r, 0.0, 0.0]), origin) for r in (1, 2)}  # EKF origins near W
    aps = {r: mock_vehicle_factory(home=homes[r], sysid=r, px4_params=P.px4_default_params(), gps_fix=6)
           for r in (1, 2)}
    zenoh = {n: free_port(socket.SOCK_STREAM) for n in ("ground", "robot1", "robot2")}
    cfgs = write_configs(tmp_path, {r: ap.port for r, ap in aps.items()}, zenoh)
    cfgs["ground"] = write_ground(tmp_path, zenoh)
    return aps, cfgs


def check(*args) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["check", *map(str, args)])
    return code, out.getvalue() + err.getvalue()


def flat(text: str) -> str:
    """The table with its wrapped lines joined (for phrases that may wrap)."""
    return " ".join(text.split())


def rows(text: str) -> dict[str, list[str]]:
    """status -> the names on the table's lines with that status."""
    found: dict[str, list[str]] = {}
    for line in text.splitlines():
        m = re.match(r"^(PASS|WARN|FAIL|SKIP)  (\S.*?)(\s{2,}|$)", line)
        if m:
            found.setdefault(m[1], []).append(m[2].split()[-1])   # "robot2 EKF origin" -> "origin"
    return found


def test_px4_defaults_pass_with_the_documented_warns(rig):
    aps, cfgs = rig
    code, text = check(cfgs[1], cfgs[2], "--timeout", "10", "--link-wait", "2")
    found = rows(text)
    assert "FAIL" not in found, text
    assert set(found.get("WARN", [])) <= DOCUMENTED_WARNS, text
    assert {"COM_RC_OVERRIDE", "NAV_RCL_ACT"} <= set(found["WARN"]), text   # PX4's own defaults
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RC_MAP_FLTMODE", "MAV_SYS_ID", "fix", "origin", "battery",
                 "log_dir", "key", "GPS"):   # "GPS": robotN clock vs GPS
        assert name in found["PASS"], (name, text)
    assert "(distinct from the other robot)" in text
    assert code == 0, text
    assert all(len(line) <= 100 for line in text.splitlines() if line[:4] in ("PASS", "WARN", "FAIL", "SKIP", "    "))


def test_the_link_sees_peer_and_ground(rig):
    aps, cfgs = rig
    code, text = check(cfgs[1], cfgs[2], "--ground", cfgs["ground"], "--link-wait", "10")
    for node in ("robot1", "robot2", "ground"):
        assert f"PASS {node} link peer and ground on the link" in flat(text), text
    assert "PASS ground link key" in flat(text)
    code, text = check("--ground", cfgs["ground"], "--link-wait", "1")       # alone on the ground
    assert "WARN ground link robot1, robot2 not seen in 1 s" in flat(text) and code == 0, text


@pytest.mark.parametrize("name, value, words", [
    ("COM_OF_LOSS_T", 5.0, "5 s"),
    ("COM_OBL_RC_ACT", 3, "Return mode"),
    ("COM_OBL_RC_ACT", 7, "Disarm"),
    ("COM_RC_OVERRIDE", 0, "sticks do not take over"),
    ("COM_RC_IN_MODE", 4, "stick input disabled"),
    ("RC_MAP_FLTMODE", 0, "no flight mode switch"),
    ("COM_RCL_EXCEPT", 4, "RC loss is ignored in OFFBOARD"),
    ("NAV_DLL_ACT", 6, "Disarm"),
    ("NAV_RCL_ACT", 5, "Terminate"),
    ("GF_ACTION", 4, "Terminate"),
    ("EKF2_GPS_CTRL", 6, "not fused"),
])
def test_each_dangerous_parameter_fails_naming_it(rig, name, value, words):
    aps, cfgs = rig
    aps[1].set_param(name, value)
    code, text = check(cfgs[1], "--no-link", "--timeout", "10")
    fails = [line for line in text.splitlines() if line.startswith("FAIL")]
    assert len(fails) == 1 and f"robot1 {name}" in fails[0], text
    assert f"FAIL robot1 {name} " in flat(text) and words in flat(text).split(f"FAIL robot1 {name} ")[1], text
    assert code == 1


def test_a_clock_off_gps_time_fails(rig):
    aps, cfgs = rig
    aps[1].unix_time_offset_s = -0.2     # the autopilot's GPS time 0.2 s behind this computer's clock
    code, text = check(cfgs[1], "--no-link")
    assert code == 1
    assert re.search(r"FAIL robot1 clock vs GPS this computer is \+2\d\d ms from the autopilot's GPS time", flat(text))
    aps[1].unix_time_offset_s = 0.3      # ... and 0.3 s ahead: this computer is behind
    code, text = check(cfgs[1], "--no-link")
    assert code == 1 and re.search(r"FAIL robot1 clock vs GPS this computer is -(29\d|30\d) ms", flat(text)), text


def test_an_autopilot_deaf_to_parameter_requests_fails_every_parameter_quickly(rig):
    aps, cfgs = rig
    aps[1].link_loss(60.0, send=False, receive=True)    # it streams telemetry, hears nothing
    t0 = time.monotonic()
    code, text = check(cfgs[1], "--no-link", "--timeout", "5")
    assert code == 1 and time.monotonic() - t0 < 40     # three timeouts, then the rest are not asked
    assert "FAIL robot1 COM_OF_LOSS_T not read from the autopilot" in flat(text)
    assert "FAIL robot1 COM_OBL_RC_ACT not read from the autopilot" in flat(text)
    assert "PASS robot1 GPS fix" in flat(text)          # telemetry still flows


def test_same_sysid_on_both_robots_fails(rig):
    aps, cfgs = rig
    aps[2].set_param("MAV_SYS_ID", 1)
    code, text = check(cfgs[1], cfgs[2], "--no-link")
    assert code == 1
    assert "robot2 MAV_SYS_ID" in text and "the same as robot1's" in text


def test_gps_below_gps_fix_min_fails(rig, tmp_path):
    aps, cfgs = rig
    data = yaml.safe_load(cfgs[2].read_text())
    data["limits"]["gps_fix_min"] = "rtk_fixed"
    cfgs[2].write_text(yaml.safe_dump(data))
    aps[2].gps_fix(5)     # RTK float
    code, text = check(cfgs[2], "--no-link")
    assert code == 1 and "FAIL robot2 GPS fix rtk_float, 14 satellites, below limits.gps_fix_min rtk_fixed" in flat(text)


def test_key_readable_by_others_and_far_origin(rig, tmp_path):
    aps, cfgs = rig
    (tmp_path / "link.key").chmod(0o644)
    data = yaml.safe_load(cfgs[2].read_text())
    data["world_origin"]["lat_deg"] += 0.1            # ~11 km north: another site
    cfgs[2].write_text(yaml.safe_dump(data))
    code, text = check(cfgs[2], "--no-link")
    assert code == 1
    assert "mode 644, readable by others" in flat(text) and "chmod 600" in text
    assert "FAIL robot2 EKF origin 11.1 km from world_origin" in flat(text)


def test_an_autopilot_that_does_not_answer_exits_3_naming_it(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    zenoh = {n: free_port(socket.SOCK_STREAM) for n in ("ground", "robot1", "robot2")}
    cfgs = write_configs(tmp_path, {2: port}, zenoh)
    code, text = check(cfgs[2], "--no-link", "--timeout", "1")
    assert code == 3
    assert "robot2 autopilot" in text and f"udpin://127.0.0.1:{port}: no answer in 1 s" in text


def test_an_autopilot_url_that_cannot_be_opened_fails_naming_it(tmp_path):
    zenoh = {n: free_port(socket.SOCK_STREAM) for n in ("ground", "robot1", "robot2")}
    cfgs = write_configs(tmp_path, {1: 14540}, zenoh)
    data = yaml.safe_load(cfgs[1].read_text())
    data["autopilot_url"] = "serial:///dev/litter-no-such-tty:921600"
    cfgs[1].write_text(yaml.safe_dump(data))
    code, text = check(cfgs[1], "--no-link", "--timeout", "1")
    assert code == 1
    assert "FAIL robot1 autopilot serial:///dev/litter-no-such-tty:921600: cannot open it" in flat(text)


def test_camera_recorded_opens_and_realsense_missing_fails(rig, tmp_path):
    aps, cfgs = rig
    npz = tmp_path / "frames.npz"
    assert main(["record", "-o", str(npz), "--frames", "2", "--separation", "1.6"]) == 0
    data = yaml.safe_load(cfgs[1].read_text())
    data["camera"] = {"source": "recorded", "recording": str(npz), "worker": "thread"}
    cfgs[1].write_text(yaml.safe_dump(data))
    code, text = check(cfgs[1], "--no-link")
    assert "PASS robot1 camera recorded: 2 frames" in flat(text) and code == 0, text
    data["camera"] = {"source": "realsense", "worker": "thread"}   # no RealSense on this machine
    cfgs[1].write_text(yaml.safe_dump(data))
    code, text = check(cfgs[1], "--no-link", "--camera-seconds", "1")
    assert code == 1 and "FAIL robot1 camera realsense:" in flat(text)
    assert "pyrealsense2 is not installed" in flat(text) or "cannot start the RealSense" in flat(text)


def test_plan_outside_the_geofence_fails(rig, tmp_path, tiny_plan):
    import json
    aps, cfgs = rig
    good = tmp_path / "good.json"
    good.write_text(json.dumps(tiny_plan))
    code, text = check(cfgs[1], "--no-link", "--plan", good)
    assert "PASS robot1 plan inside the geofence, separation kept" in flat(text), text
    plan = dict(tiny_plan)          # the whole plan moved 100 m north: only the geofence is wrong
    for robot in ("robot1", "robot2"):
        plan[robot] = {**plan[robot], "position": [[p[0] + 100.0, p[1], p[2]] for p in plan[robot]["position"]]}
    plan["hook"] = [[p[0] + 100.0, p[1], p[2]] for p in plan["hook"]]
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    code, text = check(cfgs[1], "--no-link", "--plan", path)
    assert code == 1 and "FAIL robot1 plan geofence at t = 0.00 s" in flat(text), text
    assert "outside the geofence" in flat(text) and "slack" not in flat(text) and "hook at" not in flat(text)


def test_bad_input_exits_2(tmp_path):
    code, text = check(tmp_path / "nope.yaml")
    assert code == 2 and "nope.yaml" in text
    code, text = check(ROOT / "config/robot1-sim.yaml", "--timeout", "soon")
    assert code == 2 and "--timeout" in text
