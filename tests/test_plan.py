"""The Plan: sampling, file round trip, digest, validation of plan files, atomic writing."""
import copy
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from planner.plan import FORMAT, Plan, RobotTrajectory, ServoReference
from planner.scenario import load_scenario
from planner.shape import plan_scenario
from planner.validate import InputError

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.fixture(scope="module")
def plan() -> Plan:
    return plan_scenario(load_scenario(SCENARIOS / "water_channel.yaml"))


@pytest.mark.slow
def test_file_round_trip_and_digest(plan, tmp_path):
    path = tmp_path / "plan.json"
    plan.save(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == plan.digest()
    back = Plan.load(path)
    assert back.digest() == plan.digest()
    for name in ("t", "hook", "hook_velocity", "a", "d", "psi", "tension", "roll_deg", "w_gr", "d_max", "sag"):
        assert np.array_equal(getattr(back, name), getattr(plan, name)), name
    for i in (1, 2):
        for name in ("position", "velocity", "yaw", "yaw_rate"):
            assert np.array_equal(getattr(back.robot(i), name), getattr(plan.robot(i), name))
    assert back.scenario == plan.scenario and back.scenario["litter"] == [0.0, 0.0, 0.0]
    assert (back.rope_length, back.attach_offset, back.rate_hz) == (2.8, 0.12, 50.0)
    assert back.duration == pytest.approx(plan.t[-1]) and back.t[0] == 0.0
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT and len(data["robot1"]["position"][0]) == 3


def test_digest_changes_with_content(plan):
    other = copy.deepcopy(plan)
    other.d[5] += 1e-12
    assert other.digest() != plan.digest()


def test_sampling_interpolates_linearly_and_clamps(plan):
    r = plan.robot(1)
    for t in (0.0, 0.013, 3.3, 7.777, plan.duration):
        pos, vel, yaw = r.sample(t)
        for k in range(3):
            assert pos[k] == pytest.approx(np.interp(t, plan.t, r.position[:, k]), abs=1e-12)
            assert vel[k] == pytest.approx(np.interp(t, plan.t, r.velocity[:, k]), abs=1e-12)
    assert np.array_equal(r.sample(-5.0)[0], r.position[0]) and np.array_equal(r.sample(1e6)[0], r.position[-1])
    s = plan.servo_reference.sample(2.01)
    assert s.shape == (3,) and s[0] == pytest.approx(np.interp(2.01, plan.t, plan.servo_reference.a))


def test_yaw_interpolates_the_short_way_round():
    t = np.array([0.0, 1.0])
    r = RobotTrajectory(np.zeros((2, 3)), np.zeros((2, 3)), np.array([math.pi - 0.1, -math.pi + 0.1]), t)
    yaw = r.sample(0.5)[2]
    assert math.cos(yaw) == pytest.approx(-1.0) and abs(math.sin(yaw)) < 1e-12
    quarter = r.sample(0.25)[2]
    assert math.atan2(math.sin(quarter - (math.pi - 0.1)), math.cos(quarter - (math.pi - 0.1))) == pytest.approx(0.05)
    s = ServoReference(np.ones(2), np.ones(2), np.array([-math.pi + 0.2, math.pi - 0.2]), t)
    assert math.cos(s.sample(0.5)[2]) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="time base"):
        RobotTrajectory(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2)).sample(0.0)


def test_robot_index(plan):
    assert plan.robot(1) is plan.robot1 and plan.robot(2) is plan.robot2
    with pytest.raises(ValueError):
        plan.robot(3)


def _mutated(plan, change) -> dict:
    d = json.loads(plan.canonical_json())
    change(d)
    return d


@pytest.mark.slow
@pytest.mark.parametrize("change,key", [
    (lambda d: d.update(format="litter-plan/0"), "format"),
    (lambda d: d.pop("tension"), "tension"),
    (lambda d: d["robot1"].update(position=d["robot1"]["position"][:-1]), "robot1.position"),
    (lambda d: d["robot2"]["velocity"][3].__setitem__(1, None), "robot2.velocity"),
    (lambda d: d["servo_reference"].update(b="x"), "servo_reference.b"),
    (lambda d: d["t"].__setitem__(0, 0.5), "t[0]"),
    (lambda d: d["t"].__setitem__(3, d["t"][2]), "t"),
    (lambda d: d.update(rate_hz=-1), "rate_hz"),
    (lambda d: d["d"].__setitem__(2, -1.0), "d"),
    (lambda d: d.update(surprise=1), "surprise"),
    (lambda d: d["robot1"].update(colour="red"), "robot1.colour"),
    (lambda d: d.update(scenario=[1]), "scenario"),
])
def test_invalid_plans_name_the_key(plan, change, key):
    with pytest.raises(InputError) as err:
        Plan.from_dict(_mutated(plan, change), source="p.json")
    assert err.value.key == key and err.value.source == "p.json"


def test_nan_is_rejected_when_reading_and_never_written(plan, tmp_path):
    d = _mutated(plan, lambda d: None)
    d["a"][1] = float("nan")
    with pytest.raises(InputError, match="NaN") as err:
        Plan.from_dict(d)
    assert err.value.key == "a"
    bad = copy.deepcopy(plan)
    bad.tension[0] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        bad.save(tmp_path / "bad.json")
    assert list(tmp_path.iterdir()) == []


def test_load_errors(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        Plan.load(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text('{"format": ')
    with pytest.raises(InputError, match="not valid JSON"):
        Plan.load(tmp_path / "broken.json")


def test_save_is_atomic(plan, tmp_path, monkeypatch):
    path = tmp_path / "plan.json"
    path.write_text("previous plan")

    def failing_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError):
        plan.save(path)
    monkeypatch.undo()
    # the old file is untouched and no temporary file is left behind
    assert path.read_text() == "previous plan"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]
    plan.save(path)
    assert Plan.load(path).digest() == plan.digest()
    assert (path.stat().st_mode & 0o777) == 0o644
