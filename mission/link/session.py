"""`Link`: one Zenoh session of a node (ground, robot1, robot2) bridged to asyncio.

Zenoh has no asyncio API: its callbacks run in Zenoh's own threads. Every callback here only
decodes the sample and hands the result to the event loop with ``loop.call_soon_threadsafe``; all
state lives in the loop thread. The session is always closed on exit of ``async with`` (a process
with an open Zenoh session hangs at exit).

    async with Link(settings, node="robot1") as link:
        peer = link.poses(2)                  # Subscription[Pose]: .latest, .age(), async for
        link.publish_pose(Pose(...))
        link.alive                            # {"ground", "robot2"}: nodes whose token is seen

Delivery classes:
- poses, corrections: express, drop under congestion (the newest sample is what matters);
- state, acks: reliable, dropped only under congestion;
- plans, commands: signed bytes (mission.link.auth), put with CongestionControl.BLOCK.

Authentication and the receive path (issue 11): every message is published sealed or signed with
the link key (`mission.link.envelope`, `mission.link.auth`). In Zenoh's thread, before anything is
copied or decoded, a sample larger than its key's limit is refused (`TELEMETRY_MAX_BYTES`,
`ACK_MAX_BYTES`, `COMMAND_MAX_BYTES`, ``link.plan_max_bytes``; Zenoh's own rx limit drops anything
larger than a plan); then the signature, the freshness and the sequence are checked, and only then
is the JSON decoded (a few µs for a pose). Commands and plans reach the loop only once their
signature holds; plans wait in a bounded queue. Every refusal is counted (`Refusals`: one log line
per key and interval; the runner writes the counts to its flight log).

Plan delivery survives late joiners and restarts: every node holding a signed plan serves it with
a queryable on ``{prefix}/ground/plan`` (the ground after a push, each robot after accepting one:
the bytes are the ground's signed message, so a robot re-serving it cannot alter it). A robot asks
for it (`follow_plans`) when it opens and whenever a node joins; replies and puts go through the
same `PlanReceiver`, which keeps only the newest authentic plan.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from typing import Any, Callable, Generic, Iterable, TypeVar

import zenoh

from mission import compat

from . import keys
from .auth import AuthError, verify
from .envelope import Opener, Refused, Sealer, auth_kind
from .messages import AmendmentMessage, Correction, LitterTracks, MessageError, Pose, PlanAck, State
from .refusals import Refusals
from .settings import LinkSettings

log = logging.getLogger(__name__)
T = TypeVar("T")

NODES = ("ground", "robot1", "robot2")
#: Subscriber callbacks run directly in Zenoh's receiving thread (Callback(indirect=False), marked
#: unstable by zenoh-python): they only decode and hand over, and skipping the extra Python thread
#: hop cuts the pose latency p99 from ~5 ms to < 1 ms on a loaded 2-core machine (bench/link.py).
INDIRECT = False
#: Largest pose, state or correction read (bytes): a pose is ~300 bytes.
TELEMETRY_MAX_BYTES = 4096
#: Largest plan acknowledgement read: up to 32 reasons of 512 characters.
ACK_MAX_BYTES = 40_000
#: Largest litter-tracks message read: 32 tracks of ~400 bytes.
LITTER_MAX_BYTES = 16_384
#: Largest command read.
COMMAND_MAX_BYTES = 4096
#: Authentic plans waiting to be checked (the oldest is dropped beyond this).
PLAN_QUEUE = 4


class LinkError(RuntimeError):
    """The Zenoh session could not be opened (bad endpoint, port in use...)."""


class _RateLimitedLog:
    """Log a recurring problem once, then at most every `period_s` with a count (50 Hz streams)."""

    def __init__(self, period_s: float = 5.0):
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._count: collections.Counter = collections.Counter()

    def warning(self, key: str, msg: str, *args: Any) -> None:
        now = time.monotonic()
        self._count[key] += 1
        last = self._last.get(key)
        if last is None or now - last >= self.period_s:
            n = self._count[key]
            suffix = f" ({n} times since the last report)" if n > 1 else ""
            log.warning(msg + suffix, *args)
            self._last[key] = now
            self._count[key] = 0


class Subscription(Generic[T]):
    """Latest value + bounded queue of the messages of one subscription.

    - `latest`, `received_at` (time.monotonic() of arrival), `age()`: updated the moment a message
      arrives, from Zenoh's thread (a runner tick reading them never waits for the loop to wake);
    - `rejected`: counted in Zenoh's thread (a refusal costs the loop nothing);
    - `count`, the queue and the `on_message` listeners: loop thread only;
    - ``async for msg in sub`` / ``await sub.next(timeout)`` yield every message, oldest first; when
      the consumer lags by more than `maxsize` messages the oldest are dropped (`dropped`);
    - ``await sub.wait_for(pred, timeout)`` returns the first queued message satisfying `pred`."""

    def __init__(self, key_expr: str, maxsize: int = 256):
        self.key_expr = key_expr
        #: called in Zenoh's thread with (message, wall-clock arrival) of each accepted message
        self.arrival_hooks: list[Callable[[T, float], None]] = []
        #: (message, monotonic arrival, wall-clock arrival) of the newest message, replaced as one
        #: reference straight from Zenoh's thread, so readers never wait for the loop to wake up
        self._last: tuple[T, float, float] | None = None
        #: (time.monotonic(), skew s) of the newest authentic, new message refused as stale or from the
        #: future (`Refused.skew`: the sender's clock is off by about skew), from Zenoh's thread
        self.refused_skew: tuple[float, float] | None = None
        self.count = 0
        self.rejected = 0
        self.dropped = 0
        self._queue: collections.deque[T] = collections.deque()
        self._maxsize = maxsize
        self._event = asyncio.Event()
        self._closed = False
        self._undeclare: Callable[[], None] | None = None
        self._listeners: list[Callable[[T], None]] = []

    @property
    def latest(self) -> T | None:
        """The newest message (None before the first)."""
        last = self._last
        return None if last is None else last[0]

    @property
    def received_at(self) -> float | None:
        """time.monotonic() when the newest message arrived."""
        last = self._last
        return None if last is None else last[1]

    @property
    def received_wall(self) -> float | None:
        """time.time() when the newest message arrived."""
        last = self._last
        return None if last is None else last[2]

    def _arrived(self, msg: T) -> None:
        """Called in Zenoh's thread: publish the newest value at once (one atomic reference swap)."""
        if not self._closed:
            wall = time.time()
            self._last = (msg, time.monotonic(), wall)
            for hook in self.arrival_hooks:
                try:
                    hook(msg, wall)
                except Exception:  # a faulty hook must not break the link
                    log.exception("arrival hook of %s failed", self.key_expr)

    # called in the loop thread
    def _deliver(self, msg: T) -> None:
        if self._closed:
            return
        if self._last is None:  # delivered without _arrived (not through a Zenoh subscriber)
            self._last = (msg, time.monotonic(), time.time())
        self.count += 1
        if len(self._queue) >= self._maxsize:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append(msg)
        self._event.set()
        for fn in list(self._listeners):
            try:
                fn(msg)
            except Exception:  # a faulty listener must not break the link
                log.exception("listener of %s failed", self.key_expr)

    def on_message(self, fn: Callable[[T], None]) -> None:
        """Also call `fn(msg)` in the loop thread for each message."""
        self._listeners.append(fn)

    def clock_skew(self, within_s: float, now: float | None = None) -> float | None:
        """The sender's clock minus ours (s) shown by an authentic, new message refused for its time
        in the last `within_s` seconds (None when there was none): why its messages stopped counting."""
        last = self.refused_skew
        if last is None or (time.monotonic() if now is None else now) - last[0] > within_s:
            return None
        return last[1]

    def age(self, now: float | None = None) -> float | None:
        """Seconds since the last message arrived (None before the first)."""
        if self.received_at is None:
            return None
        return (time.monotonic() if now is None else now) - self.received_at

    def drain(self) -> list[T]:
        """All queued messages, oldest first, removed from the queue."""
        out = list(self._queue)
        self._queue.clear()
        self._event.clear()
        return out

    async def next(self, timeout: float | None = None) -> T:
        """The next queued message; asyncio.TimeoutError after `timeout` s (None: wait for ever).

        Waits under `mission.compat.timeout`, not `asyncio.wait_for`, so a caller cancelled just as a
        message arrives is cancelled (see `mission.runner.bounded`); the message stays queued."""
        async with compat.timeout(timeout):
            while not self._queue:
                if self._closed:
                    raise StopAsyncIteration
                self._event.clear()
                await self._event.wait()
        msg = self._queue.popleft()
        if not self._queue:
            self._event.clear()
        return msg

    async def wait_for(self, predicate: Callable[[T], bool], timeout: float) -> T:
        """The first message (queued or future) with `predicate(msg)`; asyncio.TimeoutError otherwise."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 and not self._queue:
                raise asyncio.TimeoutError
            msg = await self.next(max(remaining, 0.0))
            if predicate(msg):
                return msg

    def __aiter__(self):
        return self

    async def __anext__(self) -> T:
        return await self.next()

    def close(self) -> None:
        self._closed = True
        self._event.set()
        if self._undeclare is not None:
            undeclare, self._undeclare = self._undeclare, None
            try:
                undeclare()
            except zenoh.ZError:
                pass


class Link:
    """A node's Zenoh session (async context manager). `node` is "ground", "robot1" or "robot2".

    Opening declares the node's liveliness token ``{prefix}/alive/{node}`` and starts watching the
    others' (`alive`, `on_alive_change`)."""

    def __init__(self, settings: LinkSettings, node: str, *, key: bytes | None = None,
                 refusals: Refusals | None = None, clock: Callable[[], float] = time.time):
        if node not in NODES:
            raise ValueError(f"node must be one of {', '.join(NODES)}, got {node!r}")
        self.settings, self.node, self.prefix = settings, node, settings.prefix
        self.session: zenoh.Session | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.alive: set[str] = set()
        self._alive_callbacks: list[Callable[[str, bool], None]] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscriptions: list[Subscription] = []
        self._entities: list[Any] = []
        self._served_plan: bytes | None = None
        self._plan_queryable = None
        self._tasks: list[asyncio.Task] = []
        self._bad = _RateLimitedLog()
        self.key = key                           #: the link key (loaded from settings.key_file on open)
        self.clock = clock                       #: the node's wall clock: seals and freshness checks
        self.sealer: Sealer | None = None
        #: what this node refused, counted (the runner logs the counts in its flight log)
        self.refusals = refusals if refusals is not None else Refusals()

    # -- lifetime ----------------------------------------------------------------------------------
    async def __aenter__(self) -> "Link":
        self.loop = asyncio.get_running_loop()
        if self.key is None:
            self.key = self.settings.load_key()
        self.sealer = Sealer(self.key, clock=self.clock)
        self.refusals.emit = lambda line: self._to_loop(log.warning, "%s", line)
        try:
            config = self.settings.to_zenoh_config()
        except FileNotFoundError as exc:
            raise LinkError(f"cannot open the Zenoh session of {self.node}: {exc}") from None
        try:
            # blocks up to scouting/delay while the configured peers connect: keep it off the loop
            self.session = await _in_thread(zenoh.open, config, cleanup=lambda session: session.close())
        except zenoh.ZError as exc:
            raise LinkError(f"cannot open the Zenoh session of {self.node} "
                            f"(listen {list(self.settings.listen)}, connect {list(self.settings.connect)}): {exc}") from None
        try:
            lv = self.session.liveliness()
            self._entities.append(lv.declare_token(keys.alive(self.prefix, self.node)))
            self._entities.append(lv.declare_subscriber(
                keys.alive_all(self.prefix), zenoh.handlers.Callback(self._on_liveliness), history=True))
        except BaseException:
            self._close_session()
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        try:
            await asyncio.gather(*tasks, return_exceptions=True)
        finally:
            self._close_session()

    def _close_session(self) -> None:
        session, self.session = self.session, None
        if session is None:
            return
        for sub in self._subscriptions:
            sub._undeclare = None
            sub.close()
        try:
            session.close()  # undeclares everything declared by it
        except zenoh.ZError as exc:  # pragma: no cover - nothing left to do
            log.debug("closing the zenoh session: %s", exc)
        self._publishers.clear()
        self._entities.clear()

    def _require(self) -> zenoh.Session:
        if self.session is None:
            raise LinkError("the link is not open (use `async with Link(...)`)")
        return self.session

    def _to_loop(self, fn: Callable, *args: Any) -> None:
        """From a Zenoh thread: run fn(*args) in the loop thread (dropped once the loop is gone)."""
        loop = self.loop
        if loop is None or self.session is None:
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed while Zenoh was still delivering
            pass

    # -- liveliness --------------------------------------------------------------------------------
    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        node = str(sample.key_expr).rsplit("/", 1)[-1]
        self._to_loop(self._alive_changed, node, sample.kind == zenoh.SampleKind.PUT)

    def _alive_changed(self, node: str, alive: bool) -> None:
        if node == self.node:
            return
        if alive == (node in self.alive):
            return
        (self.alive.add if alive else self.alive.discard)(node)
        log.info("%s %s", node, "joined" if alive else "left")
        for fn in list(self._alive_callbacks):
            try:
                fn(node, alive)
            except Exception:
                log.exception("liveliness callback failed")

    def on_alive_change(self, fn: Callable[[str, bool], None]) -> None:
        """Call `fn(node, alive)` in the loop thread when another node joins (True) or leaves."""
        self._alive_callbacks.append(fn)

    async def wait_alive(self, nodes: Iterable[str], timeout: float) -> set[str]:
        """Wait until all `nodes` are alive; returns the ones still missing at the timeout."""
        nodes = set(nodes)
        deadline = time.monotonic() + timeout
        while not nodes <= self.alive and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        return nodes - self.alive

    # -- publishing --------------------------------------------------------------------------------
    def _publisher(self, key_expr: str, *, realtime: bool) -> zenoh.Publisher:
        pub = self._publishers.get(key_expr)
        if pub is None:
            session = self._require()
            if realtime:
                pub = session.declare_publisher(key_expr, congestion_control=zenoh.CongestionControl.DROP,
                                                priority=zenoh.Priority.REAL_TIME, express=True)
            else:
                pub = session.declare_publisher(key_expr, congestion_control=zenoh.CongestionControl.DROP,
                                                priority=zenoh.Priority.DATA_HIGH)
            self._publishers[key_expr] = pub
        return pub

    def _put_sealed(self, key_expr: str, body: bytes, *, realtime: bool) -> None:
        pub = self._publisher(key_expr, realtime=realtime)
        pub.put(self.sealer.seal(key_expr, body))

    def publish_pose(self, pose: Pose) -> None:
        self._put_sealed(keys.pose(self.prefix, pose.robot), pose.to_bytes(), realtime=True)

    def publish_correction(self, correction: Correction) -> None:
        self._put_sealed(keys.correction(self.prefix), correction.to_bytes(), realtime=True)

    def publish_state(self, state: State) -> None:
        self._put_sealed(keys.state(self.prefix, state.robot), state.to_bytes(), realtime=False)

    def publish_ack(self, ack: PlanAck) -> None:
        self._put_sealed(keys.ack(self.prefix, ack.robot), ack.to_bytes(), realtime=False)

    def publish_litter_tracks(self, msg: LitterTracks) -> None:
        """Robot 1: its tracks of the floating litter (sealed)."""
        self._put_sealed(keys.litter_tracks(self.prefix), msg.to_bytes(), realtime=False)

    def publish_amendment(self, msg: AmendmentMessage) -> None:
        """The ground: a plan amendment to both robots (sealed; mission/amendments.py)."""
        self._put_sealed(keys.amendment(self.prefix), msg.to_bytes(), realtime=False)

    def put_signed(self, key_expr: str, data: bytes) -> None:
        """Publish signed bytes reliably (blocks rather than drops under congestion)."""
        self._require().put(key_expr, data, congestion_control=zenoh.CongestionControl.BLOCK,
                            priority=zenoh.Priority.INTERACTIVE_HIGH)

    def send_command(self, signed: bytes) -> None:
        """Publish a signed Command (see mission.ground.sign_command)."""
        self.put_signed(keys.command(self.prefix), signed)

    # -- subscribing -------------------------------------------------------------------------------
    def subscribe(self, key_expr: str, decode: Callable[[bytes], T], *, check: Callable[[T], str | None] | None = None,
                  maxsize: int = 256, max_bytes: int = TELEMETRY_MAX_BYTES) -> Subscription[T]:
        """Subscribe to `key_expr`; each payload no larger than `max_bytes` is decoded in Zenoh's
        thread, then delivered in the loop. Oversized and undecodable payloads (`decode` raises
        `Refused`, `MessageError` or ValueError), and those for which `check` returns a reason, are
        refused and counted in `refusals` (one log line per key and interval)."""
        session = self._require()
        sub: Subscription[T] = Subscription(key_expr, maxsize)
        refusals = self.refusals

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            size = len(sample.payload)
            if size > max_bytes:      # before the payload is copied or read
                refusals.add(key, "oversize", f"{size} bytes, limit {max_bytes}")
                return
            try:
                msg = decode(sample.payload.to_bytes())
                reason = check(msg) if check is not None else None
                kind = "invalid"
            except Refused as exc:
                reason, kind = exc.detail, exc.kind
                if exc.skew is not None:
                    sub.refused_skew = (time.monotonic(), exc.skew)
            except (MessageError, ValueError) as exc:
                reason, kind = str(exc), "malformed"
            if reason is not None:
                # counted here, in Zenoh's thread: a flood must cost the loop thread nothing, not one
                # wake-up and one callback per refused message
                refusals.add(key, kind, reason)
                sub.rejected += 1
                return
            sub._arrived(msg)
            self._to_loop(sub._deliver, msg)

        zsub = session.declare_subscriber(key_expr, zenoh.handlers.Callback(on_sample, indirect=INDIRECT))
        sub._undeclare = zsub.undeclare
        self._subscriptions.append(sub)
        return sub

    def opener(self, key_expr: str, max_bytes: int = TELEMETRY_MAX_BYTES) -> Opener:
        """The receiver-side check of sealed messages on `key_expr` (see mission.link.envelope)."""
        if self.key is None:
            raise LinkError("the link is not open (use `async with Link(...)`)")
        f = self.settings.freshness_s
        return Opener(self.key, key_expr, max_bytes=max_bytes, max_age_s=f, max_future_s=f, clock=self.clock)

    def subscribe_sealed(self, key_expr: str, decode: Callable[[bytes], T], *,
                         check: Callable[[T], str | None] | None = None, maxsize: int = 256,
                         max_bytes: int = TELEMETRY_MAX_BYTES) -> Subscription[T]:
        """`subscribe` to sealed messages: size, signature, freshness and sequence are checked
        (`Opener`) before `decode` sees the message JSON."""
        opener = self.opener(key_expr, max_bytes)
        return self.subscribe(key_expr, lambda data: decode(opener.open(data)[0]), check=check,
                              maxsize=maxsize, max_bytes=max_bytes)

    def poses(self, robot: int) -> Subscription[Pose]:
        return self.subscribe_sealed(keys.pose(self.prefix, robot), Pose.from_bytes, check=_robot_is(robot))

    def states(self, robot: int) -> Subscription[State]:
        return self.subscribe_sealed(keys.state(self.prefix, robot), State.from_bytes, check=_robot_is(robot))

    def acks(self, robot: int) -> Subscription[PlanAck]:
        return self.subscribe_sealed(keys.ack(self.prefix, robot), PlanAck.from_bytes, check=_robot_is(robot),
                                     max_bytes=ACK_MAX_BYTES)

    def amendments(self) -> Subscription[AmendmentMessage]:
        """The ground's plan amendments, sealed (signature, freshness, sequence checked)."""
        return self.subscribe_sealed(keys.amendment(self.prefix), AmendmentMessage.from_bytes, maxsize=16)

    def litter_tracks(self) -> Subscription[LitterTracks]:
        """Robot 1's litter tracks, sealed (signature, freshness, sequence checked)."""
        return self.subscribe_sealed(keys.litter_tracks(self.prefix), LitterTracks.from_bytes, maxsize=16,
                                     max_bytes=LITTER_MAX_BYTES)

    def corrections(self) -> Subscription[Correction]:
        return self.subscribe_sealed(keys.correction(self.prefix), Correction.from_bytes)

    def _signed_only(self, key_expr: str) -> Callable[[bytes], bytes]:
        """A `decode` that passes bytes on only when their signature holds (checked again, with the
        replay guard, by the receiver in the loop: here it keeps forgeries out of the loop)."""
        key = self.key

        def check(data: bytes) -> bytes:
            try:
                verify(key, key_expr, data)
            except AuthError as exc:
                raise Refused(auth_kind(exc), exc.reason) from None
            return data
        return check

    def commands_raw(self) -> Subscription[bytes]:
        """Signed command bytes (signature already checked), for a `CommandReceiver`."""
        key_expr = keys.command(self.prefix)
        return self.subscribe(key_expr, self._signed_only(key_expr), max_bytes=COMMAND_MAX_BYTES, maxsize=64)

    # -- plans ------------------------------------------------------------------------------------
    def serve_plan(self, signed: bytes) -> None:
        """Answer plan queries with `signed` from now on (declares the queryable once)."""
        self._served_plan = bytes(signed)
        if self._plan_queryable is None:
            key_expr = keys.plan(self.prefix)

            def on_query(query: zenoh.Query) -> None:
                data = self._served_plan
                if data is not None:
                    query.reply(key_expr, data)

            self._plan_queryable = self._require().declare_queryable(key_expr, zenoh.handlers.Callback(on_query))
            self._entities.append(self._plan_queryable)

    def offer_plan(self, signed: bytes) -> None:
        """Ground: serve `signed` to late joiners and put it to everyone listening now."""
        self.serve_plan(signed)
        self.put_signed(keys.plan(self.prefix), signed)

    def query_plan(self, on_reply: Callable[[bytes, str], None], timeout: float = 2.0) -> None:
        """Ask every node serving a plan; `on_reply(bytes, "query")` runs in the loop per reply."""
        key_expr = keys.plan(self.prefix)
        limit = self.settings.plan_max_bytes
        signed_only = self._signed_only(key_expr)

        def on_zreply(reply: zenoh.Reply) -> None:
            if reply.ok is None:
                return
            size = len(reply.ok.payload)
            if size > limit:
                self.refusals.add(key_expr, "oversize", f"plan reply of {size} bytes, limit {limit}")
                return
            try:
                data = signed_only(reply.ok.payload.to_bytes())
            except Refused as exc:
                self.refusals.add(key_expr, exc.kind, exc.detail)
                return
            self._to_loop(on_reply, data, "query")

        self._require().get(keys.plan(self.prefix), zenoh.handlers.Callback(on_zreply), timeout=timeout,
                            consolidation=zenoh.ConsolidationMode.NONE)

    def follow_plans(self, receiver, robot: int | None = None,
                     on_plan: Callable[[Any], None] | None = None,
                     answer: Callable[[str, int | None], PlanAck | None] | None = None,
                     checking: Callable[[], bool] | None = None) -> Subscription[bytes]:
        """Robot: feed every plan (puts, and replies to queries sent now and on each join) to
        `receiver` (a `PlanReceiver`). On acceptance: serve the signed bytes to others (whatever the
        robot's runner later decides: the ground's signed bytes are what late joiners need), answer
        the ground when `robot` is given, and call `on_plan(receiver.plan)` in the loop.

        The answer (a PlanAck on ``robot{robot}/ack``): with `answer`, ``answer(digest, counter)``
        gives it -- a runner returns its core's verdict (acceptance, or rejection with reasons) on a
        plan it has already checked, or None while the check is still to come, and then publishes
        the verdict itself (`publish_ack`) when its core has decided. Without `answer`, a plan is
        acknowledged as soon as `receiver` accepts it. Either way an exact re-put of the held plan
        (the ground re-sent it) is answered again, and an authentic, new plan that `receiver`
        refuses for its content (format, digest, `Plan.from_dict`) is rejected with that reason.

        Checking a plan costs tens to hundreds of ms for a long plan (JSON, digest, Plan.from_dict):
        it runs in a worker thread, one plan at a time, so the runner's loop keeps its rate. An exact
        re-delivery of the held plan is recognised in the loop at once and costs nothing.

        `checking`: whether a new plan is to be checked now. A runner takes plans only while waiting
        (for its autopilot, a plan or take-off); while it commands the vehicle, a new plan is dropped
        unread (logged, not answered), since decoding a long one holds the GIL for tens of ms even in
        its thread and would stall the 50 Hz loop; the ground's push then times out naming the state."""
        pending: collections.deque[tuple[bytes, str]] = collections.deque(maxlen=PLAN_QUEUE)
        wake = asyncio.Event()

        def reply(digest: str, counter: int | None) -> None:
            if robot is None:
                return
            ack = PlanAck(robot, digest, counter) if answer is None else answer(digest, counter)
            if ack is not None:
                self.publish_ack(ack)

        def offer(data: bytes, source: str) -> None:
            if receiver.signed is not None and data == receiver.signed:
                if source == "put":
                    # the ground re-sent what we hold (e.g. it restarted): answer again
                    reply(receiver.digest, receiver.counter)
                return
            if checking is not None and not checking():
                self._bad.warning("plan-not-read", "%s: a new plan (%d bytes, %s) not read: a runner takes a new "
                                  "plan only while waiting for a plan or for take-off", self.node, len(data), source)
                return
            pending.append((data, source))   # bounded: beyond PLAN_QUEUE the oldest is dropped
            wake.set()

        async def worker() -> None:
            while True:
                while not pending:
                    wake.clear()
                    await wake.wait()
                data, source = pending.popleft()
                verdict = await _in_thread(receiver.offer, data, source)
                if self.session is None:
                    continue
                if not verdict.accepted:
                    msg = verdict.message
                    if (robot is not None and source == "put" and msg is not None and not verdict.duplicate
                            and receiver.guard.check(msg.counter) is None):
                        # authentic and new, yet no plan this robot can read (format, content): say why,
                        # rather than let the ground wait. Forged and replayed plans get no answer.
                        self.publish_ack(PlanAck.rejection(robot, msg.digest, msg.counter, [verdict.reason]))
                    continue
                self.serve_plan(data)
                reply(verdict.message.digest, verdict.message.counter)
                if on_plan is not None:
                    on_plan(receiver.plan)

        self._tasks.append(asyncio.get_running_loop().create_task(worker(), name=f"plans-{self.node}"))
        key_expr = keys.plan(self.prefix)
        sub = self.subscribe(key_expr, self._signed_only(key_expr), max_bytes=self.settings.plan_max_bytes,
                             maxsize=1)
        sub.on_message(lambda data: (sub.drain(), offer(data, "put")))
        self.on_alive_change(lambda node, alive: alive and self.session is not None and self.query_plan(offer))
        self.query_plan(offer)
        return sub


async def _in_thread(fn: Callable[..., T], *args: Any, cleanup: Callable[[T], None] | None = None) -> T:
    """fn(*args) in a short-lived thread of its own (unlike asyncio.to_thread, no executor thread
    is left behind when the call is over). If the caller is cancelled meanwhile (Ctrl-C while a
    session opens), the thread is waited for and `cleanup(result)` disposes of what it made."""
    loop = asyncio.get_running_loop()
    future: asyncio.Future = loop.create_future()
    box: list = []

    def settle(ok: bool, value: Any) -> None:
        if not future.done():
            future.set_result(value) if ok else future.set_exception(value)

    def run() -> None:
        try:
            result, ok = fn(*args), True
            box.append(result)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the loop
            result, ok = exc, False
        try:
            loop.call_soon_threadsafe(settle, ok, result)
        except RuntimeError:  # the loop is gone: nobody waits for the result
            pass

    thread = threading.Thread(target=run, name=f"link-{getattr(fn, '__name__', 'call')}", daemon=True)
    thread.start()
    try:
        return await future
    except asyncio.CancelledError:
        thread.join()  # bounded by the call itself (zenoh.open: scouting/delay)
        if cleanup is not None and box:
            cleanup(box[0])
        raise
    finally:
        if future.done():
            thread.join(timeout=1.0)


def _robot_is(robot: int) -> Callable[[Any], str | None]:
    def check(msg: Any) -> str | None:
        if msg.robot != robot:
            return f"robot field is {msg.robot}, but the key belongs to robot{robot}"
        return None
    return check
