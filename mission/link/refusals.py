"""Counting what the link refused: one log line per key and interval, totals for the flight log.

A flood of forged or garbage messages must neither fill the log nor stall the loop: `Refusals.add`
only counts (thread-safe: it runs in Zenoh's receiving threads) and writes one WARNING per key
expression at most every `period_s`, saying how many of each kind were refused since the last
line. `take()` returns the counts since the previous call ({"unsigned poses": 312}); the runner
writes them to its flight log (topic ``refusals``) and `mission log` sums them:
"refused: 312 unsigned poses, 4 replayed commands".
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable, Mapping

log = logging.getLogger("mission.link")

#: The last chunk of a key expression -> what its messages are called in a refusal count.
NOUNS = {"pose": "poses", "state": "states", "ack": "plan acks", "correction": "corrections", "plan": "plans",
         "command": "commands", "amendment": "amendments"}


def noun(key_expr: str) -> str:
    last = key_expr.rsplit("/", 1)[-1]
    return NOUNS.get(last, f"messages on {key_expr}")


def describe(counts: Mapping[str, int]) -> str:
    """"312 unsigned poses, 4 replayed commands" (largest first); "" when empty."""
    items = sorted(((n, what) for what, n in counts.items() if n), key=lambda x: (-x[0], x[1]))
    return ", ".join(f"{n} {what}" for n, what in items)


class Refusals:
    """Counts of refused messages by "<kind> <noun>"; see the module docstring."""

    def __init__(self, period_s: float = 5.0, clock: Callable[[], float] = time.monotonic,
                 emit: Callable[[str], None] | None = None):
        self.period_s, self.clock = period_s, clock
        #: writes one log line; a `Link` routes it to its event loop's thread (a log call from a
        #: Zenoh thread would register that thread with Python's threading module)
        self.emit = emit or log.warning
        self._lock = threading.Lock()
        self._totals: collections.Counter = collections.Counter()
        self._since_take: collections.Counter = collections.Counter()
        self._since_log: dict[str, collections.Counter] = {}
        self._last_log: dict[str, float] = {}

    def add(self, key_expr: str, kind: str, detail: str = "") -> None:
        what = f"{kind} {noun(key_expr)}"
        now = self.clock()
        with self._lock:
            self._totals[what] += 1
            self._since_take[what] += 1
            pending = self._since_log.setdefault(key_expr, collections.Counter())
            pending[kind] += 1
            last = self._last_log.get(key_expr)
            if last is not None and now - last < self.period_s:
                return
            counts, self._since_log[key_expr] = dict(pending), collections.Counter()
            self._last_log[key_expr] = now
        n = sum(counts.values())
        if n == 1:
            self.emit(f"refused a message on {key_expr}: {kind}: {detail}")
        else:
            kinds = ", ".join(f"{c} {k}" for k, c in sorted(counts.items(), key=lambda x: -x[1]))
            self.emit(f"refused {n} messages on {key_expr} in the last {now - last:.0f} s: {kinds} "
                      f"(last: {kind}: {detail})")

    def take(self) -> dict[str, int]:
        """The counts since the previous `take` (and resets them)."""
        with self._lock:
            out, self._since_take = dict(self._since_take), collections.Counter()
        return out

    @property
    def totals(self) -> dict[str, int]:
        with self._lock:
            return dict(self._totals)
