"""PlanVerdicts (what a robot answers the ground about a plan) driven by a real RunnerCore checking
real plans: the answers must agree with what the core actually holds afterwards."""
import numpy as np
import pytest

from mission.link.messages import PlanAck
from mission.link.verdicts import MAX_REMEMBERED, PlanVerdicts
from mission.observation import Observation
from mission.runner_core import RunnerCore, State
from tests.runner_helpers import LinePlan, real_plan, settings, telemetry


def _tick(core, verdicts, plan, t, peer_votes=None):
    """One core tick with `plan` offered (the peer passes it unless `peer_votes` says otherwise);
    the PlanAcks the runner shell would publish."""
    votes = peer_votes if peer_votes is not None else ({plan.digest(): True} if hasattr(plan, "digest") else {})
    d = core.tick(t, Observation(telemetry=telemetry((0.0, 0.0, 2.0)), peer_alive=True, plan=plan,
                                 peer_plan_votes=votes))
    acks = [verdicts.record(e.kind, e.data, e.reason, counter=5) for e in d.events]
    return d, [a for a in acks if a is not None]


@pytest.mark.slow
def test_answers_follow_the_cores_verdicts():
    core, verdicts = RunnerCore(settings(robot=2)), PlanVerdicts(2)
    outside = real_plan(LinePlan(start=(15.0, 0.0, 2.0), velocity=(1.0, 0.0, 0.0), tag="x"))  # leaves x <= 20
    good, other = real_plan(LinePlan()), real_plan(LinePlan(start=(1.0, 0.0, 2.0)))
    assert verdicts.answer(outside.digest()) is None                 # not checked yet: no answer

    d, acks = _tick(core, verdicts, outside, 1000.0)
    assert d.state is State.WAITING_PLAN and core.plan_digest is None
    assert len(acks) == 1 and not acks[0].accepted and acks[0].robot == 2
    assert acks[0].digest == outside.digest() and acks[0].counter == 5
    assert any("geofence" in r for r in acks[0].reasons)
    # the ground pushes it again: the core says nothing about a plan it has seen, the answer repeats
    again = real_plan(LinePlan(start=(15.0, 0.0, 2.0), velocity=(1.0, 0.0, 0.0), tag="x"))
    d, acks = _tick(core, verdicts, again, 1000.02)
    assert acks == [] and core.plan_digest is None
    assert verdicts.answer(outside.digest(), 6) == PlanAck.rejection(2, outside.digest(), 6, verdicts.answer(
        outside.digest()).reasons)
    assert not verdicts.answer(outside.digest()).accepted

    # passed by this core (its vote), then held once the peer passed it too (here in the same tick)
    _, acks = _tick(core, verdicts, good, 1000.04)
    assert acks == [PlanAck(2, good.digest(), 5)] * 2 and core.plan_digest == good.digest()
    assert verdicts.answer(good.digest(), 9) == PlanAck(2, good.digest(), 9)

    _, acks = _tick(core, verdicts, other, 1000.06)
    assert acks == [PlanAck(2, other.digest(), 5)] * 2 and core.plan_digest == other.digest()
    # back to the first good plan: the core does not take it (it holds `other`), so neither may the ack
    _, acks = _tick(core, verdicts, real_plan(LinePlan()), 1000.08)
    assert acks == [] and core.plan_digest == other.digest()
    back = verdicts.answer(good.digest())
    assert not back.accepted and "replaced by plan " + other.digest()[:12] in back.reasons[0]


def test_a_plan_that_is_not_for_two_robots_is_rejected_with_the_cores_sentence():
    core, verdicts = RunnerCore(settings(robot=1)), PlanVerdicts(1)

    class OneRobot:                        # the core's trajectory_of finds no robot2
        duration = 5.0
        robot1 = LinePlan().robot1

        @staticmethod
        def digest():
            return "c" * 64

    _, acks = _tick(core, verdicts, OneRobot(), 10.0)
    assert len(acks) == 1 and not acks[0].accepted
    assert acks[0].reasons[0].startswith("plan cccccccccccc: not a plan for two robots")
    assert verdicts.answer("c" * 64).reasons == acks[0].reasons


def test_other_events_give_no_answer_and_memory_is_bounded():
    v = PlanVerdicts(1)
    assert v.record("state", {"previous": "a", "state": "b"}, "x") is None
    assert v.record("plan_rejected", {}, "no digest") is None
    digests = [f"{i:064x}" for i in range(100)]
    for dg in digests:
        v.record("plan_rejected", {"digest": dg, "reasons": ["r"]})
    assert v.answer(digests[0]) is None and v.answer(digests[-1]).reasons == ("r",)
    assert np.sum([v.answer(dg) is not None for dg in digests]) == MAX_REMEMBERED


def test_a_plan_passed_but_refused_by_the_peer_is_answered_as_passed_and_not_held():
    core, verdicts = RunnerCore(settings(robot=1)), PlanVerdicts(1)
    good, other = real_plan(LinePlan()), real_plan(LinePlan(start=(1.0, 0.0, 2.0)))
    _tick(core, verdicts, good, 10.0)
    assert core.plan_digest == good.digest()
    # robot 1 passes `other`; its vote is an acceptance while robot 2 has not answered
    _, acks = _tick(core, verdicts, other, 10.02, peer_votes={})
    assert acks == [PlanAck(1, other.digest(), 5)] and core.staged_digest == other.digest()
    assert verdicts.answer(other.digest()).accepted and core.plan_digest == good.digest()
    # robot 2 refused it: robot 1 drops it and keeps the plan it had
    d, acks = _tick(core, verdicts, other, 10.04, peer_votes={other.digest(): False})
    assert acks == [] and core.staged_digest is None and core.plan_digest == good.digest()
    assert [e.kind for e in d.events] == ["plan_dropped"] and "robot 2 refused it" in d.events[0].reason
