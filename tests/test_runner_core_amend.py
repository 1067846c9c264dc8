"""Amendments in flight in the pure core, two robots' cores ticking side by side on the real channel
plan: both pass an amendment -> both switch at its switch time, at the same tick, without a step in
the setpoints; one refuses -> neither switches; a late amendment (or a late vote) -> the plan flown
stays; a vote lost one way -> the acceptance is withdrawn at the deadline and neither switches;
votes cut both ways after one acceptance (one robot switches, the other not) -> both hold within
limits.start_commit_s, never one robot flying the amendment alone."""
from functools import lru_cache

import numpy as np

from mission.amendments import vet
from mission.observation import Observation, PeerPose, Prepare, Start
from mission.runner_core import Action, RunnerCore, State
from mission.safety import Geofence
from planner.replan import Amendment, LitterPrediction, amend
from planner.scenario import load_scenario
from planner.shape import plan_scenario
from tests.runner_helpers import settings, telemetry

DT = 0.02


@lru_cache(maxsize=None)
def channel():
    plan = plan_scenario(load_scenario("config/scenarios/water_channel.yaml"))
    return plan, plan.digest()


class Pair:
    """Both robots' cores, perfect tracking, each seeing the other's votes and plan digest (unless cut)."""

    def __init__(self, limits_kw=None):
        self.plan, self.digest = channel()
        lk = limits_kw or {}
        self.cores = {r: RunnerCore(settings(robot=r, limits_kw=lk.get(r))) for r in (1, 2)}
        self.pos = {r: np.asarray(self.plan.robot(r).sample(0.0)[0], float) + [0.0, 0.0, 0.3] for r in (1, 2)}
        self.yaw = {r: 0.0 for r in (1, 2)}
        self.mode = {r: "POSCTL" for r in (1, 2)}
        self.t = 1000.0
        self.pending = {1: None, 2: None}      # an amendment delivered on the next tick
        self.votes_cut_from = set()            # robots whose votes the other does not see
        self.frozen_votes = {}
        self.log = {1: [], 2: []}              # (t, decision)

    def votes_of(self, r):
        if r in self.votes_cut_from:
            return self.frozen_votes.setdefault(r, dict(self.cores[r].plan_votes()))
        return self.cores[r].plan_votes()

    def step(self, commands=()):
        obs = {}
        for r in (1, 2):
            other = self.cores[3 - r]
            obs[r] = Observation(
                telemetry=telemetry(self.pos[r], yaw=self.yaw[r], flight_mode=self.mode[r]),
                peer=PeerPose(self.pos[3 - r].copy(), self.yaw[3 - r], 0.02, other.state.value),
                peer_alive=True, peer_clock_offset=0.0, commands=tuple(commands), plan=self.plan,
                peer_plan_votes=self.votes_of(3 - r), amendment=self.pending[r],
                peer_plan_digest=other.plan_digest)
            self.pending[r] = None
        for r in (1, 2):
            d = self.cores[r].tick(self.t, obs[r])
            self.log[r].append((self.t, d))
            if Action.START_OFFBOARD in d.actions:
                self.mode[r] = "OFFBOARD"
            if Action.HOLD in d.actions:
                self.mode[r] = "HOLD"
            if d.setpoint is not None and self.mode[r] == "OFFBOARD":
                self.pos[r], self.yaw[r] = np.asarray(d.setpoint.position, float), d.setpoint.yaw
        self.t += DT

    def until(self, pred, max_s):
        for _ in range(int(max_s / DT)):
            self.step()
            if pred():
                return
        raise AssertionError(f"not reached: {[c.state for c in self.cores.values()]}, "
                             f"{[c.last_reason for c in self.cores.values()]}")

    def to_executing(self):
        self.until(lambda: all(c.state is State.WAITING_TAKEOFF for c in self.cores.values()), 1.0)
        self.step([Prepare()])
        self.until(lambda: all(c.state is State.READY for c in self.cores.values()), 30.0)
        self.t0 = self.t + 0.3
        self.step([Start(self.t0)])
        self.until(lambda: all(c.state is State.EXECUTING for c in self.cores.values()), 1.0)

    def plan_time(self):
        return self.t - self.t0

    def amendment(self, lead=1.0):
        from planner.replan import ReplanSettings

        now = self.plan_time()
        pred = LitterPrediction(now, np.array([0.4, 0.5]), np.array([0.15, 0.05]), np.eye(2) * 0.01)
        a = amend(self.plan, pred, now, ReplanSettings(lead=lead), base_digest=self.digest)
        assert isinstance(a, Amendment), a
        return a

    def deliver(self, a, robots=(1, 2)):
        for r in robots:
            core = self.cores[r]
            self.pending[r] = vet(a.to_dict(), a.digest(), core.plan, core.plan_digest, r, core.settings.limits,
                                  core.settings.rope_constants)

    def events(self, r, kind):
        return [e for _, d in self.log[r] for e in d.events if e.kind == kind]

    def setpoints(self, r):
        return [(t, d.setpoint) for t, d in self.log[r] if d.setpoint is not None]


def _max_setpoint_step(pair, r, t_from, t_to):
    sps = [(t, sp) for t, sp in pair.setpoints(r) if t_from <= t <= t_to]
    return max(np.linalg.norm(b.position - a.position) for (_, a), (_, b) in zip(sps, sps[1:]))


def test_both_pass_and_switch_at_the_same_tick_without_a_setpoint_step():
    pair = Pair()
    pair.to_executing()
    pair.until(lambda: pair.plan_time() > 2.0, 5.0)
    a = pair.amendment()
    pair.deliver(a)
    pair.until(lambda: pair.plan_time() > a.switch_time + 0.5, 5.0)
    switched = {r: pair.events(r, "amendment_switched") for r in (1, 2)}
    assert all(len(switched[r]) == 1 for r in (1, 2)), [pair.cores[r].last_reason for r in (1, 2)]
    t_switch = {r: next(t for t, d in pair.log[r] if any(e.kind == "amendment_switched" for e in d.events))
                for r in (1, 2)}
    assert t_switch[1] == t_switch[2]                                # the same instant
    assert 0.0 <= t_switch[1] - pair.t0 - a.switch_time < DT + 1e-9  # at the switch time
    for r in (1, 2):
        assert pair.cores[r].plan_digest == a.digest()
        assert pair.cores[r].status()["plan_digest"] == a.digest()
        # no step: consecutive setpoints around the switch no further apart than the plan's own speed allows
        assert _max_setpoint_step(pair, r, t_switch[r] - 0.2, t_switch[r] + 0.2) < 0.3 * DT + 1e-3
    # then both fly the amended plan to the catch: the hook through the predicted litter
    pair.until(lambda: pair.plan_time() > a.catch_time, 25.0)
    for r in (1, 2):
        p_set = pair.setpoints(r)[-1][1].position
        assert np.linalg.norm(p_set - a.plan.robot(r).sample(pair.plan_time() - DT)[0]) < 0.05
        assert pair.cores[r].state is State.EXECUTING


def test_one_robot_refusing_leaves_both_on_the_current_plan():
    # robot 2's fence ends at y = 0.2 m: the amendment moves it 1.3 m west (+y) to y = 0.75 m, the plan does not
    fence = Geofence.box((-20.0, -20.0), (20.0, 0.2), 0.4, 15.0)
    pair = Pair(limits_kw={2: {"geofence": fence}})
    pair.to_executing()
    pair.until(lambda: pair.plan_time() > 2.0, 5.0)
    a = pair.amendment()
    pair.deliver(a)
    pair.until(lambda: pair.plan_time() > a.switch_time + 1.0, 5.0)
    (rej,) = pair.events(2, "amendment_rejected")
    assert "geofence" in rej.reason
    (drop,) = pair.events(1, "amendment_dropped")
    assert "robot 2 refused it" in drop.reason
    for r in (1, 2):
        assert pair.events(r, "amendment_switched") == []
        assert pair.cores[r].plan_digest == pair.digest
        assert pair.cores[r].state is State.EXECUTING
        # still the offline plan
        t = pair.plan_time() - DT
        assert np.linalg.norm(pair.setpoints(r)[-1][1].position - pair.plan.robot(r).sample(t)[0]) < 1e-6
    # robot 1 withdrew its vote, so a later look at its verdicts says no
    assert pair.cores[1].plan_votes()[a.digest()] is False


def test_a_late_amendment_is_refused_and_the_plan_flown_stays():
    pair = Pair()
    pair.to_executing()
    pair.until(lambda: pair.plan_time() > 2.0, 5.0)
    a = pair.amendment(lead=1.0)
    # it reaches the robots after its vote deadline (switch - 0.3 s)
    pair.until(lambda: pair.plan_time() > a.switch_time - 0.2, 5.0)
    pair.deliver(a)
    pair.until(lambda: pair.plan_time() > a.switch_time + 1.0, 5.0)
    for r in (1, 2):
        (rej,) = pair.events(r, "amendment_rejected")
        assert "late" in rej.reason and "amend_vote_margin" in rej.reason
        assert pair.events(r, "amendment_switched") == []
        assert pair.cores[r].plan_digest == pair.digest and pair.cores[r].state is State.EXECUTING


def test_a_peer_vote_not_in_by_the_deadline_drops_it_on_both():
    pair = Pair()
    pair.to_executing()
    pair.until(lambda: pair.plan_time() > 2.0, 5.0)
    a = pair.amendment()
    pair.deliver(a, robots=(1,))           # robot 2 never hears of it (link loss)
    pair.until(lambda: pair.plan_time() > a.switch_time + 1.0, 5.0)
    (drop,) = pair.events(1, "amendment_dropped")
    assert "late: robot 2's verdict was not in" in drop.reason
    for r in (1, 2):
        assert pair.events(r, "amendment_switched") == []
        assert pair.cores[r].state is State.EXECUTING and pair.cores[r].plan_digest == pair.digest


def test_a_vote_lost_one_way_is_withdrawn_in_time_and_neither_switches():
    pair = Pair()
    pair.to_executing()
    pair.until(lambda: pair.plan_time() > 2.0, 5.0)
    a = pair.amendment()
    pair.votes_cut_from = {2}              # robot 1 never sees robot 2's acceptance; robot 2 sees robot 1's
    pair.frozen_votes = {2: dict(pair.cores[2].plan_votes())}
    pair.deliver(a)
    pair.until(lambda: pair.plan_time() > a.switch_time + 1.0, 5.0)
    # robot 2 committed on robot 1's acceptance; robot 1 withdrew it at the deadline, before the switch
    assert pair.events(2, "amendment_committed")
    assert "robot 1 refused it" in pair.events(2, "amendment_dropped")[0].reason
    for r in (1, 2):
        assert pair.events(r, "amendment_switched") == []
        assert pair.cores[r].state is State.EXECUTING and pair.cores[r].plan_digest == pair.digest


def test_votes_cut_both_ways_after_one_acceptance_end_in_both_holding_never_one_flying_alone():
    pair = Pair()
    pair.to_executing()
    pair.until(lambda: pair.plan_time() > 2.0, 5.0)
    a = pair.amendment()
    pair.votes_cut_from = {1, 2}
    pair.frozen_votes = {2: dict(pair.cores[2].plan_votes())}   # robot 2's acceptance never reaches robot 1
    pair.deliver(a)
    pair.step()
    pair.frozen_votes[1] = dict(pair.cores[1].plan_votes())      # robot 1's reaches robot 2, its withdrawal not
    assert pair.frozen_votes[1][a.digest()] is True
    pair.until(lambda: all(c.state is State.ABORTED for c in pair.cores.values()), a.switch_time + 3.0)
    assert len(pair.events(2, "amendment_switched")) == 1      # robot 2 switched
    assert pair.events(1, "amendment_switched") == []          # robot 1 dropped it as late
    t_switch = next(t for t, d in pair.log[2] if any(e.kind == "amendment_switched" for e in d.events))
    aborts = {r: next(t for t, d in pair.log[r] if d.state is State.ABORTED) for r in (1, 2)}
    lim = pair.cores[1].settings.limits
    assert max(aborts.values()) - t_switch <= lim.start_commit_s + 3 * DT
    reasons = [e.reason for r in (1, 2) for e in pair.events(r, "abort")]
    assert any("never flies an amendment alone" in x for x in reasons), reasons


def test_an_amendment_of_another_plan_or_outside_execution_is_refused():
    pair = Pair()
    pair.until(lambda: all(c.state is State.WAITING_TAKEOFF for c in pair.cores.values()), 1.0)
    pair.t0 = pair.t - 2.0
    a = pair.amendment()
    pair.deliver(a)
    pair.step()
    for r in (1, 2):
        (rej,) = pair.events(r, "amendment_rejected")
        assert "not executing" in rej.reason
    pair2 = Pair()
    pair2.to_executing()
    pair2.until(lambda: pair2.plan_time() > 2.0, 5.0)
    b = pair2.amendment()
    other = Amendment(**{**b.__dict__, "base": "cd" * 32, "plan": None})
    pair2.deliver(other)
    pair2.step()
    for r in (1, 2):
        (rej,) = pair2.events(r, "amendment_rejected")
        assert "it amends plan cdcdcdcdcdcd" in rej.reason
