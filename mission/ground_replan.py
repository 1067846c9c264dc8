"""The ground's replanner in flight: litter tracks in, plan amendments out (docs/decisions.md says
why it runs on the ground and not on robot 1).

    replanner = GroundReplanner(plan, digest, t0)               # the plan both robots fly, from t0
    a = replanner.step(now, tracks, states)                     # pure: an Amendment to send, or None
    if a is not None: publish_amendment(link, a)

`GroundReplanner.step` (pure, no clock, no I/O) keeps one amendment in flight at a time:
- the base is the plan both robots fly: the pushed plan, then each amendment once BOTH robots'
  States name it (they switched); an amendment that is refused (a robot's PlanAck says no) or
  whose switch time passed without both switching is forgotten and the base stays;
- per new track estimate it asks `planner.replan.amend` for the re-aim at the track it follows (the
  one closest to the plan's path; the same piece once chosen); a refusal (on course, too late, ...)
  sends nothing and is kept in `last_refusal` for the log;
- at most one amendment per `min_interval` s, so a noisy track does not flood the robots' checks.

Without tracks nothing is ever sent: the robots fly the offline plan as before.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from mission.link.messages import AmendmentMessage
from planner.replan import Amendment, Refusal, ReplanSettings, amend


def amendment_message(a: Amendment) -> AmendmentMessage:
    """The link message of `a` (sealed by `Link.publish_amendment`)."""
    return AmendmentMessage(digest=a.digest(), amendment=a.to_dict())


def publish_amendment(link, a: Amendment) -> AmendmentMessage:
    msg = amendment_message(a)
    link.publish_amendment(msg)
    return msg


@dataclass
class GroundReplanner:
    """One sortie's replanning on the ground. Times on the tracks' clock (t0: the plan's start on it)."""

    plan: Any                                   # the plan both robots fly (planner.plan.Plan)
    digest: str
    t0: float
    settings: ReplanSettings = field(default_factory=ReplanSettings)
    min_interval: float = 1.0                   # s between amendments sent
    in_flight: Optional[Amendment] = None       # sent, not yet flown by both nor dropped
    sent: list = field(default_factory=list)    # (t, Amendment) of every amendment sent
    flown: list = field(default_factory=list)   # the amendments both robots switched to, in order
    last_refusal: Optional[Refusal] = None
    refusals: dict = field(default_factory=dict)   # kind -> how many estimates needed / allowed no amendment
    track_id: Optional[int] = None
    _last_sent: float = -1e18

    def _resolve(self, now: float, digests: Mapping[int, Optional[str]], refused: Sequence[str]) -> None:
        a = self.in_flight
        if a is None:
            return
        d = a.digest()
        if all(digests.get(r) == d for r in (1, 2)):
            self.plan, self.digest, self.in_flight = a.plan, d, None
            self.flown.append(a)
        elif d in refused or now - self.t0 > a.switch_time + 1.0:
            self.in_flight = None               # refused, late or dropped: the base stays

    def _pick(self, tracks: Sequence[Any], now: float) -> Optional[Any]:
        if not tracks:
            return None
        if self.track_id is not None:
            for tr in tracks:
                if getattr(tr, "id", None) == self.track_id:
                    return tr
        hook = np.asarray(self.plan.hook, float)[:, :2]

        def miss(tr) -> float:
            xy, _ = tr.predict(now)
            return float(np.min(np.linalg.norm(hook - np.asarray(xy, float)[:2], axis=1)))

        best = min(tracks, key=miss)
        self.track_id = getattr(best, "id", None)
        return best

    def step(self, now: float, tracks: Sequence[Any], digests: Mapping[int, Optional[str]],
             refused: Sequence[str] = ()) -> Optional[Amendment]:
        """The amendment to send now, or None. `digests`: the plan each robot's State names;
        `refused`: digests of amendments a robot refused or withdrew (its PlanAcks)."""
        self._resolve(now, digests, refused)
        if self.in_flight is not None or now - self._last_sent < self.min_interval:
            return None
        track = self._pick(tracks, now)
        if track is None:
            return None
        result = amend(self.plan, track, now, self.settings, t0=self.t0, base_digest=self.digest)
        if isinstance(result, Refusal):
            self.last_refusal = result
            self.refusals[result.kind] = self.refusals.get(result.kind, 0) + 1
            return None
        self.in_flight, self._last_sent = result, now
        self.sent.append((now, result))
        return result





# --------------------------------------------------------------------------------------------------
# The ground's loop in flight (the shell around GroundReplanner)
# --------------------------------------------------------------------------------------------------
@dataclass
class SentAmendment:
    """What the ground sent and what became of it (for the summary and the figures)."""

    t: float                           # wall clock when sent [s]
    amendment: Amendment
    votes: dict = field(default_factory=dict)     # robot -> (accepted, seconds after the send)
    flown: bool = False

    def record(self) -> dict:
        return {"t": self.t, "digest": self.amendment.digest(), "amendment": self.amendment.to_dict(),
                "votes": {str(r): {"accepted": v[0], "after_s": v[1]} for r, v in self.votes.items()},
                "flown": self.flown}


async def replan_in_flight(link, replanner: GroundReplanner, stop, *, period: float = 0.1,
                           max_track_age: float = 1.0, clock=None) -> list[SentAmendment]:
    """Until `stop` (an asyncio.Event) is set: robot 1's litter tracks in, amendments out (one in
    flight at a time, `GroundReplanner`); the robots' States and PlanAcks say what became of each.
    Returns what was sent. Tracks older than `max_track_age` s are not acted on."""
    import asyncio
    import time

    from mission.litter_tracker import LitterTrack

    clock = clock or time.time
    tracks_sub = link.litter_tracks()
    states = {r: link.states(r) for r in (1, 2)}
    acks = {r: link.acks(r) for r in (1, 2)}
    sent: list[SentAmendment] = []
    refused: set[str] = set()
    try:
        while not stop.is_set():
            now = clock()
            for r in (1, 2):
                for ack in acks[r].drain():
                    for s in sent:
                        if s.amendment.digest() == ack.digest:
                            s.votes.setdefault(r, (bool(ack.accepted), now - s.t))
                    if not ack.accepted:
                        refused.add(ack.digest)
            digests = {r: (st.latest.plan_digest if st.latest is not None else None) for r, st in states.items()}
            msg = tracks_sub.latest
            tracks = []
            if msg is not None and now - msg.t <= max_track_age:
                tracks = [LitterTrack.from_json(d) for d in msg.tracks if d.get("confirmed", True)]
            a = replanner.step(now, tracks, digests, sorted(refused))
            for s in sent:
                s.flown = s.flown or any(f is s.amendment for f in replanner.flown)
            if a is not None:
                publish_amendment(link, a)
                sent.append(SentAmendment(now, a))
            await asyncio.sleep(period)
    finally:
        tracks_sub.close()
        for sub in (*states.values(), *acks.values()):
            sub.close()
    return sent

__all__ = ["GroundReplanner", "SentAmendment", "amendment_message", "publish_amendment", "replan_in_flight"]
