"""Fan-out of Redis pub/sub to WebSocket clients, with a bounded queue per client.

One pub/sub connection per API process carries every robot-state and user-event channel that
some connected client watches. Each client has a latest-wins slot for state and a short
queue for everything else, drained by its own sender task, so one slow browser only ever
skips its own states and never delays another client.

Both Redis connections are asyncio protocols over RESP2 (`sim_fleet.resp`): the subscriber
parses every complete reply in each read with hiredis, and the commands of one event-loop
pass are written together to a ``CLIENT REPLY OFF`` connection. States are forwarded as the
shard encoded them, never decoded here.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import time
from collections import defaultdict, deque
from collections.abc import Callable
from typing import Any, cast

import hiredis
import orjson
from starlette.websockets import WebSocket

from sim_fleet import resp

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
        self.send_encoded(orjson.dumps(message))

    def send_encoded(self, text: bytes) -> None:
        """Queue a message that is already JSON; dropped when the queue is full."""
        with contextlib.suppress(asyncio.QueueFull):
            self.events.put_nowait(text)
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


class _RedisProtocol(asyncio.Protocol):
    """Feeds every byte Redis sends to a hiredis reader and hands on each complete reply."""

    def __init__(self, on_reply: Callable[[Any], None], on_lost: Callable[[], None]) -> None:
        self.reader = hiredis.Reader()
        self.on_reply, self.on_lost = on_reply, on_lost
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # uvloop's transports implement asyncio.Transport without subclassing it.
        self.transport = cast(asyncio.Transport, transport)

    def data_received(self, data: bytes) -> None:
        self.reader.feed(data)
        while (reply := self.reader.gets()) is not False:
            self.on_reply(reply)

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self.on_lost()


class Hub:
    """Owns the process's two Redis connections: the subscriber and the command publisher.

    Subscription bookkeeping is synchronous (this module runs on one event loop), so
    ``watch``/``unwatch`` never race; ``watch`` returns once Redis has confirmed the
    subscription, so a message published after it returns is never missed. A lost
    connection is reopened with back-off and every channel resubscribed; latest-wins messages
    published meanwhile are lost, as they would be to a slow reader.
    """

    RECONNECT_MAX_S = 2.0

    def __init__(self, redis_url: str) -> None:
        self.endpoint = resp.Endpoint.from_url(redis_url)
        self.watchers: dict[str, set[Client]] = defaultdict(set)
        # Channels handled in the process, not relayed to sockets: channel → callback(data).
        self.handlers: dict[str, Callable[[bytes], None]] = {}
        self._subscribed: set[str] = set()
        self._confirmations: dict[str, deque[asyncio.Future[None]]] = defaultdict(deque)
        self._subscriber: _RedisProtocol | None = None
        self._publisher: _RedisProtocol | None = None
        # PUBLISH commands of this loop pass, written together by `_flush_publishes`.
        self._pending_publishes: list[bytes] = []
        self._closing = False
        self._reconnects: set[asyncio.Task[None]] = set()
        self._last_error_log = 0.0

    async def start(self) -> None:
        await self._connect("subscriber")
        await self._connect("publisher")

    async def close(self) -> None:
        self._closing = True
        for task in list(self._reconnects):
            task.cancel()
        for proto in (self._subscriber, self._publisher):
            if proto is not None and proto.transport is not None:
                proto.transport.close()
        self._release_confirmations()

    async def _connect(self, which: str) -> None:
        """Open the subscriber (and resubscribe what is wanted) or the publisher."""
        if which == "subscriber":
            self._subscriber = await self._open(self._on_message, which)
            if self._subscribed:
                self._write_subscriber(resp.command("SUBSCRIBE", *self._subscribed))
        else:
            self._publisher = await self._open(self._on_publisher_reply, which)
            assert self._publisher.transport is not None
            self._publisher.transport.write(resp.command("CLIENT", "REPLY", "OFF"))

    async def _open(self, on_reply: Callable[[Any], None], which: str) -> _RedisProtocol:
        loop = asyncio.get_running_loop()
        endpoint = self.endpoint
        proto = _RedisProtocol(on_reply, lambda: self._lost(which))
        if endpoint.path is not None:
            await loop.create_unix_connection(lambda: proto, endpoint.path)
        else:
            tls = ssl.create_default_context() if endpoint.tls else None
            await loop.create_connection(lambda: proto, endpoint.host, endpoint.port, ssl=tls)
        assert proto.transport is not None
        for request in endpoint.handshake():
            proto.transport.write(request)
        return proto

    # ------------------------------------------------------------------ reconnection

    def _lost(self, which: str) -> None:
        if self._closing:
            return
        log.warning("Redis %s connection lost; reconnecting", which)
        if which == "subscriber":
            self._release_confirmations()
        task = asyncio.get_running_loop().create_task(self._reconnect(which))
        self._reconnects.add(task)
        task.add_done_callback(self._reconnects.discard)

    def _release_confirmations(self) -> None:
        # Nobody waits for a confirmation that will never come; resubscribing follows.
        for futures in self._confirmations.values():
            for done in futures:
                if not done.done():
                    done.set_result(None)
        self._confirmations.clear()

    async def _reconnect(self, which: str) -> None:
        delay = 0.05
        while not self._closing:
            try:
                await self._connect(which)
                return
            except OSError:
                await asyncio.sleep(delay)
                delay = min(self.RECONNECT_MAX_S, delay * 2)

    # ------------------------------------------------------------------ publishing

    def publish_soon(self, channel: str, payload: bytes) -> None:
        """Publish without waiting: the bytes leave in this event-loop pass's write, no reply.

        Commands are latest-wins and the shard checks ownership, so no socket waits for
        Redis: a tutor's next message is read while the last one is in flight. The publishes
        of one pass of the loop (the frames of every socket that were read together) go out
        in one socket write, by a callback that runs first in the next pass: one system call
        and one Redis read for many commands, for a wait no longer than the rest of the
        pass, and never a timer's. While the publisher reconnects commands are dropped, as a
        late one would be worthless.
        """
        publisher = self._publisher
        if publisher is None or publisher.transport is None:
            return
        pending = self._pending_publishes
        if not pending:
            asyncio.get_running_loop().call_soon(self._flush_publishes)
        pending.append(resp.publish(channel.encode(), payload))

    def _flush_publishes(self) -> None:
        pending, self._pending_publishes = self._pending_publishes, []
        publisher = self._publisher
        if publisher is None or publisher.transport is None or publisher.transport.is_closing():
            return  # lost meanwhile: dropped like any command sent while reconnecting
        publisher.transport.write(pending[0] if len(pending) == 1 else b"".join(pending))

    def _on_publisher_reply(self, reply: Any) -> None:
        # Only the handshake is answered; an error means every publish is being refused.
        if isinstance(reply, hiredis.ReplyError):
            now = time.monotonic()
            if now - self._last_error_log > 1.0:
                self._last_error_log = now
                log.error("Redis refused the command publisher: %s", reply)

    # ------------------------------------------------------------------ subscriptions

    def _write_subscriber(self, request: bytes) -> bool:
        subscriber = self._subscriber
        if subscriber is None or subscriber.transport is None:
            return False
        subscriber.transport.write(request)
        return True

    def _subscribe(self, channel: str) -> asyncio.Future[None] | None:
        """Subscribe if nobody did yet; the future resolves on Redis' confirmation."""
        if channel in self._subscribed:
            return None
        self._subscribed.add(channel)
        if not self._write_subscriber(resp.command("SUBSCRIBE", channel)):
            return None  # reconnecting: the reconnect subscribes every channel
        done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._confirmations[channel].append(done)
        return done

    async def watch(self, channel: str, client: Client) -> None:
        self.watchers[channel].add(client)
        done = self._subscribe(channel)
        if done is not None:
            await done

    def watch_soon(self, channel: str, client: Client) -> None:
        """``watch`` without waiting for the confirmation."""
        self.watchers[channel].add(client)
        self._subscribe(channel)

    async def handle(self, channel: str, callback: Callable[[bytes], None]) -> None:
        """Call `callback(payload)` on the event loop for every message on `channel`."""
        self.handlers[channel] = callback
        done = self._subscribe(channel)
        if done is not None:
            await done

    async def unwatch(self, channel: str, client: Client) -> None:
        watchers = self.watchers.get(channel)
        if watchers is None:
            return
        watchers.discard(client)
        if not watchers:
            del self.watchers[channel]
            if channel in self._subscribed:
                self._subscribed.discard(channel)
                self._write_subscriber(resp.command("UNSUBSCRIBE", channel))

    def _on_message(self, reply: Any) -> None:
        if not isinstance(reply, list) or len(reply) != 3:
            if isinstance(reply, hiredis.ReplyError):
                log.error("Redis refused the subscriber: %s", reply)
            return
        kind, raw_channel, data = reply
        channel = raw_channel.decode()
        if kind == b"subscribe":
            futures = self._confirmations.get(channel)
            if futures:
                done = futures.popleft()
                if not done.done():
                    done.set_result(None)
                if not futures:
                    del self._confirmations[channel]
            return
        if kind != b"message":
            return
        handler = self.handlers.get(channel)
        if handler is not None:
            handler(data)
        watchers = self.watchers.get(channel)
        if not watchers:
            return
        if channel.endswith(":state"):
            for client in watchers:
                client.offer_state(data)
            return
        try:
            event = orjson.loads(data)
        except orjson.JSONDecodeError:
            log.warning("dropped a malformed event on %s", channel)
            return
        for client in list(watchers):
            client.send_encoded(data)
            on_event = getattr(client, "on_event", None)
            if on_event is not None:
                on_event(event)
