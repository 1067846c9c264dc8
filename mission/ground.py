"""Ground-side logic of the mission: sign and push a plan, prepare and start both robots, abort,
and the live status table. Async functions over an open `mission.link.Link`; the `mission push /
start / abort / status` commands are thin wrappers that map the outcomes to exit codes.

Sequence of a mission (robot states are mission.runner_core.State values):

    push   : PlanMessage(counter, digest, plan) signed -> put + served to late joiners;
             done when both robots have answered: each robot's runner checks the plan (geofence,
             separation, validity) and accepts it (PlanAck, or State.plan_digest) or rejects it
             (PlanAck accepted=false with its reasons -> `PlanRejected`, naming the robot)
    start  : both robots must report the same plan digest; Command "prepare" -> robots take over
             (offboard) and fly to the start pose -> both report "ready"; then Command "start" with
             t0 = now + lead (Unix s, the robots' clocks are GPS-disciplined) -> both "executing"
    abort  : Command "abort", repeated every 0.5 s until both report aborted/passive/finished

Every command returns as soon as it knows: a robot that refuses a command answers with a State
naming the command's counter (`State.refused`) and the reason, and the ground fails at once with it;
a robot that aborts or goes passive ends the wait too. Once `start` has sent prepare or start, any
failure (a refusal, a timeout, Ctrl-C) sends abort to every robot before the error is reported, so no
robot is left flying the plan alone.

The ground commands are clients: they connect to the robots' endpoints and listen on none
(`client_settings`), so push, start, abort and status run side by side from one ground config.
What the robots send is authenticated (mission.link.envelope); a forged ack or state is refused
before the ground reads it.

Failures are exceptions carrying what a field team needs: `RobotTimeout` (which robot did not
answer, its last state and a hint), `RobotFailed` (a robot aborted or refused, with its reason),
`PlanRejected` (a RobotFailed: which robots refused the pushed plan, and why).
"""
from __future__ import annotations

import asyncio
import datetime
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterable, Sequence

from planner.declare import read_settings, setting
from planner.replan_settings import ReplanSettings
from planner.validate import Section

from mission.link import keys
from mission.link.auth import MonotonicCounter, sign
from mission.link.messages import Command, PlanMessage, Pose, State
from mission.link.session import Link
from mission.link.settings import LinkSettings

log = logging.getLogger(__name__)

ROBOTS = (1, 2)
#: States that confirm an abort: the robot holds, or does not command its vehicle at all.
HALTED = ("aborted", "passive", "finished", "waiting_autopilot", "waiting_plan", "waiting_takeoff")
#: What a field team should do when a robot stays in a state (shown on timeouts).
HINTS = {
    None: "no state received: is its runner started, and is it on this network (link endpoints, prefix, key)?",
    "waiting_autopilot": "its runner waits for the autopilot: check the MAVLink connection, GPS fix and EKF origin",
    "waiting_plan": "it holds no plan: run mission push",
    "waiting_takeoff": "the pilot must take off (and hover) first; if it is hovering, see the reason",
    "transit": "still flying to the start pose: wait, or raise ready_timeout_s",
    "aborted": "it aborted: see the reason; pilots take over",
    "passive": "the pilot took over on the RC: the runner no longer commands",
}


class GroundError(RuntimeError):
    """Base of the failures of a ground operation."""


class RobotTimeout(GroundError):
    """Some robots did not answer in time; `robots` lists them."""

    def __init__(self, message: str, robots: Sequence[int]):
        self.robots = tuple(robots)
        super().__init__(message)


class RobotFailed(GroundError):
    """A robot refused, aborted or went passive; `robot`, `state`, `reason`."""

    def __init__(self, message: str, robot: int, state: str, reason: str):
        self.robot, self.state, self.reason = robot, state, reason
        super().__init__(message)


class PlanRejected(RobotFailed):
    """Robots refused the pushed plan: `rejections` {robot: reasons}; `robot`/`reason` are the
    first of them; `accepted` the robots that took it, `silent` those that did not answer."""

    def __init__(self, message: str, digest: str, rejections: dict[int, tuple[str, ...]],
                 accepted: Sequence[int] = (), silent: Sequence[int] = (), state: str = ""):
        first = min(rejections)
        self.digest, self.rejections = digest, dict(rejections)
        self.accepted, self.silent = tuple(accepted), tuple(silent)
        super().__init__(message, first, state, "; ".join(rejections[first]))


# -- configuration --------------------------------------------------------------------------------
def _link(section: Section, key: str) -> LinkSettings:
    return LinkSettings.from_section(section.section(key))


@dataclass(frozen=True)
class GroundConfig:
    """The ground computer's config (config/ground.yaml): the link and the commands' timeouts."""

    link: LinkSettings = setting(doc="the Zenoh link to both robots (the link keys)", parse=_link,
                                 kind="mapping (link keys)")
    ack_timeout_s: float = setting(10.0, "mission push: wait this long for both robots to acknowledge the plan",
                                   unit="s", min=0.1, max=600.0)
    ready_timeout_s: float = setting(120.0, "mission start: wait this long for both robots to reach the start pose",
                                     unit="s", min=0.1, max=3600.0)
    start_lead_s: float = setting(5.0, "mission start: t0 = (time of the start command) + this", unit="s",
                                  min=0.5, max=600.0)
    start_confirm_timeout_s: float = setting(5.0, "mission start: both must report executing within t0 + this",
                                             unit="s", min=0.1, max=600.0)
    abort_timeout_s: float = setting(5.0, "mission abort: resend until both confirm, at most this long", unit="s",
                                     min=0.1, max=600.0)
    status_period_s: float = setting(0.5, "mission status: table refresh period", unit="s", min=0.05, max=60.0)
    replan: ReplanSettings = setting(doc="re-planning in flight (mission start --replan, mission simulate): "
                                         "planner/replan.py", factory=ReplanSettings)
    source: Path | None = None

    @classmethod
    def load(cls, path: str | Path) -> "GroundConfig":
        """Read ground.yaml; an InputError names the file and the key."""
        return read_settings(cls, Section.from_yaml(path), source=Path(path))


# -- signing --------------------------------------------------------------------------------------
class GroundSigner:
    """Signs plans and commands with the shared key and the ground's persisted monotonic counter."""

    def __init__(self, key: bytes, prefix: str, counter: MonotonicCounter | None = None, clock=time.time):
        self.key, self.prefix = key, prefix
        self.counter = counter or MonotonicCounter()
        self.clock = clock

    @classmethod
    def from_settings(cls, settings: LinkSettings) -> "GroundSigner":
        key = settings.load_key()
        return cls(key, settings.prefix, MonotonicCounter.next_to_key(settings.key_file))

    def plan(self, plan: dict) -> tuple[PlanMessage, bytes]:
        msg = PlanMessage.create(self.counter.next(), plan)
        return msg, sign(self.key, keys.plan(self.prefix), msg.to_bytes())

    def command(self, kind: str, *, t0: float | None = None, plan_digest: str | None = None,
                reason: str = "") -> tuple[Command, bytes]:
        cmd = Command(kind=kind, counter=self.counter.next(), issued_at=self.clock(), t0=t0,
                      plan_digest=plan_digest, reason=reason)
        return cmd, sign(self.key, keys.command(self.prefix), cmd.to_bytes())


# -- operations -----------------------------------------------------------------------------------
def _names(robots: Iterable[int]) -> str:
    return " and ".join(f"robot{r}" for r in robots)


def _hint(state: State | None) -> str:
    s = state.state if state is not None else None
    return HINTS.get(s, f"it reports state {s!r}")


def _describe(robot: int, state: State | None) -> str:
    if state is None:
        return f"robot{robot}: {HINTS[None]}"
    extra = f", reason: {state.reason}" if state.reason else ""
    return f"robot{robot} (state {state.state}{extra}): {_hint(state)}"


@dataclass
class PushResult:
    digest: str
    counter: int
    ack_s: dict[int, float] = field(default_factory=dict)   #: seconds from put to each ack


#: After a robot rejected a pushed plan, the others' answers are awaited at most this long (s): the
#: operator reads every robot's verdict at once. A rule that fails early (the geofence) answers well
#: before a robot that runs every rule; 0.5 s was too short for that on a loaded 2-core machine.
REJECTION_GRACE_S = 2.0

#: Runner states in which a new plan is checked (mission.runner_core: plans are considered only
#: while the runner waits; waiting_autopilot: once the autopilot is ready).
CHECKS_PLANS = ("waiting_plan", "waiting_takeoff", "finished", "aborted")


def _silent_reason(robot: int, state: State | None, digest: str, alive: bool) -> str:
    """Why `robot` may not have answered the push of plan `digest` (for the timeout message)."""
    if state is not None and state.state == "waiting_autopilot":
        return (f"robot{robot} waits for its autopilot and checks a plan only once the autopilot is ready "
                f"({_hint(state)})")
    if state is not None and state.state not in CHECKS_PLANS:
        return (f"robot{robot} is {state.state} and checks a new plan only while waiting for a plan or for "
                f"take-off ({_hint(state)})")
    if state is not None and state.plan_digest and state.plan_digest != digest:
        return (f"robot{robot} still holds plan {state.plan_digest[:12]} and refused or missed the new one "
                "(see its log: signature/key, counter, plan validity)")
    if not alive:
        return f"robot{robot} is not on the link: {HINTS[None]}"
    return (f"robot{robot} is on the link but did not acknowledge: see its log "
            "(a different key file, or a runner still checking the plan, is named there)")


async def push_plan(link: Link, plan: dict, signer: GroundSigner, timeout: float,
                    robots: Sequence[int] = ROBOTS) -> PushResult:
    """Sign and publish `plan` (served to late joiners too); wait until every robot has answered
    for its digest: accepted (its PlanAck, or a State reporting that digest) or rejected (a PlanAck
    with accepted=false and the reasons of its runner's check).

    Ends as soon as every robot has answered, REJECTION_GRACE_S after the first rejection, or at
    `timeout` (s). `PlanRejected` (exit code 1 in
    `mission push`) names each robot that rejected the plan with its reasons (and any that stayed
    silent); `RobotTimeout` names the robots that did not answer, with the likely cause."""
    acks = {r: link.acks(r) for r in robots}
    states = {r: link.states(r) for r in robots}
    msg, signed = signer.plan(plan)
    t_put = time.monotonic()
    link.offer_plan(signed)
    log.info("plan %s (counter %d, %d bytes) published; waiting for %s", msg.digest[:12], msg.counter,
             len(signed), _names(robots))
    result = PushResult(msg.digest, msg.counter)
    rejections: dict[int, tuple[str, ...]] = {}
    pending = set(robots)
    deadline = t_put + timeout
    try:
        while pending and time.monotonic() < deadline:
            for r in list(pending):
                answers = [a for a in acks[r].drain() if a.digest == msg.digest]
                refusal = next((a for a in answers if not a.accepted), None)
                # an acceptance is the robot's check passed; both robots hold the plan once both passed it
                accepted = any(a.accepted for a in answers)
                accepted = accepted or any(s.plan_digest == msg.digest for s in states[r].drain())
                if refusal is not None and not accepted:
                    rejections[r] = refusal.reasons
                    pending.discard(r)
                    # one refusal decides the push: wait only a moment for the others' answers
                    deadline = min(deadline, time.monotonic() + REJECTION_GRACE_S)
                    log.warning("robot%d rejected plan %s: %s", r, msg.digest[:12],
                                "; ".join(refusal.reasons) or "no reason given")
                elif accepted:
                    result.ack_s[r] = time.monotonic() - t_put
                    pending.discard(r)
                    log.info("robot%d acknowledged plan %s after %.3f s", r, msg.digest[:12], result.ack_s[r])
            if pending:
                await asyncio.sleep(0.01)
    finally:
        for sub in (*acks.values(), *states.values()):
            sub.close()
    silent = [_silent_reason(r, states[r].latest, msg.digest, f"robot{r}" in link.alive) for r in sorted(pending)]
    if rejections:
        parts = [f"robot{r} rejected it: " + ("; ".join(why) if why else "no reason given")
                 for r, why in sorted(rejections.items())]
        passed = sorted(result.ack_s)
        if passed:
            parts.append(f"{_names(passed)} accepted it, but a robot takes a plan only when both robots accept "
                         "it: each keeps the plan it had")
        if pending:
            parts.append(f"no answer within {timeout:g} s from {_names(sorted(pending))}: " + "; ".join(silent))
        first = min(rejections)
        st = states[first].latest
        raise PlanRejected(f"plan {msg.digest[:12]} rejected: " + "; ".join(parts)
                           + " -- fix the plan (or the robot's limits) and push again",
                           msg.digest, rejections, passed, sorted(pending),
                           st.state if st is not None else "")
    if pending:
        raise RobotTimeout(f"no answer to plan {msg.digest[:12]} within {timeout:g} s from "
                           f"{_names(sorted(pending))}: " + "; ".join(silent), sorted(pending))
    return result


async def _latest_states(link: Link, subs: dict[int, "object"], timeout: float) -> dict[int, State]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(s.latest is None for s in subs.values()):
        await asyncio.sleep(0.01)
    missing = [r for r, s in subs.items() if s.latest is None]
    if missing:
        raise RobotTimeout(f"no state from {_names(missing)} within {timeout:g} s: {HINTS[None]}", missing)
    return {r: s.latest for r, s in subs.items()}


async def _wait_states(subs: dict, want: str, timeout: float, phase: str, counter: int | None = None,
                       halted_before: Iterable[int] = ()) -> None:
    """Until every robot's latest state is `want`; RobotFailed as soon as one is halted, or has
    refused the command with `counter`. `halted_before`: robots that were aborted before the command
    (a new run after an abort): their halted state counts only once they were seen leaving it."""
    deadline = time.monotonic() + timeout
    old_halt = set(halted_before)
    while True:
        latest = {r: s.latest for r, s in subs.items()}
        for r, st in latest.items():
            if r in old_halt and st is not None and st.state not in ("aborted", "passive"):
                old_halt.discard(r)
            if r in old_halt and not (st is not None and counter is not None and st.refused == counter):
                continue
            if st is not None and counter is not None and st.refused == counter:
                raise RobotFailed(f"robot{r} refused {phase}: {st.reason or 'no reason given'} "
                                  f"(it is {st.state})", r, st.state, st.reason)
            if st is not None and st.state in ("aborted", "passive") and want not in ("aborted", "passive"):
                raise RobotFailed(f"robot{r} is {st.state} during {phase}" + (f": {st.reason}" if st.reason else "")
                                  + f" ({HINTS[st.state]})", r, st.state, st.reason)
        waiting = [r for r, st in latest.items() if st is None or st.state != want]
        if not waiting:
            return
        if time.monotonic() >= deadline:
            raise RobotTimeout(f"{phase}: {_names(waiting)} not {want} within {timeout:g} s: "
                               + "; ".join(_describe(r, latest[r]) for r in waiting), waiting)
        await asyncio.sleep(0.01)


def _matches(digest: str | None, named: str | None) -> bool:
    return named is None or (digest is not None and digest.startswith(named.lower()))


async def start(link: Link, signer: GroundSigner, lead_s: float, timeout: float,
                robots: Sequence[int] = ROBOTS, confirm_timeout: float = 5.0,
                state_timeout: float = 3.0, plan: str | None = None, announce=None) -> float:
    """Prepare both robots, wait until both are "ready", then start both at t0 = now + `lead_s`;
    returns t0 once both report "executing" (within t0 + `confirm_timeout`).

    `plan`: the digest (or a prefix of at least 8 hex digits) of the plan the operator means; both
    robots must hold it. Refuses (RobotFailed) when the robots hold different plans or none. Once
    prepare is sent, any failure sends abort to every robot first (`abort_all`). `announce(text)`
    is told which plan is being started."""
    subs = {r: link.states(r) for r in robots}
    sent = False
    try:
        states = await _latest_states(link, subs, state_timeout)
        digests = {r: st.plan_digest for r, st in states.items()}
        for r, d in digests.items():
            if d is None:
                raise RobotFailed(f"robot{r} holds no plan: run mission push first", r, states[r].state, "no plan")
        if len(set(digests.values())) > 1:
            held = ", ".join(f"robot{r} {d[:12]}" for r, d in digests.items())
            raise RobotFailed(f"the robots hold different plans ({held}): run mission push again", robots[0],
                              states[robots[0]].state, "different plans")
        digest = next(iter(digests.values()))
        if not _matches(digest, plan):
            raise RobotFailed(f"the robots hold plan {digest[:12]}, not the plan {plan} you named: push it first "
                              "(or name the one they hold)", robots[0], states[robots[0]].state, "other plan")
        if announce is not None:
            announce(f"starting plan {digest}")
        cmd, signed = signer.command("prepare", plan_digest=digest, reason="mission start")
        link.send_command(signed)
        sent = True
        log.info("prepare sent (plan %s); waiting until %s are ready", digest[:12], _names(robots))
        await _wait_states(subs, "ready", timeout, "prepare", cmd.counter,
                           halted_before=[r for r, st in states.items() if st.state == "aborted"])
        t0 = signer.clock() + lead_s
        cmd, signed = signer.command("start", t0=t0, plan_digest=digest, reason="mission start")
        link.send_command(signed)
        log.info("start sent: t0 in %.1f s", lead_s)
        await _wait_states(subs, "executing", lead_s + confirm_timeout, "start", cmd.counter)
        return t0
    except BaseException as exc:
        if sent:
            why = "mission start failed" if isinstance(exc, GroundError) else f"mission start interrupted ({type(exc).__name__})"
            await abort_all(link, signer, why)
            if isinstance(exc, GroundError):
                exc.args = (f"{exc.args[0]} -- abort sent to {_names(robots)}",) + exc.args[1:]
        raise
    finally:
        for s in subs.values():
            s.close()


async def abort_all(link: Link, signer: GroundSigner, reason: str, repeats: int = 3, spacing_s: float = 0.1) -> None:
    """Send abort `repeats` times, `spacing_s` apart, without waiting for confirmations (a failing
    start uses it; `mission abort` waits for them). Safe to call while being cancelled."""
    for i in range(repeats):
        try:
            _, signed = signer.command("abort", reason=reason)
            link.send_command(signed)
        except Exception as exc:  # the link is gone: the robots' own rules must hold them
            log.error("could not send abort: %s", exc)
            return
        if i + 1 < repeats:
            try:
                await asyncio.sleep(spacing_s)
            except asyncio.CancelledError:
                continue
    log.warning("abort sent to the robots: %s", reason)


async def abort(link: Link, signer: GroundSigner, reason: str, timeout: float,
                robots: Sequence[int] = ROBOTS, resend_s: float = 0.5) -> dict[int, State]:
    """Send abort (again every `resend_s`) until every robot reports a halted state; returns their
    states. `RobotTimeout` names the robots that did not confirm (the abort was sent anyway)."""
    subs = {r: link.states(r) for r in robots}
    try:
        deadline = time.monotonic() + timeout
        while True:
            _, signed = signer.command("abort", reason=reason)
            link.send_command(signed)
            next_send = time.monotonic() + resend_s
            while time.monotonic() < min(next_send, deadline):
                latest = {r: s.latest for r, s in subs.items()}
                if all(st is not None and st.state in HALTED for st in latest.values()):
                    return latest
                await asyncio.sleep(0.01)
            if time.monotonic() >= deadline:
                latest = {r: s.latest for r, s in subs.items()}
                missing = [r for r, st in latest.items() if st is None or st.state not in HALTED]
                raise RobotTimeout(f"abort sent, but {_names(missing)} did not confirm within {timeout:g} s: "
                                   + "; ".join(_describe(r, latest[r]) for r in missing)
                                   + " -- pilots: take over on the RC", missing)
    finally:
        for s in subs.values():
            s.close()


# -- status table ---------------------------------------------------------------------------------
#: The live table fits a terminal this wide (issue 16).
STATUS_WIDTH = 100
STATUS_COLUMNS = ("robot", "link", "state", "mode", "position x y z (m)", "age", "GPS", "batt")


def _age(age: float | None) -> str:
    if age is None:
        return "-"
    return f"{age * 1000:.0f} ms" if age < 1.0 else f"{age:.1f} s"


def clock_time(t: float) -> str:
    """Unix time as UTC wall-clock text, ms resolution: ``12:00:10.250 UTC``."""
    return datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%H:%M:%S.%f")[:-3] + " UTC"


def status_rows(states: dict[int, State | None], poses: dict[int, Pose | None],
                ages: dict[int, float | None], alive: Iterable[str] = (), robots: Sequence[int] = ROBOTS,
                stale_s: float = 2.0) -> list[tuple[str, ...]]:
    """The rows of the live table (pure), one per robot, in STATUS_COLUMNS. `ages`: seconds since
    anything authenticated was last heard from each robot (pose or state), None never. A robot
    silent for more than `stale_s` shows as STALE."""
    alive = set(alive)
    rows = []
    for r in robots:
        st, pose, age = states.get(r), poses.get(r), ages.get(r)
        if f"robot{r}" in alive:
            link = "up" if age is not None and age <= stale_s else "STALE" if age is not None else "up"
        else:
            link = "DOWN" if age is not None else "never"
        state = st.state if st else (pose.state if pose and pose.state else "-")
        mode = (pose.mode if pose and pose.mode else (st.flight_mode if st and st.flight_mode else "-"))[:10]
        pos = "-" if pose is None else "{:7.2f} {:7.2f} {:6.2f}".format(*pose.position)
        gps = st.gps_fix if st and st.gps_fix else "-"
        bat = "-" if st is None or st.battery_percent is None else f"{st.battery_percent:.0f} %"
        rows.append((f"robot{r}", link, state, mode, pos, _age(age), gps, bat))
    return rows


def status_header(states: dict[int, State | None], poses: dict[int, Pose | None], now: float,
                  robots: Sequence[int] = ROBOTS) -> str:
    """The line above the table (pure): the plan, t0 and the plan time in human form, the separation.

    `now`: the ground's Unix time (s)."""
    parts = []
    digests = {st.plan_digest for st in (states.get(r) for r in robots) if st is not None and st.plan_digest}
    if len(digests) == 1:
        parts.append(f"plan {next(iter(digests))[:12]}")
    elif digests:
        parts.append("plans DIFFER " + "/".join(sorted(d[:8] for d in digests)))
    else:
        parts.append("no plan")
    t0s = {st.t0 for st in (states.get(r) for r in robots) if st is not None and st.t0 is not None}
    if t0s:
        t0 = min(t0s)
        tau = now - t0
        parts.append(f"t0 {clock_time(t0)[:-4]}" + ("" if len(t0s) == 1 else " (t0s differ)"))
        parts.append(f"plan time {tau:.1f} s" if tau >= 0 else f"starts in {-tau:.1f} s")
    p = [poses.get(r) for r in robots]
    if len(p) == 2 and all(x is not None for x in p):
        parts.append(f"separation {math.dist(p[0].position, p[1].position):.2f} m")
    return "   ".join(parts)


def status_reasons(states: dict[int, State | None], robots: Sequence[int] = ROBOTS,
                   width: int = STATUS_WIDTH) -> list[str]:
    """One line per robot with a reason (its last abort / refusal / state change), cut to `width`."""
    out = []
    for r in robots:
        st = states.get(r)
        if st is not None and st.reason:
            line = f"robot{r}: {st.reason}"
            out.append(line if len(line) <= width else line[:width - 3] + "...")
    return out


def format_table(rows: Sequence[Sequence[str]], header: Sequence[str] = STATUS_COLUMNS) -> str:
    """Rows as an aligned plain-text table with a header line."""
    table = [tuple(header)] + [tuple(r) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# -- the shell shared by the ground commands ------------------------------------------------------
def client_settings(settings: LinkSettings) -> LinkSettings:
    """The link settings of a ground command: connect to the robots, listen on nothing, so that any
    number of ground commands (status open while start and abort run) share one ground config.
    A config with no connect endpoints (multicast scouting only) keeps its listen endpoints."""
    return replace(settings, listen=()) if settings.connect else settings


def run_ground_command(config_path: str | Path, name: str, operation) -> int:
    """Load the ground config, open the link as node "ground", run ``await operation(link, signer,
    config)`` and map the outcome to the exit code (mission.exitcodes), printing a one-line
    verdict a field team can act on. InputError propagates (the CLI prints it, exit 2)."""
    import sys

    from mission.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_TIMEOUT
    from mission.link.auth import KeyFileError
    from mission.link.session import LinkError
    from planner.validate import InputError

    config = GroundConfig.load(config_path)
    try:
        signer = GroundSigner.from_settings(config.link)
    except KeyFileError as exc:
        raise InputError(str(exc), "link.key_file", config_path) from None

    async def main() -> int:
        async with Link(client_settings(config.link), "ground", key=signer.key) as link:
            return await operation(link, signer, config)

    try:
        return int(asyncio.run(main()) or EXIT_OK)
    except RobotTimeout as exc:
        print(f"mission {name}: TIMEOUT: {exc}", file=sys.stderr)
        return EXIT_TIMEOUT
    except RobotFailed as exc:
        print(f"mission {name}: FAILED: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except LinkError as exc:
        print(f"mission {name}: FAILED: {exc}", file=sys.stderr)
        return EXIT_FAILED
