"""`mission simulate` (default mode): the whole field stack as separate processes, in real time.

    summary = run_realtime("config/scenarios/water_channel.yaml", "out/sim", RealtimeOptions())

Rehearsal = field: the robots and the ground fly the TEAM'S configs (`RealtimeOptions.robot_configs`,
``ground_config``; default the shipped field configs config/robot1.yaml, robot2.yaml, ground.yaml),
with only what a simulation must replace (`mission.sim.field_config`: autopilot URLs, link endpoints,
prefix and key, log folders, robot 1's camera source, the runners' own take-off) — the limits, servo
and perception settings are the team's, so a plan the field would refuse is refused here too. The
replacements are in the summary (``replaced``) and printed by `mission simulate`.

What runs (all on loopback, in a fresh temporary run directory with generated configs: free ports
for MAVLink and Zenoh, a fresh link key, a prefix of its own so that two simulations never mix):

    world     python -m mission.sim.world_process   two mock PX4s (MAVLink, distinct EKF origins)
                                                    coupled by the rope; wind, GPS, litter; truth
                                                    on Zenoh {prefix}/sim/truth; ground-truth record
    robot1    python -m mission.sim.sim_runner      the real runner (MAVSDK + Zenoh), its camera
                                                    rendered from the truth (mission.sim.camera_feed)
    robot2    python -m mission run                 the real runner, unchanged
    ground    this process                          mission.ground: push, prepare + start, abort

Sequence: plan (`planner.shape.plan_scenario`) -> start the world and both runners (the runners
take off by themselves: ``auto_takeoff``) -> both runners on the link -> push the plan -> when both hover, prepare + start at
t0 = now + lead (`mission.ground.start`) -> t0 announced to the world (scripted RC switches are
timed from it) -> a progress bar on stderr until the plan's end + ``duration_margin`` (or until both
robots have stopped) -> stop everything -> outputs.

Supervision (`mission.sim.procs`): every child in its own process group, dying with this process.
A child that dies unexpectedly (or a Ctrl-C/SIGTERM of this process) ends the run at once: abort
sent to the robots still up (they HOLD), then every child stopped (SIGINT, SIGTERM, SIGKILL with
timeouts), the cause reported in the summary (``failures``) and on stderr. A scripted ``kill`` of a
robot SIGKILLs that runner's process group at t0 + at — an expected death: the peer must notice
(liveliness lost) and hold by itself, which is what such a test checks.

Outputs in `out_dir`: summary.json (`mission.sim.report.summarize` + ``mode: realtime``,
``processes`` (how each child ended), ``failures`` (unexpected deaths, ground errors, with the
child's last output), ``interrupted``, ``final_modes`` (each PX4's mode at the end)), sim.mcap and the figures (`mission.sim.report`), the
robots' MCAP flight logs (``logs/``) and the children's output (``processes/*.log``). The recording
is assembled (`build_recording`, pure) from the world's ground truth and the robots' flight logs
(commanded setpoints, applied corrections, robot 1's estimates, state changes and aborts).
"""
from __future__ import annotations

import asyncio
import json
import logging
import math
import shutil
import signal
import socket
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from mission.ports import free_ports
from mission.sim.procs import Supervisor, describe_exit
from mission.sim.settings import ROBOTS, Event, SimSettings, parse_simulation

log = logging.getLogger(__name__)

HALTED = ("aborted", "passive", "finished")


@dataclass(frozen=True)
class RealtimeOptions:
    """How to run (None: from the scenario)."""
    events: tuple[Event, ...] = ()        # extra scripted faults (--event), on top of the scenario's
    progress: bool = True                 # the progress bar on stderr
    figures: bool = True
    robot_configs: Optional[dict[int, Path]] = None   # the team's robot configs (None: the shipped field ones)
    ground_config: Optional[Path] = None              # the team's ground config (None: the shipped field one)
    start_lead: Optional[float] = None    # s between the start command and t0 (None: the ground config's)
    ready_timeout: float = 90.0           # s for take-off + transit until both are ready
    connect_timeout: float = 30.0         # s for a runner to hear its autopilot
    hold_after_stop: float = 2.0          # s watched after both robots stopped (the hold)
    keep_run_dir: bool = False            # keep the temporary run directory (configs, key, raw logs)
    plan: Any = None                      # an already computed planner.plan.Plan of this scenario
    stop_after: Optional[float] = None    # s of plan time after which to stop (None: plan + margin)
    foxglove_port: Optional[int] = None   # a live Foxglove view (WebSocket on 127.0.0.1:PORT; 0: any free port)
    replan: bool = True                   # the ground re-plans in flight on robot 1's litter tracks


# -- small pure helpers ---------------------------------------------------------------------------
def robot_config(robot: int, base: dict, source: Path, *, autopilot_port: int, listen: str, connect: list[str],
                 prefix: str, key_file: Path, log_dir: Path, plan: Any) -> tuple[dict, list[str]]:
    """Robot `robot`'s sim config: the team's config `base` (read from `source`) with only this run's
    autopilot port, link endpoints, key and log folder, the synthetic camera, and a take-off straight
    to the plan's start height (`mission.sim.field_config`); returns it and the replacements made."""
    from mission.sim.field_config import sim_robot_config

    z0 = float(plan.robot(robot).sample(0.0)[0][2])
    link = {"prefix": prefix, "listen": [listen], "connect": list(connect), "key_file": str(key_file),
            "generate_key": False}
    return sim_robot_config(base, source, autopilot_url=f"udpin://127.0.0.1:{autopilot_port}", link=link,
                            log_dir=log_dir, takeoff_altitude=max(0.5, z0))


def _interp(t: np.ndarray, ts: np.ndarray, values: np.ndarray, hold: float = math.inf) -> np.ndarray:
    """Zero-order hold of `values` (at times `ts`, sorted) at `t`; NaN before the first sample or
    when the last one is older than `hold` seconds."""
    values = np.asarray(values, float)
    out = np.full((len(t),) + values.shape[1:], np.nan)
    if len(ts) == 0:
        return out
    k = np.searchsorted(ts, t, side="right") - 1
    ok = k >= 0
    ok[ok] &= (t[ok] - ts[k[ok]]) <= hold
    out[ok] = values[k[ok]]
    return out


def build_recording(truth: dict[str, np.ndarray], truth_meta: dict, plan: Any, t0: Optional[float],
                    logs: dict[int, list[tuple[str, float, dict]]], rope_length: float, attach_offset: float,
                    meta: dict, extra_events: list[dict]):
    """The `mission.sim.recording.Recording` of a real-time run (times in s from t0, world frame).

    truth: the world process's record (wall-clock `t`); logs: each robot's flight-log records
    (topic, wall time, record); extra_events: the orchestrator's own (wall-clock `t`)."""
    from mission.servo_model import shape_from_attachments
    from mission.sim.fast import PlanRefs
    from mission.sim.recording import Recording
    from planner.frames import psi_from_attachments

    tw = np.asarray(truth["t"], float)
    shift = t0 if t0 is not None else (float(tw[0]) if len(tw) else 0.0)
    t = tw - shift
    refs = PlanRefs(plan)
    n = len(t)
    data: dict[str, Any] = {"t": t}
    for i in (1, 2):
        data[f"p{i}"] = truth[f"p{i}"]
        data[f"roll{i}"] = truth[f"roll{i}"]
        data[f"gps_err{i}"] = truth[f"gps_err{i}"]
        data[f"tension{i}"] = truth[f"tension{i}"]
        data[f"p{i}_plan"] = np.array([plan.robot(i).sample(min(max(x, 0.0), float(plan.duration)))[0] for x in t]
                                      ).reshape(n, 3)
        recs = logs.get(i, [])
        corr = [(tt, r["applied"]) for topic, tt, r in recs if topic == "correction" and r.get("applied")]
        ts = np.array([c[0] for c in corr]) if corr else np.zeros(0)
        dp = _interp(tw, ts, np.array([c[1] for c in corr]) if corr else np.zeros((0, 3)), hold=0.5)
        data[f"dp{i}"] = np.nan_to_num(dp, nan=0.0)
        sps = [(tt, r["position"]) for topic, tt, r in recs if topic == "setpoint" and r.get("position")]
        ts = np.array([s[0] for s in sps]) if sps else np.zeros(0)
        cmd = _interp(tw, ts, np.array([s[1] for s in sps]) if sps else np.zeros((0, 3)), hold=0.5)
        data[f"p{i}_cmd"] = np.where(np.isfinite(cmd), cmd, data[f"p{i}_plan"])
    ref = [refs.sample(x) for x in t]
    data["hook"] = truth["hook"]
    data["hook_ref"] = np.array([r["hook"] for r in ref]).reshape(n, 3)
    for k in ("a", "b", "psi", "d"):
        data[f"{k}_ref"] = np.array([r[k] for r in ref])
    shapes = []
    for a1, a2 in zip(truth["att1"], truth["att2"]):
        try:
            shapes.append(shape_from_attachments(a1, a2, rope_length))
        except (ValueError, ArithmeticError):
            shapes.append((math.nan, math.nan, float(psi_from_attachments(a1, a2))))
    shapes = np.array(shapes).reshape(n, 3)
    data["a_true"], data["b_true"], data["psi_true"] = shapes[:, 0], shapes[:, 1], shapes[:, 2]
    data["d_true"] = np.hypot(*(truth["att1"] - truth["att2"])[:, :2].T) if n else np.zeros(0)
    # what the servo acted on: it freezes on an endpoints-only or low-quality estimate (mission.servo),
    # so those are not counted in the estimate's error (summary.json's estimate_error.flagged counts them)
    est_all = [r for topic, _, r in logs.get(1, []) if topic == "estimate"]
    est = [(tt, r) for topic, tt, r in logs.get(1, []) if topic == "estimate" and _acted_on(r)]
    estimates = {"frames": len(est_all), "good": len(est),
                         "endpoints_only": sum(bool(r.get("ok") and r.get("endpoints_only")) for r in est_all),
                         "low_quality": sum(bool(r.get("ok") and not r.get("endpoints_only") and r.get("low_quality"))
                                            for r in est_all),
                         "not_ok": sum(not r.get("ok") for r in est_all)}
    if est:
        te = np.array([r.get("t", tt) if r.get("t") is not None else tt for tt, r in est], float)
        order = np.argsort(te)
        vals = np.array([[_num(r.get("a")), _num(r.get("b")), _num(r.get("psi"))] for _, r in est])[order]
        e = _interp(tw, te[order], vals, hold=0.2)
    else:
        e = np.full((n, 3), np.nan)
    data["a_est"], data["b_est"], data["psi_est"] = e[:, 0], e[:, 1], e[:, 2]
    data["est_a1"] = truth["p1"] + truth["gps_err1"] - np.array([0.0, 0.0, attach_offset])
    data["separation"] = np.linalg.norm(truth["p1"] - truth["p2"], axis=1) if n else np.zeros(0)
    data["litter"] = truth["litter"]
    data["captured"] = truth["captured"]
    data["rope"] = truth["rope"]

    events = []
    for i in (1, 2):
        for topic, tt, r in logs.get(i, []):
            if topic == "state":
                events.append({"t": tt, "robot": f"robot{i}", "what": "state",
                               "reason": f"{r.get('previous')} -> {r.get('state')}: {r.get('reason', '')}"})
                if r.get("state") in ("aborted", "passive"):
                    events.append({"t": tt, "robot": f"robot{i}",
                                   "what": "hold" if r["state"] == "aborted" else "pilot",
                                   "reason": r.get("reason", "")})
            elif topic == "events" and r.get("kind") == "abort":
                events.append({"t": tt, "robot": f"robot{i}", "what": "abort", "reason": r.get("reason", "")})
    events += [dict(e) for e in truth_meta.get("events", [])] + [dict(e) for e in extra_events]
    stop_wall = meta.get("stop_wall")
    if stop_wall is not None:                    # the runners' own clean stop is not the mission's story
        events = [e for e in events if e["t"] <= stop_wall or e["what"] in ("killed", "died")]
    for e in events:
        e["t"] = round(float(e["t"]) - shift, 3)
    events.sort(key=lambda e: e["t"])
    m = dict(meta)
    m.pop("stop_wall", None)
    m["estimates"] = estimates
    captured_at = next((e["t"] for e in events if e["what"] == "captured"), None)
    m.update({"captured_at": captured_at, "litter_min_distance": truth_meta.get("litter_min_distance"),
              "litter_true": truth_meta.get("litter_true"), "t0": t0,
              "plan_duration": float(plan.duration)})
    if stop_wall is not None and t0 is not None:
        m["stopped_at"] = round(stop_wall - t0, 3)
    return Recording({k: np.asarray(v, float) for k, v in data.items()}, events, m)


def _acted_on(r: dict) -> bool:
    """An estimate record the servo acts on (mission.servo: ok, from rope points, not low quality)."""
    return bool(r.get("ok")) and not r.get("endpoints_only") and not r.get("low_quality")


def _num(v) -> float:
    return math.nan if v is None else float(v)


def load_truth(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """The world's record: numeric channels, and its meta (JSON) with ``final_modes`` added: each
    vehicle's PX4 mode at the end of the run (what a pilot would find it doing)."""
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        data = {k: z[k] for k in z.files if k != "meta" and not k.startswith("mode")}
        meta["final_modes"] = {r: (str(z[f"mode{i}"][-1]) if len(z[f"mode{i}"]) else None)
                               for i, r in enumerate(ROBOTS, 1)}
    return data, meta


def field_config_paths(opt: "RealtimeOptions") -> tuple[dict[int, Path], Path]:
    """The team's robot and ground configs to rehearse with: `opt`'s, else the shipped field configs."""
    from mission.shipped import shipped

    robots = {i: Path((opt.robot_configs or {}).get(i) or shipped(f"robot{i}.yaml")) for i in (1, 2)}
    return robots, Path(opt.ground_config or shipped("ground.yaml"))


def _check_configs(robots: dict[int, Path], ground_path: Path):
    """Every key of the team's configs checked before anything starts (InputError naming file and key);
    robot i's config must say ``robot: i``. Returns the robot configs and the ground config."""
    from mission.config import RobotConfig
    from mission.ground import GroundConfig
    from planner.validate import InputError

    cfgs = {}
    for i, path in robots.items():
        cfgs[i] = RobotConfig.load(path)
        if cfgs[i].robot != i:
            raise InputError(f"is robot {cfgs[i].robot}'s config, given as robot {i}'s", "robot", path)
    return cfgs, GroundConfig.load(ground_path)


# -- the orchestrator -----------------------------------------------------------------------------
@dataclass
class _Run:
    dir: Path
    prefix: str
    ports: dict[str, int]
    paths: dict[str, Path] = field(default_factory=dict)


class RealtimeSimulation:
    def __init__(self, scenario_path: str | Path, out_dir: str | Path, options: RealtimeOptions | None = None):
        from planner.scenario import load_scenario

        self.scenario_path = Path(scenario_path).resolve()
        self.out_dir = Path(out_dir)
        self.opt = options or RealtimeOptions()
        self.scenario = load_scenario(self.scenario_path)
        self.sim: SimSettings = parse_simulation(self.scenario.simulation, self.scenario_path)
        self.events = sorted(list(self.sim.events) + list(self.opt.events), key=lambda e: e.at)
        self.plan = self.opt.plan
        self.failures: list[str] = []
        self.extra_events: list[dict] = []
        self.amendments: list[dict] = []          # what the ground's replanner sent (mission.ground_replan)
        self.replan_refusals: dict = {}           # estimates it sent nothing for, by why
        self.interrupted: Optional[str] = None
        self.t0: Optional[float] = None
        self.stop_wall: Optional[float] = None
        self.killed: set[str] = set()
        self.replaced: list[str] = []
        self.robot_sources, self.ground_source = field_config_paths(self.opt)
        self.robot_cfgs, self.ground_cfg = _check_configs(self.robot_sources, self.ground_source)

    # -- set-up ------------------------------------------------------------------------------------
    def prepare(self) -> _Run:
        import yaml

        from mission.link.auth import load_key
        from mission.sim.field_config import sim_ground_config

        run_dir = Path(tempfile.mkdtemp(prefix="litter-sim-"))
        tcp = free_ports(4)
        udp = free_ports(2, socket.SOCK_DGRAM)
        ports = {"ground": tcp[0], "robot1": tcp[1], "robot2": tcp[2], "world": tcp[3],
                 "mav1": udp[0], "mav2": udp[1]}
        run = _Run(run_dir, f"sim-{run_dir.name.split('-')[-1].lower().replace('_', '')}", ports)
        ep = {k: f"tcp/127.0.0.1:{ports[k]}" for k in ("ground", "robot1", "robot2", "world")}
        key = run_dir / "link.key"
        load_key(key, create=True)
        plan_path = run_dir / "plan.json"
        self.plan.save(plan_path)
        paths = {"plan": plan_path, "key": key, "logs": run_dir / "logs", "truth": run_dir / "world.npz"}
        self.replaced = []
        for i in (1, 2):
            source = self.robot_sources[i]
            peer = f"robot{3 - i}"
            cfg, replaced = robot_config(i, yaml.safe_load(source.read_text()), source,
                                         autopilot_port=ports[f"mav{i}"], listen=ep[f"robot{i}"],
                                         connect=[ep["ground"], ep[peer]], prefix=run.prefix, key_file=key,
                                         log_dir=paths["logs"], plan=self.plan)
            self.replaced += replaced
            paths[f"robot{i}"] = run_dir / f"robot{i}.yaml"
            paths[f"robot{i}"].write_text(yaml.safe_dump(cfg, sort_keys=False))
        ground, replaced = sim_ground_config(
            yaml.safe_load(self.ground_source.read_text()),
            link={"prefix": run.prefix, "listen": [ep["ground"]], "connect": [ep["robot1"], ep["robot2"], ep["world"]],
                  "key_file": str(key), "generate_key": False})
        self.replaced += replaced
        paths["ground"] = run_dir / "ground.yaml"
        paths["ground"].write_text(yaml.safe_dump(ground, sort_keys=False))
        world = {"scenario": str(self.scenario_path), "plan": str(plan_path),
                 "robots": {"robot1": str(paths["robot1"]), "robot2": str(paths["robot2"])},
                 "link": {"prefix": run.prefix, "listen": [ep["world"]], "connect": [], "key_file": str(key)},
                 "truth_rate_hz": 50, "record": str(paths["truth"])}
        paths["world"] = run_dir / "world.yaml"
        paths["world"].write_text(yaml.safe_dump(world, sort_keys=False))
        run.paths = paths
        return run

    def argv(self, run: _Run) -> dict[str, list[str]]:
        py = sys.executable
        world = [py, "-m", "mission.sim.world_process", "--config", str(run.paths["world"])]
        for e in self.opt.events:            # the scenario's own events are read by the world itself
            if e.kind == "rc_switch":
                world += ["--event", f"{e.at}:rc_switch:{e.robot}"]
        r1 = [py, "-m", "mission.sim.sim_runner", str(run.paths["robot1"]), "--scenario", str(self.scenario_path),
              "--truth-connect", f"tcp/127.0.0.1:{run.ports['world']}",
              "--connect-timeout", str(self.opt.connect_timeout)]
        r2 = [py, "-m", "mission", "run", str(run.paths["robot2"]), "--connect-timeout", str(self.opt.connect_timeout)]
        return {"world": world, "robot1": r1, "robot2": r2}

    # -- the run -----------------------------------------------------------------------------------
    async def _watch(self, sup: Supervisor, stop: asyncio.Event) -> None:
        while not stop.is_set():
            for child in sup.watch():
                if child.name in self.killed:
                    continue
                why = child.why()
                self.failures.append(why)
                self.extra_events.append({"t": time.time(), "robot": child.name if child.name in ROBOTS else None,
                                          "what": "died", "reason": f"{child.name} {describe_exit(child.returncode)}"})
                log.error("%s", why)
                stop.set()
            await asyncio.sleep(0.1)

    async def _on_link(self, stop: asyncio.Event, timeout: float) -> bool:
        """Until both runners publish their state (they are up and on the link), as a team waits for
        both Pis before `mission push`."""
        deadline = time.monotonic() + timeout
        while not stop.is_set() and time.monotonic() < deadline:
            if all(self._states[r].latest is not None for r in (1, 2)):
                return True
            await asyncio.sleep(0.1)
        return False

    async def _airborne(self, link, stop: asyncio.Event, timeout: float) -> bool:
        """Until both robots hover after their own take-off (state waiting_takeoff, HOLD, in the air)."""
        poses = {r: link.poses(r) for r in (1, 2)}
        states = {r: link.states(r) for r in (1, 2)}
        alt = {r: float(self.plan.robot(r).sample(0.0)[0][2]) for r in (1, 2)}
        deadline = time.monotonic() + timeout
        try:
            while not stop.is_set() and time.monotonic() < deadline:
                ok = []
                for r in (1, 2):
                    p, s = poses[r].latest, states[r].latest
                    ok.append(p is not None and s is not None and s.state == "waiting_takeoff" and s.armed
                              and p.mode.upper() in ("HOLD", "LOITER") and p.position[2] > 0.7 * max(alt[r], 0.5))
                if all(ok):
                    return True
                await asyncio.sleep(0.05)
            return False
        finally:
            for sub in (*poses.values(), *states.values()):
                sub.close()

    async def _fly(self, run: _Run, sup: Supervisor, stop: asyncio.Event) -> None:
        from mission import ground
        from mission.link.session import Link
        from mission.sim.world_process import control_key

        cfg = ground.GroundConfig.load(run.paths["ground"])
        signer = ground.GroundSigner.from_settings(cfg.link)
        duration = float(self.plan.duration)
        lead = cfg.start_lead_s if self.opt.start_lead is None else float(self.opt.start_lead)
        end = duration + self.sim.duration_margin if self.opt.stop_after is None else self.opt.stop_after
        async with Link(cfg.link, "ground") as link:
            self._states = {r: link.states(r) for r in (1, 2)}
            live = self._live_view(link, run)
            progress = asyncio.ensure_future(self._progress(end, stop))

            async def until_stopped(coro, what: str):
                task = asyncio.ensure_future(coro)
                stopper = asyncio.ensure_future(stop.wait())
                done, _ = await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
                stopper.cancel()
                if task in done:
                    return task.result()
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
                raise _Stopped(what)

            try:
                if not await until_stopped(self._on_link(stop, self.opt.connect_timeout + 30.0), "connect"):
                    raise ground.RobotTimeout("the runners did not come up on the link in time", [1, 2])
                pushed = await until_stopped(ground.push_plan(link, self.plan.to_dict(), signer, cfg.ack_timeout_s),
                                             "push")
                if not await until_stopped(self._airborne(link, stop, self.opt.ready_timeout), "take-off"):
                    raise ground.RobotTimeout("the robots did not take off and hover in time", [1, 2])
                self.t0 = await until_stopped(
                    ground.start(link, signer, lead, cfg.ready_timeout_s,
                                 confirm_timeout=cfg.start_confirm_timeout_s), "start")
                link.session.put(control_key(run.prefix), json.dumps({"t0": self.t0}).encode())
                self.extra_events.append({"t": time.time(), "robot": None, "what": "start",
                                          "reason": f"t0 = {self.t0:.3f}"})
                await self._execute_replanning(link, sup, stop, end, pushed.digest, cfg.replan)
            except _Stopped as exc:
                log.warning("run stopped during %s", exc)
            except (ground.RobotTimeout, ground.RobotFailed) as exc:
                self.failures.append(f"ground: {exc}")
                self.extra_events.append({"t": time.time(), "robot": None, "what": "abort",
                                          "reason": f"ground: {exc}"})
                log.error("ground: %s", exc)
            finally:
                alive = [r for r in (1, 2) if f"robot{r}" not in self.killed
                         and sup.children[f"robot{r}"].returncode is None]
                if alive and (self.failures or self.interrupted):
                    why = self.interrupted or self.failures[0].split("\n")[0]
                    try:
                        await ground.abort(link, signer, f"simulation stopped: {why}"[:200], 3.0, robots=alive)
                    except ground.GroundError as exc:
                        log.warning("abort: %s", exc)
                self.stop_wall = time.time()      # what the runners log after this is their own clean stop
                progress.cancel()
                await asyncio.gather(progress, return_exceptions=True)
                for sub in self._states.values():
                    sub.close()
                if live is not None:
                    live[0].undeclare()
                    live[1].close()

    def _live_view(self, link, run: _Run):
        """(truth subscriber, `mission.sim.foxglove_live.LiveView`) when a live view was asked for."""
        if self.opt.foxglove_port is None:
            return None
        from mission.sim.foxglove_live import LiveView
        from mission.sim.world_process import decode_truth, truth_key

        view = LiveView(self.opt.foxglove_port, self.robot_cfgs[1].world_origin, self.plan)
        self.foxglove_url = f"ws://127.0.0.1:{view.port}"
        log.info("live view for Foxglove: open connection %s", self.foxglove_url)

        def on_truth(sample) -> None:
            try:
                view.on_truth(decode_truth(bytes(sample.payload.to_bytes())))
            except (ValueError, KeyError) as exc:        # a view must never stop the run
                log.debug("live view: %s", exc)

        return link.session.declare_subscriber(truth_key(run.prefix), on_truth), view

    def _state_of(self, r: int) -> str:
        if f"robot{r}" in self.killed:
            return "killed"
        st = self._states[r].latest
        return st.state if st is not None else "starting"

    async def _progress(self, end: float, stop: asyncio.Event) -> None:
        """The progress bar (stderr): plan time since t0 (0 while preparing) and both robots' states."""
        from mission.sim.report import Progress

        bar = Progress(end, label="simulate", enabled=self.opt.progress)
        try:
            while not stop.is_set():
                t = 0.0 if self.t0 is None else max(time.time() - self.t0, 0.0)
                bar.update(t, "/".join(self._state_of(r) for r in (1, 2)))
                await asyncio.sleep(0.2)
        finally:
            bar.close()

    async def _execute_replanning(self, link, sup: Supervisor, stop: asyncio.Event, end: float, digest: str,
                                  settings) -> None:
        """`_execute`, with the ground's replanner in flight alongside (mission.ground_replan) when
        `replan` is on: robot 1's litter tracks in, amendments out."""
        if not self.opt.replan:
            await self._execute(link, sup, stop, end)
            return
        from mission.ground_replan import GroundReplanner, replan_in_flight

        done = asyncio.Event()
        replanner = GroundReplanner(self.plan, digest, self.t0, settings)
        task = asyncio.ensure_future(replan_in_flight(link, replanner, done))
        try:
            await self._execute(link, sup, stop, end)
        finally:
            done.set()
            sent = (await asyncio.gather(task, return_exceptions=True))[0]
            if isinstance(sent, BaseException):
                self.failures.append(f"ground: the replanner failed: {sent!r}")
            else:
                self.amendments = [s.record() for s in sent]
                self.replan_refusals = dict(replanner.refusals)
                if replanner.last_refusal is not None:
                    self.replan_refusals["last"] = str(replanner.last_refusal)
                self.extra_events += [{"t": s.t, "robot": None, "what": "amendment",
                                       "reason": f"amendment {s.amendment.digest()[:12]} sent (switch at "
                                                 f"{s.amendment.switch_time:.2f} s)"} for s in sent]

    async def _execute(self, link, sup: Supervisor, stop: asyncio.Event, end: float) -> None:
        """From t0 until the plan's end + margin, or until both robots stopped: fire scripted kills."""
        kills = [e for e in self.events if e.kind == "kill"]
        halted_since = None
        while not stop.is_set():
            t = time.time() - self.t0
            while kills and t >= kills[0].at:
                ev = kills.pop(0)
                self.killed.add(ev.robot)
                sup.kill(ev.robot)
                self.extra_events.append({"t": time.time(), "robot": ev.robot, "what": "killed",
                                          "reason": f"{ev.robot}'s runner killed (SIGKILL) by the scenario"})
                log.warning("%s's runner killed (scenario event at %.1f s)", ev.robot, ev.at)
            if t >= end:
                break
            if all(self._state_of(r) in ("killed", "aborted", "passive") for r in (1, 2)):
                halted_since = halted_since or time.monotonic()
                if time.monotonic() - halted_since >= self.opt.hold_after_stop:
                    break
            await asyncio.sleep(0.05)

    async def _main(self, run: _Run, sup: Supervisor) -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()

        def on_signal(name: str) -> None:
            if self.interrupted is None:
                self.interrupted = f"{name} received"
                log.warning("%s: stopping the simulation (robots hold, every process stopped)", name)
            stop.set()

        handled = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, on_signal, sig.name)
                handled.append(sig)
            except (ValueError, RuntimeError):      # not the main thread: the caller handles signals
                pass
        try:
            for name, argv in self.argv(run).items():
                sup.start(name, argv, cwd=run.dir)
            watcher = asyncio.ensure_future(self._watch(sup, stop))
            try:
                await self._fly(run, sup, stop)
            finally:
                stop.set()
                await asyncio.gather(watcher, return_exceptions=True)
        finally:
            for sig in handled:
                loop.remove_signal_handler(sig)

    def run(self, on_replaced: Optional[Callable[[list[str]], None]] = None) -> dict:
        """Fly; `on_replaced` is told, before anything starts, what was replaced in the team's configs."""
        if self.plan is None:
            from planner.shape import plan_scenario
            self.plan = plan_scenario(self.scenario)      # before anything is started: bad input fails here
        run: Optional[_Run] = None
        try:
            run = self.prepare()
            if on_replaced is not None:
                on_replaced(self.replaced)
            sup = Supervisor(run.dir / "processes", sigint_timeout=8.0, sigterm_timeout=3.0)
            exits: dict[str, Optional[int]] = {}
            try:
                asyncio.run(self._main(run, sup))
            finally:
                # Runners first (HOLD, close their logs), then the world (writes the ground truth).
                # A second Ctrl-C or a SIGTERM must not cut this short.
                previous = _ignore_signals()
                try:
                    for r in ("robot1", "robot2"):
                        if r not in self.killed and r in sup.children:
                            sup.send(r, signal.SIGINT)
                    exits.update(sup.stop_all(("robot1", "robot2", "world")))
                finally:
                    for s, handler in previous.items():
                        signal.signal(s, handler)
            return self.outputs(run, sup, exits)
        finally:
            if run is not None and not self.opt.keep_run_dir:
                shutil.rmtree(run.dir, ignore_errors=True)

    def outputs(self, run: _Run, sup: Supervisor, exits: dict[str, Optional[int]]) -> dict:
        from mission.flightlog import read_records
        from mission.sim.report import write_all

        out = self.out_dir
        out.mkdir(parents=True, exist_ok=True)
        (out / "logs").mkdir(exist_ok=True)
        (out / "processes").mkdir(exist_ok=True)
        for f in sorted(run.paths["logs"].glob("*.mcap")) if run.paths["logs"].is_dir() else []:
            shutil.copy2(f, out / "logs" / f.name)
        for f in sorted((run.dir / "processes").glob("*.log")):
            shutil.copy2(f, out / "processes" / f.name)
        logs: dict[int, list] = {}
        for i in (1, 2):
            recs = []
            for f in sorted(run.paths["logs"].glob(f"robot{i}-*.mcap")) if run.paths["logs"].is_dir() else []:
                try:
                    recs += list(read_records(f))
                except Exception as exc:    # a truncated log (killed runner): keep what was read
                    log.warning("%s: %s", f.name, exc)
            logs[i] = recs
        processes = {name: describe_exit(code) for name, code in exits.items()}
        base = {"scenario": str(self.scenario_path), "mode": "realtime", "seed": self.sim.seed,
                "configs": {**{f"robot{i}": str(p) for i, p in self.robot_sources.items()},
                            "ground": str(self.ground_source)},
                "replaced": list(self.replaced),
                "processes": processes, "failures": self.failures, "interrupted": self.interrupted}
        truth, tmeta = load_truth(run.paths["truth"]) if run.paths["truth"].is_file() else ({"t": []}, {})
        if len(truth["t"]) < 2:
            self.failures.append("the world process left no ground-truth record")
            return self._empty_summary(base, out)
        if self.t0 is not None:                        # the report covers the mission: from t0 on
            keep = truth["t"] >= self.t0 - 0.5
            truth = {k: v[keep] for k, v in truth.items()}
            if len(truth["t"]) < 2:
                self.failures.append("the world process's ground-truth record ends before t0")
                return self._empty_summary(base, out)
        o = self.robot_cfgs[1].world_origin
        meta = dict(base, stop_wall=self.stop_wall, camera=self.sim.camera.enabled,
                    w=float(self.scenario.weights.w), world_origin=[o.lat_deg, o.lon_deg, o.alt_m],
                    attach_offset=float(self.scenario.rope.attach_offset))
        from mission.sim.replan_report import flown_plan
        flown = flown_plan(self.plan, logs)         # the references are the plan flown, amendments included
        rec = build_recording(truth, tmeta, flown, self.t0, logs, self.scenario.rope.length,
                              self.scenario.rope.attach_offset, meta, self.extra_events)
        rec.meta["outcome"] = self._outcome(rec)
        summary = write_all(rec, out, figures=self.opt.figures and len(rec) > 1)
        summary.update(base)
        summary["replan"] = self._replan_outputs(rec, flown, logs, out)
        summary["outcome"] = rec.meta["outcome"]
        summary["final_modes"] = tmeta["final_modes"]
        summary["world_loop"] = tmeta.get("world_loop")
        from mission.sim.report import write_summary
        write_summary(summary, out)
        return summary

    def _replan_outputs(self, rec, flown, logs: dict, out: Path) -> dict:
        """The amendments sent and flown, and replan.png (mission.sim.replan_report) when there was litter."""
        from mission.sim.replan_report import amendment_switches, litter_estimates, write_litter_figure

        switches = amendment_switches(logs)
        tracks = litter_estimates(logs, self.t0)
        figure = None
        if self.opt.figures and len(rec) > 1 and (switches or tracks or self.amendments):
            t = rec["t"]
            keep = (t >= 0.0) & (t <= float(self.plan.duration))
            figure = str(write_litter_figure(out / "replan.png", self.plan, flown, switches, tracks, t[keep],
                                             rec["litter"][keep, :2], t[keep], rec["hook"][keep, :2]))
        return {"enabled": self.opt.replan, "sent": self.amendments, "not_sent": self.replan_refusals,
                "flown": len(switches),
                "tracks": len(tracks), "figure": figure}

    def _empty_summary(self, base: dict, out: Path) -> dict:
        """The summary of a run that left nothing to measure (same keys, values None)."""
        from mission.sim.report import write_summary

        nothing = {"rms": None, "max": None}
        events = [dict(e, t=round(e["t"] - (self.t0 or e["t"]), 3)) for e in self.extra_events]
        summary = {**base, "duration": 0.0, "hook_tracking": nothing,
                   "shape_error": {"a_rms": None, "b_rms": None, "d_rms": None, "psi_rms_deg": None},
                   "estimate_error": {"a_rms": None, "b_rms": None, "psi_rms_deg": None, "frames_with_estimate": 0},
                   "correction": nothing, "min_separation": None, "max_roll_deg": None,
                   "tension": {"max": None, "mean": None}, "captured": False, "captured_at": None,
                   "litter_min_distance": None, "aborts": [], "events": events, "final_modes": {},
                   "outcome": "interrupted" if self.interrupted else "failed"}
        write_summary(summary, out)
        return summary

    def _outcome(self, rec) -> str:
        if self.interrupted:
            return "interrupted"
        if self.t0 is None:
            return "not_started"
        captured = bool(len(rec) and rec["captured"][-1] > 0.5)
        halted = any(e["what"] in ("hold", "pilot", "killed", "died", "abort") for e in rec.events)
        if captured and not halted and not self.failures:
            return "captured"
        return "aborted" if (halted or self.failures) else "missed"


def _ignore_signals() -> dict:
    """Ignore SIGINT and SIGTERM (main thread only); returns the previous handlers."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}


class _Stopped(Exception):
    """The run's stop event fired while the ground waited for something."""


def run_realtime(scenario_path: str | Path, out_dir: str | Path, options: RealtimeOptions | None = None,
                 on_replaced: Optional[Callable[[list[str]], None]] = None) -> dict:
    """Fly the scenario with the real stack as separate processes in real time; returns the summary
    (also written to ``out_dir/summary.json``). See the module docstring.

    Call it from synchronous code in the main thread (it runs its own asyncio loop, handles SIGINT /
    SIGTERM itself, and Linux ties the children's death signal to the thread that started them).
    Raises `planner.validate.InputError` for a bad scenario before anything is started."""
    return RealtimeSimulation(scenario_path, out_dir, options).run(on_replaced)


def main(argv: Optional[list[str]] = None) -> int:
    """``python -m mission.sim.realtime SCENARIO --out DIR``: the real-time mode without the CLI."""
    import argparse

    from mission.sim.settings import parse_event_flag
    from planner.validate import InputError

    p = argparse.ArgumentParser(prog="python -m mission.sim.realtime")
    p.add_argument("scenario")
    p.add_argument("--out", required=True)
    p.add_argument("--event", action="append", default=[])
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        opts = RealtimeOptions(events=tuple(parse_event_flag(e) for e in args.event),
                               progress=not args.no_progress, figures=not args.no_figures)
        summary = run_realtime(args.scenario, args.out, opts)
    except InputError as exc:
        print(f"simulate: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: summary.get(k) for k in ("outcome", "captured", "captured_at", "aborts", "failures")}))
    if summary.get("interrupted"):
        return 130
    return 0 if summary.get("outcome") == "captured" else 1


if __name__ == "__main__":
    sys.exit(main())
