"""Issue 11's attacks, repeated against the real runners (real MAVSDK, mock PX4s, real Zenoh on
loopback) and the real ground functions, by an attacker that is its own raw Zenoh client without
the key (tests/fixtures/attacker.py). Each ends safely:

- a dead peer is detected within 1 s whatever is forged (a duplicate liveliness token plus replayed
  copies of the dead robot's own poses);
- forged acknowledgements and states cannot make a push succeed or a start begin;
- forged corrections move nothing, forged "aborted" states and close poses abort nothing;
- 5 MB and 50 MB messages on every key, and garbage floods, cause no passive, no watchdog HOLD, no
  memory growth and no log flood; every refusal is counted for the flight log;
- the loop stalling until the setpoint watchdog holds is named a stall, never "pilot switched".
"""
import asyncio
import logging
import threading
import time

import pytest

from mission import ground
from mission.link import keys
from mission.link.messages import PlanAck, Pose, State
from mission.link.session import Link
from tests.fixtures.attacker import Attacker, spawn
from tests.runner_e2e_rig import wait_mode, wait_until
from tests.test_link_clock_e2e import skewed_duo
from tests.test_runner_e2e_faults import duo  # noqa: F401  (the two-runner fixture)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90), pytest.mark.usefixtures("no_python_thread_leak")]


def _forged_sig(payload: bytes) -> bytes:
    """What an attacker who read the code but holds no key can make: the right header, a wrong MAC."""
    return b"litter-signed/1\n" + b"ab" * 32 + b"\n" + b"1 %.6f\n" % time.time() + payload


def _in_thread(fn, *args):
    t = threading.Thread(target=fn, args=args, name="attacker")
    t.start()
    return t


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


async def _gap_watch(rig, stop: asyncio.Event, gaps: list, ages: list) -> None:
    """The largest interval between setpoints arriving at the mock autopilot (s), and the largest
    age of the peer's pose the runner saw (s)."""
    ap = rig.ap
    last = ap.last_setpoint_time
    worst = worst_age = 0.0
    while not stop.is_set():
        await asyncio.sleep(0.005)
        t = ap.last_setpoint_time
        if t is not None and last is not None and t != last:
            worst = max(worst, t - last)
        last = t if t is not None else last
        worst_age = max(worst_age, rig.runner._peer_pose.age() or 0.0)
    gaps.append(worst)
    ages.append(worst_age)


async def test_a_dead_peer_is_detected_within_1_s_whatever_is_forged(duo, link_net):
    await duo.executing()
    prefix = link_net.prefix
    pose2 = keys.pose(prefix, 2)
    with Attacker([link_net.endpoint("robot1"), link_net.endpoint("robot2")]) as att:
        att.record(pose2)
        att.token(keys.alive(prefix, "robot2"))   # a second token: robot 2's own vanishing proves nothing now
        await asyncio.sleep(1.0)
        copies = att.copies(pose2)
        assert len(copies) > 20
        stop = threading.Event()
        replayer = _in_thread(att.flood, pose2, copies + [copies[-1]] * 50, 50.0, 4.0, stop)
        try:
            r2 = duo[2]
            t_kill = time.monotonic()
            r2.runner.kill(r2.task)
            await asyncio.gather(r2.task, return_exceptions=True)
            r2.task = None
            await wait_mode(duo[1].ap, "HOLD", 2.0)
            elapsed = time.monotonic() - t_kill
        finally:
            stop.set()
            replayer.join()
    print(f"\n  robot 2 killed under forged liveliness + replayed poses: robot 1 in HOLD {elapsed:.2f} s later")
    assert elapsed < 1.0, f"robot 1 held only {elapsed:.2f} s after robot 2 was killed"
    assert duo[1].runner.state.value == "aborted" and "peer silent" in duo[1].runner.reason
    refused = duo[1].runner.refusals.totals
    assert refused.get("replayed poses", 0) + refused.get("stale poses", 0) > 10, refused


async def test_forged_acks_and_states_cannot_make_push_succeed_nor_start_begin(link_net, tiny_plan):
    prefix = link_net.prefix
    digest = __import__("mission.link.messages", fromlist=["plan_digest"]).plan_digest(tiny_plan)
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    async with Link(link_net.settings("ground"), "ground") as glink:
        with Attacker([link_net.endpoint("ground")]) as att:
            await wait_until(lambda: True, 0.3, "")
            forged = []
            for r in (1, 2):
                ack = PlanAck(r, digest).to_bytes()
                ready = State(robot=r, t=time.time(), state="ready", plan_digest=digest, gps_fix="rtk_fixed",
                              battery_percent=99.0).to_bytes()
                forged += [(keys.ack(prefix, r), ack), (keys.ack(prefix, r), _forged_sig(ack)),
                           (keys.state(prefix, r), ready), (keys.state(prefix, r), _forged_sig(ready))]
            stop = threading.Event()

            def forge():
                while not stop.is_set():
                    for key, data in forged:
                        att.put(key, data)
                    time.sleep(0.02)
            t = _in_thread(forge)
            try:
                with pytest.raises(ground.RobotTimeout) as push_err:
                    await ground.push_plan(glink, tiny_plan, signer, timeout=1.5)
                with pytest.raises(ground.RobotTimeout) as start_err:
                    await ground.start(glink, signer, lead_s=1.0, timeout=2.0, state_timeout=1.0)
            finally:
                stop.set()
                t.join()
    assert "robot1 and robot2" in str(push_err.value)
    assert "no state from robot1 and robot2" in str(start_err.value)   # no prepare was sent
    refused = glink.refusals.totals
    for what in ("unsigned plan acks", "forged plan acks", "unsigned states", "forged states"):
        assert refused.get(what, 0) > 0, (what, refused)


WIDE = {"limits": {"peer_timeout": {"freeze_after": 0.3, "abort_after": 2.0}}}


async def test_forged_corrections_states_and_poses_move_nothing_and_abort_nothing(mock_vehicle_factory, link_net,
                                                                                  tmp_path, capsys):
    """Robot 2 follows robot 1's corrections (servo off here, as in the issue): forged Δp2 at 200 Hz,
    forged "aborted" states of both robots and a forged pose 0.1 m from each robot change nothing.
    (Peer timeout widened as in the flood test: the runners share this loaded process.)"""
    async with skewed_duo(mock_vehicle_factory, link_net, tmp_path, [0.0], **WIDE) as duo:
        await duo.executing(lead=0.6)
        await _forgeries(duo, link_net, capsys)


async def _forgeries(duo, link_net, capsys):
    prefix = link_net.prefix
    r1, r2 = duo[1], duo[2]
    corr = b'{"type":"correction","v":1,"t":%.3f,"seq":%d,"dp":[0.5,0.0,-0.5],"frozen":false}'
    forged = []
    for r, rig in ((1, r1), (2, r2)):
        p = rig.true_world()
        close = Pose(robot=r, t=time.time(), position=list(p + [0.0, 0.1, 0.0]), velocity=[0, 0, 0],
                     yaw=0.0, state="aborted").to_bytes()
        st = State(robot=r, t=time.time(), state="aborted", reason="forged").to_bytes()
        forged += [(keys.pose(prefix, 3 - r), close), (keys.state(prefix, r), st),
                   (keys.state(prefix, r), _forged_sig(st))]
    with Attacker([link_net.endpoint("robot1"), link_net.endpoint("robot2")]) as att:
        stop = threading.Event()

        def forge():
            i = 0
            while not stop.is_set():
                c = corr % (time.time(), 10 ** 6 + i)
                att.put(keys.correction(prefix), c)
                att.put(keys.correction(prefix), _forged_sig(c))
                if i % 4 == 0:
                    for key, data in forged:
                        att.put(key, data)
                i += 1
                time.sleep(0.005)                     # 200 Hz
        t = _in_thread(forge)
        try:
            for _ in range(30):                       # 1.5 s of forgeries
                await asyncio.sleep(0.05)
                assert (r2.runner.core.corrections.applied == 0).all()
                assert r1.runner.state.value == r2.runner.state.value == "executing", (r1.runner.reason,
                                                                                      r2.runner.reason)
        finally:
            stop.set()
            t.join()
    assert r1.ap.mode == r2.ap.mode == "OFFBOARD"
    assert r2.runner.refusals.totals.get("unsigned corrections", 0) > 50
    assert r2.runner.refusals.totals.get("forged corrections", 0) > 50
    assert r1.runner.refusals.totals.get("forged states", 0) > 0
    # the flight log says what was refused: `mission log` shows it
    summary = await r2.finish()
    from mission import cli

    assert cli.main(["log", summary.log_path]) == cli.EXIT_OK
    out = capsys.readouterr().out
    line = next(row for row in out.splitlines() if row.strip().startswith("link"))
    assert "refused: " in line and "unsigned corrections" in line and "forged corrections" in line, line


async def test_big_messages_and_garbage_floods_stall_nothing_and_grow_nothing(mock_vehicle_factory, link_net,
                                                                             tmp_path, caplog):
    # both runners, both mock autopilots and MAVSDK share this one process on a loaded CI machine (in the
    # field each is alone on its Pi): the peer timeout is widened so that the machine's own hiccups are
    # not mistaken for the attack's; what is checked is what the attack does
    async with skewed_duo(mock_vehicle_factory, link_net, tmp_path, [0.0], **WIDE) as duo:
        await duo.executing(lead=0.6)
        await _big_messages_and_garbage(duo, link_net, caplog)


async def _big_messages_and_garbage(duo, link_net, caplog):
    prefix = link_net.prefix
    r1, r2 = duo[1], duo[2]
    stop_watch = asyncio.Event()
    gaps: list = []
    ages: list = []
    watchers = [asyncio.create_task(_gap_watch(r, stop_watch, gaps, ages)) for r in (r1, r2)]
    rss0 = _rss_mb()
    targets = [keys.pose(prefix, 1), keys.pose(prefix, 2), keys.state(prefix, 1), keys.state(prefix, 2),
               keys.correction(prefix), keys.command(prefix), keys.plan(prefix), keys.ack(prefix, 1)]
    steps = ([{"key": k, "size": 5_000_000} for k in targets]
             + [{"key": k, "size": 50_000_000, "fill": "{"} for k in (keys.pose(prefix, 2), keys.plan(prefix))]
             + [{"key": keys.plan(prefix), "size": 5_000_000, "count": 20}]      # 100 MB of garbage plans
             + [{"key": keys.command(prefix), "garbage": 3000}])                 # a flood of garbage commands
    with caplog.at_level(logging.WARNING, logger="mission"):
        t0 = time.monotonic()
        proc = spawn([link_net.endpoint("robot1"), link_net.endpoint("robot2")], steps)
        try:
            while proc.poll() is None:
                await asyncio.sleep(0.05)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        attack_s = time.monotonic() - t0
        await asyncio.sleep(0.5)
    assert proc.returncode == 0
    stop_watch.set()
    await asyncio.gather(*watchers)
    rss1 = _rss_mb()
    print(f"\n  largest setpoint gap {1e3 * max(gaps):.0f} ms, largest peer pose age {1e3 * max(ages):.0f} ms; "
          f"loop lateness robot1 {r1.runner.jitter.summary()['max_ms']:.0f} ms max")
    for r in (r1, r2):
        assert r.runner.state.value == "executing", r.runner.reason
        assert r.ap.mode == "OFFBOARD"
    refusal_lines = [rec for rec in caplog.records if "refused" in rec.getMessage()]
    print(f"\n  attack {attack_s:.1f} s; largest setpoint gap {1e3 * max(gaps):.0f} ms; "
          f"RSS {rss0:.0f} -> {rss1:.0f} MB; {len(refusal_lines)} refusal log lines; "
          f"robot1 refused {r1.runner.refusals.totals}")
    assert rss1 - rss0 < 100, f"memory grew {rss1 - rss0:.0f} MB"
    assert len(refusal_lines) < 40                   # one line per key and interval, not 3000
    assert r1.runner.refusals.totals.get("unsigned commands", 0) >= 1000
    assert r1.runner.refusals.totals.get("oversize poses", 0) >= 1
    # no false stall: the setpoint watchdog never had to act (no gap reached 0.5 s)
    for r in (r1, r2):
        assert r.runner._watchdog_seen is None


async def test_a_stalled_loop_is_named_a_stall_not_a_pilot_switch(duo):
    await duo.executing(lead=0.6)
    await asyncio.sleep(0.3)
    time.sleep(0.9)                                  # the loop of both runners (one asyncio loop here) stalls
    for r in (1, 2):
        await wait_until(lambda: duo[r].runner.state.value in ("aborted", "passive"), 2.0, f"robot{r} stopped")
    for r in (1, 2):
        runner = duo[r].runner
        assert runner.state.value == "aborted", runner.reason
        assert runner.reason.startswith("control loop stalled 0.9 s") or runner.reason.startswith(
            "control loop stalled 1.0 s") or "peer" in runner.reason, runner.reason
        assert "pilot" not in runner.reason
    assert any(duo[r].runner.reason.startswith("control loop stalled") for r in (1, 2))


async def test_a_restarted_runner_refuses_an_old_plan_and_an_old_abort_replayed(mock_vehicle_factory, link_net,
                                                                                tmp_path):
    """Recorded by an attacker, replayed to a runner that restarted: the older plan and the stale
    abort are refused (the replay guards persist in log_dir); the plan it held comes back."""
    from tests.runner_e2e_rig import make_robot, short_plan

    plan = short_plan()
    rig = make_robot(1, plan, mock_vehicle_factory, link_net, tmp_path,
                     link={**link_net.link_section("robot1"), "command_max_age_s": 1.0})
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    prefix = link_net.prefix
    old = plan.to_dict()
    new = {**old, "scenario": {**old["scenario"], "description": "second push"}}
    async with Link(link_net.settings("ground"), "ground") as glink:
        with Attacker([link_net.endpoint("ground"), link_net.endpoint("robot1")]) as att:
            att.record(keys.plan(prefix))
            att.record(keys.command(prefix))
            rig.start(connect_timeout=20.0)
            try:
                first = await ground.push_plan(glink, old, signer, timeout=10.0, robots=(1,))
                await wait_until(lambda: att.copies(keys.plan(prefix)), 2.0, "the first plan recorded")
                recorded_plan = att.copies(keys.plan(prefix))[0]
                await ground.abort(glink, signer, "recorded abort", timeout=2.0, robots=(1,))
                recorded_abort = att.copies(keys.command(prefix))[0]
                await rig.finish()
                rig.start(connect_timeout=20.0)            # a new runner, as after a reboot
                # (its link holds the plan; its core waits for robot 2's verdict, absent here)
                await wait_until(lambda: rig.runner._plans is not None and rig.runner._plans.digest == first.digest, 10.0,
                                 "the restarted runner's link holds the plan it held before (re-served)")
                second = await ground.push_plan(glink, new, signer, timeout=10.0, robots=(1,))
                await asyncio.sleep(1.2)                   # the abort is stale now (command_max_age_s 1 s)
                for _ in range(3):
                    att.put(keys.plan(prefix), recorded_plan, block=True)
                    att.put(keys.command(prefix), recorded_abort, block=True)
                    await asyncio.sleep(0.2)
                await asyncio.sleep(0.5)
                assert rig.runner._plans.digest == second.digest != first.digest
                assert rig.runner.state.value in ("waiting_plan", "waiting_takeoff"), rig.runner.reason
                refused = rig.runner.refusals.totals
                assert refused.get("replayed plans", 0) >= 1 and refused.get("replayed commands", 0) >= 1, refused
            finally:
                await rig.finish()
