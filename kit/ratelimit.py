"""Limits on how often and how much at once.

``hit`` counts attempts in fixed windows kept in Redis, so every API replica shares one
count. ``ConcurrencyGate`` bounds how many coroutines of one process do some expensive
work at once, with a short wait for a slot rather than an unbounded queue.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import redis

from kit.errors import RateLimited, Unavailable


def hit(
    client: redis.Redis, key: str, *, limit: int, window_s: int, what: str = "attempts"
) -> None:
    """Count one attempt under ``key``.

    Raises:
        RateLimited: more than ``limit`` attempts within the current ``window_s`` window;
            ``retry_after_s`` is the time left in the window.
    """
    # SET NX EX then INCR rather than EXPIRE NX, which needs Redis 7 (the embedded one is 6.2).
    pipe = client.pipeline()
    pipe.set(key, 0, ex=window_s, nx=True)
    pipe.incr(key)
    pipe.ttl(key)
    _, count, ttl = pipe.execute()
    if int(count) > limit:
        retry_after_s = max(int(ttl), 1)
        raise RateLimited(
            f"too many {what}; retry in {retry_after_s} s",
            detail={"limit": limit, "window_s": window_s},
            retry_after_s=retry_after_s,
        )


class ConcurrencyGate:
    """At most ``slots`` holders at once; a caller waits up to ``wait_s`` for a slot.

    Waiting is on the event loop, so queued callers hold no thread; past ``wait_s`` they are
    answered at once instead of piling up behind the slots.
    """

    def __init__(self, slots: int, wait_s: float, *, what: str) -> None:
        self.slots, self.wait_s, self.what = slots, wait_s, what
        self._semaphore = asyncio.Semaphore(slots)

    @contextlib.asynccontextmanager
    async def slot(self) -> AsyncIterator[None]:
        """Hold one slot for the body of the ``async with``.

        Raises:
            Unavailable: no slot came free within ``wait_s`` (503 with ``Retry-After``).
        """
        try:
            await asyncio.wait_for(self._semaphore.acquire(), self.wait_s)
        except TimeoutError:
            raise Unavailable(
                f"too many {self.what} at once; retry in 1 s",
                detail={"slots": self.slots, "wait_s": self.wait_s},
                retry_after_s=1,
            ) from None
        try:
            yield
        finally:
            self._semaphore.release()
