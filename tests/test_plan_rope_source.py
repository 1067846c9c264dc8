"""The plan is the one source of the rope's constants (issue 12): the leader's servo and robot 1's
estimator take the rope's length from the held plan (the robot config's value, when it states one,
is only a check: tests/test_plan_rules.py and tests/test_plan_push_both.py show a plan for another
rope refused naming both values)."""
import dataclasses
import logging
import multiprocessing
import threading
import time
from pathlib import Path

import numpy as np

from mission.leader import LeaderStep
from mission.runner_core import State
from mission.runner_perception import Scene, SceneSlot, run_frames
from mission.servo import ServoSettings, ShapeServo
from perception.pipeline import FilteredPipeline, RopeEstimate
from perception.settings import PerceptionSettings
from planner.scenario import load_scenario
from planner.shape import plan_scenario

DATA = Path(__file__).parent / "data"


def test_the_leaders_servo_takes_the_rope_length_of_the_plan():
    plan = plan_scenario(load_scenario(DATA / "sim_channel_short.yaml"))
    leader = LeaderStep(ShapeServo(ServoSettings(), 2.8), peer_freeze_after=0.3)
    longer = dataclasses.replace(plan, rope_length=3.0)
    est = RopeEstimate(t=100.5, a=float(plan.a[0]), b=float(plan.a[0] * plan.d[0]), psi=float(plan.psi[0]), ok=True)
    out = leader.step(100.5, est, State.EXECUTING, 100.0, longer, True, 0.05)
    assert out is not None and leader.servo.rope_length == 3.0


def test_the_scene_carries_the_plans_rope_to_the_estimator_process():
    slot = SceneSlot(multiprocessing.get_context("spawn"))
    slot.write(Scene(1.0, np.zeros(3), 0.0, np.ones(3), 0.12, 3.1))
    assert slot.read().rope_length == 3.1
    slot.write(Scene(2.0, np.zeros(3), 0.0, None, 0.12))
    assert np.isnan(slot.read().rope_length)            # before a plan: the config's value serves


def test_the_estimator_is_rebuilt_with_the_plans_rope(caplog):
    pipeline = FilteredPipeline(PerceptionSettings(rope_length=2.8))
    stop = threading.Event()
    seen = []

    def read():
        if len(seen) >= 3:
            stop.set()
        seen.append(time.monotonic())
        return None                     # no frame: only the rebuild is exercised

    with caplog.at_level(logging.INFO, logger="mission.runner_perception"):
        run_frames(read, pipeline, 200.0, stop, time.time, lambda raw, f: None, lambda: 0, "test",
                   rope_of=lambda: 3.0)
    assert "test: rope length 3.000 m from the plan (was 2.800 m)" in caplog.text
    assert caplog.text.count("from the plan") == 1      # once, not every frame
