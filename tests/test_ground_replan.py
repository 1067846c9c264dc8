"""The ground's replanner in flight (mission/ground_replan.py, pure): nothing without tracks; one
amendment in flight at a time; its base moves on only once both robots fly it; a refused or
unflown one is forgotten and the base stays; and the flight-log side (mission/sim/replan_report.py):
the plan flown is recomposed from robot 1's log, and the litter figure is drawn."""
from functools import lru_cache

import numpy as np

from mission.ground_replan import GroundReplanner, amendment_message
from mission.link.messages import AmendmentMessage
from mission.sim.replan_report import amendment_switches, flown_plan, litter_estimates, write_litter_figure
from planner.replan import Amendment, LitterPrediction
from planner.scenario import load_scenario
from planner.shape import plan_scenario

T0 = 1_700_000_000.0


@lru_cache(maxsize=None)
def river():
    plan = plan_scenario(load_scenario("config/scenarios/river.yaml"))
    return plan, plan.digest()


class Track:
    """A tracker's track (mission/litter_tracker.py LitterTrack interface)."""

    def __init__(self, xy, v=(-0.3, 0.0), t=T0, id=0):
        self.id, self.t = id, t
        self.xy, self.v = np.asarray(xy, float), np.asarray(v, float)

    def predict(self, t):
        return self.xy + self.v * (t - self.t), np.eye(2) * 0.01


def test_without_tracks_nothing_is_ever_sent():
    plan, digest = river()
    g = GroundReplanner(plan, digest, T0)
    assert all(g.step(T0 + k * 0.1, [], {1: digest, 2: digest}) is None for k in range(50))
    assert g.sent == []


def test_one_amendment_in_flight_then_the_base_moves_on_once_both_fly_it():
    plan, digest = river()
    g = GroundReplanner(plan, digest, T0)
    now = T0 + 2.0
    drift = Track([2.0, 0.6], t=now)       # 2 m upstream of the prior, 0.6 m west, drifting down at 0.3 m/s
    a = g.step(now, [drift], {1: digest, 2: digest})
    assert isinstance(a, Amendment) and a.base == digest
    assert g.step(now + 1.5, [drift], {1: digest, 2: digest}) is None          # in flight: nothing more
    # both robots report the amendment's digest: it is the base now, and the same estimate needs nothing
    t = T0 + a.switch_time + 0.1
    assert g.step(t, [drift], {1: a.digest(), 2: a.digest()}) is None
    assert g.digest == a.digest() and g.flown == [a]
    assert g.last_refusal is not None and g.last_refusal.kind == "on_course"
    # a later estimate 0.3 m further west: a second amendment, on the first
    b = g.step(t + 2.0, [Track([2.0, 0.9], t=now)], {1: a.digest(), 2: a.digest()})
    assert isinstance(b, Amendment) and b.base == a.digest()
    msg = AmendmentMessage.from_bytes(amendment_message(b).to_bytes())
    assert msg.digest == b.digest() and Amendment.from_dict(msg.amendment).digest() == b.digest()


def test_a_refused_or_unflown_amendment_is_forgotten_and_the_base_stays():
    plan, digest = river()
    g = GroundReplanner(plan, digest, T0, min_interval=0.5)
    now = T0 + 2.0
    a = g.step(now, [Track([2.0, 0.6], t=now)], {1: digest, 2: digest})
    assert a is not None
    b = g.step(now + 0.6, [Track([2.0, 0.6], t=now)], {1: digest, 2: digest}, refused=[a.digest()])
    assert g.digest == digest                            # robot 2 refused: the base stays the offline plan
    assert b is not None and b.base == digest            # and the next estimate is tried on it
    # never flown (its switch passed): forgotten too
    c = g.step(T0 + b.switch_time + 1.5, [Track([2.0, 0.6], t=now)], {1: digest, 2: digest})
    assert g.digest == digest and (c is None or c.base == digest)


def test_flown_plan_and_figure_from_robot_ones_log(tmp_path):
    plan, digest = river()
    g = GroundReplanner(plan, digest, T0)
    now = T0 + 2.0
    a = g.step(now, [Track([2.0, 0.6], t=now)], {1: digest, 2: digest})
    logs = {1: [("events", T0 + a.switch_time, {"kind": "amendment_switched", "plan_time": a.switch_time + 0.01,
                                                 "amendment": a.to_dict(), "digest": a.digest()}),
                ("litter_tracks", now, {"t": now, "tracks": [{"id": 0, "t": now, "xy": [2.0, 0.6]}]}),
                ("events", now, {"kind": "amendment_rejected", "digest": "ab" * 32})]}
    (sw,) = amendment_switches(logs)
    assert sw[1].digest() == a.digest()
    flown = flown_plan(plan, logs)
    assert np.allclose(flown.hook, a.plan.hook)
    tracks = litter_estimates(logs, T0)
    assert np.allclose(tracks[0][1], [[2.0, 0.6]]) and np.allclose(tracks[0][0], [2.0])
    t = np.linspace(0.0, plan.duration, 200)
    truth = np.column_stack([2.0 - 0.3 * t, np.full_like(t, 0.6)])
    path = write_litter_figure(tmp_path / "replan.png", plan, flown, [sw], tracks, t, truth)
    assert path.stat().st_size > 10_000
    # the flown plan's hook meets the litter where the offline one misses it
    k = int(round(a.catch_time * plan.rate_hz))
    pred = LitterPrediction(a.litter_t, a.litter_xy, a.litter_v).predict(a.catch_time)[0]
    assert np.linalg.norm(flown.hook[k, :2] - pred) < 1e-6 < np.linalg.norm(plan.hook[k, :2] - pred) - 0.3
