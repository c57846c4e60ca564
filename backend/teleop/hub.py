"""Fan-out of Redis pub/sub to WebSocket clients, with a bounded queue per client.

One pub/sub connection per API process carries every robot-state and user-event channel that
some connected client watches. Each client has a latest-wins slot for state and a short
queue for everything else, drained by its own sender task, so one slow browser only ever
skips its own states and never delays another client.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import defaultdict
from typing import Any

import msgpack
import orjson
import redis.asyncio as aioredis
from starlette.websockets import WebSocket

log = logging.getLogger("dfactory.teleop")
EVENT_QUEUE_DEPTH = 64


class Client:
    """One WebSocket's outbox."""

    def __init__(self, websocket: WebSocket) -> None:
        self.websocket = websocket
        self.latest_state: bytes | None = None
        self.events: asyncio.Queue[bytes] = asyncio.Queue(EVENT_QUEUE_DEPTH)
        self.ready = asyncio.Event()
        self.dropped_states = 0
        self.closed = False

    def offer_state(self, text: bytes) -> None:
        if self.latest_state is not None:
            self.dropped_states += 1
        self.latest_state = text
        self.ready.set()

    def send(self, message: dict[str, Any]) -> None:
        with contextlib.suppress(asyncio.QueueFull):
            self.events.put_nowait(orjson.dumps(message))
        self.ready.set()

    async def pump(self) -> None:
        """Send queued messages, then the latest state, until the socket closes."""
        while not self.closed:
            await self.ready.wait()
            self.ready.clear()
            while not self.events.empty():
                await self.websocket.send_text(self.events.get_nowait().decode())
            state, self.latest_state = self.latest_state, None
            if state is not None:
                await self.websocket.send_text(state.decode())


def state_to_json(payload: bytes) -> bytes:
    """A shard's msgpack state as the ``state`` message browsers receive."""
    message = msgpack.unpackb(payload, raw=False)
    message["type"] = "state"
    return orjson.dumps(message)


class Hub:
    """Owns the process's pub/sub connection.

    Only the reader task touches the connection: ``watch``/``unwatch`` queue subscription
    changes that the reader applies between reads (redis-py's pub/sub is not safe for
    concurrent use). ``watch`` returns once the subscription is live, so a message published
    after it returns is never missed.
    """

    def __init__(self, client: aioredis.Redis) -> None:
        self.client = client
        self.pubsub = client.pubsub()
        self.watchers: dict[str, set[Client]] = defaultdict(set)
        self._changes: asyncio.Queue[tuple[str, asyncio.Future[None]]] = asyncio.Queue()
        self._subscribed: set[str] = set()
        self._reader: asyncio.Task[None] | None = None
        self._outbox: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()
        self._publisher: asyncio.Task[None] | None = None

    async def start(self) -> None:
        # A channel nobody uses, so the reader has a subscription to wait on from the start.
        await self.pubsub.subscribe("hub:keepalive")
        self._reader = asyncio.create_task(self._read())
        self._publisher = asyncio.create_task(self._publish())

    async def close(self) -> None:
        for task in (self._reader, self._publisher):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        await self.pubsub.aclose()

    def publish_soon(self, channel: str, payload: bytes) -> None:
        """Queue a publish; one task sends everything queued as a single pipeline.

        Commands are latest-wins and the shard checks ownership, so no socket waits for
        Redis' reply: a tutor's next message is read while the last one is in flight.
        """
        self._outbox.put_nowait((channel, payload))

    async def _publish(self) -> None:
        while True:
            batch = [await self._outbox.get()]
            while not self._outbox.empty():
                batch.append(self._outbox.get_nowait())
            try:
                pipe = self.client.pipeline(transaction=False)
                for channel, payload in batch:
                    pipe.publish(channel, payload)
                await pipe.execute()
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("publishing %d commands failed", len(batch))

    async def watch(self, channel: str, client: Client) -> None:
        self.watchers[channel].add(client)
        if channel not in self._subscribed:
            done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._changes.put_nowait((channel, done))
            await done

    def watch_soon(self, channel: str, client: Client) -> None:
        """``watch`` without waiting (for callers running inside the reader task)."""
        self.watchers[channel].add(client)
        if channel not in self._subscribed:
            done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._changes.put_nowait((channel, done))

    async def unwatch(self, channel: str, client: Client) -> None:
        watchers = self.watchers.get(channel)
        if watchers is None:
            return
        watchers.discard(client)
        if not watchers:
            del self.watchers[channel]
            done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._changes.put_nowait((channel, done))

    async def _apply_changes(self) -> None:
        while not self._changes.empty():
            channel, done = self._changes.get_nowait()
            wanted = bool(self.watchers.get(channel))
            if wanted and channel not in self._subscribed:
                await self.pubsub.subscribe(channel)
                self._subscribed.add(channel)
            elif not wanted and channel in self._subscribed:
                await self.pubsub.unsubscribe(channel)
                self._subscribed.discard(channel)
            if not done.done():
                done.set_result(None)

    async def _read(self) -> None:
        while True:
            try:
                await self._apply_changes()
                message = await self.pubsub.get_message(timeout=0.02)
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("pub/sub read failed")
                await asyncio.sleep(0.5)
                continue
            if message is None or message["type"] != "message":
                continue
            channel = message["channel"].decode()
            watchers = self.watchers.get(channel)
            if not watchers:
                continue
            if channel.endswith(":state"):
                text = state_to_json(message["data"])
                for client in watchers:
                    client.offer_state(text)
            else:
                event = orjson.loads(message["data"])
                for client in list(watchers):
                    client.send(event)
                    on_event = getattr(client, "on_event", None)
                    if on_event is not None:
                        on_event(event)
