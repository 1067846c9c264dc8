"""The runner's side of amendments in flight: from the link to the core, and the votes back.

    intake = AmendmentIntake(robot, limits, rope_constants)
    intake.start(link)                       # subscribes; starts (and warms) the worker process
    obs = Observation(..., amendment=intake.poll(core))       # each tick
    for ack in intake.acks(decision.events): link.publish_ack(ack)

An amendment (mission.link.messages.AmendmentMessage, sealed by the ground: signature, freshness
and sequence are checked by the link before it is decoded) is vetted in ONE worker process
(`mission.amendments.vet`: compose the amended plan and check every plan rule), never in the
setpoint loop: composing it costs ~50 ms and checking it ~15 ms on a desktop, several times that on
a Pi, and a thread would hold the GIL against the loop. The loop only submits the job and, on a
later tick, hands the result to the core. The worker is spawned (not forked: the Zenoh and MAVSDK
threads must not be copied), at a lower priority than the runner (`WORKER_NICE`), and warmed at
start, so the first amendment does not pay for the imports; `close` ends it.

The core's verdicts (events ``amendment_checked`` / ``amendment_rejected`` / ``amendment_dropped``)
go out as PlanAcks by the amendment's digest, the vote the peer's core waits for, and again every
`VOTE_REPEAT` s while one is staged, so that one lost ack does not leave the robots split.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import signal
import threading
from typing import Any, Iterable, Mapping, Optional

from mission.amendments import VettedAmendment, vet
from mission.link.messages import PlanAck
from mission.runner_core import State

log = logging.getLogger(__name__)

#: A staged amendment's vote is published again this often (s).
VOTE_REPEAT = 0.1
#: Amendments remembered by digest (a handful a minute).
MAX_SEEN = 256


#: The worker's niceness added to the runner's: the setpoint loop has the CPU first, vetting takes what is left
#: (a vote too late only drops the amendment; a late setpoint is a gap PX4 sees).
WORKER_NICE = 19


def _worker_init() -> None:
    """In the worker: a lower priority than the runner's loop, then the imports `vet` needs (the first
    amendment then costs only its own work)."""
    import os
    import signal

    # the runner's stop (SIGINT / SIGTERM to its process group) ends this worker through `close`
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(WORKER_NICE)
    except OSError:        # not permitted: vet at the runner's priority
        pass
    import planner.replan  # noqa: F401


@contextlib.contextmanager
def _sigint_ignored_by_children():
    """Processes started inside the block inherit SIGINT ignored.

    Ctrl-C reaches the runner's whole process group, and a SIGINT landing while the spawned worker
    still boots (before `_worker_init` runs) printed a KeyboardInterrupt traceback. A spawned child
    does not inherit the signal mask, but it keeps an ignored disposition across exec, and Python does
    not install its KeyboardInterrupt handler over an ignored SIGINT. SIGINT is blocked around the
    swap, so a Ctrl-C meanwhile reaches the runner's own handler once it is back. Main thread only
    (elsewhere the worker's initializer alone ignores it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


class AmendmentIntake:
    """Amendments off the link, vetted off the loop, handed to the core one per tick."""

    def __init__(self, robot: int, limits: Any, rope_constants: Optional[Mapping[str, float]] = None, *,
                 in_process: bool = False):
        self.robot, self.limits = robot, limits
        self.rope_constants = dict(rope_constants or {})
        self.in_process = in_process           # tests of the core's logic only: vet in the loop
        self.sub = None
        self._pool: Optional[cf.ProcessPoolExecutor] = None
        self._pending: list[cf.Future] = []
        self._ready: list[VettedAmendment] = []
        self._seen: list[str] = []
        self._last_vote = -1e9

    def start(self, link) -> None:
        self.sub = link.amendments()
        if not self.in_process:
            with _sigint_ignored_by_children():
                self._pool = cf.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                    initializer=_worker_init)
                self._pool.submit(int)    # start the worker now (spawn + imports), not at the first amendment

    def close(self) -> None:
        """End the worker (pending vets are cancelled: a stopping runner flies nothing more)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self.sub is not None:
            self.sub.close()

    def poll(self, core) -> Optional[VettedAmendment]:
        """New amendments submitted for vetting against the plan `core` flies; one vetted result (or
        None). An amendment arriving while the core is not executing goes to it unvetted: it refuses it."""
        for msg in self.sub.drain() if self.sub is not None else ():
            if msg.digest in self._seen:
                continue
            self._seen.append(msg.digest)
            del self._seen[:-MAX_SEEN]
            if core.state is not State.EXECUTING or core.plan is None:
                self._ready.append(VettedAmendment(msg.digest, str(msg.amendment.get("base", "")), 0.0))
                continue
            args = (msg.amendment, msg.digest, core.plan, core.plan_digest, self.robot, self.limits,
                    self.rope_constants)
            if self._pool is None:
                self._ready.append(vet(*args))
            else:
                self._pending.append(self._pool.submit(vet, *args))
        for f in [f for f in self._pending if f.done()]:
            self._pending.remove(f)
            try:
                self._ready.append(f.result())
            except Exception as exc:     # the worker died (out of memory, killed): the plan flown stays
                log.error("robot%d: vetting an amendment failed: %r", self.robot, exc)
        return self._ready.pop(0) if self._ready else None

    def acks(self, events: Iterable, staged: Optional[str], now_mono: float) -> list[PlanAck]:
        """The PlanAcks for the core's amendment verdicts in `events`, and the staged one's vote again
        every VOTE_REPEAT s (`staged`: its digest, None when none is staged)."""
        out = []
        for ev in events:
            digest = ev.data.get("digest") if ev.data else None
            if ev.kind == "amendment_checked":
                out.append(PlanAck(self.robot, digest))
                self._last_vote = now_mono
            elif ev.kind in ("amendment_rejected", "amendment_dropped"):
                out.append(PlanAck.rejection(self.robot, digest, None, ev.data.get("reasons") or (ev.reason,)))
        if staged is not None and not out and now_mono - self._last_vote >= VOTE_REPEAT:
            out.append(PlanAck(self.robot, staged))
            self._last_vote = now_mono
        return out


__all__ = ["AmendmentIntake", "VOTE_REPEAT"]
