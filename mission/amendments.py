"""Plan amendments in flight, on the robot's side (pure): compose and check one (`vet`).

The ground re-plans (planner/replan.py `amend`) and sends the small amendment on the link
(`mission.link.messages.AmendmentMessage`, sealed). Each robot's shell hands it to a worker
process (so that composing the plan, ~50 ms, and checking it, ~15 ms, never hold the setpoint
loop) which calls `vet`: the amendment must name the plan this robot flies, compose
(`planner.replan.apply`) and pass every plan rule (mission/plan_rules.py) with this robot's limits,
the same rules a pushed plan passes. The core (mission/runner_core.py) then votes on it by its
digest, and switches at its switch time only with the peer's acceptance in before
`limits.amend_vote_margin`; a refused or late amendment leaves the current plan flying.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

from mission.plan_rules import PlanArrays, check_plan


@dataclass(frozen=True)
class VettedAmendment:
    """An amendment as this robot's checks left it: `plan` the composed plan (None when it could not
    be composed) and `refusals` (empty: every rule passed). Plan times [s]."""

    digest: str
    base: str
    switch_time: float
    plan: Any = None
    refusals: tuple[str, ...] = ()
    summary: dict = field(default_factory=dict)   # the amendment's wire form (logged)

    @property
    def passed(self) -> bool:
        return self.plan is not None and not self.refusals


def vet(amendment: Mapping, digest: str, base_plan: Any, base_digest: Optional[str], robot: int, limits: Any,
        rope_constants: Optional[Mapping[str, float]] = None) -> VettedAmendment:
    """Compose `amendment` (its wire dict, `digest` as the message states it) on `base_plan` (the plan
    this robot flies, known by `base_digest`) and check it with `limits` (`SafetyLimits`)."""
    from planner.replan import Amendment, apply

    try:
        a = Amendment.from_dict(dict(amendment))
    except ValueError as exc:
        return VettedAmendment(digest, "", 0.0, None, (f"malformed amendment: {exc}",))
    summary = a.to_dict()
    if a.digest() != digest:
        return VettedAmendment(digest, a.base, a.switch_time, None,
                               ("the amendment's digest does not match its content",), summary)
    if base_plan is None or a.base != base_digest:
        held = base_digest[:12] if base_digest else "none"
        return VettedAmendment(digest, a.base, a.switch_time, None,
                               (f"it amends plan {a.base[:12]}, this robot flies plan {held}",), summary)
    try:
        plan = apply(base_plan, a)
    except (ValueError, ArithmeticError) as exc:
        return VettedAmendment(digest, a.base, a.switch_time, None, (f"cannot be composed: {exc}",), summary)
    refusals = check_plan(PlanArrays.of(plan), robot, limits.geofence, limits.min_separation, limits.plan,
                          rope_constants)
    return VettedAmendment(digest, a.base, a.switch_time, plan, tuple(str(r) for r in refusals), summary)


__all__ = ["VettedAmendment", "vet"]
