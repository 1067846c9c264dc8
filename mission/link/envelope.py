"""Authenticated telemetry: every message a robot (or the ground) acts on, sealed with the link key,
a per-sender monotonic sequence number and the sender's clock, and checked before it is decoded.

Covers poses, states, corrections and plan acknowledgements (plans and commands carry their own
counter inside the signed message: `mission.link.auth`, `mission.link.receivers`).

Wire form (the signed form of `mission.link.auth.sign`, over the key expression)::

    b"litter-signed/1\\n" + hex(HMAC-SHA256(key, key_expr + b"\\0" + inner)) + b"\\n" + inner
    inner = b"<seq> <t>\\n" + message JSON
    seq   = max(previous seq + 1, sender's Unix time in µs)   (monotonic across restarts)
    t     = sender's Unix time when sealed, s (6 decimals)

The receiver (`Opener`, one per key expression, so per sender) checks in this order, cheapest and
most discriminating first, and only then lets the JSON be decoded:

1. size <= `max_bytes` (before anything is copied or parsed: a 50 MB message costs nothing);
2. the signature (unsigned, forged or tampered bytes, or bytes signed for another key expression:
   a pose of robot 2 replayed on robot 1's key);
3. freshness: the sender's `t` no more than `max_age_s` behind this clock and no more than
   `max_future_s` ahead (a recording replayed later, or a clock that has stepped);
4. the sequence: strictly greater than the last accepted on this key (a copy replayed within the
   freshness window). After `max_age_s` without an accepted message the sequence is forgotten
   (a sender restarted with its clock set back is heard again): anything older is stale anyway.

A refusal raises `Refused(kind, detail)`; `kind` is one of `KINDS` (what `mission log` counts).
Thread-safe: Zenoh may deliver one key's samples from several receiving threads.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from .auth import AuthError, sign, verify

#: Refusal kinds, as counted in the flight log ("312 unsigned poses").
KINDS = ("oversize", "unsigned", "forged", "malformed", "stale", "future", "replayed", "invalid")


class Refused(ValueError):
    """A message refused before its content was used; `kind` (one of KINDS) and `detail`.

    `skew` (s, the sender's clock minus ours as the message shows it) is set only on a stale or
    future message that is authentic AND new (its sequence is after every one accepted on its key):
    the sender's clock, not a replayed recording, is what is off."""

    def __init__(self, kind: str, detail: str, skew: float | None = None):
        self.kind, self.detail, self.skew = kind, detail, skew
        super().__init__(f"{kind}: {detail}")


def auth_kind(exc: AuthError) -> str:
    """The refusal kind of a failed signature check."""
    return "unsigned" if exc.reason.startswith("unsigned") else "forged"


def check_size(data_len: int, max_bytes: int) -> None:
    if data_len > max_bytes:
        raise Refused("oversize", f"{data_len} bytes, limit {max_bytes}")


class Sealer:
    """The sender's side: one per node (its sequence is shared by all the keys it publishes on)."""

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time):
        self.key, self.clock = key, clock
        self._last = 0
        self._lock = threading.Lock()

    def seal(self, key_expr: str, body: bytes) -> bytes:
        now = self.clock()
        with self._lock:
            seq = max(self._last + 1, int(now * 1e6))
            self._last = seq
        return sign(self.key, key_expr, b"%d %.6f\n" % (seq, now) + body)


class Opener:
    """The receiver's side for one key expression: `open(data) -> (message JSON bytes, sender t)`."""

    def __init__(self, key: bytes, key_expr: str, *, max_bytes: int = 4096, max_age_s: float = 1.0,
                 max_future_s: float = 1.0, clock: Callable[[], float] = time.time,
                 mono: Callable[[], float] = time.monotonic):
        self.key, self.key_expr = key, key_expr
        self.max_bytes, self.max_age_s, self.max_future_s = max_bytes, max_age_s, max_future_s
        self.clock, self.mono = clock, mono
        self.last_seq: int | None = None
        self._newest_seq: int | None = None     # never forgotten: tells a stepped clock from a replay
        self._last_accepted = -float("inf")
        self._lock = threading.Lock()

    def open(self, data: bytes) -> tuple[bytes, float]:
        check_size(len(data), self.max_bytes)
        try:
            inner = verify(self.key, self.key_expr, data)
        except AuthError as exc:
            raise Refused(auth_kind(exc), exc.reason) from None
        head, nl, body = inner.partition(b"\n")
        try:
            seq_text, t_text = head.split(b" ")
            seq, t = int(seq_text), float(t_text)
        except ValueError:
            raise Refused("malformed", "no sequence header") from None
        now = self.clock()
        if now - t > self.max_age_s or t - now > self.max_future_s:
            newest = self._newest_seq
            skew = t - now if newest is None or seq > newest else None
            if now - t > self.max_age_s:
                raise Refused("stale", f"sent {now - t:.2f} s ago (limit {self.max_age_s:g} s; clocks disagree?)", skew)
            raise Refused("future", f"sent {t - now:.2f} s in the future (limit {self.max_future_s:g} s; "
                                    "clocks disagree?)", skew)
        with self._lock:
            mono = self.mono()
            if self.last_seq is not None and mono - self._last_accepted > self.max_age_s:
                self.last_seq = None
            if self.last_seq is not None and seq <= self.last_seq:
                raise Refused("replayed", f"sequence {seq} not after {self.last_seq}")
            self.last_seq, self._last_accepted = seq, mono
            self._newest_seq = seq if self._newest_seq is None else max(self._newest_seq, seq)
        return body, t
