"""The two-robot rig of the runner end-to-end tests: real MAVSDK + mock PX4 autopilots with
different EKF origins, real Zenoh on loopback, the real `mission.runner.Runner` as asyncio tasks,
the ground's own functions (mission.ground) in the same loop.

World frame W of the tests: the RTK base `BASE`; each mock's EKF origin (its home) is 10–20 m away
from where its robot starts, in a different direction per robot, so a frame mistake (NED of one
vehicle used as the other's, or as the world) shows as metres of error.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from mission.config import RobotConfig
from mission.frames import GeoPoint, WorldNedTransform, world_to_geodetic
from mission.runner import Runner
from mission.sim import px4
from planner.plan import Plan

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parents[1]
SHORT_SCENARIO = DATA / "grass_straight-short.yaml"
BASE = GeoPoint(37.4125, -6.0011, 10.0)
#: where each robot's EKF origin lies relative to its start (world x, y, m)
ORIGIN_OFFSETS = {1: np.array([12.0, -7.0]), 2: np.array([-9.0, 15.0])}
#: where each robot stands on the ground relative to its plan's start (world x, y, m)
GROUND_OFFSETS = {1: np.array([-0.3, 0.2]), 2: np.array([0.3, -0.2])}

_plan_cache: dict[str, Plan] = {}


def short_plan() -> Plan:
    """`mission plan tests/data/grass_straight-short.yaml` (planned once per session)."""
    if "short" not in _plan_cache:
        from planner.scenario import load_scenario
        from planner.shape import plan_scenario

        _plan_cache["short"] = plan_scenario(load_scenario(SHORT_SCENARIO))
    return _plan_cache["short"]


def robot_config_dict(robot: int, link_section: dict, port: int, log_dir: Path, **over) -> dict:
    cfg = {
        "robot": robot,
        "role": "follower",
        "autopilot_url": f"udpin://127.0.0.1:{port}",
        "world_origin": {"lat_deg": BASE.lat_deg, "lon_deg": BASE.lon_deg, "alt_m": BASE.alt_m},
        "link": link_section,
        "setpoint_rate_hz": 50,
        "auto_takeoff": False,
        "transit": {"speed": 1.0, "accel": 1.0, "arrive_radius": 0.25, "timeout_margin": 10,
                    "offboard_timeout": 3},
        "limits": {
            "geofence": {"box": {"min": [-15.0, -10.0], "max": [10.0, 15.0]}, "z_min": 0.3, "z_max": 8.0},
            "min_separation": 0.5,
            "tracking_error": {"max": 1.0, "duration": 2.0},
            "peer_timeout": {"freeze_after": 0.3, "abort_after": 0.6},
            "battery_min_percent": 20,
            "clock_skew_max": 0.05,
        },
        "log_dir": str(log_dir),
        "camera": {"source": "none"},
        "servo": {"enabled": False},
    }
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(cfg.get(k), dict):
            cfg[k] = {**cfg[k], **v}
        else:
            cfg[k] = v
    return cfg


@dataclass
class RobotRig:
    robot: int
    ap: object                       # MockAutopilot
    transform: WorldNedTransform     # W <-> this mock's NED (its home = EKF origin)
    cfg: RobotConfig
    runner: Optional[Runner] = None
    task: Optional[asyncio.Task] = None
    stop: Optional[asyncio.Event] = None

    def true_world(self) -> np.ndarray:
        return self.transform.ned_to_world(self.ap.true_position_ned())

    def start(self, **runner_kw) -> None:
        self.stop = asyncio.Event()
        self.runner = Runner(self.cfg, **runner_kw)
        self.task = asyncio.create_task(self.runner.run(self.stop), name=f"runner{self.robot}")

    async def finish(self, timeout: float = 8.0):
        if self.task is None:
            return None
        self.stop.set()
        try:
            return await asyncio.wait_for(self.task, timeout)
        finally:
            self.task = None


def make_robot(robot: int, plan: Plan, mock_vehicle_factory, link_net, tmp_path: Path, *,
               px4_params: Optional[px4.Px4Params] = None, gps_noise_m: float = 0.0,
               origin_offset=None, ground_offset=None, **cfg_over) -> RobotRig:
    """A mock autopilot on the ground below robot `robot`'s plan start, and its runner's config.
    origin_offset / ground_offset (world x, y, m from the plan's start): where its EKF origin lies and
    where it stands (default ORIGIN_OFFSETS / GROUND_OFFSETS)."""
    start = np.asarray(plan.robot(robot).position[0], float)
    origin_w = np.array([*(start[:2] + (ORIGIN_OFFSETS[robot] if origin_offset is None else origin_offset)), 0.0])
    home = world_to_geodetic(origin_w, BASE)
    tf = WorldNedTransform(BASE, home)
    ground_w = np.array([*(start[:2] + (GROUND_OFFSETS[robot] if ground_offset is None else ground_offset)), 0.0])
    p_ned = tf.world_to_ned(ground_w)
    p_ned[2] = max(p_ned[2], 0.0)
    ap = mock_vehicle_factory(home=home, sysid=robot, px4_params=px4_params or px4.Px4Params(),
                              position_ned=tuple(p_ned.tolist()), gps_noise_m=gps_noise_m, seed=robot)
    d = robot_config_dict(robot, link_net.link_section(f"robot{robot}"), ap.port, tmp_path / "logs", **cfg_over)
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"robot{robot}.yaml"
    path.write_text(json.dumps(d, indent=1))
    return RobotRig(robot, ap, tf, RobotConfig.load(path))


def threads_started_since(before: set) -> list:
    """Python threads started since `before` and still running. Threads of native code that merely
    called into Python (threading._DummyThread, e.g. MAVSDK's callback threads) are not ours to
    join and are left out."""
    return [t for t in threading.enumerate() if t not in before and t.is_alive()
            and not isinstance(t, threading._DummyThread)]


async def wait_until(pred, timeout: float, what: str, poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        await asyncio.sleep(poll)


@dataclass
class Track:
    """True positions of the robots (world) sampled in the test, with wall-clock times."""

    t: list = field(default_factory=list)
    p: dict = field(default_factory=lambda: {1: [], 2: []})
    modes: dict = field(default_factory=lambda: {1: [], 2: []})

    def arrays(self):
        return np.asarray(self.t), {r: np.asarray(v) for r, v in self.p.items()}


async def sample_truth(rigs: dict, track: Track, period: float = 0.02) -> None:
    while True:
        track.t.append(time.time())
        for r, rig in rigs.items():
            track.p[r].append(rig.true_world())
            track.modes[r].append(rig.ap.mode)
        await asyncio.sleep(period)


async def fly_to_ready(rigs: dict, ground_link, signer, plan: Plan, *, takeoff_alt: float = 1.6):
    """Push the plan, pilots take off, ground prepare -> both ready. Returns the push result."""
    from mission import ground

    result = await ground.push_plan(ground_link, plan.to_dict(), signer, timeout=10.0)
    for rig in rigs.values():
        rig.ap.pilot_takeoff(takeoff_alt)
    await wait_until(lambda: all(r.runner.last_telemetry is not None and r.runner.last_telemetry.in_air
                                 and r.runner.last_telemetry.position[2] > 0.8 * takeoff_alt
                                 and r.runner.state.value == "waiting_takeoff" for r in rigs.values()),
                     15.0, "both robots in the air with the plan")
    return result


async def prepare_both(rigs: dict, ground_link, signer, plan: Plan) -> None:
    """Send prepare (as `mission start` does) without waiting for ready."""
    _, signed = signer.command("prepare", plan_digest=plan.digest(), reason="test")
    ground_link.send_command(signed)


async def wait_mode(ap, mode: str, timeout: float) -> float:
    """Seconds until the mock reports `mode` (AssertionError after `timeout`)."""
    t = time.monotonic()
    await wait_until(lambda: ap.mode == mode, timeout, f"{ap.name} in {mode} (it is {ap.mode})", poll=0.005)
    return time.monotonic() - t


@contextlib.asynccontextmanager
async def running_pair(rigs: dict, link_net, **start_kw):
    """Both rigs' runners started (`RobotRig.start(connect_timeout=20, **start_kw[robot])`) and a
    ground link; yields (ground link, signer); the runners are finished on the way out."""
    from mission import ground
    from mission.link.session import Link

    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    async with Link(link_net.settings("ground"), "ground") as glink:
        for r, rig in rigs.items():
            rig.start(connect_timeout=20.0, **start_kw.get(r, {}))
        try:
            yield glink, signer
        finally:
            for rig in rigs.values():
                try:
                    await rig.finish()
                except asyncio.CancelledError:
                    pass


def start_mission_run(cfg_path: Path) -> subprocess.Popen:
    """`python -m mission run CFG` as its own process (robot 2 of the process tests), its output piped."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "mission", "run", str(cfg_path), "--connect-timeout", "20"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def end_process(proc: subprocess.Popen) -> tuple[str, str]:
    """Kill `proc` if it still runs; its (stdout, stderr)."""
    if proc.poll() is None:
        proc.kill()
    return proc.communicate(timeout=10)


async def fly_with_process(rigs: dict, glink, signer, plan: Plan, states2) -> None:
    """Robot 1 in this loop, robot 2 the `mission run` process (seen only through the link and its
    mock): push the plan, both pilots take off, start; returns 1 s into the run, both in OFFBOARD."""
    from mission import ground

    rigs[1].start(connect_timeout=20.0)
    await ground.push_plan(glink, plan.to_dict(), signer, timeout=15.0)
    for rig in rigs.values():
        rig.ap.pilot_takeoff(1.6)
    await wait_until(lambda: rigs[1].runner.state.value == "waiting_takeoff"
                     and states2.latest is not None and states2.latest.state == "waiting_takeoff"
                     and all(r.true_world()[2] > 1.3 for r in rigs.values()), 15.0, "both in the air")
    await ground.start(glink, signer, lead_s=0.6, timeout=20.0, confirm_timeout=3.0)
    await asyncio.sleep(1.0)
    assert rigs[1].ap.mode == "OFFBOARD" and rigs[2].ap.mode == "OFFBOARD"


@dataclass
class ProcessFlight:
    """Robot 2 as a `mission run` process in flight: the process, the ground's link, signer and
    robot 2's State subscription; the process's output once it has ended (`out`, `err`)."""

    proc: subprocess.Popen
    glink: object = None
    signer: object = None
    states2: object = None
    out: str = ""
    err: str = ""


@contextlib.asynccontextmanager
async def robot2_process_in_flight(rigs: dict, link_net, plan: Plan):
    """Robot 1 in this loop, robot 2 a real `mission run` process, 1 s into the run (`fly_with_process`);
    on the way out the process is killed if it still runs and its output kept."""
    from mission import ground
    from mission.link.session import Link

    flight = ProcessFlight(start_mission_run(rigs[2].cfg.source))
    try:
        async with Link(link_net.settings("ground"), "ground") as glink:
            flight.glink, flight.states2 = glink, glink.states(2)
            flight.signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
            await fly_with_process(rigs, glink, flight.signer, plan, flight.states2)
            yield flight
    finally:
        flight.out, flight.err = end_process(flight.proc)


__all__ = ["ProcessFlight", "robot2_process_in_flight", "running_pair", "start_mission_run", "end_process", "fly_with_process", "threads_started_since", "prepare_both", "wait_mode", "BASE", "short_plan", "robot_config_dict", "RobotRig", "make_robot", "wait_until", "Track",
           "sample_truth", "fly_to_ready", "SHORT_SCENARIO"]
