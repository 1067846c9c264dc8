"""The clock offset between the two robots, measured symmetrically from their 50 Hz poses.

Each pose carries an echo of the newest pose received from the peer: its time `echo_t` (the peer's
clock) and how long it was held before this pose was sent, `echo_hold` (the sender's clock; a
duration, so the offset cancels). Robot A receiving robot B's pose at A's time t4 has the four
timestamps of an NTP exchange (RFC 5905 §8)::

    t1 = echo_t           A sent its pose               (A's clock)
    t2 = t3 - echo_hold   B received it                 (B's clock)
    t3 = pose.t           B sent this pose              (B's clock)
    t4 = arrival          A receives it                 (A's clock)

    offset θ = ((t2 - t1) + (t3 - t4)) / 2      B's clock minus A's, error <= δ / 2
    delay  δ = (t4 - t1) - (t3 - t2)            the round trip without B's hold

Of the samples of the last `window_s`, the one with the smallest delay is kept (the least queued
exchange is the most accurate). Each robot also sends its own θ in its poses (`Pose.offset`), so
both use the same figure: ``agreed = (θ_mine - θ_peer's) / 2`` (θ_peer's ≈ -θ_mine) -- robot 1 sees
+x, robot 2 sees -x, and their start checks and in-flight watches decide alike.

Pure apart from `mono` (time.monotonic); thread-safe `add` (Zenoh's receiving thread).
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Callable, Optional

#: a round trip longer than this is no measurement (s)
MAX_DELAY_S = 0.5


class ClockOffset:
    """The peer's clock minus ours (s) from the echoes in the peer's poses."""

    def __init__(self, window_s: float = 2.0, mono: Callable[[], float] = time.monotonic):
        self.window_s, self.mono = window_s, mono
        self._samples: collections.deque = collections.deque()
        self._lock = threading.Lock()
        self.peer_reported: Optional[float] = None

    def add(self, t3: float, echo_t: Optional[float], echo_hold: Optional[float], t4: float,
            peer_reported: Optional[float] = None) -> Optional[tuple[float, float]]:
        """One exchange (see the module docstring); returns (θ, δ) or None when not a measurement."""
        self.peer_reported = peer_reported
        if echo_t is None or echo_hold is None:
            return None
        t1, t2 = echo_t, t3 - echo_hold
        delay = (t4 - t1) - (t3 - t2)
        if not 0.0 <= delay <= MAX_DELAY_S:
            return None
        theta = ((t2 - t1) + (t3 - t4)) / 2.0
        now = self.mono()
        with self._lock:
            self._samples.append((now, theta, delay))
            while self._samples and now - self._samples[0][0] > self.window_s:
                self._samples.popleft()
        return theta, delay

    def measured(self) -> Optional[float]:
        """θ of the least-delayed exchange of the last `window_s`, None without one."""
        now = self.mono()
        with self._lock:
            recent = [s for s in self._samples if now - s[0] <= self.window_s]
        if not recent:
            return None
        return min(recent, key=lambda s: s[2])[1]

    def agreed(self) -> Optional[float]:
        """The figure both robots use: the mean of ours and the negated peer's, or ours alone."""
        own = self.measured()
        if own is None:
            return None
        if self.peer_reported is None:
            return own
        return (own - self.peer_reported) / 2.0
