"""Robot-side checks of what the ground sends: `PlanReceiver` and `CommandReceiver`. Pure: bytes
(and, for commands, the current time) in, a `Verdict` out; no I/O besides one log line per decision.

A refused message never changes what the receiver holds: the previous plan stays, the runner keeps
flying it safely. Each refusal is logged with its cause (unsigned, bad signature, replayed, older,
stale, malformed, invalid plan) and what is kept.

Plans, in order: signature (auth.verify) -> message schema and version -> duplicate of the held
plan (same counter and digest: ignored quietly) -> replay guard (counter newer than the held one)
-> digest of the plan dict -> plan format "litter-plan/1" -> `parse(plan_dict, source)`
(default: `planner.plan.Plan.from_dict`; an InputError/ValueError refuses the plan).

Commands: signature -> schema -> freshness (issued at most `max_age_s` ago and at most
`max_future_s` ahead of this clock) -> replay guard. Exception, for safety: an authentic **abort**
is accepted when it is fresh OR newer than the last accepted command -- so two ground processes
signing out of order, or a ground computer whose clock is off, can still make the robots hold;
an abort both stale and not newer (a replay of a recorded one), a stale abort to a runner that has
accepted no command yet, and one already accepted are refused. The worst a replayed abort could do
is a hold.

Replay after a restart: given `guard_file`, a receiver's guard is persisted
(`ReplayGuard.persisted`), so a restarted runner still refuses what is older than the newest plan
or command it accepted before. A plan re-delivered after the restart with the very counter and
digest accepted last (a peer re-serving it) is taken again.

Refusals are counted in `refusals` (`mission.link.refusals.Refusals`: one log line per interval),
not logged one by one: a flood of replayed commands neither fills the log nor slows the loop.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from . import keys
from .auth import AuthError, ReplayGuard, verify
from .envelope import auth_kind
from .messages import Command, MessageError, PlanMessage
from .refusals import Refusals

log = logging.getLogger(__name__)

PLAN_FORMAT = "litter-plan/1"


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""                     #: why it was refused ("" when accepted)
    message: Any = None                  #: the decoded PlanMessage / Command when it got that far
    duplicate: bool = False              #: an identical re-delivery of what is held (not an attack)


def default_plan_parser(plan: dict, source: str | None = None) -> Any:
    """`planner.plan.Plan.from_dict(plan, source)`; the plain dict while that module is absent."""
    try:
        from planner.plan import Plan
    except ImportError:  # pragma: no cover - only before planner/plan.py exists
        return plan
    return Plan.from_dict(plan, source=source)


class PlanReceiver:
    """Holds the newest authentic, valid plan: `plan` (parsed), `message` (PlanMessage), `signed`
    (the wire bytes, re-served to late joiners), `digest`, `counter`."""

    def __init__(self, key: bytes, prefix: str, parse: Callable[[dict, str | None], Any] | None = default_plan_parser,
                 *, guard_file: str | Path | None = None, refusals: Refusals | None = None):
        self.key, self.key_expr = key, keys.plan(prefix)
        self.parse = parse
        self.guard = ReplayGuard.persisted(guard_file) if guard_file is not None else ReplayGuard()
        self.refusals = refusals
        #: (plan, message, signed) replaced as one reference: `offer` may run in a worker thread
        #: while the runner's loop reads these
        self._held_plan: tuple[Any, PlanMessage, bytes] | None = None

    @property
    def plan(self) -> Any:
        """The held plan, parsed (None before the first)."""
        return self._held_plan[0] if self._held_plan else None

    @property
    def message(self) -> PlanMessage | None:
        return self._held_plan[1] if self._held_plan else None

    @property
    def signed(self) -> bytes | None:
        """The wire bytes of the held plan (re-served to late joiners)."""
        return self._held_plan[2] if self._held_plan else None

    @property
    def digest(self) -> str | None:
        return self.message.digest if self.message else None

    @property
    def counter(self) -> int | None:
        return self.message.counter if self.message else None

    def _held(self) -> str:
        if self._held_plan is None:
            return "no plan held"
        return f"keeping plan {self.message.digest[:12]} (counter {self.message.counter})"

    def _refuse(self, reason: str, source: str, message: Any = None, quiet: bool = False,
                kind: str = "invalid") -> Verdict:
        # Older plans served by a peer's cache are normal after a restart: not worth a warning.
        if quiet:
            log.debug("refused a plan (%s): %s; %s", source, reason, self._held())
        elif self.refusals is not None:
            self.refusals.add(self.key_expr, kind, f"{reason} ({source}); {self._held()}")
        else:
            log.warning("refused a plan (%s): %s; %s", source, reason, self._held())
        return Verdict(False, reason, message)

    def offer(self, data: bytes, source: str = "put") -> Verdict:
        """Check a signed plan message; on success it becomes the held plan."""
        data = bytes(data)
        if self._held_plan is not None and data == self._held_plan[2]:
            return Verdict(False, "duplicate of the held plan", self._held_plan[1], duplicate=True)
        try:
            payload = verify(self.key, self.key_expr, data)
        except AuthError as exc:
            return self._refuse(exc.reason, source, kind=auth_kind(exc))
        try:
            msg = PlanMessage.from_bytes(payload)
        except MessageError as exc:
            return self._refuse(f"malformed: {exc}", source, kind="malformed")
        held = self.message
        if held is not None and msg.counter == held.counter and msg.digest == held.digest:
            log.debug("plan %s (counter %d) delivered again (%s)", msg.digest[:12], msg.counter, source)
            return Verdict(False, "duplicate of the held plan", msg, duplicate=True)
        reason = self.guard.check(msg.counter)
        if reason is not None and not (held is None and msg.counter == self.guard.last
                                       and msg.digest == self.guard.digest):
            return self._refuse(reason, source, msg, quiet=source == "query", kind="replayed")
        if not msg.digest_matches(payload):
            return self._refuse("digest does not match the plan content", source, msg)
        fmt = msg.plan.get("format")
        if fmt != PLAN_FORMAT:
            return self._refuse(f"plan format {fmt!r} not supported (this runner reads {PLAN_FORMAT!r})", source, msg)
        try:
            plan = self.parse(msg.plan, f"plan {msg.digest[:12]}") if self.parse is not None else msg.plan
        except ValueError as exc:  # planner.validate.InputError is a ValueError
            return self._refuse(f"invalid plan: {exc}", source, msg)
        self.guard.accept(msg.counter, msg.digest)
        self._held_plan = (plan, msg, data)
        log.info("accepted plan %s (counter %d, %s)", msg.digest[:12], msg.counter, source)
        return Verdict(True, "", msg)


class CommandReceiver:
    """Checks signed commands; `accepted` lists nothing — the caller acts on each accepted Verdict."""

    def __init__(self, key: bytes, prefix: str, max_age_s: float = 10.0, max_future_s: float = 2.0, *,
                 guard_file: str | Path | None = None, refusals: Refusals | None = None):
        self.key, self.key_expr = key, keys.command(prefix)
        self.max_age_s, self.max_future_s = max_age_s, max_future_s
        self.guard = ReplayGuard.persisted(guard_file) if guard_file is not None else ReplayGuard()
        self.refusals = refusals
        self._aborts: set[int] = set()

    def _refuse(self, reason: str, message: Any = None, kind: str = "invalid") -> Verdict:
        what = f" {message.kind!r}" if message is not None else ""
        if self.refusals is not None:
            self.refusals.add(self.key_expr, kind, f"command{what}: {reason}")
        else:
            log.warning("refused a command%s: %s", what, reason)
        return Verdict(False, reason, message)

    def offer(self, data: bytes, now: float) -> Verdict:
        """Check a signed command received at Unix time `now` (s)."""
        try:
            payload = verify(self.key, self.key_expr, data)
        except AuthError as exc:
            return self._refuse(exc.reason, kind=auth_kind(exc))
        try:
            cmd = Command.from_bytes(payload)
        except MessageError as exc:
            return self._refuse(f"malformed: {exc}", kind="malformed")
        age = now - cmd.issued_at
        stale = stale_kind = None
        if age > self.max_age_s:
            stale, stale_kind = (f"stale: issued {age:.1f} s ago (limit {self.max_age_s:g} s; "
                                 "is the ground computer's clock right?)"), "stale"
        elif -age > self.max_future_s:
            stale, stale_kind = f"issued {-age:.1f} s in the future (clocks of ground and robot disagree?)", "future"
        if cmd.kind == "abort":
            if cmd.counter in self._aborts:
                return self._refuse(f"replayed (counter {cmd.counter} already accepted)", cmd, "replayed")
            newer = self.guard.check(cmd.counter) is None
            if stale is not None and (not newer or self.guard.last is None):
                why = ("and not newer than the last accepted command" if not newer
                       else "and this runner has accepted no command yet to compare it with")
                return self._refuse(f"{stale}, {why}", cmd, "replayed" if not newer else stale_kind)
            self._aborts.add(cmd.counter)
            if newer:
                self.guard.accept(cmd.counter)
            if stale is not None:
                log.warning("abort accepted although %s: a hold is always safe", stale)
            log.warning("abort command accepted (counter %d): %s", cmd.counter, cmd.reason or "no reason given")
            return Verdict(True, "", cmd)
        if stale is not None:
            return self._refuse(stale, cmd, stale_kind)
        reason = self.guard.check(cmd.counter)
        if reason is not None:
            return self._refuse(reason, cmd, "replayed")
        self.guard.accept(cmd.counter)
        log.info("%s command accepted (counter %d)%s", cmd.kind, cmd.counter,
                 f", t0 = {cmd.t0:.3f}" if cmd.t0 is not None else "")
        return Verdict(True, "", cmd)
