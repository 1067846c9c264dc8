"""What the supported Pythons (>= 3.10, pyproject's `requires-python`) spell differently: one place.

`timeout(delay)` -- ``async with timeout(delay): ...`` cancels the enclosed block after `delay` s
(None: no limit) and raises `asyncio.TimeoutError` in the task that runs it.

- Python >= 3.11: `asyncio.timeout`; there `asyncio.TimeoutError` IS the builtin `TimeoutError`.
- Python 3.10: `async_timeout.timeout` (the `async-timeout` package, from which asyncio.timeout was
  derived). It raises `asyncio.TimeoutError`, which on 3.10 is NOT the builtin `TimeoutError`:
  callers catch `asyncio.TimeoutError` (right on both) or `Exception`, never bare `TimeoutError`.

Both await the block in the caller's own task -- unlike `asyncio.wait_for`, which runs its awaitable
as a task of its own and returns the result when the caller's cancellation arrives in the same loop
iteration as that result (3.10 and 3.11 alike), losing the cancellation. A cancellation that arrives
while the block runs is always re-raised, except in one narrower coincidence on 3.10 only: 3.10 has no
`Task.uncancel`, so when an outside cancellation arrives in the very loop iteration the deadline fires,
`async_timeout` reports `asyncio.TimeoutError` instead of `CancelledError` (3.11's asyncio.timeout
counts cancellations and re-raises the outside one). Code that must end on cancellation therefore
also bounds its wait for the cancelled task (as `Runner._end_workers` does)."""
from __future__ import annotations

import sys

if sys.version_info >= (3, 11):
    from asyncio import timeout
else:  # pragma: no cover - exercised by the suite run under Python 3.10
    from async_timeout import timeout

__all__ = ["timeout"]
