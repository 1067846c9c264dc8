"""Assembling the real-time run's Recording from the world's truth and the robots' flight logs
(mission.sim.realtime.build_recording, pure), and the generated robot configs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from mission.config import RobotConfig
from mission.sim.realtime import _interp, build_recording, robot_config
from planner.scenario import load_scenario
from planner.shape import plan_scenario

SCENARIO = Path(__file__).parent / "data" / "water_channel-realtime.yaml"
CONFIG = Path(__file__).resolve().parents[1] / "config"


@pytest.fixture(scope="module")
def scenario_plan():
    sc = load_scenario(SCENARIO)
    return sc, plan_scenario(sc)


def test_zero_order_hold_matches_brute_force():
    rng = np.random.default_rng(3)
    ts = np.sort(rng.uniform(0, 10, 40))
    vals = rng.normal(size=(40, 3))
    t = rng.uniform(-1, 12, 200)
    got = _interp(t, ts, vals, hold=0.3)
    for k, x in enumerate(t):
        before = [i for i in range(len(ts)) if ts[i] <= x]
        if not before or x - ts[before[-1]] > 0.3:
            assert np.all(np.isnan(got[k]))
        else:
            np.testing.assert_array_equal(got[k], vals[before[-1]])


def _truth(plan, t0: float, n: int = 50, rate: float = 25.0) -> dict:
    """The robots exactly on their plan, sampled from t0 - 0.4 s."""
    tw = t0 - 0.4 + np.arange(n) / rate
    tp = np.clip(tw - t0, 0.0, plan.duration)
    p1 = np.array([plan.robot(1).sample(x)[0] for x in tp])
    p2 = np.array([plan.robot(2).sample(x)[0] for x in tp])
    z = np.array([0.0, 0.0, 0.12])
    return {"t": tw, "p1": p1, "p2": p2, "roll1": np.zeros(n), "roll2": np.zeros(n), "gps_err1": np.zeros((n, 3)),
            "gps_err2": np.zeros((n, 3)), "tension1": np.ones(n), "tension2": np.ones(n), "att1": p1 - z,
            "att2": p2 - z, "hook": 0.5 * (p1 + p2), "rope": np.zeros((n, 5, 3)), "litter": np.zeros((n, 3)),
            "captured": np.zeros(n)}


def test_recording_times_corrections_estimates_and_events(scenario_plan):
    sc, plan = scenario_plan
    t0 = 1_000_000.0
    truth = _truth(plan, t0)
    logs = {
        1: [("correction", t0 + 0.21, {"applied": [0.1, 0.0, 0.0]}),
            ("estimate", t0 + 0.31, {"t": t0 + 0.31, "a": 4.0, "b": 3.0, "psi": 1.5, "ok": True}),
            ("state", t0 + 1.0, {"previous": "executing", "state": "aborted", "reason": "peer robot2 silent"}),
            ("state", t0 + 1.7, {"previous": "aborted", "state": "aborted", "reason": "runner stopped"})],
        2: [("events", t0 + 0.9, {"kind": "abort", "reason": "peer aborted"})],
    }
    extra = [{"t": t0 + 0.8, "robot": "robot2", "what": "killed", "reason": "scripted"},
             {"t": t0 + 1.8, "robot": "robot2", "what": "killed", "reason": "after the stop, still reported"}]
    rec = build_recording(truth, {"events": [], "litter_min_distance": 0.1}, plan, t0, logs, sc.rope.length,
                          sc.rope.attach_offset, {"mode": "realtime", "stop_wall": t0 + 1.5}, extra)
    t = rec["t"]
    np.testing.assert_allclose(t, truth["t"] - t0)
    # Δp1 held from 0.21 s for 0.5 s, zero before and after; robot 2 never logged one: zero.
    # (Samples every 0.04 s from -0.4 s: none falls on a boundary.)
    expect = np.where(((t > 0.21) & (t < 0.71))[:, None], [0.1, 0.0, 0.0], 0.0)
    np.testing.assert_allclose(rec["dp1"], expect)
    assert np.all(rec["dp2"] == 0.0)
    # The estimate counts for 0.2 s after its frame.
    fresh = (t > 0.31) & (t < 0.51)
    assert np.all(rec["a_est"][fresh] == 4.0) and np.all(np.isnan(rec["a_est"][~fresh]))
    # Robots on the plan: the planned positions are where they are (the plan clamped before t0).
    np.testing.assert_allclose(rec["p1_plan"], truth["p1"], atol=1e-9)
    # Events on the plan's clock; the runner's own stop after stop_wall is not the mission's story,
    # a kill always is.
    whats = [(e["t"], e["robot"], e["what"]) for e in rec.events]
    assert (0.8, "robot2", "killed") in whats and (1.8, "robot2", "killed") in whats
    assert (0.9, "robot2", "abort") in whats and (1.0, "robot1", "hold") in whats
    assert not any(e["t"] == 1.7 for e in rec.events)
    assert rec.meta["stopped_at"] == pytest.approx(1.5)
    assert [e["t"] for e in rec.events] == sorted(e["t"] for e in rec.events)


def test_generated_robot_configs_are_the_field_configs_with_only_the_simulation_keys_replaced(scenario_plan, tmp_path):
    """Rehearsal = field: everything but the autopilot URL, link endpoints/key, log folder, camera
    source and the runner's own take-off is the team's config, unchanged (limits not relaxed)."""
    sc, plan = scenario_plan
    key = tmp_path / "link.key"
    key.write_bytes(b"k" * 32)
    for robot in (1, 2):
        source = CONFIG / f"robot{robot}.yaml"
        base = yaml.safe_load(source.read_text())
        cfg, replaced = robot_config(robot, base, source, autopilot_port=15000 + robot,
                                     listen=f"tcp/127.0.0.1:{17000 + robot}", connect=["tcp/127.0.0.1:17000"],
                                     prefix="sim-x", key_file=key, log_dir=tmp_path / "logs", plan=plan)
        path = tmp_path / f"robot{robot}.yaml"
        path.write_text(yaml.safe_dump(cfg))
        rc, field = RobotConfig.load(path), RobotConfig.load(source)     # every key validated
        assert rc.autopilot_url == f"udpin://127.0.0.1:{15000 + robot}"
        assert rc.link.prefix == "sim-x" and rc.link.listen == (f"tcp/127.0.0.1:{17000 + robot}",)
        assert rc.link.key_file == key and rc.log_dir == tmp_path / "logs"
        assert rc.auto_takeoff and not field.auto_takeoff
        assert rc.takeoff_altitude == pytest.approx(plan.robot(robot).sample(0.0)[0][2], abs=0.01)
        assert repr(rc.limits) == repr(field.limits) and rc.corrections == field.corrections   # the team's limits
        assert rc.transit == field.transit and rc.servo == field.servo
        assert repr(rc.perception) == repr(field.perception)
        assert rc.link.lease_ms == field.link.lease_ms and rc.world_origin == field.world_origin
        assert (rc.camera.source == "synthetic") == (robot == 1) and rc.camera.worker == field.camera.worker
        changed = {line.split(": ")[1] for line in replaced}
        assert changed <= {"autopilot_url", "link.prefix", "link.listen", "link.connect", "link.key_file",
                           "log_dir", "auto_takeoff", "takeoff_altitude", "camera.source", "link.tls"}, changed
        assert f"robot{robot}: autopilot_url: serial:///dev/ttyAMA0:921600 -> udpin://127.0.0.1:{15000 + robot}" \
            in replaced
