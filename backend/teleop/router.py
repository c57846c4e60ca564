"""The tutor WebSocket (``/api/teleop/ws``) and the protocol's JSON schemas.

Database work runs in the thread pool; the socket loop itself only parses, checks ownership
from its cached session and relays to Redis, so a command costs one publish.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.types import Message
from starlette.websockets import WebSocketDisconnected

from backend.auth.dependencies import AnyUser, resolve_principal
from backend.auth.models import Role
from backend.auth.revocation import Credential
from backend.fleet.models import Task
from backend.fleet.service import robots_online
from backend.queue import service as queue_service
from backend.queue import signals
from backend.queue.matcher import release
from backend.teleop.hub import Client
from backend.teleop.lifetime import SocketLifetime
from backend.teleop.schemas import ClientMessage, CommandMessage, client_message
from backend.teleop.target_command import target_payload
from kit.errors import DFactoryError
from sim_fleet import bus

log = logging.getLogger("dfactory.teleop")
router = APIRouter(prefix="/api", tags=["teleop"])
ws_router = APIRouter(prefix="/api")
MAX_MESSAGE_BYTES = 16 * 1024


@router.get("/teleop/schema")
def protocol_schema(_: AnyUser) -> dict[str, Any]:
    """JSON schema of every client → server message of the tutor WebSocket."""
    return client_message.json_schema()


class TokenBucket:
    """Allows ``rate_per_s`` events per second on average, bursts up to one second's worth."""

    def __init__(self, rate_per_s: float) -> None:
        self.rate, self.tokens, self.last = rate_per_s, rate_per_s, time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.rate, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class TutorConnection(Client):
    """One tutor's socket: queue membership, the robot it drives, its outbox."""

    def __init__(self, websocket: WebSocket, user_id: int) -> None:
        super().__init__(websocket)
        app = websocket.app
        self.app = app
        self.user_id = user_id
        self.session_id: str | None = None
        self.robot_id: str | None = None
        self.bucket = TokenBucket(app.state.settings.teleop_commands_per_s)

    def db(self) -> Session:
        session: Session = self.app.state.session_factory()
        return session

    # ------------------------------------------------------------------ session tracking

    async def attach(self, session_id: str, robot_id: str) -> None:
        if self.robot_id == robot_id and self.session_id == session_id:
            return
        await self.detach()
        self.session_id, self.robot_id = session_id, robot_id
        await self.app.state.hub.watch(bus.state_channel(robot_id), self)

    async def detach(self) -> None:
        if self.robot_id is not None:
            await self.app.state.hub.unwatch(bus.state_channel(self.robot_id), self)
        self.session_id = self.robot_id = None

    def on_event(self, event: dict[str, Any]) -> None:
        """Called by the hub's reader: track assignment without waiting on the hub."""
        hub = self.app.state.hub
        if event.get("type") == "assigned":
            if self.robot_id is not None and self.robot_id != event["robot_id"]:
                asyncio.get_running_loop().create_task(
                    hub.unwatch(bus.state_channel(self.robot_id), self)
                )
            self.session_id, self.robot_id = event["session"], event["robot_id"]
            hub.watch_soon(bus.state_channel(self.robot_id), self)
        elif event.get("type") == "released" and self.robot_id is not None:
            asyncio.get_running_loop().create_task(
                hub.unwatch(bus.state_channel(self.robot_id), self)
            )
            self.session_id = self.robot_id = None

    async def restore(self) -> None:
        """On (re)connect: re-attach to the robot or report the queue position."""

        def load() -> tuple[dict[str, Any] | None, dict[str, Any]]:
            with self.db() as db:
                queue_service.mark_connected(db, self.user_id, True)
                session = queue_service.active_session(db, self.user_id)
                status = queue_service.status(db, self.user_id, self._robots_online())
                db.commit()
                assigned = None
                if session is not None:
                    task = db.get(Task, session.task_id)
                    assigned = {
                        "type": "assigned",
                        "session": session.id,
                        "robot_id": session.robot_id,
                        "task": task.name if task else None,
                        "instructions": task.instructions if task else "",
                        "subtasks": task.subtasks if task else [],
                        "grace_s": self.app.state.settings.queue_grace_s,
                    }
                return assigned, {"type": "queue", **status.model_dump(mode="json")}

        assigned, queue = await run_in_threadpool(load)
        # What happened while no socket was open (a grace period that ran out), first.
        for notice in await run_in_threadpool(
            signals.take_notices, self.app.state.redis, self.user_id
        ):
            self.send(notice)
        if assigned is not None:
            await self.attach(assigned["session"], assigned["robot_id"])
            self.send(assigned)
        elif queue["status"] == "waiting":
            self.send(queue)

    def _robots_online(self) -> int:
        settings = self.app.state.settings
        return robots_online(self.app.state.redis, settings.heartbeat_timeout_s)

    # ------------------------------------------------------------------ messages

    def error(self, code: str, message: str, expected: Any = None) -> None:
        self.send({"type": "error", "code": code, "message": message, "expected": expected})

    async def receive(self, frame: Message) -> None:
        """One frame from the socket: text is a protocol message, binary is refused.

        Raises:
            WebSocketDisconnect: the peer closed the socket.
        """
        if frame["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(frame.get("code", 1000), frame.get("reason"))
        text = frame.get("text")
        if text is None:
            self.error(
                "binary_not_supported",
                "binary frames are not part of the protocol; the frame was dropped",
                expected="a text frame holding one JSON object; see GET /api/teleop/schema",
            )
            return
        await self.handle(text)

    async def handle(self, raw: str) -> None:
        if len(raw.encode()) > MAX_MESSAGE_BYTES:
            self.error("too_large", f"message over {MAX_MESSAGE_BYTES} bytes refused")
            return
        # Nearly every frame is a plain ``target`` command: checked without building a model.
        if (payload := target_payload(raw)) is not None:
            self.relay(payload)
            return
        try:
            message: ClientMessage = client_message.validate_json(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"])
            self.error(
                "invalid_message",
                f"{where}: {first['msg']}" if where else first["msg"],
                expected="a JSON object with a known 'type'; see GET /api/teleop/schema",
            )
            return
        if isinstance(message, CommandMessage):
            self.relay(message.model_dump(exclude_none=True, exclude={"type"}))
        elif message.type == "ping":
            self.send({"type": "pong", "t_client": message.t_client, "t_server": time.time() * 1e3})
        elif message.type == "join":
            await self.join(message.tasks)
        elif message.type in ("leave", "release"):
            await self.leave()
        else:
            await self.control(message)

    def relay(self, payload: dict[str, Any]) -> None:
        """Publish a valid command (its dump without ``type``) to the robot, if it is ours."""
        if self.robot_id is None or self.session_id is None:
            self.error("no_robot", "no robot is assigned to you; join the queue first")
            return
        if not self.bucket.take():
            self.error(
                "rate_limited",
                "command rate limit exceeded; the command was dropped",
                expected=f"at most {self.bucket.rate:.0f} commands per second",
            )
            return
        payload["session"], payload["t_api"] = self.session_id, time.time()
        self.app.state.hub.publish_soon(bus.cmd_channel(self.robot_id), bus.pack(payload))

    async def control(self, message: ClientMessage) -> None:
        if self.robot_id is None or self.session_id is None:
            self.error("no_robot", f"'{message.type}' needs an assigned robot")
            return
        robot, session = self.robot_id, self.session_id
        if message.type == "start":
            body: dict[str, Any] = {"kind": "start_episode", "session": session}
        elif message.type == "subtask":
            body = {"kind": "mark_subtask", "name": getattr(message, "name", None)}
        elif message.type == "finish":
            body = {"kind": "stop_episode", "outcome": getattr(message, "outcome", "success")}
        else:  # discard
            body = {"kind": "stop_episode", "outcome": "discard", "reason": "discarded by tutor"}
        kind = body.pop("kind")
        await run_in_threadpool(signals.send_control, self.app.state.redis, robot, kind, **body)

    async def join(self, tasks: list[str]) -> None:
        def do_join() -> dict[str, Any]:
            with self.db() as db:
                from backend.auth.models import User

                user = db.get(User, self.user_id)
                assert user is not None
                queue_service.join(db, user, tasks)
                status = queue_service.status(db, self.user_id, self._robots_online())
                db.commit()
                return {"type": "queue", **status.model_dump(mode="json")}

        try:
            status = await run_in_threadpool(do_join)
        except DFactoryError as exc:
            self.error(exc.code, exc.message, exc.detail)
            return
        self.app.state.matcher.wake.set()
        if status["status"] == "waiting":
            self.send(status)

    async def leave(self) -> None:
        def do_leave() -> None:
            with self.db() as db:
                ended = queue_service.leave(db, self.user_id)
                db.commit()
            if ended is not None:
                release(self.app.state.redis, ended, "left the queue")

        await run_in_threadpool(do_leave)
        await self.detach()
        self.app.state.matcher.wake.set()
        self.send({"type": "queue", "status": "left"})

    async def disconnected(self) -> None:
        def mark() -> None:
            with self.db() as db:
                queue_service.mark_connected(db, self.user_id, False)
                db.commit()

        await run_in_threadpool(mark)


def _authenticate(app: Any, websocket: WebSocket) -> Credential:
    with app.state.session_factory() as db:
        principal = resolve_principal(db, websocket, check_csrf=False)
        roles = principal.user.roles
        # Supervisors drive the robots they take over (`backend.supervision`) through it.
        if not {Role.tutor.value, Role.supervisor.value, Role.admin.value} & set(roles):
            raise PermissionError(
                "the tutor socket needs the tutor role (or supervisor, to drive a robot taken over)"
            )
        db.commit()
        return principal.credential


async def _read_frames(
    websocket: WebSocket, connection: TutorConnection, lifetime: SocketLifetime
) -> None:
    while True:
        frame = await websocket.receive()
        if lifetime.ended.is_set():
            return  # read after the credential ended: not acted on
        await connection.receive(frame)


async def _serve(
    websocket: WebSocket, connection: TutorConnection, lifetime: SocketLifetime
) -> None:
    """Hand each frame to the connection until the peer leaves or the credential ends.

    Raises:
        WebSocketDisconnect: the peer closed the socket.
    """
    reading = asyncio.create_task(_read_frames(websocket, connection, lifetime))
    ending = asyncio.create_task(lifetime.ended.wait())
    try:
        await asyncio.wait({reading, ending}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        ending.cancel()
        reading.cancel()
        await asyncio.wait({reading})
    if not reading.cancelled():
        reading.result()


@ws_router.websocket("/teleop/ws")
async def tutor_socket(websocket: WebSocket) -> None:
    try:
        credential = await run_in_threadpool(_authenticate, websocket.app, websocket)
    except PermissionError as exc:
        # Accept first so the client sees the close code and reason, not a bare HTTP 403.
        await websocket.accept()
        await websocket.close(code=4403, reason=str(exc))
        return
    except DFactoryError as exc:
        await websocket.accept()
        await websocket.close(code=4403 if exc.status_code == 403 else 4401, reason=exc.message)
        return
    await websocket.accept()
    connection = TutorConnection(websocket, credential.user_id)
    # Ends the socket (4401) when the session or token that opened it is revoked or expires.
    lifetime = SocketLifetime(websocket, credential)
    await lifetime.start()
    hub = websocket.app.state.hub
    events = signals.user_channel(credential.user_id)
    await hub.watch(events, connection)
    pump = asyncio.create_task(connection.pump())
    try:
        await connection.restore()
        await _serve(websocket, connection, lifetime)
    except (WebSocketDisconnect, WebSocketDisconnected):
        pass  # WebSocketDisconnected: the peer left while a message was being sent
    except Exception:
        log.exception("tutor socket failed")
    finally:
        connection.closed = True
        connection.ready.set()
        pump.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await pump
        await lifetime.stop()
        await hub.unwatch(events, connection)
        await connection.detach()
        with contextlib.suppress(Exception):
            await connection.disconnected()
        with contextlib.suppress(Exception):
            await websocket.close(code=lifetime.close_code, reason=lifetime.close_reason)
