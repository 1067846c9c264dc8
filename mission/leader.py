"""Robot 1's servo step, pure: the latest rope estimate + the core's state and plan + the peer's
freshness -> the shape servo's correction for both robots, or no step.

One decision for every shell: the field runner (`mission.runner.Runner._servo_step`), the real-time
simulation (the same runner) and the fast simulation (`mission.sim.fast.FastSimulation._leader_step`)
all call `LeaderStep.step`; they differ only in where the estimate comes from and where the
correction goes (the Zenoh link and the core's own Observation, or the in-memory link).

Rules (each shell used to write its own):
  * the servo runs at the estimate rate: one step per new estimate (a new `t`); a repeated or missing
    estimate is no step, and the corrections sent last stay in force (the core's
    `CorrectionLimits.stale_after` bounds how long);
  * only while the core is EXECUTING a plan with a start time t0, and only with the servo enabled
    (`servo.enabled: false`: no correction is ever sent, the plan is flown as planned);
  * the reference is the plan's own `servo_reference` at plan time t = now - t0, clamped to
    [0, duration] (the core's t0: the time both robots fly by);
  * the peer counts as present when its liveliness token is alive and its last pose is at most
    `limits.peer_freeze_after` old (the safety limit the core freezes on, not a constant of the shell);
    otherwise the servo freezes ("peer silent") and keeps Δp.

Time: `now` [s] on the clock of the estimates' `t` (the wall clock in the field, the simulated
clock in the fast simulation). No I/O, no clock.
"""
from __future__ import annotations

import dataclasses

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from mission.runner_core import State
from mission.servo import ServoOutput, ShapeEstimate, ShapeServo


@dataclass(frozen=True)
class LeaderDecision:
    """One step of the leader's servo: what to apply and what to log."""

    plan_time: float            # s, t = now - t0 clamped to the plan
    s_ref: np.ndarray           # (3,) planned (a [1/m], b [-], ψ [rad]) at plan_time
    peer_fresh: bool            # the peer counted as present
    out: ServoOutput            # dp1, dp2 (world, m), frozen and its reason, saturation

    def correction_of(self, robot: int) -> np.ndarray:
        """Δp [m] (world) for `robot` (1 or 2)."""
        return np.asarray(self.out.dp1 if robot == 1 else self.out.dp2, float)

    @property
    def frozen(self) -> bool:
        return self.out.frozen

    @property
    def reason(self) -> str:
        return self.out.reason or ""


class LeaderStep:
    """Holds the servo (its integral window and Δp) and the time of the last estimate used."""

    def __init__(self, servo: Optional[ShapeServo], peer_freeze_after: float):
        # None or a disabled servo: the estimates are still consumed, no correction is ever made
        self.servo = servo if servo is not None and servo.settings.enabled else None
        self.peer_freeze_after = float(peer_freeze_after)   # s, SafetyLimits.peer_freeze_after
        self.last_estimate_t: Optional[float] = None

    def is_new(self, estimate: Optional[ShapeEstimate]) -> bool:
        """True when `estimate` has not been stepped on yet."""
        return estimate is not None and estimate.t != self.last_estimate_t

    def step(self, now: float, estimate: Optional[ShapeEstimate], state: State, t0: Optional[float], plan: Any,
             peer_alive: bool, peer_age: Optional[float]) -> Optional[LeaderDecision]:
        """One servo step for a new `estimate`, else None (see the module docstring for the rules).
        `peer_age` [s]: age of the peer's last pose (None: never seen)."""
        if not self.is_new(estimate):
            return None
        self.last_estimate_t = estimate.t
        if self.servo is None or state is not State.EXECUTING or t0 is None or plan is None:
            return None
        rope = getattr(plan, "rope_length", None)
        if rope is not None and float(rope) != self.servo.rope_length:
            # the plan is the one source of the rope's constants: a servo for this plan's rope (fresh)
            self.servo = dataclasses.replace(self.servo, rope_length=float(rope))
        plan_time = min(max(now - t0, 0.0), float(plan.duration))
        s_ref = np.asarray(plan.servo_reference.sample(plan_time), float)
        peer_fresh = bool(peer_alive) and peer_age is not None and peer_age <= self.peer_freeze_after
        out = self.servo.update(now, estimate, s_ref, peer_fresh)
        return LeaderDecision(plan_time, s_ref, peer_fresh, out)
