"""Fixed-window rate limits kept in Redis, so every API replica shares one count."""

from __future__ import annotations

import redis

from backend.kit.errors import RateLimited


def hit(client: redis.Redis, key: str, *, limit: int, window_s: int) -> None:
    """Count one attempt under ``key``.

    Raises:
        RateLimited: more than ``limit`` attempts within the current ``window_s`` window.
    """
    # SET NX EX then INCR rather than EXPIRE NX, which needs Redis 7 (the embedded one is 6.2).
    pipe = client.pipeline()
    pipe.set(key, 0, ex=window_s, nx=True)
    pipe.incr(key)
    _, count = pipe.execute()
    if int(count) > limit:
        retry_after = client.ttl(key)
        raise RateLimited(
            f"too many attempts; retry in {max(int(retry_after), 1)} s",
            detail={"limit": limit, "window_s": window_s},
        )
