"""Clocks that disagree, with the real runners (real MAVSDK, mock PX4s, real Zenoh) and the real
ground start (issue 11): no robot is ever left executing alone for more than 1 s.

- robot 2's clock 80 ms ahead: both robots measure the same offset (symmetric exchange) and both
  refuse the start; the ground returns at once with the reason and sends abort; then, in the same
  flight, 50 ms ahead (at the limit): whatever each robot decides, the commit window ends a lone start;
- a +2 s step of robot 2's clock in flight: both hold within a second, each naming the clock offset
  (their poses are refused for their time), and robot 2's plan time (monotonic from t0) did not jump."""
import asyncio
import contextlib
import re
import time

import numpy as np
import pytest

from mission import ground
from mission.link.session import Link
from tests.runner_e2e_rig import fly_to_ready, make_robot, short_plan, wait_mode, wait_until
from tests.test_runner_e2e_faults import Duo

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90), pytest.mark.usefixtures("no_python_thread_leak")]


@contextlib.asynccontextmanager
async def skewed_duo(mock_vehicle_factory, link_net, tmp_path, offset: list, **cfg_over):
    """Two runners; robot 2's wall clock is time.time() + offset[0] (change offset[0] to step it).
    `cfg_over`: robot config overrides (tests.runner_e2e_rig.make_robot)."""
    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path, **cfg_over) for r in (1, 2)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    async with Link(link_net.settings("ground"), "ground") as glink:
        rigs[1].start(connect_timeout=20.0)
        rigs[2].start(connect_timeout=20.0, wall_clock=lambda: time.time() + offset[0])
        try:
            yield Duo(rigs, glink, signer, plan)
        finally:
            for rig in rigs.values():
                try:
                    await rig.finish()
                except asyncio.CancelledError:
                    pass


async def _track_states(duo, out: list, stop: asyncio.Event) -> None:
    while not stop.is_set():
        out.append((time.monotonic(), duo[1].runner.state.value, duo[2].runner.state.value))
        await asyncio.sleep(0.01)


def _longest_alone(track) -> float:
    """Longest time exactly one robot was executing (s)."""
    longest, since = 0.0, None
    for t, a, b in track:
        alone = (a == "executing") != (b == "executing")
        if alone and since is None:
            since = t
        if not alone and since is not None:
            longest, since = max(longest, t - since), None
    if since is not None:
        longest = max(longest, track[-1][0] - since)
    return longest


async def _both_measured(duo) -> dict:
    await wait_until(lambda: all(duo[r].runner.clock_offset.agreed() is not None for r in (1, 2)), 5.0,
                     "both robots measuring the clock offset")
    return {r: duo[r].runner.clock_offset.agreed() for r in (1, 2)}


async def test_80_then_50_ms_apart_never_leave_one_robot_executing_alone(mock_vehicle_factory, link_net, tmp_path):
    """One flight, two starts: robot 2's clock 80 ms ahead, then 50 ms (at the limit)."""
    offset = [0.080]
    async with skewed_duo(mock_vehicle_factory, link_net, tmp_path, offset) as duo:
        await fly_to_ready(duo.rigs, duo.glink, duo.signer, duo.plan)
        # 80 ms: both measure it alike, both refuse the start, the ground says why and sends abort
        seen = await _both_measured(duo)
        assert seen[1] == pytest.approx(0.080, abs=0.01) and seen[2] == pytest.approx(-0.080, abs=0.01)
        assert seen[1] == pytest.approx(-seen[2], abs=1e-3)            # one figure, agreed
        track, stop = [], asyncio.Event()
        tracker = asyncio.create_task(_track_states(duo, track, stop))
        t = time.monotonic()
        with pytest.raises(ground.RobotFailed) as err:
            await ground.start(duo.glink, duo.signer, lead_s=1.0, timeout=20.0, confirm_timeout=3.0)
        returned_s = time.monotonic() - t
        await asyncio.sleep(1.5)
        stop.set()
        await tracker
        # whichever robot answers first: robot 1 sees +80 ms, robot 2 -80 ms (measured: within 10 ms, as above)
        said = re.search(r"robot[12] refused start: .*disagree by (-?\d+) ms", str(err.value))
        assert said and abs(abs(int(said.group(1))) - 80) <= 10, str(err.value)
        assert "abort sent to robot1 and robot2" in str(err.value)
        assert returned_s < 10.0
        assert not any("executing" in (a, b) for _, a, b in track)

        # 50 ms: whatever each robot decides, the commit window ends a lone start (a new run after
        # the aborted one, same plan)
        offset[0] = 0.050
        await wait_until(lambda: all(duo[r].runner.clock_offset.agreed() is not None
                                     and abs(abs(duo[r].runner.clock_offset.agreed()) - 0.050) < 0.01
                                     for r in (1, 2)), 6.0, "both robots measuring 50 ms")
        track, stop = [], asyncio.Event()
        tracker = asyncio.create_task(_track_states(duo, track, stop))
        try:
            await ground.start(duo.glink, duo.signer, lead_s=1.0, timeout=20.0, confirm_timeout=3.0)
            outcome = "started"
        except ground.GroundError as exc:
            outcome = f"refused: {exc}"
        await asyncio.sleep(2.0)
        stop.set()
        await tracker
    print(f"\n  80 ms apart: refused; 50 ms apart: {outcome}; longest alone {_longest_alone(track):.2f} s")
    assert _longest_alone(track) < 1.0


async def test_a_2_s_clock_step_in_flight_holds_both_within_1_s(mock_vehicle_factory, link_net, tmp_path):
    offset = [0.0]
    async with skewed_duo(mock_vehicle_factory, link_net, tmp_path, offset) as duo:
        t0 = await duo.executing(lead=0.6)
        await asyncio.sleep(1.0)
        r2 = duo[2]
        plan_t = lambda: time.time() - t0                             # the true plan time
        before = r2.true_world()
        t_step = time.monotonic()
        offset[0] = 2.0                                                # robot 2's clock jumps 2 s ahead
        await asyncio.gather(wait_mode(duo[1].ap, "HOLD", 2.0), wait_mode(r2.ap, "HOLD", 2.0))
        held_s = time.monotonic() - t_step
        # robot 2 kept flying its plan at the true plan time until it held: no 2 s jump along the plan
        expected = np.asarray(r2.runner.core._own.sample(min(plan_t(), duo.plan.duration))[0])
        moved = float(np.linalg.norm(r2.true_world() - before))
    print(f"\n  2 s step: both in HOLD {held_s:.2f} s later; robot 1: {duo[1].runner.reason}; "
          f"robot 2: {r2.runner.reason}; robot 2 moved {moved:.2f} m")
    assert held_s < 1.0
    assert duo[1].runner.state.value == r2.runner.state.value == "aborted"
    # the reason names the clocks (robot 2's poses arrive 2 s ahead of robot 1's clock, robot 1's
    # 2 s behind robot 2's), not a silent peer alone
    for r, sign in ((1, 1.0), (2, -1.0)):
        said = re.search(r"clocks of the two robots disagree by ([-+]\d+\.\d) s", duo[r].runner.reason)
        assert said and float(said.group(1)) == pytest.approx(2.0 * sign, abs=0.15), duo[r].runner.reason
    assert float(np.linalg.norm(r2.true_world() - expected)) < 1.0
