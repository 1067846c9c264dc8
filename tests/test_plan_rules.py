"""The plan rules (mission/plan_rules.py) on real plans: the planner's own plans pass, every bad
plan of tests/bad_plans.py is refused naming its rule and the sample time, the shipped scenarios
pass the shipped field configs with the stated margin, and a plan at the abort limit is refused by
the margin, not by the last bit of a float."""
import json

import numpy as np
import pytest

from mission.config import RobotConfig
from mission.plan_rules import PlanArrays, PlanRuleLimits, check_plan, closest_approach
from mission.safety import Geofence
from planner.plan import Plan
from planner.scenario import load_scenario
from planner.shape import plan_scenario
from tests.bad_plans import BAD, moved, names_rule
from tests.runner_e2e_rig import DATA, short_plan

REPO = DATA.parent.parent

FENCE = Geofence.box((-15.0, -10.0), (10.0, 15.0), 0.3, 8.0)
ROPE = {"rope_length": 2.8}


def refusals(plan_dict: dict, robot: int = 1, rope=ROPE, min_separation: float = 0.5, **limits):
    """The core's refusals of a plan dict, or the plan parser's InputError message."""
    try:
        plan = Plan.from_dict(json.loads(json.dumps(plan_dict)))
    except ValueError as exc:
        return [str(exc)]
    return [str(r) for r in check_plan(PlanArrays.of(plan), robot, FENCE, min_separation, PlanRuleLimits(**limits),
                                       rope)]


def test_the_planners_plan_passes_both_robots():
    good = short_plan().to_dict()
    assert refusals(good, 1) == [] and refusals(good, 2, rope={}) == []


@pytest.mark.parametrize("name", sorted(BAD))
def test_each_bad_plan_is_refused_by_both_robots_naming_the_rule(name):
    mutate, rules = BAD[name]
    bad = mutate(short_plan().to_dict())
    for robot, rope in ((1, ROPE), (2, {})):
        why = refusals(bad, robot, rope)
        assert why and any(names_rule(r, rules) for r in why), (name, robot, why)


def test_refusals_name_the_first_failing_sample_time():
    from tests.bad_plans import jump, velocity_mismatch

    (speed,) = [r for r in refusals(jump(short_plan().to_dict(), k=200)) if r.startswith("speed")]
    assert speed.startswith("speed at t = 3.98 s: robot1 moves 399.") and "limits.max_speed 2 m/s" in speed
    (vel,) = refusals(velocity_mismatch(short_plan().to_dict()))
    assert vel.startswith("velocity at t = 0.00 s: robot2 feed-forward (0.40, 0.00, 0.00) m/s")


def test_each_robot_checks_only_its_own_fence_and_the_separation_between_samples():
    good = short_plan().to_dict()
    out = moved(good, 15.0)                         # x from -4 to 11 m: beyond the fence (x <= 10) at once
    assert any(r.startswith("geofence at t = 0.00 s: robot1") for r in refusals(out, 1))
    assert any(r.startswith("geofence at t = 0.00 s: robot2") for r in refusals(out, 2, rope={}))
    # two robots that swap sides between two samples never come closer than 0.65 m at the samples
    r = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    dist, s = closest_approach(r)
    assert dist[0] == pytest.approx(0.0) and s[0] == pytest.approx(0.5)


def test_the_robot_configs_rope_must_agree_with_the_plan_naming_both_values():
    good = short_plan().to_dict()
    (why,) = refusals(good, 1, rope={"rope_length": 3.0})
    assert why.startswith("rope: the plan's rope_length is 2.8, this robot's config states 3:")


def test_limits_come_from_the_config():
    good = short_plan().to_dict()
    assert any(r.startswith("speed") for r in refusals(good, max_speed=0.3))
    assert any(r.startswith("acceleration") for r in refusals(good, max_accel=0.01))
    assert any(r.startswith("separation") for r in refusals(good, separation_margin=0.5))


def test_a_plan_at_the_abort_limit_is_refused_by_the_margin_not_by_a_float():
    """issue 13 item 8: grass plans of 0.7999999999999998 m against min_separation 0.8 were refused
    by the last bit; now both sides of the bound are refused by the 0.15 m margin, and a plan that
    keeps the margin passes with room to spare."""
    good = short_plan().to_dict()
    d_min = float(np.min(np.linalg.norm(np.subtract(good["robot1"]["position"], good["robot2"]["position"]),
                                        axis=1)))
    for limit in (d_min - 1e-15, d_min, d_min + 1e-15):
        (why,) = [r for r in refusals(good, min_separation=limit) if r.startswith("separation")]
        assert "separation_margin 0.15 m" in why
    assert refusals(good, min_separation=d_min - 0.15 - 0.01) == []


SHIPPED = sorted((REPO / "config" / "scenarios").glob("*.yaml"))


@pytest.mark.parametrize("scenario", SHIPPED, ids=lambda p: p.stem)
def test_the_shipped_scenarios_pass_the_shipped_field_configs_with_the_stated_margin(scenario):
    """issue 16: the planner and the robots' limits agree by design."""
    plan = plan_scenario(load_scenario(scenario))
    arrays = PlanArrays.of(plan)
    sep = np.linalg.norm(arrays.position[1] - arrays.position[2], axis=1)
    for robot in (1, 2):
        cfg = RobotConfig.load(REPO / "config" / f"robot{robot}.yaml")
        lim = cfg.limits
        assert float(sep.min()) >= lim.min_separation + lim.plan.separation_margin + 0.04, scenario
        assert [str(r) for r in check_plan(arrays, robot, lim.geofence, lim.min_separation, lim.plan,
                                           cfg.rope_constants)] == []
