"""The plan rules' cost (mission/plan_rules.py): a runner core checks each new plan whole in its tick.

    .venv/bin/python bench/plan_rules.py

For every shipped scenario: plan it, then time `check_plan` (the core's call, with config/robot1.yaml's
limits and rope) 50 times; prints p50/p99/max and the plan's size and planned minimum separation.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.timing import ms_summary  # noqa: E402

from mission.config import RobotConfig  # noqa: E402
from mission.plan_rules import PlanArrays, check_plan  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from planner.shape import plan_scenario  # noqa: E402


def main() -> None:
    cfg = RobotConfig.load(ROOT / "config" / "robot1.yaml")
    lim = cfg.limits
    for path in sorted((ROOT / "config" / "scenarios").glob("*.yaml")):
        plan = plan_scenario(load_scenario(path))
        times, refusals = [], None
        for _ in range(50):
            t = time.perf_counter()
            refusals = check_plan(PlanArrays.of(plan), 1, lim.geofence, lim.min_separation, lim.plan,
                                  cfg.rope_constants)
            times.append((time.perf_counter() - t) * 1e3)
        sep = float(np.min(np.linalg.norm(plan.robot1.position - plan.robot2.position, axis=1)))
        print(f"{path.stem:18s} {plan.n:5d} samples, min separation {sep:.3f} m, {len(refusals)} refusals; "
              f"check_plan {ms_summary(times)}")


if __name__ == "__main__":
    main()
