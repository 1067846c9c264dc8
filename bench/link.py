"""Benchmark of the Zenoh link on loopback (prints measured figures; no pass/fail).

0. Cost per message of the authentication (issue 11), in this process: sealing a pose
   (`Sealer.seal`: sequence, clock, HMAC-SHA256) and opening it (`Opener.open`: size, HMAC,
   freshness, sequence), and the JSON decode that follows, µs per message.
1. Pose latency, one way, between two real Zenoh sessions in this process at 50 Hz, authentication
   on (every pose sealed and checked): from `Link.publish_pose` to the `Subscription` delivering the
   decoded Pose in the receiver's asyncio loop (the path the runner sees). Target p99 <= 3 ms.
2. Pose round trip to a second *process* that echoes robot 1's poses as robot 2's (two sessions,
   two interpreters, as on two computers): RTT p50/p99 and RTT/2.
4. Under attack (issue 11): a robot's link (pose, state, correction, command and plan
   subscriptions, as a runner holds them) and a 50 Hz loop like its setpoint loop, while another
   process without the key puts 5 MB messages on every key, 50 MB ones on a pose and the plan key,
   100 MB of garbage plans and 3000 garbage commands: the loop's lateness and the peer pose's age.
5. The real runners under the same flood (issue 11's target): both `mission run` processes flying a
   plan on their mock PX4s (real MAVSDK) with the shipped peer timeouts, an attacker process (nice 19:
   on the radio it is another computer) putting a 50 MB and a 5 MB message on every key, 100 MB of
   garbage plans and 3000 garbage commands: the largest gap between setpoints arriving at each mock
   PX4 (kernel arrival stamps), against the 1.5 s before the attack. Target: no gap over 100 ms.
3. Plan delivery to a late joiner: the ground serves a signed plan of 60 s at 50 Hz; a robot opens
   its link afterwards; time from starting to open until the PlanReceiver accepted the plan.

    .venv/bin/python bench/link.py [--samples 500]
"""
from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mission.ground import GroundSigner  # noqa: E402
from mission.link.auth import generate_key_file, load_key  # noqa: E402
from mission.link.envelope import Opener, Sealer  # noqa: E402
from mission.link.messages import Pose  # noqa: E402
from mission.link.receivers import PlanReceiver  # noqa: E402
from mission.link.session import Link  # noqa: E402
from mission.ports import free_ports  # noqa: E402
from tests.fixtures.zenoh import LinkNet, make_tiny_plan  # noqa: E402
from bench.timing import ms_summary  # noqa: E402


def auth_cost(n: int = 20000) -> tuple[float, float, float, int]:
    """(seal µs, open µs, Pose.from_bytes µs, sealed bytes) per message, mean of `n`."""
    key, ke = os.urandom(32), "litter/robot1/pose"
    body = Pose(robot=1, t=time.time(), position=[1.234567, -2.345678, 3.456789], velocity=[0.1, 0.2, 0.3],
                yaw=0.5, state="executing", mode="OFFBOARD", echo_t=time.time(), echo_hold=0.004,
                offset=0.0012).to_bytes()
    sealer = Sealer(key)
    t = time.perf_counter()
    sealed = [sealer.seal(ke, body) for _ in range(n)]
    seal_us = (time.perf_counter() - t) / n * 1e6
    opener = Opener(key, ke, max_age_s=3600.0)   # the same checks; the batch takes longer than the window
    t = time.perf_counter()
    bodies = [opener.open(m)[0] for m in sealed]
    open_us = (time.perf_counter() - t) / n * 1e6
    t = time.perf_counter()
    for b in bodies:
        Pose.from_bytes(b)
    decode_us = (time.perf_counter() - t) / n * 1e6
    return seal_us, open_us, decode_us, len(sealed[0])


async def one_way(net: LinkNet, n: int, rate_hz: float = 50.0) -> tuple[list[float], list[float]]:
    """(latency until `Subscription.latest` holds the pose, latency until the loop delivered it), ms."""
    async with Link(net.settings("robot1"), "robot1") as r1, Link(net.settings("robot2"), "robot2") as r2:
        sub = r2.poses(1)
        await asyncio.sleep(0.3)
        sent: dict[int, float] = {}
        lat: list[float] = []
        lat_latest: list[float] = []

        def on_pose(p: Pose) -> None:
            now = time.monotonic()
            t_sent = sent.pop(int(p.position[0]), None)
            if t_sent is not None:
                lat.append((now - t_sent) * 1000)
                if sub.latest is p:
                    lat_latest.append((sub.received_at - t_sent) * 1000)

        sub.on_message(on_pose)
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for i in range(n):
            sent[i] = time.monotonic()
            r1.publish_pose(Pose(robot=1, t=time.time(), position=[float(i), 0.0, 2.0], velocity=[0, 0, 0], yaw=0.0,
                                 state="executing", mode="OFFBOARD"))
            t_next += period
            await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
        await asyncio.sleep(0.2)
        return lat_latest, lat


ECHO = """
import asyncio, sys, time
sys.path.insert(0, {root!r})
from tests.fixtures.zenoh import LinkNet
from mission.link.session import Link
from mission.link.messages import Pose
from pathlib import Path
import dataclasses
net = LinkNet(key_file=Path({key!r}), ports={ports!r})
async def main():
    async with Link(net.settings("robot2"), "robot2") as link:
        sub = link.poses(1)
        sub.on_message(lambda p: link.publish_pose(dataclasses.replace(p, robot=2)))
        print("ready", flush=True)
        await asyncio.sleep({seconds})
asyncio.run(main())
"""


async def round_trip(net: LinkNet, n: int, rate_hz: float = 50.0) -> list[float]:
    root = str(Path(__file__).resolve().parent.parent)
    code = ECHO.format(root=root, key=str(net.key_file), ports=net.ports, seconds=n / rate_hz + 5)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        async with Link(net.settings("robot1"), "robot1") as r1:
            sub = r1.poses(2)
            await asyncio.sleep(0.5)
            sent: dict[int, float] = {}
            rtt: list[float] = []

            def on_pose(p: Pose) -> None:
                t_sent = sent.pop(int(p.position[0]), None)
                if t_sent is not None:
                    rtt.append((time.perf_counter() - t_sent) * 1000)

            sub.on_message(on_pose)
            t_next = time.perf_counter()
            for i in range(n):
                sent[i] = time.perf_counter()
                r1.publish_pose(Pose(robot=1, t=time.time(), position=[float(i), 0.0, 2.0], velocity=[0, 0, 0],
                                     yaw=0.0))
                t_next += 1.0 / rate_hz
                await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
            await asyncio.sleep(0.2)
            return rtt
    finally:
        proc.terminate()
        proc.wait(timeout=10)


async def _ticker(lags: list[float], period: float = 0.02) -> None:
    """A 50 Hz loop like the runner's: records how late each tick wakes up (ms)."""
    t_next = time.perf_counter() + period
    while True:
        await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
        lags.append((time.perf_counter() - t_next) * 1000)
        t_next += period


async def late_joiner(net: LinkNet, repeats: int = 5) -> tuple[list[float], list[float], int, list[float]]:
    plan = make_tiny_plan(n=3000, rate_hz=50.0)
    signer = GroundSigner(load_key(net.key_file), net.prefix)
    times, after_open, lags = [], [], []
    async with Link(net.settings("ground"), "ground") as ground:
        _, signed = signer.plan(plan)
        ground.offer_plan(signed)
        for _ in range(repeats):
            t0 = time.perf_counter()
            async with Link(net.settings("robot1"), "robot1") as r1:
                t1 = time.perf_counter()
                rec = PlanReceiver(load_key(net.key_file), net.prefix, parse=None)
                r1.follow_plans(rec, robot=1)
                ticker = asyncio.create_task(_ticker(lags))
                while rec.plan is None:
                    await asyncio.sleep(0.001)
                ticker.cancel()
                times.append((time.perf_counter() - t0) * 1000)
                after_open.append((time.perf_counter() - t1) * 1000)
            await asyncio.sleep(0.3)
    return times, after_open, len(signed), lags


async def under_attack(net: LinkNet) -> tuple[list[float], list[float], dict, float]:
    """(loop lateness ms, peer pose age ms, refusal counts, attack seconds)."""
    from tests.fixtures.attacker import spawn

    p = net.prefix
    keys_ = [f"{p}/robot2/pose", f"{p}/robot1/pose", f"{p}/robot2/state", f"{p}/robot1/correction",
             f"{p}/ground/command", f"{p}/ground/plan", f"{p}/robot2/ack"]
    steps = ([{"key": k, "size": 5_000_000} for k in keys_]
             + [{"key": k, "size": 50_000_000, "fill": "{"} for k in (f"{p}/robot2/pose", f"{p}/ground/plan")]
             + [{"key": f"{p}/ground/plan", "size": 5_000_000, "count": 20}, {"key": f"{p}/ground/command",
                                                                             "garbage": 3000}])
    async with Link(net.settings("robot1"), "robot1") as r1, Link(net.settings("robot2"), "robot2") as r2:
        peer = r1.poses(2)
        r1.states(2), r1.corrections(), r1.commands_raw()
        r1.follow_plans(PlanReceiver(load_key(net.key_file), net.prefix, parse=None), robot=1)
        await asyncio.sleep(0.5)
        proc = spawn([net.endpoint("robot1")], steps)
        lat, ages = [], []
        t0 = t_next = time.perf_counter()
        try:
            while proc.poll() is None:
                t_next += 0.02
                await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
                lat.append((time.perf_counter() - t_next) * 1000)
                r2.publish_pose(Pose(robot=2, t=time.time(), position=[0.0, 0.0, 2.0], velocity=[0, 0, 0], yaw=0.0))
                if (age := peer.age()) is not None:
                    ages.append(age * 1000)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        return lat, ages, r1.refusals.totals, time.perf_counter() - t0


async def runners_under_flood(net: LinkNet, tmp: Path) -> dict:
    """Part 5: {robot: (gap during the attack s, gap in the 1.5 s before s)}, attack seconds, states."""
    from tests.fixtures.attacker import flood_steps, run_to_end
    from tests.fixtures.runner_procs import long_plan, runner_processes

    async with runner_processes(tmp, net, plan=long_plan()) as duo:
        await duo.executing()
        await asyncio.sleep(1.5)
        t_attack = time.monotonic()
        await run_to_end([net.endpoint("robot1"), net.endpoint("robot2")], flood_steps(net.prefix), nice=19)
        await asyncio.sleep(0.3)
        t_end = time.monotonic()
        gaps = {r: (duo.ap(r).largest_gap(t_attack, t_end), duo.ap(r).largest_gap(t_attack - 1.5, t_attack))
                for r in (1, 2)}
        states = {r: (duo.state(r) + (f" ({duo.reason(r)})" if duo.reason(r) else ""), duo.ap(r).mode)
                  for r in (1, 2)}
    return {"gaps": gaps, "attack_s": t_end - 0.3 - t_attack, "states": states}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=500)
    ap.add_argument("--no-runners", action="store_true", help="skip part 5 (the real runners under a flood, ~30 s)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "bench.key"
        generate_key_file(key_file)
        nodes = ("ground", "robot1", "robot2")

        def net() -> LinkNet:  # fresh ports for each part
            return LinkNet(key_file=key_file, ports=dict(zip(nodes, free_ports(3))))

        seal_us, open_us, decode_us, size = auth_cost()
        print(f"authentication per pose ({size} bytes sealed): seal {seal_us:.1f} µs + open (size, HMAC, freshness, "
              f"sequence) {open_us:.1f} µs = {seal_us + open_us:.1f} µs; then JSON decode {decode_us:.1f} µs")
        lat_latest, lat_loop = asyncio.run(one_way(net(), args.samples))
        print(f"pose latency, one way, authenticated, 2 sessions in-process, 50 Hz, publish -> Subscription.latest: "
              f"{ms_summary(lat_latest)}   target p99 <= 3 ms")
        print(f"   publish -> delivered in the receiver's asyncio loop (queue, listeners):        {ms_summary(lat_loop)}")
        rtt = asyncio.run(round_trip(net(), args.samples))
        print(f"pose round trip to another process, 50 Hz:           {ms_summary(rtt)}")
        print(f"   -> one way (RTT/2): p50 {np.percentile(rtt, 50) / 2:.3f} ms  p99 {np.percentile(rtt, 99) / 2:.3f} ms")
        times, after_open, size, lags = asyncio.run(late_joiner(net()))
        print(f"plan delivery to a late joiner ({size / 1e6:.2f} MB signed plan, 3000 samples):")
        print(f"   start of Link open -> plan accepted: {ms_summary(times)}")
        print(f"   Link open returned -> plan accepted: {ms_summary(after_open)}  (open waits up to open_delay_ms=100 "
              "for the absent robot 2)")
        print(f"   lateness of a 50 Hz loop tick meanwhile (plan checked in a worker thread): {ms_summary(lags)}")
        lat, ages, refused, attack_s = asyncio.run(under_attack(net()))
        print(f"under attack for {attack_s:.1f} s (another process, no key: 5 MB on every key, 50 MB on a pose and "
              "the plan key, 100 MB of garbage plans, 3000 garbage commands):")
        print(f"   lateness of a 50 Hz loop tick: {ms_summary(lat)}   (target: no gap over 100 ms)")
        print(f"   age of the peer's newest pose:  {ms_summary(ages)}")
        print(f"   refused: {', '.join(f'{n} {what}' for what, n in sorted(refused.items(), key=lambda x: -x[1]))}")
        if not args.no_runners:
            out = asyncio.run(runners_under_flood(net(), Path(tmp) / "runners"))
            print(f"real runners (own processes, mock PX4s, shipped peer timeouts) under a flood of {out['attack_s']:.1f} s "
                  "(50 MB + 5 MB on every key, 100 MB of garbage plans, 3000 garbage commands; attacker at nice 19):")
            for r, (gap, quiet) in out["gaps"].items():
                st, mode = out["states"][r]
                print(f"   robot{r}: largest setpoint gap at its PX4 {gap * 1e3:.0f} ms (1.5 s before the attack: "
                      f"{quiet * 1e3:.0f} ms); then {st}, {mode}   target: no gap over 100 ms")
    print(f"(cpu count {os.cpu_count()}, python {sys.version.split()[0]}, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())})")


if __name__ == "__main__":
    main()
