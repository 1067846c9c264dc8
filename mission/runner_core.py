"""The pure core of one robot's mission runner: `RunnerCore.tick(now, observation) -> Decision`.

No I/O, no clock, no asyncio: `now` (s, shared wall clock) and everything observed come in as
arguments, the decision goes out as data. The async shell (mission/runner.py) calls `tick` at the
setpoint rate, then, in this order: sends `decision.setpoint` (world frame → the vehicle's NED via
its EKF origin) if not None, runs `decision.actions` in order, publishes the events with
``publish=True`` on the link, and writes `decision.log` to the flight log. The in-process fast
simulation drives the same core with simulated dynamics.

Frames: world W (x north, y west, z up; yaw ψ from north, CCW about up), metres, radians.

States (string values are what is published and logged)::

    waiting_autopilot ──(connected, telemetry flowing, EKF origin known, GPS fix >= gps_fix_min)──▶
    waiting_plan ──(plan accepted: the plan rules passed here and by the peer)──▶
    waiting_takeoff ──(prepare, pilot has taken off, checks pass)──▶
    transit ──(warm-up: stream the current pose for `offboard_warmup` s, then start_offboard, retried
               every `offboard_retry` s while PX4 refuses, up to `offboard_timeout`; once PX4 reports
               OFFBOARD: the jerk-limited straight line to the start pose, yaw slewed)──▶
    ready ──(start(t0) accepted; at now >= t0)──▶ executing ──(t - t0 >= plan duration)──▶ finished

    finished holds the last planned pose (plus the last correction) in offboard until the pilots
    take over to land. From any state: abort → aborted (action hold if we were commanding);
    pilot mode switch or disarm while commanding → passive: no setpoint ever again in this run, no
    mode change by us (never fight the pilot), an abort is published so the peer holds.
    A finished run stays finished when something ends its hover afterwards (a stop, an abort, a limit:
    PX4 HOLD, an event "hold" says why). After finished or aborted, a new plan (held once both robots
    passed it; a hovering finished robot is put in HOLD first) and a new prepare start another run
    without restarting; the peer must leave its finished/aborted state within peer_join_timeout.
    passive is final: restart `mission run`.

Plans: a new plan is checked whole (mission/plan_rules.py) and *staged*; it is held only once the
peer's verdict on it (`Observation.peer_plan_votes`) is an acceptance, and dropped when the peer
refused it, so both robots switch or neither does. Last, every setpoint passes the setpoint guard
(mission/setpoints.py `SetpointGuard`) or the run aborts.

Amendments in flight (planner/replan.py, mission/amendments.py): while executing, an amendment the
shell's worker composed and checked with every plan rule (`Observation.amendment`) gets this robot's
vote (its verdict by the amendment's digest, published like a plan's) when it passed, amends the
plan flown and came in before its vote deadline, switch time - `limits.amend_vote_margin`. It is
committed once the peer's acceptance is in before that deadline and flown from its switch time on
(same t0: the amended plan equals the flown one before the switch, continuous in position, velocity
and acceleration at it). It is dropped, and this robot's vote withdrawn, when the peer refuses or
withdraws it before the switch or its vote is not in by the deadline: the current plan keeps
flying. The start's commitment covers what no deadline can (votes lost both ways after one got
through): once this run voted for an amendment, a peer whose State names another plan than ours for
longer than `limits.start_commit_s` is an abort, so a robot never flies an amendment alone.

PX4's offboard entry (issue 13): "PX4 enables offboard control only after receiving the signal for
more than a second" (docs.px4.io v1.16, flight_modes/offboard), so OFFBOARD is requested only after
the warm-up, and a refusal (TEMPORARILY_REJECTED while the signal is young) is retried within the
offboard timeout; the abort that ends it names the autopilot's last reason.

Commands on fresh telemetry only (issue 13): HOLD is decided only while the telemetry is fresh
(`command_max_age`) and shows OFFBOARD under our control; with stale telemetry (a dead link) nothing is
decided, so no HOLD queues up behind the link, and when fresh telemetry returns showing another mode
(PX4's failsafe or the pilot took over) none is sent at all. The shell drops a decided command whose
basis has gone stale before MAVSDK sends it (mission.vehicle.CommandBasis).

Leaving OFFBOARD is named by what the telemetry can tell: a recent PX4 STATUSTEXT naming a failsafe
(`Telemetry.failsafe`) -> "PX4 failsafe: ..."; otherwise "left OFFBOARD for MODE (pilot or failsafe)".
PX4's default offboard-loss action is Position mode (COM_OBL_RC_ACT = 0), indistinguishable from a
pilot's switch to Position mode by the mode alone.

Auto take-off (`auto_takeoff`, simulation only): in waiting_takeoff the core asks for arm + takeoff
(repeated every `takeoff_retry` s while not in the air); otherwise it never arms or takes off.

Corrections (executing only) go through `mission.setpoints.CorrectionFilter`: clamped in size and
rate, stale ones decay to zero at the rate limit, frozen (held) while the peer is silent. In
finished the last applied correction is held. Transit and ready fly the plan's start pose without
corrections.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Optional

import numpy as np

from mission.observation import (OFFBOARD, Abort, Observation, Prepare, Start, Telemetry, Trajectory)
from mission.plan_rules import PlanArrays
from mission.safety import Response, SafetyLimits, SafetySupervisor, clock_violation
from mission.setpoints import CorrectionFilter, Setpoint, SetpointGuard, TransitProfile, transit_min_distance
from planner.declare import setting
from planner.frames import wrap_angle


class State(str, enum.Enum):
    WAITING_AUTOPILOT = "waiting_autopilot"
    WAITING_PLAN = "waiting_plan"
    WAITING_TAKEOFF = "waiting_takeoff"
    TRANSIT = "transit"
    READY = "ready"
    EXECUTING = "executing"
    FINISHED = "finished"
    ABORTED = "aborted"
    PASSIVE = "passive"


#: States in which the runner streams setpoints in offboard (the pilot has handed over).
COMMANDING = frozenset({State.TRANSIT, State.READY, State.EXECUTING, State.FINISHED})
#: States in which the runner takes a new plan (once its autopilot is ready); in the others it is not read.
#: After a run (finished or aborted) a new plan and a new prepare start another run without a restart.
PLAN_STATES = frozenset({State.WAITING_AUTOPILOT, State.WAITING_PLAN, State.WAITING_TAKEOFF,
                         State.FINISHED, State.ABORTED})
#: States between runs: a prepare here starts a new run of the plan held.
AFTER_RUN = frozenset({State.FINISHED, State.ABORTED})
#: Verdicts a core remembers (its own and the peer's are looked up by digest): a handful per flight.
MAX_VERDICTS = 64


class Action(str, enum.Enum):
    START_OFFBOARD = "start_offboard"   # shell: the setpoint of this decision is sent first, then offboard start
    HOLD = "hold"                       # shell: stop the setpoint stream, then action.hold() (PX4 HOLD)
    RELEASE = "release"                 # shell: stop sending setpoints, do NOT change mode (no offboard.stop():
                                        #        it switches to HOLD, which would fight the pilot)
    ARM = "arm"                         # auto_takeoff only
    TAKEOFF = "takeoff"                 # auto_takeoff only, to the configured takeoff altitude


@dataclass(frozen=True)
class Event:
    """Something to tell the others (``publish``) and to log.

    kind: "state" (data: previous, state), "abort" (reason, origin), "refused" (command, reasons),
    "plan_accepted" / "plan_rejected" (digest, reasons), "start_accepted" (t0), "info".
    """

    kind: str
    reason: str = ""
    publish: bool = True
    data: dict = field(default_factory=dict)

    def to_record(self) -> dict:
        return {"kind": self.kind, "reason": self.reason, "publish": self.publish, **self.data}


@dataclass(frozen=True)
class Decision:
    state: State
    setpoint: Optional[Setpoint]                 # None: do not command (waiting, aborted, passive)
    actions: tuple[Action, ...] = ()
    events: tuple[Event, ...] = ()
    log: tuple[tuple[str, dict], ...] = ()       # (topic, record) for the flight log, time = now


@dataclass(frozen=True)
class TransitSettings:
    """The flight to the start pose (robot config, section `transit`)."""

    speed: float = setting(0.5, "cruise speed to the start pose", unit="m/s", min=0.0, min_exclusive=True, max=5.0)
    accel: float = setting(0.5, "acceleration of the transit profile", unit="m/s²", min=0.0, min_exclusive=True,
                           max=5.0)
    yaw_rate: float = setting(math.radians(30), "yaw rate of the transit", unit="deg/s", key="yaw_rate_deg",
                              deg=True, min=0.0, min_exclusive=True, max=180.0)
    arrive_radius: float = setting(0.3, "position within this of the start pose = arrived", unit="m", min=0.0,
                                   min_exclusive=True, max=5.0)
    arrive_yaw: float = setting(math.radians(10), "yaw within this of the start yaw = arrived", unit="deg",
                                key="arrive_yaw_deg", deg=True, min=0.0, min_exclusive=True, max=180.0)
    timeout_margin: float = setting(15.0, "beyond the profile's duration before aborting", unit="s", min=0.0,
                                    max=600.0)
    offboard_timeout: float = setting(3.0, "for PX4 to report OFFBOARD after the first start_offboard", unit="s",
                                      min=0.1, max=30.0)
    # PX4 enables offboard only after more than a second of setpoints (docs v1.16)
    offboard_warmup: float = setting(1.2, "setpoint stream before OFFBOARD is asked for (PX4: > 1 s)", unit="s",
                                     min=1.0, min_exclusive=True, max=10.0)
    offboard_retry: float = setting(0.5, "between offboard requests PX4 refused", unit="s", min=0.1, max=5.0)
    start_skew: float = setting(1.5, "the two transits are checked for start delays up to this", unit="s",
                                min=0.0, max=10.0)
    ready_timeout: float = setting(120.0, "in ready without an accepted start before holding (abort)", unit="s",
                                   min=1.0, max=3600.0)
    peer_join_timeout: float = setting(3.0, "into a new run's transit by which the peer must have left its halted "
                                            "state (aborted / finished / passive), else abort", unit="s",
                                       min=0.1, max=60.0)


@dataclass(frozen=True)
class CorrectionLimits:
    """Bounds on the servo's corrections as a robot applies them (robot config, `limits.correction`)."""

    max_norm: float = setting(0.5, "largest correction applied", unit="m", key="max", min=0.0, max=3.0)
    rate_max: float = setting(0.3, "fastest change of the applied correction", unit="m/s", min=0.0, max=3.0)
    stale_after: float = setting(0.5, "older corrections decay to zero", unit="s", min=0.0, min_exclusive=True,
                                 max=10.0)


@dataclass(frozen=True)
class CoreSettings:
    robot: int                          # 1 or 2
    limits: SafetyLimits
    transit: TransitSettings = TransitSettings()
    corrections: CorrectionLimits = CorrectionLimits()
    auto_takeoff: bool = False
    takeoff_retry: float = 5.0          # s between repeated arm/takeoff requests (auto_takeoff)
    hold_retry: float = 1.0             # s between repeated hold requests while still in OFFBOARD
    command_max_age: float = 0.5        # s: mode commands are decided only on telemetry this fresh
    #: the rope constants this robot's config states ({"rope_length": 2.8}); a plan must agree
    rope_constants: Mapping[str, float] = field(default_factory=dict)


def plan_trajectory(plan: Any, robot: int) -> Trajectory:
    """Robot `robot`'s trajectory of a `planner.plan.Plan` (`plan.robot(i)`), or `plan.robot1/2`."""
    if callable(getattr(plan, "robot", None)):
        return plan.robot(robot)
    return getattr(plan, f"robot{robot}")


def _vec(v) -> list[float]:
    return [float(x) for x in v]


class RunnerCore:
    """One robot's mission state machine. Call `tick` at the setpoint rate with increasing `now`."""

    def __init__(self, settings: CoreSettings,
                 trajectory_of: Callable[[Any, int], Trajectory] = plan_trajectory):
        if settings.robot not in (1, 2):
            raise ValueError(f"robot must be 1 or 2, got {settings.robot!r}")
        self.settings = settings
        self.robot = settings.robot
        self.peer_robot = 3 - settings.robot
        self.trajectory_of = trajectory_of
        self.supervisor = SafetySupervisor(settings.limits)
        c = settings.corrections
        self.corrections = CorrectionFilter(c.max_norm, c.rate_max, c.stale_after)
        self.state = State.WAITING_AUTOPILOT
        self.plan: Any = None
        self.plan_digest: Optional[str] = None
        self._seen_digests: set[str] = set()
        self._last_plan_object: Any = None
        #: a plan this core has checked and passed, waiting for the peer's verdict:
        #: (plan, digest, own trajectory, peer trajectory)
        self._staged: Optional[tuple] = None
        self._verdicts: dict[str, bool] = {}      # own verdicts by digest (True: passed)
        self._run_over = False                    # finished, then held: no more setpoints this run
        self._ready_since: Optional[float] = None
        self._new_run_since: Optional[float] = None   # transit of a run started after another one
        lim = settings.limits
        self.guard = SetpointGuard(lim.plan.max_speed + settings.corrections.rate_max, lim.setpoint_tolerance,
                                   lim.takeover_distance)
        self.last_reason = ""
        self.t0: Optional[float] = None
        self._last_now: Optional[float] = None
        self._transit: Optional[TransitProfile] = None
        self._transit_started: Optional[float] = None   # when PX4 was seen in OFFBOARD (transit's τ = 0)
        self._warmup_until = 0.0
        self._offboard_requested: Optional[float] = None  # first start_offboard of this transit
        self._offboard_last_request = -math.inf
        self._offboard_refusal = ""                       # the autopilot's last reason for refusing
        self._offboard_retry_due = True                   # no request in flight (none yet, or refused)
        self._mode_at_request: Optional[str] = None
        self._offboard_confirmed = False
        self._hold_requested: Optional[float] = None    # last HOLD decided (-inf: one is due)
        self._hold_confirmed = False
        self._tel: Optional[Telemetry] = None             # this tick's telemetry
        self._takeoff_requested: Optional[float] = None
        self._run_count = 0                       # prepares accepted in this runner's life
        self._fault_seen: Optional[str] = None    # the shell's standing fault already acted on
        self._last_setpoint: Optional[Setpoint] = None
        self._peer_committed = False           # the peer was seen executing after our t0
        # amendments in flight (mission/amendments.py): the one passed and waiting for the peer's vote,
        # whether both votes were in before its deadline, digests seen, and the both-fly-one-plan watch
        self._amend: Optional[Any] = None
        self._amend_committed = False
        self._amend_seen: set[str] = set()
        self._amend_voted = False              # this run voted for an amendment: watch the peer's plan
        self._plan_mismatch_since: Optional[float] = None
        # per-tick outputs
        self._actions: list[Action] = []
        self._events: list[Event] = []

    # ------------------------------------------------------------------------------------------
    def tick(self, now: float, obs: Observation) -> Decision:
        self._actions, self._events = [], []
        self._tel = obs.telemetry
        dt = 0.0 if self._last_now is None else max(now - self._last_now, 0.0)
        self._last_now = now
        setpoint = self._step(now, dt, obs)
        self._last_setpoint = setpoint if setpoint is not None else self._last_setpoint
        for ev in self._events:
            if ev.kind in ("state", "abort", "refused", "plan_rejected", "plan_dropped", "hold",
                           "amendment_rejected", "amendment_dropped") and ev.reason:
                self.last_reason = ev.reason
        return Decision(self.state, setpoint, tuple(self._actions), tuple(self._events),
                        self._log_records(now, obs, setpoint))

    @property
    def staged_digest(self) -> Optional[str]:
        """The plan checked and passed by this core, waiting for the peer's verdict (None: none)."""
        return self._staged[1] if self._staged is not None else None

    @property
    def staged_amendment(self) -> Optional[str]:
        """The digest of the amendment this core voted for and waits to switch to (None: none)."""
        return self._amend.digest if self._amend is not None else None

    def plan_votes(self) -> dict[str, bool]:
        """This core's verdicts by digest, as the peer's core takes them (`Observation.peer_plan_votes`):
        True for a plan it passed (staged or held), False for one it refused."""
        out = dict(self._verdicts)
        if self.plan_digest is not None:
            out[self.plan_digest] = True
        return out

    def note_refusal(self, reason: str) -> None:
        """A command the shell's link checks refused before it reached the core (authentic but out
        of its time window): its reason is published next, as the core's own refusals are."""
        self.last_reason = reason

    def status(self) -> dict:
        """What the shell publishes as the robot's State message (on every change and at >= 1 Hz):
        state value, the reason of the last state change / abort / refusal, plan digest, t0."""
        return {"state": self.state.value, "reason": self.last_reason, "plan_digest": self.plan_digest,
                "t0": self.t0}

    # -- transitions ---------------------------------------------------------------------------
    def _set_state(self, new: State, reason: str = "") -> None:
        if new is self.state:
            return
        old, self.state = self.state, new
        if new in COMMANDING and old not in COMMANDING or new not in COMMANDING:
            self.supervisor.reset()
        if new not in COMMANDING:
            self.guard.reset()
        self._events.append(Event("state", reason, True, {"previous": old.value, "state": new.value}))

    def _abort(self, now: float, reason: str, origin: str = "local") -> None:
        if self.state is State.FINISHED:
            self._hold_finished(now, reason, origin)
            return
        was_commanding = self.state in COMMANDING
        self._events.append(Event("abort", reason, origin == "local", {"origin": origin, "robot": self.robot,
                                                                       "state": self.state.value}))
        self._set_state(State.ABORTED, reason)
        self._request_hold(now, was_commanding)

    def _request_hold(self, now: float, was_commanding: bool) -> None:
        if was_commanding and self._offboard_confirmed:
            # We hold the vehicle: PX4 HOLD, decided only on fresh telemetry that shows OFFBOARD, and
            # repeated until PX4 leaves OFFBOARD (_keep_holding).
            self._hold_requested, self._hold_confirmed = -math.inf, False
            self._keep_holding(now, self._tel)
            if Action.HOLD not in self._actions:
                # stale telemetry (a dead link): no mode command, but stop the setpoint stream so
                # that PX4's own offboard-loss failsafe takes over if it is still in OFFBOARD
                self._actions.append(Action.RELEASE)
        else:
            # We never had control (offboard not engaged): the pilot has it, so no mode change.
            if was_commanding:
                self._actions.append(Action.RELEASE)
            self._hold_requested, self._hold_confirmed = None, True

    def _hold_finished(self, now: float, reason: str, origin: str) -> None:
        """The run finished; now something (a stop, an abort, a limit) ends the hover on the last
        pose: PX4 HOLD as for an abort, but the run stays what it was, finished."""
        if self._run_over:
            return
        self._run_over = True
        self.guard.reset()
        self._events.append(Event("hold", f"finished run held: {reason}", origin == "local",
                                  {"origin": origin, "robot": self.robot, "state": self.state.value}))
        self._request_hold(now, True)

    def _abort_stalled(self, now: float, reason: str, tel: Optional[Telemetry]) -> None:
        """Abort after the setpoint watchdog ended offboard. PX4 is in HOLD by our watchdog's doing; a
        vehicle in any other mode than HOLD or OFFBOARD is the pilot's, and we do not touch it."""
        mode = tel.flight_mode if tel is not None else None
        if mode not in (None, OFFBOARD, "HOLD") or (tel is not None and not tel.armed):
            self._go_passive(f"pilot switched to {mode} after the control loop stalled ({reason})")
            return
        self._abort(now, reason, "local")

    def _go_passive(self, reason: str) -> None:
        self._actions.append(Action.RELEASE)
        # The rope ties the robots together: the peer must stop following the plan too.
        self._events.append(Event("abort", f"robot {self.robot} passive: {reason}", True,
                                  {"origin": "local", "robot": self.robot, "state": self.state.value}))
        self._set_state(State.PASSIVE, reason)

    def _refuse(self, command: str, reasons: list[str]) -> None:
        self._events.append(Event("refused", f"{command} refused: " + "; ".join(reasons), True,
                                  {"command": command, "reasons": list(reasons), "state": self.state.value}))

    # -- one tick ------------------------------------------------------------------------------
    def _commanding(self) -> bool:
        """We stream setpoints and PX4 follows them (transit, ready, executing, finished not yet held)."""
        return self.state in COMMANDING and not (self.state is State.FINISHED and self._run_over)

    def _step(self, now: float, dt: float, obs: Observation) -> Optional[Setpoint]:
        tel = obs.telemetry
        if self.state is State.PASSIVE:
            return None

        # 0. Our own loop stalled and the vehicle's setpoint watchdog put PX4 in HOLD: that mode change
        #    is ours, not the pilot's (issue 11) -- abort naming the stall before the pilot rule reads it.
        for cmd in obs.commands:
            if isinstance(cmd, Abort) and cmd.origin == "stall" and self._commanding():
                self._abort_stalled(now, cmd.reason, tel)
                return None

        # 1. The pilot has the last word: a mode switch or disarm while we command → passive.
        if self._commanding() and tel is not None and (why := self._pilot_took_over(now, tel)):
            self._go_passive(why)
            return None

        # 2. Aborts from anyone, then failed actions reported by the shell.
        for cmd in obs.commands:
            if isinstance(cmd, Abort) and self.state is not State.ABORTED:
                self._abort(now, cmd.reason, cmd.origin)
        for failure in obs.failed_actions:
            self._on_action_failure(now, failure.action, failure.message)
        if obs.fault is not None and obs.fault != self._fault_seen:
            self._fault_seen = obs.fault
            if self.state is not State.ABORTED:
                self._abort(now, obs.fault)

        if obs.amendment is not None and obs.amendment.digest not in self._amend_seen:
            self._consider_amendment(now, obs.amendment)

        if self.state is State.ABORTED or (self.state is State.FINISHED and self._run_over):
            self._keep_holding(now, tel)
            return self._between_runs(now, obs)

        # 3. State logic (including commands prepare / start).
        setpoint = self._advance(now, dt, obs)

        # 4. Safety while commanding (the new setpoint is checked before it is sent).
        if self._commanding() and self.state is not State.ABORTED:
            violations = self.supervisor.check(now, obs, None if setpoint is None else setpoint.position)
            aborts = [v for v in violations if v.response is Response.ABORT]
            if aborts:
                self._abort(now, "; ".join(f"{v.rule}: {v.reason}" for v in aborts))
                return None
        if not self._commanding():
            return None
        # 5. The last line of defence: no setpoint further than the vehicle can fly in one period.
        if setpoint is not None and tel is not None and (why := self.guard.check(now, setpoint.position,
                                                                                  tel.position)):
            self._abort(now, f"setpoint guard: {why}")
            return None
        return setpoint

    def _pilot_took_over(self, now: float, tel: Telemetry) -> Optional[str]:
        if not tel.armed:
            return "vehicle disarmed"
        if tel.flight_mode == OFFBOARD:
            self._offboard_confirmed = True
            return None
        if self._offboard_confirmed:
            if tel.failsafe:
                return f"PX4 failsafe ({tel.failsafe}): now {tel.flight_mode}"
            return f"left OFFBOARD for {tel.flight_mode} (pilot or failsafe)"
        if self._mode_at_request is not None and tel.flight_mode != self._mode_at_request:
            return f"pilot switched to {tel.flight_mode} while offboard was engaging"
        return None

    def _on_action_failure(self, now: float, action: str, message: str) -> None:
        if action == Action.START_OFFBOARD.value and self.state is State.TRANSIT and not self._offboard_confirmed:
            # PX4 refuses while its offboard signal is young (TEMPORARILY_REJECTED): retried by the
            # transit step until offboard_timeout; the last reason goes into the abort
            self._offboard_refusal, self._offboard_retry_due = message, True
            self._events.append(Event("info", f"offboard start refused: {message}", False, {"action": action}))
        elif action == Action.START_OFFBOARD.value and self.state in COMMANDING:
            self._offboard_confirmed = False
            self._abort(now, f"offboard start failed: {message}")
        else:
            self._events.append(Event("info", f"action {action} failed: {message}", True, {"action": action}))

    def fresh(self, tel: Optional[Telemetry]) -> bool:
        """Telemetry a mode command may be decided on: connected, position no older than command_max_age,
        and the flight mode heard again since any gap in the telemetry (a heartbeat after a link loss)."""
        return tel is not None and tel.connected and tel.mode_fresh and tel.age <= self.settings.command_max_age

    def _keep_holding(self, now: float, tel: Optional[Telemetry]) -> None:
        """After an abort: HOLD while fresh telemetry shows PX4 still in OFFBOARD (repeated every
        hold_retry s); nothing while the telemetry is stale; done once fresh telemetry shows another mode."""
        if self._hold_confirmed or self._hold_requested is None or not self.fresh(tel):
            return
        if tel.flight_mode != OFFBOARD:
            self._hold_confirmed = True
        elif now - self._hold_requested >= self.settings.hold_retry:
            self._actions.append(Action.HOLD)
            self._hold_requested = now

    def _autopilot_ready(self, tel: Optional[Telemetry]) -> Optional[str]:
        """Why the autopilot is not ready yet (None = ready)."""
        lim = self.settings.limits
        if tel is None or not tel.connected:
            return "autopilot not connected"
        if tel.age > lim.telemetry_timeout:
            return f"no telemetry for {tel.age:.1f} s"
        if not tel.ekf_origin_known:
            return "EKF origin not known"
        if tel.gps_fix_type < lim.gps_fix_min:
            return "GPS fix below limits.gps_fix_min"
        return None

    def _advance(self, now: float, dt: float, obs: Observation) -> Optional[Setpoint]:
        tel = obs.telemetry
        st = self.state
        if st in PLAN_STATES and st not in AFTER_RUN:
            for cmd in obs.commands:
                if isinstance(cmd, Start):
                    self._refuse("start", [f"state is {self.state.value}, not ready"])
                elif isinstance(cmd, Prepare) and self.state is not State.WAITING_TAKEOFF:
                    self._refuse("prepare", [f"state is {self.state.value}"])
            not_ready = self._autopilot_ready(tel)
            if not_ready:
                if any(isinstance(c, Prepare) for c in obs.commands) and self.state is State.WAITING_TAKEOFF:
                    self._refuse("prepare", [not_ready])
                self._set_state(State.WAITING_AUTOPILOT, not_ready)
                return None
            if st is State.WAITING_AUTOPILOT:
                self._set_state(State.WAITING_PLAN if self.plan is None else State.WAITING_TAKEOFF,
                                "autopilot ready")
            self._consider_plan(obs.plan)
            self._resolve_staged(obs)
            if self.state is State.WAITING_TAKEOFF:
                # A prepare is only taken in a tick that began in waiting_takeoff (else it was refused above).
                return self._waiting_takeoff(now, obs, handle_prepare=st is State.WAITING_TAKEOFF)
            return None

        if tel is None:
            self._abort(now, "autopilot: no telemetry")
            return None
        if st is State.FINISHED:
            return self._between_runs(now, obs)
        for cmd in obs.commands:
            if isinstance(cmd, Start) and st is not State.READY:
                self._refuse("start", [f"state is {st.value}, not ready"])
            elif isinstance(cmd, Prepare):
                self._events.append(Event("info", f"prepare ignored: already {st.value}", True))

        if st is State.TRANSIT:
            return self._transit_step(now, tel, obs)
        if st is State.READY:
            return self._ready_step(now, dt, obs)
        if st is State.EXECUTING:
            return self._execute(now, dt, obs)
        return None

    def _finished_setpoint(self) -> Setpoint:
        p, _, yaw = self._own.sample(self.plan.duration)
        return Setpoint(np.asarray(p, float) + self.corrections.applied, np.zeros(3), float(yaw))

    def _between_runs(self, now: float, obs: Observation) -> Optional[Setpoint]:
        """Finished (still hovering on the last pose, or held) or aborted: a new plan can be pushed
        and a prepare starts a new run. A new plan ends the hover (PX4 HOLD) before it is held."""
        streaming = self.state is State.FINISHED and not self._run_over
        tel = obs.telemetry
        ready = self._autopilot_ready(tel) is None
        if ready:
            self._consider_plan(obs.plan)
            if self._resolve_staged(obs):
                if streaming:
                    self._hold_finished(now, "a new plan was accepted", "local")
                self._set_state(State.WAITING_TAKEOFF, "plan accepted")
                return None
        for cmd in obs.commands:
            if isinstance(cmd, Start):
                self._refuse("start", [f"state is {self.state.value}, not ready (prepare a new run first)"])
            elif isinstance(cmd, Prepare):
                why = self._autopilot_ready(tel)
                if why is None and not self._hold_confirmed and not streaming:
                    why = "the vehicle is still switching to HOLD"
                if why is not None:
                    self._refuse("prepare", [why])
                    continue
                sp = self._prepare(now, obs, cmd, new_run=True)
                if sp is not None:
                    return sp
        return self._finished_setpoint() if streaming else None

    # -- plan ----------------------------------------------------------------------------------
    def _verdict(self, digest: str, passed: bool) -> None:
        self._verdicts.pop(digest, None)
        self._verdicts[digest] = passed
        while len(self._verdicts) > MAX_VERDICTS:
            self._verdicts.pop(next(iter(self._verdicts)))

    def _consider_plan(self, plan: Any) -> None:
        """Check a new plan whole (mission/plan_rules.py) with this robot's limits; one that passes
        is staged until the peer's verdict on it is known (`_resolve_staged`)."""
        if plan is None or plan is self._last_plan_object:
            return                      # Plan.digest() hashes the whole plan: once per plan object
        self._last_plan_object = plan
        digest = plan.digest()
        if digest == self.plan_digest or digest in self._seen_digests:
            return
        self._seen_digests.add(digest)
        if self._staged is not None:     # a newer plan supersedes the one waiting for the peer
            self._events.append(Event("info", f"plan {self._staged[1][:12]} superseded by plan {digest[:12]} "
                                              "before the peer's verdict", False))
            self._staged = None
        try:
            own = self.trajectory_of(plan, self.robot)
            peer = self.trajectory_of(plan, self.peer_robot)
            duration = float(plan.duration)
            arrays = PlanArrays.of(plan)
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            self._verdict(digest, False)
            self._events.append(Event("plan_rejected", f"plan {digest[:12]}: not a plan for two robots ({exc})",
                                      True, {"digest": digest}))
            return
        refusals = self.supervisor.check_plan(arrays, self.robot, self.settings.rope_constants)
        if refusals:
            self._verdict(digest, False)
            reasons = [str(r) for r in refusals]
            self._events.append(Event("plan_rejected", f"plan {digest[:12]}: " + "; ".join(reasons), True,
                                      {"digest": digest, "reasons": reasons,
                                       "rules": sorted({r.rule for r in refusals})}))
            return
        self._verdict(digest, True)
        self._staged = (plan, digest, own, peer)
        self._events.append(Event("plan_checked", f"plan {digest[:12]} ({duration:.1f} s) passed; waiting for "
                                                  f"robot {self.peer_robot}'s verdict", True,
                                  {"digest": digest, "duration": duration}))

    def _resolve_staged(self, obs: Observation) -> bool:
        """Hold the staged plan once the peer has passed it too; drop it when the peer refused it
        (each robot keeps the plan it had). True when a plan was taken."""
        if self._staged is None:
            return False
        plan, digest, own, peer = self._staged
        vote = obs.peer_plan_votes.get(digest)
        if vote is None:
            return False
        self._staged = None
        if not vote:
            # Forget it, so that a push of the same plan after the peer's limits were fixed is checked again.
            self._seen_digests.discard(digest)
            self._last_plan_object = None if self._last_plan_object is plan else self._last_plan_object
            kept = self.plan_digest[:12] if self.plan_digest else "none"
            self._events.append(Event("plan_dropped", f"plan {digest[:12]}: robot {self.peer_robot} refused it; "
                                                      f"keeping plan {kept}", True, {"digest": digest}))
            return False
        self.plan, self.plan_digest = plan, digest
        self._own, self._peer_traj = own, peer
        duration = float(plan.duration)
        self._events.append(Event("plan_accepted", f"plan {digest[:12]} ({duration:.1f} s)", True,
                                  {"digest": digest, "duration": duration}))
        if self.state in (State.WAITING_PLAN, State.WAITING_TAKEOFF):
            self._set_state(State.WAITING_TAKEOFF, "plan accepted")
        return True

    # -- waiting for take-off / prepare ---------------------------------------------------------
    def _waiting_takeoff(self, now: float, obs: Observation, handle_prepare: bool = True) -> Optional[Setpoint]:
        tel = obs.telemetry
        s = self.settings
        if s.auto_takeoff and not tel.in_air and (
                self._takeoff_requested is None or now - self._takeoff_requested >= s.takeoff_retry):
            if not tel.armed:
                self._actions.append(Action.ARM)
            self._actions.append(Action.TAKEOFF)
            self._takeoff_requested = now
        for cmd in obs.commands:
            if not isinstance(cmd, Prepare) or not handle_prepare:
                continue
            sp = self._prepare(now, obs, cmd, new_run=self._run_count > 0)
            if sp is not None:
                return sp
        return None

    def _prepare(self, now: float, obs: Observation, cmd: Prepare, new_run: bool) -> Optional[Setpoint]:
        """Take control and fly to the start pose, if every check passes (else refuse, None)."""
        tel = obs.telemetry
        if obs.fault is not None:
            self._refuse("prepare", [obs.fault])
            return None
        if self.plan is None:
            self._refuse("prepare", ["no plan held"])
            return None
        if cmd.digest is not None and cmd.digest != self.plan_digest:
            self._refuse("prepare", [f"the command names plan {cmd.digest[:12]}, we hold {self.plan_digest[:12]}"])
            return None
        t = self.settings.transit
        p1, _, yaw1 = self._own.sample(0.0)
        profile = TransitProfile(tel.position, p1, tel.yaw, float(yaw1), t.speed, t.accel, t.yaw_rate)
        clearance = None
        if obs.peer is not None:
            peer_goal = np.asarray(self._peer_traj.sample(0.0)[0], float)
            peer_profile = TransitProfile(obs.peer.position, peer_goal, 0.0, 0.0, t.speed, t.accel, t.yaw_rate)
            clearance = transit_min_distance(profile, peer_profile, skew=t.start_skew)
        reasons = self.supervisor.refuse_prepare(obs, clearance)
        reasons += [f"telemetry too slow: {p}" for p in tel.stream_problems]
        if obs.peer is not None and obs.peer.state == State.PASSIVE.value:
            reasons.append(f"robot {self.peer_robot} is passive (its pilot has it): restart its runner first")
        steps = np.append(np.arange(0.0, profile.duration, 0.1), profile.duration)
        if why := self.supervisor.path_leaves_fence(profile.sample(x).position for x in steps):
            reasons.append(why)
        if reasons:
            self._refuse("prepare", reasons)
            return None
        # a new run: nothing of the last one carries over
        self._run_count += 1
        self.t0, self._run_over, self._ready_since = None, False, None
        self._peer_committed = False
        self._amend, self._amend_committed, self._amend_voted = None, False, False
        self._plan_mismatch_since = None
        self._hold_requested, self._hold_confirmed = None, False
        self._new_run_since = now if new_run else None
        self.corrections.reset()
        self.supervisor.reset()
        self.guard.reset()
        self._transit, self._transit_started = profile, None
        self._warmup_until = now + t.offboard_warmup
        self._offboard_requested, self._offboard_last_request = None, -math.inf
        self._offboard_refusal, self._mode_at_request = "", tel.flight_mode
        self._offboard_retry_due = True
        self._offboard_confirmed = False
        self._set_state(State.TRANSIT, f"prepare: {profile.distance:.1f} m to the start pose "
                                       f"after a {t.offboard_warmup:g} s setpoint warm-up")
        return profile.sample(0.0)

    def _transit_step(self, now: float, tel: Telemetry, obs: Observation) -> Optional[Setpoint]:
        t = self.settings.transit
        if self._peer_left_out(now, obs):
            return None
        prof = self._transit
        if not self._offboard_confirmed:
            return self._engage_offboard(now, tel)
        if self._transit_started is None:
            self._transit_started = now          # PX4 flies our setpoints from here: the transit begins
        tau = now - self._transit_started
        if tau > prof.duration + t.timeout_margin:
            self._abort(now, f"start pose not reached {t.timeout_margin:g} s after the transit's "
                             f"{prof.duration:.1f} s (error {np.linalg.norm(tel.position - prof.p1):.2f} m)")
            return None
        if prof.done(tau) and self._offboard_confirmed:
            _, _, yaw1 = self._own.sample(0.0)
            if (np.linalg.norm(tel.position - prof.p1) <= t.arrive_radius
                    and abs(wrap_angle(tel.yaw - float(yaw1))) <= t.arrive_yaw):
                self._ready_since = now
                self._set_state(State.READY, "start pose reached")
        return prof.sample(tau)

    def _peer_left_out(self, now: float, obs: Observation) -> bool:
        """A run started after another one: the peer must take part (leave aborted / finished /
        passive) within transit.peer_join_timeout of the prepare, else abort (True)."""
        if self._new_run_since is None:
            return False
        t = self.settings.transit
        peer_state = obs.peer.state if obs.peer is not None else None
        if peer_state not in (State.ABORTED.value, State.FINISHED.value, State.PASSIVE.value):
            self._new_run_since = None
        elif now - self._new_run_since > t.peer_join_timeout:
            self._abort(now, f"robot {self.peer_robot} is still {peer_state} {t.peer_join_timeout:g} s after "
                             "prepare (transit.peer_join_timeout): it did not start the new run")
            return True
        return False

    def _engage_offboard(self, now: float, tel: Telemetry) -> Optional[Setpoint]:
        """Warm-up stream, then start_offboard (retried while refused) until PX4 reports OFFBOARD."""
        t = self.settings.transit
        hold_here = self._transit.sample(0.0)
        if now < self._warmup_until:
            return hold_here
        if self._offboard_requested is not None and now - self._offboard_requested > t.offboard_timeout:
            why = f": {self._offboard_refusal}" if self._offboard_refusal else ""
            self._abort(now, f"PX4 did not switch to OFFBOARD within {t.offboard_timeout:g} s of the request "
                             f"(after a {t.offboard_warmup:g} s setpoint warm-up){why}")
            return None
        if self._offboard_retry_due and now - self._offboard_last_request >= t.offboard_retry and self.fresh(tel):
            self._actions.append(Action.START_OFFBOARD)
            self._offboard_last_request, self._offboard_retry_due = now, False
            if self._offboard_requested is None:
                self._offboard_requested = now
        return hold_here

    def _start_pose(self) -> Setpoint:
        p, _, yaw = self._own.sample(0.0)
        return Setpoint(np.asarray(p, float), np.zeros(3), float(yaw))

    def _ready_step(self, now: float, dt: float, obs: Observation) -> Optional[Setpoint]:
        if self._peer_left_out(now, obs):
            return None
        for cmd in obs.commands:
            if not isinstance(cmd, Start):
                continue
            reasons = []
            if cmd.digest is not None and cmd.digest != self.plan_digest:
                reasons.append(f"the command names plan {cmd.digest[:12]}, we hold {self.plan_digest[:12]}")
            reasons += self.supervisor.refuse_start(now, obs, cmd.t0)
            if reasons:
                self._refuse("start", reasons)
                continue
            self.t0 = float(cmd.t0)
            self._events.append(Event("start_accepted", f"start at t0 = {cmd.t0:.3f}", True, {"t0": self.t0}))
        if self.t0 is not None and now >= self.t0:
            self.corrections.reset()
            self._set_state(State.EXECUTING, f"t0 = {self.t0:.3f}")
            return self._execute(now, dt, obs)
        limit = self.settings.transit.ready_timeout
        if self.t0 is None and self._ready_since is not None and now - self._ready_since > limit:
            self._abort(now, f"ready for {now - self._ready_since:.0f} s without a start "
                             f"(transit.ready_timeout {limit:g} s)")
            return None
        return self._start_pose()

    def _commit_violation(self, now: float, obs: Observation) -> Optional[str]:
        """Why this robot must not go on executing alone: the peer, seen in its authenticated poses,
        is not executing `limits.start_commit_s` after t0; or the clocks now disagree."""
        lim = self.settings.limits
        peer = obs.peer
        if not self._peer_committed:
            if (peer is not None and peer.age <= lim.peer_freeze_after
                    and peer.state in (State.EXECUTING.value, State.FINISHED.value)):
                self._peer_committed = True
            elif now - self.t0 > lim.start_commit_s:
                seen = "not heard from" if peer is None or peer.age > lim.peer_freeze_after else f"it is {peer.state}"
                return (f"peer not executing {lim.start_commit_s:g} s after t0 ({seen}; "
                        "limits.start_commit_s): a robot never flies the plan alone")
        if obs.peer_clock_offset is not None and (why := clock_violation(obs.peer_clock_offset, lim.clock_skew_max)):
            return "in flight: " + why
        return None

    def _execute(self, now: float, dt: float, obs: Observation) -> Setpoint:
        if why := self._commit_violation(now, obs) or self._amendment_step(now, obs):
            self._abort(now, why)
            return None
        t = now - self.t0
        duration = float(self.plan.duration)
        freeze = self.supervisor.freeze_corrections(now, obs)
        corr = obs.correction
        applied = self.corrections.update(dt, None if corr is None else corr.delta,
                                          None if corr is None else corr.age, freeze)
        p, v, yaw = self._own.sample(min(max(t, 0.0), duration))
        if t >= duration:
            self._set_state(State.FINISHED, "plan completed")
            return Setpoint(np.asarray(p, float) + applied, np.zeros(3), float(yaw))
        return Setpoint(np.asarray(p, float) + applied, np.asarray(v, float), float(yaw))

    # -- amendments in flight --------------------------------------------------------------------
    def _consider_amendment(self, now: float, v: Any) -> None:
        """Vote on a vetted amendment (mission/amendments.py): for it only when it passed every rule,
        amends the plan flown, and came in before its vote deadline (switch - limits.amend_vote_margin)."""
        self._amend_seen.add(v.digest)
        reasons = list(v.refusals)
        if self.state is not State.EXECUTING or self.t0 is None:
            reasons.append(f"state is {self.state.value}, not executing")
        elif v.plan is not None and v.base != self.plan_digest:
            reasons.append(f"it amends plan {v.base[:12]}, this robot flies plan {(self.plan_digest or 'none')[:12]}")
        elif not reasons:
            deadline = v.switch_time - self.settings.limits.amend_vote_margin
            if now - self.t0 > deadline:
                reasons.append(f"late: received at plan time {now - self.t0:.2f} s, after its vote deadline "
                               f"{deadline:.2f} s (switch at {v.switch_time:.2f} s less limits.amend_vote_margin)")
        if reasons:
            self._verdict(v.digest, False)
            self._events.append(Event("amendment_rejected", f"amendment {v.digest[:12]}: " + "; ".join(reasons),
                                      True, {"digest": v.digest, "reasons": reasons}))
            return
        if self._amend is not None and not self._amend_committed:
            self._drop_amendment(f"superseded by amendment {v.digest[:12]}")
        elif self._amend is not None:
            # committed to the earlier one: the newer one amends a plan we will have left
            self._verdict(v.digest, False)
            self._events.append(Event("amendment_rejected", f"amendment {v.digest[:12]}: amendment "
                                      f"{self._amend.digest[:12]} is committed first", True,
                                      {"digest": v.digest, "reasons": ["another amendment is committed"]}))
            return
        self._verdict(v.digest, True)
        self._amend, self._amend_committed, self._amend_voted = v, False, True
        self._events.append(Event("amendment_checked", f"amendment {v.digest[:12]} (switch at {v.switch_time:.2f} s) "
                                  f"passed; waiting for robot {self.peer_robot}'s verdict", True,
                                  {"digest": v.digest, "switch_time": v.switch_time, "base": v.base}))

    def _drop_amendment(self, why: str) -> None:
        """Forget the staged amendment and withdraw this robot's vote for it (the plan flown stays)."""
        v, self._amend, self._amend_committed = self._amend, None, False
        self._verdict(v.digest, False)
        self._events.append(Event("amendment_dropped", f"amendment {v.digest[:12]}: {why}; keeping plan "
                                  f"{(self.plan_digest or 'none')[:12]}", True,
                                  {"digest": v.digest, "reasons": [why]}))

    def _amendment_step(self, now: float, obs: Observation) -> Optional[str]:
        """Executing: commit the staged amendment once the peer's acceptance is in before the deadline,
        switch at its switch time; why to abort when the peer flies another plan than ours for longer
        than limits.start_commit_s after voting for an amendment (a robot never flies one alone)."""
        lim = self.settings.limits
        tau = now - self.t0
        v = self._amend
        if v is not None:
            vote = obs.peer_plan_votes.get(v.digest)
            deadline = v.switch_time - lim.amend_vote_margin
            if vote is False:
                self._drop_amendment(f"robot {self.peer_robot} refused it")
            elif not self._amend_committed and tau > deadline:
                self._drop_amendment(f"late: robot {self.peer_robot}'s verdict was not in by plan time "
                                     f"{deadline:.2f} s")
            elif vote and not self._amend_committed:
                self._amend_committed = True
                self._events.append(Event("amendment_committed", f"amendment {v.digest[:12]}: both passed it; "
                                          f"switching at {v.switch_time:.2f} s", False, {"digest": v.digest}))
            if self._amend is not None and self._amend_committed and tau >= v.switch_time:
                self._amend = None
                self._amend_committed = False
                old = self.plan_digest
                self.plan, self.plan_digest = v.plan, v.digest
                self._own = self.trajectory_of(v.plan, self.robot)
                self._peer_traj = self.trajectory_of(v.plan, self.peer_robot)
                self._events.append(Event("amendment_switched", f"amendment {v.digest[:12]} flown from "
                                          f"{v.switch_time:.2f} s (amends plan {old[:12]})", True,
                                          {"digest": v.digest, "base": old, "switch_time": v.switch_time,
                                           "plan_time": tau, "amendment": v.summary}))
        peer_digest = obs.peer_plan_digest
        if not self._amend_voted or peer_digest is None or peer_digest == self.plan_digest:
            self._plan_mismatch_since = None
            return None
        if self._plan_mismatch_since is None:
            self._plan_mismatch_since = now
        elif now - self._plan_mismatch_since > lim.start_commit_s:
            return (f"robot {self.peer_robot} flies plan {peer_digest[:12]}, this robot plan "
                    f"{(self.plan_digest or 'none')[:12]}, for more than limits.start_commit_s "
                    f"{lim.start_commit_s:g} s after an amendment: a robot never flies an amendment alone")
        return None

    # -- log -----------------------------------------------------------------------------------
    def _log_records(self, now: float, obs: Observation, sp: Optional[Setpoint]) -> tuple:
        recs: list[tuple[str, dict]] = []
        tel = obs.telemetry
        if tel is not None:
            recs.append(("telemetry", {
                "position": _vec(tel.position), "velocity": _vec(tel.velocity), "yaw": float(tel.yaw),
                "flight_mode": tel.flight_mode, "armed": tel.armed, "in_air": tel.in_air,
                "gps_fix_type": int(tel.gps_fix_type),
                "battery_percent": None if tel.battery_percent is None else float(tel.battery_percent),
                "connected": tel.connected, "age": float(tel.age)}))
        if obs.peer is not None:
            recs.append(("peer", {"position": _vec(obs.peer.position), "yaw": float(obs.peer.yaw),
                                  "age": float(obs.peer.age), "alive": obs.peer_alive,
                                  "state": obs.peer.state}))
        if sp is not None:
            rec = sp.to_record()
            rec["state"] = self.state.value
            if self.t0 is not None and self.state in (State.EXECUTING, State.FINISHED):
                rec["plan_time"] = float(min(now - self.t0, self.plan.duration))
            recs.append(("setpoint", rec))
        if self.state in (State.EXECUTING, State.FINISHED):
            c = obs.correction
            recs.append(("correction", {"raw": None if c is None else _vec(c.delta),
                                        "age": None if c is None else float(c.age),
                                        "applied": _vec(self.corrections.applied),
                                        "status": self.corrections.status}))
        for ev in self._events:
            if ev.kind == "state":
                recs.append(("state", {"state": ev.data["state"], "previous": ev.data["previous"],
                                       "reason": ev.reason}))
            recs.append(("events", ev.to_record()))
        return tuple(recs)
