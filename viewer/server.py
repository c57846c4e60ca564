"""The viewer process (``dfactory viewer``): one viser server, one 3D view per connection.

Browsers never reach it directly: the API authenticates them, mints a signed ticket naming the
robot, the user and the mode, and proxies the WebSocket here with ``?ticket=`` on the
handshake. The ticket is checked in the opening handshake itself (`ticket_gate`): a request
without a valid one is answered ``403 Forbidden`` and never becomes a WebSocket, so it gets
no byte of the scene. Each accepted connection gets a `RobotView`; the `StateFeed`
subscribes to the robots being viewed, poses each new state once (`RobotPoser`) and updates
every view of that robot.

A frame viser cannot read (a text frame, bytes that are no viser message) closes that one
view with 1003 or 1007 and a warning line (`guard_frames`); viser's own loop would raise out
of its connection handler, with a traceback, instead.

Gizmo drags of the driving tutor are published on the tutor's event channel as
``{"type": "viewer_target", …}``; their teleop page turns them into ``command`` messages on
its own socket, so one sequence of commands (and one deadman) per robot stays the rule.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import io
import logging
import signal
import socket
import threading
import time
import weakref
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, NoReturn
from urllib.parse import parse_qs, urlsplit

import numpy as np
import orjson
import redis
import redis.asyncio as aioredis
import viser
import viser.infra._infra as viser_infra
import websockets.asyncio.server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from viewer import registry
from viewer.feed import StateFeed
from viewer.scene import Poses, RobotPoser, WorkcellGeometry, home_state
from viewer.tickets import InvalidTicket, Ticket, verify
from viewer.view import RobotView, add_workcell

log = logging.getLogger("dfactory.viewer")
REFUSED = 4403
UNSUPPORTED_DATA = 1003  # a text frame: viser's messages are msgpack in binary frames
INVALID_PAYLOAD = 1007  # a binary frame that is no viser message


HandshakeCheck = Callable[[ServerConnection, Request], Response | None]
_serve_patch = threading.Lock()


@dataclass(frozen=True)
class ViewerConfig:
    """What the viewer process is told by its entry point (``dfactory viewer``).

    Args:
        redis_url: the fleet bus and the viewer registry (carries a password: never logged).
        secret_key: verifies the tickets the API signs with the same secret.
        max_fps: most frames drawn per robot and second.
        events_channel: the pub/sub channel of a user's teleop sockets, by user id; gizmo
            drags go there (the API's ``user:{id}:events``).
    """

    redis_url: str
    secret_key: str
    max_fps: float
    events_channel: Callable[[int], str]


def is_websocket_upgrade(request: Request) -> bool:
    return "websocket" in request.headers.get("Upgrade", "").lower()


@contextlib.contextmanager
def ticket_gate(check: HandshakeCheck) -> Iterator[list[bool]]:
    """Put ``check`` in front of the opening handshake of the server viser starts inside.

    viser offers no hook before it sends a new client the scene: its connect callbacks run
    once the WebSocket is open, and a close they start races the scene going out. What it
    does is start its server with ``websockets.asyncio.server.serve(...,
    process_request=...)`` while `viser.ViserServer` is being built, so for exactly that
    call ``serve`` is wrapped: ``check`` sees every request first, and a response it
    returns (403) ends the request before viser's handler exists for it. Yields a list
    that holds True once the gate is in place; empty means viser started its server some
    other way, and the caller must refuse to run.
    """
    original = websockets.asyncio.server.serve
    installed: list[bool] = []

    def serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        def gated(connection: ServerConnection, request: Request) -> Any:
            refusal = check(connection, request)
            if refusal is not None:
                return refusal
            return None if process_request is None else process_request(connection, request)

        installed.append(True)
        return original(*args, process_request=gated, **kwargs)

    with _serve_patch:
        websockets.asyncio.server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield installed
        finally:
            websockets.asyncio.server.serve = original  # type: ignore[misc]


async def _checked_consumer(
    websocket: ServerConnection,
    handle_message: Callable[[Any], None],
    message_class: Any,
) -> None:
    """viser's ``_message_consumer`` loop, closing the view on a frame it cannot decode.

    It ends in ``ConnectionClosed``, which viser's handler expects: it tears the view down
    as for any client that left.
    """
    while True:
        raw = await websocket.recv()
        if not isinstance(raw, bytes):
            await _close_unreadable(websocket, UNSUPPORTED_DATA, "text frames are not supported")
        try:
            message = message_class.deserialize(raw)
        except Exception as exc:  # whatever the decoder raises, the bytes were at fault
            reason = f"not a viser message: {type(exc).__name__}"
            await _close_unreadable(websocket, INVALID_PAYLOAD, reason)
        handle_message(message)


async def _close_unreadable(websocket: ServerConnection, code: int, reason: str) -> NoReturn:
    """Close with ``code``; raises ``ConnectionClosed`` once closed."""
    log.warning("closing a view (%s) on a frame it cannot read: %s", code, reason)
    closing = asyncio.create_task(websocket.close(code, reason))
    try:
        # Frames the client sent meanwhile are read and dropped: left unread, they would
        # stop reading at the queue's limit, before the client's close reply.
        while True:
            await websocket.recv()
    finally:
        await closing


def guard_frames() -> None:
    """Read viewers' frames through `_checked_consumer` from now on (idempotent).

    viser looks ``_message_consumer`` up in its module each time a client connects, and
    decodes every frame there without a guard: one malformed frame raised out of its
    connection handler. The loop is replaced in place, as `ticket_gate` wraps ``serve``.

    Raises:
        RuntimeError: this viser has no such loop; the guard cannot be installed.
    """
    current = getattr(viser_infra, "_message_consumer", None)
    if current is _checked_consumer:
        return
    if current is None or current.__code__.co_varnames[:3] != (
        "websocket",
        "handle_message",
        "message_class",
    ):
        raise RuntimeError(
            f"viser {viser.__version__} reads frames some other way; "
            "malformed frames cannot be refused"
        )
    viser_infra._message_consumer = _checked_consumer  # type: ignore[attr-defined]


class ViewerServer:
    """A viser server showing the robots of some fleet shards.

    Args:
        config: Redis, secret, frame cap and where gizmo drags go.
        host, port: where viser listens (port 0 picks a free one).
        url: how the API reaches this process (``ws://host:port``); registered in Redis.
        shards: fleet shards served; None serves all.
    """

    def __init__(
        self,
        config: ViewerConfig,
        *,
        host: str,
        port: int,
        url: str | None = None,
        shards: tuple[int, ...] | None = None,
    ) -> None:
        self.config = config
        self.secret = config.secret_key
        self.shards = shards
        self.redis = redis.Redis.from_url(config.redis_url)
        self.geometry = WorkcellGeometry()
        self.poser = RobotPoser(self.geometry)
        self.home = self.poser.pose(home_state(self.poser))
        self.views: dict[str, set[RobotView]] = defaultdict(set)
        self.view_by_client: dict[int, RobotView] = {}
        self.last_poses: dict[str, Poses] = {}
        self.lock = threading.Lock()
        self._events: aioredis.Redis | None = None
        self._pending_closes: set[asyncio.Task[None]] = set()
        # Tickets checked in the handshake, until viser's connect callback picks them up.
        self._tickets: weakref.WeakKeyDictionary[ServerConnection, Ticket] = (
            weakref.WeakKeyDictionary()
        )
        guard_frames()
        # viser prints a banner with its own URL, which browsers must not use: keep it quiet.
        with contextlib.redirect_stdout(io.StringIO()), ticket_gate(self._check) as gated:
            self.viser = viser.ViserServer(host=host, port=port, verbose=False)
        if not gated:
            self.viser.stop()
            raise RuntimeError(
                f"viser {viser.__version__} did not start its server through "
                "websockets.asyncio.server.serve; the ticket check cannot be installed"
            )
        self.port = self.viser.get_port()
        self.url = url or f"ws://{host}:{self.port}"
        self.viser.gui.configure_theme(
            show_logo=False, show_share_button=False, control_width="small"
        )
        add_workcell(self.viser, self.poser)
        self.loop = self.viser._event_loop
        self.pending: dict[str, dict[str, Any]] = {}
        self.draw_scheduled = False
        self.feed = StateFeed(self.redis, self._offer, config.max_fps)
        self.viser.on_client_connect(self._connected)
        self.viser.on_client_disconnect(self._disconnected)
        self._stop = threading.Event()
        self._heartbeat = threading.Thread(target=self._beat, name="viewer-heartbeat", daemon=True)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self.feed.start()
        self._heartbeat.start()
        self._register()

    def stop(self) -> None:
        self._stop.set()
        self.feed.stop()
        self._heartbeat.join(timeout=5)
        with contextlib.suppress(redis.RedisError):
            self.redis.hdel(registry.REGISTRY_KEY, self.url)
        if self._events is not None:
            closing = asyncio.run_coroutine_threadsafe(self._events.aclose(), self.loop)
            with contextlib.suppress(Exception):
                closing.result(timeout=2)
        self.viser.stop()
        self.redis.close()

    def _register(self) -> None:
        with self.lock:
            views = len(self.view_by_client)
        self.redis.hset(registry.REGISTRY_KEY, self.url, registry.encode_entry(self.shards, views))

    def _beat(self) -> None:
        while not self._stop.wait(registry.HEARTBEAT_PERIOD_S):
            try:
                self._register()
            except redis.RedisError:
                log.warning("viewer heartbeat failed", exc_info=True)

    # ------------------------------------------------------------------ connections

    def _check(self, connection: ServerConnection, request: Request) -> Response | None:
        """The handshake's ticket check (on viser's event loop): None lets it go on."""
        if not is_websocket_upgrade(request):
            return None  # viser's own static files, no scene in them
        query = parse_qs(urlsplit(request.path).query)
        try:
            ticket = verify(self.secret, (query.get("ticket") or [""])[0])
        except (InvalidTicket, KeyError, ValueError, TypeError) as exc:
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"{exc}\n")
        if self.shards is not None and _shard_of(ticket.robot_id) not in self.shards:
            reason = f"this viewer does not serve robot {ticket.robot_id}\n"
            return connection.respond(http.HTTPStatus.FORBIDDEN, reason)
        self._tickets[connection] = ticket
        return None

    async def _connected(self, client: viser.ClientHandle) -> None:
        connection = self.viser._websock_server._live_connections.get(client.client_id)
        ticket = None if connection is None else self._tickets.pop(connection, None)
        if ticket is None:  # cannot happen past the gate; refuse rather than show anything
            self._refuse(client, "no viewer ticket")
            return
        with self.lock:
            initial = self.last_poses.get(ticket.robot_id, self.home)
        view = RobotView(client, ticket, self.geometry, initial, self._relay_target)
        with self.lock:
            self.views[ticket.robot_id].add(view)
            self.view_by_client[client.client_id] = view
        self.feed.want(ticket.robot_id)

    def _refuse(self, client: viser.ClientHandle, reason: str) -> None:
        connection = self.viser._websock_server._live_connections.get(client.client_id)
        if connection is None:
            return
        task = asyncio.get_running_loop().create_task(connection.close(REFUSED, reason[:120]))
        # Keep a reference until the close completes (the loop holds tasks weakly).
        self._pending_closes.add(task)
        task.add_done_callback(self._pending_closes.discard)

    async def _disconnected(self, client: viser.ClientHandle) -> None:
        with self.lock:
            view = self.view_by_client.pop(client.client_id, None)
            if view is None:
                return
            watchers = self.views[view.ticket.robot_id]
            watchers.discard(view)
            if not watchers:
                del self.views[view.ticket.robot_id]
        self.feed.unwant(view.ticket.robot_id)

    # ------------------------------------------------------------------ state and input

    def _offer(self, robot_id: str, state: dict[str, Any]) -> None:
        """Called on the feed's thread: keep the newest state, draw it on viser's loop.

        Drawing on the loop's own thread keeps each message push from waking that loop (and
        handing the interpreter lock back and forth) once per view and frame.
        """
        with self.lock:
            self.pending[robot_id] = state
            if self.draw_scheduled:
                return
            self.draw_scheduled = True
        self.loop.call_soon_threadsafe(self._draw_pending)

    def _draw_pending(self) -> None:
        with self.lock:
            pending, self.pending = self.pending, {}
            self.draw_scheduled = False
        for robot_id, state in pending.items():
            try:
                self._draw(robot_id, state)
            except Exception:  # one bad state must not stop the other robots' views
                log.exception("drawing a state of %s failed", robot_id)

    def _draw(self, robot_id: str, state: dict[str, Any]) -> None:
        poses = self.poser.pose(state)
        with self.lock:
            self.last_poses[robot_id] = poses
            views = list(self.views.get(robot_id, ()))
        for view in views:
            with contextlib.suppress(RuntimeError):  # the client left while we drew
                view.update(poses)

    async def _relay_target(
        self, ticket: Ticket, arm: int, phase: str, pos: np.ndarray, quat: np.ndarray
    ) -> None:
        if ticket.mode != "drive":
            return
        if self._events is None:
            # Created on first use, on viser's event loop, where every relay runs.
            self._events = aioredis.Redis.from_url(self.config.redis_url)
        message = {
            "type": "viewer_target",
            "robot_id": ticket.robot_id,
            "arm": arm,
            "phase": phase,
            "pos": [float(v) for v in pos],
            "quat": [float(v) for v in quat],
            "t_viewer": time.time() * 1000.0,
        }
        await self._events.publish(
            self.config.events_channel(ticket.user_id), orjson.dumps(message)
        )


def _shard_of(robot_id: str) -> int:
    """Shard number of a fleet robot id such as ``s01-r007``."""
    return int(robot_id.split("-", 1)[0].removeprefix("s"))


def run_viewer(
    config: ViewerConfig,
    *,
    host: str,
    port: int,
    url: str | None,
    shards: tuple[int, ...] | None,
) -> int:
    """Entry point of ``dfactory viewer``: serve until SIGTERM/SIGINT; returns the exit status."""
    logging.basicConfig(level=logging.WARNING)
    server = ViewerServer(config, host=host, port=port, url=url, shards=shards)
    stopped = threading.Event()

    def on_signal(_signum: int, _frame: object) -> None:
        stopped.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    server.start()
    print(f"viewer     {server.url} ({socket.gethostname()})", flush=True)
    try:
        stopped.wait()
    finally:
        server.stop()
    return 0
