"""Re-planning in flight in the fast simulation: robot 1's view of the litter -> the litter tracker ->
the ground's replanner -> an amendment both robots' cores vet, vote on and switch to.

The same decision code as in the field: `mission.litter_tracker.LitterTracker` (seeded by the
scenario's litter priors at the plan's start), `mission.ground_replan.GroundReplanner` (the ground's
choice of the track, one amendment in flight at a time, at most one per `min_interval`, the base
moved on once both robots fly an amendment) calling `planner.replan.amend`, `mission.amendments.vet`
(what each robot's shell worker does with an amendment it receives: compose it on the plan it flies
and check it with every plan rule and its own limits) and the cores' vote and switch
(mission/runner_core.py). Only the camera is replaced, by `mission.sim.litter_view.LitterView`
(detections from the truth), and the link by a fixed delivery delay.

Cadence (simulated time)
    detections   every 1 / simulation.litter_view.rate_hz while the plan runs: the tracker updated
    re-planning  every `period` s: the confirmed tracks to GroundReplanner.step with the plan each
                 robot flies and the amendments a robot refused or dropped; an Amendment reaches
                 both robots `delay` s later (the link, the worker's compose + check)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from mission.litter_tracker import LitterObservation, LitterTracker
from mission.sim.litter_view import LitterView

@dataclass
class ReplanLog:
    """What the re-planning did in one flight (for the recording's meta and the sweeps)."""

    decided: list[dict] = field(default_factory=list)      # amendments sent: t, switch, shift, digest
    refusals: dict[str, int] = field(default_factory=dict)  # Refusal.kind -> count
    sightings: int = 0


class FlightReplanner:
    """The fast simulation's re-planning loop (module doc). `plan_priors`: the litter priors
    [(xy (2,), σ) or mission.litter_tracker.LitterPrior]; `view`: robot 1's litter detector;
    `tracker_settings`, `replan_settings`: mission.litter_tracker.LitterTrackerSettings,
    planner.replan.ReplanSettings (the ground config's `replan:`)."""

    def __init__(self, plan_priors: list, view: LitterView, tracker_settings: Any, replan_settings: Any,
                 period: float = 0.5, delay: float = 0.2):
        self.priors = plan_priors
        self.view = view
        self.tracker_settings = tracker_settings
        self.replan_settings = replan_settings
        self.period, self.delay = float(period), float(delay)
        self.tracker: Optional[LitterTracker] = None
        self.ground = None                  # mission.ground_replan.GroundReplanner, from the start
        self.log = ReplanLog()
        self._next_replan = -np.inf
        self.outbox: list[tuple[float, Any]] = []          # (deliver at [s], planner.replan.Amendment)

    def start(self, t0: float, plan: Any, plan_digest: str) -> None:
        """The plan (known by `plan_digest`) starts at `t0` [s]: the tracker is seeded with the priors."""
        from mission.ground_replan import GroundReplanner

        self.tracker = LitterTracker(self.priors, self.tracker_settings, t0=t0)
        self.ground = GroundReplanner(plan, plan_digest, t0, self.replan_settings)

    def observe(self, now: float, sightings: list) -> None:
        """Robot 1's detections of one frame at `now` [s] (mission.sim.litter_view.Sighting)."""
        if self.tracker is None:
            return
        self.log.sightings += len(sightings)
        obs = [LitterObservation(now, s.xy, s.cov, "model") for s in sightings]
        self.tracker.update(obs, now)

    def replan(self, now: float, digests: dict, refused: list) -> None:
        """Every `period` s: the ground's step on the confirmed tracks; an Amendment goes to the outbox.
        `digests`: robot -> the plan it flies; `refused`: amendment digests a robot refused or dropped."""
        if self.tracker is None or now < self._next_replan:
            return
        self._next_replan = now + self.period
        tracks = [tr for tr in self.tracker.predict(now) if tr.confirmed]
        a = self.ground.step(now, tracks, digests, refused)
        self.log.refusals = dict(self.ground.refusals)
        if a is None:
            return
        self.outbox.append((now + self.delay, a))
        self.log.decided.append({"t": round(now - self.ground.t0, 3), "track": self.ground.track_id,
                                 "switch": a.switch_time, "catch": a.catch_time,
                                 "shift": [float(x) for x in a.shift], "digest": a.digest()})

    def due(self, now: float) -> list:
        """The amendments that reach the robots by `now` [s] (removed from the outbox)."""
        ready = [a for at, a in self.outbox if at <= now + 1e-9]
        self.outbox = [(at, a) for at, a in self.outbox if at > now + 1e-9]
        return ready

    def estimate(self, now: float) -> np.ndarray:
        """The tracks' predicted positions now (K,2) [m] (NaN rows: no tracker yet), in track order."""
        if self.tracker is None:
            return np.full((max(len(self.priors), 1), 2), np.nan)
        return np.array([tr.predict(now)[0] for tr in self.tracker.tracks])


__all__ = ["FlightReplanner", "ReplanLog"]
