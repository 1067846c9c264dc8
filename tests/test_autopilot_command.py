"""`mission autopilot` as a process: real MAVSDK discovers it; signals stop it; bad arguments exit 2."""
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from mission.vehicle import Vehicle

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "mission", "autopilot", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 0), (signal.SIGINT, 130)])
async def test_runs_until_signalled_and_is_discovered_with_its_home(free_udp_port, sig, code):
    proc = start("--port", str(free_udp_port), "--home", "37.4105,-5.9893,42.5", "--sysid", "3")
    try:
        async with Vehicle(f"udpin://127.0.0.1:{free_udp_port}") as v:
            await v.connect(15.0)
            s = await v.wait_for(lambda s: s.ekf_origin is not None, 5.0, "EKF origin")
            assert (s.ekf_origin.lat_deg, s.ekf_origin.lon_deg) == pytest.approx((37.4105, -5.9893), abs=1e-7)
            assert s.ekf_origin.alt_m == pytest.approx(42.5, abs=1e-3)
            assert await v._system.get_system_id() == 3
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == code, err
        assert "stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("args, message", [
    (["--port", "70000", "--home", "37,-5,30"], "--port: must be in 1..65535, got 70000"),
    (["--port", "14540", "--home", "37,-5"], "--home: must be 'lat,lon,alt'"),
    (["--port", "14540", "--home", "37,-500,30"], "--home: lon_deg: must be in [-180, 180]"),
    (["--port", "14540", "--home", "37,-5,30", "--sysid", "0"], "--sysid: must be in 1..254"),
    (["--port", "x", "--home", "37,-5,30"], "--port: must be an integer"),
])
def test_bad_arguments_exit_2_naming_the_argument(args, message):
    from mission.cli import main

    import io
    import contextlib
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["autopilot", *args])
    assert code == 2
    assert message in err.getvalue()
