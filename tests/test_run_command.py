"""`mission run ROBOT.yaml` as a real process: config errors exit 2 naming the key; a runner
flying in offboard and stopped with SIGINT puts its vehicle in HOLD, tells its peer (which holds
too), finishes its flight log and exits 130. Robot 1 runs in the test's loop, robot 2 is the
subprocess; both on real MAVSDK + mock PX4s and real Zenoh."""
import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission import cli
from mission.flightlog import read_records
from tests.runner_e2e_rig import make_robot, robot2_process_in_flight, short_plan, wait_mode, wait_until

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


def test_bad_config_exits_2_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "robot1.yaml"
    bad.write_text("robot: 1\nautopilot_url: udp://127.0.0.1:14540\n")
    assert cli.main(["run", str(bad)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "autopilot_url" in err and "udpin://" in err
    assert cli.main(["run", str(tmp_path / "missing.yaml")]) == cli.EXIT_BAD_INPUT
    assert "missing.yaml" in capsys.readouterr().err


async def test_sigint_stops_a_flying_runner_into_hold(mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    async with robot2_process_in_flight(rigs, link_net, plan) as flight:
        proc = flight.proc
        assert proc.poll() is None
        t = time.monotonic()
        proc.send_signal(signal.SIGINT)
        await asyncio.gather(wait_mode(rigs[2].ap, "HOLD", 2.0), wait_mode(rigs[1].ap, "HOLD", 2.0))
        both_hold_s = time.monotonic() - t
        st = await flight.states2.wait_for(lambda s: s.state == "aborted", 2.0)
        assert "runner stopped" in st.reason
        await wait_until(lambda: proc.poll() is not None, 10.0, "the runner process to exit")
        assert rigs[1].runner.state.value == "aborted" and "robot 2" in rigs[1].runner.reason
        assert both_hold_s < 1.0
        await rigs[1].finish()
    out, err = flight.out, flight.err
    assert proc.returncode == cli.EXIT_INTERRUPTED, err[-2000:]
    assert "stopped in state aborted" in out
    log_path = out.rsplit("flight log ", 1)[1].strip()
    states = [d["state"] for topic, _, d in read_records(log_path) if topic == "state"]
    assert states[-2:] == ["executing", "aborted"]


def test_silent_autopilot_exits_3_naming_it(link_net, tmp_path):
    """No autopilot behind `autopilot_url`: the runner gives up after --connect-timeout, closes the
    link and exits 3 (mission.exitcodes.TIMEOUT), the cause printed on its summary line."""
    import json
    import socket

    from mission.ports import free_port
    from tests.runner_e2e_rig import robot_config_dict

    cfg = tmp_path / "robot2.yaml"
    cfg.write_text(json.dumps(robot_config_dict(2, link_net.link_section("robot2"), free_port(socket.SOCK_DGRAM),
                                                tmp_path / "logs")))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "mission", "run", str(cfg), "--connect-timeout", "1"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=45)
    assert proc.returncode == cli.EXIT_TIMEOUT, proc.stderr[-2000:]
    assert "(autopilot: " in proc.stdout and "stopped in state" in proc.stdout
