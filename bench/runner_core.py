"""Benchmark of the runner's pure core and its flight log (prints measured figures; no pass/fail).

1. `RunnerCore.tick` while executing a 60 s plan at 50 Hz (real `planner.plan.Plan`, corrections
   live, peer fresh): the per-tick cost of state logic + safety rules + setpoint + log records.
   Target on a Raspberry Pi 4: well below the 20 ms tick (p99 <= 2 ms).
2. Plan acceptance (the one-off plan rules, mission/plan_rules.py, over the whole plan, and `Plan.digest()`).
3. `FlightLog.log_many` of one tick's records (telemetry, peer, setpoint, correction) with the
   default 0.5 s flush: mean and p99 per tick, and the bytes per second of flight.

    .venv/bin/python bench/runner_core.py [--ticks 3000]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mission.flightlog import FlightLog  # noqa: E402
from mission.observation import Observation, Prepare, Start  # noqa: E402
from mission.plan_rules import PlanArrays  # noqa: E402
from mission.runner_core import RunnerCore, State  # noqa: E402
from bench.timing import ms_summary  # noqa: E402
from tests.runner_helpers import LinePlan, correction, peer, real_plan, settings, telemetry  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=3000)
    args = ap.parse_args()
    dt = 0.02
    line = LinePlan(start=(0, 0, 2), velocity=(0.1, 0, 0), duration=60.0)
    plan = real_plan(line)
    votes = {plan.digest(): True}          # robot 2 passed the plan too: robot 1 holds it
    core = RunnerCore(settings())
    t = 1000.0
    pos = np.array([-1.0, 1.0, 2.0])
    mode = "POSCTL"

    def obs(commands=(), mode="OFFBOARD", p=None):
        p2 = plan.robot2.sample(max(t - (core.t0 or t), 0.0))[0]
        return Observation(telemetry(pos if p is None else p, flight_mode=mode), peer(p2, state=core.state.value), True,
                           peer_clock_offset=0.0, correction=correction([0.05, -0.02, 0.0]),
                           commands=tuple(commands), plan=plan, peer_plan_votes=votes)

    t_plan = time.perf_counter()
    core.tick(t, obs(mode=mode))
    t_plan = (time.perf_counter() - t_plan) * 1e3
    t_digest = time.perf_counter()
    plan.digest()
    t_digest = (time.perf_counter() - t_digest) * 1e3
    assert core.state is State.WAITING_TAKEOFF
    t_check = time.perf_counter()
    core.supervisor.check_plan(PlanArrays.of(plan), 1)
    t_check = (time.perf_counter() - t_check) * 1e3
    t += dt
    d = core.tick(t, obs([Prepare()], mode=mode))
    while core.state is not State.READY:
        t += dt
        pos = d.setpoint.position
        d = core.tick(t, obs())
    t += dt
    core.tick(t, obs([Start(t + 0.1)]))
    ticks, logs = [], []
    with tempfile.TemporaryDirectory() as tmp:
        with FlightLog(tmp, prefix="bench") as log:
            for _ in range(args.ticks):
                t += dt
                o = obs()
                a = time.perf_counter()
                d = core.tick(t, o)
                b = time.perf_counter()
                log.log_many(t, d.log)
                c = time.perf_counter()
                ticks.append((b - a) * 1e3)
                logs.append((c - b) * 1e3)
                if d.setpoint is not None:
                    pos = d.setpoint.position
            path = log.path
        size = os.path.getsize(path)
    assert core.state in (State.EXECUTING, State.FINISHED), core.state
    print(f"RunnerCore.tick (executing, 50 Hz plan of 60 s): {ms_summary(ticks)}")
    print(f"plan acceptance on the first tick: {t_plan:.1f} ms = Plan.digest() ({t_digest:.1f} ms) + "
          f"the plan rules over {plan.n} samples ({t_check:.2f} ms) + the rest")
    print(f"FlightLog.log_many per tick ({len(d.log)} records): {ms_summary(logs)}")
    print(f"flight log size: {size / 1e3:.0f} kB for {args.ticks * dt:.0f} s = {size / (args.ticks * dt) / 1e3:.1f} kB/s")


if __name__ == "__main__":
    main()
