"""Benchmark of the onboard runner (prints measured figures; no pass/fail).

A whole mission on this machine, as on the robots: robot 1's `mission.runner.Runner` runs in this
process (measured); robot 2 is a `mission run` process; both autopilots are `mission autopilot`
processes (mock PX4 over MAVLink, different EKF origins); the ground (push, start) and a pose
listener run in this process. The plan is config/scenarios/grass_straight.yaml (18 s), the runners
take off by themselves (auto_takeoff), transit, execute and finish; then everything is stopped.

Figures, per condition:
- setpoint tick lateness at 50 Hz: wake-up time minus the absolute deadline (p50/p99/max, ms), the
  period deviation |Δwake - T| (p99/max) and the deadlines skipped, over the whole run and while
  executing; the work of one tick (p50/p99);
- pose latency over the link: the ground's receive time (in Zenoh's delivery thread) minus the
  Pose's stamp (taken at the start of robot 1's tick, published right after reading the telemetry;
  p50/p99, ms), both Zenoh sessions in this process, loopback.

Conditions: "idle"; "worker": robot 1 runs the rope estimator at 30 Hz on 640x480 frames
(pre-rendered synthetic frames replayed from an uncompressed .npz, as a camera would deliver them)
in a worker THREAD (`PerceptionWorker`, camera.worker: thread); "process": the same in a child
PROCESS (`PerceptionProcess`, camera.worker: process); "loaded" / "loaded-process": the same as
worker / process AND a CPU hog process busy-loops (on a 2-core machine it takes the other core).
Targets: lateness p99 <= 5 ms, pose latency p99 <= 3 ms.

Measured on the 2-core dev machine, shared with other engineers' test runs (even "idle" ranged
1.9-11 ms p99 between runs: compare only conditions of the same run). Tick lateness p99 over the
whole run, thread vs process, pairs of the same run, child under SCHED_IDLE + nice 10: worker 4.5 vs
process 2.3 ms, loaded 8.3 vs 2.9 and 18 vs 9.3 ms (one run); 4.6 vs 21 and loaded 27 vs 12 ms
(another); 9.8 vs 15 and 19 vs 17 ms (a third): the process wins 5 of 7 pairs, but the machine's
noise is as large as the effect. The loaded child starves (206-741 estimates instead of ~830).
With nice alone (no SCHED_IDLE) the loaded process condition was worse than the thread (p99 13-16
vs 5-22 ms): EEVDF lets the running child finish its slice before the woken loop runs.

    OMP_NUM_THREADS=1 .venv/bin/python bench/runner.py [--conditions idle worker process loaded loaded-process]
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mission import ground  # noqa: E402
from mission.config import RobotConfig  # noqa: E402
from mission.frames import GeoPoint, world_to_geodetic  # noqa: E402
from mission.link.auth import generate_key_file  # noqa: E402
from mission.link.session import Link  # noqa: E402
from mission.link.settings import LinkSettings  # noqa: E402
from mission.ports import free_port  # noqa: E402
from mission.runner import Runner  # noqa: E402

BASE = GeoPoint(37.4125, -6.0011, 10.0)
SCENARIO = ROOT / "config" / "scenarios" / "grass_straight.yaml"


def pct(a, q):
    return float(np.percentile(np.asarray(a), q)) if len(a) else float("nan")


def robot_cfg(robot, tcp, udp, key, log_dir, leader=False) -> dict:
    nodes = {"ground": tcp[0], "robot1": tcp[1], "robot2": tcp[2]}
    me = f"robot{robot}"
    return {
        "robot": robot, "role": "leader" if leader else "follower",
        "autopilot_url": f"udpin://127.0.0.1:{udp}",
        "world_origin": {"lat_deg": BASE.lat_deg, "lon_deg": BASE.lon_deg, "alt_m": BASE.alt_m},
        "link": {"prefix": "bench", "listen": [f"tcp/127.0.0.1:{nodes[me]}"],
                 "connect": [f"tcp/127.0.0.1:{p}" for n, p in nodes.items() if n != me], "key_file": str(key),
                 "open_delay_ms": 100},
        "setpoint_rate_hz": 50, "auto_takeoff": True, "takeoff_altitude": 1.6,
        "transit": {"speed": 1.0, "accel": 1.0, "arrive_radius": 0.3},
        "limits": {"geofence": {"box": {"min": [-20.0, -20.0], "max": [20.0, 20.0]}, "z_min": 0.3, "z_max": 8.0},
                   "min_separation": 0.5, "battery_min_percent": 20},
        "log_dir": str(log_dir),
        "camera": {"source": "synthetic" if leader else "none"},
        "servo": {"enabled": False},
    }


def prerendered_frames(plan, n=8):
    from perception.settings import PerceptionSettings
    from perception.sources.synthetic import SyntheticCamera

    cam = SyntheticCamera(PerceptionSettings())
    z = np.array([0.0, 0.0, plan.attach_offset])
    frames = []
    for i in range(n):
        t = plan.duration * i / n
        p1, _, yaw = plan.robot(1).sample(t)
        p2 = plan.robot(2).sample(t)[0]
        frames.append(cam.render(cam.camera_pose(p1, yaw), np.asarray(p1) - z, np.asarray(p2) - z, 2.8,
                                 background="grass", rng=i))
    return frames


CONDITIONS = ("idle", "worker", "process", "loaded", "loaded-process")


async def one_run(condition: str, plan, tmp: Path) -> dict:
    import functools

    from mission.runner_perception import PerceptionProcess, PerceptionWorker, recorded_source
    from perception.sources.recorded import write_npz

    tcp = [free_port() for _ in range(3)]
    udp = [free_port(socket.SOCK_DGRAM) for _ in range(2)]
    key = tmp / "link.key"
    generate_key_file(key)
    procs = []
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    py = sys.executable
    for r in (1, 2):
        start = np.asarray(plan.robot(r).position[0])
        home = world_to_geodetic(np.array([start[0] + (-0.3 if r == 1 else 0.3), start[1], 0.0]), BASE)
        procs.append(subprocess.Popen([py, "-m", "mission", "autopilot", "--port", str(udp[r - 1]), "--home",
                                       f"{home.lat_deg:.8f},{home.lon_deg:.8f},{home.alt_m:.3f}", "--sysid", str(r)],
                                      cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    paths = {}
    for r in (1, 2):
        paths[r] = tmp / f"robot{r}.yaml"
        paths[r].write_text(json.dumps(robot_cfg(r, tcp, udp[r - 1], key, tmp / "logs", leader=(r == 1 and condition != "idle"))))
    procs.append(subprocess.Popen([py, "-m", "mission", "run", str(paths[2]), "--connect-timeout", "30"],
                                  cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    hog = None
    worker = None
    if condition != "idle":
        if condition.startswith("loaded"):
            hog = subprocess.Popen([py, "-c", "while True: pass"])
        recording = tmp / "frames.npz"
        write_npz(recording, prerendered_frames(plan), 2.8, compress=False)
        cfg1 = RobotConfig.load(paths[1])
        factory = functools.partial(recorded_source, path=str(recording), loop=True)
        if condition.endswith("process"):
            worker = PerceptionProcess(factory, cfg1.perception, rate_hz=30.0)
        else:
            read, close = factory(cfg1.perception, lambda: None)
            worker = PerceptionWorker(read, cfg1.perception, rate_hz=30.0, on_close=close)
    cfg1 = RobotConfig.load(paths[1])
    runner = Runner(cfg1, perception=worker, connect_timeout=30.0)
    stop = asyncio.Event()
    gsettings = LinkSettings(prefix="bench", listen=(f"tcp/127.0.0.1:{tcp[0]}",),
                             connect=(f"tcp/127.0.0.1:{tcp[1]}", f"tcp/127.0.0.1:{tcp[2]}"), key_file=key,
                             open_delay_ms=100)
    latency, exec_marks = [], {}
    try:
        async with Link(gsettings, "ground") as glink:
            task = asyncio.create_task(runner.run(stop))
            import zenoh

            from mission.link import keys
            from mission.link.messages import Pose

            # measured in Zenoh's delivery thread (the ground is another computer: its loop is not
            # robot 1's loop, which this process shares)
            glink.session.declare_subscriber(keys.pose("bench", 1), zenoh.handlers.Callback(
                lambda s: latency.append(time.time() - Pose.from_bytes(s.payload.to_bytes()).t)))
            poses2, states2 = glink.poses(2), glink.states(2)
            signer = ground.GroundSigner.from_settings(gsettings)
            await ground.push_plan(glink, plan.to_dict(), signer, timeout=30.0)
            deadline = time.monotonic() + 30
            while not (runner.state.value == "waiting_takeoff" and runner.last_telemetry.in_air
                       and runner.last_telemetry.position[2] > 1.3 and poses2.latest is not None
                       and poses2.latest.position[2] > 1.3 and states2.latest.state == "waiting_takeoff"):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"robots not in the air: robot1 {runner.state.value}, robot2 "
                                       f"{states2.latest.state if states2.latest else None}")
                await asyncio.sleep(0.05)
            await ground.start(glink, signer, lead_s=1.0, timeout=30.0)
            exec_marks["k0"] = len(runner.jitter.samples)
            while runner.state.value != "finished":
                if runner.state.value in ("aborted", "passive"):
                    raise RuntimeError(f"robot 1 {runner.state.value}: {runner.reason}")
                await asyncio.sleep(0.1)
            exec_marks["k1"] = len(runner.jitter.samples)
            lat_exec = list(latency)
            stop.set()
            await task
            _, signed = signer.command("abort", reason="bench over")
            glink.send_command(signed)
    finally:
        stop.set()
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if hog is not None:
            hog.kill()
            hog.wait()
    lat_all = np.asarray(runner.jitter.samples) * 1e3
    lat_ex = lat_all[exec_marks["k0"]:exec_marks["k1"]]
    dev = np.abs(np.diff(lat_ex))
    est = worker.process_ms if worker is not None else []
    return {
        "condition": condition, "ticks": len(lat_all), "executing_ticks": len(lat_ex),
        "late_p50": pct(lat_all, 50), "late_p99": pct(lat_all, 99), "late_max": float(lat_all.max()),
        "late_exec_p50": pct(lat_ex, 50), "late_exec_p99": pct(lat_ex, 99), "late_exec_max": float(lat_ex.max()),
        "period_dev_p99": pct(dev, 99), "period_dev_max": float(dev.max()) if len(dev) else float("nan"),
        "skipped": runner.schedule.skipped,
        "tick_p50": pct(np.asarray(runner.tick_time.samples) * 1e3, 50),
        "tick_p99": pct(np.asarray(runner.tick_time.samples) * 1e3, 99),
        "pose_lat_p50": pct(np.asarray(lat_exec) * 1e3, 50), "pose_lat_p99": pct(np.asarray(lat_exec) * 1e3, 99),
        "poses": len(lat_exec),
        "estimates": len(est), "estimator_ms_p50": pct(est, 50),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=CONDITIONS)
    args = ap.parse_args()
    import logging

    logging.basicConfig(level=logging.ERROR)
    from planner.scenario import load_scenario
    from planner.shape import plan_scenario

    plan = plan_scenario(load_scenario(SCENARIO))
    print(f"runner benchmark: plan {SCENARIO.name} ({plan.duration:.1f} s), 50 Hz setpoints, "
          f"{os.cpu_count()} cores")
    results = []
    for cond in args.conditions:
        with tempfile.TemporaryDirectory(prefix="bench-runner-") as tmp:
            r = asyncio.run(one_run(cond, plan, Path(tmp)))
        results.append(r)
        print(f"\n[{cond}] {r['ticks']} ticks ({r['executing_ticks']} executing), {r['skipped']} deadlines skipped")
        print(f"  tick lateness, whole run:  p50 {r['late_p50']:.2f} ms  p99 {r['late_p99']:.2f} ms  "
              f"max {r['late_max']:.2f} ms   (target p99 <= 5 ms)")
        print(f"  tick lateness, executing:  p50 {r['late_exec_p50']:.2f} ms  p99 {r['late_exec_p99']:.2f} ms  "
              f"max {r['late_exec_max']:.2f} ms")
        print(f"  period deviation |dT - T|, executing: p99 {r['period_dev_p99']:.2f} ms  max {r['period_dev_max']:.2f} ms")
        print(f"  work per tick: p50 {r['tick_p50']:.2f} ms  p99 {r['tick_p99']:.2f} ms")
        print(f"  pose latency robot1 -> ground (stamp at tick start): p50 {r['pose_lat_p50']:.2f} ms  "
              f"p99 {r['pose_lat_p99']:.2f} ms over {r['poses']} poses   (target p99 <= 3 ms)")
        if r["estimates"]:
            where = "child process" if r["condition"].endswith("process") else "worker thread"
            print(f"  rope estimator in the {where}: {r['estimates']} estimates, "
                  f"{r['estimator_ms_p50']:.1f} ms median per 640x480 frame")
    print("\nside by side (ms; lateness over the whole run, pose latency while executing):")
    print(f"  {'condition':<15} {'late p50':>9} {'late p99':>9} {'late max':>9} {'exec p99':>9} {'pose p99':>9} "
          f"{'estimates':>10} {'est. ms':>8}")
    for r in results:
        print(f"  {r['condition']:<15} {r['late_p50']:9.2f} {r['late_p99']:9.2f} {r['late_max']:9.2f} "
              f"{r['late_exec_p99']:9.2f} {r['pose_lat_p99']:9.2f} {r['estimates']:10d} {r['estimator_ms_p50']:8.1f}")


if __name__ == "__main__":
    main()
