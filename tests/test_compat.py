"""`Subscription.next` under `mission.compat.timeout` (asyncio.timeout; async_timeout on Python 3.10).

The invariant: a cancellation that a waiting consumer accepts (`task.cancel()` returns True) is never
swallowed, and a message is never lost: either the consumer got it (and was not cancelled) or it is
still queued. `asyncio.wait_for` (the former implementation) breaks it on 3.10 and 3.11 when the
message's wake-up and the cancellation arrive in the same loop iteration; each interleaving of the
two below is created deterministically on the real asyncio of the running Python."""
import asyncio

import pytest

from mission.link.session import Subscription

pytestmark = pytest.mark.timeout(30)


async def _until_parked(sub: Subscription) -> None:
    """Let the loop run until a consumer waits on `sub`'s event."""
    for _ in range(100):
        if sub._event._waiters:
            return
        await asyncio.sleep(0)
    raise AssertionError("the consumer never waited for a message")


@pytest.mark.parametrize("iterations_between", range(4))
async def test_a_cancelled_consumer_is_cancelled_and_the_message_stays_queued(iterations_between):
    sub: Subscription[str] = Subscription("test/compat")
    task = asyncio.create_task(sub.next(5.0))
    await _until_parked(sub)
    sub._deliver("m")                    # what the link does in the loop thread when a sample arrives
    for _ in range(iterations_between):
        await asyncio.sleep(0)
    accepted = task.cancel()
    try:
        got = await task
    except asyncio.CancelledError:
        got = None
    if accepted:
        assert got is None, "the cancellation was swallowed"
        assert sub.drain() == ["m"], "the message was lost"
    else:                                # the consumer had already returned
        assert got == "m" and sub.drain() == []


async def test_next_times_out_with_asyncio_timeout_error():
    sub: Subscription[str] = Subscription("test/compat")
    with pytest.raises(asyncio.TimeoutError):
        await sub.next(0.02)
    sub._deliver("late")
    assert await sub.next(0.0) == "late"     # a queued message is returned even with no time left
