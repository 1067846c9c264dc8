"""`mission simulate --fast`: the whole mission in one process, faster than real time.

The same decision code as in the field — `planner` (the plan), `mission.runner_core.RunnerCore` of
each robot, `perception` (synthetic camera + rope pipeline on robot 1, or the exact-model estimate
with noise when the camera is off), `mission.servo.ShapeServo` — driven by `mission.sim.world.World`
(two PX4 mode machines + point-mass dynamics coupled by the catenary rope, wind, GPS errors, litter)
on a simulated clock. Only the shells differ: MAVSDK, Zenoh and the cameras are replaced by direct
calls, exactly where the field's async shells sit:

    vehicle shell    Decision.setpoint -> PX4 offboard setpoint (W -> NED), actions -> arm / takeoff /
                     offboard start / hold / release; telemetry <- the vehicle's GPS-estimated state
    link             poses, states, aborts and the leader's corrections go from one core to the other
                     at once (an in-memory link), unless a robot was killed
    ground           prepare when both robots are airborne and hold the plan, start(t0 = now + lead)
                     when both are ready (as `mission start`)
    leader           at the camera rate: estimate -> mission.leader.LeaderStep (the field runner's servo
                     step) -> corrections for both robots
    peer halt        each robot's `mission.runner_adapt.PeerHaltWatch` (the field runner's) turns the
                     peer's State (state + reason, latched as the link's last message) and pose state
                     into an abort

Time: `now` = seconds since the simulation started (both robots share it: no clock skew); the plan's
time is t = now - t0. Each robot ticks at its setpoint rate (50 Hz), the world at `physics_rate_hz`.

Scripted faults (scenario `simulation.events` or `--event`): `rc_switch` — the pilot flips robot i's
RC mode switch to POSCTL (its core goes passive, the peer holds); `kill` — robot i's runner dies
(no more setpoints: PX4's offboard-loss failsafe holds it; its liveliness token disappears: the peer
aborts after `peer_abort_after`).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from mission.leader import LeaderStep
from mission.observation import (Abort, ActionFailure, Correction, Observation, PeerPose, Prepare, Start,
                                 Telemetry)
from mission.runner_adapt import PeerHaltWatch
from mission.runner_core import COMMANDING, Action, CoreSettings, RunnerCore, State
from mission.servo import ServoSettings, ShapeSample, ShapeServo
from mission.servo_model import shape_from_attachments
from mission.sim.dynamics import Setpoint as VehicleSetpoint
from mission.sim.recording import Recorder, Recording
from mission.sim.settings import ROBOTS, Event, SimSettings, parse_simulation
from mission.sim.world import World, world_to_ned
from planner.frames import psi_from_attachments, wrap_angle

log = logging.getLogger(__name__)

FINAL = (State.ABORTED, State.PASSIVE)


@dataclass(frozen=True)
class FastOptions:
    """How to run. None = take it from the scenario's `simulation:` section."""
    camera: Optional[bool] = None          # synthetic camera + pipeline (True) or exact estimate + noise
    servo: bool = True                     # shape servo on (False: fly the plan uncorrected)
    setpoint_rate_hz: float = 25.0         # the cores tick at this rate (the field: 50 Hz; PX4 needs > 2 Hz)
    start_lead: float = 1.0                # s between `start` and t0
    prepare_timeout: float = 60.0          # s of simulated time for take-off + transit before giving up
    start_spread: float = 0.0              # m each vehicle starts further out to its side than its start pose
                                           # (0: right below it, as the real-time world places them)
    hold_after_stop: float = 3.0           # s simulated after both robots stopped (to see the hold)
    extra_events: tuple[Event, ...] = ()
    keep_logs: bool = False                # keep the cores' log records (for the MCAP file)
    record_rate_hz: float = 25.0           # samples per second in the Recording
    progress: Optional[Callable[[float, float, str], None]] = None   # (done s, total s, note)
    robot_core: Optional[dict[int, CoreSettings]] = None     # from robot configs (`field_options`);
                                                             # None: the shipped field configs (all three)
    servo_settings: Optional[ServoSettings] = None
    perception_settings: Any = None
    tracker_settings: Any = None           # robot 1's litter_tracker (mission.litter_tracker.LitterTrackerSettings)
    replan: bool = False                   # track the litter from robot 1's view and re-aim the hook in flight
    replan_settings: Any = None            # planner.replan.ReplanSettings (None: its defaults)
    replan_period: float = 0.5             # s between re-planning attempts
    amendment_delay: float = 0.2           # s from the decision until both robots hold the vetted amendment


def scenario_litter_true(scenario: Any) -> np.ndarray:
    """The true litter positions (K,3) [m, W] at the plan's start (planner.scenario.Scenario.litter_true)."""
    return np.array(scenario.litter_true, float).reshape(-1, 3)


# -- plan access (planner.plan.Plan) ------------------------------------------------------------------
def plan_robot(plan: Any, robot: int):
    return getattr(plan, f"robot{robot}")


class PlanRefs:
    """Reference hook position, a, b, d, ψ of the plan at plan time t (clamped to the plan)."""

    def __init__(self, plan: Any):
        self.plan = plan
        self.t = np.asarray(plan.t, float)
        self.hook = np.asarray(plan.hook, float)
        self.d = np.asarray(plan.d, float)

    def sample(self, t: float) -> dict[str, Any]:
        tc = min(max(t, 0.0), float(self.t[-1]))
        a, b, psi = self.plan.servo_reference.sample(tc)
        hook = np.array([np.interp(tc, self.t, self.hook[:, k]) for k in range(3)])
        return {"hook": hook, "a": float(a), "b": float(b), "psi": float(psi), "d": float(np.interp(tc, self.t, self.d))}


def field_options(robot_configs: Any = None) -> dict[str, Any]:
    """The FastOptions fields that come from the team's robot configs (`mission.config.RobotConfig`,
    robot 1 first; None: the shipped field configs): each core's settings (limits, transit), robot
    1's servo and perception settings. The simulation relaxes none of them."""
    from mission.config import RobotConfig
    from mission.shipped import shipped

    if robot_configs is None:
        robot_configs = [RobotConfig.load(shipped(f"robot{i}.yaml")) for i in (1, 2)]
    cfgs = {c.robot: c for c in robot_configs}
    return {"robot_core": {i: cfgs[i].core_settings() for i in (1, 2)}, "servo_settings": cfgs[1].servo,
            "perception_settings": cfgs[1].perception, "tracker_settings": cfgs[1].litter_tracker}


# -- the simulation -------------------------------------------------------------------------------------
@dataclass
class _Robot:
    name: str
    index: int
    core: RunnerCore
    alive: bool = True
    streaming: bool = False
    stream_closed: bool = False          # after hold / release: MAVSDK never streams again in this run
    last_sp: Optional[VehicleSetpoint] = None
    state: State = State.WAITING_AUTOPILOT
    inbox: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    last_pose_t: Optional[float] = None
    amendment: Optional[Any] = None      # a vetted amendment for the next observation (mission.amendments)
    pose: Optional[tuple[np.ndarray, float]] = None
    correction: Optional[tuple[np.ndarray, float]] = None    # (Δp, time computed)
    reported: Optional[tuple[str, str]] = None    # its last State message (state, reason), as the peer holds it
    peer_watch: Optional[PeerHaltWatch] = None
    logs: list = field(default_factory=list)


class FastSimulation:
    """One flight. Build with a scenario (planner.scenario.Scenario) and its plan; `run()` -> Recording."""

    def __init__(self, scenario: Any, plan: Any, settings: SimSettings | None = None,
                 options: FastOptions | None = None, litter_offset: np.ndarray | None = None):
        self.scenario, self.plan = scenario, plan
        self.settings = settings or parse_simulation(scenario.simulation, scenario.source)
        self.opt = options or FastOptions()
        s = self.settings
        self.rng = np.random.default_rng(s.seed)
        self.camera_on = s.camera.enabled if self.opt.camera is None else bool(self.opt.camera)
        self.refs = PlanRefs(plan)
        self._offline_refs = self.refs            # the plan as pushed (before any amendment)
        rope = scenario.rope
        self.L = float(rope.length)
        self.attach_offset = float(rope.attach_offset)
        # The true litter: each piece's true position (the prior when none is given), displaced per
        # run: `litter_offset` (3,) or (K,3), or drawn in a disc of simulation.litter.randomize_radius.
        litter = scenario_litter_true(scenario)
        if litter_offset is not None:
            litter = litter + np.asarray(litter_offset, float)
        elif s.litter.randomize_radius > 0:
            for piece in litter:
                r = s.litter.randomize_radius * math.sqrt(self.rng.uniform())
                ang = self.rng.uniform(0, 2 * math.pi)
                piece[:2] += r * np.array([math.cos(ang), math.sin(ang)])
        # Vehicles rest on the ground below their start poses, each `start_spread` further out to its
        # side (as the pilots place them): the transit then closes in, never across the peer.
        p_start = {i: np.asarray(plan_robot(plan, i).sample(0.0)[0], float) for i in (1, 2)}
        side = p_start[1][:2] - p_start[2][:2]
        side = side / max(float(np.linalg.norm(side)), 1e-9)
        starts = {}
        for i, name in enumerate(ROBOTS, 1):
            xy = p_start[i][:2] + (1 if i == 1 else -1) * self.opt.start_spread * side
            starts[name] = np.array([xy[0], xy[1], 0.0])
        self._takeoff_alt = {name: float(plan_robot(plan, i).sample(0.0)[0][2]) for i, name in enumerate(ROBOTS, 1)}
        self.world = World(s, starts, litter, rope.length, rope.mass, rope.hook_length, rope.attach_offset,
                           scenario.robots.mass, self.rng)
        if self.opt.robot_core is None:       # the shipped field configs: the same limits as in the field
            self.opt = dataclasses.replace(self.opt, **field_options())
        cores = self.opt.robot_core
        self.robots = {name: _Robot(name, i, RunnerCore(dataclasses.replace(cores[i], auto_takeoff=True)),
                                    peer_watch=PeerHaltWatch(3 - i))
                       for i, name in enumerate(ROBOTS, 1)}
        servo = ShapeServo(self.opt.servo_settings or ServoSettings(), self.L) if self.opt.servo else None
        self.leader = LeaderStep(servo, self.robots["robot1"].core.settings.limits.peer_freeze_after)
        self.events = sorted(list(s.events) + list(self.opt.extra_events), key=lambda e: e.at)
        self.recorder = Recorder({
            "scenario": getattr(scenario, "source", None), "mode": "fast", "seed": s.seed,
            "plan_duration": float(plan.duration), "camera": self.camera_on, "servo": self.opt.servo,
            "w": float(scenario.weights.w), "litter_true": litter[0].tolist(), "replan": bool(self.opt.replan),
            "pieces_true": litter.tolist(), "pieces": len(litter), "attach_offset": self.attach_offset,
        })
        self._camera = None
        self._pipeline = None
        if self.camera_on:
            self._init_camera()
        # As on robot 1 (mission.runner_perception): every raw estimate goes through the shape Kalman filter.
        from perception.kalman import ShapeKalman
        from perception.settings import PerceptionSettings
        self._kalman = ShapeKalman((self.opt.perception_settings or PerceptionSettings()).kalman)
        self.now = 0.0
        self.t0: Optional[float] = None
        self._ground = "wait_airborne"
        self._estimate: Optional[Any] = None
        self._taut_reported = False
        self._stop_at: Optional[float] = None
        self._refused: Optional[str] = None       # the first refusal before the start (robot: reason)
        self._released = False                    # the litter released at t0 (simulation.litter.release)
        self.replanner = self._init_replan() if self.opt.replan else None
        self._amend_refused: list[str] = []       # amendments a robot refused or dropped (its PlanAcks)

    # -- perception --------------------------------------------------------------------------------
    def _init_camera(self) -> None:
        from perception.pipeline import RopePipeline
        from perception.settings import PerceptionSettings
        from perception.sources.synthetic import SyntheticCamera

        from mission.sim.camera_feed import camera_perception_settings

        # The scenario's image size and depth noise, the same field of view (as in real time).
        ps = camera_perception_settings(self.opt.perception_settings or PerceptionSettings(), self.settings, self.L)
        self._camera = SyntheticCamera(ps)               # the world's rope (the scenario's) is rendered
        # the estimator takes the rope from the plan, as in the field (the plan is the one source)
        self._pipeline = RopePipeline(ps.replace(rope_length=float(self.plan.rope_length)))

    def _estimate_shape(self, now: float) -> Optional[Any]:
        """Robot 1's filtered estimate of the rope at `now` (None: the frame was dropped)."""
        raw = self._raw_estimate(now)
        return None if raw is None else self._kalman.update(raw)

    def _raw_estimate(self, now: float) -> Optional[Any]:
        s = self.settings.camera
        if s.frame_drop > 0 and self.rng.uniform() < s.frame_drop:
            return None
        w = self.world
        a1_true, a2_true = w.attachment("robot1"), w.attachment("robot2")
        if not self.camera_on:
            a, b, psi = shape_from_attachments(a1_true, a2_true, self.L)
            na, nb, npsi = s.estimate_noise
            return ShapeSample(now, a + na * self.rng.standard_normal(), b + nb * self.rng.standard_normal(),
                               float(wrap_angle(psi + npsi * self.rng.standard_normal())))
        # The camera sees the true scene; the pipeline is given the poses the robots believe (GPS).
        T_true = self._camera.camera_pose(w.position("robot1"), w.yaw("robot1"))
        litter = [p.state.position for p in w.pieces if not p.state.captured]
        frame = self._camera.render(T_true, a1_true, a2_true, self.L, self.scenario.rope.mass, litter=litter,
                                    background=self.settings.surface, t=now, rng=self.rng)
        p1_hat = w.estimated_position("robot1")
        frame.T_world_camera = self._camera.camera_pose(p1_hat, w.yaw("robot1"))
        frame.a1 = p1_hat - np.array([0, 0, self.attach_offset])
        frame.a2 = w.estimated_position("robot2") - np.array([0, 0, self.attach_offset])
        return self._pipeline.process(frame)

    # -- litter tracking and re-planning in flight (mission.sim.fast_replan) ---------------------------
    def _init_replan(self):
        from mission.litter_tracker import LitterPrior, LitterTrackerSettings
        from mission.sim.camera_feed import camera_perception_settings
        from mission.sim.fast_replan import FlightReplanner
        from mission.sim.litter_view import LitterView
        from perception.settings import PerceptionSettings
        from planner.replan_settings import ReplanSettings

        ps = camera_perception_settings(self.opt.perception_settings or PerceptionSettings(), self.settings, self.L)
        view = LitterView(self.settings.litter_view, ps.T_body_camera, ps.synthetic.K, ps.synthetic.width,
                          ps.synthetic.height, self.settings.litter.radius)
        # the scenario's pieces as the plan states them (its priors), with the drift believed (LitterPiece.drift)
        priors = [LitterPrior(tuple(p.prior[:2]), float(p.sigma), None if p.drift is None else tuple(p.drift),
                              p.drift_sigma) for p in self.scenario.litter]
        return FlightReplanner(priors, view, self.opt.tracker_settings or LitterTrackerSettings(),
                               self.opt.replan_settings or ReplanSettings(), self.opt.replan_period,
                               self.opt.amendment_delay)

    def _replan_step(self) -> None:
        """Robot 1 sees the litter (the observation model), tracks it, and the replanner re-aims."""
        rp, w = self.replanner, self.world
        r1 = self.robots["robot1"]
        if not r1.alive:
            return
        T = rp.view.camera_pose(w.position("robot1"), w.yaw("robot1"))
        gps = self.settings.gps["robot1"]
        sig = rp.view.sightings(T, [p.state.position for p in w.pieces], [p.state.captured for p in w.pieces],
                                w.rope.points, w.gps["robot1"].error, float(np.hypot(gps.noise_std, gps.bias_std)),
                                self.rng)
        rp.observe(self.now, sig)
        if r1.state is State.EXECUTING and r1.core.plan is not None:
            rp.replan(self.now, {r.index: r.core.plan_digest for r in self.robots.values()}, self._amend_refused)
        for a in rp.due(self.now):
            self._deliver(a)

    def _deliver(self, a: Any) -> None:
        """An amendment reaches both robots: each shell's worker vets it (mission.amendments.vet)."""
        from mission.amendments import vet

        wire, digest = a.to_dict(), a.digest()
        for r in self.robots.values():
            if r.alive and r.core.plan is not None:
                c = r.core.settings
                r.amendment = vet(wire, digest, r.core.plan, r.core.plan_digest, r.index, c.limits, c.rope_constants)
        self.recorder.event(self.now, None, "amendment", f"amendment {digest[:12]}: switch at {a.switch_time:.2f} s, "
                            f"hook shifted by ({a.shift[0]:+.2f}, {a.shift[1]:+.2f}) m for the catch at "
                            f"{a.catch_time:.2f} s")

    # -- one robot's shell ---------------------------------------------------------------------------
    def _telemetry(self, name: str) -> Telemetry:
        w = self.world
        veh = w.vehicles[name]
        from mission.sim.px4 import IN_AIR
        return Telemetry(position=w.estimated_position(name), velocity=w.velocity(name), yaw=w.yaw(name),
                         flight_mode=veh.mode, armed=veh.armed, in_air=veh.landed_state == IN_AIR,
                         gps_fix_type=self.settings.gps[name].fix,
                         battery_percent=100.0 * veh.health.battery_fraction, connected=True,
                         ekf_origin_known=True, age=0.0)

    def _observation(self, r: _Robot) -> Observation:
        peer = self.robots[ROBOTS[2 - r.index]]
        pose = None
        if peer.pose is not None:
            pose = PeerPose(peer.pose[0], peer.pose[1], self.now - peer.last_pose_t, peer.state.value)
        corr = None
        if r.correction is not None:
            corr = Correction(r.correction[0], self.now - r.correction[1])
        commands = list(r.inbox)          # as the field runner: the link's commands, then the peer's halt
        halt = r.peer_watch.observe(peer.reported, peer.state.value if peer.pose is not None else None,
                                    r.core.state in COMMANDING)
        if halt is not None:
            commands.append(halt)
        obs = Observation(telemetry=self._telemetry(r.name), peer=pose, peer_alive=peer.alive,
                          peer_clock_offset=0.0, correction=corr, commands=tuple(commands),
                          # The link delivers the plan once; Plan.digest() costs ~10 ms, so do not
                          # hand it over again on every tick once the core holds it.
                          plan=self.plan if r.core.plan is None else None,
                          failed_actions=tuple(r.failures), peer_plan_votes=peer.core.plan_votes(),
                          amendment=r.amendment, peer_plan_digest=peer.core.plan_digest)
        r.inbox, r.failures, r.amendment = [], [], None
        return obs

    def _apply(self, r: _Robot, decision) -> None:
        veh = self.world.vehicles[r.name]
        sp = decision.setpoint
        if sp is not None:
            r.last_sp = VehicleSetpoint(position=world_to_ned(sp.position), velocity=world_to_ned(sp.velocity),
                                        yaw=-float(sp.yaw))
            # MAVSDK streams from the first setpoint (the warm-up PX4 needs before OFFBOARD), until the
            # stream is closed for good (hold / release)
            r.streaming = r.streaming or not r.stream_closed
        for action in decision.actions:
            if action is Action.ARM:
                out = veh.arm()
                if not out.accepted:
                    r.failures.append(ActionFailure(action.value, out.reason))
            elif action is Action.TAKEOFF:
                out = veh.takeoff(self._takeoff_alt[r.name])
                if not out.accepted:
                    r.failures.append(ActionFailure(action.value, out.reason))
            elif action is Action.START_OFFBOARD:
                # MAVSDK: the stream runs since the first setpoint; offboard.start() is the mode switch.
                veh.offboard_setpoint(r.last_sp)
                out = veh.set_mode("OFFBOARD")
                if not out.accepted:
                    r.failures.append(ActionFailure(action.value, out.reason))
            elif action is Action.HOLD:
                r.streaming, r.stream_closed = False, True
                veh.set_mode("HOLD")
            elif action is Action.RELEASE:
                r.streaming, r.stream_closed = False, True
        if r.streaming and r.last_sp is not None:
            veh.offboard_setpoint(r.last_sp)
        for ev in decision.events:
            self._on_event(r, ev)
        if self.opt.keep_logs:
            r.logs.append((self.now, decision.log))

    def _on_event(self, r: _Robot, ev) -> None:
        t = self.now            # simulation time; shifted to plan time at the end of the run
        if ev.kind == "state":
            self.recorder.event(t, r.name, "state", f"{ev.data['previous']} -> {ev.data['state']}: {ev.reason}")
            if ev.data["state"] in (State.ABORTED.value, State.PASSIVE.value):
                self.recorder.event(t, r.name, "hold" if ev.data["state"] == "aborted" else "pilot", ev.reason)
        elif ev.kind == "abort":
            self.recorder.event(t, r.name, "abort", ev.reason)
            if ev.publish:
                peer = self.robots[ROBOTS[2 - r.index]]
                peer.inbox.append(Abort(ev.reason, "peer"))
        elif ev.kind.startswith("amendment_"):          # checked, committed, switched, rejected, dropped
            self.recorder.event(t, r.name, ev.kind, ev.reason)
            if ev.kind in ("amendment_rejected", "amendment_dropped") and ev.data.get("digest"):
                self._amend_refused.append(ev.data["digest"])       # the ground hears it (PlanAck)
        elif ev.kind in ("refused", "plan_rejected"):
            self.recorder.event(t, r.name, ev.kind, ev.reason)
            if self.t0 is None and self._refused is None:     # as `mission start`: a refusal ends it
                self._refused = f"{r.name}: {ev.reason}"

    # -- ground -------------------------------------------------------------------------------------
    def _ground_step(self) -> None:
        r1, r2 = self.robots["robot1"], self.robots["robot2"]
        if self._ground == "wait_airborne":
            if all(r.state is State.WAITING_TAKEOFF for r in (r1, r2)) and all(
                    self._telemetry(r.name).in_air and self.world.vehicles[r.name].mode == "HOLD" for r in (r1, r2)):
                for r in (r1, r2):
                    r.inbox.append(Prepare(None))
                self._ground = "wait_ready"
        elif self._ground == "wait_ready":
            if r1.state is State.READY and r2.state is State.READY:
                self.t0 = self.now + self.opt.start_lead
                for r in (r1, r2):
                    r.inbox.append(Start(self.t0, None))
                self._ground = "started"
                self.recorder.event(self.now, None, "start", f"t0 = {self.t0:.2f} s after the simulation began")

    # -- faults -------------------------------------------------------------------------------------
    def _fire_events(self, t_plan: float) -> None:
        while self.events and self.t0 is not None and t_plan >= self.events[0].at:
            ev = self.events.pop(0)
            r = self.robots[ev.robot]
            if ev.kind == "rc_switch":
                self.world.vehicles[ev.robot].rc_mode_switch("POSCTL")
                self.recorder.event(self.now, ev.robot, "fault", "pilot RC switch to POSCTL")
            elif ev.kind == "kill":
                r.alive = False
                r.streaming = False
                self.recorder.event(self.now, ev.robot, "killed", "runner killed (no setpoints, no liveliness)")

    # -- main loop ----------------------------------------------------------------------------------
    def run(self) -> Recording:
        s = self.settings
        dt = 1.0 / s.physics_rate_hz
        tick_every = max(1, int(round(s.physics_rate_hz / self.opt.setpoint_rate_hz)))
        cam_period = 1.0 / s.camera_rate_hz
        record_every = max(1, int(round(s.physics_rate_hz / self.opt.record_rate_hz)))
        next_cam = 0.0
        view_period = 1.0 / s.litter_view.rate_hz
        next_view = 0.0
        duration = float(self.plan.duration)
        k = 0
        wall0 = time.perf_counter()
        while True:
            t_plan = self.now - self.t0 if self.t0 is not None else -math.inf
            self._fire_events(t_plan)
            if k % tick_every == 0:
                self._ground_step()
                for r in self.robots.values():
                    if not r.alive:
                        continue
                    d = r.core.tick(self.now, self._observation(r))
                    r.state = d.state
                    r.reported = (d.state.value, r.core.status()["reason"])
                    self._apply(r, d)
                for r in self.robots.values():        # publish poses (in-memory link)
                    if r.alive:
                        r.pose = (self.world.estimated_position(r.name), self.world.yaw(r.name))
                        r.last_pose_t = self.now
            if self.now + 1e-9 >= next_cam:
                next_cam += cam_period
                self._leader_step(t_plan)
            if self.t0 is not None and not self._released and self.now + 1e-9 >= self.t0:
                self._released = True
                self.world.release_litter()          # simulation.litter.release: start
                if self.replanner is not None:
                    r1 = self.robots["robot1"]
                    self.replanner.start(self.t0, r1.core.plan or self.plan, r1.core.plan_digest or self.plan.digest())
            if self.replanner is not None and self._released and self.now + 1e-9 >= next_view:
                next_view += view_period
                self._replan_step()
            caught = self.world.step(dt)
            self.now += dt
            k += 1
            t_plan = self.now - self.t0 if self.t0 is not None else -math.inf
            if caught:
                self.recorder.meta.setdefault("captured_at", round(t_plan, 3))
                self.recorder.meta.setdefault("pieces_captured_at", {})
                for i in self.world.caught_now:
                    self.recorder.meta["pieces_captured_at"][str(i)] = round(t_plan, 3)
                    which = "litter" if len(self.world.pieces) == 1 else f"piece {i}"
                    self.recorder.event(self.now, None, "captured", f"{which} on the hooks")
            if self.world.rope.taut and not self._taut_reported:
                self._taut_reported = True
                self.recorder.event(self.now, None, "rope_taut", f"rope stretched by {self.world.rope.stretch:.3f} m")
            if self.t0 is not None and (k % record_every == 0 or caught):
                self._record(t_plan)
            if self.opt.progress is not None and k % 25 == 0:
                done = max(t_plan, 0.0) if self.t0 is not None else 0.0
                self.opt.progress(done, duration + s.duration_margin, self._note())
            # -- termination
            if self.t0 is None and self._refused is not None:
                self.recorder.meta["outcome"] = "not_started"
                self.recorder.event(self.now, None, "abort", f"the start was refused by {self._refused}")
                break
            if self.t0 is None and self.now > self.opt.prepare_timeout:
                self.recorder.meta["outcome"] = "not_started"
                self.recorder.event(self.now, None, "abort", "the robots did not get ready in "
                                    f"{self.opt.prepare_timeout:g} s: " + self._state_text())
                break
            if self.t0 is not None and t_plan >= duration + s.duration_margin:
                break
            stopped = all((not r.alive) or r.state in FINAL for r in self.robots.values())
            if stopped and self.t0 is None and self._ground != "started":
                self._ground = "stopped"
                self.recorder.meta["outcome"] = "not_started"
                self.recorder.event(self.now, None, "abort", "the robots stopped before the start: " + self._state_text())
                break
            if self.t0 is not None and stopped:
                if self._stop_at is None:
                    self._stop_at = self.now
                    self.recorder.meta["stopped_at"] = round(t_plan, 3)
                elif self.now - self._stop_at >= self.opt.hold_after_stop:
                    break
        if self.t0 is None:
            self._record(0.0)           # one sample, so that the report has something to show
        shift = self.t0 if self.t0 is not None else 0.0
        for e in self.recorder.events:
            e["t"] = round(e["t"] - shift, 3)
        self.recorder.meta["t0"] = self.t0
        self.recorder.meta["wall_time"] = time.perf_counter() - wall0
        self.recorder.meta["sim_time"] = self.now
        self.recorder.meta["litter_min_distance"] = float(self.world.litter.min_distance)
        self.recorder.meta["caught"] = self.world.caught_count
        self.recorder.meta["replan"] = self.replanner is not None
        if self.replanner is not None:
            lg = self.replanner.log
            self.recorder.meta["amendments"] = lg.decided
            self.recorder.meta["replan_refusals"] = lg.refusals
            self.recorder.meta["sightings"] = lg.sightings
        self.recorder.meta["pieces_min_distance"] = [float(p.min_distance) for p in self.world.pieces]
        self.recorder.meta["states"] = {r.name: r.state.value for r in self.robots.values()}
        out = self.recorder.meta.get("outcome")
        if out is None:
            aborted = [r for r in self.robots.values() if r.state in FINAL or not r.alive]
            captured = self.world.caught_count == len(self.world.pieces)     # every piece
            self.recorder.meta["outcome"] = "captured" if captured and not aborted else (
                "aborted" if aborted else "missed")
        if self.opt.keep_logs:
            self.recorder.meta["robot_logs"] = {r.name: r.logs for r in self.robots.values()}
        return self.recorder.finish()

    def _note(self) -> str:
        n, k = self.world.caught_count, len(self.world.pieces)
        cap = ("captured" if n else "") if k == 1 else f"{n}/{k} caught"
        return f"{self.robots['robot1'].state.value}/{self.robots['robot2'].state.value} {cap}"

    def _state_text(self) -> str:
        return ", ".join(f"{r.name} {r.state.value}" for r in self.robots.values())

    def _leader_step(self, t_plan: float) -> None:
        """Robot 1 at the camera rate: estimate, then the leader's servo step (mission.leader: the
        runner's decision), corrections to both robots over the in-memory link."""
        r1, r2 = self.robots["robot1"], self.robots["robot2"]
        if not r1.alive:
            return
        est = self._estimate_shape(self.now) if r1.state is State.EXECUTING or r1.state is State.FINISHED else None
        if est is not None:
            self._estimate = est
        peer_age = None if r2.last_pose_t is None else self.now - r2.last_pose_t
        core = r1.core
        step = self.leader.step(self.now, est, core.state, core.t0, core.plan, r2.alive, peer_age)
        if step is None:
            return
        r1.correction = (step.correction_of(1), self.now)
        if r2.alive:
            r2.correction = (step.correction_of(2), self.now)

    def _record(self, t_plan: float) -> None:
        w = self.world
        flown = self.robots["robot1"].core.plan or self.plan       # an amendment switched changes it
        if flown is not self.refs.plan:
            self.refs = PlanRefs(flown)
        ref = self.refs.sample(t_plan)
        a1, a2 = w.attachment("robot1"), w.attachment("robot2")
        try:
            a_true, b_true, psi_true = shape_from_attachments(a1, a2, self.L)
        except (ValueError, ArithmeticError):
            a_true, b_true, psi_true = math.nan, math.nan, float(psi_from_attachments(a1, a2))
        est = self._estimate
        # what the servo acts on (it freezes on endpoints-only and low-quality estimates: not counted)
        fresh = (est is not None and getattr(est, "ok", True) and not getattr(est, "endpoints_only", False)
                 and not getattr(est, "low_quality", False) and self.now - est.t < 0.2)
        tc = min(max(t_plan, 0.0), float(flown.duration))
        p1_plan = np.asarray(plan_robot(flown, 1).sample(tc)[0], float)
        p2_plan = np.asarray(plan_robot(flown, 2).sample(tc)[0], float)
        if self.replanner is not None:
            lit = self.replanner.estimate(self.now)
            extra = {"litter_est": lit[0] if len(lit) else np.full(2, np.nan),
                     "hook_ref_offline": self._offline_refs.sample(t_plan)["hook"]}
        else:
            extra = {}
        dp1 = self.robots["robot1"].core.corrections.applied
        dp2 = self.robots["robot2"].core.corrections.applied
        self.recorder.add(
            t=t_plan, p1=w.position("robot1"), p2=w.position("robot2"), p1_plan=p1_plan, p2_plan=p2_plan,
            p1_cmd=p1_plan + dp1, p2_cmd=p2_plan + dp2, dp1=dp1, dp2=dp2,
            hook=w.rope.middle, hook_ref=ref["hook"], a_ref=ref["a"], b_ref=ref["b"], psi_ref=ref["psi"],
            d_ref=ref["d"], a_true=a_true, b_true=b_true, psi_true=psi_true,
            d_true=float(np.hypot(*(a1 - a2)[:2])),
            a_est=est.a if fresh else math.nan, b_est=est.b if fresh else math.nan,
            psi_est=est.psi if fresh else math.nan,
            est_a1=w.estimated_position("robot1") - np.array([0, 0, self.attach_offset]),
            tension1=w.rope.tension[0], tension2=w.rope.tension[1], roll1=w.roll("robot1"), roll2=w.roll("robot2"),
            separation=w.separation, litter=w.litter.state.position, captured=float(w.litter.state.captured),
            pieces=np.array([p.state.position for p in w.pieces]), caught=float(w.caught_count), **extra,
            rope=w.rope.points, gps_err1=w.gps["robot1"].error, gps_err2=w.gps["robot2"].error,
        )


def run_fast(scenario: Any, plan: Any, settings: SimSettings | None = None, options: FastOptions | None = None,
             litter_offset: np.ndarray | None = None) -> Recording:
    """Fly one mission in-process; see `FastSimulation`."""
    return FastSimulation(scenario, plan, settings, options, litter_offset).run()
