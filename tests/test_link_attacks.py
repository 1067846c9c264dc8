"""Issue 11's attacks, repeated against the real runners (real MAVSDK, mock PX4s, real Zenoh on
loopback), by an attacker that is its own client of the link without the key: a raw Zenoh session
or a process of its own (tests/fixtures/attacker.py; none of the project's link code). Each ends
safely:

- with both runners as their own processes (`mission run`, tests/fixtures/runner_procs.py) and the
  shipped peer timeouts: a 50 MB and a 5 MB message on every key, garbage plans and commands cause
  no setpoint gap over 100 ms at the mock PX4s, no abort or passive, no memory growth, no log flood;
  forged corrections move nothing, forged "aborted" states and close poses abort nothing; and a
  dead peer is detected within 1 s whatever is forged (a duplicate liveliness token plus replayed
  copies of the dead robot's own poses);
- forged acknowledgements and states, with robot 2's runner holding another key, cannot make a push
  succeed nor start robot 1 alone;
- the loop stalling until the setpoint watchdog holds is named a stall, never "pilot switched";
- a restarted runner refuses a recorded older plan and a stale abort.
"""
import asyncio
import threading
import time

import numpy as np
import pytest

from mission import ground
from mission.cli import EXIT_INTERRUPTED
from mission.link import keys
from mission.link.session import Link
from tests.fixtures.attacker import (Attacker, ack_json, correction_json, flood_steps, pose_json, run_to_end, state_json,
                                     wrong_mac)
from tests.fixtures.runner_procs import long_plan, refusal_line, runner_processes
from tests.runner_e2e_rig import wait_mode, wait_until
from tests.test_runner_e2e_faults import duo  # noqa: F401  (the two-runner fixture)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90), pytest.mark.usefixtures("no_python_thread_leak")]


def _in_thread(fn, *args):
    t = threading.Thread(target=fn, args=args, name="attacker")
    t.start()
    return t


async def test_forged_acks_and_states_cannot_make_push_succeed_nor_start_robot_1_alone(tmp_path, link_net):
    """Both runners as their own processes, robot 2's holding another key (its every message is
    refused, as the issue's was); an attacker session forges robot 2's acknowledgements and its
    "waiting_takeoff", "ready" and "executing" states with RTK fix and 99 % battery, unsigned and with
    a wrong MAC. The ground's push and start (what `mission push` / `mission start` run) fail naming
    robot 2, and robot 1 never executes nor enters OFFBOARD."""
    from mission.link.auth import generate_key_file

    other_key = tmp_path / "other.key"
    generate_key_file(other_key)
    links = {2: {**link_net.link_section("robot2"), "key_file": str(other_key)}}
    prefix = link_net.prefix
    async with runner_processes(tmp_path, link_net, links=links) as duo:
        digest = duo.plan.digest()                 # on plain TCP, the attacker reads it off the ground's plan
        await wait_until(lambda: duo.state(1) is not None and "robot2" in duo.glink.alive, 30.0,
                         "robot 1 on the link and robot 2's session up")
        for rig in duo.rigs.values():
            rig.ap.pilot_takeoff(1.6)
        with Attacker([link_net.endpoint("ground"), link_net.endpoint("robot1")]) as att:
            forged = []
            ack = ack_json(2, digest)
            for st in ("waiting_takeoff", "ready", "executing"):
                state = state_json(2, st, digest)
                forged += [(keys.state(prefix, 2), state), (keys.state(prefix, 2), wrong_mac(state))]
            forged += [(keys.ack(prefix, 2), ack), (keys.ack(prefix, 2), wrong_mac(ack))]
            stop = threading.Event()
            robot1 = []

            def forge():
                while not stop.is_set():
                    for key, data in forged:
                        att.put(key, data)
                    robot1.append((duo.state(1), duo.ap(1).mode))
                    time.sleep(0.02)
            t = _in_thread(forge)
            try:
                with pytest.raises(ground.RobotTimeout) as push_err:
                    await ground.push_plan(duo.glink, duo.plan.to_dict(), duo.signer, timeout=2.0)
                with pytest.raises(ground.RobotTimeout) as start_err:
                    await ground.start(duo.glink, duo.signer, lead_s=0.6, timeout=2.0, state_timeout=1.0)
                await asyncio.sleep(0.5)
            finally:
                stop.set()
                t.join()
    print(f"\n  push: {push_err.value}\n  start: {start_err.value}")
    assert "from robot2" in str(push_err.value) and "robot1" not in str(push_err.value).split(":")[0]
    assert "no state from robot2" in str(start_err.value)            # no prepare was sent
    assert robot1 and not any(state == "executing" or mode == "OFFBOARD" for state, mode in robot1), set(robot1)
    refused = duo.glink.refusals.totals
    for what in ("unsigned plan acks", "forged plan acks", "unsigned states", "forged states"):
        assert refused.get(what, 0) > 0, (what, refused)
    line = refusal_line(duo.flight_log(1))
    assert "forged states" in line and "unsigned states" in line, line


async def test_runner_processes_ride_out_floods_forgeries_and_a_masked_death(tmp_path, link_net):
    """Both runners as their own processes with the shipped peer timeouts (abort_after 0.8 s), as
    in the field. An attacker process puts a 50 MB message and a 5 MB one on every key, 100 MB of
    garbage plans and 3000 garbage commands: at the mock PX4s no setpoint gap exceeds 100 ms, no
    robot aborts or goes passive, no runner grows by 100 MB, no log floods. Then an attacker session
    forges corrections (200 Hz), "aborted" states and poses 0.1 m away: robot 2's setpoints stay on
    the plan and nobody aborts. Last, robot 2's runner is SIGKILLed while a forged liveliness token
    and replayed copies of its own poses mask its death: robot 1 holds within 1 s."""
    prefix = link_net.prefix
    endpoints = [link_net.endpoint("robot1"), link_net.endpoint("robot2")]
    async with runner_processes(tmp_path, link_net, plan=long_plan()) as duo:
        await duo.executing()
        await asyncio.sleep(0.3)
        rss0 = {r: duo.rss_mb(r) for r in (1, 2)}

        # 1. a 50 MB and a 5 MB message on every key, garbage plans and commands (another process)
        steps = flood_steps(prefix)
        cpu0 = {r: duo.cpu_s(r) for r in (1, 2)}
        t_attack = time.monotonic()
        # its own CPU is another computer's in the field
        assert await run_to_end(endpoints, steps, nice=19) == 0
        await asyncio.sleep(0.3)
        t_end = time.monotonic()
        gaps = {r: duo.ap(r).largest_gap(t_attack, t_end) for r in (1, 2)}
        quiet = {r: duo.ap(r).largest_gap(t_attack - 1.5, t_attack) for r in (1, 2)}   # the machine's own
        rss1 = {r: duo.rss_mb(r) for r in (1, 2)}
        cpu = {r: duo.cpu_s(r) - cpu0[r] for r in (1, 2)}
        print(f"\n  flood {t_end - t_attack - 0.3:.1f} s: largest setpoint gap at PX4 "
              f"{1e3 * gaps[1]:.0f} / {1e3 * gaps[2]:.0f} ms (1.5 s before: {1e3 * quiet[1]:.0f} / "
              f"{1e3 * quiet[2]:.0f} ms); RSS robot1 {rss0[1]:.0f} -> {rss1[1]:.0f} MB, "
              f"robot2 {rss0[2]:.0f} -> {rss1[2]:.0f} MB; CPU used meanwhile {cpu[1]:.2f} / {cpu[2]:.2f} s")
        for r in (1, 2):
            assert duo.state(r) == "executing" and duo.ap(r).mode == "OFFBOARD", (r, duo.state(r), duo.reason(r))
            assert gaps[r] < 0.100, f"robot{r}: a {1e3 * gaps[r]:.0f} ms gap in the setpoints PX4 received"
            assert rss1[r] - rss0[r] < 100, f"robot{r} grew {rss1[r] - rss0[r]:.0f} MB"

        # 2. forged corrections, "aborted" states and close poses from a raw Zenoh session
        with Attacker(endpoints) as att:
            att.record(keys.pose(prefix, 2))
            deviation = await _forge(duo, att, prefix)
            print(f"  forgeries: robot 2's setpoints within {100 * max(deviation):.1f} cm of the plan")
            assert max(deviation) < 0.10                     # a forged 0.5 m correction would show (0.3 m/s)
            for r in (1, 2):
                assert duo.state(r) == "executing" and duo.ap(r).mode == "OFFBOARD", (r, duo.reason(r))

            # 3. robot 2 killed while a forged token and its own replayed poses say it lives
            copies = att.copies(keys.pose(prefix, 2))
            assert len(copies) > 20
            att.token(keys.alive(prefix, "robot2"))
            stop = threading.Event()
            replayer = _in_thread(att.flood, keys.pose(prefix, 2), copies + [copies[-1]] * 50, 50.0, 3.0, stop)
            try:
                t_kill = time.monotonic()
                duo.kill(2)
                await wait_mode(duo.ap(1), "HOLD", 2.0)
                held_s = time.monotonic() - t_kill
            finally:
                stop.set()
                replayer.join()
        await wait_until(lambda: duo.state(1) == "aborted", 2.0, "robot 1 aborted")
        print(f"  robot 2 killed under a forged token + replayed poses: robot 1 in HOLD {held_s:.2f} s later "
              f"({duo.reason(1)})")
        assert held_s < 1.0 and "peer silent" in duo.reason(1)
        out = {r: duo.output(r) for r in (1, 2)}
    for r in (1, 2):
        refusal_lines = [row for row in out[r].splitlines() if "refused" in row]
        assert len(refusal_lines) < 40, f"{len(refusal_lines)} refusal lines in robot {r}'s output"
    assert f"on {keys.correction(prefix)}" in out[2]      # robot 2 (killed since) said it refused corrections
    line = refusal_line(duo.flight_log(1))
    print(f"  robot 1's flight log: {line}")
    for what in ("unsigned commands", "oversize poses", "forged states", "unsigned plans"):
        assert what in line, (what, line)
    assert "replayed poses" in line or "stale poses" in line, line
    assert duo.exit_codes["robot1"] == EXIT_INTERRUPTED


async def _forge(duo, att, prefix: str) -> list[float]:
    """1 s of forgeries at 200 Hz; returns robot 2's setpoint distances from its plan (m, world)."""
    forged = []
    for r in (1, 2):
        # robot r's peer, 0.1 m from robot r (a separation abort, were it believed), and "aborted"
        close = pose_json(3 - r, duo.rigs[r].true_world() + [0.0, 0.1, 0.0], state="aborted")
        st = state_json(r, "aborted", reason="forged")
        forged += [(keys.pose(prefix, 3 - r), close), (keys.state(prefix, r), st),
                   (keys.state(prefix, r), wrong_mac(st))]
    stop = threading.Event()

    def forge():
        i = 0
        while not stop.is_set():
            c = correction_json(10 ** 6 + i)
            att.put(keys.correction(prefix), c)
            att.put(keys.correction(prefix), wrong_mac(c))
            if i % 4 == 0:
                for key, data in forged:
                    att.put(key, data)
            i += 1
            time.sleep(0.005)
    rig2, path = duo.rigs[2], np.asarray(duo.plan.robot(2).position, float)
    deviation = []
    t = _in_thread(forge)
    try:
        for _ in range(25):
            await asyncio.sleep(0.04)
            # distance from the planned path (not the planned point: how late the mock reads its socket
            # would count then); the forged Δp (0.5 m in x and z) is across the path, which runs along y
            sp = rig2.transform.ned_to_world(np.asarray(rig2.ap.last_setpoint.position))
            deviation.append(float(np.min(np.linalg.norm(path - sp, axis=1))))
    finally:
        stop.set()
        t.join()
    return deviation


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
