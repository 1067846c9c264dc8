"""Bad plans pushed to both real runners (real MAVSDK + mock PX4s, real Zenoh on loopback, the real
ground push): each is refused by both robots naming its rule, the push fails, and both keep the plan
they had. A plan only one robot refuses (robot 1's trajectory leaves robot 1's fence) is held by
neither: a push succeeds only when both accept (issue 12).

NaN cannot be signed by the ground (its canonical JSON refuses it), so the NaN plan comes from a
faulty client of our own that holds the key and writes the bytes itself."""
import asyncio
import hashlib
import json

import pytest

from mission import ground
from mission.link import keys
from mission.link.auth import sign
from mission.link.messages import PlanMessage, plan_digest
from mission.link.session import Link
from tests.bad_plans import BAD, moved, names_rule
from tests.runner_e2e_rig import make_robot, short_plan, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120), pytest.mark.usefixtures("no_python_thread_leak")]

#: robot 1's config states the rope (as config/robot1.yaml does): a plan must agree with it
ROPE = {"perception": {"rope_length": 2.8}}
#: robot 1's fence ends at x = 10 m, robot 2's at x = 20 m: the plan moved 15 m north (x about 11 m) leaves only robot 1's
ROBOT2_LIMITS = {"geofence": {"box": {"min": [-15.0, -10.0], "max": [20.0, 15.0]}, "z_min": 0.3, "z_max": 8.0}}


def nan_message(signer: ground.GroundSigner, plan: dict) -> bytes:
    """A signed plan message carrying NaN (JSON's non-standard literal), as a faulty tool would write it."""
    body = json.dumps(plan, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()
    msg = PlanMessage(counter=signer.counter.next(), digest=hashlib.sha256(body).hexdigest(), plan={})
    return sign(signer.key, keys.plan(signer.prefix), msg._prefix() + body + b"}"), msg.digest


async def push_raw(glink: Link, signed: bytes, digest: str, timeout: float = 10.0) -> dict:
    """Put a signed plan and collect both robots' PlanAcks for `digest` {robot: ack}."""
    acks = {r: glink.acks(r) for r in (1, 2)}
    glink.offer_plan(signed)
    got = {}

    def both() -> bool:
        for r in (1, 2):
            for a in acks[r].drain():
                if a.digest == digest:
                    got.setdefault(r, a)
        return len(got) == 2

    try:
        await wait_until(both, timeout, "both verdicts")
    finally:
        for s in acks.values():
            s.close()
    return got


async def test_each_bad_plan_is_refused_by_both_runners_naming_the_rule_and_both_keep_their_plan(
        mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    good = plan.to_dict()
    rigs = {1: make_robot(1, plan, mock_vehicle_factory, link_net, tmp_path, **ROPE),
            2: make_robot(2, plan, mock_vehicle_factory, link_net, tmp_path, limits=ROBOT2_LIMITS)}
    for rig in rigs.values():
        rig.start(connect_timeout=20.0)
    try:
        signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
        async with Link(link_net.settings("ground"), "ground") as glink:
            pushed = await ground.push_plan(glink, good, signer, timeout=15.0)
            await wait_until(lambda: all(r.runner.core.plan_digest == pushed.digest for r in rigs.values()), 3.0,
                             "both runners hold the good plan")
            for name, (mutate, rules) in BAD.items():
                bad = mutate(good)
                if name == "NaN":
                    signed, digest = nan_message(signer, bad)
                    verdicts = await push_raw(glink, signed, digest)
                    rejections = {r: a.reasons for r, a in verdicts.items() if not a.accepted}
                else:
                    with pytest.raises(ground.PlanRejected) as refused:
                        await ground.push_plan(glink, bad, signer, timeout=10.0)
                    rejections = refused.value.rejections
                assert set(rejections) == {1, 2}, (name, rejections)
                for r, reasons in rejections.items():
                    assert any(names_rule(why, rules) for why in reasons), (name, r, reasons)
                for r, rig in rigs.items():
                    assert rig.runner.core.plan_digest == pushed.digest, (name, r)

            # only robot 1 refuses: robot 2 passed it, yet holds it not -- each keeps the plan it had
            north = moved(good, 15.0)
            with pytest.raises(ground.PlanRejected) as one:
                await ground.push_plan(glink, north, signer, timeout=10.0)
            assert set(one.value.rejections) == {1} and one.value.accepted == (2,)
            assert any(names_rule(why, {"geofence"}) for why in one.value.rejections[1])
            assert "robot2 accepted it, but a robot takes a plan only when both robots accept it" in str(one.value)
            await asyncio.sleep(1.5)            # robot 2 has robot 1's refusal by now (and its repeated vote)
            for r, rig in rigs.items():
                assert rig.runner.core.plan_digest == pushed.digest, r
                assert rig.runner.core.staged_digest is None, r
            assert plan_digest(north) != pushed.digest
            # and a good new plan still goes through to both
            again = await ground.push_plan(glink, moved(good, 0.5), signer, timeout=10.0)
            await wait_until(lambda: all(r.runner.core.plan_digest == again.digest for r in rigs.values()), 3.0,
                             "both runners hold the new plan")
        for rig in rigs.values():
            assert rig.runner.counters.setpoints_sent == 0 and rig.ap.mode != "OFFBOARD"
    finally:
        for rig in rigs.values():
            await rig.finish()
