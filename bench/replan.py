"""Re-planning in flight: its cost and its latency (docs/decisions.md: where the replanner runs).

    .venv/bin/python bench/replan.py

1. Cost, per shipped water scenario (water_channel, river), 30 runs each:
   - ground: `planner.replan.amend` (re-aim + shape planner on the rest of the plan), wall and CPU time;
   - each robot: `mission.amendments.vet` (compose the amended plan + every plan rule with
     config/robot1.yaml's limits), wall and CPU time -- what a robot pays per amendment wherever the
     replanner runs;
   - the amendment message's size on the link.
2. Latency over the real link (three Zenoh sessions on loopback, the real `AmendmentIntake` of each
   robot with its spawned worker process): from the moment the ground has a litter estimate to both
   robots' votes back at the ground = the amendment is committed; it takes effect at its switch time,
   `ReplanSettings.lead` after the estimate. 20 rounds; also the one-way hop (half an ack round trip).
"""
from __future__ import annotations

import asyncio
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.timing import ms_summary  # noqa: E402

from mission.amendments import vet  # noqa: E402
from mission.config import RobotConfig  # noqa: E402
from mission.ground_replan import amendment_message, publish_amendment  # noqa: E402
from mission.link.messages import PlanAck  # noqa: E402
from mission.runner_core import State  # noqa: E402
from planner.replan import Amendment, LitterPrediction, amend  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from planner.shape import plan_scenario  # noqa: E402

SCENARIOS = ("water_channel", "river")


def _prediction(plan, t: float, k: int) -> LitterPrediction:
    """A piece 0.3-0.7 m off the plan's prior, drifting as in the river."""
    rng = np.random.default_rng(k)
    xy = plan.litter_prior_arrays()[0][0] + rng.uniform(-0.5, 0.5, 2) + [0.3, 0.0]
    return LitterPrediction(t, xy, np.array([-0.05, 0.02]), np.eye(2) * 0.01)


def cost() -> None:
    cfg = RobotConfig.load(ROOT / "config" / "robot1.yaml")
    core = cfg.core_settings()
    for name in SCENARIOS:
        plan = plan_scenario(load_scenario(ROOT / "config" / "scenarios" / f"{name}.yaml"))
        digest = plan.digest()
        wall, cpu, vwall, vcpu, size = [], [], [], [], []
        refusals = 0
        for k in range(30):
            c, w = time.process_time(), time.perf_counter()
            a = amend(plan, _prediction(plan, 2.0, k), 2.0, base_digest=digest)
            wall.append((time.perf_counter() - w) * 1e3)
            cpu.append((time.process_time() - c) * 1e3)
            if not isinstance(a, Amendment):
                refusals += 1
                continue
            msg = amendment_message(a)
            size.append(len(msg.to_bytes()))
            c, w = time.process_time(), time.perf_counter()
            v = vet(msg.amendment, msg.digest, plan, digest, 1, core.limits, core.rope_constants)
            vwall.append((time.perf_counter() - w) * 1e3)
            vcpu.append((time.process_time() - c) * 1e3)
            assert v.passed, v.refusals
        print(f"{name}: {plan.n} samples ({plan.duration:.0f} s), {refusals} of 30 predictions needed no amendment")
        print(f"  ground amend  wall {ms_summary(wall)}")
        print(f"                cpu  {ms_summary(cpu)}")
        print(f"  robot vet     wall {ms_summary(vwall)}")
        print(f"                cpu  {ms_summary(vcpu)}")
        print(f"  message       {int(np.median(size))} bytes")


async def latency(rounds: int = 20) -> None:
    import tempfile

    from mission.link.auth import generate_key_file
    from mission.link.session import Link
    from mission.link.settings import LinkSettings
    from mission.ports import free_ports
    from mission.runner_amend import AmendmentIntake

    plan = plan_scenario(load_scenario(ROOT / "config" / "scenarios" / "river.yaml"))
    digest = plan.digest()
    cfg = RobotConfig.load(ROOT / "config" / "robot1.yaml")
    core_settings = cfg.core_settings()
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "link.key"
        generate_key_file(key_file)
        nodes = ("ground", "robot1", "robot2")
        ports = dict(zip(nodes, free_ports(3)))
        ep = {n: f"tcp/127.0.0.1:{p}" for n, p in ports.items()}

        def settings(n):
            return LinkSettings(prefix="bench", listen=(ep[n],), connect=tuple(ep[m] for m in nodes if m != n),
                                key_file=key_file, open_delay_ms=100)

        async with Link(settings("ground"), "ground") as g, Link(settings("robot1"), "robot1") as r1, \
                Link(settings("robot2"), "robot2") as r2:
            robots = {1: r1, 2: r2}
            intakes = {r: AmendmentIntake(r, core_settings.limits, core_settings.rope_constants) for r in robots}
            for r, link in robots.items():
                intakes[r].start(link)
            acks = {r: g.acks(r) for r in robots}
            await asyncio.sleep(2.5)            # sessions connected, the workers spawned and warm
            t0 = time.time() - 2.0
            cores = {r: SimpleNamespace(state=State.EXECUTING, plan=plan, plan_digest=digest) for r in robots}
            total, hop, amend_ms = [], [], []
            try:
                for k in range(rounds):
                    t_obs = time.time()          # the ground has the litter estimate
                    a = amend(plan, _prediction(plan, t_obs, k), t_obs, t0=t0, base_digest=digest)
                    amend_ms.append((time.time() - t_obs) * 1e3)
                    if not isinstance(a, Amendment):
                        continue
                    publish_amendment(g, a)
                    t_pub, got = time.time(), {}
                    while len(got) < 2 and time.time() - t_pub < 5.0:
                        for r, link in robots.items():
                            v = intakes[r].poll(cores[r])
                            if v is not None:
                                link.publish_ack(PlanAck(r, v.digest) if v.passed
                                                 else PlanAck.rejection(r, v.digest, None, v.refusals))
                        for r in robots:
                            for ack in acks[r].drain():
                                if ack.digest == a.digest():
                                    got.setdefault(r, time.time())
                        await asyncio.sleep(0.002)
                    if len(got) == 2:
                        total.append((max(got.values()) - t_obs) * 1e3)
                    # the one-way hop: an ack from robot 1 with nothing to compute
                    t = time.time()
                    r1.publish_ack(PlanAck(1, "0" * 64))
                    while not any(x.digest == "0" * 64 for x in acks[1].drain()) and time.time() - t < 2.0:
                        await asyncio.sleep(0.0005)
                    hop.append((time.time() - t) * 1e3)
                    await asyncio.sleep(0.1)
            finally:
                for it in intakes.values():
                    it.close()
                for s in acks.values():
                    s.close()
    print("latency over the link (loopback, river plan, both robots' workers):")
    print(f"  ground amend                       {ms_summary(amend_ms)}")
    print(f"  estimate -> both votes at ground   {ms_summary(total)}")
    print(f"  one hop (publish -> delivered)     {ms_summary(hop)}")


def main() -> None:
    cost()
    asyncio.run(latency())


if __name__ == "__main__":
    main()
