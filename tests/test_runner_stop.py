"""Issue 4: a runner's stop always completes.

The hang: the action worker bounded each action with `asyncio.wait_for`, which in Python 3.11
swallows a cancellation that arrives in the same loop iteration as the action's completion; the
worker then waited for the next action forever and `_run_linked`'s stop never returned. The
deterministic tests below create exactly that coincidence (the operation completes, then the task
is cancelled, before the loop runs again); the last one stops a real runner on a real mock
autopilot (real MAVSDK) that has just been switched off, with a HOLD in flight."""
import asyncio
import json
import logging
import time

import pytest

from mission.config import RobotConfig
from mission.runner import Runner, bounded
from mission.runner_core import Action
from tests.runner_e2e_rig import robot_config_dict

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


async def _until_waiting(task: asyncio.Task, fut: asyncio.Future) -> None:
    """Let the loop run until `task` is parked on `fut` (someone awaits it)."""
    for _ in range(100):
        if fut._callbacks:               # a waiter registered its wake-up on fut
            return
        await asyncio.sleep(0)
    raise AssertionError(f"{task.get_name()} never waited on the future")


async def test_asyncio_wait_for_loses_this_cancellation_and_bounded_does_not():
    """The reference behaviour this fix works around (checked on the real asyncio of this Python):
    if the result and the cancellation arrive together, wait_for returns the result; `bounded` raises."""
    outcomes = {}
    for name, wrap in (("wait_for", asyncio.wait_for), ("bounded", bounded)):
        fut = asyncio.get_running_loop().create_future()

        async def op():
            return await fut

        async def caller():
            return await wrap(op(), 5.0)

        task = asyncio.create_task(caller(), name=name)
        await _until_waiting(task, fut)
        fut.set_result("done")
        task.cancel()                    # same loop iteration as the completion
        try:
            outcomes[name] = await task
        except asyncio.CancelledError:
            outcomes[name] = "cancelled"
    assert outcomes["bounded"] == "cancelled"
    if outcomes["wait_for"] != "cancelled":   # Python 3.11: the cancellation is swallowed
        assert outcomes["wait_for"] == "done"


async def test_bounded_times_out_and_cancels_the_operation():
    cancelled = asyncio.Event()

    async def never():
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            cancelled.set()
            raise

    t = time.monotonic()
    with pytest.raises(asyncio.TimeoutError):    # the builtin TimeoutError only from Python 3.11
        await bounded(never(), 0.05)
    assert cancelled.is_set() and time.monotonic() - t < 1.0


class _HoldGate:
    """The vehicle interface the action worker uses, with a HOLD the test completes at will."""

    def __init__(self):
        self.hold_started = asyncio.Event()
        self.release: asyncio.Future | None = None
        self.calls = 0

    async def hold(self) -> None:
        self.calls += 1
        self.release = asyncio.get_running_loop().create_future()
        self.hold_started.set()
        await self.release


@pytest.fixture
def runner(tmp_path, link_net) -> Runner:
    d = robot_config_dict(2, link_net.link_section("robot2"), 9, tmp_path / "logs")
    path = tmp_path / "robot2.yaml"
    path.write_text(json.dumps(d))
    return Runner(RobotConfig.load(path), connect_timeout=5.0)


async def test_action_worker_ends_when_cancelled_as_its_action_completes(runner):
    """Stop while a HOLD is in flight, its ack arriving in the same loop iteration: the worker ends."""
    vehicle = _HoldGate()
    runner._vehicle_ready = True
    runner._actions = asyncio.Queue()
    worker = asyncio.create_task(runner._action_worker(vehicle), name="robot2:actions")
    runner._actions.put_nowait(Action.HOLD)
    await asyncio.wait_for(vehicle.hold_started.wait(), 2.0)
    await _until_waiting(worker, vehicle.release)
    vehicle.release.set_result(None)     # the ack ...
    worker.cancel()                      # ... and the stop, together
    done, _ = await asyncio.wait([worker], timeout=2.0)
    assert worker in done, "the action worker lost its cancellation and waits for the next action"
    assert worker.cancelled()


async def test_workers_that_ignore_cancellation_do_not_block_the_stop(runner, caplog):
    """`_end_workers` is bounded: a worker that never ends is named in the log, the stop goes on."""
    release = asyncio.Event()

    async def stubborn():
        while not release.is_set():
            try:
                await release.wait()
            except asyncio.CancelledError:
                pass                     # a library that swallows cancellations

    task = asyncio.create_task(stubborn(), name="robot2:stubborn")
    await asyncio.sleep(0)
    t = time.monotonic()
    with caplog.at_level(logging.ERROR, logger="mission.runner"):
        await runner._end_workers([task])
    elapsed = time.monotonic() - t
    assert elapsed < 3.0
    assert "robot2:stubborn did not end" in caplog.text
    release.set()
    await asyncio.wait_for(task, 2.0)


async def test_stop_with_a_hold_in_flight_on_an_autopilot_that_is_gone(mock_vehicle_factory, link_net, tmp_path,
                                                                       caplog):
    """Real runner, real MAVSDK, real mock PX4: the autopilot is switched off, a HOLD is in flight
    (it can never be acknowledged) and the runner is stopped: the run ends within a few seconds."""
    ap = mock_vehicle_factory(sysid=2)
    d = robot_config_dict(2, link_net.link_section("robot2"), ap.port, tmp_path / "logs")
    path = tmp_path / "robot2.yaml"
    path.write_text(json.dumps(d))
    runner = Runner(RobotConfig.load(path), connect_timeout=10.0)
    stop = asyncio.Event()
    task = asyncio.create_task(runner.run(stop), name="runner2")
    try:
        deadline = time.monotonic() + 15.0
        while not runner._vehicle_ready:
            assert not task.done(), task
            assert time.monotonic() < deadline, "the runner never connected to the mock"
            await asyncio.sleep(0.02)
        ap.stop()
        runner._actions.put_nowait(Action.HOLD)
        await asyncio.sleep(0.3)          # the HOLD is waiting for an ack that will never come
        t = time.monotonic()
        stop.set()
        summary = await asyncio.wait_for(task, 10.0)
        elapsed = time.monotonic() - t
    finally:
        if not task.done():
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    assert summary.stop_cause == "stop requested"
    assert elapsed < 6.0, f"stop took {elapsed:.1f} s"
