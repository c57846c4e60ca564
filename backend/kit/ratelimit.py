"""Fixed-window rate limits kept in Redis, so every API replica shares one count."""

from __future__ import annotations

import redis

from backend.kit.errors import RateLimited


def hit(client: redis.Redis, key: str, *, limit: int, window_s: int) -> None:
    """Count one attempt under ``key``.

    Raises:
        RateLimited: more than ``limit`` attempts within the current ``window_s`` window.
    """
    pipe = client.pipeline()
    pipe.incr(key)
    pipe.expire(key, window_s, nx=True)
    count, _ = pipe.execute()
    if int(count) > limit:
        retry_after = client.ttl(key)
        raise RateLimited(
            f"too many attempts; retry in {max(int(retry_after), 1)} s",
            detail={"limit": limit, "window_s": window_s},
        )
