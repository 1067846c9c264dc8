"""planner/replan.py: the amendment re-aims the hook at the predicted litter, is continuous in
position, velocity and acceleration with the plan at the switch, passes every plan rule with the
shipped robot configs, and is refused (naming why) when it cannot or need not be made."""
from functools import lru_cache

import numpy as np
import pytest

from mission.config import RobotConfig
from mission.plan_rules import PlanArrays
from mission.safety import SafetySupervisor
from planner.plan import Plan
from planner.replan import Amendment, LitterPrediction, Refusal, ReplanSettings, amend, apply
from planner.scenario import load_scenario
from planner.shape import plan_scenario

BASE = "ab" * 32


@lru_cache(maxsize=None)
def channel_plan() -> Plan:
    """The shipped water channel: the hook sweeps +x at 0.24 m/s over litter at the origin."""
    return plan_scenario(load_scenario("config/scenarios/water_channel.yaml"))


def drifting(t: float = 2.0, xy=(0.4, 0.5), v=(0.15, 0.05), sigma: float = 0.1) -> LitterPrediction:
    return LitterPrediction(t, np.array(xy, float), np.array(v, float), np.eye(2) * sigma ** 2)


def test_the_hook_passes_through_the_predicted_litter_at_the_predicted_time():
    plan = channel_plan()
    a = amend(plan, drifting(), 2.0, base_digest=BASE)
    assert isinstance(a, Amendment), a
    k = int(round(a.catch_time * plan.rate_hz))
    want, _ = drifting().predict(a.catch_time)
    assert np.linalg.norm(a.plan.hook[k, :2] - want) < 1e-9
    assert np.allclose(a.catch_xy, want)
    # the current plan missed it by more than the hook's width, the amended one is on it
    assert np.linalg.norm(plan.hook[k, :2] - want) > 0.3
    assert a.switch_time >= 2.0 + ReplanSettings().lead - 1e-9
    assert a.base == BASE


def test_amendment_is_continuous_in_position_velocity_and_acceleration_at_the_switch():
    plan = channel_plan()
    a = amend(plan, drifting(), 2.0, base_digest=BASE)
    new, dt = a.plan, 1.0 / plan.rate_hz
    k = int(round(a.switch_time * plan.rate_hz))
    # identical before the switch
    for r in (1, 2):
        assert np.array_equal(new.robot(r).position[:k], plan.robot(r).position[:k])
        assert np.array_equal(new.robot(r).velocity[:k], plan.robot(r).velocity[:k])
    assert np.array_equal(new.hook[:k], plan.hook[:k])
    for r in (1, 2):
        p_new, p_old = new.robot(r).position, plan.robot(r).position
        v_new, v_old = new.robot(r).velocity, plan.robot(r).velocity
        # position and feed-forward velocity: at the switch sample, as the old plan
        assert np.linalg.norm(p_new[k] - p_old[k]) < 1e-4
        assert np.linalg.norm(v_new[k] - v_old[k]) < 1e-3
        # acceleration (second differences) around the switch: no step, the change grows smoothly
        acc_new = np.diff(p_new[k - 5:k + 6], 2, axis=0) / dt ** 2
        acc_old = np.diff(p_old[k - 5:k + 6], 2, axis=0) / dt ** 2
        assert np.max(np.linalg.norm(acc_new - acc_old, axis=1)) < 0.02
        # the hook's velocity changes continuously too (the re-aim's ramp starts at rest)
        jump = np.max(np.linalg.norm(np.diff(v_new[k - 3:k + 4], axis=0), axis=1))
        assert jump < 0.01


def test_the_amended_plan_passes_every_plan_rule_of_the_shipped_robot_configs():
    a = amend(channel_plan(), drifting(), 2.0, base_digest=BASE)
    for robot in (1, 2):
        cfg = RobotConfig.load(f"config/robot{robot}.yaml")
        core = cfg.core_settings()
        refusals = SafetySupervisor(core.limits).check_plan(PlanArrays.of(a.plan), robot, core.rope_constants)
        assert refusals == [], [str(r) for r in refusals]


def test_separation_opens_near_the_predicted_litter():
    plan = channel_plan()
    a = amend(plan, drifting(), 2.0, base_digest=BASE)
    k = int(round(a.catch_time * plan.rate_hz))
    d = a.plan.d
    # the paper's weight: widest near the litter, where the hook passes it
    near = np.argmax(a.plan.w_gr)
    assert abs(near - k) <= 0.5 * plan.rate_hz
    assert d[k] > d[int(round(a.switch_time * plan.rate_hz))] + 0.02


def test_wire_form_round_trips_and_every_robot_composes_the_same_plan():
    plan = channel_plan()
    a = amend(plan, drifting(), 2.0, base_digest=BASE)
    b = Amendment.from_dict(a.to_dict())
    assert b.digest() == a.digest()
    again = apply(plan, b)
    assert again.digest() == a.plan.digest()
    assert again.solver["amendments"][-1] == a.to_dict()


@pytest.mark.parametrize("bad, field", [
    ({"base": "xyz"}, "base"), ({"shift": [1.0]}, "shift"), ({"switch_time": float("nan")}, "switch_time"),
    ({"ramp_end": 0.5}, "times"), ({"extra": 1}, "unknown"), ({"format": "litter-plan/1"}, "format"),
])
def test_a_malformed_amendment_is_refused_naming_the_field(bad, field):
    a = amend(channel_plan(), drifting(), 2.0, base_digest=BASE).to_dict()
    with pytest.raises(ValueError, match=field):
        Amendment.from_dict({**a, **bad})


def test_an_amendment_off_the_plan_is_refused():
    plan = channel_plan()
    a = amend(plan, drifting(), 2.0, base_digest=BASE)
    with pytest.raises(ValueError, match="not a sample"):
        apply(plan, Amendment(**{**a.__dict__, "switch_time": plan.duration + 5.0, "plan": None}))


def test_refusals_name_why_and_leave_nothing_to_fly():
    plan = channel_plan()
    k = int(np.argmin(np.linalg.norm(plan.hook[:, :2], axis=1)))
    t_pass = float(plan.t[k])
    # on course: the litter is where the plan goes
    on = amend(plan, LitterPrediction(2.0, plan.hook[k, :2].copy(), np.zeros(2)), 2.0, base_digest=BASE)
    assert isinstance(on, Refusal) and on.kind == "on_course"
    # too uncertain
    vague = amend(plan, drifting(sigma=2.0), 2.0, base_digest=BASE)
    assert isinstance(vague, Refusal) and vague.kind == "uncertain"
    # too late: a 1 m miss seen 1.5 s before the catch cannot be flown at 0.5 m/s²
    late = amend(plan, LitterPrediction(t_pass - 1.5, np.array([0.0, 1.0]), np.zeros(2)), t_pass - 1.5,
                 base_digest=BASE)
    assert isinstance(late, Refusal) and late.kind == "late", late
    # passed: the hook is already beyond the litter and lifting
    gone = amend(plan, drifting(t=t_pass + 2.0, xy=(0.0, 0.0), v=(0.0, 0.0)), t_pass + 2.0, base_digest=BASE)
    assert isinstance(gone, Refusal) and gone.kind in ("passed", "ending"), gone
    # far off: another piece, or a wrong track
    far = amend(plan, drifting(xy=(0.0, 6.0), v=(0.0, 0.0)), 2.0, base_digest=BASE)
    assert isinstance(far, Refusal) and far.kind == "too_far"
    assert "max_shift" in far.reason


def test_receding_horizon_a_second_amendment_on_the_first_is_small_and_continuous():
    plan = channel_plan()
    first = amend(plan, drifting(), 2.0, base_digest=BASE)
    # a later, slightly different estimate of the same drift
    later = drifting(t=6.0, xy=np.array([0.4, 0.5]) + 4.0 * np.array([0.16, 0.05]), v=(0.16, 0.05))
    second = amend(first.plan, later, 6.0, base_digest=first.digest())
    assert isinstance(second, Amendment), second
    assert second.base == first.digest()
    assert np.linalg.norm(second.shift) < np.linalg.norm(first.shift) / 2
    k = int(round(second.catch_time * plan.rate_hz))
    assert np.linalg.norm(second.plan.hook[k, :2] - later.predict(second.catch_time)[0]) < 1e-9
    assert len(second.plan.solver["amendments"]) == 2


def test_a_tracker_track_is_taken_through_its_predict():
    class Track:                     # mission/litter_tracker.py's LitterTrack interface
        v = np.array([0.15, 0.05])

        def predict(self, t):
            return np.array([0.4, 0.5]) + self.v * (t - 2.0), np.eye(2) * (0.01 + 0.001 * (t - 2.0))

    a = amend(channel_plan(), Track(), 2.0, base_digest=BASE)
    b = amend(channel_plan(), drifting(), 2.0, base_digest=BASE)
    assert isinstance(a, Amendment)
    assert np.allclose(a.shift, b.shift)


def test_plan_times_follow_t0_on_the_tracks_clock():
    plan = channel_plan()
    t0 = 1_700_000_000.0
    a = amend(plan, drifting(t=t0 + 2.0), t0 + 2.0, t0=t0, base_digest=BASE)
    b = amend(plan, drifting(), 2.0, base_digest=BASE)
    assert a.switch_time == b.switch_time and np.allclose(a.shift, b.shift)


def test_plans_carry_their_litter_priors():
    plan = channel_plan()
    assert plan.litter_prior_arrays()[0][0].tolist() == [0.0, 0.0]
    again = Plan.from_dict(plan.to_dict())
    assert again.litter_priors == plan.litter_priors
    with pytest.raises(ValueError, match="litter_priors"):
        Plan.from_dict({**plan.to_dict(), "litter_priors": [{"xy": [0, 0], "sigma": -1}]})
