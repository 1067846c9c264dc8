"""The README's hand rehearsal, step by step, as a user types it: `mission plan`, `mission rehearse`
(two mock PX4s homed below the plan's start poses), `mission run` of both -sim configs, then
`mission push`, `mission start`, `mission status --once` and `mission abort` with the ground's -sim
config. Every command is a real process. The shipped -sim configs' fixed ports (14541/14542,
7450-7452) are swapped for free ones, so this test can run next to other simulations; nothing else
in them is changed. Slow (~1 min)."""
from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from mission.flightlog import read_records
from mission.ports import free_ports

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "data" / "water_channel-realtime.yaml"

pytestmark = pytest.mark.slow


def _configs(tmp: Path) -> dict[str, Path]:
    """config/*-sim.yaml copied to tmp/config with free ports (the key and the logs land in tmp)."""
    tcp, udp = free_ports(3), free_ports(2, socket.SOCK_DGRAM)
    ports = {"7450": tcp[0], "7451": tcp[1], "7452": tcp[2], "14541": udp[0], "14542": udp[1]}
    folder = tmp / "config"
    folder.mkdir()
    out = {}
    for name in ("robot1-sim", "robot2-sim", "ground-sim"):
        text = (ROOT / "config" / f"{name}.yaml").read_text()
        text = re.sub(r"127\.0\.0\.1:(7450|7451|7452|14541|14542)\b", lambda m: f"127.0.0.1:{ports[m.group(1)]}", text)
        out[name] = folder / f"{name}.yaml"
        out[name].write_text(text)
    return out


def _mission(*args: str, timeout: float = 120, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mission", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def test_the_readme_hand_rehearsal_flies_and_aborts(tmp_path):
    cfg = _configs(tmp_path)
    plan = tmp_path / "rehearsal" / "plan.json"
    assert _mission("plan", str(SCENARIO), "-o", str(plan), cwd=tmp_path).returncode == 0
    logs = {name: open(tmp_path / f"{name}.log", "w") for name in ("rehearse", "robot1", "robot2")}
    procs = {}
    try:
        procs["rehearse"] = subprocess.Popen(
            [sys.executable, "-m", "mission", "rehearse", str(SCENARIO), str(plan), "--robot1", str(cfg["robot1-sim"]),
             "--robot2", str(cfg["robot2-sim"])], stdout=logs["rehearse"], stderr=subprocess.STDOUT, cwd=tmp_path)
        for r in ("robot1", "robot2"):
            procs[r] = subprocess.Popen([sys.executable, "-m", "mission", "run", str(cfg[f"{r}-sim"])],
                                        stdout=logs[r], stderr=subprocess.STDOUT, cwd=tmp_path)
        ground = str(cfg["ground-sim"])
        push = _mission("push", str(plan), "--config", ground, "--timeout", "60", cwd=tmp_path)
        assert push.returncode == 0, push.stdout + push.stderr
        _until_both_hover(ground, tmp_path)       # as the README says: watch status, then start
        start = _mission("start", "--config", ground, cwd=tmp_path)
        assert start.returncode == 0, start.stdout + start.stderr + _tail(tmp_path)
        status = _mission("status", "--config", ground, "--once", cwd=tmp_path)
        assert status.returncode == 0 and "executing" in status.stdout, status.stdout + status.stderr
        abort = _mission("abort", "--config", ground, "--reason", "end of the rehearsal", cwd=tmp_path)
        assert abort.returncode == 0, abort.stdout + abort.stderr
    finally:
        for name in ("robot1", "robot2", "rehearse"):
            p = procs.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for f in logs.values():
            f.close()
    text = (tmp_path / "rehearse.log").read_text()
    assert "robot1: mock PX4 on udp 127.0.0.1:" in text and "below its start pose" in text
    assert "stopped; ground truth written to" in text
    # both runners logged the flight and its end (the -sim configs' log_dir: ../out/logs of their folder)
    for r in (1, 2):
        (log,) = (tmp_path / "out" / "logs").glob(f"robot{r}-*.mcap")
        states = [rec["state"] for topic, _, rec in read_records(log) if topic == "state"]
        assert "executing" in states and states[-1] == "aborted", states


HOVERING = re.compile(r"^robot(\d)\s+up\s+waiting_takeoff\s+HOLD\s+\S+\s+\S+\s+(\S+)", re.M)


def _until_both_hover(ground: str, cwd: Path, timeout: float = 60.0) -> None:
    """`mission status --once` until both robots are up, in HOLD in the air (their own take-off)."""
    import time

    deadline = time.monotonic() + timeout
    out = ""
    while time.monotonic() < deadline:
        out = _mission("status", "--config", ground, "--once", "--wait", "1", cwd=cwd).stdout
        if {int(r) for r, z in HOVERING.findall(out) if float(z) > 1.0} == {1, 2}:
            return
    raise AssertionError("the robots did not take off:\n" + out + _tail(cwd))


def _tail(tmp: Path) -> str:
    return "".join(f"\n--- {p.name}\n" + p.read_text()[-1500:] for p in sorted(tmp.glob("*.log")))
