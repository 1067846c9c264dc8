"""The onboard mission runner of one robot: the asyncio shell around `mission.runner_core.RunnerCore`.

    cfg = RobotConfig.load("config/robot1.yaml")
    summary = await Runner(cfg).run(stop_event)          # `mission run robot1.yaml` does this

Every tick, at absolute deadlines t_start + k/rate (default 50 Hz; a late tick skips missed
deadlines rather than bursting), in this order:

1. observe: the vehicle's telemetry (MAVSDK, local NED) converted to the world frame through ITS OWN
   EKF origin (`mission.frames.WorldNedTransform`, rebuilt if the origin changes), the peer's latest
   pose and liveliness, the ground's signed commands (checked by `CommandReceiver`), the newest
   authentic plan (`PlanReceiver`, fed by `Link.follow_plans`: puts, late-join queries), the
   correction for this robot (robot 2: robot 1's Correction messages; robot 1: its own servo), a
   peer that reports aborted/passive (-> Abort from "peer"), failed actions;
2. `decision = core.tick(now, observation)` (pure);
3. the world setpoint -> this vehicle's NED (position, velocity feed-forward, yaw) -> MAVSDK;
4. the actions, in order, by one worker task (a slow MAVSDK command never stalls the setpoint
   stream; a failure comes back to the core as `ActionFailure` on the next tick). Each action carries
   the `mission.vehicle.CommandBasis` of the tick that decided it (flight mode, armed, telemetry
   time): the vehicle drops it, unsent, when that basis is stale or has changed by the time MAVSDK would
   send it (issue 13: no queue of HOLDs delivered late behind a dead link); RELEASE closes the
   setpoint stream without a mode command;
5. publish: pose (world frame, wall-clock stamped) every tick, State on every change / published
   event and at 1 Hz, Correction to robot 2 (robot 1, servo on, <= 30 Hz), the plan verdict (PlanAck:
   acceptance, or rejection with the core's reasons) when the core has checked a plan
   (`mission.link.verdicts.PlanVerdicts`; a plan delivered again is answered by the link at once),
   and the verdicts on amendments in flight (`mission.runner_amend.AmendmentIntake`: vetted in a
   worker process, never in this loop);
6. the flight log (MCAP): the decision's records, plus loop timing, servo and estimate records.

Never fighting the pilot is the core's rule (mode switch while commanding -> passive, no setpoint,
no mode change); the shell only executes. Stopping:

- clean stop (SIGINT/SIGTERM -> `stop` event, or the task cancelled): one last tick with a local
  Abort, so a robot commanding offboard is put in HOLD (awaited, bounded) and the peer is told (it
  holds too); then MAVSDK subscriptions are cancelled before MAVSDK is destroyed, the Zenoh session
  is closed and the flight log is finished. Every await on this path is bounded (`bounded`, never
  `asyncio.wait_for`, which can lose the stop's cancellation in Python 3.11; the loop's workers get
  STOP_WORKERS_TIMEOUT; a HOLD the autopilot does not acknowledge is logged after STOP_HOLD_TIMEOUT),
  so a stop completes within a few seconds whatever the autopilot and the link do;
- hard kill (power, SIGKILL): nothing runs here; PX4's offboard-loss failsafe (COM_OF_LOSS_T) holds
  the vehicle and the peer sees the liveliness token vanish (abort after limits.peer_timeout).

Time: `now` is the wall clock (s, Unix; both robots GPS/NTP synchronised, t0 is on it) until a start
is accepted; from then on the core's clock is the monotonic clock anchored to the wall clock at that
moment (`MissionClock`), so a wall-clock step in flight cannot move the robot along its plan. Ages
and the schedule use the monotonic clock. The clock offset to the peer is measured symmetrically
from the poses' echoes (`mission.link.clock`): checked at start, watched in flight.

Authentication (issue 11): everything observed from the link is authenticated before it is used
(poses, states, corrections, plans, commands: `mission.link.session`); what the link refused is
counted and written to the flight log once a second (topic ``refusals``). The replay guards of the
plan and command receivers persist in ``log_dir`` (``robot{i}-plan.guard``, ``robot{i}-command.guard``).

Stalls: if this runner's loop stalls so long that the vehicle's own setpoint watchdog commanded HOLD
(`mission.vehicle.Vehicle.watchdog_tripped_at`), the next tick aborts with "control loop stalled
0.9 s" (origin "stall"), which the core takes before its pilot rule: the HOLD was ours, not the pilot's.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from mission import compat
from mission.config import RobotConfig
from mission.exitcodes import StopCause
from mission.flightlog import FlightLog
from mission.leader import LeaderStep
from mission.link.clock import ClockOffset
from mission.link.messages import Correction as CorrectionMessage
from mission.link.messages import Pose, State
from mission.link.refusals import Refusals
from mission.link.verdicts import PlanVerdicts
from mission.link.receivers import CommandReceiver, PlanReceiver
from mission.observation import Abort, ActionFailure, Command, Correction, Observation, PeerPose
from mission.runner_adapt import (DeadlineSchedule, FrameCache, JitterStats, PeerHaltWatch, RateLimiter,
                                  command_from_message, gps_fix_name, setpoint_to_ned, telemetry_from_state)
from mission.runner_amend import AmendmentIntake
from mission.runner_perception import LitterTracking, Scene
from mission.runner_core import (COMMANDING, MAX_VERDICTS, PLAN_STATES, Action, Decision, RunnerCore,
                                 State as CoreState)

log = logging.getLogger(__name__)

#: Correction messages to robot 2 at most this often (s): 30 Hz.
CORRECTION_INTERVAL = 1.0 / 30.0
#: A State heartbeat at least this often (s).
STATE_PERIOD = 1.0
#: Bound on the HOLD of a clean stop (s); PX4's offboard-loss failsafe covers the rest.
STOP_HOLD_TIMEOUT = 3.0
#: z_att (m) before a plan (which carries its own attach_offset) is held
DEFAULT_ATTACH_OFFSET = 0.12
#: How long (s) a refused offboard start waits for the autopilot's STATUSTEXT saying why.
STATUS_TEXT_WAIT = 0.3
#: Bound on one action (s): MAVSDK's own command timeout is ~2 s with retries.
ACTION_TIMEOUT = 5.0
#: Bound on ending the loop's worker tasks at stop (s); one that is still running then is logged and left.
STOP_WORKERS_TIMEOUT = 1.0
#: Bound on one setpoint call (s): MAVSDK runs it in the loop's default executor, which a burst of slow
#: commands can keep busy; a tick never waits longer than this (the stop stays observable).
SETPOINT_TIMEOUT = 0.5
#: The link's refusal counts go to the flight log at most this often (s).
REFUSALS_PERIOD = 1.0
#: A pose echoes the peer's newest pose only while it is younger than this (s).
ECHO_MAX_AGE = 1.0


class MissionClock:
    """The core's clock: the wall clock until `anchor()` (a start accepted), then the monotonic
    clock plus the wall-minus-monotonic offset of that moment (a later wall-clock step is ignored)."""

    def __init__(self, wall: Callable[[], float] = time.time):
        self.wall = wall
        self.offset: Optional[float] = None

    def now(self, wall_now: float, mono_now: float) -> float:
        return wall_now if self.offset is None else mono_now + self.offset

    def anchor(self, wall_now: float, mono_now: float) -> None:
        if self.offset is None:
            self.offset = wall_now - mono_now


async def bounded(aw, timeout: float):
    """``await aw`` with a timeout (`asyncio.TimeoutError`), without losing a cancellation.

    Not `asyncio.wait_for`: in Python 3.10 and 3.11 it runs `aw` as a task of its own and, when the
    caller is cancelled in the same loop iteration as that task completes, RETURNS the result and
    swallows the cancellation (issue 4: the action worker then went on waiting for the next action and
    the stop's `gather` never returned). `mission.compat.timeout` (asyncio.timeout; async_timeout on
    3.10) awaits `aw` in the caller's own task, so the cancellation is delivered (on 3.10, one narrower
    coincidence remains: see `mission.compat`)."""
    async with compat.timeout(timeout):
        return await aw


@dataclass
class RunSummary:
    """What a run ended with (returned by `Runner.run`)."""

    state: str
    reason: str
    ticks: int
    jitter: dict                              # JitterStats.summary(): p50/p99/max ms of lateness
    skipped: int                              # deadlines skipped (ticks later than one period)
    log_path: Optional[str]
    plan_digest: Optional[str]
    stop_cause: StopCause = StopCause.NONE
    stop_detail: str = ""                     # e.g. the autopilot's error for StopCause.AUTOPILOT

    @property
    def stop_text(self) -> str:
        return self.stop_cause.text(self.stop_detail)


@dataclass
class _Counters:
    setpoints_sent: int = 0
    setpoint_errors: int = 0
    corrections_sent: int = 0
    poses_sent: int = 0
    litter_errors: int = 0


class Runner:
    """One robot's runner. `run(stop)` until `stop` is set or the task is cancelled.

    Injection points (tests, simulation): `vehicle` (an object with the `mission.vehicle.Vehicle`
    interface, default one on ``cfg.autopilot_url``), `perception` (robot 1: a started-on-demand
    `mission.runner_perception.PerceptionWorker`-like object, default built from ``cfg.camera``),
    `wall_clock`.
    """

    def __init__(self, cfg: RobotConfig, *, vehicle: Any = None, perception: Any = None,
                 wall_clock: Callable[[], float] = time.time, connect_timeout: float = 60.0):
        if cfg.role == "leader" and cfg.robot != 1:
            from planner.validate import InputError
            raise InputError("the leader runs the camera and the shape servo and must be robot 1 "
                             "(its corrections go out on robot1/correction)", "role", cfg.source)
        self.cfg = cfg
        self.robot, self.peer = cfg.robot, 3 - cfg.robot
        self.core = RunnerCore(cfg.core_settings())
        # amendments in flight: off the link, vetted in a worker process, handed to the core
        self.amend = AmendmentIntake(cfg.robot, self.core.settings.limits, self.core.settings.rope_constants)
        self.frames = FrameCache(cfg.world_origin)
        self.peer_watch = PeerHaltWatch(self.peer)
        self.jitter = JitterStats()            # lateness of each tick's wake-up after its deadline (s)
        self.tick_time = JitterStats()         # work of each tick: observe, decide, send, publish, log (s)
        self.counters = _Counters()
        self.wall_clock = wall_clock
        self.connect_timeout = connect_timeout
        self._vehicle = vehicle
        self._perception = perception
        self._vehicle_ready = False
        self._killed = False
        self._offboard_started = False         # a start_offboard of this run succeeded
        self._released_aborted = False         # the core aborted with RELEASE (it never saw OFFBOARD)
        self._last_shell_hold = -math.inf
        self._failures: list[ActionFailure] = []
        self._actions: asyncio.Queue | None = None
        self._last_state_pub = -math.inf
        self._published_state: Optional[str] = None
        self.plan_verdicts = PlanVerdicts(cfg.robot)   # the core's verdicts, answered to the ground
        self._peer_votes: dict[str, bool] = {}         # the peer's verdicts, by digest
        self._fault: Optional[str] = None              # a standing fault of this shell (the flight log)
        self._last_vote_pub = -math.inf
        self._corr_limiter = RateLimiter(CORRECTION_INTERVAL)
        self._corr_seq = 0
        self._own_correction: Optional[tuple[np.ndarray, float]] = None   # robot 1: (Δp1, monotonic time)
        self.leader: Optional[LeaderStep] = leader_step(cfg) if cfg.role == "leader" else None
        # robot 1: the floating litter's tracks from the camera (issue 15), on the link and in the log
        self.litter: Optional[LitterTracking] = LitterTracking(cfg.litter_tracker) if cfg.role == "leader" else None
        self.scene: Optional[Scene] = None
        self.log: Optional[FlightLog] = None
        self.link = None
        # the link's receivers and subscriptions: made by run() and _run_linked, read by _observe and
        # _clean_stop (None before)
        self._plans: Optional[PlanReceiver] = None
        self._commands: Optional[CommandReceiver] = None
        self._cmd_sub = self._peer_pose = self._peer_state = self._corr_sub = self._peer_acks = None
        self.stop_cause = StopCause.NONE
        self.stop_detail = ""
        self.ticks = 0
        self.schedule: Optional[DeadlineSchedule] = None
        self.last_telemetry = None
        self._last_vs = None                   # this tick's VehicleState (the basis of its actions)
        self.started: Optional[asyncio.Event] = None   # set once the loop ticks (created in run())
        self.refusals = Refusals()                     # what the link refused (counted, logged 1/s)
        self.clock_offset = ClockOffset()              # the peer's clock minus ours, from the poses' echoes
        self.mission_clock = MissionClock(wall_clock)
        self._last_refusals_log = -math.inf
        self._refused_counter: Optional[int] = None    # counter of the command State.reason refuses
        self._tick_counters: dict[str, int] = {}       # kind -> counter of the commands of this tick
        self._watchdog_seen: Optional[float] = None
        self._last_tick_mono: Optional[float] = None
        self._echo: Optional[tuple[float, float]] = None   # (peer pose t, our wall clock at its arrival)

    # -- public ---------------------------------------------------------------------------------
    @property
    def state(self) -> CoreState:
        return self.core.state

    @property
    def reason(self) -> str:
        """The reason of the last abort, refusal or reasoned state change (what State.reason says)."""
        return self.core.last_reason

    def kill(self, task: asyncio.Task) -> None:
        """Fault injection (tests, simulation): end `task` (the one running `run`) as a hard kill
        would -- no last tick, no HOLD, no goodbye on the link. MAVSDK and the Zenoh session still
        close, as a dying process's sockets do, so the autopilot stops receiving setpoints (PX4's
        offboard-loss failsafe acts) and the peer sees the liveliness token vanish."""
        self._killed = True
        self.stop_cause = StopCause.KILLED
        task.cancel()

    async def run(self, stop: Optional[asyncio.Event] = None) -> RunSummary:
        """Run until `stop` is set (clean stop with HOLD if commanding) or the task is cancelled
        (same clean stop, then CancelledError propagates)."""
        from mission.link.auth import KeyFileError
        from planner.validate import InputError

        cfg = self.cfg
        stop = stop or asyncio.Event()
        self.started = asyncio.Event()
        try:
            key = cfg.link.load_key()
        except KeyFileError as exc:
            raise InputError(str(exc), "link.key_file", cfg.source) from None
        from pathlib import Path

        guard_dir = Path(cfg.log_dir)
        self._plans = plans = PlanReceiver(key, cfg.link.prefix, guard_file=guard_dir / f"robot{self.robot}-plan.guard",
                                           refusals=self.refusals)
        self._commands = commands = CommandReceiver(key, cfg.link.prefix, cfg.link.command_max_age_s,
                                                    refusals=self.refusals,
                                                    guard_file=guard_dir / f"robot{self.robot}-command.guard")
        vehicle = self._vehicle if self._vehicle is not None else _default_vehicle(cfg)
        own_vehicle = self._vehicle is None
        cancelled = False
        from mission.foxglove_scene import FoxgloveMirror

        mirror = FoxgloveMirror(self.robot, cfg.world_origin, plan=lambda: self.core.plan,   # 3D + Map panels
                                T_body_camera=cfg.perception.T_body_camera if cfg.role == "leader" else None,
                                attach_offset=DEFAULT_ATTACH_OFFSET)
        with FlightLog(cfg.log_dir, prefix=f"robot{self.robot}", mirror=mirror,
                       metadata={"robot": self.robot, "role": cfg.role, "config": str(cfg.source),
                                 "autopilot_url": cfg.autopilot_url, "rate_hz": cfg.setpoint_rate_hz}) as flog:
            self.log = flog
            flog.on_error = self._on_log_error
            log.info("robot%d: flight log %s", self.robot, flog.path)
            try:
                if own_vehicle:
                    await vehicle.__aenter__()
                try:
                    async with await _open_link(cfg, self.robot, key=key, refusals=self.refusals,
                                                clock=self.wall_clock) as link:
                        self.link = link
                        try:
                            await self._run_linked(vehicle, link, plans, commands, stop)
                        except asyncio.CancelledError:
                            cancelled = True
                            self.stop_cause = self.stop_cause or StopCause.CANCELLED
                        except Exception as exc:
                            # a bug or an unexpected failure: HOLD first (the clean stop below), then
                            # out with the reason (`mission run` exits 1)
                            self.stop_cause = StopCause.INTERNAL_ERROR
                            self.stop_detail = f"{type(exc).__name__}: {exc}"
                            log.exception("robot%d: %s: holding and stopping", self.robot,
                                          self.stop_cause.text(self.stop_detail))
                            raise
                        finally:
                            if not self._killed:
                                await self._clean_stop(vehicle, link)
                            self.link = None
                finally:
                    if own_vehicle:
                        await vehicle.__aexit__(None, None, None)
            finally:
                if self._perception is not None:
                    self._perception.close()
                if counts := self.refusals.take():      # what was refused since the last periodic record
                    flog.log("refusals", self.wall_clock(), {"counts": counts})
                flog.log("run", self.wall_clock(), {"stop": self.stop_cause.text(self.stop_detail), "jitter": self.jitter.summary(),
                                                    "tick_time": self.tick_time.summary(),
                                                    "skipped": self.schedule.skipped if self.schedule else 0,
                                                    "state": self.core.state.value})
        summary = RunSummary(self.core.state.value, self.core.last_reason, self.ticks, self.jitter.summary(),
                             self.schedule.skipped if self.schedule else 0, str(flog.path), self.core.plan_digest,
                             self.stop_cause, self.stop_detail)
        if cancelled:
            raise asyncio.CancelledError
        return summary

    def _on_log_error(self, reason: str) -> None:
        """The flight log cannot be written (disk full, read-only, removed): not fatal to safety, but
        no flight without a record -- the core aborts (HOLD when commanding) and refuses prepare."""
        self._fault = f"flight log: {reason}"
        log.error("robot%d: %s: HOLD (abort published); what was written before stays readable",
                  self.robot, reason)

    # -- the loop -------------------------------------------------------------------------------
    async def _run_linked(self, vehicle, link, plans: PlanReceiver, commands: CommandReceiver,
                          stop: asyncio.Event) -> None:
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        # a new plan is read only in the states where the core takes one: decoding a long plan while the
        # loop commands the vehicle would stall it for tens of ms (the GIL)
        link.follow_plans(plans, robot=self.robot, answer=self.plan_verdicts.answer,
                          checking=lambda: self.core.state in PLAN_STATES)
        self._cmd_sub = link.commands_raw()
        self._peer_pose = link.poses(self.peer)
        self._peer_pose.arrival_hooks.append(self._peer_pose_arrived)
        self._peer_state = link.states(self.peer)
        self._peer_acks = link.acks(self.peer)      # the peer's plan verdicts: a plan is held only when both pass
        self._corr_sub = link.corrections() if self.robot == 2 else None
        self.amend.start(link)
        self._actions = asyncio.Queue()
        workers = [asyncio.create_task(self._action_worker(vehicle), name=f"robot{self.robot}:actions"),
                   asyncio.create_task(self._connect(vehicle, stop), name=f"robot{self.robot}:connect")]
        if self._perception is None and cfg.role == "leader" and cfg.camera.source != "none":
            self._perception = _default_perception(cfg, self)
        if self._perception is not None and hasattr(self._perception, "use_scene"):
            # an injected perception (the real-time simulation's) sees the runner's scene too: the
            # held plan's rope reaches its estimator the way it reaches the field's
            self._perception.use_scene(lambda: self.scene)
        if self._perception is not None:
            self._perception.start()
        # Python's full (gen 2) garbage collection walks every tracked object: with MAVSDK, Zenoh,
        # numpy and a plan loaded it held the GIL 36-47 ms, a setpoint gap PX4 sees (measured in
        # tests/test_runner_e2e_amend.py). What exists now lives for the whole run: collect once,
        # before the first tick, and move it out of the collector's reach (gc.freeze).
        gc.collect()
        gc.freeze()
        period = 1.0 / cfg.setpoint_rate_hz
        self.schedule = sched = DeadlineSchedule(period, loop.time())
        self.started.set()
        try:
            while not stop.is_set():
                delay = sched.deadline - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)       # a plain timer: the cheapest wake-up asyncio has
                    if stop.is_set():
                        break
                woke = loop.time()
                self.jitter.add(woke - sched.deadline)
                await self._tick(vehicle, link)
                self.tick_time.add(loop.time() - woke)
                self.ticks += 1
                sched.advance(loop.time())
            self.stop_cause = self.stop_cause or StopCause.STOP_REQUESTED
        finally:
            await self._end_workers(workers)
            self.amend.close()

    async def _end_workers(self, workers: list[asyncio.Task]) -> None:
        """Cancel the loop's workers and wait for them, bounded: a worker that does not end within
        STOP_WORKERS_TIMEOUT (a cancellation lost in a library) is logged by name, not waited for."""
        for w in workers:
            w.cancel()
        done, pending = await asyncio.wait(workers, timeout=STOP_WORKERS_TIMEOUT)
        for w in done:
            if not w.cancelled() and w.exception() is not None:
                log.error("robot%d: %s ended with %r", self.robot, w.get_name(), w.exception())
        for w in pending:
            log.error("robot%d: %s did not end within %.1f s of its cancellation; stopping without it",
                      self.robot, w.get_name(), STOP_WORKERS_TIMEOUT)

    async def _connect(self, vehicle, stop: asyncio.Event) -> None:
        from mission.vehicle import VehicleError

        try:
            await vehicle.connect(timeout_s=self.connect_timeout)
        except VehicleError as exc:
            log.error("robot%d: %s", self.robot, exc)
            self.stop_cause, self.stop_detail = StopCause.AUTOPILOT, str(exc)
            stop.set()
            return
        self._vehicle_ready = True
        log.info("robot%d: autopilot connected on %s", self.robot, self.cfg.autopilot_url)

    def _observe(self, vehicle, link, now: float, now_mono: float) -> Observation:
        tel = None
        vs = None
        if self._vehicle_ready:
            vs = vehicle.state()
            tf = self.frames.update(vs.ekf_origin)
            tel = telemetry_from_state(vs, tf, now_mono)
        self.last_telemetry, self._last_vs = tel, vs

        peer = None
        p = self._peer_pose.latest
        if p is not None:
            peer = PeerPose(np.asarray(p.position, float), float(p.yaw), float(self._peer_pose.age(now_mono)),
                            p.state or None)
        alive = f"robot{self.peer}" in link.alive

        cmds: list[Command] = []
        if (stalled := self._stall(vehicle, now_mono)) is not None:
            cmds.append(stalled)
        self._tick_counters = {}
        wall = self.wall_clock()
        for data in self._cmd_sub.drain():
            verdict = self._commands.offer(data, wall)
            if verdict.accepted:
                cmds.append(command_from_message(verdict.message))
                self._tick_counters[verdict.message.kind] = verdict.message.counter
            elif verdict.message is not None and verdict.message.kind != "abort" and not verdict.duplicate \
                    and verdict.reason.startswith(("stale", "issued")):
                # authentic, new, but out of its time window: tell the ground at once (replays get no answer)
                self._refused_counter = verdict.message.counter
                self.core.note_refusal(f"{verdict.message.kind} refused: {verdict.reason}")
                self._published_state = None
        st = self._peer_state.latest
        halt = self.peer_watch.observe(None if st is None else (st.state, st.reason),
                                       None if p is None else p.state, self.core.state in COMMANDING)
        if halt is not None:
            cmds.append(halt)

        correction = None
        if self._corr_sub is not None and self._corr_sub.latest is not None:
            correction = Correction(np.asarray(self._corr_sub.latest.dp, float), float(self._corr_sub.age(now_mono)))
        elif self._own_correction is not None:
            dp, t_mono = self._own_correction
            correction = Correction(dp, now_mono - t_mono)

        failures, self._failures = tuple(self._failures), []
        return Observation(telemetry=tel, peer=peer, peer_alive=alive,
                           peer_clock_offset=self.clock_offset.agreed(), correction=correction,
                           peer_refused_skew=self._peer_pose.clock_skew(1.0, now_mono),
                           commands=tuple(cmds), plan=self._plans.plan, failed_actions=failures,
                           peer_plan_votes=self._peer_votes_now(st), fault=self._fault,
                           amendment=self.amend.poll(self.core),
                           peer_plan_digest=st.plan_digest if st is not None else None)

    def _peer_votes_now(self, st) -> dict[str, bool]:
        """The peer's verdicts by digest: its PlanAcks (latest per digest) and the plan its State says
        it holds (an acceptance)."""
        for ack in self._peer_acks.drain():
            self._peer_votes.pop(ack.digest, None)
            self._peer_votes[ack.digest] = bool(ack.accepted)
        while len(self._peer_votes) > MAX_VERDICTS:
            self._peer_votes.pop(next(iter(self._peer_votes)))
        if st is not None and st.plan_digest:
            return {**self._peer_votes, st.plan_digest: True}
        return self._peer_votes

    def _stall(self, vehicle, now_mono: float) -> Optional[Abort]:
        """An Abort naming the stall when the vehicle's setpoint watchdog tripped since the last tick."""
        tripped = getattr(vehicle, "watchdog_tripped_at", None)
        gap = None if self._last_tick_mono is None else now_mono - self._last_tick_mono
        self._last_tick_mono = now_mono
        if tripped is None or tripped == self._watchdog_seen:
            return None
        self._watchdog_seen = tripped
        return Abort(f"control loop stalled {gap if gap is not None else 0.0:.1f} s: the setpoint watchdog "
                     "commanded HOLD", origin="stall")

    def _peer_pose_arrived(self, p: Pose, _wall: float) -> None:
        """Zenoh's thread, at the arrival of an authenticated peer pose: one clock exchange, timed on
        this runner's own clock (`wall_clock`), and the echo our next pose carries."""
        t4 = self.wall_clock()
        self._echo = (p.t, t4)
        self.clock_offset.add(p.t, p.echo_t, p.echo_hold, t4, p.offset)

    def _pose(self, tel, wall: float) -> Pose:
        """This robot's pose, with the echo of the peer's newest pose for the clock exchange."""
        echo_t = echo_hold = None
        if self._echo is not None:
            hold = wall - self._echo[1]
            if 0.0 <= hold <= ECHO_MAX_AGE:
                echo_t, echo_hold = self._echo[0], hold
        return Pose(self.robot, wall, tuple(tel.position), tuple(tel.velocity), float(tel.yaw),
                    self.core.state.value, tel.flight_mode, echo_t=echo_t, echo_hold=echo_hold,
                    offset=self.clock_offset.measured())

    async def _tick(self, vehicle, link) -> Decision:
        wall, now_mono = self.wall_clock(), time.monotonic()
        now = self.mission_clock.now(wall, now_mono)
        obs = self._observe(vehicle, link, now, now_mono)
        tel = obs.telemetry
        if tel is not None and np.all(np.isfinite(tel.position)):
            # first, before deciding: the peer's watchdog and the ground see the pose with the least
            # delay (its state field is the one before this tick; State messages carry changes at once)
            link.publish_pose(self._pose(tel, wall))
            self.counters.poses_sent += 1
        if self._perception is not None:
            self.scene = self._scene(now, obs) or self.scene   # one reference swap, read by the camera thread
        decision = self.core.tick(now, obs)
        if any(ev.kind == "start_accepted" for ev in decision.events):
            self.mission_clock.anchor(now, now_mono)   # plan time on the monotonic clock from here on
            gc.freeze()    # the plan flown (and what came with it) out of the collector's reach too; O(1)
        if any(ev.kind == "state" and ev.data.get("state") == CoreState.TRANSIT.value for ev in decision.events):
            # a run begins (again, after a finished or aborted one): the vehicle's setpoint stream,
            # closed for good when the last run left OFFBOARD, may stream again
            reopen = getattr(vehicle, "reopen_stream", None)
            if reopen is not None and self._vehicle_ready:
                reopen()
        await self._execute(vehicle, decision)
        self._hold_if_released_in_offboard(decision, tel, now_mono)
        self._publish(link, decision, obs.telemetry, now, now_mono)
        if self.cfg.role == "leader":
            self._servo_step(link, obs, now, now_mono)
            self._litter_step(link, now)
        self.log.log_many(now, decision.log)
        if now_mono - self._last_refusals_log >= REFUSALS_PERIOD:
            self._last_refusals_log = now_mono
            if counts := self.refusals.take():
                self.log.log("refusals", now, {"counts": counts})
        return decision

    def _hold_if_released_in_offboard(self, decision: Decision, tel, now_mono: float) -> None:
        """The core aborts with RELEASE when it never saw PX4 in OFFBOARD. If our offboard start
        had succeeded just before (the mode report still on its way), PX4 is in OFFBOARD on a
        setpoint nobody updates: hold it (every second while it stays there). Not after passive:
        the pilot has the vehicle then."""
        if decision.state is CoreState.ABORTED and Action.RELEASE in decision.actions:
            self._released_aborted = True
        if (self._released_aborted and self._offboard_started and decision.state is CoreState.ABORTED
                and self.core.fresh(tel) and tel.flight_mode == "OFFBOARD" and now_mono - self._last_shell_hold >= 1.0):
            self._last_shell_hold = now_mono
            log.warning("robot%d: aborted while PX4 was entering OFFBOARD: HOLD", self.robot)
            self._actions.put_nowait((Action.HOLD, self._basis()))

    def _scene(self, now: float, obs: Observation) -> Optional[Scene]:
        """Robot 1's pose and robot 2's position (world) as this runner knows them now."""
        tel, peer = obs.telemetry, obs.peer
        if tel is None or not np.all(np.isfinite(tel.position)):
            return None
        plan = self.core.plan
        z_att = float(getattr(plan, "attach_offset", DEFAULT_ATTACH_OFFSET)) if plan is not None else DEFAULT_ATTACH_OFFSET
        # the plan is the one source of the rope's constants: the estimator takes its length from here
        rope = float(getattr(plan, "rope_length", math.nan)) if plan is not None else math.nan
        peer_p = None if peer is None else peer.position
        if self.robot == 1:
            return Scene(now, tel.position, float(tel.yaw), peer_p, z_att, rope)
        if peer is None:
            return None
        return Scene(now, peer.position, float(peer.yaw), tel.position, z_att, rope)

    async def _execute(self, vehicle, decision: Decision) -> None:
        if any(ev.kind == "state" and ev.data.get("state") == CoreState.TRANSIT.value for ev in decision.events) \
                and hasattr(vehicle, "reopen_stream"):
            vehicle.reopen_stream()     # a new run's take-over: the last run's closed stream opens again
        sp = decision.setpoint
        tf = self.frames.transform
        if sp is not None and tf is not None and self._vehicle_ready:
            p, v, yaw = setpoint_to_ned(sp, tf)
            acc = None if sp.acceleration is None else tf.world_vec_to_ned(np.asarray(sp.acceleration, float))
            try:
                await bounded(vehicle.set_setpoint(p, v, yaw, acc), SETPOINT_TIMEOUT)
                self.counters.setpoints_sent += 1
            except Exception as exc:  # VehicleError, ValueError, TimeoutError: the tracking rule sees the result
                self.counters.setpoint_errors += 1
                if self.counters.setpoint_errors in (1, 10, 100) or self.counters.setpoint_errors % 1000 == 0:
                    log.warning("robot%d: setpoint not sent (%d so far): %s", self.robot,
                                self.counters.setpoint_errors, str(exc) or type(exc).__name__)
        for action in decision.actions:
            self._actions.put_nowait((action, self._basis()))

    def _basis(self):
        """The CommandBasis of this tick's decisions (None before the vehicle reports)."""
        from mission.vehicle import CommandBasis

        vs = self._last_vs
        return None if vs is None else CommandBasis.of(vs)

    async def _action_worker(self, vehicle) -> None:
        from mission.vehicle import CommandDropped

        while True:
            item = await self._actions.get()
            action, basis = item if isinstance(item, tuple) else (item, None)
            t_start = time.monotonic()
            try:
                await bounded(self._do_action(vehicle, action, basis), ACTION_TIMEOUT)
                log.info("robot%d: action %s done", self.robot, action.value)
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                msg = str(exc) or type(exc).__name__
                if action is Action.START_OFFBOARD and not isinstance(exc, CommandDropped) \
                        and hasattr(vehicle, "status_texts_since"):
                    # the autopilot's own words (the mock: "Offboard unavailable: no offboard signal"),
                    # which may follow its COMMAND_ACK by a few tens of ms
                    texts = vehicle.status_texts_since(t_start - 0.2)
                    deadline = time.monotonic() + STATUS_TEXT_WAIT
                    while not texts and time.monotonic() < deadline:
                        await asyncio.sleep(0.02)
                        texts = vehicle.status_texts_since(t_start - 0.2)
                    if texts:
                        msg = f"{msg} (autopilot: {texts[-1]})"
                log.warning("robot%d: action %s failed: %s", self.robot, action.value, msg)
                self._failures.append(ActionFailure(action.value, msg))
                self.log.log("events", self.wall_clock(), {"kind": "action_failed", "reason": msg,
                                                           "publish": False, "action": action.value})

    async def _do_action(self, vehicle, action: Action, basis=None) -> None:
        if not self._vehicle_ready:
            raise RuntimeError("autopilot not connected")
        kw = {} if basis is None else {"basis": basis}
        if action is Action.START_OFFBOARD:
            if self.core.state not in COMMANDING:
                log.info("robot%d: offboard start skipped: the run is %s", self.robot, self.core.state.value)
                return
            await vehicle.start_offboard(**kw)
            self._offboard_started = True
            if self.core.state is CoreState.ABORTED:
                # the abort came while PX4 was switching: PX4 is now in OFFBOARD on a setpoint nobody
                # updates (the core released a vehicle it never saw in OFFBOARD) -> hold it
                log.warning("robot%d: aborted while offboard was engaging: HOLD", self.robot)
                await vehicle.hold()
        elif action is Action.HOLD:
            await vehicle.hold(**kw)
        elif action is Action.RELEASE:
            # No mode change (that would fight the pilot): the setpoint stream ends, MAVSDK's re-sending too.
            log.warning("robot%d: released the vehicle to the pilot; no more setpoints", self.robot)
            if hasattr(vehicle, "release"):
                await vehicle.release("released to the pilot")
        elif action is Action.ARM:
            await vehicle.arm(**kw)
        elif action is Action.TAKEOFF:
            await vehicle.takeoff(self.cfg.takeoff_altitude, **kw)
        else:  # pragma: no cover - the core has no other actions
            raise ValueError(f"unknown action {action!r}")

    # -- publishing -----------------------------------------------------------------------------
    def _publish(self, link, decision: Decision, tel, now: float, now_mono: float) -> None:
        state = decision.state.value
        publish_now = state != self._published_state
        for ev in decision.events:
            if ev.kind == "refused":
                self._refused_counter = self._tick_counters.get(ev.data.get("command"))
            if ev.publish:
                publish_now = True
            if ev.kind in ("plan_checked", "plan_accepted", "plan_rejected"):
                # the ground's push waits for this: acknowledge only what the core accepted
                held = self._plans.message
                counter = held.counter if held is not None and held.digest == ev.data.get("digest") else None
                ack = self.plan_verdicts.record(ev.kind, ev.data, ev.reason, counter)
                if ack is not None:
                    link.publish_ack(ack)
        for ack in self.amend.acks(decision.events, self.core.staged_amendment, now_mono):
            link.publish_ack(ack)      # the amendment votes the peer's core waits for
        if publish_now or now_mono - self._last_state_pub >= STATE_PERIOD:
            self._publish_state(link, state, tel, now)
            self._last_state_pub = now_mono
        staged = self.core.staged_digest
        if staged is not None and now_mono - self._last_vote_pub >= STATE_PERIOD:
            # our vote again while we wait for the peer's: one lost ack must not leave the robots split
            ack = self.plan_verdicts.answer(staged)
            if ack is not None:
                link.publish_ack(ack)
            self._last_vote_pub = now_mono

    def _publish_state(self, link, state: str, tel, now: float) -> None:
        status = self.core.status()      # state, reason, plan digest and t0: the core's alone
        link.publish_state(State(
            robot=self.robot, t=now, state=state, reason=status["reason"][:500],
            plan_digest=status["plan_digest"], gps_fix=gps_fix_name(tel.gps_fix_type) if tel else "",
            battery_percent=(None if tel is None or tel.battery_percent is None
                             else min(max(tel.battery_percent, 0.0), 100.0)),
            flight_mode=tel.flight_mode if tel else "", armed=bool(tel.armed) if tel else False,
            t0=status["t0"], refused=self._refused_counter))
        self._published_state = state

    # -- servo (robot 1) ------------------------------------------------------------------------
    def _servo_step(self, link, obs: Observation, now: float, now_mono: float) -> None:
        """Robot 1, once per new estimate: log it, run the leader's servo step (mission.leader: the same
        decision as in the fast simulation); Δp1 for the core, Δp2 to robot 2."""
        if self._perception is None or self.leader is None:
            return
        estimate = self._perception.latest()
        if not self.leader.is_new(estimate):
            return                        # the servo runs at the estimate rate
        rec = {"t": estimate.t, "a": estimate.a, "b": estimate.b, "c": estimate.c, "psi": estimate.psi,
               "roll": estimate.roll, "ok": estimate.ok, "endpoints_only": estimate.endpoints_only,
               "low_quality": bool(getattr(estimate, "low_quality", False)),
               "n_points": estimate.n_points, "ms": estimate.ms, "reason": estimate.reason or ""}
        self.log.log("estimate", now, rec)
        core = self.core
        step = self.leader.step(now, estimate, core.state, core.t0, core.plan, obs.peer_alive,
                                obs.peer.age if obs.peer is not None else None)
        if step is None:
            return
        out = step.out
        self._own_correction = (step.correction_of(self.robot), now_mono)
        if self._corr_limiter.ready(now_mono):
            dp_peer = step.correction_of(self.peer)
            link.publish_correction(CorrectionMessage(now, self._corr_seq, tuple(float(x) for x in dp_peer),
                                                      out.frozen))
            self._corr_seq += 1
            self.counters.corrections_sent += 1
        self.log.log("servo", now, {"e": out.error, "v_rel": out.v_rel, "dp1": out.dp1, "dp2": out.dp2,
                                    "frozen": out.frozen, "reason": out.reason or "", "saturated": out.saturated,
                                    "s_ref": step.s_ref, "plan_time": step.plan_time})

    def _litter_step(self, link, now: float) -> None:
        """Robot 1: the camera's litter detections -> the tracks, on the link and in the flight log
        (mission.runner_perception.LitterTracking). A failure here is logged and never stops the loop."""
        if self._perception is None or self.litter is None:
            return
        try:
            self.litter.step(now, self._perception, self.core.plan, self.core.t0, link.publish_litter_tracks,
                             self.log.log)
        except Exception:
            self.counters.litter_errors += 1
            if self.counters.litter_errors in (1, 10, 100):
                log.exception("robot%d: litter tracking failed (%d so far)", self.robot, self.counters.litter_errors)

    # -- stopping -------------------------------------------------------------------------------
    async def _clean_stop(self, vehicle, link) -> None:
        """One last tick with a local abort (the peer is told), then HOLD whenever PX4 still reports
        OFFBOARD: whoever put it there, nothing will stream setpoints once this process is gone. The
        HOLD does not depend on the tick: when the core itself fails (a bug), the abort is published
        as this robot's state directly and the vehicle is held all the same."""
        core = self.core
        why = f"runner stopped ({self.stop_cause.text(self.stop_detail) or 'stop'})"
        vs = tel = None
        now, now_mono = self.wall_clock(), time.monotonic()
        try:
            vs = vehicle.state() if self._vehicle_ready else None
            tel = telemetry_from_state(vs, self.frames.update(vs.ekf_origin), now_mono) if vs is not None else None
            if core.state in COMMANDING:
                decision = core.tick(now, Observation(telemetry=tel, commands=(Abort(why, "local"),),
                                                      plan=self._plans.plan if self._plans is not None else None))
                self.log.log_many(now, decision.log)
                if link.session is not None:
                    self._publish(link, decision, tel, now, now_mono)
            elif link.session is not None:
                self._publish_state(link, core.state.value, tel, now)
        except Exception:
            log.exception("robot%d: the last tick of the clean stop failed; publishing the abort and holding",
                          self.robot)
            core.last_reason = why
            try:
                if link.session is not None:
                    self._publish_state(link, CoreState.ABORTED.value, tel, now)
            except Exception:
                log.exception("robot%d: could not publish the abort", self.robot)
        if vs is not None and vs.flight_mode == "OFFBOARD":
            from mission.vehicle import CommandBasis
            try:
                # on this telemetry only: dropped if it is stale (a dead link) or PX4 left OFFBOARD
                await bounded(vehicle.hold(basis=CommandBasis.of(vs)), STOP_HOLD_TIMEOUT)
                log.info("robot%d: stopped: vehicle in HOLD", self.robot)
            except Exception as exc:  # TimeoutError: the autopilot is gone or does not answer
                log.error("robot%d: HOLD on stop failed (%s); PX4's offboard-loss failsafe takes over",
                          self.robot, str(exc) or type(exc).__name__)


class _OpenedLink:
    """`async with` around a Link that is already open (opened with retries by `_open_link`)."""

    def __init__(self, link):
        self.link = link

    async def __aenter__(self):
        return self.link

    async def __aexit__(self, *exc):
        await self.link.__aexit__(*exc)


async def _open_link(cfg: RobotConfig, robot: int, attempts: int = 8, wait: float = 0.5, *,
                     key: Optional[bytes] = None, refusals: Optional[Refusals] = None,
                     clock: Callable[[], float] = time.time) -> _OpenedLink:
    """Open this robot's Zenoh session; retried while the listen port is still held (a runner
    restarted at once after a stop or crash finds its port busy for a moment)."""
    from mission.link.session import Link, LinkError

    for i in range(attempts):
        link = Link(cfg.link, node=f"robot{robot}", key=key, refusals=refusals, clock=clock)
        try:
            await link.__aenter__()
            return _OpenedLink(link)
        except LinkError as exc:
            if "in use" not in str(exc) or i == attempts - 1:
                raise
            log.warning("robot%d: %s; retrying in %.1f s", robot, exc, wait)
            await asyncio.sleep(wait)
    raise AssertionError("unreachable")


#: The setpoint watchdog trips after this many setpoint periods without a new setpoint (at least
#: SETPOINT_WATCHDOG_MIN_S). MAVSDK re-sends the last setpoint from its own thread, so PX4's offboard
#: loss failsafe never sees a hung runner: this watchdog thread commands HOLD instead (only while the
#: vehicle is in OFFBOARD, so it never overrides a pilot).
SETPOINT_WATCHDOG_PERIODS = 25
SETPOINT_WATCHDOG_MIN_S = 0.5


def leader_step(cfg: RobotConfig) -> LeaderStep:
    """Robot 1's servo step (mission.leader) with the config's gains and its peer freeze limit."""
    from mission.servo import ShapeServo

    servo = ShapeServo(cfg.servo, cfg.perception.rope_length) if cfg.servo.enabled else None
    return LeaderStep(servo, cfg.limits.peer_freeze_after)


def setpoint_watchdog_s(cfg: RobotConfig) -> float:
    return max(SETPOINT_WATCHDOG_MIN_S, SETPOINT_WATCHDOG_PERIODS / cfg.setpoint_rate_hz)


def _default_vehicle(cfg: RobotConfig):
    from mission.vehicle import Vehicle

    return Vehicle(cfg.autopilot_url, setpoint_watchdog_s=setpoint_watchdog_s(cfg))


def _default_perception(cfg: RobotConfig, runner: "Runner"):
    from mission.runner_perception import perception_for_config

    return perception_for_config(cfg, runner)


__all__ = ["Runner", "RunSummary", "CORRECTION_INTERVAL"]
