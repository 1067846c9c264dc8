"""The link over real Zenoh sessions on 127.0.0.1 (free ports, multicast scouting off)."""
import asyncio
import logging
import time

import pytest

from mission.link import keys
from mission.link.auth import sign
from mission.link.messages import Correction, PlanMessage, Pose, State
from mission.link.receivers import CommandReceiver, PlanReceiver
from mission.link.session import Link
from mission.ground import GroundSigner, PlanRejected, RobotTimeout, push_plan
from tests.fixtures.zenoh import make_tiny_plan

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("no_thread_leak")]


def _pose(robot, x=0.0):
    return Pose(robot=robot, t=time.time(), position=[x, 1.0, 2.0], velocity=[0.0, 0.0, 0.0], yaw=0.5,
                state="executing", mode="OFFBOARD")


async def _until(pred, timeout=3.0):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


async def test_poses_both_ways_corrections_and_liveliness(link_net):
    async with Link(link_net.settings("robot1"), "robot1") as r1, Link(link_net.settings("robot2"), "robot2") as r2:
        assert r1.session is not None
        await _until(lambda: "robot2" in r1.alive and "robot1" in r2.alive)
        from1, from2, corr = r2.poses(1), r1.poses(2), r2.corrections()
        bad = r2.poses(1)
        await asyncio.sleep(0.05)  # subscriptions declared on the peer
        for i in range(5):
            r1.publish_pose(_pose(1, x=i))
            r2.publish_pose(_pose(2, x=10 + i))
            r1.publish_correction(Correction(t=time.time(), seq=i, dp=[0.01 * i, 0.0, 0.0]))
        await _until(lambda: from1.count == 5 and from2.count == 5 and corr.count == 5)
        assert [p.position[0] for p in from1.drain()] == [0, 1, 2, 3, 4]
        assert from2.latest.position[0] == 14 and from2.latest.robot == 2
        assert [c.seq for c in corr.drain()] == list(range(5))
        assert from1.age() < 1.0
        # a pose claiming to be robot 2 on robot 1's key (sealed with the key), and garbage, are
        # dropped, not delivered, and counted by kind
        r1._put_sealed(keys.pose(link_net.prefix, 1), _pose(2).to_bytes(), realtime=True)
        r1._publisher(keys.pose(link_net.prefix, 1), realtime=True).put(b"garbage")
        await _until(lambda: bad.rejected == 2)
        assert bad.count == 5
        assert r2.refusals.totals == {"invalid poses": 2, "unsigned poses": 2}   # `from1` and `bad` both saw them
        left = []
        r1.on_alive_change(lambda node, alive: left.append((node, alive, time.monotonic())))
        t_close = time.monotonic()
        await r2.__aexit__(None, None, None)            # robot 2's session closes (as at process exit)
        assert r2.session is None
        await _until(lambda: "robot2" not in r1.alive, timeout=2.0)
        assert left[0][:2] == ("robot2", False)
        print(f"leave seen after {1000 * (left[0][2] - t_close):.1f} ms")


async def _robot(link_net, i, answer=None, **kw):
    link = Link(link_net.settings(f"robot{i}"), f"robot{i}")
    await link.__aenter__()
    receiver = PlanReceiver(link_net.key, link_net.prefix, **kw)
    link.follow_plans(receiver, robot=i, answer=answer)
    return link, receiver


async def test_push_acks_by_digest_late_joiner_and_restart(link_net):
    signer = GroundSigner(link_net.key, link_net.prefix)
    plan = make_tiny_plan()
    links = []
    try:
        r1, rec1 = await _robot(link_net, 1, parse=None)
        links.append(r1)
        async with Link(link_net.settings("ground"), "ground") as ground:
            await _until(lambda: "robot1" in ground.alive)
            await asyncio.sleep(0.05)
            result = await push_plan(ground, plan, signer, timeout=3.0, robots=(1,))
            assert result.digest == PlanMessage.create(0, plan).digest and set(result.ack_s) == {1}
            assert rec1.plan == plan and rec1.digest == result.digest
            # robot 2 starts after the push: it gets the plan by querying, parsed as a planner Plan
            t_open = time.monotonic()
            r2, rec2 = await _robot(link_net, 2)
            links.append(r2)
            await _until(lambda: rec2.digest == result.digest)
            print(f"late joiner got the plan {1000 * (time.monotonic() - t_open):.0f} ms after opening")
            from planner.plan import Plan
            assert isinstance(rec2.plan, Plan) and rec2.plan.digest() == result.digest
        # the ground is gone; robot 2 restarts: robot 1's copy of the signed plan serves it
        await r2.__aexit__(None, None, None)
        links.remove(r2)
        r2, rec2 = await _robot(link_net, 2, parse=None)
        links.append(r2)
        await _until(lambda: rec2.digest == result.digest)
        assert rec2.counter == result.counter and rec2.plan == plan
    finally:
        for link in links:
            await link.__aexit__(None, None, None)


async def test_bad_plans_over_the_link_are_refused_and_the_plan_kept(link_net, caplog):
    signer = GroundSigner(link_net.key, link_net.prefix)
    r1, rec1 = await _robot(link_net, 1, parse=None)
    try:
        async with Link(link_net.settings("ground"), "ground") as ground:
            await _until(lambda: "robot1" in ground.alive)
            await asyncio.sleep(0.05)
            good = await push_plan(ground, make_tiny_plan(d=1.4), signer, timeout=3.0, robots=(1,))
            plan_key = keys.plan(link_net.prefix)
            newer = PlanMessage.create(signer.counter.next() + 10, make_tiny_plan(d=1.6)).to_bytes()
            _, replay = signer.plan(make_tiny_plan(d=1.6))
            caplog.clear()
            with caplog.at_level(logging.WARNING, logger="mission.link.receivers"):
                ground.put_signed(plan_key, newer)                                         # unsigned
                ground.put_signed(plan_key, sign(bytes(32), plan_key, newer))              # wrong key
                tampered = bytearray(sign(link_net.key, plan_key, newer))
                tampered[-3] ^= 1
                ground.put_signed(plan_key, bytes(tampered))                               # tampered
                ground.put_signed(plan_key, replay)                                        # accepted: newest
                ground.put_signed(plan_key, replay)                                        # same again: duplicate
                old = PlanMessage.create(good.counter - 1, make_tiny_plan(d=1.7)).to_bytes()
                ground.put_signed(plan_key, sign(link_net.key, plan_key, old))             # older
                # forgeries stop in Zenoh's thread (counted, one log line per interval); the older plan
                # is refused by the receiver
                await _until(lambda: r1.refusals.totals == {"unsigned plans": 1, "forged plans": 2}
                             and "older" in caplog.text)
            assert rec1.plan == make_tiny_plan(d=1.6)
            assert rec1.counter > good.counter
    finally:
        await r1.__aexit__(None, None, None)


async def test_a_plan_the_robot_cannot_read_is_rejected_with_the_reason(link_net):
    """Authentic and new, but invalid for planner.plan.Plan: the push fails at once, naming the
    robot and the offending key (not a timeout telling the team to read the robot's log)."""
    signer = GroundSigner(link_net.key, link_net.prefix)
    r1, rec1 = await _robot(link_net, 1)                   # the real parser: Plan.from_dict
    try:
        async with Link(link_net.settings("ground"), "ground") as ground:
            await _until(lambda: "robot1" in ground.alive)
            await asyncio.sleep(0.05)
            bad = make_tiny_plan()
            bad["d"] = [-x for x in bad["d"]]
            t = time.monotonic()
            with pytest.raises(PlanRejected) as err:
                await push_plan(ground, bad, signer, timeout=5.0, robots=(1,))
            assert time.monotonic() - t < 4.0                 # answered, not timed out
            assert err.value.robot == 1 and set(err.value.rejections) == {1}
            assert "robot1 rejected it: invalid plan" in str(err.value) and "separations must be positive" in str(err.value)
            assert rec1.plan is None
            # a readable plan afterwards is acknowledged as before
            assert set((await push_plan(ground, make_tiny_plan(), signer, timeout=3.0, robots=(1,))).ack_s) == {1}
    finally:
        await r1.__aexit__(None, None, None)


async def test_a_plan_not_yet_checked_is_not_acknowledged_but_still_served_to_late_joiners(link_net):
    """A robot whose runner has not decided (answer None) stays silent: the push times out naming
    it -- yet it serves the signed plan, so a robot joining after the ground left still gets it."""
    signer = GroundSigner(link_net.key, link_net.prefix)
    asked = []
    r1, rec1 = await _robot(link_net, 1, answer=lambda digest, counter: asked.append(digest), parse=None)
    links = [r1]
    try:
        async with Link(link_net.settings("ground"), "ground") as ground:
            await _until(lambda: "robot1" in ground.alive)
            await asyncio.sleep(0.05)
            with pytest.raises(RobotTimeout) as err:
                await push_plan(ground, make_tiny_plan(), signer, timeout=1.0, robots=(1,))
            assert err.value.robots == (1,) and "within 1 s from robot1" in str(err.value)
        digest = PlanMessage.create(0, make_tiny_plan()).digest
        assert rec1.digest == digest and asked == [digest]
        r2, rec2 = await _robot(link_net, 2, parse=None)
        links.append(r2)
        await _until(lambda: rec2.digest == digest)            # from robot 1's cache: the ground is gone
    finally:
        for link in links:
            await link.__aexit__(None, None, None)


async def test_commands_over_the_link(link_net):
    signer = GroundSigner(link_net.key, link_net.prefix)
    async with Link(link_net.settings("robot1"), "robot1") as r1, Link(link_net.settings("ground"), "ground") as g:
        await _until(lambda: "ground" in r1.alive)
        sub = r1.commands_raw()
        await asyncio.sleep(0.05)
        receiver = CommandReceiver(link_net.key, link_net.prefix)
        _, prepare = signer.command("prepare")
        _, start = signer.command("start", t0=time.time() + 5)
        for data in (prepare, start, prepare):          # the last one is a replay
            g.send_command(data)
        await _until(lambda: sub.count == 3)
        verdicts = [receiver.offer(d, time.time()) for d in sub.drain()]
        assert [v.accepted for v in verdicts] == [True, True, False]
        assert verdicts[1].message.kind == "start" and "older" in verdicts[2].reason


async def test_sessions_close_when_the_body_raises(link_net):
    link = Link(link_net.settings("robot1"), "robot1")
    with pytest.raises(RuntimeError, match="boom"):
        async with link:
            link.publish_state(State(robot=1, t=0.0, state="waiting_plan"))
            raise RuntimeError("boom")
    assert link.session is None


async def test_open_and_close_leave_no_thread_behind(link_net):
    """Zenoh's runtime threads are process-wide pools: repeated sessions must not add any."""
    import os

    def os_threads():
        return len(os.listdir("/proc/self/task"))

    async def cycle():
        async with Link(link_net.settings("robot1"), "robot1") as link:
            link.poses(2)
            link.follow_plans(PlanReceiver(link_net.key, link_net.prefix, parse=None), robot=1)
            link.publish_pose(_pose(1))

    await cycle()   # warms the runtime pools up
    base = os_threads()
    for _ in range(3):
        await cycle()
    await asyncio.sleep(0.05)
    assert os_threads() <= base


async def test_cancelled_while_opening_closes_the_session(link_net):
    """Ctrl-C while the session opens (it waits for absent peers): the session opened in the
    background is closed, so its port is free again."""
    from dataclasses import replace

    settings = link_net.settings("robot1")
    slow = replace(settings, open_delay_ms=300)   # both peers absent: open waits the full delay
    task = asyncio.create_task(Link(slow, "robot1").__aenter__())
    await asyncio.sleep(0.05)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    async with Link(settings, "robot1") as again:   # same listen port: free only if closed
        assert again.session is not None


async def test_refused_messages_are_counted_without_the_loop(link_net):
    """A flood of garbage costs the receiver's event loop nothing: each refusal is counted in
    Zenoh's receiving thread (while the loop is blocked here, the counts still grow), never handed
    to the loop as a callback per message. The sender is a raw Zenoh session without the key."""
    from tests.fixtures.attacker import Attacker

    async with Link(link_net.settings("robot1"), "robot1") as r1:
        sub = r1.states(2)
        with Attacker([link_net.endpoint("robot1")]) as att:
            await asyncio.sleep(0.5)                                  # the subscription reached it
            loop = asyncio.get_running_loop()
            for i in range(500):
                att.put(keys.state(link_net.prefix, 2), b"garbage %d" % i, block=True)
            deadline = time.monotonic() + 3.0
            while sub.rejected < 500 and time.monotonic() < deadline:
                time.sleep(0.01)                                      # the loop does not run meanwhile
            pending = len(loop._ready)                                # callbacks queued for the loop
        assert sub.rejected == 500 and r1.refusals.totals == {"unsigned states": 500}
        assert pending < 10, f"{pending} callbacks queued for the loop by 500 refusals"
