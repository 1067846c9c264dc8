"""Faults end in HOLD with a reason (issue 12): a flight log that can no longer be written (a
file-size limit set on the real `mission run` process while it flies: the kernel's EFBIG, as on a
full disk) makes the runner hold, publish the abort with the reason (the peer holds too), say it on
stderr, keep running and leave the log readable; an unexpected exception in a runner holds first,
then ends `run` with the reason. Real MAVSDK + mock PX4s, real Zenoh, real runners."""
import asyncio
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission import cli, ground
from mission.flightlog import FlightLog, read_records
from mission.link.session import Link
from tests.runner_e2e_rig import (make_robot, robot2_process_in_flight, running_pair, short_plan, wait_mode,
                                 wait_until)

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(90)


@pytest.mark.slow
def test_a_write_error_stops_the_log_once_and_keeps_what_was_written(tmp_path):
    """In a child process limited to 64 KB per file (RLIMIT_FSIZE, SIGXFSZ ignored as `mission run`
    does): the log reports the kernel's error once and drops later records; the file reads back."""
    code = f"""
import resource, signal, sys
sys.path.insert(0, {str(ROOT)!r})
from mission.flightlog import FlightLog
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))
errors = []
log = FlightLog({str(tmp_path)!r}, prefix="robot1", flush_interval=0.0, fsync_interval=None)
log.on_error = errors.append
n = 0
for i in range(20000):
    log.log("telemetry", 1000.0 + i * 0.02, {{"i": i, "position": [i * 0.1, 2.0 * i, 3.0], "pad": str(i) * 20}})
    if log.error is None:
        n = i + 1
log.log("state", 2000.0, {{"state": "aborted"}})
log.close()
print(len(errors), n, log.path)
print(errors[0])
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    first, reason = out.stdout.strip().splitlines()
    count, written, path = first.split(" ", 2)
    assert count == "1" and "File too large" in reason and path in reason
    recs = [r for topic, _, r in read_records(path) if topic == "telemetry"]
    assert 0 < len(recs) <= int(written)
    assert [r["i"] for r in recs] == list(range(len(recs)))       # a readable prefix, nothing garbled


def test_log_calls_after_close_still_refuse(tmp_path):
    log = FlightLog(tmp_path, prefix="x")
    log.close()
    with pytest.raises(ValueError, match="closed"):
        log.log("t", 1.0, {})


@pytest.mark.slow
async def test_disk_full_while_flying_holds_both_publishes_the_reason_and_the_log_stays_readable(
        mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    async with robot2_process_in_flight(rigs, link_net, plan) as flight:
        proc, states2 = flight.proc, flight.states2
        (log2,) = (tmp_path / "logs").glob("robot2-*.mcap")
        # the medium is full: no byte more for this process's files (the kernel answers EFBIG)
        size = log2.stat().st_size
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (size, size))
        t = time.monotonic()
        st = await states2.wait_for(lambda s: s.state == "aborted", 5.0)
        await wait_mode(rigs[2].ap, "HOLD", 2.0)
        await wait_mode(rigs[1].ap, "HOLD", 2.0)
        hold_s = time.monotonic() - t
        assert "flight log" in st.reason and "File too large" in st.reason and str(log2) in st.reason
        await wait_until(lambda: rigs[1].runner.state.value == "aborted", 2.0, "robot 1 aborted too")
        assert "robot 2" in rigs[1].runner.reason
        await asyncio.sleep(0.5)
        assert proc.poll() is None                                  # still running, still answering
        assert (await states2.wait_for(lambda s: True, 2.0)).state == "aborted"
        # what was written is readable, up to the run's executing state
        states = [d["state"] for topic, _, d in read_records(log2) if topic == "state"]
        assert "executing" in states
        print(f"disk full -> both in HOLD after {hold_s:.2f} s")
        proc.send_signal(signal.SIGINT)
        await wait_until(lambda: proc.poll() is not None, 10.0, "the runner process to exit")
        await rigs[1].finish()
    err = flight.err
    assert proc.returncode == cli.EXIT_INTERRUPTED, err[-3000:]
    assert "cannot write the flight log" in err and "HOLD" in err


@pytest.mark.slow
async def test_an_unexpected_exception_holds_first_then_ends_the_run_with_the_reason(
        mock_vehicle_factory, link_net, tmp_path, caplog):
    from tests.runner_e2e_rig import fly_to_ready

    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    async with running_pair(rigs, link_net) as (glink, signer):
        await fly_to_ready(rigs, glink, signer, plan)
        await ground.start(glink, signer, lead_s=0.6, timeout=20.0, confirm_timeout=3.0)
        await asyncio.sleep(0.5)
        core = rigs[1].runner.core
        real_tick = core.tick

        def broken(now, obs):           # a bug in our own code, mid-flight
            if core.state.value == "executing":
                raise ZeroDivisionError("a bug")
            return real_tick(now, obs)

        core.tick = broken
        with caplog.at_level("INFO", logger="mission.runner"):
            await wait_mode(rigs[1].ap, "HOLD", 3.0)
            with pytest.raises(ZeroDivisionError):
                await asyncio.wait_for(rigs[1].task, 8.0)
        # the runner held it (not PX4's offboard-loss failsafe nor the setpoint watchdog)
        assert "robot1: stopped: vehicle in HOLD" in caplog.text
        assert "internal error: ZeroDivisionError: a bug: holding and stopping" in caplog.text
        rigs[1].task = None
        assert rigs[1].runner.stop_cause.text(rigs[1].runner.stop_detail) == "internal error: ZeroDivisionError: a bug"
        await wait_until(lambda: rigs[2].runner.state.value == "aborted", 3.0, "robot 2 told")
        await wait_mode(rigs[2].ap, "HOLD", 3.0)


@pytest.mark.slow
async def test_the_setpoint_guard_aborts_rather_than_send_a_jump(mock_vehicle_factory, link_net, tmp_path):
    """A 5 m jump appears in robot 1's trajectory mid-flight, behind the plan check (a bug): seen from
    the autopilot's side, no setpoint it received ever jumped; the runner aborted naming the guard."""
    import numpy as np

    from tests.runner_e2e_rig import fly_to_ready

    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    received: list = []

    async def watch_setpoints(ap):
        last = None
        while True:
            sp = ap.last_setpoint
            if sp is not None and sp is not last:
                received.append(np.array(sp.position, float))
                last = sp
            await asyncio.sleep(0.002)

    async with Link(link_net.settings("ground"), "ground") as glink:
        for rig in rigs.values():
            rig.start(connect_timeout=20.0)
        watcher = None
        try:
            await fly_to_ready(rigs, glink, signer, plan)
            await ground.start(glink, signer, lead_s=0.6, timeout=20.0, confirm_timeout=3.0)
            watcher = asyncio.create_task(watch_setpoints(rigs[1].ap))
            await asyncio.sleep(1.0)
            core = rigs[1].runner.core
            own = core._own
            t_jump = time.time() - core.t0 + 0.3

            class Jumping:                     # the trajectory jumps 5 m north 0.3 s from now
                def sample(self, t):
                    p, v, yaw = own.sample(t)
                    return (np.asarray(p) + [5.0, 0.0, 0.0] if t >= t_jump else p), v, yaw

            core._own = Jumping()
            await wait_until(lambda: rigs[1].runner.state.value == "aborted", 3.0, "robot 1 aborted")
            assert re.match(r"setpoint guard: setpoint moved (4\.9|5\.0)\d* m in \d+ ms", rigs[1].runner.reason)
            await wait_mode(rigs[1].ap, "HOLD", 3.0)
            await wait_until(lambda: rigs[2].runner.state.value == "aborted", 3.0, "robot 2 told")
            steps = np.linalg.norm(np.diff(np.array(received), axis=0), axis=1)
            # NED, at the autopilot: nothing of the 5 m jump (a late tick under load may legitimately
            # move a few centimetres more than one period's worth, so the bound is loose)
            assert len(received) > 20 and steps.max() < 1.0, steps.max()
        finally:
            if watcher is not None:
                watcher.cancel()
                await asyncio.gather(watcher, return_exceptions=True)
            for rig in rigs.values():
                await rig.finish()
