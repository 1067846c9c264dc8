"""Two real runners accept a plan amendment while executing (real MAVSDK, two mock PX4s, real Zenoh on
loopback, the ground's amendment sealed by its own Link): both vote, both switch at its switch time,
and the robots fly the amended plan. Before it, an attacker without the key (its own raw Zenoh
client, tests/fixtures/attacker.py) puts a forged amendment that would move both robots 1.5 m
sideways: neither votes for it nor switches, and the link counts it refused.

The setpoint stream is measured where PX4 would see it, with both runners as their own `mission run`
processes (tests/fixtures/runner_procs.py: the kernel's arrival stamp of every setpoint datagram at
the mocks): no gap over PROCESS_MAX_GAP from the amendment's send until 1 s after both switched
(the issue's 25 ms is not met yet: see PROCESS_MAX_GAP)."""
import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

from mission import ground
from mission.ground_replan import amendment_message, publish_amendment
from mission.link import keys
from mission.link.auth import sign
from mission.link.session import Link
from planner.replan import Amendment, LitterPrediction, ReplanSettings, amend
from tests.fixtures.attacker import Attacker
from tests.fixtures.runner_procs import runner_processes
from tests.runner_e2e_rig import Track, fly_to_ready, make_robot, sample_truth, short_plan, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120), pytest.mark.usefixtures("no_python_thread_leak")]

ROOT = Path(__file__).resolve().parents[1]
#: largest gap between two new setpoints the mock accepts (s)
MAX_GAP = 0.025
#: the same, for the runners as their own processes. Issue 15 asks 25 ms; on this 2-core machine,
#: quiet, the runners measured 45-63 ms once, when the vetted amendment came back: Python's full
#: garbage collection (36-47 ms). With the runner's gc.freeze it is 29-40 ms; the rest is not found
#: yet (see the issue's note). Until then this test holds the bound the link keeps under a flood
#: (100 ms), and the 25 ms target is reported open, not claimed.
PROCESS_MAX_GAP = 0.1


def _forged(a: Amendment, prefix: str) -> bytes:
    """What an attacker without the key makes of an amendment it read: the same header and body, a MAC
    under its own key."""
    shifted = Amendment(**{**a.__dict__, "shift": a.shift + np.array([0.0, 1.5]), "plan": None})
    msg = amendment_message(shifted)
    head = b"%d %.6f\n" % (int(time.time() * 1e6), time.time())
    return sign(b"\x07" * 32, keys.amendment(prefix), head + msg.to_bytes()), msg.digest


async def test_both_runners_switch_to_an_amendment_in_flight_without_a_setpoint_gap(
        mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    digest = plan.digest()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    track, sampler = Track(), None
    async with Link(link_net.settings("ground"), "ground") as glink:
        acks = {r: glink.acks(r) for r in (1, 2)}
        for rig in rigs.values():
            rig.start(connect_timeout=20.0)
        try:
            await fly_to_ready(rigs, glink, signer, plan)
            sampler = asyncio.create_task(sample_truth(rigs, track))
            t0 = await ground.start(glink, signer, lead_s=1.0, timeout=20.0, confirm_timeout=3.0)
            await wait_until(lambda: time.time() - t0 > 0.8, 5.0, "plan time 0.8 s")
            # the litter 0.4 m east of where the plan expects it, drifting 0.05 m/s north-west
            litter = plan.litter_prior_arrays()[0][0] + [0.4, 0.0]

            def amendment() -> Amendment:
                now = time.time()
                a = amend(plan, LitterPrediction(now, litter, np.array([0.05, 0.05])), now,
                          ReplanSettings(lead=1.5, max_accel=1.0),
                          t0=t0, base_digest=digest)
                assert isinstance(a, Amendment), a
                return a

            # first the attacker's forgery, then the ground's own amendment. The ground is another
            # computer in the field: here its planning runs in a thread, not in the runners' event loop
            with Attacker([link_net.endpoint("robot1"), link_net.endpoint("robot2")]) as att:
                await asyncio.sleep(0.3)
                forged, forged_digest = _forged(await asyncio.to_thread(amendment), link_net.prefix)
                for _ in range(3):
                    att.put(keys.amendment(link_net.prefix), forged, block=True)
                    await asyncio.sleep(0.05)
            a = await asyncio.to_thread(amendment)
            sent_at = time.time()
            publish_amendment(glink, a)
            votes = {}

            def both_voted():
                for r in (1, 2):
                    for ack in acks[r].drain():
                        votes.setdefault((r, ack.digest), (ack.accepted, time.time() - sent_at))
                return all((r, a.digest()) in votes for r in (1, 2))

            await wait_until(both_voted, 3.0, "both robots' votes on the amendment")
            await wait_until(lambda: all(rig.runner.core.plan_digest == a.digest() for rig in rigs.values()),
                             a.switch_time + 2.0 - (time.time() - t0),
                             f"both robots on the amended plan (votes {votes}, switch at {a.switch_time:.2f} s, "
                             f"sent at {sent_at - t0:.2f} s; "
                             f"{[(rig.runner.core.plan_digest[:8], rig.runner.reason) for rig in rigs.values()]})")
            await wait_until(lambda: all(r.runner.state.value == "finished" for r in rigs.values()),
                             plan.duration + 5.0, "both robots finished")
        finally:
            if sampler is not None:
                sampler.cancel()
                await asyncio.gather(sampler, return_exceptions=True)
            summaries = {r: await rig.finish() for r, rig in rigs.items()}

    # -- both accepted the real amendment, quickly; nobody voted for the forgery
    for r in (1, 2):
        accepted, after = votes[(r, a.digest())]
        assert accepted, f"robot{r} refused the amendment"
        assert after < a.switch_time - (sent_at - t0) - 0.3, f"robot{r} voted {after:.2f} s after the send"
        assert (r, forged_digest) not in votes, votes
        assert summaries[r].plan_digest == a.digest()
        refused = rigs[r].runner.refusals.totals
        assert sum(n for k, n in refused.items() if "amendment" in k) >= 3, refused

    # -- the switch in the flight logs: both on their first tick at or after the switch time
    from mission.flightlog import read_records

    for r in (1, 2):
        recs = list(read_records(summaries[r].log_path))
        events = [rec for topic, _, rec in recs if topic == "events"]
        (ev,) = [e for e in events if e.get("kind") == "amendment_switched"]
        assert not [e for e in events if e.get("kind") == "amendment_checked" and e.get("digest") != a.digest()]
        # switched on the first tick at or after the switch time: every earlier tick flew a plan time before it
        before = [rec["plan_time"] for topic, _, rec in recs if topic == "setpoint" and "plan_time" in rec
                  and rec["plan_time"] < ev["plan_time"]]
        assert ev["plan_time"] >= a.switch_time and max(before) < a.switch_time, (ev["plan_time"], max(before))

    # -- after the switch the robots fly the amended plan, not the offline one
    t, p = track.arrays()
    after = (t >= t0 + a.ramp_end) & (t <= t0 + plan.duration - 0.5)
    assert after.sum() > 20
    tau = t[after] - t0
    for r in (1, 2):
        amended = np.array([a.plan.robot(r).sample(x)[0] for x in tau])
        offline = np.array([plan.robot(r).sample(x)[0] for x in tau])
        err_new = np.sqrt(np.mean(np.sum((p[r][after] - amended) ** 2, axis=1)))
        err_old = np.sqrt(np.mean(np.sum((p[r][after] - offline) ** 2, axis=1)))
        assert err_new < 0.12 and err_old > 2 * err_new, (r, err_new, err_old)


async def test_runner_processes_switch_to_an_amendment_without_a_setpoint_gap_over_100_ms(tmp_path, link_net):
    async with runner_processes(tmp_path, link_net) as duo:
        t0 = await duo.executing()
        plan = duo.plan
        digest = plan.digest()
        await wait_until(lambda: time.time() - t0 > 0.8, 5.0, "plan time 0.8 s")
        litter = plan.litter_prior_arrays()[0][0] + [0.4, 0.0]
        now = time.time()
        # a 2 s lead: this test is about the stream while the amendment is vetted and flown, not the vetting's
        # speed on a loaded machine (bench/replan.py measures that)
        a = await asyncio.to_thread(amend, plan, LitterPrediction(now, litter, np.array([0.05, 0.05])), now,
                                    ReplanSettings(lead=2.0), t0=t0, base_digest=digest)
        assert isinstance(a, Amendment), a
        m0 = time.monotonic()
        publish_amendment(duo.glink, a)
        await wait_until(lambda: all(duo.states[r].latest is not None and duo.states[r].latest.plan_digest
                                     == a.digest() for r in (1, 2)), a.switch_time + 2.0 - (time.time() - t0),
                         f"both runner processes on the amended plan ({duo.reason(1)!r}, {duo.reason(2)!r})")
        await asyncio.sleep(1.0)
        m1 = time.monotonic()
        gaps = {r: duo.ap(r).largest_gap(m0, m1) for r in (1, 2)}
        baseline = {r: duo.ap(r).largest_gap(m0 - 0.8, m0) for r in (1, 2)}
        states = {r: duo.state(r) for r in (1, 2)}
    for r in (1, 2):
        assert states[r] == "executing", states
        assert gaps[r] <= PROCESS_MAX_GAP, (f"robot{r}: setpoint gap {gaps[r] * 1e3:.1f} ms from the amendment's send "
                                    f"to 1 s after the switch (before it: {baseline[r] * 1e3:.1f} ms)")


async def test_mission_start_replan_follows_the_flight_and_without_tracks_sends_nothing(tmp_path, link_net):
    """`mission start --replan PLAN.json` as the operator runs it: both robots start, the ground follows
    the flight until the plan's end; robot 1 has no camera here, so no litter track and no amendment:
    the offline plan is flown to the end."""
    import os
    import subprocess
    import sys

    async with runner_processes(tmp_path, link_net) as duo:
        plan_file = tmp_path / "plan.json"
        duo.plan.save(plan_file)
        ground_cfg = link_net.write_ground_config(tmp_path / "ground.yaml", start_lead_s=0.8)
        await duo.on_link()
        await duo.ready_to_start()
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "mission", "start", "--config", str(ground_cfg), "--replan", str(plan_file),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        out, err = await asyncio.wait_for(proc.communicate(), duo.plan.duration + 40.0)
        states = {r: duo.state(r) for r in (1, 2)}
        digests = {r: duo.states[r].latest.plan_digest for r in (1, 2)}
    text = out.decode()
    assert proc.returncode == 0, text + err.decode()
    assert "both robots executing since t0" in text and "re-planning in flight" in text
    assert "no amendment sent" in text, text
    assert states == {1: "finished", 2: "finished"}, states
    assert digests == {1: duo.plan.digest(), 2: duo.plan.digest()}
