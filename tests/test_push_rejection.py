"""`mission push` against two real runners (real MAVSDK + mock PX4s with different EKF origins, real
Zenoh on loopback): a plan that robot 2's runner refuses -- its path leaves robot 2's geofence --
fails the push at once, naming robot2 and the geofence; robot 1, which passed it, does not hold it
either (a plan is held only when both robots accept it), and nothing starts; pushed again it is
refused again; the normal plan then pushes as before.

The plans are the short test scenario's plan and the same plan moved 2.5 m north (every position
of hook and robots). Robot 2's fence ends at x = -1 m: the short plan stays inside it, the moved
one leaves it (checked below from the plan's own arrays), while robot 1's fence (x <= 10 m) holds
both."""
import asyncio
import copy
import json
import threading

import numpy as np
import pytest

from mission import cli, ground
from mission.link.messages import plan_digest
from mission.link.session import Link
from tests.runner_e2e_rig import make_robot, short_plan, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60), pytest.mark.usefixtures("no_python_thread_leak")]

FENCE_X_MAX_2 = -1.0                       #: m, north edge of robot 2's geofence
ROBOT2_LIMITS = {"geofence": {"box": {"min": [-15.0, -10.0], "max": [FENCE_X_MAX_2, 15.0]}, "z_min": 0.3,
                              "z_max": 8.0}}
ROBOT1_X_MAX = 10.0                        #: m, robot 1's fence (tests/runner_e2e_rig.py)
NORTH = 2.5                                #: m the rejected plan is moved


def moved_north(plan: dict, dx: float) -> dict:
    """The same plan dx metres further north (world x): hook and both robots' positions."""
    out = copy.deepcopy(plan)
    for path in (out["hook"], out["robot1"]["position"], out["robot2"]["position"]):
        for p in path:
            p[0] += dx
    return out


async def run_cli(*argv) -> int:
    """`mission ARGV...` in a thread of its own (it runs its own event loop); its exit code."""
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("rc", cli.main([str(a) for a in argv])),
                              name="mission-cli")
    thread.start()
    while thread.is_alive():
        await asyncio.sleep(0.02)
    thread.join()
    return result["rc"]


async def test_a_plan_outside_robot2s_geofence_fails_the_push_naming_robot2_and_nothing_starts(
        mock_vehicle_factory, link_net, tmp_path, capsys):
    plan = short_plan()
    good = plan.to_dict()
    bad = moved_north(good, NORTH)
    # the premise, from the plans' own arrays: only the moved plan leaves robot 2's fence, robot 1's holds both
    assert np.max(np.asarray(good["robot2"]["position"])[:, 0]) < FENCE_X_MAX_2
    assert np.max(np.asarray(bad["robot2"]["position"])[:, 0]) > FENCE_X_MAX_2
    assert np.max(np.asarray(bad["robot1"]["position"])[:, 0]) < ROBOT1_X_MAX
    bad_file = tmp_path / "north.plan.json"
    bad_file.write_text(json.dumps(bad))
    ground_yaml = link_net.write_ground_config(tmp_path / "ground.yaml")

    rigs = {1: make_robot(1, plan, mock_vehicle_factory, link_net, tmp_path),
            2: make_robot(2, plan, mock_vehicle_factory, link_net, tmp_path, limits=ROBOT2_LIMITS)}
    for rig in rigs.values():
        rig.start(connect_timeout=20.0)
    try:
        capsys.readouterr()
        rc = await run_cli("push", bad_file, "--config", ground_yaml, "--timeout", "15")
        err = capsys.readouterr().err
        assert rc == cli.EXIT_FAILED, err
        assert "mission push: FAILED" in err and "robot2 rejected it" in err and "geofence" in err, err
        assert "robot1 rejected" not in err and "robot1 accepted it" in err, err
        bad_digest = plan_digest(bad)
        assert bad_digest[:12] in err
        assert "geofence" in rigs[2].runner.reason
        # robot 1 passed it, but a plan is held only when both robots accept it: neither holds it
        assert rigs[2].runner.core.plan_digest is None
        await wait_until(lambda: rigs[1].runner.core.staged_digest is None, 3.0, "robot 1 dropped the plan")
        assert rigs[1].runner.core.plan_digest is None

        signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
        async with Link(link_net.settings("ground"), "ground") as glink:
            # nothing can start: `mission start` refuses before any prepare goes out
            with pytest.raises(ground.RobotFailed, match="robot1 holds no plan"):
                await ground.start(glink, signer, lead_s=1.0, timeout=2.0)
            # pushed again (a new counter): robot 2's runner answers with the same refusal at once
            with pytest.raises(ground.PlanRejected) as again:
                await ground.push_plan(glink, bad, signer, timeout=10.0)
            assert set(again.value.rejections) == {2} and again.value.accepted == (1,)
            assert again.value.robot == 2 and "geofence" in again.value.reason
            # the normal plan still pushes: both runners accept it
            pushed = await ground.push_plan(glink, good, signer, timeout=10.0)
            assert set(pushed.ack_s) == {1, 2}
            await wait_until(lambda: all(r.runner.core.plan_digest == pushed.digest for r in rigs.values()), 2.0,
                             "both runners hold the normal plan")
        for r, rig in rigs.items():
            assert rig.runner.state.value in ("waiting_plan", "waiting_takeoff"), (r, rig.runner.state)
            assert rig.ap.mode != "OFFBOARD" and not rig.ap.armed, (r, rig.ap.mode)
            assert rig.runner.counters.setpoints_sent == 0
    finally:
        for rig in rigs.values():
            await rig.finish()
