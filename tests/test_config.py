"""Robot configs: the shipped files load, paths resolve against the file, every error names its key."""
import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from mission.config import RobotConfig, check_autopilot_url
from mission.runner_core import RunnerCore
from planner.validate import InputError

CONFIG = Path(__file__).resolve().parents[1] / "config"
SIM = yaml.safe_load((CONFIG / "robot1-sim.yaml").read_text())


def write(tmp_path, mutate=None, name="robot.yaml"):
    data = copy.deepcopy(SIM)
    if mutate:
        mutate(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def error(tmp_path, mutate) -> InputError:
    with pytest.raises(InputError) as exc:
        RobotConfig.load(write(tmp_path, mutate))
    return exc.value


@pytest.mark.parametrize("name", ["robot1.yaml", "robot2.yaml", "robot1-sim.yaml", "robot2-sim.yaml"])
def test_shipped_configs_load(name):
    cfg = RobotConfig.load(CONFIG / name)
    n = int(name[5])
    assert cfg.robot == n and cfg.role == ("leader" if n == 1 else "follower")
    sim = "sim" in name
    assert cfg.auto_takeoff is sim
    assert cfg.autopilot_url == (f"udpin://127.0.0.1:1454{n}" if sim else "serial:///dev/ttyAMA0:921600")
    if sim:
        endpoints = cfg.link.listen + cfg.link.connect
        assert endpoints and all("127.0.0.1" in e for e in endpoints)
        assert cfg.link.multicast_scouting is False
    assert cfg.camera.source == ({1: "synthetic" if sim else "realsense", 2: "none"}[n])
    assert cfg.setpoint_rate_hz == 50
    assert cfg.transit.yaw_rate == pytest.approx(math.radians(30))
    assert cfg.limits.geofence.contains((0.0, 0.0, 2.0)) and not cfg.limits.geofence.contains((0.0, 0.0, 0.1))
    assert -90 <= cfg.world_origin.lat_deg <= 90
    assert RunnerCore(cfg.core_settings()).robot == n        # the core accepts what the config gives


def test_robot1_and_robot2_sim_configs_point_at_each_other():
    c1, c2 = RobotConfig.load(CONFIG / "robot1-sim.yaml"), RobotConfig.load(CONFIG / "robot2-sim.yaml")
    assert set(c1.link.listen) <= set(c2.link.connect) and set(c2.link.listen) <= set(c1.link.connect)
    assert c1.link.key_file == c2.link.key_file
    assert c1.world_origin == c2.world_origin


def test_relative_paths_resolve_against_the_config_folder(tmp_path, monkeypatch):
    (tmp_path / "rec.npz").write_bytes(b"")
    path = write(tmp_path, lambda d: d.update(log_dir="flights", camera={"source": "recorded", "recording": "rec.npz"}))
    monkeypatch.chdir("/")
    cfg = RobotConfig.load(path)
    assert cfg.log_dir == tmp_path.resolve() / "flights"
    assert cfg.camera.recording == tmp_path.resolve() / "rec.npz"


def test_geofence_polygon_and_box(tmp_path):
    poly = [[0, 0], [10, 0], [10, 10], [5, 4], [0, 10]]
    def use_polygon(d):
        g = d["limits"]["geofence"]
        del g["box"]
        g["polygon"] = poly
    cfg = RobotConfig.load(write(tmp_path, use_polygon))
    assert np.array_equal(cfg.limits.geofence.polygon, poly)
    assert not cfg.limits.geofence.contains((5.0, 8.0, 2.0)) and cfg.limits.geofence.contains((5.0, 2.0, 2.0))


def _set(path, value):
    def mutate(d):
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        d[last] = value
    return mutate


def _delete(path):
    def mutate(d):
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        del d[last]
    return mutate


@pytest.mark.parametrize("mutate, key, words", [
    (_set("setpoint_rat_hz", 50), "setpoint_rat_hz", "did you mean 'setpoint_rate_hz'"),
    (_set("limits.geofence.zmin", 1.0), "limits.geofence.zmin", "unknown key"),
    (_set("setpoint_rate_hz", 1000), "setpoint_rate_hz", "<= 250"),
    (_set("robot", 3), "robot", "<= 2"),
    (_set("role", "boss"), "role", "one of"),
    (_set("limits.min_separation", "far"), "limits.min_separation", "must be a number"),
    (_set("world_origin.lat_deg", 91), "world_origin.lat_deg", "<= 90"),
    (_delete("autopilot_url"), "autopilot_url", "missing"),
    (_delete("limits.geofence"), "limits.geofence", "missing"),
    (_set("autopilot_url", "udp://:14540"), "autopilot_url", "deprecated"),
    (_set("autopilot_url", "udpin://:14540"), "autopilot_url", "udpin://IP:PORT"),
    (_set("autopilot_url", "udpin://127.0.0.1:99999"), "autopilot_url", "port"),
    (_set("limits.geofence.polygon", [[0, 0], [1, 0], [1, 1]]), "limits.geofence", "exactly one of box"),
    (_set("limits.geofence.z_max", 0.1), "limits.geofence.z_max", "above z_min"),
    (_set("limits.geofence.box", {"min": [5, 5], "max": [0, 10]}), "limits.geofence.box.max", "above min"),
    (_set("limits.peer_timeout", {"freeze_after": 1.0, "abort_after": 0.5}), "limits.peer_timeout.abort_after", ">="),
    (_set("limits.peer_timeout", {"abort_after": 1.0, "lost_abort_after": 2.0}), "limits.peer_timeout.lost_abort_after", "<="),
    (_set("limits.gps_fix_min", "rtk"), "limits.gps_fix_min", "rtk_fixed"),
    (_set("transit.speed", 0), "transit.speed", "> 0"),
    (_set("camera", {"source": "none"}), "camera.source", "needs a camera"),
    (_set("camera", {"source": "recorded"}), "camera.recording", "missing"),
    (_set("camera", {"source": "recorded", "recording": "nope.npz"}), "camera.recording", "file not found"),
    (_set("link.connect", ["tcp/127.0.0.1"]), "link.connect[0]", "HOST:PORT"),
    (_set("servo.k_x", 1.0), "servo.k_x", "unknown key"),
    (_set("perception.voxel_size", -1), "perception.voxel_size", ">="),
])
def test_errors_name_the_key(tmp_path, mutate, key, words):
    exc = error(tmp_path, mutate)
    assert exc.key == key, str(exc)
    assert words in exc.message, str(exc)
    assert str(exc).startswith(str(tmp_path / "robot.yaml"))


def test_geofence_polygon_that_crosses_itself_names_the_key(tmp_path):
    def bow_tie(d):
        g = d["limits"]["geofence"]
        del g["box"]
        g["polygon"] = [[0, 0], [10, 10], [10, 0], [0, 10]]
    exc = error(tmp_path, bow_tie)
    assert exc.key == "limits.geofence.polygon" and "cross" in exc.message
    def bad_vertex(d):
        g = d["limits"]["geofence"]
        del g["box"]
        g["polygon"] = [[0, 0], [1, 0], "x"]
    exc = error(tmp_path, bad_vertex)
    assert exc.key == "limits.geofence.polygon[2]" and "2 numbers" in exc.message


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(InputError, match="file not found") as exc:
        RobotConfig.load(tmp_path / "nope.yaml")
    assert "nope.yaml" in str(exc.value)
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [1\n")
    with pytest.raises(InputError, match="not valid YAML"):
        RobotConfig.load(bad)


def test_autopilot_url_forms():
    for ok in ("udpin://0.0.0.0:14540", "udpout://192.168.1.5:14550", "tcpout://127.0.0.1:5760",
               "serial:///dev/ttyAMA0:921600", "serial:///dev/ttyUSB0"):
        assert check_autopilot_url(ok, "k") == ok
    for bad in ("udpin://0.0.0.0", "http://x:1", "serial://dev/tty", "udpin://0.0.0.0:0"):
        with pytest.raises(InputError):
            check_autopilot_url(bad, "k")
