"""The runner core's last line of defence and the ends of a run, tick by tick (tests/test_runner_core.py's
harness): the setpoint guard aborts rather than send a jump or take control far from the vehicle;
`ready` without `start` times out into HOLD; a finished run stopped or aborted afterwards stays
finished; after a finished or an aborted run a new plan and a new prepare start another run; a
plan is held only when the peer passes it too."""
import numpy as np
import pytest

from mission.observation import Abort, Prepare, Start
from mission.runner_core import Action, State
from mission.setpoints import SetpointGuard
from tests.runner_helpers import LinePlan
from tests.test_runner_core import DT, Harness


def _events(h, kind):
    return [e for _, d in h.decisions for e in d.events if e.kind == kind]


# -- the setpoint guard -----------------------------------------------------------------------------
def test_guard_refuses_a_step_beyond_max_speed_times_the_period_and_a_far_takeover():
    g = SetpointGuard(max_speed=2.3, tolerance=0.02, takeover_distance=1.0)
    assert "when taking control" in g.check(0.0, [1.5, 0, 2], [0, 0, 2])
    assert g.check(0.0, [0.5, 0, 2], [0, 0, 2]) is None                   # 0.5 m away: take over
    assert g.check(0.02, [0.5 + 0.06, 0, 2], [0, 0, 2]) is None           # within 2.3 m/s x 20 ms + 2 cm
    why = g.check(0.04, [0.56 + 0.1, 0, 2], [0, 0, 2])
    assert why.startswith("setpoint moved 0.100 m in 20 ms") and "= 0.066 m" in why
    assert g.check(0.06, [np.nan, 0, 2], [0, 0, 2]).endswith("is not finite")
    g.reset()
    assert g.check(1.0, [0.2, 0, 2], [0, 0, 2]) is None                   # a new take-over after reset


class JumpyPlan(LinePlan):
    """Robot 1 jumps 2 m north at t = 1 s once `jump` is set -- after the plan rules passed it (a bug
    behind the plan check, which only the setpoint guard can still catch)."""

    def __init__(self):
        super().__init__(duration=3.0, tag="jumpy")
        base, plan = self.robot1, self
        self.jump = False

        class Jumping:
            def sample(self, t):
                p, v, yaw = base.sample(t)
                return (p + [2.0, 0, 0] if plan.jump and t >= 1.0 else p), v, yaw

        self.robot1 = Jumping()


def test_the_core_aborts_rather_than_send_a_jump_between_two_setpoints():
    h = Harness(plan=JumpyPlan())
    t0 = h.to_executing()
    h.plan.jump = True
    sent = []
    for _ in range(int(2.0 / DT)):
        d = h.step()
        if d.setpoint is not None:
            sent.append(d.setpoint.position)
        if d.state is State.ABORTED:
            break
    assert d.state is State.ABORTED and Action.HOLD in d.actions and d.setpoint is None
    (abort,) = _events(h, "abort")
    assert abort.reason.startswith("setpoint guard: setpoint moved 2.0") and "limits.max_speed" in abort.reason
    steps = np.linalg.norm(np.diff(np.array(sent), axis=0), axis=1)
    assert steps.max() < 0.05                      # nothing of the jump was ever sent
    assert h.t - t0 == pytest.approx(1.0, abs=3 * DT)


def test_the_core_refuses_to_take_control_with_a_first_setpoint_far_from_the_vehicle():
    h = Harness()
    h.step(), h.step()
    h.core.guard.takeover_distance = -1.0          # any distance is too far: the first setpoint is refused
    d = h.step([Prepare()])
    assert d.state is State.ABORTED and d.setpoint is None
    assert "when taking control" in _events(h, "abort")[0].reason


# -- ready without start -------------------------------------------------------------------------------
def test_ready_without_start_times_out_into_hold():
    from mission.runner_core import TransitSettings

    h = Harness(transit=TransitSettings(speed=0.5, accel=0.5, ready_timeout=2.0))
    h.to_ready()
    t_ready = h.t
    d = h.run_until(State.ABORTED, max_s=5.0)
    assert Action.HOLD in d.actions
    assert h.t - t_ready == pytest.approx(2.0, abs=3 * DT)
    assert "without a start (transit.ready_timeout 2 s)" in _events(h, "abort")[0].reason


# -- the ends of a run ------------------------------------------------------------------------------------
def _finish(h):
    h.to_executing()
    h.run_until(State.FINISHED, max_s=h.plan.duration + 1)
    for _ in range(5):
        h.step()


@pytest.mark.parametrize("origin", ["local", "ground", "peer"])
def test_a_finished_run_stopped_or_aborted_afterwards_stays_finished_and_holds(origin):
    h = Harness(plan=LinePlan(duration=2.0))
    _finish(h)
    d = h.step([Abort("runner stopped (stop requested)", origin)])
    assert d.state is State.FINISHED and Action.HOLD in d.actions and d.setpoint is None
    assert _events(h, "abort") == []
    (held,) = _events(h, "hold")
    assert held.reason == "finished run held: runner stopped (stop requested)"
    states = [e.data["state"] for e in _events(h, "state")]
    assert states[-1] == "finished" and "aborted" not in states
    for _ in range(10):                            # held: no setpoint, no passive on PX4's HOLD
        d = h.step()
        assert d.state is State.FINISHED and d.setpoint is None


def test_a_new_run_after_a_finished_one_without_restarting():
    h = Harness(plan=LinePlan(duration=2.0))
    _finish(h)
    assert h.mode == "OFFBOARD"
    d = h.step([Prepare()])                        # the same plan again, straight from the hover
    assert d.state is State.TRANSIT and d.setpoint is not None
    assert h.core.t0 is None
    h.run_until(State.READY)
    d = h.step([Start(h.t + 0.5)])
    h.run_until(State.EXECUTING)
    h.run_until(State.FINISHED, max_s=3.0)


def test_a_new_plan_after_a_finished_run_holds_then_waits_for_prepare():
    h = Harness(plan=LinePlan(duration=2.0))
    _finish(h)
    h.plan = LinePlan(duration=2.0, start=(0.5, 0.0, 2.0), tag="second")
    d = h.step()
    assert d.state is State.WAITING_TAKEOFF and Action.HOLD in d.actions
    assert h.core.plan_digest == h.plan.digest()
    h.step()
    d = h.step([Prepare()])
    assert d.state is State.TRANSIT, [e.reason for e in d.events]
    h.run_until(State.READY)


def test_a_new_run_after_an_abort_without_restarting():
    h = Harness(plan=LinePlan(duration=2.0))
    h.to_executing()
    d = h.step([Abort("ground says so", "ground")])
    assert d.state is State.ABORTED and h.mode == "HOLD"
    h.step()
    d = h.step([Prepare()])
    assert d.state is State.TRANSIT, [e.reason for e in d.events]
    h.run_until(State.READY)
    h.step([Start(h.t + 0.5)])
    h.run_until(State.FINISHED, max_s=4.0)
    assert [e.data["state"] for e in _events(h, "state")][-4:] == ["transit", "ready", "executing", "finished"]


def test_a_new_run_aborts_when_the_peer_stays_halted():
    h = Harness(plan=LinePlan(duration=2.0))
    h.to_executing()
    h.step([Abort("ground says so", "ground")])
    h.step()
    h.peer_state = "aborted"                       # the peer does not take part in the new run
    d = h.step([Prepare()])
    assert d.state is State.TRANSIT
    t_prepare = h.t
    d = h.run_until(State.ABORTED, max_s=5.0)
    assert h.t - t_prepare == pytest.approx(3.0, abs=3 * DT)
    assert "robot 2 is still aborted 3 s after prepare" in _events(h, "abort")[-1].reason


# -- both or neither ------------------------------------------------------------------------------------
def test_a_plan_is_held_only_once_the_peer_has_passed_it_and_dropped_when_it_refused():
    first, second = LinePlan(tag="first"), LinePlan(start=(0.5, 0.0, 2.0), tag="second")
    h = Harness(plan=first)
    h.step(), h.step()
    assert h.core.plan_digest == first.digest()
    h.plan, h.peer_votes = second, {}
    d = h.step()
    assert [e.kind for e in d.events] == ["plan_checked"] and h.core.plan_digest == first.digest()
    for _ in range(10):                            # no verdict from the peer: the old plan stays
        assert h.step().state is State.WAITING_TAKEOFF and h.core.plan_digest == first.digest()
    h.peer_votes = {second.digest(): False}
    d = h.step()
    assert [e.kind for e in d.events] == ["plan_dropped"] and h.core.plan_digest == first.digest()
    assert "robot 2 refused it; keeping plan " + first.digest()[:12] in d.events[0].reason
    # the peer's limits fixed and the same plan pushed again: checked again, held once the peer passes it
    h.plan = LinePlan(start=(0.5, 0.0, 2.0), tag="second")
    h.peer_votes = {}
    h.step()
    h.peer_votes = {second.digest(): True}
    d = h.step()
    assert [e.kind for e in d.events] == ["plan_accepted"] and h.core.plan_digest == second.digest()
