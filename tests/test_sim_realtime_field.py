"""Rehearsal = field: every shipped scenario, planned as `mission plan` plans it, flies to capture in
the real-time simulation with the SHIPPED FIELD CONFIGS (config/robot1.yaml, robot2.yaml,
ground.yaml): their separation, geofence, RTK fix, battery and tracking limits, their servo and
perception settings; only the simulation's own keys are replaced (and each replacement is reported).

Slow (one real-time flight per scenario, ~1 min each)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from mission.config import RobotConfig
from mission.sim.realtime import RealtimeOptions, run_realtime

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "config" / "scenarios").glob("*.yaml"))
SIM_KEYS = {"autopilot_url", "link.prefix", "link.listen", "link.connect", "link.key_file", "log_dir",
            "auto_takeoff", "takeoff_altitude", "camera.source"}

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_flies_to_capture_with_the_shipped_field_configs(scenario, tmp_path):
    opts = RealtimeOptions(progress=False, figures=False,
                           robot_configs={i: ROOT / "config" / f"robot{i}.yaml" for i in (1, 2)},
                           ground_config=ROOT / "config" / "ground.yaml")
    summary = run_realtime(scenario, tmp_path, opts)
    assert summary["outcome"] == "captured", json.dumps({k: summary.get(k) for k in ("aborts", "failures", "events")})
    assert summary["configs"] == {"robot1": str(ROOT / "config" / "robot1.yaml"),
                                  "robot2": str(ROOT / "config" / "robot2.yaml"),
                                  "ground": str(ROOT / "config" / "ground.yaml")}
    changed = {line.split(": ")[1] for line in summary["replaced"]}
    assert changed <= SIM_KEYS | {"link.tls"}, changed
    # flown within the field limits the whole time (they abort otherwise; the margin is the planner's)
    limit = RobotConfig.load(ROOT / "config" / "robot1.yaml").limits.min_separation
    assert summary["min_separation"] > limit
    assert summary["aborts"] == [] and summary["failures"] == []
