"""Faults with two real runners (real MAVSDK, mock PX4s with different origins, real Zenoh): a peer
killed mid-run, the pilot's RC mode switch, the MAVLink link lost, offboard denied, a geofence
breach, forged/replayed plans, and a robot that joins (or restarts) after the push.

"Hold" is what the MOCK autopilot reports (its flight mode), not what the runner believes."""
import asyncio
import time

import pytest

from mission import ground
from mission.link import keys
from mission.link.auth import sign
from mission.link.messages import PlanMessage
from mission.link.session import Link
from mission.sim import px4
from tests.runner_e2e_rig import fly_to_ready, make_robot, running_pair, short_plan, wait_mode, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60), pytest.mark.usefixtures("no_python_thread_leak")]



#: PX4's offboard-loss timeout on the mocks (COM_OF_LOSS_T); the real default is 1 s
OFFBOARD_LOSS_S = 0.5


class Duo:
    def __init__(self, rigs, glink, signer, plan):
        self.rigs, self.glink, self.signer, self.plan = rigs, glink, signer, plan

    def __getitem__(self, r):
        return self.rigs[r]

    async def executing(self, lead: float = 0.6) -> float:
        await fly_to_ready(self.rigs, self.glink, self.signer, self.plan)
        return await ground.start(self.glink, self.signer, lead_s=lead, timeout=20.0, confirm_timeout=3.0)


@pytest.fixture
async def duo(mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    params = px4.Px4Params(offboard_loss_timeout_s=OFFBOARD_LOSS_S)
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path, px4_params=params) for r in (1, 2)}
    async with running_pair(rigs, link_net) as (glink, signer):
        yield Duo(rigs, glink, signer, plan)


async def test_peer_killed_mid_run_both_hold_within_one_second(duo):
    await duo.executing()
    await asyncio.sleep(1.0)
    r2 = duo[2]
    t_kill = time.monotonic()
    r2.runner.kill(r2.task)
    await asyncio.gather(r2.task, return_exceptions=True)
    r2.task = None
    # robot 2 (killed): PX4's offboard-loss failsafe, by default Position mode (COM_OBL_RC_ACT = 0);
    # robot 1: liveliness lost -> abort -> HOLD
    await asyncio.gather(wait_mode(duo[1].ap, "HOLD", 2.0), wait_mode(duo[2].ap, "POSCTL", 2.0))
    elapsed = time.monotonic() - t_kill
    assert elapsed < 1.0, f"both stopped only {elapsed:.2f} s after the kill"
    assert duo[1].runner.state.value == "aborted"
    assert "peer" in duo[1].runner.reason or "silent" in duo[1].runner.reason


async def test_rc_mode_switch_makes_the_runner_passive_and_the_peer_hold(duo):
    await duo.executing()
    await asyncio.sleep(0.5)
    r1, r2 = duo[1], duo[2]
    t = time.monotonic()
    r2.ap.rc_mode_switch("POSCTL")
    await wait_until(lambda: r2.runner.state.value == "passive", 1.0, "robot 2 passive")
    sent = r2.runner.counters.setpoints_sent
    held = await wait_mode(r1.ap, "HOLD", 1.5)
    assert time.monotonic() - t < 1.5
    assert r1.runner.state.value == "aborted"
    await asyncio.sleep(1.0)
    # never fights the pilot: no setpoint from the runner and no mode change since the switch
    assert r2.runner.counters.setpoints_sent == sent
    assert r2.ap.mode == "POSCTL"
    assert held < 1.5


async def test_link_loss_to_one_autopilot_aborts_both(duo):
    await duo.executing()
    r1, r2 = duo[1], duo[2]
    r2.ap.link_loss(3.0)
    # robot 2's runner: no telemetry for limits.telemetry_timeout -> abort; PX4 (no setpoints) takes
    # its offboard-loss failsafe, Position mode by default
    await wait_until(lambda: r2.runner.state.value == "aborted", 3.0, "robot 2 aborted")
    await wait_mode(r2.ap, "POSCTL", 1.0)
    await wait_mode(r1.ap, "HOLD", 1.0)
    assert r1.runner.state.value == "aborted"
    assert "autopilot" in r2.runner.reason or "telemetry" in r2.runner.reason


async def test_a_plan_pushed_while_executing_is_not_read_and_the_run_goes_on(duo, caplog):
    """Runners take a plan only while waiting: mid-run, a push is dropped unread (decoding a long plan
    would stall the 50 Hz loop), the robots fly on with their plan and the ground's push times out."""
    await duo.executing()
    r1, r2 = duo[1], duo[2]
    held = {r: duo[r].runner._plans.message for r in (1, 2)}
    digest = {r: duo[r].runner.core.plan_digest for r in (1, 2)}
    old = duo.plan.to_dict()
    new = {**old, "scenario": {**old["scenario"], "description": "pushed mid-run"}}
    with caplog.at_level("WARNING", logger="mission.link.session"):
        with pytest.raises(ground.RobotTimeout):
            await ground.push_plan(duo.glink, new, duo.signer, timeout=1.0, robots=(1, 2))
    for r in (1, 2):
        assert duo[r].runner._plans.message is held[r]  # not even decoded: the receiver never saw it
        assert duo[r].runner.core.plan_digest == digest[r] is not None
        assert duo[r].runner.state.value == "executing"
    assert "a new plan" in caplog.text and "not read" in caplog.text
    assert r1.ap.mode == "OFFBOARD" and r2.ap.mode == "OFFBOARD"


async def test_offboard_denied_aborts_and_the_ground_is_told(duo):
    r1, r2 = duo[1], duo[2]
    r1.ap.deny_commands(176)  # MAV_CMD_DO_SET_MODE: PX4 refuses OFFBOARD
    await fly_to_ready(duo.rigs, duo.glink, duo.signer, duo.plan)
    with pytest.raises(ground.RobotFailed) as err:
        await ground.start(duo.glink, duo.signer, lead_s=0.6, timeout=10.0)
    assert err.value.robot in (1, 2)
    await wait_until(lambda: r1.runner.state.value == "aborted" and r2.runner.state.value == "aborted", 3.0,
                     "both aborted")
    assert "offboard" in r1.runner.reason.lower()
    assert r1.ap.mode != "OFFBOARD"
    # robot 2 was already in OFFBOARD: it holds once its abort's HOLD command is through (the
    # issue's 1 s bound is for a killed peer, tested above; here only the outcome is asserted)
    await wait_mode(r2.ap, "HOLD", 3.0)


async def test_geofence_breach_aborts_both(duo):
    await duo.executing()
    r1, r2 = duo[1], duo[2]
    # the position estimate jumps 30 m north: outside the fence (x <= 10 m)
    r1.ap.gps_glitch((30.0, 0.0, 0.0))
    await wait_until(lambda: r1.runner.state.value == "aborted", 1.0, "robot 1 aborted")
    assert "geofence" in r1.runner.reason
    await asyncio.gather(wait_mode(r1.ap, "HOLD", 1.0), wait_mode(r2.ap, "HOLD", 1.0))


async def test_forged_and_replayed_plans_are_refused(mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    # robot 2 runs too: a robot holds a plan only once its peer has passed it as well
    rig, peer = (make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2))
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    old = plan.to_dict()
    new = {**old, "scenario": {**old["scenario"], "description": "second push"}}
    async with Link(link_net.settings("ground"), "ground") as glink:
        rig.start(connect_timeout=20.0)
        peer.start(connect_timeout=20.0)
        try:
            first = await ground.push_plan(glink, old, signer, timeout=10.0)
            _, replay = signer.plan(old)  # signed now, re-sent later: an older counter than `second`
            second = await ground.push_plan(glink, new, signer, timeout=10.0)
            assert first.digest != second.digest
            await wait_until(lambda: rig.runner.core.plan_digest == second.digest, 5.0, "the second plan held")
            plan_key = keys.plan(link_net.prefix)
            evil = {**new, "a": [x * 2 for x in new["a"]]}
            unsigned = PlanMessage.create(10 ** 17, evil).to_bytes()
            forged = sign(b"\x01" * 32, plan_key, PlanMessage.create(10 ** 17, evil).to_bytes())
            genuine = bytearray(sign(link_net.key, plan_key, PlanMessage.create(10 ** 17, new).to_bytes()))
            i = genuine.index(b'"counter":') + len(b'"counter":')
            genuine[i] = ord("9") if genuine[i] != ord("9") else ord("8")      # tampered after signing
            states = glink.states(1)
            for data in (unsigned, forged, bytes(genuine), replay):
                glink.put_signed(plan_key, data)
            await asyncio.sleep(0.5)
            st = await states.wait_for(lambda s: True, 2.0)
            assert rig.runner.core.plan_digest == second.digest
            assert rig.runner._plans.digest == second.digest
            assert st.plan_digest == second.digest
        finally:
            await rig.finish()
            await peer.finish()


async def test_late_joining_and_restarted_robots_get_the_plan(mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    async with Link(link_net.settings("ground"), "ground") as glink:
        rigs[1].start(connect_timeout=20.0)
        try:
            pushed = await ground.push_plan(glink, plan.to_dict(), signer, timeout=10.0, robots=(1,))
            acks = glink.acks(2)
            t = time.monotonic()
            rigs[2].start(connect_timeout=20.0)         # joins after the push
            ack = await acks.wait_for(lambda a: a.digest == pushed.digest, 5.0)
            assert ack.robot == 2
            await wait_until(lambda: rigs[2].runner.core.plan_digest == pushed.digest, 5.0, "robot 2 holds the plan")
            late_join_s = time.monotonic() - t
            # robot 1 restarts (a new runner process would do the same): the plan comes back from
            # the ground's and robot 2's caches
            await rigs[1].finish()
            acks1 = glink.acks(1)
            rigs[1].start(connect_timeout=20.0)
            await acks1.wait_for(lambda a: a.digest == pushed.digest, 5.0)
            await wait_until(lambda: rigs[1].runner.core.plan_digest == pushed.digest, 5.0, "robot 1 holds the plan")
            assert late_join_s < 5.0
        finally:
            for rig in rigs.values():
                await rig.finish()
