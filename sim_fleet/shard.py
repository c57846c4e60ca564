"""A fleet shard: one process that owns K robots, registers them and keeps their heartbeat."""

from __future__ import annotations

import signal
import time
from typing import Any

from sim_fleet import bus


def run_shard(settings: Any, *, n_robots: int, shard: int, speed: float = 1.0) -> int:
    import redis

    client = redis.Redis.from_url(settings.require_redis_url())
    ids = [bus.robot_id(shard, i) for i in range(n_robots)]
    stop = False

    def on_signal(_signum: int, _frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        while not stop:
            pipe = client.pipeline()
            for rid in ids:
                pipe.hset(bus.ROBOTS_KEY, rid, bus.encode_registry_entry(shard, "idle", None))
            pipe.execute()
            time.sleep(0.5)
    finally:
        if ids:
            client.hdel(bus.ROBOTS_KEY, *ids)
    return 0
