"""`run_realtime`: the whole stack as separate processes (world with two MAVLink mock PX4s, two real
runners, the ground in-process) on loopback, in real time, on a 7 s water-channel plan."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from mission.flightlog import read_records
from mission.sim.fast import FastOptions, run_fast
from mission.sim.realtime import RealtimeOptions, run_realtime
from mission.sim.report import summarize
from mission.sim.settings import Event
from planner.scenario import load_scenario
from planner.shape import plan_scenario

pytestmark = pytest.mark.slow  # real processes / MAVSDK / Zenoh sessions / flights

SCENARIO = Path(__file__).parent / "data" / "water_channel-realtime.yaml"
REPO = Path(__file__).resolve().parents[1]
CHILD_MODULES = ("mission.sim.world_process", "mission.sim.sim_runner", "mission run", "mission.sim.procs")


@pytest.fixture(scope="module")
def plan():
    return plan_scenario(load_scenario(SCENARIO))


@pytest.fixture(scope="module")
def nominal(plan, tmp_path_factory):
    out = tmp_path_factory.mktemp("realtime-nominal")
    before = _our_processes()
    summary = run_realtime(SCENARIO, out, RealtimeOptions(plan=plan, progress=False, start_lead=1.0))
    return out, summary, before


def _our_processes() -> set[int]:
    """PIDs of this test process's descendants running one of the simulation's child programs
    (other engineers' simulations on the same machine are not ours)."""
    pids = set()
    for p in psutil.Process().children(recursive=True):
        try:
            cmd = " ".join(p.cmdline())
            if p.status() != psutil.STATUS_ZOMBIE and any(m in cmd for m in CHILD_MODULES):
                pids.add(p.pid)
        except psutil.NoSuchProcess:
            pass
    return pids


def _last_mode(log_dir: Path, robot: int) -> str:
    (path,) = sorted(log_dir.glob(f"robot{robot}-*.mcap"))
    modes = [r["flight_mode"] for topic, _, r in read_records(path) if topic == "telemetry"]
    return modes[-1]


@contextlib.contextmanager
def _orchestrator_in_flight(tmp_path: Path):
    """Start `python -m mission.sim.realtime` as a process and yield (proc, out, log_path) once the
    ground has sent the start (the robots are about to fly); killed on the way out if still running."""
    out = tmp_path / "out"
    log_path = tmp_path / "orchestrator.log"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "mission.sim.realtime", str(SCENARIO), "--out", str(out),
                                 "--no-figures", "--no-progress"], cwd=REPO, env=env, stdout=log,
                                stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60.0
        while "start sent" not in log_path.read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, log_path.read_text()[-3000:]
            time.sleep(0.1)
        assert "start sent" in log_path.read_text(), log_path.read_text()[-3000:]
        yield proc, out, log_path
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _exits_leaving_nothing(proc, log_path: Path, code: int, descendants) -> None:
    """The orchestrator exits with `code` within 40 s and none of its `descendants` is left running."""
    assert proc.wait(timeout=40) == code, log_path.read_text()[-3000:]
    for p in descendants:
        assert not p.is_running() or p.status() == psutil.STATUS_ZOMBIE, p


def test_nominal_flight_captures_the_litter_and_writes_the_outputs(nominal):
    out, summary, before = nominal
    why = json.dumps({k: v for k, v in summary.items() if k != "events"}, indent=1)[:4000]
    assert summary["outcome"] == "captured", why
    assert summary["captured"] is True and 0.0 < summary["captured_at"] < 7.0, why
    assert summary["aborts"] == [] and summary["failures"] == [] and summary["interrupted"] is None, why
    assert summary["mode"] == "realtime"
    assert json.loads((out / "summary.json").read_text()) == summary
    # What the robots flew: the hook followed p_hook and the robots kept apart (the MAVLink loop with
    # two EKF origins, the rope's pull and the runners' world<->NED conversions all in it).
    assert summary["hook_tracking"]["rms"] < 0.25, why
    assert summary["min_separation"] > 0.8, why         # config/robot*.yaml's limit, not a relaxed one
    assert summary["estimate_error"]["frames_with_estimate"] > 50, why  # robot 1 saw the rope all along
    for name in ("trajectories_3d.png", "shape.png", "hook.png", "sim.mcap"):
        assert (out / name).stat().st_size > 1000, name
    for robot in (1, 2):
        assert len(list((out / "logs").glob(f"robot{robot}-*.mcap"))) == 1
    assert summary["final_modes"] == {"robot1": "HOLD", "robot2": "HOLD"}, why   # the runners' clean stop
    # Runners stopped by SIGINT (their clean stop), the world by SIGINT too (exit 0).
    assert summary["processes"] == {"robot1": "exited with code 130", "robot2": "exited with code 130",
                                    "world": "exited with code 0"}, why
    assert _our_processes() - before == set()


def test_flight_logs_and_sim_mcap_open_with_foxglove_schemas_on_one_time_axis(nominal):
    """The real runners' flight logs and the orchestrator's sim.mcap: Foxglove's well-known schemas
    (schema names read from the files, every message decoded from the schema in the file) and the
    same time axis (sim.mcap's messages fall inside the robots' logs' time span)."""
    from tests.test_foxglove_log import decoded

    out, _, _ = nominal
    spans = {}
    for robot in (1, 2):
        (path,) = (out / "logs").glob(f"robot{robot}-*.mcap")
        got = decoded(path)
        assert {s for _, s, _ in got["/tf"]} == {"foxglove.FrameTransform"}
        assert {m.child_frame_id for _, _, m in got["/tf"]} == ({"robot1", "robot1_camera"} if robot == 1 else {"robot2"})
        assert {s for _, s, _ in got[f"/robot{robot}/fix"]} == {"foxglove.LocationFix"}
        assert {s for _, s, _ in got["/scene/plan"]} == {"foxglove.SceneUpdate"}
        if robot == 1:
            assert len(got["/scene/rope_estimate"]) > 50
        times = [t for _, t, _ in read_records(path)]
        spans[robot] = (min(times), max(times))
    sim = decoded(out / "sim.mcap")
    for topic in ("/tf", "/robot1/fix", "/robot2/fix", "/scene/rope_true", "/scene/rope_estimate", "/scene/plan",
                  "/scene/litter"):
        assert topic in sim, topic
    t_sim = [t for t, _, _ in sim["/tf"]]
    lo, hi = max(s[0] for s in spans.values()), min(s[1] for s in spans.values())
    assert lo <= min(t_sim) and max(t_sim) <= hi + 3.0, (min(t_sim), max(t_sim), spans)   # was 32 s off


def test_fast_and_realtime_agree_on_the_nominal_flight(nominal, plan):
    """Same scenario, same planner, runner cores, estimator model and servo: the in-process --fast
    mode and the real stack must tell the same story. Tolerances: the capture time within 0.6 s
    (real-time ticks, MAVLink latency and the transit end differ), the hook tracking RMS within
    0.1 m, the minimum separation within 0.1 m."""
    _, rt, _ = nominal
    scenario = load_scenario(SCENARIO)
    fast = summarize(run_fast(scenario, plan, options=FastOptions()))
    assert fast["captured"] and rt["captured"]
    assert abs(fast["captured_at"] - rt["captured_at"]) < 0.6
    assert abs(fast["hook_tracking"]["rms"] - rt["hook_tracking"]["rms"]) < 0.1
    assert abs(fast["min_separation"] - rt["min_separation"]) < 0.1


def test_killed_robot2_leaves_robot1_holding_with_the_reason(plan, tmp_path):
    before = _our_processes()
    opts = RealtimeOptions(plan=plan, progress=False, figures=False, start_lead=1.0,
                           events=(Event(2.0, "kill", "robot2"),))
    summary = run_realtime(SCENARIO, tmp_path, opts)
    assert summary["outcome"] == "aborted"
    assert summary["processes"]["robot2"] == "killed by SIGKILL"
    killed = [e for e in summary["events"] if e["what"] == "killed"]
    assert [e["robot"] for e in killed] == ["robot2"] and killed[0]["t"] == pytest.approx(2.0, abs=0.3)
    holds = [a for a in summary["aborts"] if a["robot"] == "robot1"]
    assert holds, summary["aborts"]
    assert "robot2" in holds[0]["reason"] or "peer" in holds[0]["reason"]
    assert holds[0]["t"] > killed[0]["t"]
    assert summary["final_modes"]["robot1"] == "HOLD"
    assert _last_mode(tmp_path / "logs", 1) == "HOLD"            # and robot 1's runner saw it
    assert summary["failures"] == []                   # the kill was scripted: not a failure of the run
    assert _our_processes() - before == set()


def test_sigint_to_the_orchestrator_mid_flight_leaves_no_process(plan, tmp_path):
    with _orchestrator_in_flight(tmp_path) as (proc, out, log_path):
        time.sleep(6.0)                                 # in flight: t0 + ~1 s (start_lead_s 5 s)
        descendants = psutil.Process(proc.pid).children(recursive=True)
        assert len(descendants) >= 3
        proc.send_signal(signal.SIGINT)
        _exits_leaving_nothing(proc, log_path, 130, descendants)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] == "SIGINT received" and summary["outcome"] == "interrupted"
    # The robots were told to hold before their processes were stopped.
    assert {a["robot"] for a in summary["aborts"]} >= {"robot1", "robot2"}
    assert all("SIGINT" in a["reason"] for a in summary["aborts"] if a["robot"] in ("robot1", "robot2"))


def test_pilot_rc_switch_on_robot1_ends_with_robot2_holding(plan, tmp_path):
    """The pilot flips robot 1's RC mode switch at 2 s: its runner goes passive (never fights the
    pilot: PX4 stays in the pilot's POSCTL) and robot 2 holds, each with the reason in the summary."""
    opts = RealtimeOptions(plan=plan, progress=False, figures=False, start_lead=1.0,
                           events=(Event(2.0, "rc_switch", "robot1"),))
    summary = run_realtime(SCENARIO, tmp_path, opts)
    assert summary["outcome"] == "aborted"
    fault = [e for e in summary["events"] if e["what"] == "fault"]
    assert fault and fault[0]["robot"] == "robot1" and fault[0]["t"] == pytest.approx(2.0, abs=0.2)
    pilot = [a for a in summary["aborts"] if a["robot"] == "robot1"]
    hold = [a for a in summary["aborts"] if a["robot"] == "robot2"]
    assert pilot and hold, summary["aborts"]
    assert "POSCTL" in pilot[0]["reason"] or "pilot" in pilot[0]["reason"]
    assert hold[0]["t"] >= fault[0]["t"]
    assert summary["final_modes"] == {"robot1": "POSCTL", "robot2": "HOLD"}


def test_a_crashed_world_process_stops_the_run_and_is_named(tmp_path):
    """One part dies on its own (the world, SIGKILLed from outside): the orchestrator aborts the
    robots, stops the rest, names the dead part and why, and leaves no process behind."""
    with _orchestrator_in_flight(tmp_path) as (proc, out, log_path):
        time.sleep(8.0)                                 # t0 + ~3 s (start_lead_s 5 s of config/ground.yaml):
                                                        # a record checkpoint (every 2 s) after t0
        descendants = psutil.Process(proc.pid).children(recursive=True)
        (world,) = [p for p in descendants if "mission.sim.world_process" in " ".join(p.cmdline())]
        world.kill()
        _exits_leaving_nothing(proc, log_path, 1, descendants)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["processes"]["world"] == "killed by SIGKILL"
    assert summary["failures"] and summary["failures"][0].startswith("world killed by SIGKILL")
    assert summary["outcome"] == "aborted" and not summary["captured"]
    died = [e for e in summary["events"] if e["what"] == "died"]
    assert died and "world" in died[0]["reason"]
    # The truth up to the crash survived (checkpointed), and both robots were told to stop.
    assert summary["duration"] > 0.0
    assert {a["robot"] for a in summary["aborts"]} >= {"robot1", "robot2"}
