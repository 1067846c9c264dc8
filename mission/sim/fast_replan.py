"""Re-planning in flight in the fast simulation: robot 1's view of the litter -> the litter tracker ->
the replanner -> an amendment both robots' cores vet, vote on and switch to.

The same decision code as in the field: `mission.litter_tracker.LitterTracker` (seeded by the plan's
litter priors at the plan's start), `planner.replan.amend` (the receding-horizon re-aim),
`mission.amendments.vet` (what each robot's shell worker does with an amendment it receives: compose
it on the plan it flies and check it with every plan rule and its own limits) and the cores' vote and
switch (mission/runner_core.py). Only the camera is replaced, by `mission.sim.litter_view.LitterView`
(detections from the truth), and the link by a fixed delivery delay.

Cadence (simulated time)
    detections   every 1 / simulation.litter_view.rate_hz while the plan runs: the tracker updated
    re-planning  every `period` s, unless an amendment is on its way or waiting for its switch: the
                 track that governs (below) is handed to `amend`; an Amendment reaches both robots
                 `delay` s later (the link, the worker's compose + check), as a `VettedAmendment`

Which piece governs (several pieces): the tracks are tried from the nearest to the hook's plan
position now; a track the hook has passed (or whose catch is after the plan's end) gives way to the
next; any other answer (an amendment, on course, too uncertain, too far, too late) is that of the
piece the hook meets next, and stops the search.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from mission.litter_tracker import LitterObservation, LitterTracker
from mission.sim.litter_view import LitterView

#: refusals that hand the decision to the next piece (this one is behind the hook or after the plan)
_GIVE_WAY = ("passed", "ending")


@dataclass
class ReplanLog:
    """What the re-planning did in one flight (for the recording's meta and the sweeps)."""

    decided: list[dict] = field(default_factory=list)      # amendments sent: t, switch, shift, digest
    refusals: dict[str, int] = field(default_factory=dict)  # Refusal.kind -> count
    sightings: int = 0


class FlightReplanner:
    """The fast simulation's leader-side re-planning loop (module doc). `plan_priors`: the plan's litter
    priors [(xy (2,), σ)]; `view`: robot 1's litter detector; `tracker_settings`, `replan_settings`:
    mission.litter_tracker.LitterTrackerSettings, planner.replan.ReplanSettings."""

    def __init__(self, plan_priors: list, view: LitterView, tracker_settings: Any, replan_settings: Any,
                 period: float = 0.5, delay: float = 0.2):
        self.priors = plan_priors
        self.view = view
        self.tracker_settings = tracker_settings
        self.replan_settings = replan_settings
        self.period, self.delay = float(period), float(delay)
        self.tracker: Optional[LitterTracker] = None
        self.log = ReplanLog()
        self._next_replan = -np.inf
        self._busy_until = -np.inf          # no new amendment before the last one's switch (or its drop)
        self.outbox: list[tuple[float, Any]] = []          # (deliver at [s], planner.replan.Amendment)

    def start(self, t0: float) -> None:
        """The plan starts at `t0` [s]: the tracker is seeded with the plan's priors, valid now."""
        self.tracker = LitterTracker(self.priors, self.tracker_settings, t0=t0)

    def observe(self, now: float, sightings: list) -> None:
        """Robot 1's detections of one frame at `now` [s] (mission.sim.litter_view.Sighting)."""
        if self.tracker is None:
            return
        self.log.sightings += len(sightings)
        obs = [LitterObservation(now, s.xy, s.cov, "model") for s in sightings]
        self.tracker.update(obs, now)

    def replan(self, now: float, t0: float, plan: Any, plan_digest: str) -> None:
        """Every `period` s: try the governing track; an Amendment goes to the outbox."""
        from planner.replan import Amendment, amend

        if self.tracker is None or now < self._next_replan or now < self._busy_until:
            return
        self._next_replan = now + self.period
        tracks = [tr for tr in self.tracker.predict(now) if tr.confirmed]
        if not tracks:
            return
        tau = now - t0
        hook = np.array([np.interp(tau, plan.t, np.asarray(plan.hook)[:, k]) for k in range(2)])
        tracks.sort(key=lambda tr: float(np.linalg.norm(tr.xy - hook)))
        for tr in tracks:
            result = amend(plan, tr, now, self.replan_settings, t0=t0, base_digest=plan_digest)
            if isinstance(result, Amendment):
                self.outbox.append((now + self.delay, result))
                self._busy_until = t0 + result.switch_time + 0.1
                self.log.decided.append({"t": round(tau, 3), "track": int(tr.id), "switch": result.switch_time,
                                         "catch": result.catch_time, "shift": [float(x) for x in result.shift],
                                         "digest": result.digest()})
                return
            self.log.refusals[result.kind] = self.log.refusals.get(result.kind, 0) + 1
            if result.kind not in _GIVE_WAY:
                return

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
