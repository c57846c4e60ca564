"""The hub's command publisher: what one event-loop pass publishes leaves in the next pass."""

from __future__ import annotations

import asyncio
import time

import redis

from backend.teleop.hub import Hub


def _received(pubsub: redis.client.PubSub, count: int, timeout_s: float = 5.0) -> list[object]:
    got: list[object] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        message = pubsub.get_message(ignore_subscribe_messages=True, timeout=0.1)
        if message is not None:
            got.append((message["channel"], message["data"]))
    return got


def test_the_commands_of_one_pass_reach_redis_in_order_by_the_next_pass(
    redis_url: str, redis_client: redis.Redis
) -> None:
    pubsub = redis_client.pubsub()
    pubsub.psubscribe("robot:*:cmd")
    assert _received(pubsub, 1, timeout_s=0.2) == []  # the confirmation is skipped
    sent = [
        (f"robot:r-{i % 5:03d}:cmd".encode(), b"\x81\xa3seq\xcd" + i.to_bytes(2)) for i in range(60)
    ]

    async def publish() -> None:
        hub = Hub(redis_url)
        await hub.start()
        for channel, payload in sent[:40]:
            hub.publish_soon(channel.decode(), payload)
        await asyncio.sleep(0)  # one pass: the flush runs first in it
        for channel, payload in sent[40:]:
            hub.publish_soon(channel.decode(), payload)
        await asyncio.sleep(0)
        # Closing writes out what the transport holds, but drops what was never handed to it.
        await hub.close()

    asyncio.run(publish())
    assert _received(pubsub, len(sent)) == sent
    pubsub.close()
