"""Runs end as what they were (issue 12), with both real runners (real MAVSDK + mock PX4s, real
Zenoh, the real ground push/start/abort): a run that finished is recorded as finished by `mission
log` even after the runners are stopped; after a finished run a new plan is pushed and flown, and
after an aborted run the same plan is started again -- all without restarting the runners."""
import asyncio
import json

import pytest

from mission import cli, ground
from mission.link.session import Link
from tests.bad_plans import moved
from tests.runner_e2e_rig import fly_to_ready, make_robot, short_plan, wait_mode, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240), pytest.mark.usefixtures("no_python_thread_leak")]


async def _run_to(rigs, state: str, timeout: float) -> None:
    await wait_until(lambda: all(r.runner.state.value == state for r in rigs.values()), timeout,
                     f"both robots {state}")


async def test_finished_stays_finished_and_new_runs_need_no_restart(mock_vehicle_factory, link_net, tmp_path,
                                                                   capsys):
    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    try:
        async with Link(link_net.settings("ground"), "ground") as glink:
            for rig in rigs.values():
                rig.start(connect_timeout=20.0)
            await fly_to_ready(rigs, glink, signer, plan)
            # run 1: the plan, to the end
            await ground.start(glink, signer, lead_s=0.6, timeout=30.0, confirm_timeout=3.0)
            await _run_to(rigs, "finished", plan.duration + 10.0)
            # run 2: a new plan after the finished run (both hovering in OFFBOARD): held, then flown
            second = moved(plan.to_dict(), 0.4)
            pushed = await ground.push_plan(glink, second, signer, timeout=10.0)
            await wait_until(lambda: all(r.runner.core.plan_digest == pushed.digest for r in rigs.values()), 3.0,
                             "both hold the new plan")
            await _run_to(rigs, "waiting_takeoff", 3.0)
            for rig in rigs.values():
                await wait_mode(rig.ap, "HOLD", 3.0)          # the finished hover ended in HOLD
            await ground.start(glink, signer, lead_s=0.6, timeout=30.0, confirm_timeout=3.0)
            await asyncio.sleep(1.0)
            # run 2 aborted from the ground mid-flight
            await ground.abort(glink, signer, "test abort", timeout=5.0)
            await _run_to(rigs, "aborted", 3.0)
            # run 3: the same plan again after the abort
            await asyncio.sleep(0.5)
            await ground.start(glink, signer, lead_s=0.6, timeout=30.0, confirm_timeout=3.0)
            await _run_to(rigs, "finished", plan.duration + 10.0)
        for rig in rigs.values():
            summary = await rig.finish()
            assert summary.state == "finished", summary   # stopped after finishing: still finished
    finally:
        for rig in rigs.values():
            await rig.finish()
    logs = sorted((tmp_path / "logs").glob("robot*.mcap"))
    assert len(logs) == 2
    capsys.readouterr()
    assert cli.main(["log", *map(str, logs), "--json"]) == cli.EXIT_OK
    reports = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert len(reports) == 2
    for rep in reports:
        assert rep["final_state"] == "finished", rep["file"]
        states = [s["state"] for s in rep["states"]]
        assert states.count("executing") == 3 and states.count("finished") == 2 and states.count("aborted") == 1
        assert [a["reason"] for a in rep["aborts"]] == ["test abort"] or all(
            "test abort" in a["reason"] or "robot" in a["reason"] for a in rep["aborts"])
