"""`PlanVerdicts`: what a robot answers the ground about each plan, from its runner core's decisions.

A robot acknowledges a plan only once its runner core has checked it (the plan rules of
mission/plan_rules.py: `mission.runner_core.RunnerCore._consider_plan`), not when the link has
merely verified its signature. The core says so with events: ``plan_checked`` (data ``digest``: its
check passed; the plan is held once the peer's verdict on it is an acceptance too, so an accepting
PlanAck is also the vote the peer's core waits for), ``plan_accepted`` (the plan is now held) and
``plan_rejected`` (data ``digest``, ``reasons``; or only a reason sentence for a plan that is not
one for two robots). This class turns them into `PlanAck` messages and remembers them, so that a
plan delivered again (the ground re-pushed it with a new counter, or re-sent the same bytes) is
answered at once with the same verdict -- the core stays silent about a plan it has seen before.

Answers by digest (`answer`):
- the plan the core holds               -> acceptance;
- a plan the core passed, not yet held   -> acceptance (its vote: held once the peer passed it too);
- a plan the core rejected              -> the same rejection, same reasons;
- a plan accepted earlier but replaced  -> rejection: the core never returns to a plan it has left;
- a plan the core has not checked yet   -> None: the core's event will produce the answer.

Pure: no I/O, no clock. Loop thread only.
"""
from __future__ import annotations

from typing import Mapping

from .messages import PlanAck

#: Verdicts remembered (oldest forgotten first): pushes are a handful per flight.
MAX_REMEMBERED = 64


class PlanVerdicts:
    """The verdicts of robot `robot`'s core, by plan digest."""

    def __init__(self, robot: int):
        self.robot = robot
        self.held: str | None = None                     #: digest of the plan the core holds
        self._rejected: dict[str, tuple[str, ...]] = {}  # digest -> reasons
        self._left: list[str] = []                       # digests accepted, then replaced
        self._checked: list[str] = []                    # digests passed by the core (votes)

    def record(self, kind: str, data: Mapping, reason: str = "", counter: int | None = None) -> PlanAck | None:
        """The answer for one core event (`kind`, its `data` and `reason`); None for an event that
        is not a plan verdict. `counter`: the counter of the message that carried the plan, if known."""
        digest = data.get("digest") if data else None
        if kind not in ("plan_accepted", "plan_rejected", "plan_checked") or not isinstance(digest, str):
            return None
        if kind == "plan_checked":
            self._remember(self._checked, digest)
            self._rejected.pop(digest, None)
            return PlanAck(self.robot, digest, counter)
        if kind == "plan_accepted":
            if self.held is not None and self.held != digest:
                self._remember(self._left, self.held)
            self.held = digest
            self._rejected.pop(digest, None)
            return PlanAck(self.robot, digest, counter)
        reasons = tuple(str(r) for r in (data.get("reasons") or ())) or ((reason,) if reason else ())
        self._rejected[digest] = reasons or ("refused by the runner (no reason given)",)
        while len(self._rejected) > MAX_REMEMBERED:
            self._rejected.pop(next(iter(self._rejected)))
        return PlanAck.rejection(self.robot, digest, counter, self._rejected[digest])

    def answer(self, digest: str, counter: int | None = None) -> PlanAck | None:
        """The answer for a plan delivered (again); None while the core has not checked it."""
        if digest == self.held:
            return PlanAck(self.robot, digest, counter)
        if digest in self._checked and digest not in self._left:
            return PlanAck(self.robot, digest, counter)
        if digest in self._rejected:
            return PlanAck.rejection(self.robot, digest, counter, self._rejected[digest])
        if digest in self._left:
            held = self.held[:12] if self.held else "none"
            return PlanAck.rejection(self.robot, digest, counter, (
                f"plan {digest[:12]} was accepted before and then replaced by plan {held}: a runner does not "
                "return to a plan it has left (restart the runner to fly it again)",))
        return None

    @staticmethod
    def _remember(seq: list[str], digest: str) -> None:
        if digest in seq:
            seq.remove(digest)
        seq.append(digest)
        del seq[:-MAX_REMEMBERED]

